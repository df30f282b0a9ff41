//! A B-spline surface converted once into one polynomial patch per knot span (Taylor form about
//! the span's centre), for the optimizer's inner loop: `S`, `S_u`, `S_v` by Horner's rule with
//! no span search by bisection, no Cox-de Boor recursion and no division.
//!
//! The conversion is exact up to rounding (each span's piece of a B-spline surface is a
//! polynomial of degree `(p, q)`), so [`PolynomialSurface::d1`] agrees with
//! [`BSplineSurface::d1`] to a few ulps, on the same span (the same rule at knots and outside
//! the domain as [`KnotVector::find_span`]).

use super::MAX_DEGREE;
use super::basis::{BasisRow, ders_basis_funs};
use super::knots::KnotVector;
use super::surface::{BSplineSurface, SurfaceDerivs};
use crate::mesh::Point3;

/// The non-empty spans of one knot vector: where each starts, and the point each patch is
/// expanded about.
#[derive(Debug, Clone, PartialEq)]
struct Spans {
    /// `knots[s]` of the non-empty spans `s`, ascending.
    start: Vec<f64>,
    /// The expansion point of each span (its centre).
    origin: Vec<f64>,
    /// `(first knot, 1 / span width)` when every span has the same width: the span is guessed
    /// by one multiply, then corrected by a step.
    uniform: Option<(f64, f64)>,
}

impl Spans {
    fn new(kv: &KnotVector) -> (Self, Vec<usize>) {
        let spans = kv.spans();
        let start: Vec<f64> = spans.iter().map(|s| s.1).collect();
        let origin = spans.iter().map(|s| 0.5 * (s.1 + s.2)).collect();
        let (a, b) = kv.domain();
        let width = (b - a) / spans.len() as f64;
        let uniform = spans
            .iter()
            .all(|s| ((s.2 - s.1) - width).abs() <= 1e-12 * width)
            .then_some((a, 1.0 / width));
        let index = spans.iter().map(|s| s.0).collect();
        (
            Self {
                start,
                origin,
                uniform,
            },
            index,
        )
    }

    /// The span of `t` as [`KnotVector::find_span`] picks it (`knots[s] <= t < knots[s + 1]`,
    /// the right end in the last span, outside the domain the end spans), as an index into
    /// the non-empty spans.
    #[inline(always)]
    fn locate(&self, t: f64) -> usize {
        let last = self.start.len() - 1;
        match self.uniform {
            Some((a, inv_w)) => {
                // The guess, cast to `i64` (NaN gives 0) and clamped into range as integers:
                // the same index as a saturating cast to `usize` and `min`, with a cheaper
                // conversion.
                let mut k = ((((t - a) * inv_w) as i64).clamp(0, last as i64)) as usize;
                if k > 0 && t < self.start[k] {
                    k -= 1;
                } else if k < last && t >= self.start[k + 1] {
                    k += 1;
                }
                k
            }
            None => self.start.partition_point(|&s| s <= t).clamp(1, last + 1) - 1,
        }
    }
}

/// A tensor B-spline surface as per-span polynomial patches: on span `(k, l)`,
/// `S(u, v) = sum_(a <= p, b <= q) C_ab (u - u_k)^a (v - v_l)^b` with `(u_k, v_l)` the span's
/// centre. Built once per surface (`O(spans (p+1)^2 (q+1)^2)`), then read only.
///
/// Memory: `(p+1)(q+1)` points per span, 169 KiB for a 30 x 30 quadratic surface.
#[derive(Debug, Clone, PartialEq)]
pub struct PolynomialSurface {
    degree: [usize; 2],
    u: Spans,
    v: Spans,
    /// `C_ab` of span `(k, l)` at `((k * n_v + l) * (p+1) + a) * (q+1) + b`.
    coef: Vec<Point3>,
}

