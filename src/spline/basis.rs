//! The non-zero B-spline basis functions at a parameter and their derivatives (Cox-de Boor
//! recursion in the triangular form of Piegl & Tiller, algorithms A2.2 and A2.3).
//!
//! Written by hand rather than taken from a crate: the hot loops of the optimizer evaluate these
//! millions of times, and this form works in fixed-size stack arrays with no allocation.

use super::MAX_DEGREE;
use super::knots::KnotVector;

/// Values of the `p + 1` basis functions `B_{s-p}, ..., B_s` that are non-zero on span `s`
/// (entries past `p` are zero).
pub type BasisRow = [f64; MAX_DEGREE + 1];

/// The `p + 1` non-zero basis functions at `t` on span `span` (A2.2): entry `r` is
/// `B_{span - p + r, p}(t)`. They are non-negative and sum to one inside the domain; outside
/// it they are the polynomial continuation of the span's pieces.
///
/// `span` must come from [`KnotVector::find_span`] (or be any non-empty span `p <= s < n`).
#[inline]
pub fn basis_funs(kv: &KnotVector, span: usize, t: f64) -> BasisRow {
    let p = kv.degree();
    let k = kv.knots();
    let mut n = [0.0; MAX_DEGREE + 1];
    let mut left = [0.0; MAX_DEGREE + 1];
    let mut right = [0.0; MAX_DEGREE + 1];
    n[0] = 1.0;
    for j in 1..=p {
        left[j] = t - k[span + 1 - j];
        right[j] = k[span + j] - t;
        let mut saved = 0.0;
        for r in 0..j {
            // right[r+1] + left[j-r] = k[span+r+1] - k[span+1-j+r] >= k[span+1] - k[span] > 0
            // on a non-empty span, so this never divides by zero.
            let temp = n[r] / (right[r + 1] + left[j - r]);
            n[r] = saved + right[r + 1] * temp;
            saved = left[j - r] * temp;
        }
        n[j] = saved;
    }
    n
}

/// The non-zero basis functions at `t` and their first derivatives, the hot path of landmark
/// evaluation: A2.2 with the last step's quotients kept, since
/// `B'_{i,p} = p (B_{i,p-1} / (t_{i+p} - t_i) - B_{i+1,p-1} / (t_{i+p+1} - t_{i+1}))` and those
/// quotients are exactly the `temp` values of A2.2's final round. Cheaper than [`ders_basis_funs`].
#[inline]
pub fn basis_funs_d1(kv: &KnotVector, span: usize, t: f64) -> (BasisRow, BasisRow) {
    let p = kv.degree();
    let k = kv.knots();
    let mut n = [0.0; MAX_DEGREE + 1];
    let mut d = [0.0; MAX_DEGREE + 1];
    let mut q = [0.0; MAX_DEGREE + 1];
    let mut left = [0.0; MAX_DEGREE + 1];
    let mut right = [0.0; MAX_DEGREE + 1];
    n[0] = 1.0;
    for j in 1..=p {
        left[j] = t - k[span + 1 - j];
        right[j] = k[span + j] - t;
        let mut saved = 0.0;
        for r in 0..j {
            let temp = n[r] / (right[r + 1] + left[j - r]);
            q[r] = temp;
            n[r] = saved + right[r + 1] * temp;
            saved = left[j - r] * temp;
        }
        n[j] = saved;
    }
    if p > 0 {
        let pf = p as f64;
        d[0] = -pf * q[0];
        for r in 1..p {
            d[r] = pf * (q[r - 1] - q[r]);
        }
        d[p] = pf * q[p - 1];
    }
    (n, d)
}

