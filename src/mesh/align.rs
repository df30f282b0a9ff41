//! Similarity alignment (SPEC 1.2 stage 6, paper 3.2.1): symmetric point-to-point ICP of a mesh
//! onto a reference, from a robust start (centroids and principal axes, every proper axis flip),
//! with the tube's axial position anchored by its end-loop centroids; and the canonical frame
//! used when there is no reference.

use super::closest::MeshLocator;
use super::vec3::{add, dist, norm, scale, sub};
use super::{Mesh, Point3};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;

/// x -> scale * rotation * x + translation.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Similarity {
    /// Row-major proper rotation (det +1).
    pub rotation: [[f64; 3]; 3],
    /// mm.
    pub translation: Point3,
    pub scale: f64,
}

impl Similarity {
    pub fn identity() -> Self {
        Self {
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            translation: [0.0; 3],
            scale: 1.0,
        }
    }

    fn r(&self) -> Matrix3<f64> {
        Matrix3::from_fn(|i, j| self.rotation[i][j])
    }

    fn from_parts(r: Matrix3<f64>, t: Vector3<f64>, s: f64) -> Self {
        Self {
            rotation: std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)])),
            translation: [t[0], t[1], t[2]],
            scale: s,
        }
    }

    pub fn apply(&self, p: Point3) -> Point3 {
        let v = self.r() * Vector3::from(p) * self.scale;
        add([v[0], v[1], v[2]], self.translation)
    }

    pub fn apply_all(&self, points: &[Point3]) -> Vec<Point3> {
        let r = self.r() * self.scale;
        points
            .iter()
            .map(|&p| {
                let v = r * Vector3::from(p);
                add([v[0], v[1], v[2]], self.translation)
            })
            .collect()
    }

    /// The transform of the mesh's vertices; faces unchanged (a similarity keeps orientation).
    pub fn apply_mesh(&self, mesh: &Mesh) -> Mesh {
        mesh.with_vertices(self.apply_all(mesh.vertices()))
            .expect("a similarity keeps coordinates finite")
    }

    /// `self` after `first`: x -> self(first(x)).
    pub fn after(&self, first: &Similarity) -> Similarity {
        let r = self.r() * first.r();
        let t = self.r() * Vector3::from(first.translation) * self.scale
            + Vector3::from(self.translation);
        Self::from_parts(r, t, self.scale * first.scale)
    }

    pub fn inverse(&self) -> Similarity {
        let rt = self.r().transpose();
        let s = 1.0 / self.scale;
        let t = -(rt * Vector3::from(self.translation)) * s;
        Self::from_parts(rt, t, s)
    }
}

/// The centroids of a tube's two end loops (mm): what keeps ICP from sliding it along its axis.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EndAnchors {
    pub bottom: Point3,
    pub top: Point3,
}

impl EndAnchors {
    /// Centroids of two boundary loops given as vertex cycles (the mean of their vertices).
    pub fn from_loops(mesh: &Mesh, bottom: &[usize], top: &[usize]) -> Self {
        let c = |l: &[usize]| -> Point3 {
            let mut s = [0.0; 3];
            for &v in l {
                s = add(s, mesh.vertices()[v]);
            }
            scale(s, 1.0 / l.len().max(1) as f64)
        };
        Self {
            bottom: c(bottom),
            top: c(top),
        }
    }

    /// Centroids of two boundary loops given as vertex cycles, of each loop as a curve (each
    /// edge's midpoint weighted by its length), so a loop whose vertices crowd on one side
    /// has the centroid of its shape, not of its vertices.
    pub fn from_loops_as_curves(mesh: &Mesh, bottom: &[usize], top: &[usize]) -> Self {
        let p = mesh.vertices();
        let c = |l: &[usize]| -> Point3 {
            let mut s = [0.0; 3];
            let mut length = 0.0;
            for (k, &a) in l.iter().enumerate() {
                let b = l[(k + 1) % l.len()];
                let w = dist(p[a], p[b]);
                s = add(s, scale(add(p[a], p[b]), 0.5 * w));
                length += w;
            }
            if length > 0.0 {
                return scale(s, 1.0 / length);
            }
            // A loop of coincident points (or none): their mean.
            let s = l.iter().fold([0.0; 3], |acc, &v| add(acc, p[v]));
            scale(s, 1.0 / l.len().max(1) as f64)
        };
        Self {
            bottom: c(bottom),
            top: c(top),
        }
    }

