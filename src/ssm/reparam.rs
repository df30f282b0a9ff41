//! The reparameterization `D_i` of eq. (13): a tensor B-spline map of the unit square onto
//! itself, identity at the start, boundary coefficients fixed, interior coefficients free.
//!
//! Free parameters are a flat vector for the optimizer: interior coefficient cell
//! `m = (i - 1) * (nb2 - 2) + (j - 1)` (`1 <= i <= nb1 - 2`, `1 <= j <= nb2 - 2`) holds
//! `params[2 m] = b^u_ij` and `params[2 m + 1] = b^v_ij`.

// Index loops follow the tensor-product formulas term by term.
#![allow(clippy::needless_range_loop)]

use crate::mesh::Point3;
use crate::spline::basis::{BasisRow, basis_funs, ders_basis_funs};
use crate::spline::{BSplineSurface, KnotVector, MAX_DEGREE, PolynomialSurface, SplineError};

/// Layout of a reparameterization (SPEC 1.3 defaults: 12 x 12 coefficients of degree 2).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct ReparamOptions {
    /// Coefficients `[nb1, nb2]` along `u` and `v`; at least 3 each so an interior exists.
    pub control: [usize; 2],
    /// Degrees `[p, q]`; at least 1 (a diffeomorphism needs a continuous map).
    pub degree: [usize; 2],
}

impl Default for ReparamOptions {
    fn default() -> Self {
        Self {
            control: [12, 12],
            degree: [2, 2],
        }
    }
}

/// Why a reparameterization could not be built or updated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReparamError {
    #[error(transparent)]
    Spline(#[from] SplineError),
    #[error(
        "a reparameterization needs at least 3 x 3 coefficients (an interior), got {nb1} x {nb2}"
    )]
    NoInterior { nb1: usize, nb2: usize },
    #[error("a reparameterization needs degree >= 1 in both directions, got {p} x {q}")]
    DegreeZero { p: usize, q: usize },
    #[error("expected {expected} free parameters (2 per interior coefficient), got {got}")]
    WrongParameterCount { expected: usize, got: usize },
    #[error("free parameter {index} is NaN or infinite")]
    NonFinite { index: usize },
    #[error("a stored reparameterization must use clamped uniform knots on [0, 1]")]
    NotClampedUniform,
    #[error(
        "boundary coefficient ({i}, {j}) differs from the identity's; the boundary of D is fixed"
    )]
    BoundaryMoved { i: usize, j: usize },
}

/// `D(u, v) = sum_ij B_i(u) B_j(v) b_ij` with `b_ij = (b^u_ij, b^v_ij)` (eq. 13), on clamped
/// uniform knots over the unit square. Coefficients are row-major `nb1 x nb2`
/// (`coef[i * nb2 + j]`), dimensionless (parameter units).
///
/// Serialized as `{ku, kv, coef}` (the stored final `D_i` of a model); deserialization checks
/// the layout, the coefficient count and finiteness, and that the boundary coefficients are
/// still the identity's.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "RawReparam")]
pub struct Reparam {
    ku: KnotVector,
    kv: KnotVector,
    coef: Vec<[f64; 2]>,
}

#[derive(serde::Deserialize)]
struct RawReparam {
    ku: KnotVector,
    kv: KnotVector,
    coef: Vec<[f64; 2]>,
}

impl TryFrom<RawReparam> for Reparam {
    type Error = ReparamError;
    fn try_from(raw: RawReparam) -> Result<Self, ReparamError> {
        let opts = ReparamOptions {
            control: [raw.ku.n_basis(), raw.kv.n_basis()],
            degree: [raw.ku.degree(), raw.kv.degree()],
        };
        let r = Reparam::identity(&opts)?;
        if r.ku != raw.ku || r.kv != raw.kv {
            return Err(ReparamError::NotClampedUniform);
        }
        if raw.coef.len() != r.coef.len() {
            return Err(SplineError::WrongLength {
                what: "coefficients (nb1 * nb2)",
                expected: r.coef.len(),
                got: raw.coef.len(),
            }
            .into());
        }
        let [nb1, nb2] = r.size();
        for (k, (a, b)) in raw.coef.iter().zip(&r.coef).enumerate() {
            if !(a[0].is_finite() && a[1].is_finite()) {
                return Err(ReparamError::NonFinite { index: k });
            }
            let (i, j) = (k / nb2, k % nb2);
            let boundary = i == 0 || j == 0 || i + 1 == nb1 || j + 1 == nb2;
            if boundary && ((a[0] - b[0]).abs() > 1e-12 || (a[1] - b[1]).abs() > 1e-12) {
                return Err(ReparamError::BoundaryMoved { i, j });
            }
        }
        Ok(Reparam {
            coef: raw.coef,
            ..r
        })
    }
}

impl Reparam {
    /// The identity map: coefficients at the Greville abscissae `(g_i, g_j)`, which reproduce
    /// linear functions exactly. The boundary coefficients keep these values for good, so each
    /// boundary edge maps onto itself pointwise.
    pub fn identity(opts: &ReparamOptions) -> Result<Self, ReparamError> {
        let [nb1, nb2] = opts.control;
        let [p, q] = opts.degree;
        if nb1 < 3 || nb2 < 3 {
            return Err(ReparamError::NoInterior { nb1, nb2 });
        }
        if p == 0 || q == 0 {
            return Err(ReparamError::DegreeZero { p, q });
        }
        let ku = KnotVector::clamped_uniform(nb1, p)?;
        let kv = KnotVector::clamped_uniform(nb2, q)?;
        let (gu, gv) = (ku.greville(), kv.greville());
        let coef = gu
            .iter()
            .flat_map(|&a| gv.iter().map(move |&b| [a, b]))
            .collect();
        Ok(Self { ku, kv, coef })
    }

