//! L2 stretch of a parametrization (Sander et al.; eqs. 19, 20, 22) and its reduction by iterated
//! reweighting of the convex-combination weights (Yoshizawa-Belyaev-Seidel; eq. 21, corrected).

use super::embed::{EmbedError, Embedder, WeightRows};
use crate::mesh::{Mesh, Point3, Topology, vec3};

/// Signed area of a parameter triangle (positive when counter-clockwise).
pub fn signed_area(q: [[f64; 2]; 3]) -> f64 {
    0.5 * ((q[1][0] - q[0][0]) * (q[2][1] - q[0][1]) - (q[2][0] - q[0][0]) * (q[1][1] - q[0][1]))
}

/// L2 stretch sigma(T) = sqrt((Gamma^2 + gamma^2) / 2) of the affine map from parameter triangle
/// `q` to surface triangle `p` (eq. 19), in mm per parameter unit; `None` when `q` is flipped or
/// degenerate (signed area <= 0).
///
/// Gamma^2 + gamma^2 is the trace of the metric tensor, |S_u|^2 + |S_v|^2, so no eigenvalues are
/// needed (Sander, Snyder, Gortler, Hoppe 2001).
pub fn triangle_stretch(p: [Point3; 3], q: [[f64; 2]; 3]) -> Option<f64> {
    let a2 = 2.0 * signed_area(q);
    if a2.is_nan() || a2 <= 0.0 {
        return None;
    }
    let (s, t) = (q.map(|x| x[0]), q.map(|x| x[1]));
    let su = vec3::scale(
        vec3::add(
            vec3::add(
                vec3::scale(p[0], t[1] - t[2]),
                vec3::scale(p[1], t[2] - t[0]),
            ),
            vec3::scale(p[2], t[0] - t[1]),
        ),
        1.0 / a2,
    );
    let sv = vec3::scale(
        vec3::add(
            vec3::add(
                vec3::scale(p[0], s[2] - s[1]),
                vec3::scale(p[1], s[0] - s[2]),
            ),
            vec3::scale(p[2], s[1] - s[0]),
        ),
        1.0 / a2,
    );
    Some((0.5 * (vec3::dot(su, su) + vec3::dot(sv, sv))).sqrt())
}

/// The stretch of a whole parametrization.
#[derive(Debug, Clone, PartialEq)]
pub struct StretchMeasure {
    /// sigma(T_k) per face (eq. 19), mm per parameter unit; infinite for flipped faces.
    pub per_face: Vec<f64>,
    /// sigma(u_j) per vertex (eq. 20), surface-area weighted over its faces.
    pub per_vertex: Vec<f64>,
    /// E (eq. 22), mm per parameter unit.
    pub total: f64,
    /// E * sqrt(parameter area / surface area): dimensionless, 1 for a map that is an isometry up
    /// to one scale, larger otherwise (Sander's normalization).
    pub normalized: f64,
    /// Faces whose parameter triangle has signed area <= 0.
    pub flipped: usize,
}

/// Measures eqs. (19), (20) and (22) for `uv` (one (u, v) per vertex of `mesh`).
pub fn measure(mesh: &Mesh, topo: &Topology, uv: &[[f64; 2]]) -> StretchMeasure {
    let p = mesh.vertices();
    let mut per_face = Vec::with_capacity(mesh.n_faces());
    let mut area = Vec::with_capacity(mesh.n_faces());
    let (mut sum_a, mut sum_a_s2, mut sum_param, mut flipped) = (0.0, 0.0, 0.0, 0);
    for f in mesh.faces() {
        let pt = f.map(|i| p[i]);
        let q = f.map(|i| uv[i]);
        let a = vec3::triangle_area(pt[0], pt[1], pt[2]);
        let s = triangle_stretch(pt, q).unwrap_or(f64::INFINITY);
        if !s.is_finite() {
            flipped += 1;
        }
        sum_a += a;
        sum_a_s2 += a * s * s;
        sum_param += signed_area(q).abs();
        per_face.push(s);
        area.push(a);
    }
    let per_vertex = (0..mesh.n_vertices())
        .map(|j| {
            let (mut num, mut den) = (0.0, 0.0);
            for &f in topo.vertex_faces(j) {
                num += area[f] * per_face[f] * per_face[f];
                den += area[f];
            }
            if den > 0.0 { (num / den).sqrt() } else { 1.0 }
        })
        .collect();
    let total = (sum_a_s2 / sum_a).sqrt();
    StretchMeasure {
        per_face,
        per_vertex,
        total,
        normalized: total * (sum_param / sum_a).sqrt(),
        flipped,
    }
}

/// When to stop reweighting.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct StretchOptions {
    /// Re-solves at most (0 keeps the initial embedding).
    pub max_iterations: usize,
    /// Stop when E decreases by less than this fraction in one iteration.
    pub tolerance: f64,
}

impl Default for StretchOptions {
    fn default() -> Self {
        Self {
            max_iterations: 30,
            tolerance: 1e-4,
        }
    }
}

