//! Mesh repair (SPEC 1.2 stage 1): merge duplicate vertices, drop degenerate, duplicate and
//! non-manifold faces, keep the largest component, make the winding coherent and outward.
//!
//! Every step only removes, re-indexes or re-winds: no kept vertex moves (a merged vertex takes
//! the position of the one it merges into), so what the report counts is exactly what changed.

use std::collections::{HashMap, HashSet};

use super::report::{self, is_degenerate};
use super::{Face, Mesh, MeshError, Point3, Topology, vec3};

/// What repair may do. Defaults: exact merging, every fix on.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct RepairOptions {
    /// Vertices within this distance (mm) of an earlier kept vertex are merged into it; 0 merges
    /// only exact positional duplicates.
    pub merge_tolerance: f64,
    /// Drop every face-connected component but the one of largest area.
    pub keep_largest_component: bool,
    /// Drop faces so no edge has more than two (see [`repair`] for the rule).
    pub resolve_non_manifold_edges: bool,
    /// Give each further fan of a bow-tie vertex its own copy of the vertex. The copies sit at the
    /// same position, so a report of the result counts them as exact duplicates.
    pub split_non_manifold_vertices: bool,
    /// Flip faces to agree with their neighbours, then turn each component outward.
    pub orient: bool,
}

impl Default for RepairOptions {
    fn default() -> Self {
        Self {
            merge_tolerance: 0.0,
            keep_largest_component: true,
            resolve_non_manifold_edges: true,
            split_non_manifold_vertices: true,
            orient: true,
        }
    }
}

/// A component repair dropped: its face count and area (mm^2).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DroppedComponent {
    pub faces: usize,
    pub area: f64,
}

/// What repair changed. Face counts per kind add up: `faces_before - faces_after` equals
/// `degenerate_faces + duplicate_faces + non_manifold_faces + sum of dropped_components faces`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RepairReport {
    pub vertices_before: usize,
    pub faces_before: usize,
    pub vertices_after: usize,
    pub faces_after: usize,
    /// Vertices merged into an earlier vertex (exactly equal, or within the tolerance).
    pub merged_vertices: usize,
    /// Faces with a repeated vertex (also after merging) or near-zero area
    /// ([`report::is_degenerate`]).
    pub degenerate_faces: usize,
    /// Faces on the same three vertices as an earlier face, in either winding.
    pub duplicate_faces: usize,
    /// Faces dropped so that every edge has at most two faces.
    pub non_manifold_faces: usize,
    /// Vertex copies made to split bow-tie vertices.
    pub split_vertices: usize,
    /// Components dropped, largest area first.
    pub dropped_components: Vec<DroppedComponent>,
    /// Vertices no kept face uses (isolated in the input, or left by dropped faces), removed.
    pub unreferenced_vertices: usize,
    /// Faces whose winding differs from the input's.
    pub flipped_faces: usize,
    /// Components turned over as a whole so that their normals point outward.
    pub reversed_components: usize,
    /// Components whose capped volume is too close to 0 to tell out from in (a flat sheet):
    /// left in the winding their first face gave them.
    pub unoriented_components: usize,
    /// Edges whose two faces still disagree after orienting: the surface is not orientable
    /// (a Moebius band) and no flipping can fix them.
    pub winding_conflicts: usize,
    /// Enclosed volume (mm^3) of the result with its boundary loops capped
    /// ([`report::capped_volume`]); positive when the normals point outward.
    pub capped_volume: f64,
}