    /// The identity with the given free parameters (see [`Reparam::set_params`]).
    pub fn from_params(opts: &ReparamOptions, params: &[f64]) -> Result<Self, ReparamError> {
        let mut r = Self::identity(opts)?;
        r.set_params(params)?;
        Ok(r)
    }

    /// Coefficients `[nb1, nb2]`.
    pub fn size(&self) -> [usize; 2] {
        [self.ku.n_basis(), self.kv.n_basis()]
    }

    /// Degrees `[p, q]`.
    pub fn degree(&self) -> [usize; 2] {
        [self.ku.degree(), self.kv.degree()]
    }

    pub fn knots_u(&self) -> &KnotVector {
        &self.ku
    }

    pub fn knots_v(&self) -> &KnotVector {
        &self.kv
    }

    /// All coefficients, row-major `nb1 x nb2`, boundary included.
    pub fn coefficients(&self) -> &[[f64; 2]] {
        &self.coef
    }

    /// Number of free parameters, `2 (nb1 - 2) (nb2 - 2)` (200 for the default 12 x 12).
    pub fn n_free(&self) -> usize {
        let [nb1, nb2] = self.size();
        2 * (nb1 - 2) * (nb2 - 2)
    }

    /// The free cell `m` of coefficient `(i, j)`, or `None` on the boundary.
    #[inline]
    pub fn free_cell(&self, i: usize, j: usize) -> Option<usize> {
        let [nb1, nb2] = self.size();
        (i >= 1 && i + 1 < nb1 && j >= 1 && j + 1 < nb2).then(|| (i - 1) * (nb2 - 2) + (j - 1))
    }

    /// The free parameters (interior coefficients), `n_free()` long.
    pub fn params(&self) -> Vec<f64> {
        let [nb1, nb2] = self.size();
        let mut x = Vec::with_capacity(self.n_free());
        for i in 1..nb1 - 1 {
            for j in 1..nb2 - 1 {
                let c = self.coef[i * nb2 + j];
                x.push(c[0]);
                x.push(c[1]);
            }
        }
        x
    }

    /// Sets the interior coefficients from the free parameters; the boundary is untouched.
    pub fn set_params(&mut self, x: &[f64]) -> Result<(), ReparamError> {
        if x.len() != self.n_free() {
            return Err(ReparamError::WrongParameterCount {
                expected: self.n_free(),
                got: x.len(),
            });
        }
        if let Some(index) = x.iter().position(|v| !v.is_finite()) {
            return Err(ReparamError::NonFinite { index });
        }
        let [nb1, nb2] = self.size();
        let mut k = 0;
        for i in 1..nb1 - 1 {
            for j in 1..nb2 - 1 {
                self.coef[i * nb2 + j] = [x[k], x[k + 1]];
                k += 2;
            }
        }
        Ok(())
    }

    /// `D(u, v)`.
    pub fn eval(&self, u: f64, v: f64) -> [f64; 2] {
        let (p, q) = (self.ku.degree(), self.kv.degree());
        let nb2 = self.kv.n_basis();
        let su = self.ku.find_span(u);
        let sv = self.kv.find_span(v);
        let a = basis_funs(&self.ku, su, u);
        let b = basis_funs(&self.kv, sv, v);
        let mut out = [0.0; 2];
        for r in 0..=p {
            for s in 0..=q {
                let w = a[r] * b[s];
                let c = self.coef[(su - p + r) * nb2 + sv - q + s];
                out[0] += w * c[0];
                out[1] += w * c[1];
            }
        }
        out
    }

    /// `D(u, v)` and its Jacobian `J[c][d] = d D^c / d u_d` (`u_0 = u`, `u_1 = v`).
    pub fn eval_jacobian(&self, u: f64, v: f64) -> ([f64; 2], [[f64; 2]; 2]) {
        let (p, q) = (self.ku.degree(), self.kv.degree());
        let nb2 = self.kv.n_basis();
        let su = self.ku.find_span(u);
        let sv = self.kv.find_span(v);
        let mut a = [[0.0; MAX_DEGREE + 1]; 2];
        let mut b = [[0.0; MAX_DEGREE + 1]; 2];
        ders_basis_funs(&self.ku, su, u, &mut a);
        ders_basis_funs(&self.kv, sv, v, &mut b);
        let mut d = [0.0; 2];
        let mut j = [[0.0; 2]; 2];
        for r in 0..=p {
            for s in 0..=q {
                let c = self.coef[(su - p + r) * nb2 + sv - q + s];
                let (w, wu, wv) = (a[0][r] * b[0][s], a[1][r] * b[0][s], a[0][r] * b[1][s]);
                for k in 0..2 {
                    d[k] += w * c[k];
                    j[k][0] += wu * c[k];
                    j[k][1] += wv * c[k];
                }
            }
        }
        (d, j)
    }

    /// `det J` of `D` at `(u, v)`.
    pub fn det_jacobian(&self, u: f64, v: f64) -> f64 {
        let (_, j) = self.eval_jacobian(u, v);
        j[0][0] * j[1][1] - j[0][1] * j[1][0]
    }

    /// The derivative of `D(u, v)` with respect to the free parameters: `d D^c / d b^c_ij =
    /// B_i(u) B_j(v)` (and zero across components), as the sparse list of
    /// `(free cell m, weight)`; parameter `2 m + c` moves component `c` with that weight.
    pub fn free_weights(&self, u: f64, v: f64) -> Vec<(usize, f64)> {
        let (p, q) = (self.ku.degree(), self.kv.degree());
        let su = self.ku.find_span(u);
        let sv = self.kv.find_span(v);
        let a = basis_funs(&self.ku, su, u);
        let b = basis_funs(&self.kv, sv, v);
        let mut out = Vec::with_capacity((p + 1) * (q + 1));
        for r in 0..=p {
            for s in 0..=q {
                if let Some(m) = self.free_cell(su - p + r, sv - q + s) {
                    let w = a[r] * b[s];
                    if w != 0.0 {
                        out.push((m, w));
                    }
                }
            }
        }
        out
    }
}

