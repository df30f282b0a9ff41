//! Non-shrinking mesh smoothing (SPEC 1.2 stage 4): Taubin's lambda/mu filter on the umbrella
//! Laplacian, boundary fixed by default, reporting displacement, radius and volume change.
//!
//! A plain Laplacian step `p += lambda L(p)` damps every frequency, the tube's own curvature
//! included, so a tube shrinks toward its axis. Taubin alternates a shrinking step (lambda > 0)
//! with an inflating one (mu < -lambda): frequencies below the pass band k_PB = 1/lambda + 1/mu
//! pass almost unchanged, noise above it is damped (Taubin 1995, "A signal processing approach
//! to fair surface design").

use nalgebra::{Matrix3, SymmetricEigen};

use super::report;
use super::{Mesh, MeshError, Point3, Topology, vec3};

/// Taubin smoothing parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SmoothOptions {
    /// Shrinking factor of the first half-step, in (0, 1]. Default 0.5.
    pub lambda: f64,
    /// Inflating factor of the second half-step, below -lambda. Default -0.53, which gives a
    /// pass band k_PB = 1/lambda + 1/mu = 0.113, just above the 0.01..0.1 Taubin suggests, so
    /// that a tube's own curvature (k about 0.006 for 48 vertices around, 0.02 for 25) passes.
    pub mu: f64,
    /// Number of lambda/mu pairs. Default 20. The gain per pair at Laplacian frequency k is
    /// (1 - lambda k)(1 - mu k); over 20 pairs vertex-scale noise (k near 1, a wavelength of
    /// about two edges) is damped about 200-fold and k = 0.5 three-fold, while everything below
    /// k_PB (features spanning ten or more edges) keeps its amplitude within 2 %.
    pub iterations: usize,
    /// Keep boundary vertices where they are, so planar trimmed ends stay planar. When false,
    /// a boundary vertex moves by the Laplacian along its loop only (so a planar loop stays in
    /// its plane but is smoothed within it).
    pub fix_boundary: bool,
    /// After filtering, move every free vertex along its normal by one common offset so that
    /// the (capped) volume is the input's again. Taubin's filter is not exactly neutral below
    /// its pass band: the gain (1 - lambda k)(1 - mu k) peaks at 1.00085 per iteration near
    /// k = 0.057, so a coarse tube (20 to 30 vertices around, k about 0.02) inflates by about
    /// 1 % in radius and 2 % in volume over 20 iterations. Default true; skipped when the mesh
    /// has no defined volume ([`SmoothReport::volume`] is `None`).
    pub preserve_volume: bool,
}

impl Default for SmoothOptions {
    fn default() -> Self {
        Self {
            lambda: 0.5,
            mu: -0.53,
            iterations: 20,
            fix_boundary: true,
            preserve_volume: true,
        }
    }
}

/// Most iterations accepted: well past any useful setting, small enough to bound a job's time.
pub const MAX_ITERATIONS: usize = 10_000;

/// Change of the enclosed volume (mm^3).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VolumeChange {
    pub before: f64,
    pub after: f64,
    /// `after / before - 1`.
    pub relative_change: f64,
    /// True when the mesh is open and its boundary loops were capped by fans to their centroids
    /// ([`report::capped_volume`]); with the boundary fixed the caps do not move, so the change
    /// is the tube's own.
    pub capped: bool,
}

/// What smoothing did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SmoothReport {
    /// Lambda/mu pairs applied.
    pub iterations: usize,
    /// Pass-band frequency 1/lambda + 1/mu of the filter.
    pub pass_band: f64,
    /// Vertices held in place (boundary vertices when fixed, and vertices with no neighbour).
    pub fixed_vertices: usize,
    /// Mean and largest distance (mm) each vertex moved.
    pub mean_displacement: f64,
    pub max_displacement: f64,
    /// Mean distance (mm) of the vertices to the input's principal axis, before and after; the
    /// same axis is used for both so the numbers compare.
    pub mean_radius_before: f64,
    pub mean_radius_after: f64,
    /// `mean_radius_after / mean_radius_before - 1`.
    pub radius_change: f64,
    /// `None` when a boundary is not made of closed loops, so no volume is defined.
    pub volume: Option<VolumeChange>,
    /// The common normal offset (mm) that restored the volume (`preserve_volume`); 0 when not
    /// applied. Negative means the filter had inflated the mesh.
    pub volume_offset: f64,
}

