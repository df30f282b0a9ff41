//! Removal of a type-2 stump (paper 3.1.1, "hole flattening"): cut the protruding tube off a
//! little past where its geodesic front rejoins the main wall, leaving one larger hole to fill.

use std::collections::HashMap;

use crate::mesh::Face;
use crate::mesh::topology::Topology;

/// Why a stump could not be cut off cleanly.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CutError {
    #[error(
        "cutting at {level_mm:.2} mm from the loop would split off a part of the surface that \
         holds a tube end; name the ends explicitly or raise the stump threshold"
    )]
    WouldSplit { level_mm: f64 },
}

/// Which faces to remove to cut a stump: faces whose mean distance from the loop is below
/// `level` (mm), grown from the loop, never touching `protected` vertices (the tube ends), and
/// widened until the kept surface stays one manifold piece (no bow-tie vertices, no islands).
///
/// `phi` is the geodesic distance of every vertex from the loop. Returns a flag per face.
///
/// Each round of the widening looks only near the cut (the removed faces, their neighbours
/// and corners), not at every face and vertex of the mesh: a stump is a few thousand faces of
/// a 70,000-face aorta, and the sweeps over the whole mesh were most of this function's time.
/// The result is the sweeps' (`stump_faces_sweeping` in the tests), face for face.
pub fn stump_faces(
    topo: &Topology,
    phi: &[f64],
    level: f64,
    loop_vertices: &[usize],
    protected: &[bool],
) -> Result<Vec<bool>, CutError> {
    let mut cut = flood_below(topo, phi, level, loop_vertices, protected);
    // On a surface joined through edges every kept piece borders the cut, so the pieces can be
    // found from the cut; otherwise the islands are looked for over every face.
    let joined = joined(topo);
    let mut near = Near::new(topo.faces().len(), topo.n_vertices());
    // Loop until the kept part is one piece and manifold at every vertex on the cut.
    for _ in 0..100 {
        let mut changed = if joined {
            absorb_islands_near(topo, &mut cut, protected, level, &mut near)?
        } else {
            absorb_islands(topo, &mut cut, protected, level)?
        };
        changed |= trim_ears_near(topo, &mut cut, protected, &mut near);
        changed |= fix_fans_near(topo, &mut cut, protected, &mut near);
        if !changed {
            break;
        }
    }
    Ok(cut.remove)
}

/// The flood the cut starts from: from the loop's faces through edges, within the faces below
/// the level and off the protected vertices.
fn flood_below(
    topo: &Topology,
    phi: &[f64],
    level: f64,
    loop_vertices: &[usize],
    protected: &[bool],
) -> Cut {
    let faces = topo.faces();
    let below = |f: &Face| {
        f.iter().all(|&v| !protected[v]) && f.iter().map(|&v| phi[v]).sum::<f64>() / 3.0 < level
    };
    let mut cut = Cut::new(faces.len());
    let mut stack: Vec<usize> = loop_vertices
        .iter()
        .flat_map(|&v| topo.vertex_faces(v).iter().copied())
        .filter(|&fi| below(&faces[fi]))
        .collect();
    for &fi in &stack {
        cut.take(fi);
    }
    while let Some(fi) = stack.pop() {
        for g in edge_neighbours(topo, fi) {
            if !cut.remove[g] && below(&faces[g]) {
                cut.take(g);
                stack.push(g);
            }
        }
    }
    cut
}

/// The faces a cut removes: a flag per face, and the flagged faces in the order they were
/// flagged (what the rounds near the cut start from).
#[derive(Clone)]
struct Cut {
    remove: Vec<bool>,
    list: Vec<usize>,
}

impl Cut {
    fn new(n_faces: usize) -> Self {
        Self {
            remove: vec![false; n_faces],
            list: Vec::new(),
        }
    }

    fn take(&mut self, f: usize) {
        if !self.remove[f] {
            self.remove[f] = true;
            self.list.push(f);
        }
    }
}

/// Scratch of the rounds near the cut, cleared after each use: a piece label per face and a
/// queued flag per face and per vertex.
struct Near {
    label: Vec<usize>,
    face_queued: Vec<bool>,
    vertex_queued: Vec<bool>,
}

impl Near {
    fn new(n_faces: usize, n_vertices: usize) -> Self {
        Self {
            label: vec![usize::MAX; n_faces],
            face_queued: vec![false; n_faces],
            vertex_queued: vec![false; n_vertices],
        }
    }
}

