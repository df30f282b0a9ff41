//! Knot vectors: clamped (open uniform) construction, validation, Greville abscissae and span
//! finding (Piegl & Tiller A2.1).

use super::{MAX_DEGREE, SplineError};

/// A validated non-decreasing knot vector for `n` basis functions of degree `p`
/// (`n + p + 1` knots). The parameter domain is `[knots[p], knots[n]]`.
///
/// Serialized as `{knots, degree}` and validated again on the way in.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "RawKnots", into = "RawKnots")]
pub struct KnotVector {
    knots: Vec<f64>,
    degree: usize,
    /// The non-empty spans all have the same width (clamped uniform): span finding can guess
    /// the span arithmetically instead of searching. Derived from `knots`, never stored.
    uniform: bool,
}

#[derive(Clone, serde::Serialize, serde::Deserialize)]
struct RawKnots {
    knots: Vec<f64>,
    degree: usize,
}

impl TryFrom<RawKnots> for KnotVector {
    type Error = SplineError;
    fn try_from(r: RawKnots) -> Result<Self, SplineError> {
        let n = r
            .knots
            .len()
            .checked_sub(r.degree + 1)
            .ok_or(SplineError::KnotCount {
                n: 0,
                degree: r.degree,
                expected: r.degree + 1,
                got: r.knots.len(),
            })?;
        KnotVector::new(r.knots, n, r.degree)
    }
}

impl From<KnotVector> for RawKnots {
    fn from(k: KnotVector) -> Self {
        RawKnots {
            knots: k.knots,
            degree: k.degree,
        }
    }
}

impl KnotVector {
    /// The clamped (open uniform) knot vector on `[0, 1]`: `p + 1` zeros, `n - p - 1` equally
    /// spaced interior knots, `p + 1` ones. Its basis interpolates the end control points, so
    /// a surface passes through its boundary curves and the reparameterization keeps the
    /// boundary of the unit square fixed.
    pub fn clamped_uniform(n: usize, degree: usize) -> Result<Self, SplineError> {
        check_degree(n, degree)?;
        let n_spans = n - degree;
        let mut knots = Vec::with_capacity(n + degree + 1);
        knots.extend(std::iter::repeat_n(0.0, degree + 1));
        for k in 1..n_spans {
            knots.push(k as f64 / n_spans as f64);
        }
        knots.extend(std::iter::repeat_n(1.0, degree + 1));
        Ok(Self {
            knots,
            degree,
            uniform: true,
        })
    }

    /// A general knot vector; checks the count, finiteness, monotonicity, multiplicity
    /// (at most `p + 1`) and a non-empty domain.
    pub fn new(knots: Vec<f64>, n: usize, degree: usize) -> Result<Self, SplineError> {
        check_degree(n, degree)?;
        let expected = n + degree + 1;
        if knots.len() != expected {
            return Err(SplineError::KnotCount {
                n,
                degree,
                expected,
                got: knots.len(),
            });
        }
        if knots.iter().any(|k| !k.is_finite()) {
            return Err(SplineError::NonFinite { what: "knot" });
        }
        let mut run = 1;
        for i in 1..knots.len() {
            if knots[i] < knots[i - 1] {
                return Err(SplineError::KnotsDecreasing { index: i });
            }
            run = if knots[i] == knots[i - 1] { run + 1 } else { 1 };
            if run > degree + 1 {
                return Err(SplineError::KnotMultiplicity { index: i });
            }
        }
        if knots[n] <= knots[degree] {
            return Err(SplineError::EmptyDomain);
        }
        let width = (knots[n] - knots[degree]) / (n - degree) as f64;
        let uniform =
            (degree..n).all(|s| ((knots[s + 1] - knots[s]) - width).abs() <= 1e-12 * width);
        Ok(Self {
            knots,
            degree,
            uniform,
        })
    }

    /// The knots, `n + p + 1` of them.
    pub fn knots(&self) -> &[f64] {
        &self.knots
    }

    /// The polynomial degree `p`.
    pub fn degree(&self) -> usize {
        self.degree
    }

    /// The number of basis functions (control points) `n`.
    pub fn n_basis(&self) -> usize {
        self.knots.len() - self.degree - 1
    }

    /// The parameter domain `[knots[p], knots[n]]`.
    pub fn domain(&self) -> (f64, f64) {
        (self.knots[self.degree], self.knots[self.n_basis()])
    }