/// Why repair could not produce a mesh.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RepairError {
    #[error("merge_tolerance must be a finite number >= 0 (got {value}); use 0 for exact merging")]
    InvalidTolerance { value: f64 },
    #[error(
        "merge_tolerance {value} is too small for coordinates of magnitude {extent}: below 1e-15 \
         of it; use 0 for exact merging"
    )]
    ToleranceTooSmall { value: f64, extent: f64 },
    #[error("no face is left after {stage}: the input has no usable (non-degenerate) triangles")]
    NothingLeft { stage: &'static str },
    #[error("internal: the repaired faces do not form a mesh: {0}")]
    Mesh(#[from] MeshError),
}

/// Repairs a mesh in this order:
///
/// 1. merge vertices (exact duplicates, or within `merge_tolerance` of an earlier vertex; the
///    earliest vertex of a group is kept, so vertex order is stable);
/// 2. drop degenerate faces (repeated index or near-zero area, [`report::is_degenerate`]);
/// 3. drop duplicate faces (the same three vertices as an earlier face in any order: a
///    double-sided sheet keeps its first side);
/// 4. resolve non-manifold edges: cut the mesh at every edge with more than two faces, measure
///    the area of each piece, and at each such edge keep the face of the largest piece plus the
///    largest-piece face that runs the edge the other way (so the pair can be wound coherently;
///    any face if none does), dropping the rest. That drops `k - 2` faces at an edge of `k`
///    faces, the fewest that edge needs (a face dropped for two edges counts once), and
///    sacrifices the small fins and flaps rather than the main surface; what a dropped face
///    leaves dangling goes with the component step;
/// 5. keep the largest component by area (faces connected through edges);
/// 6. split bow-tie vertices: the fan with the lowest face keeps the vertex, every other fan
///    gets a copy;
/// 7. orient: flood each component through its edges, flipping faces to agree with the face
///    they were reached from (then flipping the whole component back if that changed more than
///    half of it, to change the fewest faces), and turn each component over when its capped
///    volume ([`report::capped_volume`]: boundary loops closed by fans to their centroids) is
///    negative. The capped volume is a rule for open tubes as much as closed surfaces: for a
///    straight open tube it is the tube's volume, so positive means normals away from the axis;
/// 8. remove unreferenced vertices, keeping the order of the rest.
pub fn repair(mesh: &Mesh, options: &RepairOptions) -> Result<(Mesh, RepairReport), RepairError> {
    repair_given(mesh, None, options)
}

/// [`repair`], given the input's topology (`Topology::build(mesh)`) when the caller has built
/// it already: a mesh that merging and the face filters leave as it is needs no second build.
/// The same result.
pub fn repair_given(
    mesh: &Mesh,
    topology: Option<Topology>,
    options: &RepairOptions,
) -> Result<(Mesh, RepairReport), RepairError> {
    let tol = options.merge_tolerance;
    if !tol.is_finite() || tol < 0.0 {
        return Err(RepairError::InvalidTolerance { value: tol });
    }
    let mut vertices: Vec<Point3> = mesh.vertices().to_vec();

    // 1. Merge.
    let remap = if tol == 0.0 {
        report::first_at_same_position(&vertices)
    } else {
        merge_within(&vertices, tol)?
    };
    let merged_vertices = remap.iter().enumerate().filter(|&(i, &r)| r != i).count();
    let mut faces: Vec<Face> = mesh.faces().iter().map(|f| f.map(|v| remap[v])).collect();

    // 2. Degenerate faces.
    let before = faces.len();
    faces.retain(|&f| !is_degenerate(&vertices, f));
    let degenerate_faces = before - faces.len();
    if faces.is_empty() {
        return Err(RepairError::NothingLeft {
            stage: "dropping degenerate faces",
        });
    }

    // 3. Duplicate faces.
    let before = faces.len();
    let duplicate = repeated_faces(vertices.len(), &faces);
    let mut i = 0;
    faces.retain(|_| {
        i += 1;
        !duplicate[i - 1]
    });
    let duplicate_faces = before - faces.len();

    // One topology, rebuilt only when a step changed the faces: a clean mesh costs one build.
    let mut topo = match topology {
        Some(t) if t.n_vertices() == vertices.len() && t.faces() == &faces[..] => t,
        _ => Topology::from_faces(vertices.len(), &faces),
    };

    // 4. Non-manifold edges.
    let mut non_manifold_faces = 0;
    if options.resolve_non_manifold_edges {
        let drop = non_manifold_drops(&topo, &vertices);
        non_manifold_faces = drop.iter().filter(|&&d| d).count();
        if non_manifold_faces > 0 {
            let mut i = 0;
            faces.retain(|_| {
                i += 1;
                !drop[i - 1]
            });
            topo = Topology::from_faces(vertices.len(), &faces);
        }
    }

    // 5. Largest component.
    let mut dropped_components = Vec::new();
    if options.keep_largest_component {
        let (label, count) = topo.face_components();
        if count > 1 {
            let mut area = vec![0.0; count];
            let mut n_faces = vec![0usize; count];
            for (f, &c) in faces.iter().zip(&label) {
                area[c] += face_area(&vertices, *f);
                n_faces[c] += 1;
            }
            // Largest area; ties go to the component of the lowest face (labels follow faces).
            let keep = (0..count)
                .max_by(|&a, &b| area[a].total_cmp(&area[b]).then(b.cmp(&a)))
                .expect("count > 1");
            dropped_components = (0..count)
                .filter(|&c| c != keep)
                .map(|c| DroppedComponent {
                    faces: n_faces[c],
                    area: area[c],
                })
                .collect();
            dropped_components.sort_by(|a, b| b.area.total_cmp(&a.area));
            let mut i = 0;
            faces.retain(|_| {
                i += 1;
                label[i - 1] == keep
            });
            topo = Topology::from_faces(vertices.len(), &faces);
        }
    }

    // 6. Bow-tie vertices.
    let mut split_vertices = 0;
    if options.split_non_manifold_vertices {
        for v in topo.non_manifold_vertices() {
            let Some(fans) = topo.vertex_fans(v) else {
                continue;
            };
            for fan in &fans[1..] {
                let copy = vertices.len();
                vertices.push(vertices[v]);
                split_vertices += 1;
                for &f in fan {
                    for w in faces[f].iter_mut() {
                        if *w == v {
                            *w = copy;
                        }
                    }
                }
            }
        }
        if split_vertices > 0 {
            topo = Topology::from_faces(vertices.len(), &faces);
        }
    }

    // 7. Orientation.
    let input_faces = faces.clone();
    let mut orientation = None;
    if options.orient {
        orientation = Some(orient(&vertices, &mut faces, &topo));
    }
    let flipped_faces = faces
        .iter()
        .zip(&input_faces)
        .filter(|(a, b)| a != b)
        .count();

    // 8. Unreferenced vertices.
    let mut used = vec![false; vertices.len()];
    for f in &faces {
        for &v in f {
            used[v] = true;
        }
    }
    let unreferenced_vertices = (0..vertices.len())
        .filter(|&v| !used[v] && (v >= remap.len() || remap[v] == v))
        .count();
    let mut new_index = vec![usize::MAX; vertices.len()];
    let mut kept = Vec::with_capacity(vertices.len());
    for (v, &p) in vertices.iter().enumerate() {
        if used[v] {
            new_index[v] = kept.len();
            kept.push(p);
        }
    }
    let faces: Vec<Face> = faces.iter().map(|f| f.map(|v| new_index[v])).collect();
    let out = Mesh::new(kept, faces)?;
    // A clean mesh keeps its faces: the topology built above is the output's, for the stages
    // after repair.
    let out = if topo.n_vertices() == out.n_vertices() && topo.faces() == out.faces() {
        out.with_topology(topo)
    } else {
        out
    };
    let orientation = orientation.unwrap_or_else(|| Orientation {
        capped_volume: report::capped_volume(&out, &out.topology().boundary_loops()),
        ..Default::default()
    });

    let report = RepairReport {
        vertices_before: mesh.n_vertices(),
        faces_before: mesh.n_faces(),
        vertices_after: out.n_vertices(),
        faces_after: out.n_faces(),
        merged_vertices,
        degenerate_faces,
        duplicate_faces,
        non_manifold_faces,
        split_vertices,
        dropped_components,
        unreferenced_vertices,
        flipped_faces,
        reversed_components: orientation.reversed,
        unoriented_components: orientation.unoriented,
        winding_conflicts: orientation.conflicts,
        capped_volume: orientation.capped_volume,
    };
    Ok((out, report))
}

/// Marks every face whose vertex set an earlier face already has (the first one is kept), for
/// faces whose indices are all below `n_vertices`. The faces are bucketed by their smallest
/// vertex (a counting sort) and each small bucket sorted by the other two: linear in practice
/// and `n log n` at worst, where a hash set of the sorted triples cost several times as much
/// on a 70,000-face scan.
fn repeated_faces(n_vertices: usize, faces: &[Face]) -> Vec<bool> {
    let sorted = |f: &Face| {
        let mut k = *f;
        k.sort_unstable();
        k
    };
    if n_vertices >= u32::MAX as usize || faces.len() >= u32::MAX as usize {
        let mut seen: HashSet<[usize; 3]> = HashSet::with_capacity(faces.len());
        return faces.iter().map(|f| !seen.insert(sorted(f))).collect();
    }
    let mut start = vec![0u32; n_vertices + 1];
    for f in faces {
        start[sorted(f)[0] + 1] += 1;
    }
    for i in 0..n_vertices {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    // (the other two vertices packed, the face): equal triples sort next to each other, the
    // earliest face first.
    let mut bucket = vec![(0u64, 0u32); faces.len()];
    for (fi, f) in faces.iter().enumerate() {
        let k = sorted(f);
        bucket[fill[k[0]] as usize] = (((k[1] as u64) << 32) | k[2] as u64, fi as u32);
        fill[k[0]] += 1;
    }
    drop(fill);
    let mut repeated = vec![false; faces.len()];
    for lo in 0..n_vertices {
        let run = &mut bucket[start[lo] as usize..start[lo + 1] as usize];
        run.sort_unstable();
        for w in run.windows(2) {
            if w[0].0 == w[1].0 {
                repeated[w[1].1 as usize] = true;
            }
        }
    }
    repeated
}

fn face_area(v: &[Point3], f: Face) -> f64 {
    vec3::triangle_area(v[f[0]], v[f[1]], v[f[2]])
}

/// For each vertex, the earliest vertex within `tol` that is itself kept (itself if none), found
/// through a hash grid of cell `tol` so each vertex checks only the 27 cells around it.
fn merge_within(vertices: &[Point3], tol: f64) -> Result<Vec<usize>, RepairError> {
    let extent = vertices
        .iter()
        .flat_map(|p| p.iter())
        .fold(0.0f64, |m, c| m.max(c.abs()));
    // Below this the cell index loses meaning (it saturates i64 and every vertex shares a cell).
    if tol < extent * 1e-15 {
        return Err(RepairError::ToleranceTooSmall { value: tol, extent });
    }
    let cell = |p: Point3| p.map(|c| (c / tol).floor() as i64);
    let mut grid: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
    let mut remap = Vec::with_capacity(vertices.len());
    for (i, &p) in vertices.iter().enumerate() {
        let c = cell(p);
        let mut target = i;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(kept) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                        for &j in kept {
                            if j < target && vec3::dist(vertices[j], p) <= tol {
                                target = j;
                            }
                        }
                    }
                }
            }
        }
        if target == i {
            grid.entry(c).or_default().push(i);
        }
        remap.push(target);
    }
    Ok(remap)
}