/// The basis of a reparameterization precomputed at fixed parameter points (the landmark grid
/// `u_l`), so that `D(u_l)` and gradients through it cost `(p+1)(q+1)` multiply-adds per point
/// and allocate nothing. Depends only on the layout (knots), not on the coefficients.
#[derive(Debug, Clone, PartialEq)]
pub struct PointBasis {
    n_points: usize,
    stride: usize,
    /// Flat coefficient index `i * nb2 + j` of each support entry.
    coef: Vec<u32>,
    /// Free cell of each support entry, `u32::MAX` for a fixed boundary coefficient.
    cell: Vec<u32>,
    /// `B_i(u_l) B_j(v_l)`.
    weight: Vec<f64>,
}

impl PointBasis {
    /// The basis of `reparam`'s layout at `points` (`(u, v)` pairs in the unit square).
    pub fn new(reparam: &Reparam, points: &[[f64; 2]]) -> Self {
        let (ku, kv) = (reparam.knots_u(), reparam.knots_v());
        let (p, q) = (ku.degree(), kv.degree());
        let nb2 = kv.n_basis();
        let stride = (p + 1) * (q + 1);
        let mut coef = Vec::with_capacity(points.len() * stride);
        let mut cell = Vec::with_capacity(points.len() * stride);
        let mut weight = Vec::with_capacity(points.len() * stride);
        for &[u, v] in points {
            let su = ku.find_span(u);
            let sv = kv.find_span(v);
            let a = basis_funs(ku, su, u);
            let b = basis_funs(kv, sv, v);
            for r in 0..=p {
                for s in 0..=q {
                    let (i, j) = (su - p + r, sv - q + s);
                    coef.push((i * nb2 + j) as u32);
                    cell.push(reparam.free_cell(i, j).map_or(u32::MAX, |m| m as u32));
                    weight.push(a[r] * b[s]);
                }
            }
        }
        Self {
            n_points: points.len(),
            stride,
            coef,
            cell,
            weight,
        }
    }

    /// The regular `m x m` landmark grid `u_l = (k / (m - 1), l / (m - 1))`, row-major with
    /// `u` slowest (SPEC 1.3 default m = 51); returns the points too.
    pub fn grid(reparam: &Reparam, m: usize) -> (Self, Vec<[f64; 2]>) {
        let t = crate::spline::knots::linspace(0.0, 1.0, m);
        let pts: Vec<[f64; 2]> = t
            .iter()
            .flat_map(|&u| t.iter().map(move |&v| [u, v]))
            .collect();
        (Self::new(reparam, &pts), pts)
    }

    pub fn n_points(&self) -> usize {
        self.n_points
    }

    /// `D(u_l)` for every point, into `out` (`n_points` long).
    pub fn eval_into(&self, reparam: &Reparam, out: &mut [[f64; 2]]) {
        let c = reparam.coefficients();
        for (l, o) in out.iter_mut().enumerate().take(self.n_points) {
            let mut acc = [0.0; 2];
            for e in l * self.stride..(l + 1) * self.stride {
                let b = c[self.coef[e] as usize];
                acc[0] += self.weight[e] * b[0];
                acc[1] += self.weight[e] * b[1];
            }
            *o = acc;
        }
    }

    /// `D(u_l)` for every point.
    pub fn eval(&self, reparam: &Reparam) -> Vec<[f64; 2]> {
        let mut out = vec![[0.0; 2]; self.n_points];
        self.eval_into(reparam, &mut out);
        out
    }

    /// The non-zero free weights at point `l`: `(free cell m, B_i(u_l) B_j(v_l))`.
    pub fn free_weights(&self, l: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        (l * self.stride..(l + 1) * self.stride)
            .filter(|&e| self.cell[e] != u32::MAX && self.weight[e] != 0.0)
            .map(|e| (self.cell[e] as usize, self.weight[e]))
    }

    /// Chain rule through `D`: given `df/dD(u_l)` per point (2-vectors), adds
    /// `df/dparams[2 m + c] = sum_l df/dD^c(u_l) B_i(u_l) B_j(v_l)` into `grad` (`n_free` long).
    pub fn accumulate_gradient(&self, df_dd: &[[f64; 2]], grad: &mut [f64]) {
        for (l, g) in df_dd.iter().enumerate().take(self.n_points) {
            for e in l * self.stride..(l + 1) * self.stride {
                let m = self.cell[e];
                if m != u32::MAX {
                    let w = self.weight[e];
                    grad[2 * m as usize] += w * g[0];
                    grad[2 * m as usize + 1] += w * g[1];
                }
            }
        }
    }
}

/// The basis of a reparameterization at a tensor grid of points `(u_i, v_j)` (the landmark
/// grid, u slowest: point `i * n_v + j`), kept as one row of basis values per `u_i` and per
/// `v_j`. `D` at the grid and the gradient through it are then separable: each grid row first
/// contracts the coefficients along `u` into an iso-curve's `nb2` coefficients (and the
/// gradient back), so a point costs `q + 1` multiply-adds per component instead of
/// `(p + 1)(q + 1)` with gathers. Equal to [`PointBasis`] at the same points up to rounding.
#[derive(Debug, Clone, PartialEq)]
pub struct GridBasis {
    /// Coefficients `[nb1, nb2]` and degrees `[p, q]` of the layout.
    nb: [usize; 2],
    degree: [usize; 2],
    /// Per `u_i`: the first coefficient row with a non-zero basis function, and the values.
    u: Vec<(usize, BasisRow)>,
    /// Per `v_j`: the same along `v`.
    v: Vec<(usize, BasisRow)>,
}

