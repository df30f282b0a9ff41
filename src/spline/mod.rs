//! Tensor-product B-splines: clamped knot vectors, basis functions and derivatives, surface evaluation and least-squares fitting.
//!
//! Shared by preprocessing (surface fitting, SPEC 1.2 step 10) and the correspondence optimization
//! (SPEC 1.3: the surfaces S_i and the reparameterizations D_i are both tensor B-splines).

// Index loops mirror the published algorithms (Piegl & Tiller) line by line; iterator chains
// would hide the index arithmetic the reader checks against the book.
#![allow(clippy::needless_range_loop)]

pub mod basis;
pub mod fit;
pub mod knots;
pub mod nearest;
pub mod polynomial;
pub mod project;
pub mod surface;

pub use fit::{FitOptions, FitReport, fit_grid, fit_uniform_grid};
pub use knots::KnotVector;
pub use polynomial::PolynomialSurface;
pub use project::{ClosestPoint, ProjectOptions, Projector};
pub use surface::{BSplineSurface, SurfaceDerivs};

/// Highest polynomial degree supported. Basis evaluation works in fixed-size stack arrays so
/// that the hot loops (landmark evaluation in the optimizer) never allocate; degree 7 is far
/// above anything the pipeline uses (2) and keeps those arrays small.
pub const MAX_DEGREE: usize = 7;

/// How a flat list of `m x n` grid samples is ordered. Surfaces and their control nets here are
/// `u`-slowest (`P_ij` at `i * nv + j`, as in Piegl & Tiller); `param::sample_grid` returns
/// `v`-slowest (`j * nu + i`). Fitting takes the order explicitly so the two cannot be mixed up
/// silently.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GridOrder {
    /// Sample `(i, j)` (parameter `(u_i, v_j)`) at `i * n + j`.
    USlowest,
    /// Sample `(i, j)` at `j * m + i`.
    VSlowest,
}

impl GridOrder {
    /// Flat index of sample `(i, j)` in an `m x n` grid (`m` values of `u`, `n` of `v`).
    #[inline]
    pub fn index(self, i: usize, j: usize, m: usize, n: usize) -> usize {
        match self {
            Self::USlowest => i * n + j,
            Self::VSlowest => j * m + i,
        }
    }
}

/// Why a B-spline could not be built, evaluated or fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SplineError {
    #[error("degree {degree} is above the supported maximum {max}; use a lower degree")]
    DegreeTooHigh { degree: usize, max: usize },
    #[error(
        "{n} control points are too few for degree {degree}; use at least degree + 1 = {}",
        degree + 1
    )]
    TooFewControlPoints { n: usize, degree: usize },
    #[error(
        "a knot vector for {n} control points of degree {degree} needs {expected} knots, got {got}"
    )]
    KnotCount {
        n: usize,
        degree: usize,
        expected: usize,
        got: usize,
    },
    #[error("knot {index} is smaller than the knot before it; knots must be non-decreasing")]
    KnotsDecreasing { index: usize },
    #[error("knot {index} has multiplicity above degree + 1; remove repeated knots")]
    KnotMultiplicity { index: usize },
    #[error("the knot vector spans an empty domain; the first and last active knots must differ")]
    EmptyDomain,
    #[error("a value is NaN or infinite ({what}); check the input")]
    NonFinite { what: &'static str },
    #[error("expected {expected} {what}, got {got}")]
    WrongLength {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error(
        "the least-squares system along {direction} is singular (too few samples for the control \
         points in some knot span); use more samples, fewer control points, or smoothing > 0"
    )]
    SingularFit { direction: &'static str },
    #[error(
        "parameter {value} lies outside the domain [{lo}, {hi}]; rescale the sample parameters"
    )]
    ParameterOutsideDomain { value: f64, lo: f64, hi: f64 },
    #[error("smoothing must be finite and >= 0, got {value}")]
    BadSmoothing { value: f64 },
    #[error("a sample grid needs at least 2 x 2 points, got {m} x {n}")]
    GridTooSmall { m: usize, n: usize },
}

/// CPU seconds spent by the calling thread (Linux `/proc/thread-self/schedstat`), for timing
/// tests on a shared machine where wall time mostly measures the other processes; `None`
/// where unavailable.
#[cfg(test)]
pub(crate) fn thread_cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}