/// The faces across face `fi`'s sides, side by side (`Topology::face_edges`: no edge search).
fn edge_neighbours(topo: &Topology, fi: usize) -> impl Iterator<Item = usize> + '_ {
    topo.face_edges(fi).into_iter().flat_map(move |e| {
        e.into_iter()
            .flat_map(move |e| topo.edges()[e].faces.iter().copied())
            .filter(move |&g| g != fi)
    })
}

/// Whether every face is reached from every other through edges (true for no faces).
fn joined(topo: &Topology) -> bool {
    let n_f = topo.faces().len();
    if n_f == 0 {
        return true;
    }
    let mut seen = vec![false; n_f];
    seen[0] = true;
    let mut stack = vec![0];
    let mut reached = 1;
    // Plain loops over the sides, not `edge_neighbours`: its nested adapters cost several
    // times as much on this walk over every face.
    while let Some(f) = stack.pop() {
        for e in topo.face_edges(f).into_iter().flatten() {
            for &g in topo.edges()[e].faces.iter() {
                if !seen[g] {
                    seen[g] = true;
                    reached += 1;
                    stack.push(g);
                }
            }
        }
    }
    reached == n_f
}

/// Kept faces in pieces other than the largest become removed (they were cut loose inside the
/// stump); a loose piece with a tube end on it is an error instead. Labels every kept face:
/// for surfaces not joined through edges (see [`absorb_islands_near`]).
fn absorb_islands(
    topo: &Topology,
    cut: &mut Cut,
    protected: &[bool],
    level: f64,
) -> Result<bool, CutError> {
    let n_f = cut.remove.len();
    let mut label = vec![usize::MAX; n_f];
    let mut sizes = Vec::new();
    for seed in 0..n_f {
        if cut.remove[seed] || label[seed] != usize::MAX {
            continue;
        }
        let id = sizes.len();
        let mut size = 0;
        let mut stack = vec![seed];
        label[seed] = id;
        while let Some(fi) = stack.pop() {
            size += 1;
            for g in edge_neighbours(topo, fi) {
                if !cut.remove[g] && label[g] == usize::MAX {
                    label[g] = id;
                    stack.push(g);
                }
            }
        }
        sizes.push(size);
    }
    if sizes.len() <= 1 {
        return Ok(false);
    }
    let main = (0..sizes.len()).max_by_key(|&i| sizes[i]).unwrap();
    let faces = topo.faces();
    for fi in 0..n_f {
        if label[fi] != usize::MAX && label[fi] != main && faces[fi].iter().any(|&v| protected[v]) {
            return Err(CutError::WouldSplit { level_mm: level });
        }
    }
    for fi in 0..n_f {
        if label[fi] != usize::MAX && label[fi] != main {
            cut.take(fi);
        }
    }
    Ok(true)
}

