//! Global least-squares approximation of a regular grid of 3D points by a tensor B-spline
//! surface (SPEC 1.2 step 10, paper 3.2.5; Piegl & Tiller 9.4.3), solved direction by direction.

use nalgebra::DMatrix;

use super::basis::{BasisRow, basis_funs};
use super::knots::{KnotVector, linspace};
use super::surface::BSplineSurface;
use super::{GridOrder, MAX_DEGREE, SplineError};
use crate::mesh::Point3;

/// What to fit: the control net, the degrees and the optional smoothing weight.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct FitOptions {
    /// Control points `[nu, nv]` (default 30 x 30, the paper's resolution).
    pub control: [usize; 2],
    /// Degrees `[pu, pv]` (default quadratic).
    pub degree: [usize; 2],
    /// Weight of a second-difference penalty on the control net, relative to the data term
    /// (dimensionless: scaled by the trace ratio of the two normal matrices). Zero (the
    /// default) is plain least squares; a small value (1e-6) only helps conditioning when
    /// the samples barely satisfy the Schoenberg-Whitney condition.
    pub smoothing: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            control: [30, 30],
            degree: [2, 2],
            smoothing: 0.0,
        }
    }
}

/// How well the surface fits its samples.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FitReport {
    /// Root mean square of `|S(u_k, v_l) - q_kl|` over the samples (units of the points, mm).
    pub rms: f64,
    /// Largest `|S(u_k, v_l) - q_kl|` (mm).
    pub max: f64,
    /// Samples `[m, n]`.
    pub samples: [usize; 2],
    pub control: [usize; 2],
    pub degree: [usize; 2],
    pub smoothing: f64,
    /// Largest ratio of Cholesky pivots (`max L_ii / min L_ii`)^2 of the two normal matrices,
    /// a cheap lower bound of their condition numbers.
    pub condition: [f64; 2],
}

/// Fits a surface to the `m x n` grid `points`: sample `(k, l)`, at
/// `points[order.index(k, l, m, n)]`, was taken at parameters `(us[k], vs[l])` in `[0, 1]`.
///
/// Plain least squares over the grid is `min_C |N_u C N_v^T - Q|_F^2` with the collocation
/// matrices `N_u` (`m x nu`) and `N_v` (`n x nv`), whose normal equations factor as
/// `(N_u^T N_u) C (N_v^T N_v) = N_u^T Q N_v`: two small SPD solves, one per direction, instead of
/// one `(nu nv) x (nu nv)` system. The smoothing term is applied per direction
/// (`N^T N + w D^T D`, `D` the second differences), which keeps that separation.
pub fn fit_grid(
    points: &[Point3],
    us: &[f64],
    vs: &[f64],
    order: GridOrder,
    opts: &FitOptions,
) -> Result<(BSplineSurface, FitReport), SplineError> {
    let (m, n) = (us.len(), vs.len());
    if m < 2 || n < 2 {
        return Err(SplineError::GridTooSmall { m, n });
    }
    if points.len() != m * n {
        return Err(SplineError::WrongLength {
            what: "grid points (us.len() * vs.len())",
            expected: m * n,
            got: points.len(),
        });
    }
    if points.iter().flatten().any(|x| !x.is_finite()) {
        return Err(SplineError::NonFinite {
            what: "sample point",
        });
    }
    if !(opts.smoothing.is_finite() && opts.smoothing >= 0.0) {
        return Err(SplineError::BadSmoothing {
            value: opts.smoothing,
        });
    }
    let ku = KnotVector::clamped_uniform(opts.control[0], opts.degree[0])?;
    let kv = KnotVector::clamped_uniform(opts.control[1], opts.degree[1])?;
    let cu = collocation(&ku, us)?;
    let cv = collocation(&kv, vs)?;
    let (nu, nv) = (ku.n_basis(), kv.n_basis());
    let (pu, pv) = (ku.degree(), kv.degree());

    // T = N_u^T Q, stored nu x (3 n): column 3 l + c is coordinate c of sample column l.
    let mut t = DMatrix::<f64>::zeros(nu, 3 * n);
    for (k, (first, b)) in cu.iter().enumerate() {
        for r in 0..=pu {
            for l in 0..n {
                let q = points[order.index(k, l, m, n)];
                for c in 0..3 {
                    t[(first + r, 3 * l + c)] += b[r] * q[c];
                }
            }
        }
    }
    let (chol_u, cond_u) = normal_factor(&cu, &ku, opts.smoothing, "u")?;
    let x = chol_u.solve(&t); // nu x 3n
    // Y^T = N_v^T X^T, stored nv x (3 nu): column 3 i + c.
    let mut yt = DMatrix::<f64>::zeros(nv, 3 * nu);
    for (l, (first, b)) in cv.iter().enumerate() {
        for r in 0..=pv {
            for i in 0..nu {
                for c in 0..3 {
                    yt[(first + r, 3 * i + c)] += b[r] * x[(i, 3 * l + c)];
                }
            }
        }
    }
    let (chol_v, cond_v) = normal_factor(&cv, &kv, opts.smoothing, "v")?;
    let ct = chol_v.solve(&yt); // nv x 3nu, C^T
    let mut control = vec![[0.0; 3]; nu * nv];
    for i in 0..nu {
        for j in 0..nv {
            control[i * nv + j] = [ct[(j, 3 * i)], ct[(j, 3 * i + 1)], ct[(j, 3 * i + 2)]];
        }
    }
    let surface = BSplineSurface::new(ku, kv, control)?;

    let fitted = surface.eval_grid(us, vs);
    let (mut sum2, mut max) = (0.0f64, 0.0f64);
    for (idx, a) in fitted.iter().enumerate() {
        let b = &points[order.index(idx / n, idx % n, m, n)];
        let d2 = (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2);
        sum2 += d2;
        max = max.max(d2.sqrt());
    }
    let report = FitReport {
        rms: (sum2 / (m * n) as f64).sqrt(),
        max,
        samples: [m, n],
        control: opts.control,
        degree: opts.degree,
        smoothing: opts.smoothing,
        condition: [cond_u, cond_v],
    };
    Ok((surface, report))
}