/// The non-zero basis functions at `t` and their derivatives (A2.3): on return
/// `ders[d][r] = d^d/dt^d B_{span - p + r, p}(t)` for `d < ders.len()`. Derivatives of order
/// above `p` are zero. Units: `1 / (parameter unit)^d`.
pub fn ders_basis_funs(kv: &KnotVector, span: usize, t: f64, ders: &mut [BasisRow]) {
    let p = kv.degree();
    let k = kv.knots();
    let n_ders = ders.len().saturating_sub(1);
    for row in ders.iter_mut() {
        *row = [0.0; MAX_DEGREE + 1];
    }
    if ders.is_empty() {
        return;
    }
    // ndu: upper triangle holds basis functions of rising degree, lower triangle the knot
    // differences used as denominators.
    let mut ndu = [[0.0; MAX_DEGREE + 1]; MAX_DEGREE + 1];
    let mut left = [0.0; MAX_DEGREE + 1];
    let mut right = [0.0; MAX_DEGREE + 1];
    ndu[0][0] = 1.0;
    for j in 1..=p {
        left[j] = t - k[span + 1 - j];
        right[j] = k[span + j] - t;
        let mut saved = 0.0;
        for r in 0..j {
            ndu[j][r] = right[r + 1] + left[j - r];
            let temp = ndu[r][j - 1] / ndu[j][r];
            ndu[r][j] = saved + right[r + 1] * temp;
            saved = left[j - r] * temp;
        }
        ndu[j][j] = saved;
    }
    for j in 0..=p {
        ders[0][j] = ndu[j][p];
    }
    let top = n_ders.min(p);
    let mut a = [[0.0; MAX_DEGREE + 1]; 2];
    for r in 0..=p {
        let (mut s1, mut s2) = (0usize, 1usize);
        a[0][0] = 1.0;
        for kk in 1..=top {
            let mut d = 0.0;
            let rk = r as isize - kk as isize;
            let pk = p - kk;
            if rk >= 0 {
                let rk = rk as usize;
                a[s2][0] = a[s1][0] / ndu[pk + 1][rk];
                d = a[s2][0] * ndu[rk][pk];
            }
            let j1: usize = if rk >= -1 { 1 } else { (-rk) as usize };
            let j2: usize = if r as isize - 1 <= pk as isize {
                kk - 1
            } else {
                p - r
            };
            for j in j1..=j2 {
                let idx = (rk + j as isize) as usize;
                a[s2][j] = (a[s1][j] - a[s1][j - 1]) / ndu[pk + 1][idx];
                d += a[s2][j] * ndu[idx][pk];
            }
            if r <= pk {
                a[s2][kk] = -a[s1][kk - 1] / ndu[pk + 1][r];
                d += a[s2][kk] * ndu[r][pk];
            }
            ders[kk][r] = d;
            std::mem::swap(&mut s1, &mut s2);
        }
    }
    // Multiply by p! / (p - k)!.
    let mut fac = p as f64;
    for kk in 1..=top {
        for j in 0..=p {
            ders[kk][j] *= fac;
        }
        fac *= (p - kk) as f64;
    }
}

/// The basis at one parameter, for callers off the hot path: the span, the index of the first
/// non-zero function, and `ders[d][r]` = d-th derivative of `B_{first + r}`.
#[derive(Debug, Clone, PartialEq)]
pub struct BasisAt {
    pub span: usize,
    pub first: usize,
    pub ders: Vec<BasisRow>,
}

