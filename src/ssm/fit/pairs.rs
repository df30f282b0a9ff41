//! Closest-point pairs both ways between a scan and the current model surface, with the
//! rejections that make a raw scan usable: boundaries (holes, cut ends, the model's end rings),
//! normal disagreement and distance.

use rayon::prelude::*;

use crate::mesh::align::Similarity;
use crate::mesh::closest::{ClosestPoint, MeshLocator};
use crate::mesh::vec3::{add, cross, dot, normalize, scale, sub};
use crate::mesh::{Face, Mesh, Point3, Topology};

/// The scan with everything a pair query needs, built once per fit.
pub(super) struct Scan<'a> {
    pub mesh: &'a Mesh,
    pub loc: MeshLocator,
    pub topo: Topology,
    /// Unit vertex normals, oriented outward (away from the tube's inside).
    pub vertex_normals: Vec<Point3>,
    /// Unit face normals, oriented outward.
    pub face_normals: Vec<Point3>,
}

impl<'a> Scan<'a> {
    pub fn new(mesh: &'a Mesh) -> Self {
        let sign = outward_sign(mesh.vertices(), mesh.faces());
        let face_normals = mesh
            .faces()
            .iter()
            .map(|f| scale(face_normal(mesh.vertices(), f), sign))
            .collect();
        let vertex_normals = vertex_normals(mesh.vertices(), mesh.faces())
            .into_iter()
            .map(|n| scale(n, sign))
            .collect();
        Self {
            mesh,
            loc: MeshLocator::new(mesh),
            topo: Topology::build(mesh),
            vertex_normals,
            face_normals,
        }
    }

    /// Whether a closest point lies on a boundary edge or vertex of the scan (a hole or a cut
    /// end): the scan has no data there, so the pair would pull the model into the gap.
    pub fn on_boundary(&self, cp: &ClosestPoint) -> bool {
        let f = self.mesh.faces()[cp.face];
        let mut live = [0usize; 3];
        let mut n = 0;
        for a in 0..3 {
            if cp.bary[a] > 1e-9 {
                live[n] = f[a];
                n += 1;
            }
        }
        match n {
            1 => self.topo.is_boundary_vertex(live[0]),
            2 => self
                .topo
                .find_edge(live[0], live[1])
                .is_some_and(|e| self.topo.is_boundary_edge(e)),
            _ => false,
        }
    }
}

/// The model at the current coefficients, model frame.
pub(super) struct Surface {
    pub points: Vec<Point3>,
    pub loc: MeshLocator,
    /// Unit face normals, oriented outward with the sign found on the model's mean.
    pub face_normals: Vec<Point3>,
    pub vertex_normals: Vec<Point3>,
    /// Landmarks per ring (the v count): rings 0 and nv - 1 are the model's ends.
    pub nv: usize,
}

impl Surface {
    pub fn new(points: Vec<Point3>, faces: &[Face], nv: usize, sign: f64) -> Self {
        let mesh = Mesh::new(points, faces.to_vec()).expect("model landmarks are finite");
        let face_normals = faces
            .iter()
            .map(|f| scale(face_normal(mesh.vertices(), f), sign))
            .collect();
        let vertex_normals = vertex_normals(mesh.vertices(), faces)
            .into_iter()
            .map(|n| scale(n, sign))
            .collect();
        let loc = MeshLocator::new(&mesh);
        Self {
            points: mesh.into_parts().0,
            loc,
            face_normals,
            vertex_normals,
            nv,
        }
    }

    /// Whether a closest point lies on an end ring (first or last v row): the scan goes on
    /// beyond the model's ends, and such pairs would stretch the model along the tube.
    pub fn on_end(&self, cp: &ClosestPoint) -> bool {
        let face = self.loc.faces()[cp.face];
        let live = || {
            (0..3)
                .filter(|&a| cp.bary[a] > 1e-9)
                .map(|a| face[a] % self.nv)
        };
        live().all(|j| j == 0) || live().all(|j| j == self.nv - 1)
    }
}

/// One pair: a scan point (scan frame) and a model point given by barycentric weights on
/// landmarks (a landmark itself is `[k, k, k]`, `[1, 0, 0]`), so it is linear in the
/// coefficients; `normal` (model frame, unit) is the direction the point-to-plane term measures.
#[derive(Debug, Clone, Copy)]
pub(super) struct Pair {
    pub scan: Point3,
    pub verts: [usize; 3],
    pub bary: [f64; 3],
    pub normal: Point3,
    /// Share of the data term (the weights of all pairs sum to 1).
    pub weight: f64,
}

/// How pairs are chosen.
pub(super) struct PairRules {
    /// cos of the largest normal angle kept.
    pub cos_max: f64,
    pub outlier_factor: f64,
    pub min_outlier_mm: f64,
}

/// One candidate pair before distance rejection: the pair, its distance (model frame, mm), or
/// `None` when a boundary or the normals ruled it out.
type Raw = Option<(Pair, f64)>;

