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
pub fn stump_faces(
    topo: &Topology,
    phi: &[f64],
    level: f64,
    loop_vertices: &[usize],
    protected: &[bool],
) -> Result<Vec<bool>, CutError> {
    let faces = topo.faces();
    let n_f = faces.len();
    let below = |f: &Face| {
        f.iter().all(|&v| !protected[v]) && f.iter().map(|&v| phi[v]).sum::<f64>() / 3.0 < level
    };
    let across = Across::new(topo);
    // Flood from the loop's faces through edges, within the faces below the level.
    let mut remove = vec![false; n_f];
    let mut stack: Vec<usize> = loop_vertices
        .iter()
        .flat_map(|&v| topo.vertex_faces(v).iter().copied())
        .filter(|&fi| below(&faces[fi]))
        .collect();
    for &fi in &stack {
        remove[fi] = true;
    }
    while let Some(fi) = stack.pop() {
        for &g in across.of(fi) {
            if !remove[g] && below(&faces[g]) {
                remove[g] = true;
                stack.push(g);
            }
        }
    }
    // Loop until the kept part is one piece and manifold at every vertex on the cut.
    for _ in 0..100 {
        let mut changed = absorb_islands(topo, &across, &mut remove, protected, level)?;
        changed |= trim_ears(topo, &mut remove, protected);
        changed |= fix_fans(topo, &mut remove, protected);
        if !changed {
            break;
        }
    }
    Ok(remove)
}

/// The faces across face `fi`'s sides, side by side (`Topology::face_edges`: no edge search).
fn edge_neighbours(topo: &Topology, fi: usize) -> impl Iterator<Item = usize> + '_ {
    topo.face_edges(fi).into_iter().flat_map(move |e| {
        e.into_iter()
            .flat_map(move |e| topo.edges()[e].faces.iter().copied())
            .filter(move |&g| g != fi)
    })
}

/// [`edge_neighbours`] of every face, listed once in one array (the flood and the island
/// labelling walk them many times per cut): the same faces in the same order.
struct Across {
    start: Vec<usize>,
    faces: Vec<usize>,
}

impl Across {
    fn new(topo: &Topology) -> Self {
        let n_f = topo.faces().len();
        let mut start = Vec::with_capacity(n_f + 1);
        let mut faces = Vec::with_capacity(3 * n_f);
        start.push(0);
        for fi in 0..n_f {
            faces.extend(edge_neighbours(topo, fi));
            start.push(faces.len());
        }
        Self { start, faces }
    }

    fn of(&self, fi: usize) -> &[usize] {
        &self.faces[self.start[fi]..self.start[fi + 1]]
    }
}

/// Kept faces in pieces other than the largest become removed (they were cut loose inside the
/// stump); a loose piece with a tube end on it is an error instead.
fn absorb_islands(
    topo: &Topology,
    across: &Across,
    remove: &mut [bool],
    protected: &[bool],
    level: f64,
) -> Result<bool, CutError> {
    let n_f = remove.len();
    let mut label = vec![usize::MAX; n_f];
    let mut sizes = Vec::new();
    for seed in 0..n_f {
        if remove[seed] || label[seed] != usize::MAX {
            continue;
        }
        let id = sizes.len();
        let mut size = 0;
        let mut stack = vec![seed];
        label[seed] = id;
        while let Some(fi) = stack.pop() {
            size += 1;
            for &g in across.of(fi) {
                if !remove[g] && label[g] == usize::MAX {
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
            remove[fi] = true;
        }
    }
    Ok(true)
}

/// Removes kept faces that stick out into the cut (two or three of their edges open onto it):
/// a level cut through triangles leaves such teeth, and a sawtooth seam fixed in place would
/// crease the faired patch.
fn trim_ears(topo: &Topology, remove: &mut [bool], protected: &[bool]) -> bool {
    let faces = topo.faces();
    let mut changed = false;
    for fi in 0..faces.len() {
        if remove[fi] || faces[fi].iter().any(|&v| protected[v]) {
            continue;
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
        if touches_cut && open >= 2 {
            remove[fi] = true;
            changed = true;
        }
    }
    changed
}

/// At a vertex where the kept faces form several fans (a bow-tie after the cut), keeps only the
/// largest fan. Returns whether anything changed.
fn fix_fans(topo: &Topology, remove: &mut [bool], protected: &[bool]) -> bool {
    let faces = topo.faces();
    let mut changed = false;
    for v in 0..topo.n_vertices() {
        let vf = topo.vertex_faces(v);
        // Counted first: this runs on every vertex, and most keep all their faces.
        let n_kept = vf.iter().filter(|&&f| !remove[f]).count();
        if n_kept == vf.len() || n_kept <= 1 {
            continue;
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
            continue;
        }
        let mut size = vec![0usize; n_fans];
        for &id in fan.values() {
            size[id] += 1;
        }
        let biggest = (0..n_fans).max_by_key(|&i| size[i]).unwrap();
        for (&f, &id) in &fan {
            if id != biggest && faces[f].iter().all(|&w| !protected[w]) {
                remove[f] = true;
                changed = true;
            }
        }
    }
    changed
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::holes::classify::geodesic_distance;
    use crate::mesh::holes::testmesh;

    /// The flat lists are `edge_neighbours`, face by face, on a mesh with boundaries and a
    /// degenerate face.
    #[test]
    fn across_lists_the_edge_neighbours() {
        let (m, _) = testmesh::cylinder_with_side_tube(10.0, 60.0, 3.0, 8.0);
        let (v, mut f) = m.into_parts();
        f.push([f[0][0], f[0][0], f[0][1]]);
        let topo = Topology::from_faces(v.len(), &f);
        let across = Across::new(&topo);
        for fi in 0..f.len() {
            let want: Vec<usize> = edge_neighbours(&topo, fi).collect();
            assert_eq!(across.of(fi), &want[..]);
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