impl GridBasis {
    /// The basis of `reparam`'s layout at the grid `us x vs` (parameters in the unit square).
    pub fn new(reparam: &Reparam, us: &[f64], vs: &[f64]) -> Self {
        let row = |kv: &KnotVector, t: f64| {
            let s = kv.find_span(t);
            (s - kv.degree(), basis_funs(kv, s, t))
        };
        Self {
            nb: reparam.size(),
            degree: reparam.degree(),
            u: us.iter().map(|&t| row(reparam.knots_u(), t)).collect(),
            v: vs.iter().map(|&t| row(reparam.knots_v(), t)).collect(),
        }
    }

    /// Grid points `n_u n_v`.
    pub fn n_points(&self) -> usize {
        self.u.len() * self.v.len()
    }

    /// The iso-curve coefficients `sum_r A_i[r] b_(first + r, jj)` of grid row `i` into `curve`
    /// (`nb2` long).
    #[inline]
    fn curve(&self, c: &[[f64; 2]], i: usize, curve: &mut [[f64; 2]]) {
        let nb2 = self.nb[1];
        let (first, a) = &self.u[i];
        curve.iter_mut().for_each(|x| *x = [0.0; 2]);
        for (r, &ar) in a.iter().enumerate().take(self.degree[0] + 1) {
            let src = &c[(first + r) * nb2..(first + r + 1) * nb2];
            for (x, b) in curve.iter_mut().zip(src) {
                x[0] += ar * b[0];
                x[1] += ar * b[1];
            }
        }
    }

    /// `D(u_i, v_j)` at every grid point, and `S`, `S_u`, `S_v` there from `surface` (`d1`):
    /// `x` is `3 n_points` long (x, y, z per landmark), `su` and `sv` `n_points` long.
    /// Allocates nothing for layouts up to 64 coefficients along `v`.
    pub fn landmarks_into_polynomial(
        &self,
        surface: &PolynomialSurface,
        reparam: &Reparam,
        x: &mut [f64],
        su: &mut [Point3],
        sv: &mut [Point3],
    ) {
        self.landmark_rows_into_polynomial(surface, reparam, 0..self.u.len(), x, su, sv);
    }

    /// [`GridBasis::landmarks_into_polynomial`] for the grid rows `rows` only (`u_i`, `i` in
    /// `rows`): `x`, `su` and `sv` hold just those rows' points, so a shape's rows can be
    /// split between threads.
    pub fn landmark_rows_into_polynomial(
        &self,
        surface: &PolynomialSurface,
        reparam: &Reparam,
        rows: std::ops::Range<usize>,
        x: &mut [f64],
        su: &mut [Point3],
        sv: &mut [Point3],
    ) {
        self.landmarks_with(|u, v| surface.d1(u, v), reparam, rows, x, su, sv);
    }

    /// [`GridBasis::landmarks_into_polynomial`] on the B-spline surface itself.
    pub fn landmarks_into(
        &self,
        surface: &BSplineSurface,
        reparam: &Reparam,
        x: &mut [f64],
        su: &mut [Point3],
        sv: &mut [Point3],
    ) {
        self.landmarks_with(|u, v| surface.d1(u, v), reparam, 0..self.u.len(), x, su, sv);
    }

    #[inline(always)]
    fn landmarks_with(
        &self,
        surface: impl Fn(f64, f64) -> (Point3, Point3, Point3),
        reparam: &Reparam,
        rows: std::ops::Range<usize>,
        x: &mut [f64],
        su: &mut [Point3],
        sv: &mut [Point3],
    ) {
        let c = reparam.coefficients();
        let q = self.degree[1];
        let nv = self.v.len();
        let mut stack = [[0.0; 2]; 64];
        let mut heap = Vec::new();
        let curve: &mut [[f64; 2]] = if self.nb[1] <= stack.len() {
            &mut stack[..self.nb[1]]
        } else {
            heap.resize(self.nb[1], [0.0; 2]);
            &mut heap
        };
        let first_row = rows.start;
        for i in rows {
            self.curve(c, i, curve);
            for (j, (first, b)) in self.v.iter().enumerate() {
                let mut d = [0.0; 2];
                for (s, &bs) in b.iter().enumerate().take(q + 1) {
                    let e = curve[first + s];
                    d[0] += bs * e[0];
                    d[1] += bs * e[1];
                }
                let l = (i - first_row) * nv + j;
                let (p, pu, pv) = surface(d[0], d[1]);
                x[3 * l..3 * l + 3].copy_from_slice(&p);
                su[l] = pu;
                sv[l] = pv;
            }
        }
    }

    /// `D(u_i, v_j)` at every grid point into `out` (`n_points` long, u slowest).
    pub fn eval_into(&self, reparam: &Reparam, out: &mut [[f64; 2]]) {
        let c = reparam.coefficients();
        let q = self.degree[1];
        let nv = self.v.len();
        let mut curve = vec![[0.0; 2]; self.nb[1]];
        for i in 0..self.u.len() {
            self.curve(c, i, &mut curve);
            for (j, (first, b)) in self.v.iter().enumerate() {
                let mut d = [0.0; 2];
                for (s, &bs) in b.iter().enumerate().take(q + 1) {
                    d[0] += bs * curve[first + s][0];
                    d[1] += bs * curve[first + s][1];
                }
                out[i * nv + j] = d;
            }
        }
    }