/// Taylor coefficients of the `p + 1` basis functions non-zero on `span`, about `t0`:
/// `out[r][a] = B^(a)_(span-p+r)(t0) / a!`.
fn taylor_basis(kv: &KnotVector, span: usize, t0: f64) -> [BasisRow; MAX_DEGREE + 1] {
    let p = kv.degree();
    let mut ders = [[0.0; MAX_DEGREE + 1]; MAX_DEGREE + 1];
    ders_basis_funs(kv, span, t0, &mut ders[..=p]);
    let mut out = [[0.0; MAX_DEGREE + 1]; MAX_DEGREE + 1];
    let mut fact = 1.0;
    for a in 0..=p {
        if a > 0 {
            fact *= a as f64;
        }
        for r in 0..=p {
            out[r][a] = ders[a][r] / fact;
        }
    }
    out
}

impl PolynomialSurface {
    /// The patches of `surface`.
    pub fn new(surface: &BSplineSurface) -> Self {
        let (ku, kv) = (surface.knots_u(), surface.knots_v());
        let [p, q] = surface.degree();
        let nv = kv.n_basis();
        let control = surface.control();
        let (u, span_u) = Spans::new(ku);
        let (v, span_v) = Spans::new(kv);
        let stride = (p + 1) * (q + 1);
        let mut coef = vec![[0.0; 3]; span_u.len() * span_v.len() * stride];
        let tv: Vec<_> = span_v
            .iter()
            .zip(&v.origin)
            .map(|(&s, &t0)| taylor_basis(kv, s, t0))
            .collect();
        for (k, (&su, &u0)) in span_u.iter().zip(&u.origin).enumerate() {
            let tu = taylor_basis(ku, su, u0);
            for (l, (&sv, tv)) in span_v.iter().zip(&tv).enumerate() {
                let patch = &mut coef[(k * span_v.len() + l) * stride..][..stride];
                for r in 0..=p {
                    for c in 0..=q {
                        let pt = control[(su - p + r) * nv + sv - q + c];
                        for a in 0..=p {
                            for b in 0..=q {
                                let w = tu[r][a] * tv[c][b];
                                let e = &mut patch[a * (q + 1) + b];
                                e[0] += w * pt[0];
                                e[1] += w * pt[1];
                                e[2] += w * pt[2];
                            }
                        }
                    }
                }
            }
        }
        Self {
            degree: [p, q],
            u,
            v,
            coef,
        }
    }

    /// Degrees `[p, q]`.
    pub fn degree(&self) -> [usize; 2] {
        self.degree
    }

    /// The patch of `(u, v)` and the offsets from its centre.
    #[inline(always)]
    fn patch(&self, u: f64, v: f64) -> (&[Point3], f64, f64) {
        let (k, l) = (self.u.locate(u), self.v.locate(v));
        let [p, q] = self.degree;
        let stride = (p + 1) * (q + 1);
        let at = (k * self.v.start.len() + l) * stride;
        (
            &self.coef[at..at + stride],
            u - self.u.origin[k],
            v - self.v.origin[l],
        )
    }

    /// `S(u, v)` (the same as [`BSplineSurface::point`] up to rounding).
    pub fn point(&self, u: f64, v: f64) -> Point3 {
        let (c, du, dv) = self.patch(u, v);
        let [p, q] = self.degree;
        let mut s = [0.0; 3];
        for a in (0..=p).rev() {
            let row = &c[a * (q + 1)..(a + 1) * (q + 1)];
            let mut r = row[q];
            for b in (0..q).rev() {
                for d in 0..3 {
                    r[d] = r[d] * dv + row[b][d];
                }
            }
            for d in 0..3 {
                s[d] = s[d] * du + r[d];
            }
        }
        s
    }

    /// `S`, `S_u`, `S_v` at `(u, v)` (the same as [`BSplineSurface::d1`] up to rounding), with
    /// the loops unrolled for the common degrees.
    #[inline]
    pub fn d1(&self, u: f64, v: f64) -> (Point3, Point3, Point3) {
        let (c, du, dv) = self.patch(u, v);
        match self.degree {
            [2, 2] => horner_d1(c, 2, 2, du, dv),
            [3, 3] => horner_d1(c, 3, 3, du, dv),
            [1, 1] => horner_d1(c, 1, 1, du, dv),
            [p, q] => horner_d1(c, p, q, du, dv),
        }
    }
}