/// Pairs both ways in the model frame under `t` (scan -> model). `samples` are scan vertex
/// indices, `landmarks` model landmark indices. Each direction carries half of the weight.
/// Also returns the pair RMS (mm) of the kept pairs.
pub(super) fn collect(
    scan: &Scan,
    model: &Surface,
    t: &Similarity,
    samples: &[usize],
    landmarks: &[usize],
    rules: &PairRules,
) -> (Vec<Pair>, f64) {
    let (fwd, back) = raw_pairs(scan, model, t, samples, landmarks, rules.cos_max);
    let mut out = Vec::with_capacity(fwd.len() + back.len());
    let mut sum2 = 0.0;
    let mut n = 0usize;
    for set in [fwd, back] {
        let mut d: Vec<f64> = set.iter().flatten().map(|p| p.1).collect();
        if d.is_empty() {
            continue;
        }
        let mid = d.len() / 2;
        let median = *d.select_nth_unstable_by(mid, f64::total_cmp).1;
        let limit = (rules.outlier_factor * median).max(rules.min_outlier_mm);
        let kept: Vec<(Pair, f64)> = set.into_iter().flatten().filter(|p| p.1 <= limit).collect();
        let w = 0.5 / kept.len().max(1) as f64;
        for (mut p, d) in kept {
            p.weight = w;
            sum2 += d * d;
            n += 1;
            out.push(p);
        }
    }
    // A direction with no pairs leaves the other carrying everything.
    let total: f64 = out.iter().map(|p| p.weight).sum();
    if total > 0.0 {
        for p in &mut out {
            p.weight /= total;
        }
    }
    (out, (sum2 / n.max(1) as f64).sqrt())
}

/// The robust score used to choose between starts: the symmetric mean of min(d, cap)^2, where a
/// pair ruled out by a boundary or its normals counts as `cap` (mm^2).
pub(super) fn truncated_score(
    scan: &Scan,
    model: &Surface,
    t: &Similarity,
    samples: &[usize],
    landmarks: &[usize],
    cos_max: f64,
    cap: f64,
) -> f64 {
    let (fwd, back) = raw_pairs(scan, model, t, samples, landmarks, cos_max);
    let mean = |set: &[Raw]| {
        set.iter()
            .map(|p| p.map_or(cap, |(_, d)| d.min(cap)).powi(2))
            .sum::<f64>()
            / set.len().max(1) as f64
    };
    0.5 * (mean(&fwd) + mean(&back))
}

fn raw_pairs(
    scan: &Scan,
    model: &Surface,
    t: &Similarity,
    samples: &[usize],
    landmarks: &[usize],
    cos_max: f64,
) -> (Vec<Raw>, Vec<Raw>) {
    let inv = t.inverse();
    let origin = t.apply([0.0; 3]);
    let rot = |n: Point3| normalize(sub(t.apply(n), origin));
    let fwd: Vec<Raw> = samples
        .par_iter()
        .map(|&i| {
            let q = scan.mesh.vertices()[i];
            let cp = model.loc.closest(t.apply(q));
            if model.on_end(&cp) {
                return None;
            }
            let n = model.face_normals[cp.face];
            if dot(n, rot(scan.vertex_normals[i])) < cos_max {
                return None;
            }
            Some((
                Pair {
                    scan: q,
                    verts: model.loc.faces()[cp.face],
                    bary: cp.bary,
                    normal: n,
                    weight: 0.0,
                },
                cp.distance,
            ))
        })
        .collect();
    let back: Vec<Raw> = landmarks
        .par_iter()
        .map(|&k| {
            let cp = scan.loc.closest(inv.apply(model.points[k]));
            if scan.on_boundary(&cp) {
                return None;
            }
            let n = rot(scan.face_normals[cp.face]);
            if dot(model.vertex_normals[k], n) < cos_max {
                return None;
            }
            Some((
                Pair {
                    scan: cp.point,
                    verts: [k; 3],
                    bary: [1.0, 0.0, 0.0],
                    normal: n,
                    weight: 0.0,
                },
                cp.distance * t.scale,
            ))
        })
        .collect();
    (fwd, back)
}

pub(super) fn face_normal(pts: &[Point3], f: &Face) -> Point3 {
    normalize(cross(sub(pts[f[1]], pts[f[0]]), sub(pts[f[2]], pts[f[0]])))
}

/// Area-weighted vertex normals (unit; zero for unused vertices).
pub(super) fn vertex_normals(pts: &[Point3], faces: &[Face]) -> Vec<Point3> {
    let mut n = vec![[0.0; 3]; pts.len()];
    for f in faces {
        let c = cross(sub(pts[f[1]], pts[f[0]]), sub(pts[f[2]], pts[f[0]]));
        for &v in f {
            n[v] = add(n[v], c);
        }
    }
    n.into_iter().map(normalize).collect()
}

/// +1 when the faces' normals point away from the centroid on balance (outward for a tube,
/// holes and open ends included: around any ring the normals sum to about zero, so the ring's
/// offset from the centroid cancels), -1 when the winding is the other way round.
pub(super) fn outward_sign(pts: &[Point3], faces: &[Face]) -> f64 {
    let n = pts.len().max(1) as f64;
    let c = scale(pts.iter().fold([0.0; 3], |a, &p| add(a, p)), 1.0 / n);
    let s: f64 = faces
        .iter()
        .map(|f| {
            let area_n = cross(sub(pts[f[1]], pts[f[0]]), sub(pts[f[2]], pts[f[0]]));
            let centre = scale(add(add(pts[f[0]], pts[f[1]]), pts[f[2]]), 1.0 / 3.0);
            dot(area_n, sub(centre, c))
        })
        .sum();
    if s < 0.0 { -1.0 } else { 1.0 }
}
