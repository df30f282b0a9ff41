//! The description length objective (eqs. 10-11, 14a) and its derivative in each eigenvalue,
//! and lambda_cut from the landmark resolution and the shapes' scale.

use crate::mesh::Point3;
use crate::mesh::vec3::dist;

/// Each mode's contribution L_m (eq. 10): 1 + log(lambda / lambda_cut) above the cut,
/// lambda / lambda_cut below; continuous, with a continuous first derivative at the cut.
pub fn mode_length(lambda: f64, lambda_cut: f64) -> f64 {
    if lambda >= lambda_cut {
        1.0 + (lambda / lambda_cut).ln()
    } else {
        lambda / lambda_cut
    }
}

/// dL_m / dlambda: 1 / lambda above the cut, 1 / lambda_cut below.
pub fn mode_length_derivative(lambda: f64, lambda_cut: f64) -> f64 {
    if lambda >= lambda_cut {
        1.0 / lambda
    } else {
        1.0 / lambda_cut
    }
}

/// f = sum over the modes of L_m (eq. 10 / 14a).
pub fn description_length(eigenvalues: &[f64], lambda_cut: f64) -> f64 {
    eigenvalues
        .iter()
        .map(|&l| mode_length(l, lambda_cut))
        .sum()
}

/// lambda_cut = 2 l_min / r_max (eq. 11): l_min the smallest edge of the landmark grids
/// (`grid` = [nu, nv], u slowest: landmark `i * nv + j`), r_max the radius of the largest sphere around
/// any shape, taken about its centroid (an upper bound of the minimal enclosing sphere's radius
/// within a factor of 2, and deterministic). Fixed from a run's initial landmarks, because l_min
/// is not differentiable in the coefficients.
pub fn lambda_cut(shapes: &[Vec<Point3>], grid: [usize; 2]) -> f64 {
    let [nu, nv] = grid;
    let mut l_min = f64::INFINITY;
    let mut r_max: f64 = 0.0;
    for s in shapes {
        for i in 0..nu {
            for j in 0..nv {
                let p = s[i * nv + j];
                if i + 1 < nu {
                    l_min = l_min.min(dist(p, s[(i + 1) * nv + j]));
                }
                if j + 1 < nv {
                    l_min = l_min.min(dist(p, s[i * nv + j + 1]));
                }
            }
        }
        let n = s.len().max(1) as f64;
        let c = s.iter().fold([0.0; 3], |a, p| {
            [a[0] + p[0] / n, a[1] + p[1] / n, a[2] + p[2] / n]
        });
        r_max = r_max.max(s.iter().map(|&p| dist(p, c)).fold(0.0, f64::max));
    }
    // Coincident landmarks (a collapsed grid row) would give 0; keep the cut positive.
    (2.0 * l_min / r_max).max(f64::MIN_POSITIVE)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mode_length_is_c1_at_the_cut() {
        let c = 0.3;
        let h = 1e-9;
        assert!((mode_length(c - h, c) - mode_length(c + h, c)).abs() < 1e-8);
        assert!((mode_length_derivative(c - h, c) - mode_length_derivative(c + h, c)).abs() < 1e-6);
        for &l in &[0.01, 0.2, 0.5, 3.0] {
            let fd = (mode_length(l + 1e-7, c) - mode_length(l - 1e-7, c)) / 2e-7;
            assert!((fd - mode_length_derivative(l, c)).abs() < 1e-6);
        }
    }

    #[test]
    fn lambda_cut_of_a_unit_grid() {
        // A 3 x 2 grid (u slowest) with spacing 1 along u and 2 along v: l_min = 1; centroid-based radius of the corners.
        let s = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [2.0, 0.0, 0.0],
            [0.0, 2.0, 0.0],
            [1.0, 2.0, 0.0],
            [2.0, 2.0, 0.0],
        ];
        let r = (1.0f64 + 1.0).sqrt();
        assert!((lambda_cut(&[s], [3, 2]) - 2.0 / r).abs() < 1e-12);
    }
}