    fn mapped(&self, t: &Similarity) -> Self {
        Self {
            bottom: t.apply(self.bottom),
            top: t.apply(self.top),
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct AlignOptions {
    /// Estimate a uniform scale too (paper eq. 2); off gives a rigid alignment.
    pub allow_scale: bool,
    pub max_iterations: usize,
    /// Stop when the RMS changes by less than this fraction between iterations.
    pub tolerance: f64,
    /// Pairs farther than this multiple of the median pair distance are outliers and dropped.
    pub outlier_factor: f64,
    /// Points sampled from each mesh per iteration (all when the mesh has fewer vertices).
    pub samples: usize,
    /// Share of the total pair weight carried by the two end anchors (0 switches them off).
    pub anchor_weight: f64,
    /// Share of the total pair weight carried by the roll anchor: a point half the tube's length
    /// out from the middle of its axis, towards the side it bends to ([`bend_direction`]),
    /// matched between the two meshes (0 switches it off). It fixes the rotation about the axis,
    /// which a nearly round tube leaves to the surface's small features and its meshing. Used
    /// with the end anchors, only where both tubes bend measurably. A weight above 0 also puts
    /// the reference's canonical frame on the bend ([`canonical_frame_by_bend`]) and takes the
    /// end anchors as the loops' centroids as curves ([`EndAnchors::from_loops_as_curves`]): the
    /// roll fixed by the shape, for surfaces meshed in different ways (label images and meshes).
    /// Default 0.05: against 0 it improves the six synthetic aortas' model (`tests/ssm.rs`,
    /// generalization at 1 mode 0.88 -> 0.31 mm, specificity 0.46 -> 0.28 mm, compactness 1.07
    /// -> 0.83 mm^2) and the synthetic leave-one-out fit of `tests/fit.rs` (fitted to clean
    /// 0.094 -> 0.085 mm RMS); on SynthAorta the optimized correspondence stays where it was
    /// (2.896 -> 2.883 mm from the truth) and its leave-one-out fit is a little worse (0.335 ->
    /// 0.358 mm; BENCHMARKS.md, issue 16).
    pub roll_weight: f64,
}

impl Default for AlignOptions {
    fn default() -> Self {
        Self {
            allow_scale: true,
            max_iterations: 60,
            tolerance: 1e-6,
            outlier_factor: 3.0,
            samples: 3000,
            anchor_weight: 0.2,
            roll_weight: 0.05,
        }
    }
}

/// What the alignment did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AlignReport {
    /// Symmetric RMS distance (mm) of the inlier pairs after alignment.
    pub rms_mm: f64,
    /// Distance (mm) between the aligned and the reference end-loop centroids, the larger of two.
    pub anchor_error_mm: Option<f64>,
    pub iterations: usize,
    pub converged: bool,
    /// Symmetric RMS after the coarse stage of every initial guess tried (axis flips).
    pub candidate_rms_mm: Vec<f64>,
    /// Which initial guess won (index into `candidate_rms_mm`).
    pub chosen_candidate: usize,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AlignError {
    #[error(
        "the mesh has too few distinct vertices ({0}) to align; it needs at least 4 not in one plane"
    )]
    TooFewPoints(usize),
    #[error(
        "the alignment diverged (the scale went to {0}); try without scale or check the meshes overlap"
    )]
    Diverged(f64),
}

/// Centroid, principal axes (columns, by decreasing variance, right-handed) and variances.
pub fn principal_axes(points: &[Point3]) -> (Point3, Matrix3<f64>, [f64; 3]) {
    let n = points.len().max(1) as f64;
    let c = scale(points.iter().fold([0.0; 3], |a, &p| add(a, p)), 1.0 / n);
    let mut cov = Matrix3::zeros();
    for &p in points {
        let d = Vector3::from(sub(p, c));
        cov += d * d.transpose();
    }
    cov /= n;
    let eig = SymmetricEigen::new(cov);
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let mut axes = Matrix3::from_columns(&[
        eig.eigenvectors.column(idx[0]).into_owned(),
        eig.eigenvectors.column(idx[1]).into_owned(),
        eig.eigenvectors.column(idx[2]).into_owned(),
    ]);
    if axes.determinant() < 0.0 {
        axes.set_column(2, &(-axes.column(2)));
    }
    (c, axes, idx.map(|i| eig.eigenvalues[i].max(0.0)))
}