/// [`absorb_islands`] on a surface joined through edges, where every kept piece borders a
/// removed face. The pieces grow from the kept faces across the cut, breadth first and all
/// at once, merging where they meet (a union-find over the seeds). It stops when one piece is
/// still growing and is already larger than every finished one: that piece is the largest,
/// the finished ones are all the others. The walk stays near the cut (the islands, and the
/// main wall's first rings) instead of labelling the whole surface. The same pieces, the same
/// largest (on equal sizes, as the sweep: the last in the order of their first faces) and the
/// same error.
fn absorb_islands_near(
    topo: &Topology,
    cut: &mut Cut,
    protected: &[bool],
    level: f64,
    near: &mut Near,
) -> Result<bool, CutError> {
    let faces = topo.faces();
    const NONE: usize = usize::MAX;
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let label = &mut near.label;
    // Per seed piece: union-find parent, faces labelled, faces queued, smallest face.
    let (mut parent, mut size, mut queued, mut first) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut labelled: Vec<usize> = Vec::new();
    let mut queue = std::collections::VecDeque::new();
    for &r in &cut.list {
        for g in edge_neighbours(topo, r) {
            if !cut.remove[g] && label[g] == NONE {
                label[g] = parent.len();
                parent.push(parent.len());
                size.push(1usize);
                queued.push(1usize);
                first.push(g);
                labelled.push(g);
                queue.push_back(g);
            }
        }
    }
    let mut growing = parent.len();
    let mut largest_done = 0;
    // The one piece still growing, once there is only one.
    let mut last: Option<usize> = None;
    while let Some(f) = queue.pop_front() {
        let a = root(&mut parent, label[f]);
        for g in edge_neighbours(topo, f) {
            if cut.remove[g] {
                continue;
            }
            if label[g] == NONE {
                label[g] = a;
                size[a] += 1;
                queued[a] += 1;
                first[a] = first[a].min(g);
                labelled.push(g);
                queue.push_back(g);
            } else {
                // A finished piece is never met again: its faces' neighbours are all its own.
                let b = root(&mut parent, label[g]);
                if a != b {
                    parent[b] = a;
                    size[a] += size[b];
                    queued[a] += queued[b];
                    first[a] = first[a].min(first[b]);
                    growing -= 1;
                }
            }
        }
        queued[a] -= 1;
        if queued[a] == 0 {
            growing -= 1;
            largest_done = largest_done.max(size[a]);
        }
        if growing == 1 {
            let l = *last.get_or_insert_with(|| {
                (0..parent.len())
                    .find(|&i| parent[i] == i && queued[i] > 0)
                    .expect("one piece is still growing")
            });
            if size[l] > largest_done {
                break;
            }
        }
        if growing == 0 {
            break;
        }
    }
    let mut roots: Vec<usize> = (0..parent.len()).filter(|&i| parent[i] == i).collect();
    let islands = roots.len() > 1;
    let result = if !islands {
        Ok(false)
    } else {
        let main = match last {
            Some(l) if queued[l] > 0 => l,
            // Every piece finished: the largest, the last of equals in first-face order.
            _ => {
                roots.sort_by_key(|&r| first[r]);
                let mut best = roots[0];
                for &r in &roots {
                    if size[r] >= size[best] {
                        best = r;
                    }
                }
                best
            }
        };
        let mut loose = Vec::new();
        let mut split = false;
        for &f in &labelled {
            if root(&mut parent, label[f]) != main {
                split |= faces[f].iter().any(|&v| protected[v]);
                loose.push(f);
            }
        }
        if split {
            Err(CutError::WouldSplit { level_mm: level })
        } else {
            for f in loose {
                cut.take(f);
            }
            Ok(true)
        }
    };
    for &f in &labelled {
        label[f] = NONE;
    }
    result
}

/// Whether kept face `fi` sticks out into the cut (two or three of its edges open onto it): a
/// level cut through triangles leaves such teeth, and a sawtooth seam fixed in place would
/// crease the faired patch.
fn is_ear(topo: &Topology, remove: &[bool], protected: &[bool], fi: usize) -> bool {
    if remove[fi] || topo.faces()[fi].iter().any(|&v| protected[v]) {
        return false;
    }
    let mut open = 0;
    let mut touches_cut = false;
    for e in topo.face_edges(fi) {
        let others = e.map_or(&[][..], |e| &topo.edges()[e].faces[..]);
        let mut any_other = false;
        let mut cut = false;
        for &g in others.iter().filter(|&&g| g != fi) {
            any_other = true;
            cut |= remove[g];
        }
        touches_cut |= cut;
        if !any_other || cut {
            open += 1;
        }
    }
    touches_cut && open >= 2
}

/// Removes the ears ([`is_ear`]) in face order, each test seeing the removals before it: only
/// faces across from removed ones can be ears, so only those are tested, in a queue by face
/// index to which a removal adds its later neighbours. The sweep over every face, face for
/// face.
fn trim_ears_near(topo: &Topology, cut: &mut Cut, protected: &[bool], near: &mut Near) -> bool {
    let mut queue = Ascending::new(&mut near.face_queued);
    for &r in &cut.list {
        for g in edge_neighbours(topo, r) {
            if !cut.remove[g] {
                queue.push(g);
            }
        }
    }
    let mut changed = false;
    while let Some(fi) = queue.pop() {
        if !is_ear(topo, &cut.remove, protected, fi) {
            continue;
        }
        cut.take(fi);
        changed = true;
        for g in edge_neighbours(topo, fi) {
            if g > fi && !cut.remove[g] {
                queue.push(g);
            }
        }
    }
    changed
}