/// Why the options cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SmoothError {
    #[error("lambda must be in (0, 1] (got {value}); the default is 0.5")]
    InvalidLambda { value: f64 },
    #[error(
        "mu must be finite and below -lambda = {} (got {mu}), so that the pass band \
         1/lambda + 1/mu is positive; the default is -0.53",
        -.lambda
    )]
    InvalidMu { lambda: f64, mu: f64 },
    #[error("iterations must be at most {max} (got {value})")]
    TooManyIterations { value: usize, max: usize },
    #[error("internal: smoothing produced no valid mesh: {0}")]
    Mesh(#[from] MeshError),
}

/// Taubin lambda/mu smoothing with the umbrella (uniform) Laplacian
/// `L(p_i) = (1/|N(i)|) sum_{j in N(i)} (p_j - p_i)`: per iteration `p += lambda L(p)`, then
/// `p += mu L(p)`, each half-step computed from the positions of the previous one (Jacobi), so
/// the result does not depend on vertex order. Connectivity is unchanged.
///
/// Uniform weights, not cotangent ones, because they also even out the vertex spacing the later
/// stages (decimation, parametrization) prefer, and they stay bounded on the slivers raw
/// segmentations contain.
pub fn smooth(mesh: &Mesh, options: &SmoothOptions) -> Result<(Mesh, SmoothReport), SmoothError> {
    let SmoothOptions {
        lambda,
        mu,
        iterations,
        fix_boundary,
        preserve_volume,
    } = *options;
    if !(lambda > 0.0 && lambda <= 1.0) {
        return Err(SmoothError::InvalidLambda { value: lambda });
    }
    if !(mu.is_finite() && mu < -lambda) {
        return Err(SmoothError::InvalidMu { lambda, mu });
    }
    if iterations > MAX_ITERATIONS {
        return Err(SmoothError::TooManyIterations {
            value: iterations,
            max: MAX_ITERATIONS,
        });
    }
    let topo = mesh.topology();
    let stencil = Stencil::new(topo, fix_boundary);

    let before = mesh.vertices();
    let mut p = before.to_vec();
    let mut scratch = p.clone();
    for _ in 0..iterations {
        stencil.step(&p, &mut scratch, lambda);
        stencil.step(&scratch, &mut p, mu);
    }

    let loops = volume_loops(topo);
    let mut volume_offset = 0.0;
    if let (true, Some(loops)) = (preserve_volume, &loops) {
        let target = report::capped_volume(mesh, loops);
        // Boundary vertices stay out of it even when smoothed, so ends stay in their planes.
        let free: Vec<usize> = (0..p.len())
            .filter(|&v| stencil.moves(v) && !topo.is_boundary_vertex(v))
            .collect();
        volume_offset = restore_volume(&mut p, mesh.faces(), loops, &free, target);
    }

    let n = p.len().max(1) as f64;
    let moved: Vec<f64> = before
        .iter()
        .zip(&p)
        .map(|(a, b)| vec3::dist(*a, *b))
        .collect();
    let axis = principal_axis(before);
    let (r0, r1) = (mean_radius(before, &axis), mean_radius(&p, &axis));
    let out = mesh.with_vertices(p)?;
    let volume = loops.map(|loops| {
        let (v0, v1) = (
            report::capped_volume(mesh, &loops),
            report::capped_volume(&out, &loops),
        );
        VolumeChange {
            before: v0,
            after: v1,
            relative_change: if v0 != 0.0 { v1 / v0 - 1.0 } else { 0.0 },
            capped: !loops.is_empty(),
        }
    });
    let report = SmoothReport {
        iterations,
        pass_band: 1.0 / lambda + 1.0 / mu,
        fixed_vertices: stencil.fixed,
        mean_displacement: moved.iter().sum::<f64>() / n,
        max_displacement: moved.iter().copied().fold(0.0, f64::max),
        mean_radius_before: r0,
        mean_radius_after: r1,
        radius_change: if r0 > 0.0 { r1 / r0 - 1.0 } else { 0.0 },
        volume,
        volume_offset,
    };
    Ok((out, report))
}