/// [`fit_grid`] at equally spaced parameters `u_k = k / (m - 1)`, `v_l = l / (n - 1)`: the
/// regular sampling of SPEC 1.2 step 9 (`param::sample_grid` output is
/// `GridOrder::VSlowest`).
pub fn fit_uniform_grid(
    points: &[Point3],
    [m, n]: [usize; 2],
    order: GridOrder,
    opts: &FitOptions,
) -> Result<(BSplineSurface, FitReport), SplineError> {
    fit_grid(
        points,
        &linspace(0.0, 1.0, m),
        &linspace(0.0, 1.0, n),
        order,
        opts,
    )
}

/// Rows of a collocation matrix: for each parameter, the index of its first non-zero basis
/// function and the `p + 1` values.
fn collocation(kv: &KnotVector, ts: &[f64]) -> Result<Vec<(usize, BasisRow)>, SplineError> {
    let (lo, hi) = kv.domain();
    ts.iter()
        .map(|&t| {
            if !t.is_finite() {
                return Err(SplineError::NonFinite { what: "parameter" });
            }
            // A rounding error's worth outside is accepted; anything more is a caller bug.
            let tol = 1e-12 * (hi - lo);
            if t < lo - tol || t > hi + tol {
                return Err(SplineError::ParameterOutsideDomain { value: t, lo, hi });
            }
            let t = t.clamp(lo, hi);
            let s = kv.find_span(t);
            Ok((s - kv.degree(), basis_funs(kv, s, t)))
        })
        .collect()
}