/// Which faces to drop so that no edge keeps more than two faces (rule in [`repair`], step 4).
fn non_manifold_drops(topo: &Topology, vertices: &[Point3]) -> Vec<bool> {
    let faces = topo.faces();
    let mut drop = vec![false; faces.len()];
    let bad = topo.non_manifold_edges();
    if bad.is_empty() {
        return drop;
    }
    // Pieces: faces joined through manifold (two-face) edges only.
    let mut piece = vec![usize::MAX; faces.len()];
    let mut piece_area = Vec::new();
    let mut stack = Vec::new();
    for seed in 0..faces.len() {
        if piece[seed] != usize::MAX {
            continue;
        }
        let id = piece_area.len();
        let mut area = 0.0;
        piece[seed] = id;
        stack.push(seed);
        while let Some(f) = stack.pop() {
            area += face_area(vertices, faces[f]);
            for e in topo.face_edges(f).into_iter().flatten() {
                if let [a, b] = topo.edges()[e].faces[..] {
                    let g = if a == f { b } else { a };
                    if piece[g] == usize::MAX {
                        piece[g] = id;
                        stack.push(g);
                    }
                }
            }
        }
        piece_area.push(area);
    }
    // Does face f run edge [lo, hi] from lo to hi?
    let forward = |f: usize, lo: usize, hi: usize| {
        let face = faces[f];
        (0..3).any(|k| face[k] == lo && face[(k + 1) % 3] == hi)
    };
    for e in bad {
        let edge = &topo.edges()[e];
        let [lo, hi] = edge.v;
        let mut ranked = edge.faces.to_vec();
        // Largest piece first, then lowest face index: deterministic.
        ranked.sort_by(|&a, &b| {
            piece_area[piece[b]]
                .total_cmp(&piece_area[piece[a]])
                .then(a.cmp(&b))
        });
        let first = ranked[0];
        let dir = forward(first, lo, hi);
        let second = ranked[1..]
            .iter()
            .copied()
            .find(|&g| forward(g, lo, hi) != dir)
            .unwrap_or(ranked[1]);
        for &g in &ranked {
            if g != first && g != second {
                drop[g] = true;
            }
        }
    }
    drop
}

