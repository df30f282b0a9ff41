//! Refinement of a hole patch to the surrounding edge length (Liepa 2003, section 3.2):
//! centroid splits where a triangle is too large for the density of its corners, then edge flips
//! that relax the patch towards a Delaunay-like triangulation.

use std::collections::{HashMap, HashSet};

use crate::mesh::vec3::{add, dist, dot, norm, scale, sub, triangle_normal};
use crate::mesh::{Face, Point3};

/// What refinement did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RefineReport {
    pub splits: usize,
    pub flips: usize,
    /// Split-then-relax rounds until no triangle was too large (or the cap was reached).
    pub rounds: usize,
}

/// Liepa's density factor: a triangle is split when its centroid is farther than
/// `sigma / sqrt(2)` from each corner.
const ALPHA: f64 = std::f64::consts::SQRT_2;
const MAX_ROUNDS: usize = 40;
const MAX_FLIP_PASSES: usize = 100;

fn key(a: usize, b: usize) -> (usize, usize) {
    (a.min(b), a.max(b))
}

/// Refines `faces` (the patch, global vertex indices, oriented) in place, appending new
/// vertices to `vertices`.
///
/// `sigma[v]` is the target edge length (mm) at each loop vertex: the mean length of its edges in
/// the surrounding mesh. New vertices get the mean of their triangle's corners. `mesh_edges` are
/// edges outside the patch between patch vertices, so that a flip never duplicates one.
/// `max_vertices` caps the new vertices (a safety net against a runaway density).
pub fn refine_patch(
    vertices: &mut Vec<Point3>,
    faces: &mut Vec<Face>,
    sigma: &mut HashMap<usize, f64>,
    mesh_edges: &HashSet<(usize, usize)>,
    max_vertices: usize,
) -> RefineReport {
    let mut report = RefineReport {
        splits: 0,
        flips: 0,
        rounds: 0,
    };
    report.flips += relax(vertices, faces, mesh_edges);
    let start_vertices = vertices.len();
    for _ in 0..MAX_ROUNDS {
        report.rounds += 1;
        let mut split_any = false;
        let mut out = Vec::with_capacity(faces.len() * 2);
        for &f in faces.iter() {
            let [a, b, c] = f;
            let centroid = scale(add(add(vertices[a], vertices[b]), vertices[c]), 1.0 / 3.0);
            let s_c = (sigma[&a] + sigma[&b] + sigma[&c]) / 3.0;
            let too_big = f.iter().all(|&v| {
                let d = ALPHA * dist(centroid, vertices[v]);
                d > s_c && d > sigma[&v]
            });
            if too_big && vertices.len() - start_vertices < max_vertices {
                let m = vertices.len();
                vertices.push(centroid);
                sigma.insert(m, s_c);
                out.extend([[a, b, m], [b, c, m], [c, a, m]]);
                report.splits += 1;
                split_any = true;
            } else {
                out.push(f);
            }
        }
        *faces = out;
        if !split_any {
            break;
        }
        report.flips += relax(vertices, faces, mesh_edges);
    }
    report
}

/// Flips inner patch edges whose two opposite angles sum to more than pi, until none does.
/// Returns the number of flips.
pub fn relax(
    vertices: &[Point3],
    faces: &mut [Face],
    mesh_edges: &HashSet<(usize, usize)>,
) -> usize {
    let mut flips = 0;
    for _ in 0..MAX_FLIP_PASSES {
        let mut edge_faces: HashMap<(usize, usize), Vec<usize>> = HashMap::new();
        for (fi, f) in faces.iter().enumerate() {
            for k in 0..3 {
                edge_faces
                    .entry(key(f[k], f[(k + 1) % 3]))
                    .or_default()
                    .push(fi);
            }
        }
        let mut present: HashSet<(usize, usize)> = edge_faces.keys().copied().collect();
        let mut touched = vec![false; faces.len()];
        let mut candidates: Vec<((usize, usize), [usize; 2])> = edge_faces
            .iter()
            .filter(|(_, fs)| fs.len() == 2)
            .map(|(&e, fs)| (e, [fs[0], fs[1]]))
            .collect();
        // HashMap order is arbitrary; sort so the result is deterministic.
        candidates.sort_unstable();
        let mut flipped = 0;
        for ((a, b), [f1, f2]) in candidates {
            if touched[f1] || touched[f2] {
                continue;
            }
            let c = opposite(faces[f1], a, b);
            let d = opposite(faces[f2], a, b);
            if c == d || present.contains(&key(c, d)) || mesh_edges.contains(&key(c, d)) {
                continue;
            }
            let (pa, pb, pc, pd) = (vertices[a], vertices[b], vertices[c], vertices[d]);
            if angle(pa, pc, pb) + angle(pa, pd, pb) <= std::f64::consts::PI + 1e-9 {
                continue;
            }
            // Orient: find which face winds a -> b.
            let (fab, fba, c, d) = if winds(faces[f1], a, b) {
                (f1, f2, c, d)
            } else {
                (f2, f1, d, c)
            };
            // faces[fab] = (a, b, c), faces[fba] = (b, a, d); new: (c, a, d), (d, b, c).
            let old_n = add(
                triangle_normal(pa, pb, vertices[c]),
                triangle_normal(pb, pa, vertices[d]),
            );
            let n1 = triangle_normal(vertices[c], pa, vertices[d]);
            let n2 = triangle_normal(vertices[d], pb, vertices[c]);
            if dot(n1, old_n) <= 0.0 || dot(n2, old_n) <= 0.0 {
                continue;
            }
            faces[fab] = [c, a, d];
            faces[fba] = [d, b, c];
            present.remove(&(a, b));
            present.insert(key(c, d));
            touched[f1] = true;
            touched[f2] = true;
            flipped += 1;
        }
        flips += flipped;
        if flipped == 0 {
            break;
        }
    }
    flips
}