/// Why the reweighting stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StretchStatus {
    /// E rose (the paper's rule, eq. 22): the previous, lowest iterate is kept.
    Increased,
    /// E fell by less than the tolerance.
    Converged,
    MaxIterations,
    /// An iterate flipped a triangle (rounding in a nearly degenerate region): the previous,
    /// unflipped iterate is kept.
    FlipStopped,
    /// The starting embedding already has flipped triangles; nothing was reweighted.
    InitialFlipped,
}

/// What the stretch minimization did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StretchReport {
    /// Normalized E (dimensionless, 1 = isometric up to scale) of the initial embedding and of
    /// every unflipped iterate after it.
    pub history: Vec<f64>,
    /// Index into `history` of the returned parametrization (the lowest E).
    pub best_iteration: usize,
    /// Re-solves performed.
    pub iterations: usize,
    pub status: StretchStatus,
    /// Normalized E of the returned parametrization.
    pub stretch: f64,
    /// Flipped parameter triangles of the returned parametrization (0 unless `InitialFlipped`).
    pub flipped_triangles: usize,
}

/// Reduces the stretch of `uv0` (eqs. 19-22): reweight `w_jk / sigma(u_k)`, re-solve, repeat,
/// and return the iterate of lowest E with its report. `rows` is updated in place.
pub fn minimize_stretch(
    mesh: &Mesh,
    topo: &Topology,
    rows: &mut WeightRows,
    boundary_uv: &[Option<[f64; 2]>],
    uv0: Vec<[f64; 2]>,
    opts: &StretchOptions,
) -> Result<(Vec<[f64; 2]>, StretchReport), EmbedError> {
    minimize_stretch_with(
        mesh,
        topo,
        rows,
        boundary_uv,
        uv0,
        opts,
        &mut Embedder::default(),
    )
}