/// Finds the span of `t` and evaluates the non-zero basis functions and `n_ders` derivatives.
pub fn eval_basis(kv: &KnotVector, t: f64, n_ders: usize) -> BasisAt {
    let span = kv.find_span(t);
    let mut ders = vec![[0.0; MAX_DEGREE + 1]; n_ders + 1];
    ders_basis_funs(kv, span, t, &mut ders);
    BasisAt {
        span,
        first: span - kv.degree(),
        ders,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Independent reference: the textbook Cox-de Boor recursion for one function, with 0/0 = 0
    /// and the right end of the domain closed.
    fn cox_de_boor(k: &[f64], i: usize, p: usize, t: f64) -> f64 {
        if p == 0 {
            let last = *k.last().unwrap();
            let inside = k[i] <= t && t < k[i + 1];
            // Close the last non-empty interval at the right end.
            let at_end = t == last && k[i + 1] == last && k[i] < last;
            return if inside || at_end { 1.0 } else { 0.0 };
        }
        let mut v = 0.0;
        let d1 = k[i + p] - k[i];
        if d1 > 0.0 {
            v += (t - k[i]) / d1 * cox_de_boor(k, i, p - 1, t);
        }
        let d2 = k[i + p + 1] - k[i + 1];
        if d2 > 0.0 {
            v += (k[i + p + 1] - t) / d2 * cox_de_boor(k, i + 1, p - 1, t);
        }
        v
    }

    fn knot_vectors() -> Vec<KnotVector> {
        vec![
            KnotVector::clamped_uniform(12, 2).unwrap(),
            KnotVector::clamped_uniform(30, 2).unwrap(),
            KnotVector::clamped_uniform(7, 3).unwrap(),
            KnotVector::clamped_uniform(9, 5).unwrap(),
            KnotVector::clamped_uniform(4, 1).unwrap(),
            KnotVector::new(vec![0., 0., 0., 0.2, 0.2, 0.7, 1., 1., 1.], 6, 2).unwrap(),
        ]
    }

    #[test]
    fn partition_of_unity_and_non_negativity() {
        for kv in knot_vectors() {
            for i in 0..=997 {
                let t = i as f64 / 997.0;
                let b = eval_basis(&kv, t, 0);
                let sum: f64 = b.ders[0][..=kv.degree()].iter().sum();
                assert!((sum - 1.0).abs() < 1e-14, "sum {sum} at {t}");
                assert!(b.ders[0].iter().all(|&x| x >= -1e-16));
            }
        }
    }

    #[test]
    fn matches_cox_de_boor_and_local_support() {
        for kv in knot_vectors() {
            let p = kv.degree();
            for i in 0..=200 {
                let t = i as f64 / 200.0;
                let b = eval_basis(&kv, t, 0);
                for f in 0..kv.n_basis() {
                    let want = cox_de_boor(kv.knots(), f, p, t);
                    let got = if (b.first..=b.first + p).contains(&f) {
                        b.ders[0][f - b.first]
                    } else {
                        0.0
                    };
                    assert!((got - want).abs() < 1e-13, "B_{f}({t}) {got} vs {want}");
                    // Local support: B_f vanishes outside [k_f, k_{f+p+1}].
                    if t < kv.knots()[f] || t > kv.knots()[f + p + 1] {
                        assert_eq!(got, 0.0);
                    }
                }
            }
        }
    }

    #[test]
    fn known_values_uniform_quadratic() {
        // Knots 0,0,0,1/3,2/3,1,1,1 (Piegl & Tiller ex. 2.3 scaled): at t = 1/2 (span 3, the
        // middle one) the local uniform quadratic pieces give 1/8, 3/4, 1/8.
        let kv = KnotVector::clamped_uniform(5, 2).unwrap();
        let b = eval_basis(&kv, 0.5, 2);
        assert_eq!(b.span, 3);
        assert_eq!(b.first, 1);
        let want = [0.125, 0.75, 0.125];
        for r in 0..3 {
            assert!((b.ders[0][r] - want[r]).abs() < 1e-15);
        }
        // Derivatives: uniform spacing h = 1/3, B' = (-1/2, 0, 1/2) * 2 / h... exactly
        // (-1.5, 0, 1.5); second derivatives (1, -2, 1) / h^2 = (9, -18, 9).
        let want1 = [-1.5, 0.0, 1.5];
        let want2 = [9.0, -18.0, 9.0];
        for r in 0..3 {
            assert!((b.ders[1][r] - want1[r]).abs() < 1e-13);
            assert!((b.ders[2][r] - want2[r]).abs() < 1e-12);
        }
        // Clamped ends interpolate: B_0(0) = 1, B_{n-1}(1) = 1.
        assert_eq!(eval_basis(&kv, 0.0, 0).ders[0][0], 1.0);
        let end = eval_basis(&kv, 1.0, 0);
        assert_eq!(end.first + 2, 4);
        assert!((end.ders[0][2] - 1.0).abs() < 1e-15);
    }

    #[test]
    fn derivatives_match_central_differences() {
        for kv in knot_vectors() {
            let p = kv.degree();
            let h = 1e-6;
            for i in 1..100 {
                let t = i as f64 / 100.0 + 0.0031;
                let span = kv.find_span(t);
                // Stay inside one span so the differences see one polynomial.
                let (a, b) = (kv.knots()[span], kv.knots()[span + 1]);
                if t - h <= a || t + h >= b {
                    continue;
                }
                let mut d = vec![[0.0; MAX_DEGREE + 1]; p + 2];
                ders_basis_funs(&kv, span, t, &mut d);
                for order in 1..=p + 1 {
                    let mut lo = vec![[0.0; MAX_DEGREE + 1]; order];
                    let mut hi = vec![[0.0; MAX_DEGREE + 1]; order];
                    ders_basis_funs(&kv, span, t - h, &mut lo);
                    ders_basis_funs(&kv, span, t + h, &mut hi);
                    for r in 0..=p {
                        let fd = (hi[order - 1][r] - lo[order - 1][r]) / (2.0 * h);
                        let scale = 1.0 + d[order][r].abs();
                        assert!(
                            (fd - d[order][r]).abs() / scale < 1e-5,
                            "order {order} r {r} t {t}: {} vs fd {fd}",
                            d[order][r]
                        );
                    }
                }
                // Derivatives above the degree vanish.
                assert!(d[p + 1].iter().all(|&x| x == 0.0));
                // Derivatives of a partition of unity sum to zero.
                let s1: f64 = d[1][..=p].iter().sum();
                assert!(s1.abs() < 1e-9 * (1.0 + d[1][0].abs()));
            }
        }
    }

    #[test]
    fn first_derivative_fast_path_matches_a2_3() {
        for kv in knot_vectors() {
            for i in 0..=300 {
                let t = i as f64 / 300.0;
                let s = kv.find_span(t);
                let (n, d) = basis_funs_d1(&kv, s, t);
                let mut full = [[0.0; MAX_DEGREE + 1]; 2];
                ders_basis_funs(&kv, s, t, &mut full);
                for r in 0..=kv.degree() {
                    assert!((n[r] - full[0][r]).abs() < 1e-14);
                    assert!((d[r] - full[1][r]).abs() < 1e-11 * (1.0 + d[r].abs()));
                }
            }
        }
    }

    #[test]
    fn basis_funs_equals_row_zero_of_derivatives() {
        let kv = KnotVector::clamped_uniform(9, 5).unwrap();
        for i in 0..=50 {
            let t = i as f64 / 50.0;
            let s = kv.find_span(t);
            let a = basis_funs(&kv, s, t);
            let mut d = [[0.0; MAX_DEGREE + 1]; 3];
            ders_basis_funs(&kv, s, t, &mut d);
            for r in 0..=5 {
                assert!((a[r] - d[0][r]).abs() < 1e-15);
            }
        }
    }
}