    /// Chain rule from the landmarks to the free parameters (as
    /// [`PointBasis::landmark_gradient_flat`]): given `g_l = df/dx_l` flat (`3 n_points`) and
    /// the tangents, adds `df/dparams[2 m + c] = sum_l (g_l . dS/du_c(D(u_l))) B_i(u_l)
    /// B_j(v_l)` into `grad` (`n_free` long). Each grid row gathers along `v` into `nb2` sums
    /// first, then spreads them over the `p + 1` coefficient rows.
    pub fn landmark_gradient_flat(
        &self,
        su: &[Point3],
        sv: &[Point3],
        g: &[f64],
        grad: &mut [f64],
    ) {
        let [nb1, nb2] = self.nb;
        let [p, q] = self.degree;
        let nv = self.v.len();
        let mut stack = [[0.0; 2]; 64];
        let mut heap = Vec::new();
        let t: &mut [[f64; 2]] = if nb2 <= stack.len() {
            &mut stack[..nb2]
        } else {
            heap.resize(nb2, [0.0; 2]);
            &mut heap
        };
        let n_rows = self.u.len().min(g.len() / 3 / nv.max(1));
        for i in 0..n_rows {
            t.iter_mut().for_each(|x| *x = [0.0; 2]);
            for (j, (first, b)) in self.v.iter().enumerate() {
                let l = i * nv + j;
                let gl = &g[3 * l..3 * l + 3];
                let gu = gl[0] * su[l][0] + gl[1] * su[l][1] + gl[2] * su[l][2];
                let gv = gl[0] * sv[l][0] + gl[1] * sv[l][1] + gl[2] * sv[l][2];
                for (s, &bs) in b.iter().enumerate().take(q + 1) {
                    t[first + s][0] += bs * gu;
                    t[first + s][1] += bs * gv;
                }
            }
            let (first, a) = &self.u[i];
            for (r, &ar) in a.iter().enumerate().take(p + 1) {
                let ii = first + r;
                if ii == 0 || ii + 1 >= nb1 {
                    continue;
                }
                let row = &mut grad[2 * (ii - 1) * (nb2 - 2)..2 * ii * (nb2 - 2)];
                for (jj, tj) in t.iter().enumerate().take(nb2 - 1).skip(1) {
                    row[2 * (jj - 1)] += ar * tj[0];
                    row[2 * (jj - 1) + 1] += ar * tj[1];
                }
            }
        }
    }
}

/// One shape's landmarks `x_l = S(D(u_l))` with the surface tangents there, everything the
/// gradient through the landmarks needs (mm, mm per parameter unit; `n_points` each).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Landmarks {
    pub x: Vec<Point3>,
    pub su: Vec<Point3>,
    pub sv: Vec<Point3>,
}

impl PointBasis {
    /// `x_l = S(D(u_l))`, `S_u(D(u_l))`, `S_v(D(u_l))` for every point, into `out` (resized).
    pub fn landmarks(&self, surface: &BSplineSurface, reparam: &Reparam, out: &mut Landmarks) {
        let c = reparam.coefficients();
        out.x.resize(self.n_points, [0.0; 3]);
        out.su.resize(self.n_points, [0.0; 3]);
        out.sv.resize(self.n_points, [0.0; 3]);
        for l in 0..self.n_points {
            let mut d = [0.0; 2];
            for e in l * self.stride..(l + 1) * self.stride {
                let b = c[self.coef[e] as usize];
                d[0] += self.weight[e] * b[0];
                d[1] += self.weight[e] * b[1];
            }
            let (x, su, sv) = surface.d1(d[0], d[1]);
            out.x[l] = x;
            out.su[l] = su;
            out.sv[l] = sv;
        }
    }

    /// Like [`PointBasis::landmarks`] into flat slices: `x` is `3 n_points` long (x, y, z per
    /// landmark), `su` and `sv` `n_points` long. Allocates nothing.
    pub fn landmarks_into(
        &self,
        surface: &BSplineSurface,
        reparam: &Reparam,
        x: &mut [f64],
        su: &mut [Point3],
        sv: &mut [Point3],
    ) {
        self.landmarks_with(|u, v| surface.d1(u, v), reparam, x, su, sv);
    }

    /// [`PointBasis::landmarks_into`] on the surface's per-span polynomial form (the
    /// optimizer's inner loop; equal to it up to rounding).
    pub fn landmarks_into_polynomial(
        &self,
        surface: &PolynomialSurface,
        reparam: &Reparam,
        x: &mut [f64],
        su: &mut [Point3],
        sv: &mut [Point3],
    ) {
        self.landmarks_with(|u, v| surface.d1(u, v), reparam, x, su, sv);
    }

    #[inline(always)]
    fn landmarks_with(
        &self,
        surface: impl Fn(f64, f64) -> (Point3, Point3, Point3),
        reparam: &Reparam,
        x: &mut [f64],
        su: &mut [Point3],
        sv: &mut [Point3],
    ) {
        let c = reparam.coefficients();
        let (coef, weight) = (&self.coef[..], &self.weight[..]);
        for l in 0..self.n_points {
            let mut d = [0.0; 2];
            for e in l * self.stride..(l + 1) * self.stride {
                let b = c[coef[e] as usize];
                d[0] += weight[e] * b[0];
                d[1] += weight[e] * b[1];
            }
            let (p, pu, pv) = surface(d[0], d[1]);
            x[3 * l..3 * l + 3].copy_from_slice(&p);
            su[l] = pu;
            sv[l] = pv;
        }
    }

    /// [`PointBasis::landmark_gradient`] with `g` flat (`3 n_points`: x, y, z per landmark).
    pub fn landmark_gradient_flat(
        &self,
        su: &[Point3],
        sv: &[Point3],
        g: &[f64],
        grad: &mut [f64],
    ) {
        let n = self.n_points.min(g.len() / 3);
        for l in 0..n {
            let gl = &g[3 * l..3 * l + 3];
            let gu = gl[0] * su[l][0] + gl[1] * su[l][1] + gl[2] * su[l][2];
            let gv = gl[0] * sv[l][0] + gl[1] * sv[l][1] + gl[2] * sv[l][2];
            for e in l * self.stride..(l + 1) * self.stride {
                let m = self.cell[e];
                if m != u32::MAX {
                    let w = self.weight[e];
                    grad[2 * m as usize] += w * gu;
                    grad[2 * m as usize + 1] += w * gv;
                }
            }
        }
    }