/// Indices taken smallest first, each queued at most once (flagged in `queued`, whose flags
/// are cleared again when the queue is dropped).
struct Ascending<'a> {
    queued: &'a mut [bool],
    heap: std::collections::BinaryHeap<std::cmp::Reverse<usize>>,
    pushed: Vec<usize>,
}

impl<'a> Ascending<'a> {
    fn new(queued: &'a mut [bool]) -> Self {
        Self {
            queued,
            heap: std::collections::BinaryHeap::new(),
            pushed: Vec::new(),
        }
    }

    fn push(&mut self, i: usize) {
        if !self.queued[i] {
            self.queued[i] = true;
            self.pushed.push(i);
            self.heap.push(std::cmp::Reverse(i));
        }
    }

    fn pop(&mut self) -> Option<usize> {
        self.heap.pop().map(|std::cmp::Reverse(i)| i)
    }
}

impl Drop for Ascending<'_> {
    fn drop(&mut self) {
        for &i in &self.pushed {
            self.queued[i] = false;
        }
    }
}

/// The kept faces at vertex `v` outside its largest fan, when the kept faces around `v` form
/// several fans (a bow-tie after the cut), and not touching a `protected` vertex.
fn off_fan_faces(topo: &Topology, remove: &[bool], protected: &[bool], v: usize) -> Vec<usize> {
    let faces = topo.faces();
    let vf = topo.vertex_faces(v);
    // Counted first: most vertices keep all their faces.
    let n_kept = vf.iter().filter(|&&f| !remove[f]).count();
    if n_kept == vf.len() || n_kept <= 1 {
        return Vec::new();
    }
    let kept: Vec<usize> = vf.iter().copied().filter(|&f| !remove[f]).collect();
    // Group kept faces around v into fans joined through edges at v.
    let mut fan: HashMap<usize, usize> = HashMap::new();
    let mut n_fans = 0;
    for &seed in &kept {
        if fan.contains_key(&seed) {
            continue;
        }
        fan.insert(seed, n_fans);
        let mut stack = vec![seed];
        while let Some(f) = stack.pop() {
            for &w in faces[f].iter().filter(|&&w| w != v) {
                if let Some(e) = topo.find_edge(v, w) {
                    for &g in &topo.edges()[e].faces {
                        if !remove[g] && !fan.contains_key(&g) {
                            fan.insert(g, n_fans);
                            stack.push(g);
                        }
                    }
                }
            }
        }
        n_fans += 1;
    }
    if n_fans <= 1 {
        return Vec::new();
    }
    let mut size = vec![0usize; n_fans];
    for &id in fan.values() {
        size[id] += 1;
    }
    let biggest = (0..n_fans).max_by_key(|&i| size[i]).unwrap();
    let mut off: Vec<usize> = fan
        .iter()
        .filter(|&(&f, &id)| id != biggest && faces[f].iter().all(|&w| !protected[w]))
        .map(|(&f, _)| f)
        .collect();
    off.sort_unstable();
    off
}