    /// The span index `s` with `knots[s] <= t < knots[s + 1]` and `p <= s <= n - 1`
    /// (Piegl & Tiller A2.1, by binary search). The right end `t = knots[n]` belongs to the last
    /// non-empty span; parameters outside the domain map to the first or last span, so that
    /// evaluation there extends the end polynomial pieces smoothly instead of failing (an
    /// optimizer's trial step may leave the domain by a rounding error).
    pub fn find_span(&self, t: f64) -> usize {
        let p = self.degree;
        let n = self.n_basis();
        let k = &self.knots;
        if t >= k[n] {
            // Last non-empty span: step back over repeated end knots.
            let mut s = n - 1;
            while s > p && k[s] == k[s + 1] {
                s -= 1;
            }
            return s;
        }
        if t <= k[p] {
            let mut s = p;
            while s < n - 1 && k[s] == k[s + 1] {
                s += 1;
            }
            return s;
        }
        if self.uniform {
            // Guess from the uniform width, then step to the exact span: correct for any
            // knots, one or no steps when they are uniform (rounding at a knot).
            let (a, b) = (k[p], k[n]);
            let guess = p + (((t - a) / (b - a)) * (n - p) as f64) as usize;
            let mut s = guess.clamp(p, n - 1);
            while s > p && t < k[s] {
                s -= 1;
            }
            while s < n - 1 && t >= k[s + 1] {
                s += 1;
            }
            return s;
        }
        // Invariant: k[lo] <= t < k[hi].
        let (mut lo, mut hi) = (p, n);
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if t < k[mid] {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        lo
    }

    /// Greville abscissae `g_i = (t_{i+1} + ... + t_{i+p}) / p`, one per basis function.
    /// Control values `c_i = g_i` reproduce the identity `f(t) = t` exactly (linear precision),
    /// which is how the reparameterization starts. For degree 0 they are the span midpoints.
    pub fn greville(&self) -> Vec<f64> {
        let p = self.degree;
        (0..self.n_basis())
            .map(|i| {
                if p == 0 {
                    0.5 * (self.knots[i] + self.knots[i + 1])
                } else {
                    self.knots[i + 1..=i + p].iter().sum::<f64>() / p as f64
                }
            })
            .collect()
    }

    /// The non-empty knot spans as `(span index s, knots[s], knots[s + 1])`, in order. On each
    /// of them every B-spline of this basis is one polynomial.
    pub fn spans(&self) -> Vec<(usize, f64, f64)> {
        (self.degree..self.n_basis())
            .filter(|&s| self.knots[s + 1] > self.knots[s])
            .map(|s| (s, self.knots[s], self.knots[s + 1]))
            .collect()
    }

    /// `m` equally spaced parameters over the domain, both ends included.
    pub fn uniform_parameters(&self, m: usize) -> Vec<f64> {
        let (a, b) = self.domain();
        linspace(a, b, m)
    }
}

/// `m` equally spaced values from `a` to `b`, both included (`[a]` when `m == 1`).
pub fn linspace(a: f64, b: f64, m: usize) -> Vec<f64> {
    match m {
        0 => Vec::new(),
        1 => vec![a],
        _ => (0..m)
            .map(|i| {
                if i == m - 1 {
                    b
                } else {
                    a + (b - a) * i as f64 / (m - 1) as f64
                }
            })
            .collect(),
    }
}

fn check_degree(n: usize, degree: usize) -> Result<(), SplineError> {
    if degree > MAX_DEGREE {
        return Err(SplineError::DegreeTooHigh {
            degree,
            max: MAX_DEGREE,
        });
    }
    if n < degree + 1 {
        return Err(SplineError::TooFewControlPoints { n, degree });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamped_uniform_known_vector() {
        let k = KnotVector::clamped_uniform(5, 2).unwrap();
        assert_eq!(
            k.knots(),
            &[0.0, 0.0, 0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0, 1.0, 1.0]
        );
        assert_eq!(k.n_basis(), 5);
        assert_eq!(k.domain(), (0.0, 1.0));
        assert_eq!(k.spans().len(), 3);
    }

    #[test]
    fn bezier_case_has_no_interior_knots() {
        let k = KnotVector::clamped_uniform(4, 3).unwrap();
        assert_eq!(k.knots(), &[0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0]);
        assert_eq!(k.find_span(0.0), 3);
        assert_eq!(k.find_span(0.5), 3);
        assert_eq!(k.find_span(1.0), 3);
    }

    #[test]
    fn find_span_brackets_parameter_and_handles_ends() {
        let k = KnotVector::clamped_uniform(12, 2).unwrap();
        let kn = k.knots();
        for i in 0..=1000 {
            let t = i as f64 / 1000.0;
            let s = k.find_span(t);
            assert!((2..12).contains(&s));
            assert!(kn[s] <= t, "t {t} span {s}");
            if t < 1.0 {
                assert!(t < kn[s + 1], "t {t} span {s}");
            } else {
                assert_eq!(s, 11);
            }
        }
        assert_eq!(k.find_span(-0.5), 2);
        assert_eq!(k.find_span(1.5), 11);
        // Exactly on an interior knot: the span starting there.
        assert_eq!(k.find_span(0.1), 3);
    }

    #[test]
    fn find_span_skips_empty_spans_of_repeated_knots() {
        let k = KnotVector::new(vec![0., 0., 0., 0.5, 0.5, 1., 1., 1.], 5, 2).unwrap();
        assert_eq!(k.find_span(0.5), 4);
        assert_eq!(k.find_span(0.49), 2);
        assert_eq!(k.find_span(1.0), 4);
        assert_eq!(k.spans().len(), 2);
    }

    #[test]
    fn uniform_guess_agrees_with_binary_search() {
        // The same knots through `new` with the flag forced off take the binary search.
        for (n, p) in [(12, 2), (30, 2), (13, 3), (4, 3)] {
            let fast = KnotVector::clamped_uniform(n, p).unwrap();
            let mut slow = KnotVector::new(fast.knots().to_vec(), n, p).unwrap();
            assert!(slow.uniform);
            slow.uniform = false;
            for i in -3..=10_003 {
                let t = i as f64 / 10_000.0;
                assert_eq!(fast.find_span(t), slow.find_span(t), "t {t}");
            }
            for kn in fast.knots() {
                assert_eq!(fast.find_span(*kn), slow.find_span(*kn));
            }
        }
    }

    #[test]
    fn serde_round_trip_validates() {
        let k = KnotVector::clamped_uniform(7, 2).unwrap();
        let json = serde_json::to_string(&k).unwrap();
        assert!(!json.contains("uniform"));
        let back: KnotVector = serde_json::from_str(&json).unwrap();
        assert_eq!(back, k);
        let bad = r#"{"knots":[0,0,1,0.5,1,1],"degree":2}"#;
        assert!(serde_json::from_str::<KnotVector>(bad).is_err());
    }

    #[test]
    fn greville_of_clamped_uniform() {
        let k = KnotVector::clamped_uniform(5, 2).unwrap();
        let g = k.greville();
        let want = [0.0, 1.0 / 6.0, 0.5, 5.0 / 6.0, 1.0];
        for (a, b) in g.iter().zip(want) {
            assert!((a - b).abs() < 1e-15);
        }
    }

    #[test]
    fn invalid_knot_vectors_are_refused() {
        assert_eq!(
            KnotVector::clamped_uniform(2, 2),
            Err(SplineError::TooFewControlPoints { n: 2, degree: 2 })
        );
        assert!(matches!(
            KnotVector::new(vec![0., 0., 0., 1., 1.], 3, 2),
            Err(SplineError::KnotCount { .. })
        ));
        assert!(matches!(
            KnotVector::new(vec![0., 0., 0.6, 0.5, 1., 1.], 3, 2),
            Err(SplineError::KnotsDecreasing { index: 3 })
        ));
        assert!(matches!(
            KnotVector::new(vec![0., 0., 0., 0., 1., 1.], 3, 2),
            Err(SplineError::KnotMultiplicity { .. })
        ));
        assert!(matches!(
            KnotVector::new(vec![0., 0., f64::NAN, 1., 1., 1.], 3, 2),
            Err(SplineError::NonFinite { .. })
        ));
        assert!(matches!(
            KnotVector::clamped_uniform(20, 9),
            Err(SplineError::DegreeTooHigh { .. })
        ));
    }

    #[test]
    fn linspace_hits_ends_exactly() {
        let l = linspace(0.0, 1.0, 51);
        assert_eq!(l[0], 0.0);
        assert_eq!(l[50], 1.0);
        assert!((l[25] - 0.5).abs() < 1e-16);
    }
}
