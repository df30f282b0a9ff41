//! One Gauss-Newton step of pose and mode coefficients together: point-to-plane plus a small
//! point-to-point term over the pairs, a Mahalanobis prior eta |beta|^2 on the coefficients.

use nalgebra::{DMatrix, DVector, Rotation3, Vector3};

use super::pairs::Pair;
use crate::mesh::Point3;
use crate::mesh::align::Similarity;
use crate::mesh::vec3::{add, cross, dot, scale, sub};

/// Weight of the point-to-point rows relative to the point-to-plane row of a pair: enough to
/// hold a tube against sliding along itself, small enough to keep point-to-plane's fast
/// convergence.
const POINT_WEIGHT: f64 = 0.1;
/// Largest relative scale change per step.
const MAX_SCALE_STEP: f64 = 0.05;
/// Largest rotation per step (rad).
const MAX_ROTATION_STEP: f64 = 0.2;

/// What a step needs besides the pairs.
pub(super) struct Step<'a> {
    pub mean: &'a [Point3],
    /// sqrt(lambda_m) phi_m, n_modes x n_P: the derivative of every landmark by beta_m.
    pub basis: &'a [Vec<Point3>],
    /// Centre of the incremental rotation and scale (the mean's centroid), for conditioning.
    pub centre: Point3,
    /// c = n_P / sigma^2: the data term counts as one observation per landmark.
    pub data_weight: f64,
    /// eta of the prior.
    pub regularization: f64,
    pub allow_scale: bool,
    /// 1 / sd^2 of the log-normal prior on the pose scale about 1 (0: none).
    pub scale_prior: f64,
}

fn bary_point(pts: &[Point3], p: &Pair) -> Point3 {
    let mut x = [0.0; 3];
    for a in 0..3 {
        x = add(x, scale(pts[p.verts[a]], p.bary[a]));
    }
    x
}