/// The weighted least-squares similarity taking `src[i]` to `dst[i]` (Umeyama 1991); `scale`
/// fixed to 1 when `allow_scale` is false.
pub fn umeyama(src: &[Point3], dst: &[Point3], weights: &[f64], allow_scale: bool) -> Similarity {
    let wsum: f64 = weights.iter().sum::<f64>().max(f64::MIN_POSITIVE);
    let mean = |pts: &[Point3]| {
        let mut s = [0.0; 3];
        for (p, w) in pts.iter().zip(weights) {
            s = add(s, scale(*p, *w));
        }
        Vector3::from(scale(s, 1.0 / wsum))
    };
    let (ms, md) = (mean(src), mean(dst));
    let mut cov = Matrix3::zeros();
    let mut var_s = 0.0;
    for ((p, q), w) in src.iter().zip(dst).zip(weights) {
        let a = Vector3::from(*p) - ms;
        let b = Vector3::from(*q) - md;
        cov += b * a.transpose() * *w;
        var_s += a.norm_squared() * w;
    }
    cov /= wsum;
    var_s /= wsum;
    let svd = cov.svd(true, true);
    let (u, vt) = (svd.u.unwrap(), svd.v_t.unwrap());
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = u * d * vt;
    let s = if allow_scale && var_s > 0.0 {
        (svd.singular_values.component_mul(&d.diagonal())).sum() / var_s
    } else {
        1.0
    };
    let t = md - r * ms * s;
    Similarity::from_parts(r, t, s)
}

/// The area-weighted centroid of the surface (face centroids weighted by face area): unlike the
/// vertex mean, it does not depend on how densely each part of the surface is meshed (a voxel
/// surface and a mesh of the same solid give the same point).
pub fn surface_centroid(mesh: &Mesh) -> Option<Point3> {
    let v = mesh.vertices();
    let mut sum = [0.0; 3];
    let mut area = 0.0;
    for f in mesh.faces() {
        let (a, b, c) = (v[f[0]], v[f[1]], v[f[2]]);
        let w = 0.5 * norm(crate::mesh::vec3::cross(sub(b, a), sub(c, a)));
        let centre = scale(add(add(a, b), c), 1.0 / 3.0);
        sum = add(sum, scale(centre, w));
        area += w;
    }
    (area > 0.0).then(|| scale(sum, 1.0 / area))
}

/// The unit direction, perpendicular to the tube's axis (bottom anchor to top anchor), from the
/// axis to the surface's area centroid: the side the tube bends to (an arc's centroid lies off
/// its chord, towards the outside of the bend, by about two thirds of the sagitta). `None` when
/// that offset is under 1 % of the axis length (a straight tube: the direction would be noise).
pub fn bend_direction(mesh: &Mesh, anchors: &EndAnchors) -> Option<Point3> {
    let axis = sub(anchors.top, anchors.bottom);
    let len = norm(axis);
    if !(len > 0.0) {
        return None;
    }
    let z = scale(axis, 1.0 / len);
    let mid = scale(add(anchors.bottom, anchors.top), 0.5);
    let d = sub(surface_centroid(mesh)?, mid);
    let perp = sub(d, scale(z, crate::mesh::vec3::dot(d, z)));
    let off = norm(perp);
    (off >= 0.01 * len).then(|| scale(perp, 1.0 / off))
}

/// The roll anchor of [`AlignOptions::roll_weight`]: half the axis length out from the middle of
/// the axis, along [`bend_direction`].
fn roll_point(mesh: &Mesh, anchors: &EndAnchors) -> Option<Point3> {
    let dir = bend_direction(mesh, anchors)?;
    let mid = scale(add(anchors.bottom, anchors.top), 0.5);
    Some(add(
        mid,
        scale(dir, 0.5 * dist(anchors.top, anchors.bottom)),
    ))
}

/// Every `step`-th vertex, so an iteration costs `samples` queries whatever the mesh size.
fn subsample(points: &[Point3], samples: usize) -> Vec<Point3> {
    let step = points.len().div_ceil(samples.max(1)).max(1);
    points.iter().step_by(step).copied().collect()
}