    /// Chain rule from the landmarks to the free parameters: given `g_l = df/dx_l` (3-vectors,
    /// `n_points`), adds `df/dparams[2 m + c] = sum_l (g_l . dS/du_c(D(u_l))) B_i(u_l) B_j(v_l)`
    /// into `grad` (`n_free` long). `O(n_points (p+1)(q+1))`, no matrix anywhere (SPEC 1.3).
    pub fn landmark_gradient(&self, lm: &Landmarks, g: &[Point3], grad: &mut [f64]) {
        for l in 0..self.n_points.min(g.len()) {
            let gu = g[l][0] * lm.su[l][0] + g[l][1] * lm.su[l][1] + g[l][2] * lm.su[l][2];
            let gv = g[l][0] * lm.sv[l][0] + g[l][1] * lm.sv[l][1] + g[l][2] * lm.sv[l][2];
            for e in l * self.stride..(l + 1) * self.stride {
                let m = self.cell[e];
                if m != u32::MAX {
                    let w = self.weight[e];
                    grad[2 * m as usize] += w * gu;
                    grad[2 * m as usize + 1] += w * gv;
                }
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A deterministic small perturbation of the identity (a valid diffeomorphism for
    /// `amp` well below the coefficient spacing).
    pub(crate) fn perturbed(opts: &ReparamOptions, amp: f64, seed: u64) -> Reparam {
        let mut r = Reparam::identity(opts).unwrap();
        let mut x = r.params();
        let mut state = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        for v in x.iter_mut() {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let z = ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0;
            *v += amp * z;
        }
        r.set_params(&x).unwrap();
        r
    }

    #[test]
    fn identity_reproduces_the_unit_square() {
        for opts in [
            ReparamOptions::default(),
            ReparamOptions {
                control: [7, 9],
                degree: [3, 2],
            },
        ] {
            let r = Reparam::identity(&opts).unwrap();
            for i in 0..=20 {
                for j in 0..=20 {
                    let (u, v) = (i as f64 / 20.0, j as f64 / 20.0 + 0.0007 * (j % 3) as f64);
                    let (d, jac) = r.eval_jacobian(u, v);
                    assert!((d[0] - u).abs() < 1e-14 && (d[1] - v).abs() < 1e-14);
                    assert!((jac[0][0] - 1.0).abs() < 1e-12 && (jac[1][1] - 1.0).abs() < 1e-12);
                    assert!(jac[0][1].abs() < 1e-12 && jac[1][0].abs() < 1e-12);
                }
            }
        }
        assert_eq!(
            Reparam::identity(&ReparamOptions::default())
                .unwrap()
                .n_free(),
            200
        );
    }

    #[test]
    fn boundary_stays_fixed_under_any_parameters() {
        let r = perturbed(&ReparamOptions::default(), 0.03, 7);
        for k in 0..=50 {
            let t = k as f64 / 50.0;
            for (u, v) in [(0.0, t), (1.0, t), (t, 0.0), (t, 1.0)] {
                let d = r.eval(u, v);
                assert!(
                    (d[0] - u).abs() < 1e-14 && (d[1] - v).abs() < 1e-14,
                    "({u},{v}) -> {d:?}"
                );
            }
        }
    }

    #[test]
    fn params_round_trip_and_validate() {
        let opts = ReparamOptions::default();
        let r = perturbed(&opts, 0.02, 3);
        let x = r.params();
        let r2 = Reparam::from_params(&opts, &x).unwrap();
        assert_eq!(r, r2);
        let mut bad = x.clone();
        bad.pop();
        assert!(matches!(
            Reparam::from_params(&opts, &bad),
            Err(ReparamError::WrongParameterCount { .. })
        ));
        let mut nan = x;
        nan[5] = f64::NAN;
        assert_eq!(
            Reparam::from_params(&opts, &nan),
            Err(ReparamError::NonFinite { index: 5 })
        );
        assert!(matches!(
            Reparam::identity(&ReparamOptions {
                control: [2, 5],
                degree: [1, 1]
            }),
            Err(ReparamError::NoInterior { .. })
        ));
    }

    #[test]
    fn serde_round_trip_validates() {
        let r = perturbed(&ReparamOptions::default(), 0.02, 4);
        let json = serde_json::to_string(&r).unwrap();
        let back: Reparam = serde_json::from_str(&json).unwrap();
        // serde_json (without its float_roundtrip feature) may round the last bit.
        assert_eq!(back.size(), r.size());
        for (a, b) in back.coefficients().iter().zip(r.coefficients()) {
            assert!((a[0] - b[0]).abs() < 1e-15 && (a[1] - b[1]).abs() < 1e-15);
        }
        let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
        v["coef"][0][0] = serde_json::json!(0.5);
        let e = serde_json::from_value::<Reparam>(v)
            .unwrap_err()
            .to_string();
        assert!(e.contains("boundary coefficient (0, 0)"), "{e}");
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let r = perturbed(
            &ReparamOptions {
                control: [9, 8],
                degree: [2, 3],
            },
            0.02,
            11,
        );
        let h = 1e-6;
        for &(u, v) in &[(0.21, 0.33), (0.77, 0.51), (0.5031, 0.913)] {
            let (_, j) = r.eval_jacobian(u, v);
            let du = [
                (r.eval(u + h, v)[0] - r.eval(u - h, v)[0]) / (2.0 * h),
                (r.eval(u + h, v)[1] - r.eval(u - h, v)[1]) / (2.0 * h),
            ];
            let dv = [
                (r.eval(u, v + h)[0] - r.eval(u, v - h)[0]) / (2.0 * h),
                (r.eval(u, v + h)[1] - r.eval(u, v - h)[1]) / (2.0 * h),
            ];
            for c in 0..2 {
                assert!((j[c][0] - du[c]).abs() < 1e-7);
                assert!((j[c][1] - dv[c]).abs() < 1e-7);
            }
        }
    }

    #[test]
    fn free_weights_are_the_parameter_derivative() {
        let opts = ReparamOptions::default();
        let r = perturbed(&opts, 0.02, 5);
        let x = r.params();
        let (u, v) = (0.437, 0.081);
        let w = r.free_weights(u, v);
        assert!(!w.is_empty() && w.len() <= 9);
        let h = 1e-6;
        for k in 0..x.len() {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[k] += h;
            xm[k] -= h;
            let dp = Reparam::from_params(&opts, &xp).unwrap().eval(u, v);
            let dm = Reparam::from_params(&opts, &xm).unwrap().eval(u, v);
            let (m, c) = (k / 2, k % 2);
            let want = w.iter().find(|e| e.0 == m).map_or(0.0, |e| e.1);
            let fd = (dp[c] - dm[c]) / (2.0 * h);
            assert!((fd - want).abs() < 1e-8, "param {k}: {fd} vs {want}");
            assert!(((dp[1 - c] - dm[1 - c]) / (2.0 * h)).abs() < 1e-8);
        }
    }

    /// Cost of one shape's landmarks `S(D(u_l))` with `S_u`, `S_v` on the default 51 x 51 grid
    /// (30 x 30 quadratic surface, 12 x 12 quadratic D); run with
    /// `cargo test --lib ssm::reparam -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn timing_landmarks() {
        let opts = ReparamOptions::default();
        let r = perturbed(&opts, 0.02, 9);
        let (pb, _) = PointBasis::grid(&r, 51);
        let s = crate::spline::surface::tests::wavy([2, 2], [30, 30]);
        let mut d = vec![[0.0; 2]; pb.n_points()];
        let mut g = vec![0.0; r.n_free()];
        let df: Vec<[f64; 2]> = vec![[0.1, -0.2]; pb.n_points()];
        let reps = 200;
        let cpu = || crate::spline::thread_cpu_seconds().unwrap_or(f64::NAN);
        let c0 = cpu();
        for _ in 0..reps {
            pb.eval_into(&r, &mut d);
            let mut acc = 0.0;
            for x in &d {
                let (p, su, sv) = s.d1(x[0], x[1]);
                acc += p[0] + su[1] + sv[2];
            }
            std::hint::black_box(acc);
        }
        let t_eval = (cpu() - c0) / reps as f64 * 1e6;
        let c0 = cpu();
        for _ in 0..reps {
            pb.accumulate_gradient(&df, &mut g);
        }
        let t_grad = (cpu() - c0) / reps as f64 * 1e6;
        // The objective's path: separable D, per-span polynomial S.
        let t = crate::spline::knots::linspace(0.0, 1.0, 51);
        let gb = GridBasis::new(&r, &t, &t);
        let poly = PolynomialSurface::new(&s);
        let np = pb.n_points();
        let (mut x, mut su, mut sv) = (vec![0.0; 3 * np], vec![[0.0; 3]; np], vec![[0.0; 3]; np]);
        let c0 = cpu();
        for _ in 0..reps {
            pb.landmarks_into(&s, &r, &mut x, &mut su, &mut sv);
            std::hint::black_box(&x);
        }
        let t_old = (cpu() - c0) / reps as f64 * 1e6;
        let c0 = cpu();
        for _ in 0..reps {
            gb.landmarks_into_polynomial(&poly, &r, &mut x, &mut su, &mut sv);
            std::hint::black_box(&x);
        }
        let t_new = (cpu() - c0) / reps as f64 * 1e6;
        let gl: Vec<f64> = (0..3 * np).map(|k| (k % 7) as f64 - 3.0).collect();
        let c0 = cpu();
        for _ in 0..reps {
            pb.landmark_gradient_flat(&su, &sv, &gl, &mut g);
        }
        let t_gold = (cpu() - c0) / reps as f64 * 1e6;
        let c0 = cpu();
        for _ in 0..reps {
            gb.landmark_gradient_flat(&su, &sv, &gl, &mut g);
        }
        let t_gnew = (cpu() - c0) / reps as f64 * 1e6;
        println!(
            "51x51 landmarks, one shape, cpu: D(u_l) + S, S_u, S_v {t_eval:.1} us, \
             gradient scatter {t_grad:.1} us; landmarks_into (point basis, B-spline) \
             {t_old:.1} us vs (grid basis, polynomial) {t_new:.1} us; gradient to the \
             parameters (point basis) {t_gold:.1} us vs (grid basis) {t_gnew:.1} us"
        );
    }

    #[test]
    fn landmark_gradient_matches_central_differences() {
        // f = sum_l c_l . S(D(u_l)) for fixed c_l: df/dparams through S and D.
        let opts = ReparamOptions::default();
        let r = perturbed(&opts, 0.02, 13);
        let s = crate::spline::surface::tests::wavy([2, 2], [30, 30]);
        let (pb, pts) = PointBasis::grid(&r, 21);
        let c: Vec<Point3> = (0..pts.len())
            .map(|l| [((l * 5) % 7) as f64 - 3.0, ((l * 3) % 4) as f64 - 1.5, 1.0])
            .collect();
        let f = |rr: &Reparam| -> f64 {
            let mut lm = Landmarks::default();
            pb.landmarks(&s, rr, &mut lm);
            lm.x.iter()
                .zip(&c)
                .map(|(x, c)| x[0] * c[0] + x[1] * c[1] + x[2] * c[2])
                .sum()
        };
        let mut lm = Landmarks::default();
        pb.landmarks(&s, &r, &mut lm);
        for (l, p) in pts.iter().enumerate().step_by(17) {
            let d = r.eval(p[0], p[1]);
            let (x, _, _) = s.d1(d[0], d[1]);
            assert!(crate::mesh::vec3::dist(x, lm.x[l]) < 1e-12);
        }
        let mut g = vec![0.0; r.n_free()];
        pb.landmark_gradient(&lm, &c, &mut g);
        let x = r.params();
        let h = 1e-6;
        let mut worst = 0.0f64;
        for k in 0..x.len() {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[k] += h;
            xm[k] -= h;
            let fd = (f(&Reparam::from_params(&opts, &xp).unwrap())
                - f(&Reparam::from_params(&opts, &xm).unwrap()))
                / (2.0 * h);
            worst = worst.max((fd - g[k]).abs() / (1.0 + g[k].abs()));
        }
        assert!(worst < 1e-6, "relative gradient error {worst}");
    }

    #[test]
    fn grid_basis_equals_point_basis() {
        for (opts, size) in [
            (ReparamOptions::default(), [51, 51]),
            (
                ReparamOptions {
                    control: [7, 9],
                    degree: [3, 2],
                },
                [13, 8],
            ),
        ] {
            let r = perturbed(&opts, 0.01, 21);
            let tu = crate::spline::knots::linspace(0.0, 1.0, size[0]);
            let tv = crate::spline::knots::linspace(0.0, 1.0, size[1]);
            let pts: Vec<[f64; 2]> = tu
                .iter()
                .flat_map(|&u| tv.iter().map(move |&v| [u, v]))
                .collect();
            let (pb, gb) = (PointBasis::new(&r, &pts), GridBasis::new(&r, &tu, &tv));
            assert_eq!(gb.n_points(), pts.len());
            let mut d = vec![[0.0; 2]; pts.len()];
            gb.eval_into(&r, &mut d);
            for (a, b) in d.iter().zip(pb.eval(&r)) {
                assert!((a[0] - b[0]).abs() < 1e-15 && (a[1] - b[1]).abs() < 1e-15);
            }
            let s = crate::spline::surface::tests::wavy([2, 2], [30, 30]);
            let poly = PolynomialSurface::new(&s);
            let np = pts.len();
            let (mut x0, mut su0, mut sv0) =
                (vec![0.0; 3 * np], vec![[0.0; 3]; np], vec![[0.0; 3]; np]);
            let (mut x1, mut su1, mut sv1) = (x0.clone(), su0.clone(), sv0.clone());
            let (mut x2, mut su2, mut sv2) = (x0.clone(), su0.clone(), sv0.clone());
            pb.landmarks_into(&s, &r, &mut x0, &mut su0, &mut sv0);
            gb.landmarks_into(&s, &r, &mut x1, &mut su1, &mut sv1);
            gb.landmarks_into_polynomial(&poly, &r, &mut x2, &mut su2, &mut sv2);
            for k in 0..3 * np {
                assert!((x0[k] - x1[k]).abs() < 1e-12 && (x0[k] - x2[k]).abs() < 1e-12);
            }
            for l in 0..np {
                for c in 0..3 {
                    for (a, b) in [(su0[l][c], su1[l][c]), (su0[l][c], su2[l][c])] {
                        assert!((a - b).abs() < 1e-10 * (1.0 + a.abs()), "{a} vs {b}");
                    }
                    for (a, b) in [(sv0[l][c], sv1[l][c]), (sv0[l][c], sv2[l][c])] {
                        assert!((a - b).abs() < 1e-10 * (1.0 + a.abs()), "{a} vs {b}");
                    }
                }
            }
            let g: Vec<f64> = (0..3 * np).map(|k| ((k * 7) % 11) as f64 - 5.0).collect();
            let (mut g0, mut g1) = (vec![0.0; r.n_free()], vec![0.0; r.n_free()]);
            pb.landmark_gradient_flat(&su0, &sv0, &g, &mut g0);
            gb.landmark_gradient_flat(&su0, &sv0, &g, &mut g1);
            let scale = g0.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            for (a, b) in g0.iter().zip(&g1) {
                assert!((a - b).abs() < 1e-12 * scale, "{a} vs {b}");
            }
        }
    }

    #[test]
    fn point_basis_matches_direct_evaluation_and_gradient() {
        let opts = ReparamOptions::default();
        let r = perturbed(&opts, 0.02, 9);
        let (pb, pts) = PointBasis::grid(&r, 51);
        assert_eq!(pb.n_points(), 2601);
        let d = pb.eval(&r);
        for (l, p) in pts.iter().enumerate() {
            let e = r.eval(p[0], p[1]);
            assert!((d[l][0] - e[0]).abs() < 1e-14 && (d[l][1] - e[1]).abs() < 1e-14);
        }
        // Gradient of f = sum_l a_l . D(u_l) with fixed a_l is sum_l a_l^c * weights.
        let a: Vec<[f64; 2]> = (0..pts.len())
            .map(|l| [((l * 7) % 5) as f64 - 2.0, ((l * 3) % 7) as f64 - 3.0])
            .collect();
        let f = |rr: &Reparam| -> f64 {
            pb.eval(rr)
                .iter()
                .zip(&a)
                .map(|(d, a)| d[0] * a[0] + d[1] * a[1])
                .sum()
        };
        let mut g = vec![0.0; r.n_free()];
        pb.accumulate_gradient(&a, &mut g);
        let x = r.params();
        for k in (0..x.len()).step_by(13) {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[k] += 1e-5;
            xm[k] -= 1e-5;
            let fd = (f(&Reparam::from_params(&opts, &xp).unwrap())
                - f(&Reparam::from_params(&opts, &xm).unwrap()))
                / 2e-5;
            assert!(
                (fd - g[k]).abs() < 1e-6 * (1.0 + g[k].abs()),
                "{k}: {fd} vs {}",
                g[k]
            );
        }
        // The iterator view agrees with the direct one.
        let direct = r.free_weights(pts[777][0], pts[777][1]);
        let cached: Vec<_> = pb.free_weights(777).collect();
        assert_eq!(direct.len(), cached.len());
        for (x, y) in direct.iter().zip(&cached) {
            assert_eq!(x.0, y.0);
            assert!((x.1 - y.1).abs() < 1e-15);
        }
    }
}