/// Keeps only the largest fan at every vertex, in vertex order ([`off_fan_faces`]), each
/// vertex seeing the removals before it: only corners of removed faces can hold several fans,
/// so only those are looked at, in a queue by vertex index to which a removal adds its later
/// corners. The sweep over every vertex, vertex for vertex. Returns whether anything changed.
fn fix_fans_near(topo: &Topology, cut: &mut Cut, protected: &[bool], near: &mut Near) -> bool {
    let faces = topo.faces();
    let mut queue = Ascending::new(&mut near.vertex_queued);
    for &r in &cut.list {
        for &w in &faces[r] {
            queue.push(w);
        }
    }
    let mut changed = false;
    while let Some(v) = queue.pop() {
        for f in off_fan_faces(topo, &cut.remove, protected, v) {
            cut.take(f);
            changed = true;
            for &w in &faces[f] {
                if w > v {
                    queue.push(w);
                }
            }
        }
    }
    changed
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Mesh;
    use crate::mesh::holes::classify::geodesic_distance;
    use crate::mesh::holes::testmesh;

    /// The cut as it was computed before the rounds looked near the cut only: every round labels
    /// every kept face, tests every face for an ear and every vertex for fans, in index order.
    fn stump_faces_sweeping(
        topo: &Topology,
        phi: &[f64],
        level: f64,
        loop_vertices: &[usize],
        protected: &[bool],
    ) -> Result<Vec<bool>, CutError> {
        let mut cut = flood_below(topo, phi, level, loop_vertices, protected);
        for _ in 0..100 {
            let mut changed = absorb_islands(topo, &mut cut, protected, level)?;
            changed |= sweep_ears(topo, &mut cut, protected);
            changed |= sweep_fans(topo, &mut cut, protected);
            if !changed {
                break;
            }
        }
        Ok(cut.remove)
    }

    /// The ears of every face in face order, as the rounds once swept them.
    fn sweep_ears(topo: &Topology, cut: &mut Cut, protected: &[bool]) -> bool {
        let mut changed = false;
        for fi in 0..topo.faces().len() {
            if is_ear(topo, &cut.remove, protected, fi) {
                cut.take(fi);
                changed = true;
            }
        }
        changed
    }

    /// The fans of every vertex in vertex order, as the rounds once swept them.
    fn sweep_fans(topo: &Topology, cut: &mut Cut, protected: &[bool]) -> bool {
        let mut changed = false;
        for v in 0..topo.n_vertices() {
            for f in off_fan_faces(topo, &cut.remove, protected, v) {
                cut.take(f);
                changed = true;
            }
        }
        changed
    }

    /// Both cuts of every hole loop of `mesh` but its two longest (the protected ends), at
    /// levels from 0.25 mm to `max_level`, on the geodesic distance from the loop and on it
    /// with up to `jitter` mm of noise per vertex (a ragged cut: islands, ears and bow-ties);
    /// returns how many of them removed faces.
    fn compare_cuts(mesh: &Mesh, max_level: f64, jitter: f64) -> usize {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let topo = Topology::build(mesh);
        let mut loops = topo.boundary_loops();
        loops.sort_by_key(|l| std::cmp::Reverse(l.len()));
        let mut protected = vec![false; mesh.n_vertices()];
        for l in &loops[..2] {
            for &v in l {
                protected[v] = true;
            }
        }
        let mut cutting = 0;
        for l in &loops[2..] {
            let exact = geodesic_distance(mesh, &topo, l);
            let noisy: Vec<f64> = exact
                .iter()
                .map(|d| d + jitter * rng.random::<f64>())
                .collect();
            for phi in [exact, noisy] {
                let mut level = 0.25;
                while level <= max_level {
                    let near = stump_faces(&topo, &phi, level, l, &protected);
                    let sweep = stump_faces_sweeping(&topo, &phi, level, l, &protected);
                    assert_eq!(near, sweep, "level {level} mm");
                    if near.as_ref().is_ok_and(|r| r.iter().any(|&x| x)) {
                        cutting += 1;
                    }
                    level *= 1.3;
                }
            }
        }
        cutting
    }

    /// Each round near the cut against its sweep, from the same random cuts: from sparse ones
    /// (small islands, ears, bow-ties) to ones that leave only small pieces (every piece
    /// finishes; equal sizes), with some protected vertices (pieces that would split off an
    /// end).
    #[test]
    fn each_round_near_the_cut_is_its_sweep() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (tube, _) = testmesh::cylinder_with_side_tube(10.0, 60.0, 3.0, 8.0);
        let aorta = crate::synth::generate(&crate::synth::SynthOptions {
            target_faces: 10_000,
            ..crate::synth::SynthOptions::with_seed(2)
        })
        .unwrap()
        .mesh;
        let (mut splits, mut islands, mut changes) = (0, 0, [0, 0]);
        for mesh in [&tube, &aorta] {
            let topo = Topology::build(mesh);
            assert!(joined(&topo));
            for round in 0..60 {
                let density = [0.02, 0.1, 0.3, 0.5, 0.7, 0.9][round % 6];
                let mut cut = Cut::new(mesh.n_faces());
                for f in 0..mesh.n_faces() {
                    if rng.random::<f64>() < density {
                        cut.take(f);
                    }
                }
                let p_protected = if round % 2 == 0 { 0.0 } else { 0.002 };
                let protected: Vec<bool> = (0..mesh.n_vertices())
                    .map(|_| rng.random::<f64>() < p_protected)
                    .collect();
                let mut near = Near::new(mesh.n_faces(), mesh.n_vertices());

                let mut a = Cut {
                    remove: cut.remove.clone(),
                    list: cut.list.clone(),
                };
                let mut b = Cut {
                    remove: cut.remove.clone(),
                    list: cut.list.clone(),
                };
                let got = absorb_islands_near(&topo, &mut a, &protected, 1.0, &mut near);
                let want = absorb_islands(&topo, &mut b, &protected, 1.0);
                assert_eq!(got, want, "islands, round {round}");
                if want.is_ok() {
                    assert_eq!(a.remove, b.remove, "islands, round {round}");
                    islands += usize::from(want == Ok(true));
                } else {
                    splits += 1;
                }
                assert!(near.label.iter().all(|&l| l == usize::MAX));

                // Ears, then fans: each near round against its sweep.
                type NearRound = fn(&Topology, &mut Cut, &[bool], &mut Near) -> bool;
                type SweepRound = fn(&Topology, &mut Cut, &[bool]) -> bool;
                let rounds: [(NearRound, SweepRound); 2] =
                    [(trim_ears_near, sweep_ears), (fix_fans_near, sweep_fans)];
                for (k, (near_round, sweep_round)) in rounds.into_iter().enumerate() {
                    let (mut a, mut b) = (cut.clone(), cut.clone());
                    let got = (near_round(&topo, &mut a, &protected, &mut near), a.remove);
                    let want = (sweep_round(&topo, &mut b, &protected), b.remove);
                    changes[k] += usize::from(want.0);
                    assert_eq!(got, want, "round kind {k}, round {round}");
                }
                assert!(near.face_queued.iter().all(|&q| !q));
                assert!(near.vertex_queued.iter().all(|&q| !q));
            }
        }
        assert!(
            splits > 5 && islands > 20 && changes[0] > 20 && changes[1] > 20,
            "{splits} {islands} {changes:?}"
        );
    }

    /// The rounds near the cut remove the same faces as the sweeps over the whole mesh (or fail
    /// alike), at every level: on a cylinder with a side tube, on it twice (not joined through
    /// edges, where the islands are looked for over every face), and on synthetic aortas with
    /// their coronary stumps and punched holes.
    #[test]
    fn cuts_near_the_cut_are_the_sweeps() {
        let (m, _) = testmesh::cylinder_with_side_tube(10.0, 60.0, 3.0, 8.0);
        assert!(compare_cuts(&m, 40.0, 3.0) > 5);
        let (v, f) = m.clone().into_parts();
        let n = v.len();
        let mut v2 = v.clone();
        v2.extend(v.iter().map(|p| [p[0] + 100.0, p[1], p[2]]));
        let mut f2 = f.clone();
        f2.extend(f.iter().map(|t| t.map(|i| i + n)));
        let twice = Mesh::new(v2, f2).unwrap();
        assert!(!joined(&Topology::build(&twice)));
        assert!(compare_cuts(&twice, 40.0, 3.0) > 5);
        for seed in 1..=3 {
            let case = crate::synth::generate(&crate::synth::SynthOptions {
                target_faces: 20_000,
                ..crate::synth::SynthOptions::with_seed(seed)
            })
            .unwrap();
            assert!(compare_cuts(&case.mesh, 30.0, 2.0) > 5, "seed {seed}");
        }
    }

    #[test]
    fn cut_leaves_one_manifold_piece_with_one_new_loop() {
        let (m, tube) = testmesh::cylinder_with_side_tube(10.0, 60.0, 3.0, 8.0);
        let topo = Topology::build(&m);
        let phi = geodesic_distance(&m, &topo, &tube.stump_loop);
        let loops = topo.boundary_loops();
        let mut protected = vec![false; m.n_vertices()];
        for l in loops.iter().filter(|l| !l.contains(&tube.stump_loop[0])) {
            for &v in l {
                protected[v] = true;
            }
        }
        let remove = stump_faces(&topo, &phi, 11.0, &tube.stump_loop, &protected).unwrap();
        let kept: Vec<Face> = (0..m.n_faces())
            .filter(|&f| !remove[f])
            .map(|f| m.faces()[f])
            .collect();
        let cut = testmesh::compact(m.vertices(), &kept);
        let t = Topology::build(&cut);
        assert_eq!(t.face_components().1, 1);
        assert!(t.non_manifold_vertices().is_empty());
        assert_eq!(
            t.boundary_loops().len(),
            3,
            "two ends and the flattened hole"
        );
        // Nothing of the tube (x > 10.2) is left.
        assert!(cut.vertices().iter().all(|p| p[0] < 10.2));
    }
}