/// Horner's rule for `S = sum_a du^a R_a(dv)`, `R_a = sum_b C_ab dv^b`, with the derivatives
/// carried along; inlined into each degree's arm so that constant degrees unroll.
#[inline(always)]
fn horner_d1(c: &[Point3], p: usize, q: usize, du: f64, dv: f64) -> (Point3, Point3, Point3) {
    let (mut s, mut su, mut sv) = ([0.0; 3], [0.0; 3], [0.0; 3]);
    for a in (0..=p).rev() {
        let row = &c[a * (q + 1)..(a + 1) * (q + 1)];
        // R_a(dv) and R_a'(dv).
        let mut r = row[q];
        let mut rp = [0.0; 3];
        for b in (0..q).rev() {
            for d in 0..3 {
                rp[d] = rp[d] * dv + r[d];
                r[d] = r[d] * dv + row[b][d];
            }
        }
        for d in 0..3 {
            su[d] = su[d] * du + s[d];
            s[d] = s[d] * du + r[d];
            sv[d] = sv[d] * du + rp[d];
        }
    }
    (s, su, sv)
}

impl PolynomialSurface {
    /// The point and every partial derivative up to order two (the same as
    /// [`BSplineSurface::derivs`] up to rounding), for closest-point Newton runs.
    #[inline]
    pub fn d2(&self, u: f64, v: f64) -> SurfaceDerivs {
        let (c, du, dv) = self.patch(u, v);
        match self.degree {
            [2, 2] => horner_d2(c, 2, 2, du, dv),
            [3, 3] => horner_d2(c, 3, 3, du, dv),
            [p, q] => horner_d2(c, p, q, du, dv),
        }
    }
}

/// [`horner_d1`] carrying the second derivatives too: per row `R_a`, `R_a'` and `R_a'' / 2`
/// in `dv`, then the three sums over `a` in `du` with their first and second derivatives.
#[inline(always)]
fn horner_d2(c: &[Point3], p: usize, q: usize, du: f64, dv: f64) -> SurfaceDerivs {
    let z = [0.0; 3];
    let (mut s, mut su, mut suu2) = (z, z, z);
    let (mut sv, mut suv) = (z, z);
    let mut svv = z;
    for a in (0..=p).rev() {
        let row = &c[a * (q + 1)..(a + 1) * (q + 1)];
        let mut r = row[q];
        let (mut rp, mut rpp2) = (z, z);
        for b in (0..q).rev() {
            for d in 0..3 {
                rpp2[d] = rpp2[d] * dv + rp[d];
                rp[d] = rp[d] * dv + r[d];
                r[d] = r[d] * dv + row[b][d];
            }
        }
        for d in 0..3 {
            suu2[d] = suu2[d] * du + su[d];
            su[d] = su[d] * du + s[d];
            s[d] = s[d] * du + r[d];
            suv[d] = suv[d] * du + sv[d];
            sv[d] = sv[d] * du + rp[d];
            svv[d] = svv[d] * du + 2.0 * rpp2[d];
        }
    }
    SurfaceDerivs {
        s,
        su,
        sv,
        suu: suu2.map(|x| 2.0 * x),
        suv,
        svv,
    }
}