/// Moves the `free` vertices of `p` along their area-weighted normals by one offset `d` so that
/// the capped volume is `target`; returns the `d` (mm) applied. Newton on V(d), with dV/dd the
/// area around the free vertices (a third of each incident face's area per vertex), which the
/// normals' own orientation makes right for either winding; a few steps reach rounding level.
///
/// Safeguarded, because the slope is only right for a coherently wound surface: a step is kept
/// only when it shrinks the volume error and moves no more than the mean edge length; otherwise
/// the best offset so far stays (0 at worst, the filter's plain result).
fn restore_volume(
    p: &mut [Point3],
    faces: &[[usize; 3]],
    loops: &[Vec<usize>],
    free: &[usize],
    target: f64,
) -> f64 {
    let n = p.len();
    let mut normal = vec![[0.0; 3]; n];
    let mut vertex_area = vec![0.0; n];
    let mut edge_sum = 0.0;
    for f in faces {
        let [a, b, c] = f.map(|i| p[i]);
        let fn_ = vec3::triangle_normal(a, b, c);
        let third = vec3::norm(fn_) / 6.0;
        for &i in f {
            normal[i] = vec3::add(normal[i], fn_);
            vertex_area[i] += third;
        }
        edge_sum += vec3::dist(a, b) + vec3::dist(b, c) + vec3::dist(c, a);
    }
    let max_offset = edge_sum / (3 * faces.len()).max(1) as f64;
    let slope: f64 = free.iter().map(|&v| vertex_area[v]).sum();
    if !(slope > 0.0 && max_offset > 0.0) {
        return 0.0;
    }
    for &v in free {
        normal[v] = vec3::normalize(normal[v]);
    }
    let base = p.to_vec();
    let apply = |p: &mut [Point3], d: f64| {
        for &v in free {
            p[v] = vec3::add(base[v], vec3::scale(normal[v], d));
        }
    };
    let mut d = 0.0;
    let mut err = target - report::capped_volume_of(p, faces, loops);
    for _ in 0..6 {
        // NaN (a soup with no defined volume) stops as surely as convergence does.
        if err.is_nan() || err.abs() <= 1e-13 * target.abs() {
            break;
        }
        let trial = d + err / slope;
        if trial.is_nan() || trial.abs() > max_offset {
            break;
        }
        apply(p, trial);
        let trial_err = target - report::capped_volume_of(p, faces, loops);
        if trial_err.is_nan() || trial_err.abs() >= err.abs() {
            apply(p, d);
            break;
        }
        (d, err) = (trial, trial_err);
    }
    d
}

/// Neighbour lists in compressed rows; a row is empty for a vertex that does not move.
struct Stencil {
    start: Vec<usize>,
    neighbors: Vec<usize>,
    fixed: usize,
}

impl Stencil {
    fn new(topo: &Topology, fix_boundary: bool) -> Self {
        let n = topo.n_vertices();
        let mut start = Vec::with_capacity(n + 1);
        let mut neighbors = Vec::new();
        let mut fixed = 0;
        start.push(0);
        for v in 0..n {
            let row_start = neighbors.len();
            if topo.is_boundary_vertex(v) {
                if !fix_boundary {
                    // Along the boundary only, so the loop is smoothed as a curve.
                    for &e in topo.vertex_edges(v) {
                        if topo.is_boundary_edge(e) {
                            let [a, b] = topo.edges()[e].v;
                            neighbors.push(if a == v { b } else { a });
                        }
                    }
                }
            } else {
                neighbors.extend(topo.neighbors(v));
            }
            if neighbors.len() == row_start {
                fixed += 1;
            }
            start.push(neighbors.len());
        }
        Self {
            start,
            neighbors,
            fixed,
        }
    }

    /// Whether vertex `v` is smoothed (not held in place).
    fn moves(&self, v: usize) -> bool {
        self.start[v + 1] > self.start[v]
    }