#[derive(Debug, Default)]
struct Orientation {
    reversed: usize,
    unoriented: usize,
    conflicts: usize,
    capped_volume: f64,
}

/// Step 7 of [`repair`]: coherent winding per component, then outward by capped volume.
/// `topo` is the topology of `faces`; flipping faces changes no adjacency, so it stays valid.
/// Faces are not joined across non-manifold edges.
fn orient(vertices: &[Point3], faces: &mut [Face], topo: &Topology) -> Orientation {
    let n = faces.len();
    let mut flip = vec![false; n];
    let mut comp = vec![usize::MAX; n];
    let mut comp_faces: Vec<Vec<usize>> = Vec::new();
    let mut stack = Vec::new();
    // Does face f (in its stored winding) run from a to b?
    let runs = |f: &Face, a: usize, b: usize| (0..3).any(|k| f[k] == a && f[(k + 1) % 3] == b);
    for seed in 0..n {
        if comp[seed] != usize::MAX {
            continue;
        }
        let id = comp_faces.len();
        let mut members = vec![seed];
        comp[seed] = id;
        stack.push(seed);
        while let Some(f) = stack.pop() {
            for (k, e) in topo.face_edges(f).into_iter().enumerate() {
                let Some(e) = e else { continue };
                let [g0, g1] = topo.edges()[e].faces[..] else {
                    continue;
                };
                let g = if g0 == f { g1 } else { g0 };
                if comp[g] != usize::MAX {
                    continue;
                }
                let (a, b) = (faces[f][k], faces[f][(k + 1) % 3]);
                // Same stored direction on the shared edge: they disagree unless one is flipped.
                flip[g] = flip[f] ^ runs(&faces[g], a, b);
                comp[g] = id;
                members.push(g);
                stack.push(g);
            }
        }
        let n_flipped = members.iter().filter(|&&f| flip[f]).count();
        if 2 * n_flipped > members.len() {
            for &f in &members {
                flip[f] = !flip[f];
            }
        }
        comp_faces.push(members);
    }
    for (f, face) in faces.iter_mut().enumerate() {
        if flip[f] {
            face.swap(1, 2);
        }
    }

    // Outward: the capped volume of each component from the now coherent winding, as
    // `report::capped_volume` defines it. Loops are found as the vertex sets joined by boundary
    // edges (no walk needed, so the topology of the unflipped faces serves), each boundary edge
    // capped by a triangle to its loop's centroid, oriented against its face.
    let o = vertices[faces[0][0]];
    let det = |a: Point3, b: Point3, c: Point3| {
        let (a, b, c) = (vec3::sub(a, o), vec3::sub(b, o), vec3::sub(c, o));
        vec3::dot(a, vec3::cross(b, c))
    };
    let mut six_v = vec![0.0; comp_faces.len()];
    let mut scale = vec![0.0f64; comp_faces.len()];
    for (f, face) in faces.iter().enumerate() {
        let [a, b, c] = face.map(|v| vertices[v]);
        six_v[comp[f]] += det(a, b, c);
        for p in [a, b, c] {
            scale[comp[f]] = scale[comp[f]].max(vec3::dist(p, o));
        }
    }
    let boundary: Vec<usize> = (0..topo.edges().len())
        .filter(|&e| topo.is_boundary_edge(e))
        .collect();
    let mut parent: Vec<usize> = (0..vertices.len()).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for &e in &boundary {
        let [a, b] = topo.edges()[e].v;
        let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
        parent[ra.max(rb)] = ra.min(rb);
    }
    let mut sum: HashMap<usize, (Point3, usize)> = HashMap::new();
    let mut on_loop = vec![false; vertices.len()];
    for &e in &boundary {
        for v in topo.edges()[e].v {
            if !on_loop[v] {
                on_loop[v] = true;
                let s = sum.entry(root(&mut parent, v)).or_insert(([0.0; 3], 0));
                s.0 = vec3::add(s.0, vertices[v]);
                s.1 += 1;
            }
        }
    }
    for &e in &boundary {
        let edge = &topo.edges()[e];
        let f = edge.faces[0];
        let [lo, hi] = edge.v;
        // The face lies left of its own direction a -> b; the cap runs b -> a.
        let (a, b) = if runs(&faces[f], lo, hi) {
            (lo, hi)
        } else {
            (hi, lo)
        };
        let (s, count) = sum[&root(&mut parent, lo)];
        let centroid = vec3::scale(s, 1.0 / count as f64);
        six_v[comp[f]] += det(vertices[b], vertices[a], centroid);
    }
    let mut out = Orientation::default();
    for (id, members) in comp_faces.iter().enumerate() {
        // A flat sheet has capped volume at rounding level: leave it as flooded.
        if six_v[id].abs() <= 1e-9 * scale[id].powi(3) {
            out.unoriented += 1;
        } else if six_v[id] < 0.0 {
            out.reversed += 1;
            six_v[id] = -six_v[id];
            for &f in members {
                faces[f].swap(1, 2);
            }
        }
    }
    out.capped_volume = six_v.iter().sum::<f64>() / 6.0;
    // Edges whose two faces still run the same way: only a non-orientable surface has them.
    out.conflicts = topo
        .edges()
        .iter()
        .filter(|e| {
            if let [f, g] = e.faces[..] {
                let [lo, hi] = e.v;
                runs(&faces[f], lo, hi) == runs(&faces[g], lo, hi)
            } else {
                false
            }
        })
        .count();
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::report::measure;
    use crate::mesh::report::tests::{cube, frustum};

    fn run(mesh: &Mesh) -> (Mesh, RepairReport) {
        repair(mesh, &RepairOptions::default()).unwrap()
    }

    /// Every face count the report gives adds up to the change.
    fn check_accounting(r: &RepairReport) {
        let dropped: usize = r.dropped_components.iter().map(|c| c.faces).sum();
        assert_eq!(
            r.faces_before - r.faces_after,
            r.degenerate_faces + r.duplicate_faces + r.non_manifold_faces + dropped,
            "{r:?}"
        );
    }

    #[test]
    fn clean_cube_is_unchanged() {
        let m = cube(1.0);
        let (out, r) = run(&m);
        assert_eq!(out, m);
        check_accounting(&r);
        assert_eq!(
            r.flipped_faces + r.merged_vertices + r.unreferenced_vertices,
            0
        );
        assert!((r.capped_volume - 1.0).abs() < 1e-12);
    }

    #[test]
    fn exact_duplicates_merge_and_tolerance_merges_near_ones() {
        // Two triangles of a square, the second with its own copies of the shared corners.
        let v = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 0.0, 0.0],
            [1.0, 1.0, 1e-7],
            [0.0, 1.0, 0.0],
        ];
        let m = Mesh::new(v, vec![[0, 1, 2], [3, 4, 5]]).unwrap();
        let (out, r) = run(&m);
        assert_eq!(r.merged_vertices, 1);
        // Still two components (the 1e-7 offset keeps vertex 4 apart): the second is dropped.
        assert_eq!(r.dropped_components.len(), 1);
        check_accounting(&r);
        assert_eq!(out.n_faces(), 1);

        let opts = RepairOptions {
            merge_tolerance: 1e-6,
            ..Default::default()
        };
        let (out, r) = repair(&m, &opts).unwrap();
        assert_eq!(r.merged_vertices, 2);
        assert!(r.dropped_components.is_empty());
        assert_eq!((out.n_vertices(), out.n_faces()), (4, 2));
        assert_eq!(measure(&out).components, 1);
        check_accounting(&r);
    }

    #[test]
    fn degenerate_duplicate_faces_and_isolated_vertices_go() {
        let m = cube(1.0);
        let (mut v, mut f) = m.into_parts();
        v.push([9.0, 9.0, 9.0]); // 8: isolated
        v.push([0.5, 0.0, 0.0]); // 9: on edge 0-1, makes a collinear face
        f.push([0, 9, 1]); // zero area
        f.push([2, 2, 5]); // repeated index
        f.push([0, 3, 2]); // duplicate of [0, 2, 3] in the other winding
        let (out, r) = run(&Mesh::new(v, f).unwrap());
        assert_eq!(r.degenerate_faces, 2);
        assert_eq!(r.duplicate_faces, 1);
        assert_eq!(r.unreferenced_vertices, 2);
        assert_eq!(out, cube(1.0));
        check_accounting(&r);
    }

    #[test]
    fn largest_component_is_chosen_by_area_not_faces() {
        // A big square (2 faces, area 100) and a small fan (8 faces, area 1) far away.
        let mut v = vec![
            [0.0, 0.0, 0.0],
            [10.0, 0.0, 0.0],
            [10.0, 10.0, 0.0],
            [0.0, 10.0, 0.0],
        ];
        let mut f = vec![[0, 1, 2], [0, 2, 3]];
        let centre = v.len();
        v.push([50.0, 50.0, 0.0]);
        let r_fan = (1.0 / (8.0 * 0.5 * (std::f64::consts::PI / 4.0).sin())).sqrt();
        for i in 0..8 {
            let a = std::f64::consts::PI / 4.0 * i as f64;
            v.push([50.0 + r_fan * a.cos(), 50.0 + r_fan * a.sin(), 0.0]);
        }
        for i in 0..8 {
            f.push([centre, centre + 1 + i, centre + 1 + (i + 1) % 8]);
        }
        let (out, r) = run(&Mesh::new(v, f).unwrap());
        assert_eq!(out.n_faces(), 2);
        assert_eq!(r.dropped_components.len(), 1);
        assert_eq!(r.dropped_components[0].faces, 8);
        assert!((r.dropped_components[0].area - 1.0).abs() < 1e-12);
        assert_eq!(r.unreferenced_vertices, 9);
        check_accounting(&r);
    }

    #[test]
    fn scrambled_cube_winding_is_made_coherent_and_outward() {
        let (v, mut f) = cube(2.0).into_parts();
        for i in [1, 4, 5, 9] {
            f[i].swap(0, 1);
        }
        let (out, r) = run(&Mesh::new(v.clone(), f).unwrap());
        assert_eq!(r.flipped_faces, 4);
        assert_eq!(r.winding_conflicts, 0);
        assert_eq!(out.vertices(), cube(2.0).vertices());
        for (a, b) in out.faces().iter().zip(cube(2.0).faces()) {
            let rotations = [*b, [b[1], b[2], b[0]], [b[2], b[0], b[1]]];
            assert!(rotations.contains(a), "{a:?} is not wound like {b:?}");
        }
        assert!((r.capped_volume - 8.0).abs() < 1e-12);

        // Inside out as a whole: coherent already, reversed by the volume rule.
        let inside_out: Vec<Face> = cube(2.0)
            .faces()
            .iter()
            .map(|f| [f[0], f[2], f[1]])
            .collect();
        let (out, r) = run(&Mesh::new(v, inside_out).unwrap());
        assert_eq!((r.flipped_faces, r.reversed_components), (12, 1));
        assert_eq!(out, cube(2.0));
    }

    #[test]
    fn open_tube_turned_inside_out_points_away_from_its_axis_again() {
        let tube = frustum(20, 6, 3.0, 2.0, 10.0);
        let inv: Vec<Face> = tube.faces().iter().map(|f| [f[2], f[1], f[0]]).collect();
        let (out, r) = run(&Mesh::new(tube.vertices().to_vec(), inv).unwrap());
        assert_eq!(r.reversed_components, 1);
        assert!(r.capped_volume > 0.0);
        // The loop-free volume computed while orienting is the report's capped volume.
        let want = report::capped_volume(&out, &Topology::build(&out).boundary_loops());
        assert!(
            (r.capped_volume - want).abs() < 1e-9 * want,
            "{} vs {want}",
            r.capped_volume
        );
        // Every face normal points away from the z axis.
        for f in out.faces() {
            let [a, b, c] = f.map(|i| out.vertices()[i]);
            let n = vec3::triangle_normal(a, b, c);
            let mid = vec3::scale(vec3::add(vec3::add(a, b), c), 1.0 / 3.0);
            assert!(n[0] * mid[0] + n[1] * mid[1] > 0.0);
        }
    }

    #[test]
    fn fin_on_a_cube_edge_is_cut_off_with_its_flap() {
        let (mut v, mut f) = cube(1.0).into_parts();
        // A two-face flap hanging off cube edge (0, 1): the first face uses the edge, making it
        // non-manifold; the second hangs off the first.
        v.push([0.5, -0.5, -0.5]); // 8
        v.push([1.5, -0.5, -0.5]); // 9
        f.push([0, 1, 8]);
        f.push([1, 9, 8]);
        let m = Mesh::new(v, f).unwrap();
        assert_eq!(measure(&m).non_manifold_edges, 1);
        let (out, r) = run(&m);
        assert_eq!(r.non_manifold_faces, 1);
        assert_eq!(r.dropped_components.len(), 1);
        assert_eq!(r.dropped_components[0].faces, 1);
        check_accounting(&r);
        assert_eq!(out, cube(1.0));
        let after = measure(&out);
        assert_eq!(
            (after.non_manifold_edges, after.non_manifold_vertices),
            (0, 0)
        );
    }

    #[test]
    fn bow_tie_vertex_is_split_when_both_wings_are_kept() {
        let m = Mesh::new(
            vec![
                [0.0; 3],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [-1.0, 0.0, 0.0],
                [-1.0, -1.0, 0.0],
            ],
            vec![[0, 1, 2], [0, 3, 4]],
        )
        .unwrap();
        let opts = RepairOptions {
            keep_largest_component: false,
            ..Default::default()
        };
        let (out, r) = repair(&m, &opts).unwrap();
        assert_eq!(r.split_vertices, 1);
        assert_eq!(out.n_vertices(), 6);
        let after = measure(&out);
        assert_eq!(after.non_manifold_vertices, 0);
        assert_eq!(
            after.duplicate_vertices, 1,
            "the split copy shares the position"
        );
        // Flat sheets have no inside: they are reported, not turned.
        assert_eq!(r.unoriented_components, 2);
    }

    #[test]
    fn moebius_band_reports_its_winding_conflict() {
        // A strip of 2n triangles whose ends are glued with a half twist.
        let n = 12;
        let mut v = Vec::new();
        for i in 0..n {
            let t = 2.0 * std::f64::consts::PI * i as f64 / n as f64;
            for s in [-1.0, 1.0] {
                let (w, h) = (0.3 * s * (t / 2.0).cos(), 0.3 * s * (t / 2.0).sin());
                v.push([(3.0 + w) * t.cos(), (3.0 + w) * t.sin(), h]);
            }
        }
        let mut f = Vec::new();
        for i in 0..n {
            let (a, b) = (2 * i, 2 * i + 1);
            let (c, d) = if i + 1 < n {
                (2 * i + 2, 2 * i + 3)
            } else {
                (1, 0) // the half twist
            };
            f.push([a, c, d]);
            f.push([a, d, b]);
        }
        let (out, r) = run(&Mesh::new(v, f).unwrap());
        assert_eq!(out.n_faces(), 2 * n);
        assert_eq!(r.winding_conflicts, 1);
    }

    #[test]
    fn bad_options_and_empty_results_are_errors() {
        let m = cube(1.0);
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            let opts = RepairOptions {
                merge_tolerance: bad,
                ..Default::default()
            };
            assert!(matches!(
                repair(&m, &opts),
                Err(RepairError::InvalidTolerance { .. })
            ));
        }
        let opts = RepairOptions {
            merge_tolerance: 1e-300,
            ..Default::default()
        };
        assert!(matches!(
            repair(&m, &opts),
            Err(RepairError::ToleranceTooSmall { .. })
        ));
        let flat = Mesh::new(
            vec![[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]],
            vec![[0, 1, 2], [0, 0, 1]],
        )
        .unwrap();
        assert!(matches!(run_err(&flat), RepairError::NothingLeft { .. }));
    }

    fn run_err(m: &Mesh) -> RepairError {
        repair(m, &RepairOptions::default()).unwrap_err()
    }

    #[test]
    fn messy_tube_comes_out_clean() {
        // An open tube with every defect at once: duplicated vertices on one seam, an inside-out
        // half, a degenerate face and a stray far triangle.
        let tube = frustum(16, 5, 2.0, 2.0, 6.0);
        let (mut v, mut f) = tube.clone().into_parts();
        let seam_copy = v.len();
        v.push(v[0]);
        for face in f.iter_mut().take(8) {
            for w in face.iter_mut() {
                if *w == 0 {
                    *w = seam_copy;
                }
            }
        }
        for face in f.iter_mut().skip(40) {
            face.swap(0, 2);
        }
        f.push([1, 1, 2]);
        let s = v.len();
        v.extend([[50.0, 0.0, 0.0], [51.0, 0.0, 0.0], [50.0, 1.0, 0.0]]);
        f.push([s, s + 1, s + 2]);
        let (out, r) = run(&Mesh::new(v, f).unwrap());
        check_accounting(&r);
        assert_eq!((r.merged_vertices, r.degenerate_faces), (1, 1));
        assert_eq!(r.dropped_components.len(), 1);
        let after = measure(&out);
        assert_eq!(
            (after.vertices, after.faces),
            (tube.n_vertices(), tube.n_faces())
        );
        assert_eq!(after.components, 1);
        assert_eq!(after.boundary_loops.len(), 2);
        assert_eq!(after.duplicate_vertices + after.degenerate_faces, 0);
        assert!(r.capped_volume > 0.0);
        assert_eq!(r.winding_conflicts, 0);
    }

    /// Random small soups on a coarse integer grid, so duplicates, degenerates, fins, bow-ties
    /// and inconsistent windings all turn up.
    fn soup() -> impl proptest::strategy::Strategy<Value = Mesh> {
        use proptest::prelude::*;
        (3usize..14).prop_flat_map(|n| {
            (
                proptest::collection::vec([0i32..3, 0i32..3, 0i32..3], n),
                proptest::collection::vec([0..n, 0..n, 0..n], 1..40),
            )
                .prop_map(|(v, f)| {
                    let v = v.iter().map(|p| p.map(f64::from)).collect();
                    Mesh::new(v, f).unwrap()
                })
        })
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(400))]
        /// The bucketed test marks exactly the faces a set of sorted triples finds seen before.
        #[test]
        fn repeated_faces_are_those_a_set_has_seen(
            faces in proptest::collection::vec([0usize..8, 0usize..8, 0usize..8], 1..80)
        ) {
            let mut seen = HashSet::new();
            let want: Vec<bool> = faces
                .iter()
                .map(|f| {
                    let mut k = *f;
                    k.sort_unstable();
                    !seen.insert(k)
                })
                .collect();
            proptest::prop_assert_eq!(repeated_faces(8, &faces), want);
        }

        #[test]
        fn repair_of_any_soup_is_clean_and_stable(m in soup()) {
            // The report takes any soup too.
            proptest::prop_assert_eq!(measure(&m).faces, m.n_faces());
            let r = match repair(&m, &RepairOptions::default()) {
                Ok(ok) => ok,
                Err(RepairError::NothingLeft { .. }) => return Ok(()),
                Err(e) => panic!("{e}"),
            };
            let (out, rep) = r;
            check_accounting(&rep);
            let after = measure(&out);
            proptest::prop_assert_eq!(after.components, 1);
            proptest::prop_assert_eq!(after.non_manifold_edges, 0);
            proptest::prop_assert_eq!(after.non_manifold_vertices, 0);
            proptest::prop_assert_eq!(after.degenerate_faces, 0);
            proptest::prop_assert_eq!(after.vertices, rep.vertices_after);
            // Only split copies may share a position.
            proptest::prop_assert!(after.duplicate_vertices <= rep.split_vertices);
            // A second pass finds nothing more to drop, and nothing to flip where the
            // surface is orientable and has an inside.
            let (again, rep2) = repair(&out, &RepairOptions::default()).unwrap();
            proptest::prop_assert_eq!(again.n_faces(), out.n_faces());
            if rep.winding_conflicts == 0 && rep.unoriented_components == 0 {
                proptest::prop_assert_eq!(rep2.flipped_faces, 0);
            }
        }
    }
}