/// [`minimize_stretch`] with the embedder that solved `uv0` (`Embedder::embed` on these rows and
/// border): its pattern and symbolic LU serve the iterations too, so the system is analysed
/// once. The same result (the analysis of one pattern is the same whichever solve made it).
pub fn minimize_stretch_with(
    mesh: &Mesh,
    topo: &Topology,
    rows: &mut WeightRows,
    boundary_uv: &[Option<[f64; 2]>],
    uv0: Vec<[f64; 2]>,
    opts: &StretchOptions,
    embedder: &mut Embedder,
) -> Result<(Vec<[f64; 2]>, StretchReport), EmbedError> {
    let mut current = measure(mesh, topo, &uv0);
    let mut report = StretchReport {
        history: vec![current.normalized],
        best_iteration: 0,
        iterations: 0,
        status: StretchStatus::MaxIterations,
        stretch: current.normalized,
        flipped_triangles: current.flipped,
    };
    if current.flipped > 0 {
        report.status = StretchStatus::InitialFlipped;
        return Ok((uv0, report));
    }
    let mut uv = uv0;
    // A sparse LU per iteration, its symbolic part (ordering, elimination structure) shared:
    // reweighting changes the values, never the pattern. A warm-started BiCGSTAB (faer) was
    // tried and needed 120-150 iterations on a 10,000-face bulged tube, 2x slower than the
    // factorization.
    for _ in 0..opts.max_iterations {
        rows.reweight(&current.per_vertex);
        let next_uv = embedder.embed(rows, boundary_uv)?;
        report.iterations += 1;
        let next = measure(mesh, topo, &next_uv);
        if next.flipped > 0 {
            report.status = StretchStatus::FlipStopped;
            break;
        }
        report.history.push(next.normalized);
        if next.normalized > current.normalized {
            report.status = StretchStatus::Increased;
            break;
        }
        let gain = (current.normalized - next.normalized) / current.normalized;
        uv = next_uv;
        current = next;
        report.best_iteration = report.history.len() - 1;
        if gain < opts.tolerance {
            report.status = StretchStatus::Converged;
            break;
        }
    }
    report.stretch = current.normalized;
    report.flipped_triangles = current.flipped;
    Ok((uv, report))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::param::embed::{WeightKind, embed};

    #[test]
    fn stretch_of_known_affine_maps() {
        let q = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]];
        // Isometry: singular values 1, 1.
        let p = [[0.0, 0.0, 5.0], [1.0, 0.0, 5.0], [0.0, 1.0, 5.0]];
        assert!((triangle_stretch(p, q).unwrap() - 1.0).abs() < 1e-14);
        // Scale 3 along u, 1 along v: sqrt((9 + 1) / 2).
        let p = [[0.0; 3], [0.0, 3.0, 0.0], [0.0, 0.0, 1.0]];
        assert!((triangle_stretch(p, q).unwrap() - 5f64.sqrt()).abs() < 1e-14);
        // The same triangle clockwise is flipped.
        assert_eq!(triangle_stretch(p, [q[0], q[2], q[1]]), None);
        assert_eq!(triangle_stretch(p, [q[0], q[1], q[1]]), None);
    }

    #[test]
    fn stretch_is_invariant_under_rigid_motion_of_either_side() {
        let q = [[0.1, 0.2], [0.7, 0.3], [0.4, 0.9]];
        let p = [[1.0, 2.0, 0.5], [2.5, 1.0, 1.0], [0.3, 3.0, 2.0]];
        let s = triangle_stretch(p, q).unwrap();
        let (c, sn) = (0.3f64.cos(), 0.3f64.sin());
        let q_rot = q.map(|x| [c * x[0] - sn * x[1] + 4.0, sn * x[0] + c * x[1] - 1.0]);
        let p_rot = p.map(|x| [x[2] + 1.0, x[0], x[1] - 7.0]);
        assert!((triangle_stretch(p_rot, q_rot).unwrap() - s).abs() < 1e-12);
    }

    /// A surface z = h(x, y) over the unit square grid, border pinned at (x, y).
    fn bumpy_grid(k: usize, h: f64) -> (Mesh, Vec<Option<[f64; 2]>>) {
        let mut v = Vec::new();
        let mut b = Vec::new();
        for j in 0..k {
            for i in 0..k {
                let (x, y) = (i as f64 / (k - 1) as f64, j as f64 / (k - 1) as f64);
                let z = h * (-((x - 0.35).powi(2) + (y - 0.4).powi(2)) / 0.02).exp();
                v.push([x, y, z]);
                let border = i == 0 || j == 0 || i == k - 1 || j == k - 1;
                b.push(border.then_some([x, y]));
            }
        }
        let mut f = Vec::new();
        for j in 0..k - 1 {
            for i in 0..k - 1 {
                let a = j * k + i;
                f.push([a, a + 1, a + k + 1]);
                f.push([a, a + k + 1, a + k]);
            }
        }
        (Mesh::new(v, f).unwrap(), b)
    }

    /// The embedder of the first solve, handed on, gives the iterations of a fresh one bit for bit.
    #[test]
    fn a_shared_embedder_gives_the_fresh_ones_iterates() {
        let (m, b) = bumpy_grid(14, 0.4);
        let topo = Topology::build(&m);
        let opts = StretchOptions::default();
        let mut rows = WeightRows::build(&m, &topo, WeightKind::MeanValue).unwrap();
        let mut shared_rows = rows.clone();
        let uv0 = embed(&rows, &b).unwrap();
        let fresh = minimize_stretch(&m, &topo, &mut rows, &b, uv0.clone(), &opts).unwrap();
        let mut embedder = Embedder::default();
        let uv0_shared = embedder.embed(&shared_rows, &b).unwrap();
        assert_eq!(uv0_shared, uv0);
        let shared = minimize_stretch_with(
            &m,
            &topo,
            &mut shared_rows,
            &b,
            uv0_shared,
            &opts,
            &mut embedder,
        )
        .unwrap();
        assert!(fresh.1.iterations > 0);
        assert_eq!(shared, fresh);
        assert_eq!(shared_rows, rows);
    }

    #[test]
    fn flat_mesh_pinned_to_itself_has_stretch_one_and_stays() {
        let (m, b) = bumpy_grid(8, 0.0);
        let topo = Topology::build(&m);
        let mut rows = WeightRows::build(&m, &topo, WeightKind::MeanValue).unwrap();
        let uv0 = embed(&rows, &b).unwrap();
        let (_, r) =
            minimize_stretch(&m, &topo, &mut rows, &b, uv0, &StretchOptions::default()).unwrap();
        assert!((r.history[0] - 1.0).abs() < 1e-9);
        assert!((r.stretch - 1.0).abs() < 1e-9);
        assert_eq!(r.flipped_triangles, 0);
    }

    #[test]
    fn reweighting_lowers_the_stretch_of_a_bump() {
        let (m, b) = bumpy_grid(25, 0.4);
        let topo = Topology::build(&m);
        let mut rows = WeightRows::build(&m, &topo, WeightKind::MeanValue).unwrap();
        let uv0 = embed(&rows, &b).unwrap();
        let (uv, r) =
            minimize_stretch(&m, &topo, &mut rows, &b, uv0, &StretchOptions::default()).unwrap();
        assert!(r.iterations >= 2, "{r:?}");
        assert!(r.stretch < r.history[0] * 0.97, "{r:?}");
        assert_eq!(r.stretch, r.history[r.best_iteration]);
        assert!(
            r.history[..=r.best_iteration]
                .windows(2)
                .all(|w| w[1] <= w[0])
        );
        let again = measure(&m, &topo, &uv);
        assert_eq!(again.flipped, 0);
        assert!((again.normalized - r.stretch).abs() < 1e-12);
    }

    #[test]
    fn flipped_start_is_reported_not_hidden() {
        let (m, b) = bumpy_grid(5, 0.0);
        let topo = Topology::build(&m);
        let mut rows = WeightRows::build(&m, &topo, WeightKind::Uniform).unwrap();
        let mut uv0 = embed(&rows, &b).unwrap();
        uv0[12] = [0.9, 0.9]; // drag the centre vertex across its neighbours
        let (_, r) =
            minimize_stretch(&m, &topo, &mut rows, &b, uv0, &StretchOptions::default()).unwrap();
        assert_eq!(r.status, StretchStatus::InitialFlipped);
        assert!(r.flipped_triangles > 0);
    }
}