    /// `to = from + factor L(from)`.
    fn step(&self, from: &[Point3], to: &mut [Point3], factor: f64) {
        for (v, out) in to.iter_mut().enumerate() {
            let row = &self.neighbors[self.start[v]..self.start[v + 1]];
            let p = from[v];
            if row.is_empty() {
                *out = p;
                continue;
            }
            let mut sum = [0.0; 3];
            for &w in row {
                sum = vec3::add(sum, from[w]);
            }
            let lap = vec3::sub(vec3::scale(sum, 1.0 / row.len() as f64), p);
            *out = vec3::add(p, vec3::scale(lap, factor));
        }
    }
}

/// A line through `point` along the unit vector `direction`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Axis {
    pub point: Point3,
    pub direction: Point3,
}

/// The principal axis of a point set: through the centroid, along the eigenvector of the largest
/// eigenvalue of the 3 x 3 covariance (for a tube longer than wide, its length direction).
pub fn principal_axis(points: &[Point3]) -> Axis {
    let n = points.len().max(1) as f64;
    let c = points
        .iter()
        .fold([0.0; 3], |s, &p| vec3::add(s, vec3::scale(p, 1.0 / n)));
    let mut cov = Matrix3::<f64>::zeros();
    for p in points {
        let d = vec3::sub(*p, c);
        for i in 0..3 {
            for j in 0..3 {
                cov[(i, j)] += d[i] * d[j] / n;
            }
        }
    }
    let eig = SymmetricEigen::new(cov);
    let k = eig.eigenvalues.imax();
    let e = eig.eigenvectors.column(k);
    Axis {
        point: c,
        direction: vec3::normalize([e[0], e[1], e[2]]),
    }
}

/// Mean distance (mm) of the points to the axis line.
pub fn mean_radius(points: &[Point3], axis: &Axis) -> f64 {
    let n = points.len().max(1) as f64;
    points
        .iter()
        .map(|&p| {
            let d = vec3::sub(p, axis.point);
            let along = vec3::dot(d, axis.direction);
            vec3::norm(vec3::sub(d, vec3::scale(axis.direction, along)))
        })
        .sum::<f64>()
        / n
}