impl From<&BSplineSurface> for PolynomialSurface {
    fn from(s: &BSplineSurface) -> Self {
        Self::new(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::vec3;

    #[test]
    fn second_derivatives_agree_with_the_b_spline() {
        let s = crate::spline::surface::tests::wavy([2, 2], [9, 11]);
        let poly = PolynomialSurface::new(&s);
        for &(u, v) in &[
            (0.0, 0.0),
            (0.13, 0.77),
            (0.5, 0.5),
            (0.91, 0.2),
            (1.0, 1.0),
        ] {
            let (a, b) = (s.derivs(u, v), poly.d2(u, v));
            for (x, y) in [
                (a.s, b.s),
                (a.su, b.su),
                (a.sv, b.sv),
                (a.suu, b.suu),
                (a.suv, b.suv),
                (a.svv, b.svv),
            ] {
                let scale = 1.0 + vec3::norm(x);
                assert!(
                    vec3::dist(x, y) <= 1e-10 * scale,
                    "({u}, {v}): {x:?} vs {y:?}"
                );
            }
        }
    }

    /// The patches agree with the B-spline evaluation at `(u, v)`.
    fn check(s: &BSplineSurface, u: f64, v: f64) {
        let poly = PolynomialSurface::new(s);
        let (p, su, sv) = s.d1(u, v);
        let (pp, psu, psv) = poly.d1(u, v);
        let scale = 1.0 + vec3::norm(p);
        assert!(
            vec3::dist(p, pp) < 1e-12 * scale,
            "S at ({u},{v}): {p:?} vs {pp:?}"
        );
        assert!(vec3::dist(p, poly.point(u, v)) < 1e-12 * scale);
        for (a, b) in [(su, psu), (sv, psv)] {
            assert!(
                vec3::dist(a, b) < 1e-11 * (1.0 + vec3::norm(a)),
                "derivative at ({u},{v}): {a:?} vs {b:?}"
            );
        }
    }

    #[test]
    fn patches_match_the_bspline_everywhere_for_several_degrees() {
        for (deg, size) in [
            ([2, 2], [30, 30]),
            ([3, 2], [7, 6]),
            ([1, 4], [5, 8]),
            ([1, 1], [4, 4]),
            ([5, 3], [9, 7]),
        ] {
            let s = crate::spline::surface::tests::wavy(deg, size);
            let mut t = 0.0f64;
            for _ in 0..400 {
                // Irrational steps visit spans, knots' neighbourhoods and the ends.
                t += 0.618_033_988_749_895;
                let u = t.fract();
                let v = (t * std::f64::consts::SQRT_2).fract();
                check(&s, u, v);
            }
            // Exactly at knots, at the ends and slightly outside the domain.
            let ku = s.knots_u().knots().to_vec();
            let kv = s.knots_v().knots().to_vec();
            for &u in ku.iter().chain(&[-1e-9, 1.0 + 1e-9, -0.01, 1.01]) {
                for &v in kv.iter().chain(&[0.5, -1e-9, 1.0 + 1e-9]) {
                    check(&s, u, v);
                }
            }
        }
    }

    #[test]
    fn non_uniform_knots_are_located_by_search() {
        let ku = KnotVector::new(
            vec![0.0, 0.0, 0.0, 0.1, 0.15, 0.5, 0.5, 0.9, 1.0, 1.0, 1.0],
            8,
            2,
        )
        .unwrap();
        let kv = KnotVector::clamped_uniform(6, 3).unwrap();
        let control: Vec<Point3> = (0..48)
            .map(|k| {
                let (i, j) = ((k / 6) as f64, (k % 6) as f64);
                [i, j, ((k * 7) % 5) as f64 * 0.3]
            })
            .collect();
        let s = BSplineSurface::new(ku, kv, control).unwrap();
        for &u in &[
            0.0, 0.05, 0.1, 0.12, 0.15, 0.3, 0.5, 0.49999, 0.7, 0.9, 0.95, 1.0, 1.2,
        ] {
            for &v in &[0.0, 0.2, 0.333, 0.9, 1.0] {
                check(&s, u, v);
            }
        }
        let poly = PolynomialSurface::new(&s);
        assert!(poly.u.uniform.is_none() && poly.v.uniform.is_some());
        assert_eq!(poly.degree(), [2, 3]);
    }

    #[test]
    fn nan_parameters_do_not_panic() {
        let s = crate::spline::surface::tests::wavy([2, 2], [6, 6]);
        let poly = PolynomialSurface::new(&s);
        let (p, _, _) = poly.d1(f64::NAN, 0.5);
        assert!(p[0].is_nan());
        let _ = poly.point(0.5, f64::INFINITY);
    }
}
