//! Cutting a tube open along its generatrix into a topological disk, and mapping the disk's four
//! sides to the unit square by arc length (paper 3.2.3, Figure 14).

use std::collections::HashMap;

use crate::mesh::geodesic::Generatrix;
use crate::mesh::{Face, Mesh, Point3, Topology, vec3};

/// Why a tube could not be cut open.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CutError {
    #[error(
        "the {which} loop does not follow boundary edges of the mesh; pass a loop from \
         Topology::boundary_loops"
    )]
    NotALoop { which: &'static str },
    #[error("the generatrix must start on the bottom loop and end on the top loop")]
    PathEnds,
    #[error(
        "the generatrix has fewer than two vertices or repeats a vertex; trace it with \
         mesh::geodesic::generatrix"
    )]
    PathNotSimple,
    #[error("vertices {a} and {b} are consecutive on the generatrix but share no edge")]
    PathEdgeMissing { a: usize, b: usize },
    #[error(
        "the faces around generatrix vertex {vertex} do not split into two fans; the mesh is \
         non-manifold or inconsistently oriented there (run repair)"
    )]
    FanSplit { vertex: usize },
    #[error("cutting did not give a disk ({loops} boundary loops, Euler characteristic {euler})")]
    NotADisk { loops: usize, euler: i64 },
}

/// A tube cut open along its generatrix: a disk whose boundary is bottom loop, cut side at u = 1,
/// top loop, cut side at u = 0 (counter-clockwise in the parameter square).
#[derive(Debug, Clone)]
pub struct CutDisk {
    /// The cut mesh: the tube's vertices, then one copy of each generatrix vertex (the u = 1 side),
    /// then the midpoints of edges split by `split_dividing_edges`. Faces keep the tube's winding.
    pub mesh: Mesh,
    /// Per cut-mesh vertex: the tube vertex it copies, or `None` for an inserted midpoint.
    pub source: Vec<Option<usize>>,
    /// Per cut-mesh vertex: its (u, v) on the border of the unit square, `None` for interior ones.
    pub boundary_uv: Vec<Option<[f64; 2]>>,
    /// Number of edges split so that no interior edge joins two vertices of one side.
    pub split_edges: usize,
}

/// Cuts `mesh` along `cut` and pins the border to the unit square by arc length: bottom loop to
/// v = 0 (u from 0 at B increasing along the loop's winding), top loop to v = 1, the cut's two
/// copies to u = 0 and u = 1 with v = arc length along the cut. With faces counter-clockwise seen
/// from outside (the loops' winding), this orientation makes the parameter triangles
/// counter-clockwise too.
///
/// The face fans around each cut vertex are split by which side of the directed cut B -> C they lie
/// on: faces on the right keep the tube's vertex (u = 0), faces on the left get the copy (u = 1).
pub fn cut_open(
    mesh: &Mesh,
    topo: &Topology,
    bottom_loop: &[usize],
    top_loop: &[usize],
    cut: &Generatrix,
) -> Result<CutDisk, CutError> {
    cut_open_with(mesh, topo, bottom_loop, top_loop, cut, false)
}