/// Minimizes, linearized about `t`,
/// c sum_pairs w [ (n . r)^2 + POINT_WEIGHT |r|^2 ] + eta |beta|^2,
/// r = inc(t(q)) - (a + J beta), over the increment inc (rotation omega, translation tau and,
/// with scale, a relative scale sigma, all about `centre`) and beta itself. Returns the new pose
/// `inc after t` and the new coefficients.
///
/// The residuals are measured in the scan's frame, |r| / s for the pose scale s (t takes the
/// scan into the model frame): measured in the model frame, shrinking the scan would shrink
/// every residual, and where the scan leaves the length unobserved (ends beyond the model's,
/// a cut end) the fit would grow the model for that alone (pose scale 1.12 against a true 1.00
/// on the bench case). Linearized, |inc(x) - m| / (s (1 + sigma)) is
/// (x - m + sigma (m - centre) + ...) / s: the scale column takes the model point, not the scan
/// point, and every row the weight 1 / s^2.
pub(super) fn step(
    s: &Step,
    pairs: &[Pair],
    t: &Similarity,
    beta: &[f64],
) -> (Similarity, Vec<f64>) {
    // Residuals in the scan's frame: the model-frame residual divided by the pose scale.
    let frame_weight = 1.0 / (t.scale * t.scale);
    let nm = s.basis.len();
    let np = if s.allow_scale { 7 } else { 6 };
    let n = np + nm;
    let mut a = DMatrix::<f64>::zeros(n, n);
    let mut b = DVector::<f64>::zeros(n);
    let mut g = vec![0.0; n];
    let mut jm = vec![[0.0; 3]; nm];
    let e = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let add_row = |g: &[f64], rhs: f64, w: f64, a: &mut DMatrix<f64>, b: &mut DVector<f64>| {
        for i in 0..n {
            if g[i] == 0.0 {
                continue;
            }
            b[i] += w * g[i] * rhs;
            for j in i..n {
                a[(i, j)] += w * g[i] * g[j];
            }
        }
    };
    for p in pairs {
        let x = t.apply(p.scan);
        let d = sub(x, s.centre);
        let mean = bary_point(s.mean, p);
        for (m, j) in jm.iter_mut().enumerate() {
            *j = bary_point(&s.basis[m], p);
        }
        let r0 = sub(x, mean);
        // The model point at the current coefficients, relative to the centre: residuals are
        // measured in the scan's frame (divided by the scale), so growing the scale shrinks
        // the model point, not the scan point (see the doc comment).
        let mut m_cur = mean;
        for (j, b) in jm.iter().zip(beta) {
            m_cur = add(m_cur, scale(*j, *b));
        }
        let dm = sub(m_cur, s.centre);
        let w = s.data_weight * p.weight * frame_weight;
        // Point-to-plane: n . (x + omega x d + tau + sigma d - mean - J beta).
        let nn = p.normal;
        let dn = cross(d, nn);
        g[..3].copy_from_slice(&dn);
        g[3..6].copy_from_slice(&nn);
        if s.allow_scale {
            g[6] = dot(nn, dm);
        }
        for m in 0..nm {
            g[np + m] = -dot(jm[m], nn);
        }
        add_row(&g, -dot(nn, r0), w, &mut a, &mut b);
        // Point-to-point, one row per axis k.
        for k in 0..3 {
            for i in 0..3 {
                g[i] = cross(e[i], d)[k];
                g[3 + i] = e[k][i];
            }
            if s.allow_scale {
                g[6] = dm[k];
            }
            for m in 0..nm {
                g[np + m] = -jm[m][k];
            }
            add_row(&g, -r0[k], w * POINT_WEIGHT, &mut a, &mut b);
        }
    }
    for i in 0..n {
        for j in 0..i {
            a[(i, j)] = a[(j, i)];
        }
    }
    for m in 0..nm {
        a[(np + m, np + m)] += s.regularization;
    }
    // The scale after the step is about t.scale (1 + sigma), so log s ~ log t.scale + sigma.
    if s.allow_scale && s.scale_prior > 0.0 {
        a[(6, 6)] += s.scale_prior;
        b[6] -= s.scale_prior * t.scale.ln();
    }
    // A whisker of damping on the pose keeps a degenerate pair set (a perfect cylinder spun
    // about its axis) solvable; it is far below any real curvature term.
    let trace: f64 = (0..np).map(|i| a[(i, i)]).sum::<f64>() / np as f64;
    for i in 0..np {
        a[(i, i)] += 1e-9 * trace.max(1e-300);
    }
    let x: Vec<f64> = match a.clone().cholesky() {
        Some(ch) => ch.solve(&b).iter().copied().collect(),
        None => a
            .svd(true, true)
            .solve(&b, 1e-12)
            .map(|x| x.iter().copied().collect())
            .unwrap_or_else(|_| vec![0.0; n]),
    };
    let mut omega = Vector3::new(x[0], x[1], x[2]);
    if omega.norm() > MAX_ROTATION_STEP {
        omega *= MAX_ROTATION_STEP / omega.norm();
    }
    let sigma = if s.allow_scale {
        x[6].clamp(-MAX_SCALE_STEP, MAX_SCALE_STEP)
    } else {
        0.0
    };
    let r = Rotation3::new(omega);
    let sc = 1.0 + sigma;
    let c = Vector3::from(s.centre);
    let tr = c + Vector3::new(x[3], x[4], x[5]) - r * c * sc;
    let m = r.matrix();
    let inc = Similarity {
        rotation: std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)])),
        translation: [tr[0], tr[1], tr[2]],
        scale: sc,
    };
    (inc.after(t), x[np..].to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Pairs whose model points are landmarks of a fixed cloud and whose scan points are the
    /// cloud under a known small motion: one step of a linear problem lands close to the answer.
    #[test]
    fn a_small_rigid_motion_is_undone_in_a_few_steps() {
        let mean: Vec<Point3> = (0..60)
            .map(|k| {
                let a = k as f64 * 0.7;
                [10.0 * a.cos(), 7.0 * a.sin(), k as f64 * 0.5]
            })
            .collect();
        let (sn, cs) = 0.05f64.sin_cos();
        let motion = Similarity {
            rotation: [[cs, -sn, 0.0], [sn, cs, 0.0], [0.0, 0.0, 1.0]],
            translation: [0.3, -0.2, 0.5],
            scale: 1.0,
        };
        let scan: Vec<Point3> = motion.inverse().apply_all(&mean);
        let pairs: Vec<Pair> = scan
            .iter()
            .enumerate()
            .map(|(k, &q)| Pair {
                scan: q,
                verts: [k; 3],
                bary: [1.0, 0.0, 0.0],
                normal: crate::mesh::vec3::normalize([mean[k][0], mean[k][1], 0.0]),
                weight: 1.0 / 60.0,
            })
            .collect();
        let s = Step {
            mean: &mean,
            basis: &[],
            centre: [0.0, 0.0, 15.0],
            data_weight: 60.0,
            regularization: 1.0,
            allow_scale: true,
            scale_prior: 0.0,
        };
        let mut t = Similarity::identity();
        for _ in 0..5 {
            t = step(&s, &pairs, &t, &[]).0;
        }
        let err = scan
            .iter()
            .zip(&mean)
            .map(|(q, m)| crate::mesh::vec3::dist(t.apply(*q), *m))
            .fold(0.0, f64::max);
        assert!(err < 1e-6, "max error {err}");
        assert!((t.scale - 1.0).abs() < 1e-8);
    }
}