struct Problem<'a> {
    source_pts: Vec<Point3>,
    target_pts: Vec<Point3>,
    source: &'a MeshLocator,
    target: &'a MeshLocator,
    anchors: Option<(EndAnchors, EndAnchors)>,
    /// (source, target) roll anchors, when both tubes bend measurably.
    roll: Option<(Point3, Point3)>,
    options: &'a AlignOptions,
}

impl Problem<'_> {
    /// Symmetric pairs under transform `t`: source samples to the target surface, target samples
    /// to the source surface (queried in the source frame, so the source tree is never rebuilt).
    /// Returns (source-frame points, target points, weights) and the inlier RMS.
    fn pairs(&self, t: &Similarity) -> (Vec<Point3>, Vec<Point3>, Vec<f64>, f64) {
        let inv = t.inverse();
        let mut src: Vec<Point3> =
            Vec::with_capacity(self.source_pts.len() + self.target_pts.len() + 2);
        let mut dst = Vec::with_capacity(src.capacity());
        let mut d = Vec::with_capacity(src.capacity());
        let forward: Vec<(Point3, Point3, f64)> = self
            .source_pts
            .par_iter()
            .map(|&p| {
                let q = self.target.closest(t.apply(p));
                (p, q.point, q.distance)
            })
            .collect();
        let backward: Vec<(Point3, Point3, f64)> = self
            .target_pts
            .par_iter()
            .map(|&q| {
                let c = self.source.closest(inv.apply(q));
                (c.point, q, c.distance * t.scale)
            })
            .collect();
        for (p, q, dd) in forward.into_iter().chain(backward) {
            src.push(p);
            dst.push(q);
            d.push(dd);
        }
        let mut sorted = d.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted.get(sorted.len() / 2).copied().unwrap_or(0.0);
        let cut = (self.options.outlier_factor * median).max(1e-9);
        let mut weights: Vec<f64> = d
            .iter()
            .map(|&x| if x <= cut { 1.0 } else { 0.0 })
            .collect();
        let inliers: f64 = weights.iter().sum();
        let rms =
            (d.iter().zip(&weights).map(|(x, w)| x * x * w).sum::<f64>() / inliers.max(1.0)).sqrt();
        // The surface pairs carry what the anchors leave of the total weight.
        let wa = if self.anchors.is_some() {
            self.options.anchor_weight
        } else {
            0.0
        };
        let wr = if self.roll.is_some() {
            self.options.roll_weight
        } else {
            0.0
        };
        let per_share = inliers.max(1.0) / (1.0 - wa - wr).max(1e-6);
        if let Some((sa, ta)) = &self.anchors {
            if wa > 0.0 {
                // Each end anchor carries wa/2 of the total weight, whatever the sample count.
                let each = 0.5 * wa * per_share;
                src.extend([sa.bottom, sa.top]);
                dst.extend([ta.bottom, ta.top]);
                weights.extend([each, each]);
            }
        }
        if let Some((sr, tr)) = self.roll {
            if wr > 0.0 {
                src.push(sr);
                dst.push(tr);
                weights.push(wr * per_share);
            }
        }
        (src, dst, weights, rms)
    }

    /// ICP from `start`; returns the transform, final RMS, iterations and whether it converged.
    fn icp(
        &self,
        start: Similarity,
        iterations: usize,
    ) -> Result<(Similarity, f64, usize, bool), AlignError> {
        let mut t = start;
        let mut last = f64::INFINITY;
        for it in 1..=iterations {
            let (src, dst, w, rms) = self.pairs(&t);
            let next = umeyama(&src, &dst, &w, self.options.allow_scale);
            if !(next.scale.is_finite() && next.scale > 1e-3 && next.scale < 1e3) {
                return Err(AlignError::Diverged(next.scale));
            }
            t = next;
            if (last - rms).abs() <= self.options.tolerance * last.max(1e-12) {
                return Ok((t, rms, it, true));
            }
            last = rms;
        }
        let (_, _, _, rms) = self.pairs(&t);
        Ok((t, rms, iterations, false))
    }
}