fn opposite(f: Face, a: usize, b: usize) -> usize {
    *f.iter().find(|&&v| v != a && v != b).unwrap()
}

fn winds(f: Face, a: usize, b: usize) -> bool {
    (0..3).any(|k| f[k] == a && f[(k + 1) % 3] == b)
}

/// The angle at `apex` in triangle (p, apex, q), radians.
fn angle(p: Point3, apex: Point3, q: Point3) -> f64 {
    let (u, v) = (sub(p, apex), sub(q, apex));
    let (nu, nv) = (norm(u), norm(v));
    if nu == 0.0 || nv == 0.0 {
        return std::f64::consts::PI;
    }
    (dot(u, v) / (nu * nv)).clamp(-1.0, 1.0).acos()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A large planar triangle with small sigma at its corners is split down to that density,
    /// stays planar, and keeps its area and orientation.
    #[test]
    fn splits_to_the_target_density() {
        let mut v = vec![[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]];
        let mut f = vec![[0, 1, 2]];
        let mut sigma: HashMap<usize, f64> = (0..3).map(|k| (k, 1.0)).collect();
        let rep = refine_patch(&mut v, &mut f, &mut sigma, &HashSet::new(), 100_000);
        assert!(rep.splits > 10, "{rep:?}");
        assert!(rep.flips > 0, "{rep:?}");
        let area: f64 = f
            .iter()
            .map(|t| triangle_normal(v[t[0]], v[t[1]], v[t[2]])[2] * 0.5)
            .sum();
        assert!((area - 50.0).abs() < 1e-9, "area {area}");
        for t in &f {
            assert!(
                triangle_normal(v[t[0]], v[t[1]], v[t[2]])[2] > 0.0,
                "no flipped face"
            );
        }
        // Interior edges approach the density: the mean inner edge is within a factor of 3.
        let mut lens = Vec::new();
        for t in &f {
            for k in 0..3 {
                lens.push(dist(v[t[k]], v[t[(k + 1) % 3]]));
            }
        }
        let mean = lens.iter().sum::<f64>() / lens.len() as f64;
        assert!(mean < 3.0, "mean edge {mean}");
    }

    #[test]
    fn flip_makes_a_thin_pair_delaunay() {
        // Two triangles sharing the long diagonal of a thin rhombus: the flip takes the short one.
        let v = vec![
            [0.0, 0.0, 0.0],
            [10.0, 0.0, 0.0],
            [5.0, 1.0, 0.0],
            [5.0, -1.0, 0.0],
        ];
        let mut f = vec![[0, 1, 2], [1, 0, 3]];
        let n = relax(&v, &mut f, &HashSet::new());
        assert_eq!(n, 1);
        assert!(f.iter().all(|t| t.contains(&2) && t.contains(&3)));
        for t in &f {
            assert!(triangle_normal(v[t[0]], v[t[1]], v[t[2]])[2] > 0.0);
        }
        // A flip that would duplicate an existing mesh edge is refused.
        let mut f = vec![[0, 1, 2], [1, 0, 3]];
        let forbid: HashSet<_> = [(2, 3)].into_iter().collect();
        assert_eq!(relax(&v, &mut f, &forbid), 0);
    }
}