/// The loops that cap the mesh for its volume: none for a closed mesh; `None` when a boundary
/// is not a set of closed loops (an open chain, or a loop too short to enclose anything).
fn volume_loops(topo: &Topology) -> Option<Vec<Vec<usize>>> {
    let loops = topo.boundary_loops();
    let n_boundary = topo.edges().iter().filter(|e| e.faces.len() == 1).count();
    let mut loop_edges = 0;
    for cycle in &loops {
        if cycle.len() < 3 {
            return None;
        }
        for i in 0..cycle.len() {
            let e = topo.find_edge(cycle[i], cycle[(i + 1) % cycle.len()])?;
            if !topo.is_boundary_edge(e) {
                return None; // the walk broke off: an open chain
            }
            loop_edges += 1;
        }
    }
    (loop_edges == n_boundary).then_some(loops)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::report::tests::frustum;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::f64::consts::PI;

    /// Moves every non-boundary vertex radially (from the z axis) by a uniform random amount in
    /// [-amplitude, amplitude].
    fn roughen(mesh: &Mesh, amplitude: f64, seed: u64) -> Mesh {
        let topo = Topology::build(mesh);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let v = mesh
            .vertices()
            .iter()
            .enumerate()
            .map(|(i, &p)| {
                if topo.is_boundary_vertex(i) {
                    return p;
                }
                let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
                let s = 1.0 + rng.random_range(-amplitude..=amplitude) / r;
                [p[0] * s, p[1] * s, p[2]]
            })
            .collect();
        mesh.with_vertices(v).unwrap()
    }

    /// Mean angle (rad) between the normals of faces sharing an edge.
    fn normal_variation(mesh: &Mesh) -> f64 {
        let topo = Topology::build(mesh);
        let v = mesh.vertices();
        let normal = |f: usize| {
            let [a, b, c] = mesh.faces()[f].map(|i| v[i]);
            vec3::normalize(vec3::triangle_normal(a, b, c))
        };
        let angles: Vec<f64> = topo
            .edges()
            .iter()
            .filter(|e| e.faces.len() == 2)
            .map(|e| {
                vec3::dot(normal(e.faces[0]), normal(e.faces[1]))
                    .clamp(-1.0, 1.0)
                    .acos()
            })
            .collect();
        angles.iter().sum::<f64>() / angles.len() as f64
    }

    /// Plain Laplacian smoothing with the same stencil: `steps` steps of `lambda`.
    fn laplacian(mesh: &Mesh, lambda: f64, steps: usize) -> Mesh {
        let stencil = Stencil::new(&Topology::build(mesh), true);
        let mut p = mesh.vertices().to_vec();
        let mut q = p.clone();
        for _ in 0..steps {
            stencil.step(&p, &mut q, lambda);
            std::mem::swap(&mut p, &mut q);
        }
        mesh.with_vertices(p).unwrap()
    }

    /// A closed UV sphere of radius `r` with outward faces.
    fn sphere(n_lat: usize, n_lon: usize, r: f64) -> Mesh {
        let mut v = vec![[0.0, 0.0, r]];
        for i in 1..n_lat {
            let th = PI * i as f64 / n_lat as f64;
            for j in 0..n_lon {
                let ph = 2.0 * PI * j as f64 / n_lon as f64;
                v.push([
                    r * th.sin() * ph.cos(),
                    r * th.sin() * ph.sin(),
                    r * th.cos(),
                ]);
            }
        }
        let south = v.len();
        v.push([0.0, 0.0, -r]);
        let at = |i: usize, j: usize| 1 + (i - 1) * n_lon + j % n_lon;
        let mut f = Vec::new();
        for j in 0..n_lon {
            f.push([0, at(1, j), at(1, j + 1)]);
            f.push([south, at(n_lat - 1, j + 1), at(n_lat - 1, j)]);
        }
        for i in 1..n_lat - 1 {
            for j in 0..n_lon {
                let (a, b, c, d) = (at(i, j), at(i, j + 1), at(i + 1, j), at(i + 1, j + 1));
                f.push([a, c, d]);
                f.push([a, d, b]);
            }
        }
        Mesh::new(v, f).unwrap()
    }

    #[test]
    fn noisy_cylinder_gets_smoother_without_shrinking_where_laplacian_shrinks() {
        let clean = frustum(48, 40, 10.0, 10.0, 60.0);
        let noisy = roughen(&clean, 0.3, 7);
        let (out, r) = smooth(&noisy, &SmoothOptions::default()).unwrap();
        let (nv_clean, nv_noisy, nv_out) = (
            normal_variation(&clean),
            normal_variation(&noisy),
            normal_variation(&out),
        );
        eprintln!(
            "normal variation clean {nv_clean:.4} noisy {nv_noisy:.4} taubin {nv_out:.4}; \
             radius change {:.4} %",
            100.0 * r.radius_change
        );
        assert!(nv_out < 0.6 * nv_noisy, "{nv_out} vs {nv_noisy}");
        assert!(r.radius_change.abs() < 0.01, "{}", r.radius_change);
        assert!((r.mean_radius_after - 10.0).abs() < 0.1);
        assert_eq!(r.iterations, 20);
        assert!(r.mean_displacement > 0.05 && r.mean_displacement < 0.3);
        let vol = r
            .volume
            .expect("open tube with closed loops has a capped volume");
        assert!(vol.capped);
        assert!(vol.relative_change.abs() < 0.02, "{vol:?}");

        // The same number of plain Laplacian steps shrinks the tube clearly.
        let lap = laplacian(&noisy, 0.5, 40);
        let axis = principal_axis(noisy.vertices());
        let shrink = mean_radius(lap.vertices(), &axis) / r.mean_radius_before - 1.0;
        eprintln!("laplacian radius change {:.2} %", 100.0 * shrink);
        assert!(shrink < -0.03, "{shrink}");
    }

    #[test]
    fn fixed_boundary_keeps_planar_ends_exactly() {
        let noisy = roughen(&frustum(24, 12, 5.0, 4.0, 20.0), 0.2, 3);
        let (out, r) = smooth(&noisy, &SmoothOptions::default()).unwrap();
        let topo = Topology::build(&noisy);
        let boundary: Vec<usize> = (0..noisy.n_vertices())
            .filter(|&v| topo.is_boundary_vertex(v))
            .collect();
        assert_eq!(r.fixed_vertices, boundary.len());
        for &v in &boundary {
            assert_eq!(out.vertices()[v], noisy.vertices()[v]);
        }
        assert!(r.max_displacement > 0.0);
    }

    #[test]
    fn free_boundary_moves_within_its_plane() {
        let base = frustum(24, 12, 5.0, 4.0, 20.0);
        // Make the ends wavy within their planes.
        let v: Vec<Point3> = base
            .vertices()
            .iter()
            .enumerate()
            .map(|(i, &p)| {
                let s = if i % 2 == 0 { 1.05 } else { 0.95 };
                [p[0] * s, p[1] * s, p[2]]
            })
            .collect();
        let wavy = base.with_vertices(v).unwrap();
        let opts = SmoothOptions {
            fix_boundary: false,
            ..Default::default()
        };
        let (out, r) = smooth(&wavy, &opts).unwrap();
        assert_eq!(r.fixed_vertices, 0);
        let topo = Topology::build(&wavy);
        let mut moved = 0;
        for v in (0..wavy.n_vertices()).filter(|&v| topo.is_boundary_vertex(v)) {
            let (a, b) = (wavy.vertices()[v], out.vertices()[v]);
            assert!((a[2] - b[2]).abs() < 1e-12, "vertex {v} left its end plane");
            if vec3::dist(a, b) > 1e-3 {
                moved += 1;
            }
        }
        assert_eq!(moved, 48);
    }

    #[test]
    fn closed_sphere_keeps_its_volume_under_taubin_not_under_laplacian() {
        let s = sphere(24, 48, 10.0);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let noisy = s
            .with_vertices(
                s.vertices()
                    .iter()
                    .map(|&p| vec3::scale(p, 1.0 + rng.random_range(-0.02..=0.02)))
                    .collect(),
            )
            .unwrap();
        let (out, r) = smooth(&noisy, &SmoothOptions::default()).unwrap();
        let vol = r.volume.expect("closed mesh");
        assert!(!vol.capped);
        assert!(vol.before > 0.9 * 4.0 / 3.0 * PI * 1000.0);
        assert!(vol.relative_change.abs() < 0.02, "{vol:?}");
        assert!(normal_variation(&out) < normal_variation(&noisy));
        let lap = laplacian(&noisy, 0.5, 40);
        let v_lap = report::capped_volume(&lap, &[]);
        assert!(v_lap / vol.before - 1.0 < -0.05, "{}", v_lap / vol.before);
    }

    #[test]
    fn volume_is_restored_where_taubin_inflates_a_coarse_tube() {
        // 20 vertices around: the tube's curvature sits near the filter's peak gain.
        let tube = frustum(20, 15, 10.0, 10.0, 60.0);
        let raw = SmoothOptions {
            preserve_volume: false,
            ..Default::default()
        };
        let (_, r_raw) = smooth(&tube, &raw).unwrap();
        let inflation = r_raw.volume.unwrap().relative_change;
        eprintln!(
            "plain Taubin inflates a 20-around tube by {:.3} %",
            100.0 * inflation
        );
        assert!(inflation > 0.005, "{inflation}");
        assert_eq!(r_raw.volume_offset, 0.0);

        let (out, r) = smooth(&tube, &SmoothOptions::default()).unwrap();
        assert!(
            r.volume.as_ref().unwrap().relative_change.abs() < 1e-9,
            "{r:?}"
        );
        assert!(
            r.volume_offset < 0.0,
            "inflation is undone by moving inward"
        );
        // The offset is one common distance along the normals, boundary untouched.
        let topo = Topology::build(&tube);
        for v in (0..tube.n_vertices()).filter(|&v| topo.is_boundary_vertex(v)) {
            assert_eq!(out.vertices()[v], tube.vertices()[v]);
        }
    }

    #[test]
    fn clean_plane_is_a_fixed_point() {
        // A flat grid: every interior Laplacian is tangential and zero at a regular vertex.
        let n = 6;
        let v: Vec<Point3> = (0..n * n)
            .map(|i| [(i % n) as f64, (i / n) as f64, 0.0])
            .collect();
        let mut f = Vec::new();
        for y in 0..n - 1 {
            for x in 0..n - 1 {
                let a = y * n + x;
                f.push([a, a + 1, a + n + 1]);
                f.push([a, a + n + 1, a + n]);
            }
        }
        let m = Mesh::new(v, f).unwrap();
        let (out, r) = smooth(&m, &SmoothOptions::default()).unwrap();
        assert!(r.max_displacement < 1e-12, "{}", r.max_displacement);
        assert_eq!(out.faces(), m.faces());
    }

    #[test]
    fn bad_options_are_refused() {
        let m = frustum(8, 3, 1.0, 1.0, 1.0);
        let with = |lambda, mu, iterations| SmoothOptions {
            lambda,
            mu,
            iterations,
            ..Default::default()
        };
        for lambda in [0.0, -0.1, 1.5, f64::NAN] {
            assert!(matches!(
                smooth(&m, &with(lambda, -0.53, 10)),
                Err(SmoothError::InvalidLambda { .. })
            ));
        }
        for mu in [-0.4, 0.1, f64::NEG_INFINITY, f64::NAN] {
            assert!(matches!(
                smooth(&m, &with(0.5, mu, 10)),
                Err(SmoothError::InvalidMu { .. })
            ));
        }
        assert!(matches!(
            smooth(&m, &with(0.5, -0.53, MAX_ITERATIONS + 1)),
            Err(SmoothError::TooManyIterations { .. })
        ));
        let (out, r) = smooth(&m, &with(0.5, -0.53, 0)).unwrap();
        assert_eq!((out, r.mean_displacement), (m, 0.0));
    }

    #[test]
    fn principal_axis_of_a_tube_is_its_length() {
        let tube = frustum(16, 10, 2.0, 2.0, 30.0);
        let axis = principal_axis(tube.vertices());
        assert!(axis.direction[2].abs() > 1.0 - 1e-12);
        assert!((axis.point[2] - 15.0).abs() < 1e-9);
        assert!((mean_radius(tube.vertices(), &axis) - 2.0).abs() < 1e-9);
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(300))]
        /// Any soup (inconsistent windings, fins, degenerate faces) smooths to finite positions,
        /// with its boundary in place and the volume correction within its bound.
        #[test]
        fn any_soup_smooths_to_finite_positions(
            v in proptest::collection::vec([-5.0f64..5.0, -5.0f64..5.0, -5.0f64..5.0], 3..14),
            f in proptest::collection::vec([0usize..14, 0usize..14, 0usize..14], 1..40),
        ) {
            let n = v.len();
            let faces: Vec<[usize; 3]> = f.iter().map(|t| t.map(|i| i % n)).collect();
            let m = Mesh::new(v, faces).unwrap();
            let (out, r) = smooth(&m, &SmoothOptions::default()).unwrap();
            proptest::prop_assert!(out.vertices().iter().flatten().all(|c| c.is_finite()));
            proptest::prop_assert!(r.mean_displacement.is_finite() && r.radius_change.is_finite());
            let topo = Topology::build(&m);
            for i in (0..n).filter(|&i| topo.is_boundary_vertex(i)) {
                proptest::prop_assert_eq!(out.vertices()[i], m.vertices()[i]);
            }
            // The safeguarded correction never leaves the volume further off than no
            // correction would.
            let plain = SmoothOptions { preserve_volume: false, ..Default::default() };
            let (_, r_plain) = smooth(&m, &plain).unwrap();
            if let (Some(a), Some(b)) = (&r.volume, &r_plain.volume) {
                if a.after.is_finite() && b.after.is_finite() {
                    proptest::prop_assert!(
                        (a.after - a.before).abs() <= (b.after - b.before).abs() * (1.0 + 1e-9) + 1e-12
                    );
                }
            }
        }
    }
}