/// Aligns `source` onto `target` by a similarity. `anchors` are the (source, target) end-loop
/// centroids, matched bottom to bottom and top to top; without them the tube may slide axially.
pub fn align(
    source: &Mesh,
    target: &Mesh,
    anchors: Option<(EndAnchors, EndAnchors)>,
    options: &AlignOptions,
) -> Result<(Similarity, AlignReport), AlignError> {
    for m in [source, target] {
        if m.n_vertices() < 4 {
            return Err(AlignError::TooFewPoints(m.n_vertices()));
        }
    }
    let source_loc = MeshLocator::new(source);
    let target_loc = MeshLocator::new(target);
    let roll = match anchors {
        Some((a, b)) if options.roll_weight > 0.0 => {
            roll_point(source, &a).zip(roll_point(target, &b))
        }
        _ => None,
    };
    let problem = Problem {
        source_pts: subsample(source.vertices(), options.samples),
        target_pts: subsample(target.vertices(), options.samples),
        source: &source_loc,
        target: &target_loc,
        anchors,
        roll,
        options,
    };
    let (cs, axes_s, var_s) = principal_axes(source.vertices());
    let (ct, axes_t, var_t) = principal_axes(target.vertices());
    let s0 = if options.allow_scale {
        (var_t.iter().sum::<f64>() / var_s.iter().sum::<f64>().max(1e-300)).sqrt()
    } else {
        1.0
    };
    // The four proper sign patterns of the principal axes: every way the two frames can agree.
    let flips = [
        [1.0, 1.0, 1.0],
        [1.0, -1.0, -1.0],
        [-1.0, 1.0, -1.0],
        [-1.0, -1.0, 1.0],
    ];
    let mut starts: Vec<Similarity> = flips
        .iter()
        .map(|&f| {
            let r = axes_t * Matrix3::from_diagonal(&Vector3::from(f)) * axes_s.transpose();
            let t = Vector3::from(ct) - r * Vector3::from(cs) * s0;
            Similarity::from_parts(r, t, s0)
        })
        .collect();
    // With roll anchors, also the start that puts the two canonical frames (axes and bend
    // directions) on each other, scaled about the target's centroid.
    if let (Some((a, b)), Some(_)) = (anchors, problem.roll) {
        let (fs, ft) = (
            canonical_frame_by_bend(source, Some(a)),
            canonical_frame_by_bend(target, Some(b)),
        );
        let rigid = ft.inverse().after(&fs);
        let centred = rigid.apply(cs);
        let r = rigid.r();
        let t = Vector3::from(centred) * (1.0 - s0) + Vector3::from(rigid.translation) * s0;
        starts.push(Similarity::from_parts(r, t, s0));
    }
    let mut candidates = Vec::new();
    for start in starts {
        // A diverging start is just a bad candidate.
        if let Ok((t, rms, _, _)) = problem.icp(start, 8) {
            let anchor = anchors
                .map(|(a, b)| anchor_error(&a.mapped(&t), &b))
                .unwrap_or(0.0);
            candidates.push((t, rms, rms + anchor));
        } else {
            candidates.push((start, f64::INFINITY, f64::INFINITY));
        }
    }
    let chosen = (0..candidates.len())
        .min_by(|&a, &b| candidates[a].2.total_cmp(&candidates[b].2))
        .expect("at least four candidates");
    let (t, rms, iterations, converged) =
        problem.icp(candidates[chosen].0, options.max_iterations)?;
    let report = AlignReport {
        rms_mm: rms,
        anchor_error_mm: anchors.map(|(a, b)| anchor_error(&a.mapped(&t), &b)),
        iterations,
        converged,
        candidate_rms_mm: candidates.iter().map(|c| c.1).collect(),
        chosen_candidate: chosen,
    };
    Ok((t, report))
}

fn anchor_error(a: &EndAnchors, b: &EndAnchors) -> f64 {
    dist(a.bottom, b.bottom).max(dist(a.top, b.top))
}

/// The canonical frame for a mesh without a reference with the roll fixed by the shape:
/// centroid at the origin, the tube's axis (bottom anchor to top anchor, or the first principal
/// axis) along +z, and along x the side the tube bends to ([`bend_direction`], with anchors) or
/// else the second principal axis. The bend
/// is a property of the shape; the second principal axis of a nearly round tube is not (its
/// meshing and small features turn it), so a voxel surface and a mesh of one solid would get
/// frames tens of degrees apart about the axis.
pub fn canonical_frame_by_bend(mesh: &Mesh, anchors: Option<EndAnchors>) -> Similarity {
    frame(mesh, anchors, true)
}