/// Cholesky factor of `N^T N + w D^T D` (`nb x nb`), `D` the `(nb - 2) x nb` second divided
/// differences of the control values over the Greville abscissae and
/// `w = smoothing * tr(N^T N) / tr(D^T D)`; returns the factor and its pivot-ratio condition
/// estimate. Divided differences over the Greville abscissae (not plain `1, -2, 1`, whose
/// clamped-end spacing is uneven) vanish on linear functions, so smoothing never bends a plane.
fn normal_factor(
    rows: &[(usize, BasisRow)],
    kv: &KnotVector,
    smoothing: f64,
    direction: &'static str,
) -> Result<(nalgebra::Cholesky<f64, nalgebra::Dyn>, f64), SplineError> {
    let (nb, p) = (kv.n_basis(), kv.degree());
    debug_assert!(p <= MAX_DEGREE);
    let mut a = DMatrix::<f64>::zeros(nb, nb);
    for (first, b) in rows {
        for r in 0..=p {
            for c in 0..=p {
                a[(first + r, first + c)] += b[r] * b[c];
            }
        }
    }
    if smoothing > 0.0 && nb >= 3 {
        let g = kv.greville();
        let mut d = DMatrix::<f64>::zeros(nb, nb);
        for i in 0..nb - 2 {
            let (h0, h1, h2) = (g[i + 1] - g[i], g[i + 2] - g[i + 1], g[i + 2] - g[i]);
            // Degree 0 has repeated-free Greville points too, but guard a zero spacing anyway.
            if h0 <= 0.0 || h1 <= 0.0 {
                continue;
            }
            let w = [2.0 / (h0 * h2), -2.0 / (h0 * h1), 2.0 / (h1 * h2)];
            for r in 0..3 {
                for c in 0..3 {
                    d[(i + r, i + c)] += w[r] * w[c];
                }
            }
        }
        let scale = smoothing * a.trace() / d.trace();
        a += d * scale;
    }
    let chol = nalgebra::Cholesky::new(a).ok_or(SplineError::SingularFit { direction })?;
    let diag = chol.l_dirty().diagonal();
    let (lo, hi) = diag.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &x| {
        (lo.min(x), hi.max(x))
    });
    let cond = (hi / lo).powi(2);
    // A pivot this small means some basis function has (almost) no samples in its support:
    // the fit would be arbitrary there.
    if !(cond.is_finite() && cond < 1e14) {
        return Err(SplineError::SingularFit { direction });
    }
    Ok((chol, cond))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::vec3;
    use crate::spline::surface::tests::wavy;
    use std::f64::consts::PI;

    fn check(points: &[Point3], m: usize, n: usize, opts: &FitOptions, rms: f64, max: f64) {
        let (s, r) = fit_uniform_grid(points, [m, n], GridOrder::USlowest, opts).unwrap();
        assert_eq!(s.size(), opts.control);
        assert!(r.rms <= rms, "rms {} > {rms}", r.rms);
        assert!(r.max <= max, "max {} > {max}", r.max);
        assert!(r.rms <= r.max + 1e-15);
    }

    #[test]
    fn reproduces_a_surface_of_the_same_space() {
        let truth = wavy([2, 2], [30, 30]);
        let pts = truth.sample_grid(51, 51);
        let (s, r) =
            fit_uniform_grid(&pts, [51, 51], GridOrder::USlowest, &FitOptions::default()).unwrap();
        assert!(r.rms < 1e-10 && r.max < 1e-10, "{r:?}");
        let worst = s
            .control()
            .iter()
            .zip(truth.control())
            .map(|(a, b)| vec3::dist(*a, *b))
            .fold(0.0, f64::max);
        assert!(worst < 1e-10, "control points differ by {worst}");
        // Also between the samples.
        for &(u, v) in &[(0.013, 0.77), (0.5, 0.5), (0.991, 0.004)] {
            assert!(vec3::dist(s.point(u, v), truth.point(u, v)) < 1e-10);
        }
    }

    #[test]
    fn reproduces_cubic_space_with_non_square_grid() {
        let truth = wavy([3, 2], [12, 9]);
        let (us, vs) = (linspace(0.0, 1.0, 40), linspace(0.0, 1.0, 23));
        let pts = truth.eval_grid(&us, &vs);
        let opts = FitOptions {
            control: [12, 9],
            degree: [3, 2],
            smoothing: 0.0,
        };
        let (_, r) = fit_grid(&pts, &us, &vs, GridOrder::USlowest, &opts).unwrap();
        assert!(r.max < 1e-10, "{r:?}");
    }

    #[test]
    fn v_slowest_order_gives_the_same_surface() {
        // The layout of `param::sample_grid`: index j * m + i.
        let truth = wavy([2, 2], [30, 30]);
        let (m, n) = (51, 41);
        let u_slow = truth.sample_grid(m, n);
        let mut v_slow = vec![[0.0; 3]; m * n];
        for i in 0..m {
            for j in 0..n {
                v_slow[j * m + i] = u_slow[i * n + j];
            }
        }
        let o = FitOptions::default();
        let (a, ra) = fit_uniform_grid(&u_slow, [m, n], GridOrder::USlowest, &o).unwrap();
        let (b, rb) = fit_uniform_grid(&v_slow, [m, n], GridOrder::VSlowest, &o).unwrap();
        assert!(ra.max < 1e-10 && rb.max < 1e-10);
        for (x, y) in a.control().iter().zip(b.control()) {
            assert!(vec3::dist(*x, *y) < 1e-12);
        }
    }

    #[test]
    fn cylinder_fits_with_small_error() {
        // A 12 mm radius, 60 mm long tube cut open along a generatrix (SPEC 1.2 step 8 layout).
        let (m, n) = (51, 51);
        let mut pts = Vec::new();
        for k in 0..m {
            let u = k as f64 / (m - 1) as f64;
            for l in 0..n {
                let v = l as f64 / (n - 1) as f64;
                let a = 2.0 * PI * u;
                pts.push([12.0 * a.cos(), 12.0 * a.sin(), 60.0 * v]);
            }
        }
        check(&pts, m, n, &FitOptions::default(), 5e-3, 2e-2);
    }

    #[test]
    fn smoothing_keeps_planes_exact_and_changes_little() {
        // Second differences of a plane's control net vanish, so smoothing cannot bend it.
        let mut pts = Vec::new();
        for k in 0..51 {
            for l in 0..51 {
                let (u, v) = (k as f64 / 50.0, l as f64 / 50.0);
                pts.push([3.0 * u, 2.0 * v - u, 1.0 + 0.5 * u + 0.25 * v]);
            }
        }
        let opts = FitOptions {
            smoothing: 1e-3,
            ..FitOptions::default()
        };
        check(&pts, 51, 51, &opts, 1e-12, 1e-12);
        // A tiny weight barely moves a curved fit.
        let truth = wavy([2, 2], [30, 30]);
        let curved = truth.sample_grid(51, 51);
        let opts = FitOptions {
            smoothing: 1e-8,
            ..FitOptions::default()
        };
        check(&curved, 51, 51, &opts, 1e-5, 1e-4);
    }

    #[test]
    fn too_few_samples_is_a_singular_fit() {
        let truth = wavy([2, 2], [30, 30]);
        let pts = truth.sample_grid(10, 51);
        let err = fit_uniform_grid(&pts, [10, 51], GridOrder::USlowest, &FitOptions::default())
            .unwrap_err();
        assert_eq!(err, SplineError::SingularFit { direction: "u" });
        // Smoothing regularizes the same problem.
        let opts = FitOptions {
            smoothing: 1e-6,
            ..FitOptions::default()
        };
        assert!(fit_uniform_grid(&pts, [10, 51], GridOrder::USlowest, &opts).is_ok());
    }

    #[test]
    fn bad_input_is_an_error() {
        let pts = vec![[0.0; 3]; 51 * 51];
        let o = FitOptions::default();
        assert!(matches!(
            fit_uniform_grid(&pts, [51, 50], GridOrder::USlowest, &o),
            Err(SplineError::WrongLength { .. })
        ));
        assert!(matches!(
            fit_uniform_grid(&pts[..1], [1, 1], GridOrder::USlowest, &o),
            Err(SplineError::GridTooSmall { .. })
        ));
        let mut nan = pts.clone();
        nan[7][1] = f64::NAN;
        assert!(matches!(
            fit_uniform_grid(&nan, [51, 51], GridOrder::USlowest, &o),
            Err(SplineError::NonFinite { .. })
        ));
        let us: Vec<f64> = linspace(0.0, 1.1, 51);
        assert!(matches!(
            fit_grid(&pts, &us, &linspace(0.0, 1.0, 51), GridOrder::USlowest, &o),
            Err(SplineError::ParameterOutsideDomain { .. })
        ));
        let neg = FitOptions {
            smoothing: -1.0,
            ..o
        };
        assert!(matches!(
            fit_uniform_grid(&pts, [51, 51], GridOrder::USlowest, &neg),
            Err(SplineError::BadSmoothing { .. })
        ));
    }

    /// Timing of the default 51 x 51 -> 30 x 30 fit; run with
    /// `cargo test --release --lib spline::fit -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn timing_default_fit() {
        let truth = wavy([2, 2], [30, 30]);
        let pts = truth.sample_grid(51, 51);
        let reps = 200;
        let t0 = std::time::Instant::now();
        let c0 = crate::spline::thread_cpu_seconds().unwrap_or(f64::NAN);
        for _ in 0..reps {
            std::hint::black_box(
                fit_uniform_grid(&pts, [51, 51], GridOrder::USlowest, &FitOptions::default())
                    .unwrap(),
            );
        }
        let us = t0.elapsed().as_secs_f64() / reps as f64 * 1e6;
        let cpu = (crate::spline::thread_cpu_seconds().unwrap_or(f64::NAN) - c0) / reps as f64;
        println!(
            "fit 51x51 -> 30x30 degree 2: {us:.1} us wall, {:.1} us cpu per fit",
            cpu * 1e6
        );
    }
}