/// [`cut_open`]; with `smooth_cut`, v along the cut is the arc length of the cut smoothed
/// ([`smoothed_path`]) rather than of its zigzag along the edges, whose share of the length
/// varies along the cut with the meshing (by a few per cent, a millimetre at mid-height).
pub fn cut_open_with(
    mesh: &Mesh,
    topo: &Topology,
    bottom_loop: &[usize],
    top_loop: &[usize],
    cut: &Generatrix,
    smooth_cut: bool,
) -> Result<CutDisk, CutError> {
    let n = mesh.n_vertices();
    let path = &cut.path;
    let m = path.len();
    if m < 2 || path.iter().any(|&v| v >= n) {
        return Err(CutError::PathNotSimple);
    }
    let mut pos = vec![usize::MAX; n];
    for (i, &v) in path.iter().enumerate() {
        if pos[v] != usize::MAX {
            return Err(CutError::PathNotSimple);
        }
        pos[v] = i;
    }
    if !bottom_loop.contains(&path[0]) || !top_loop.contains(&path[m - 1]) {
        return Err(CutError::PathEnds);
    }
    // Directed half-edges a -> b of every face.
    let mut half: HashMap<(usize, usize), usize> = HashMap::with_capacity(mesh.n_faces() * 3);
    for (fi, f) in mesh.faces().iter().enumerate() {
        for k in 0..3 {
            half.insert((f[k], f[(k + 1) % 3]), fi);
        }
    }
    let bottom =
        wound_from(bottom_loop, path[0], &half).ok_or(CutError::NotALoop { which: "bottom" })?;
    let top =
        wound_from(top_loop, path[m - 1], &half).ok_or(CutError::NotALoop { which: "top" })?;
    if bottom.is_empty() || top.is_empty() {
        return Err(CutError::PathEnds);
    }

    // Split the fan around each cut vertex: faces left of the cut take the copy n + i of path[i].
    let mut faces: Vec<Face> = mesh.faces().to_vec();
    for i in 0..m {
        let v = path[i];
        // Right of the directed edge a -> b is the face holding b -> a.
        let right_seed = if i + 1 < m {
            half.get(&(path[i + 1], v))
        } else {
            half.get(&(v, path[i - 1]))
        }
        .copied()
        .ok_or(CutError::PathEdgeMissing {
            a: v,
            b: path[if i + 1 < m { i + 1 } else { i - 1 }],
        })?;
        let fan = topo.vertex_faces(v);
        let mut right = vec![false; fan.len()];
        let mut stack = vec![fan.iter().position(|&f| f == right_seed).unwrap()];
        right[stack[0]] = true;
        while let Some(k) = stack.pop() {
            let f = mesh.faces()[fan[k]];
            for &w in f.iter().filter(|&&w| w != v) {
                if pos[w] != usize::MAX && pos[w].abs_diff(i) == 1 {
                    continue; // never cross the cut
                }
                for (j, &g) in fan.iter().enumerate() {
                    if !right[j] && mesh.faces()[g].contains(&w) {
                        right[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        // Both path edges at an inner vertex must have their right face on the right, their left
        // face on the left; the end vertices need a non-empty left side.
        let mut expect = Vec::new();
        if i > 0 {
            expect.push((half.get(&(v, path[i - 1])), true));
            expect.push((half.get(&(path[i - 1], v)), false));
        }
        if i + 1 < m {
            expect.push((half.get(&(path[i + 1], v)), true));
            expect.push((half.get(&(v, path[i + 1])), false));
        }
        for (face, want_right) in expect {
            let f = face.copied().ok_or(CutError::FanSplit { vertex: v })?;
            let k = fan.iter().position(|&g| g == f).unwrap();
            if right[k] != want_right {
                return Err(CutError::FanSplit { vertex: v });
            }
        }
        for (k, &f) in fan.iter().enumerate() {
            if !right[k] {
                for c in faces[f].iter_mut() {
                    if *c == v {
                        *c = n + i;
                    }
                }
            }
        }
    }
    // The bottom loop must leave B on the right (kept) side and the top loop leave C on the left
    // (copied) side; otherwise the winding and the cut disagree.
    let first_face = |lp: &[usize]| half[&(lp[0], lp[1 % lp.len()])];
    if faces[first_face(&bottom)].contains(&(n)) || !faces[first_face(&top)].contains(&(n + m - 1))
    {
        return Err(CutError::FanSplit { vertex: path[0] });
    }

    let p = mesh.vertices();
    let mut vertices: Vec<Point3> = p.to_vec();
    vertices.extend(path.iter().map(|&v| p[v]));
    let mut source: Vec<Option<usize>> = (0..n).map(Some).collect();
    source.extend(path.iter().map(|&v| Some(v)));
    let mut uv: Vec<Option<[f64; 2]>> = vec![None; n + m];
    // Vertices no face uses take no part in the embedding; pinning them keeps the system regular.
    for (v, slot) in uv.iter_mut().enumerate().take(n) {
        if topo.vertex_faces(v).is_empty() {
            *slot = Some([0.0, 0.0]);
        }
    }
    for (k, s) in arc_fractions(p, &bottom, true).into_iter().enumerate() {
        uv[bottom[k]] = Some([s, 0.0]);
    }
    for (k, s) in arc_fractions(p, &top, true).into_iter().enumerate() {
        uv[top[k]] = Some([1.0 - s, 1.0]);
    }
    let along = if smooth_cut {
        let q = smoothed_path(p, path);
        arc_fractions(&q, &(0..q.len()).collect::<Vec<_>>(), false)
    } else {
        arc_fractions(p, path, false)
    };
    for (i, s) in along.into_iter().enumerate() {
        uv[path[i]] = Some([0.0, s]);
        uv[n + i] = Some([1.0, s]);
    }
    // Corners exactly, whatever rounding the sums made.
    uv[path[0]] = Some([0.0, 0.0]);
    uv[n] = Some([1.0, 0.0]);
    uv[path[m - 1]] = Some([0.0, 1.0]);
    uv[n + m - 1] = Some([1.0, 1.0]);

    let cut_mesh = Mesh::new(vertices, faces).expect("cutting keeps indices in range");
    let mut disk = CutDisk {
        mesh: cut_mesh,
        source,
        boundary_uv: uv,
        split_edges: 0,
    };
    split_dividing_edges(&mut disk);
    let t = disk.mesh.topology();
    let loops = t.boundary_loops().len();
    let used = (0..disk.mesh.n_vertices())
        .filter(|&v| !t.vertex_faces(v).is_empty())
        .count() as i64;
    let euler = used - t.edges().len() as i64 + disk.mesh.n_faces() as i64;
    if loops != 1 || euler != 1 {
        return Err(CutError::NotADisk { loops, euler });
    }
    Ok(disk)
}

/// The loop rotated to start at `start` and following the faces' winding (reversed if given
/// backwards), or `None` when `start` is not on it or it does not follow boundary half-edges.
fn wound_from(
    lp: &[usize],
    start: usize,
    half: &HashMap<(usize, usize), usize>,
) -> Option<Vec<usize>> {
    let k = lp.iter().position(|&v| v == start)?;
    let mut out: Vec<usize> = lp[k..].iter().chain(&lp[..k]).copied().collect();
    let is_wound = |l: &[usize]| {
        (0..l.len()).all(|i| {
            let (a, b) = (l[i], l[(i + 1) % l.len()]);
            half.contains_key(&(a, b)) && !half.contains_key(&(b, a))
        })
    };
    if is_wound(&out) {
        return Some(out);
    }
    out[1..].reverse();
    is_wound(&out).then_some(out)
}

/// The path's points after 20 passes of the (1, 2, 1) / 4 filter, ends fixed: the zigzag along
/// the edges (a few vertices' wavelength) is gone, a bend of the tube (tens of vertices) stays.
fn smoothed_path(p: &[Point3], path: &[usize]) -> Vec<Point3> {
    let mut q: Vec<Point3> = path.iter().map(|&v| p[v]).collect();
    let n = q.len();
    if n < 3 {
        return q;
    }
    let mut next = q.clone();
    for _ in 0..20 {
        for k in 1..n - 1 {
            next[k] = vec3::scale(
                vec3::add(vec3::add(q[k - 1], vec3::scale(q[k], 2.0)), q[k + 1]),
                0.25,
            );
        }
        std::mem::swap(&mut q, &mut next);
    }
    q
}

/// Cumulative arc length at each vertex of a polyline divided by its total (closed: including the
/// edge back to the start), so the values run from 0 (first vertex) towards 1.
fn arc_fractions(p: &[Point3], chain: &[usize], closed: bool) -> Vec<f64> {
    let mut s = Vec::with_capacity(chain.len());
    let mut acc = 0.0;
    for k in 0..chain.len() {
        s.push(acc);
        if k + 1 < chain.len() {
            acc += vec3::dist(p[chain[k]], p[chain[k + 1]]);
        }
    }
    if closed {
        acc += vec3::dist(p[chain[chain.len() - 1]], p[chain[0]]);
    }
    if acc > 0.0 {
        for x in &mut s {
            *x /= acc;
        }
    }
    s
}

/// Which straight sides of the square a border point lies on (bit 0: u = 0, 1: u = 1, 2: v = 0,
/// 3: v = 1); corners lie on two.
fn sides(uv: [f64; 2]) -> u8 {
    (uv[0] == 0.0) as u8
        | ((uv[0] == 1.0) as u8) << 1
        | ((uv[1] == 0.0) as u8) << 2
        | ((uv[1] == 1.0) as u8) << 3
}

/// Splits at its midpoint every interior edge whose two ends lie on one straight side of the
/// square (a "dividing edge", e.g. an ear triangle on a loop). Such an edge would give a triangle
/// with three collinear corners, which no convex-combination embedding can unflip (Floater's
/// theorem needs no such edge). The midpoint lies on the surface, so the shape is unchanged.
///
/// Edges are split in passes, each pass taking dividing edges whose faces are all distinct, until
/// none is left (a split never creates a new one: the midpoint is interior).
pub fn split_dividing_edges(disk: &mut CutDisk) {
    loop {
        let topo = disk.mesh.topology();
        let mut touched = vec![false; disk.mesh.n_faces()];
        let mut batch = Vec::new();
        for e in topo.edges() {
            let dividing = e.faces.len() == 2
                && match (disk.boundary_uv[e.v[0]], disk.boundary_uv[e.v[1]]) {
                    (Some(a), Some(b)) => sides(a) & sides(b) != 0,
                    _ => false,
                };
            if dividing && e.faces.iter().all(|&f| !touched[f]) {
                e.faces.iter().for_each(|&f| touched[f] = true);
                batch.push(e.clone());
            }
        }
        if batch.is_empty() {
            return;
        }
        let (mut vertices, mut faces) = disk.mesh.clone().into_parts();
        for e in batch {
            let [a, b] = e.v;
            let mid = vertices.len();
            vertices.push(vec3::scale(vec3::add(vertices[a], vertices[b]), 0.5));
            for &fi in &e.faces {
                let f = faces[fi];
                // Read the face as (x, y, c) with {x, y} = {a, b}, keeping its winding.
                let k = (0..3)
                    .find(|&k| f[k] != a && f[k] != b)
                    .expect("a non-degenerate face has a third vertex");
                let (x, y, c) = (f[(k + 1) % 3], f[(k + 2) % 3], f[k]);
                faces[fi] = [x, mid, c];
                faces.push([mid, y, c]);
            }
            disk.source.push(None);
            disk.boundary_uv.push(None);
            disk.split_edges += 1;
        }
        disk.mesh = Mesh::new(vertices, faces).expect("splitting keeps indices in range");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::geodesic::generatrix;
    use crate::param::fixtures::cylinder;

    fn loops(mesh: &Mesh, topo: &Topology) -> (Vec<usize>, Vec<usize>) {
        let l = topo.boundary_loops();
        assert_eq!(l.len(), 2);
        let z = |lp: &Vec<usize>| mesh.vertices()[lp[0]][2];
        if z(&l[0]) < z(&l[1]) {
            (l[0].clone(), l[1].clone())
        } else {
            (l[1].clone(), l[0].clone())
        }
    }

    /// Cuts `mesh` through `seed` and checks the disk: one boundary loop, pinned exactly on the
    /// border of the square, counter-clockwise in (u, v), interior vertices free.
    fn check(mesh: &Mesh, seed: usize) -> CutDisk {
        let topo = Topology::build(mesh);
        let (bottom, top) = loops(mesh, &topo);
        let g = generatrix(mesh, &topo, &bottom, &top, seed).unwrap();
        let disk = cut_open(mesh, &topo, &bottom, &top, &g).unwrap();
        let n = mesh.n_vertices();
        assert_eq!(disk.mesh.n_vertices(), n + g.path.len() + disk.split_edges);
        assert_eq!(disk.mesh.n_faces(), mesh.n_faces() + 2 * disk.split_edges);
        let t = Topology::build(&disk.mesh);
        let border = &t.boundary_loops()[0];
        assert_eq!(
            border.len(),
            bottom.len() + top.len() + 2 * g.path.len() - 2
        );
        for v in 0..disk.mesh.n_vertices() {
            assert_eq!(disk.boundary_uv[v].is_some(), t.is_boundary_vertex(v));
        }
        let uv: Vec<[f64; 2]> = border
            .iter()
            .map(|&v| disk.boundary_uv[v].unwrap())
            .collect();
        assert!(
            uv.iter().all(|q| sides(*q) != 0),
            "every border vertex on a side"
        );
        let twice_area: f64 = (0..uv.len())
            .map(|k| {
                let (a, b) = (uv[k], uv[(k + 1) % uv.len()]);
                a[0] * b[1] - b[0] * a[1]
            })
            .sum();
        assert!(
            (twice_area - 2.0).abs() < 1e-12,
            "border is the CCW unit square"
        );
        assert_eq!(disk.boundary_uv[g.bottom()], Some([0.0, 0.0]));
        assert_eq!(disk.boundary_uv[n], Some([1.0, 0.0]));
        assert_eq!(disk.boundary_uv[n + g.path.len() - 1], Some([1.0, 1.0]));
        assert_eq!(disk.boundary_uv[g.top()], Some([0.0, 1.0]));
        disk
    }

    #[test]
    fn cylinder_cuts_into_a_square_by_arc_length() {
        let mesh = cylinder(10.0, 40.0, 40, 11);
        let disk = check(&mesh, 5 * 40 + 9);
        assert_eq!(disk.split_edges, 0);
        // Bottom ring: u from the cut, evenly spaced; cut: v = z / L.
        for i in 0..40 {
            let u = disk.boundary_uv[(9 + i) % 40].unwrap();
            assert!((u[0] - i as f64 / 40.0).abs() < 1e-12 && u[1] == 0.0);
        }
        for j in 0..11 {
            let q = disk.boundary_uv[j * 40 + 9].unwrap();
            assert!(q[0] == 0.0 && (q[1] - j as f64 / 10.0).abs() < 1e-12);
        }
    }

    #[test]
    fn ear_triangle_on_a_loop_is_split() {
        // An extra bottom vertex between ring vertices 3 and 4, below the ring: face (4, 3, x)
        // has all three corners on the bottom loop, so edge 3-4 becomes a dividing edge.
        let mesh = cylinder(10.0, 40.0, 24, 9);
        let (mut v, mut f) = mesh.into_parts();
        let x = v.len();
        let mid = vec3::scale(vec3::add(v[3], v[4]), 0.5);
        v.push([mid[0], mid[1], -1.0]);
        f.push([4, 3, x]);
        let mesh = Mesh::new(v, f).unwrap();
        let disk = check(&mesh, 4 * 24 + 15);
        assert_eq!(disk.split_edges, 1);
        let t = Topology::build(&disk.mesh);
        for e in t.edges().iter().filter(|e| e.faces.len() == 2) {
            if let (Some(a), Some(b)) = (disk.boundary_uv[e.v[0]], disk.boundary_uv[e.v[1]]) {
                assert_eq!(sides(a) & sides(b), 0, "dividing edge {:?} left", e.v);
            }
        }
    }

    #[test]
    fn a_path_that_is_not_on_the_loops_is_refused() {
        let mesh = cylinder(10.0, 40.0, 12, 5);
        let topo = Topology::build(&mesh);
        let (bottom, top) = loops(&mesh, &topo);
        let bad = Generatrix {
            path: vec![12, 24, 36],
            seed_index: 1,
            length: 20.0,
        };
        assert_eq!(
            cut_open(&mesh, &topo, &bottom, &top, &bad).unwrap_err(),
            CutError::PathEnds
        );
        let repeated = Generatrix {
            path: vec![0, 12, 0],
            seed_index: 1,
            length: 20.0,
        };
        assert_eq!(
            cut_open(&mesh, &topo, &bottom, &top, &repeated).unwrap_err(),
            CutError::PathNotSimple
        );
    }
}