/// The canonical frame for a mesh without a reference: centroid at the origin, the tube's axis
/// (bottom anchor to top anchor, or the first principal axis) along +z, and the second principal
/// axis along x.
pub fn canonical_frame(mesh: &Mesh, anchors: Option<EndAnchors>) -> Similarity {
    frame(mesh, anchors, false)
}

fn frame(mesh: &Mesh, anchors: Option<EndAnchors>, by_bend: bool) -> Similarity {
    let (c, axes, _) = principal_axes(mesh.vertices());
    let mut z = match anchors {
        Some(a) if norm(sub(a.top, a.bottom)) > 0.0 => {
            Vector3::from(sub(a.top, a.bottom)).normalize()
        }
        _ => axes.column(0).into_owned(),
    };
    if z.norm() == 0.0 {
        z = Vector3::z();
    }
    let bend = anchors
        .filter(|_| by_bend)
        .and_then(|a| bend_direction(mesh, &a));
    let mut x: Vector3<f64> = match bend {
        Some(b) => Vector3::from(b),
        None => axes.column(1).into_owned(),
    };
    x -= z * x.dot(&z);
    if x.norm() < 1e-9 {
        x = axes.column(2).into_owned();
        x -= z * x.dot(&z);
    }
    let x = x.normalize();
    let y = z.cross(&x);
    let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    let t = -(r * Vector3::from(c));
    Similarity::from_parts(r, t, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    /// The tube whose vertices `v` are `n_z` rings of `n_theta` (ring j's vertex i at
    /// `j * n_theta + i`), faces outward, with its bottom and top loops.
    fn ring_tube(v: Vec<Point3>, n_theta: usize, n_z: usize) -> (Mesh, Vec<usize>, Vec<usize>) {
        let mut f = Vec::new();
        for j in 0..n_z - 1 {
            for i in 0..n_theta {
                let (a, b) = (j * n_theta + i, j * n_theta + (i + 1) % n_theta);
                let (c, d) = (a + n_theta, b + n_theta);
                f.push([a, b, d]);
                f.push([a, d, c]);
            }
        }
        let bottom = (0..n_theta).collect();
        let top = ((n_z - 1) * n_theta..n_z * n_theta).collect();
        (Mesh::new(v, f).unwrap(), bottom, top)
    }

    /// An open tube along z with a bulge near one end and an elliptic cross-section, so that
    /// the only symmetry left is none: ICP must find the one right pose.
    fn bulged_tube(n_theta: usize, n_z: usize) -> (Mesh, Vec<usize>, Vec<usize>) {
        let mut v = Vec::new();
        for j in 0..n_z {
            let z = 80.0 * j as f64 / (n_z - 1) as f64;
            let bulge = 1.0 + 0.3 * (-((z - 15.0) / 8.0).powi(2)).exp();
            for i in 0..n_theta {
                let a = std::f64::consts::TAU * i as f64 / n_theta as f64;
                let r = 12.0 * bulge * (1.0 + 0.15 * (3.0 * a).cos());
                v.push([1.2 * r * a.cos(), r * a.sin(), z]);
            }
        }
        ring_tube(v, n_theta, n_z)
    }

    fn known() -> Similarity {
        let r = Rotation3::from_euler_angles(0.4, -0.7, 2.1).into_inner();
        Similarity::from_parts(r, Vector3::new(30.0, -12.0, 55.0), 1.15)
    }

    #[test]
    fn umeyama_recovers_an_exact_similarity() {
        let (m, _, _) = bulged_tube(24, 10);
        let t = known();
        let dst = t.apply_all(m.vertices());
        let w = vec![1.0; dst.len()];
        let est = umeyama(m.vertices(), &dst, &w, true);
        for (a, b) in est.apply_all(m.vertices()).iter().zip(&dst) {
            assert!(dist(*a, *b) < 1e-9);
        }
        assert!((est.scale - 1.15).abs() < 1e-12);
    }

    #[test]
    fn inverse_and_composition_agree() {
        let t = known();
        let p = [1.0, 2.0, 3.0];
        assert!(dist(t.inverse().apply(t.apply(p)), p) < 1e-12);
        assert!(dist(t.after(&t.inverse()).apply(p), p) < 1e-12);
    }

    #[test]
    fn icp_recovers_a_known_similarity_from_the_principal_axes_start() {
        let (m, bottom, top) = bulged_tube(48, 40);
        let t = known();
        let target = t.apply_mesh(&m);
        let anchors = (
            EndAnchors::from_loops(&m, &bottom, &top),
            EndAnchors::from_loops(&target, &bottom, &top),
        );
        let (est, report) = align(&m, &target, Some(anchors), &AlignOptions::default()).unwrap();
        let worst = m
            .vertices()
            .iter()
            .map(|&p| dist(est.apply(p), t.apply(p)))
            .fold(0.0, f64::max);
        assert!(
            worst < 0.05,
            "worst vertex error {worst} mm, report {report:?}"
        );
        assert!((est.scale - 1.15).abs() < 1e-3);
        assert!(report.rms_mm < 0.05);
    }

    #[test]
    fn a_featureless_tube_is_not_slid_along_its_axis() {
        // A plain cylinder is invariant to sliding; the reference is the same tube 20 mm longer
        // at the top. Without anchors ICP may put it anywhere along the axis; with the bottom
        // anchors matched it must stay put at the bottom.
        let cyl = |len: f64| {
            let (n_t, n_z) = (40, 30);
            let mut v = Vec::new();
            for j in 0..n_z {
                let z = len * j as f64 / (n_z - 1) as f64;
                for i in 0..n_t {
                    let a = std::f64::consts::TAU * i as f64 / n_t as f64;
                    v.push([12.0 * a.cos(), 12.0 * a.sin(), z]);
                }
            }
            let mut f = Vec::new();
            for j in 0..n_z - 1 {
                for i in 0..n_t {
                    let (a, b) = (j * n_t + i, j * n_t + (i + 1) % n_t);
                    f.push([a, b, b + n_t]);
                    f.push([a, b + n_t, a + n_t]);
                }
            }
            Mesh::new(v, f).unwrap()
        };
        let source = cyl(80.0);
        let target = cyl(80.0);
        let shifted = Similarity {
            translation: [0.0, 0.0, 10.0],
            ..Similarity::identity()
        }
        .apply_mesh(&source);
        let anchors = (
            EndAnchors {
                bottom: [0.0, 0.0, 10.0],
                top: [0.0, 0.0, 90.0],
            },
            EndAnchors {
                bottom: [0.0, 0.0, 0.0],
                top: [0.0, 0.0, 80.0],
            },
        );
        let opts = AlignOptions {
            allow_scale: false,
            ..AlignOptions::default()
        };
        let (est, report) = align(&shifted, &target, Some(anchors), &opts).unwrap();
        let moved = est.apply([0.0, 0.0, 10.0]);
        assert!(
            dist(moved, [0.0, 0.0, 0.0]) < 0.5,
            "bottom centroid ends at {moved:?}; {report:?}"
        );
    }

    /// An open round tube (radius 13 mm) bent in the xz-plane on an arc of radius 150 mm
    /// through 0.5 rad (a 75 mm centerline, its bend towards -x), rings of `n_theta` vertices;
    /// `crowd` moves each ring's vertices towards the angle `crowd_at`, so the two meshings of
    /// one solid differ in where their vertices are dense. Returns the mesh and its end loops.
    fn bent_tube(
        n_theta: usize,
        n_z: usize,
        crowd: f64,
        crowd_at: f64,
    ) -> (Mesh, Vec<usize>, Vec<usize>) {
        let (bend, span, radius) = (150.0, 0.5, 13.0);
        let mut v = Vec::new();
        for j in 0..n_z {
            let phi = span * j as f64 / (n_z - 1) as f64;
            // Centerline (bend (1 - cos phi) towards -x, bend sin phi up z), normal towards -x.
            let c = [-bend * (1.0 - phi.cos()), 0.0, bend * phi.sin()];
            let n = [-phi.cos(), 0.0, phi.sin()];
            let b = [0.0, 1.0, 0.0];
            for i in 0..n_theta {
                let s = std::f64::consts::TAU * i as f64 / n_theta as f64;
                let a = s - crowd * (s - crowd_at).sin();
                let dir = add(scale(n, a.cos()), scale(b, a.sin()));
                v.push(add(c, scale(dir, radius)));
            }
        }
        ring_tube(v, n_theta, n_z)
    }

    #[test]
    fn the_canonical_roll_follows_the_bend_not_the_meshing() {
        // The same bent solid meshed evenly and with its vertices crowded towards +y: the
        // vertex cloud's second principal axis differs between the two, the bend does not.
        let t = known();
        let mut xs = Vec::new();
        for (n_theta, n_z, crowd) in [(48, 40, 0.0), (31, 57, 0.6)] {
            let (m, bottom, top) = bent_tube(n_theta, n_z, crowd, std::f64::consts::FRAC_PI_2);
            let moved = t.apply_mesh(&m);
            let anchors = EndAnchors::from_loops_as_curves(&moved, &bottom, &top);
            let frame = canonical_frame_by_bend(&moved, Some(anchors));
            // The frame's x axis, back in the solid's own coordinates, against the direction
            // from the chord out to the arc (in the xz-plane, away from the bend's centre).
            let x_world = frame.inverse().r() * Vector3::x();
            let x_solid = t.r().transpose() * x_world;
            let (c0, c1) = (
                Vector3::zeros(),
                Vector3::new(-150.0 * (1.0 - 0.5f64.cos()), 0.0, 150.0 * 0.5f64.sin()),
            );
            let chord = (c1 - c0).normalize();
            let out = Vector3::new(chord[2], 0.0, -chord[0]);
            assert!(
                x_solid.dot(&out) > 0.9999,
                "x axis {x_solid:?} (crowd {crowd}) is not the bend direction {out:?}"
            );
            xs.push(x_solid);
        }
        let angle = xs[0].angle(&xs[1]).to_degrees();
        assert!(
            angle < 0.5,
            "the two meshings' frames differ by {angle} degrees"
        );
    }

    #[test]
    fn a_straight_tube_has_no_bend_direction() {
        let (m, bottom, top) = bulged_tube(32, 20);
        let anchors = EndAnchors::from_loops(&m, &bottom, &top);
        assert_eq!(bend_direction(&m, &anchors), None);
    }

    #[test]
    fn icp_with_the_roll_anchor_puts_the_bends_on_each_other() {
        // A coarser meshing aligned onto a finer one of the same bent tube moved by a known
        // similarity: the result is that similarity, roll included. (Point-to-point ICP weighs
        // the surface by its vertices, so a meshing crowded on one side would pull it off.)
        let (target_solid, tb, tt) = bent_tube(48, 40, 0.0, 0.0);
        let (source, sb, st) = bent_tube(31, 57, 0.0, 0.0);
        let t = known();
        let target = t.apply_mesh(&target_solid);
        let anchors = (
            EndAnchors::from_loops_as_curves(&source, &sb, &st),
            EndAnchors::from_loops_as_curves(&target, &tb, &tt),
        );
        let o = AlignOptions {
            roll_weight: 0.05,
            ..AlignOptions::default()
        };
        let (est, report) = align(&source, &target, Some(anchors), &o).unwrap();
        let worst = source
            .vertices()
            .iter()
            .map(|&p| dist(est.apply(p), t.apply(p)))
            .fold(0.0, f64::max);
        assert!(
            worst < 0.3,
            "worst vertex error {worst} mm, report {report:?}"
        );
        let roll = (est.r() * t.r().transpose()).trace();
        let angle = ((roll - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
        assert!(angle < 0.5, "rotation off by {angle} degrees; {report:?}");
    }

    #[test]
    fn canonical_frame_puts_the_axis_on_z_and_the_centroid_at_the_origin() {
        let (m, bottom, top) = bulged_tube(32, 20);
        let moved = known().apply_mesh(&m);
        let anchors = EndAnchors::from_loops(&moved, &bottom, &top);
        let frame = canonical_frame(&moved, Some(anchors));
        let a = anchors.mapped(&frame);
        let axis = crate::mesh::vec3::normalize(sub(a.top, a.bottom));
        assert!(axis[2] > 0.999, "axis {axis:?}");
        let (c, _, _) = principal_axes(&frame.apply_all(moved.vertices()));
        assert!(norm(c) < 1e-9);
    }
}
