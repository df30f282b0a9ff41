//! The diffeomorphism constraint (14d): `det J_D > 0` on the whole unit square. A dense-sample
//! minimum, and a certificate: on each knot span `det J` is one polynomial of degree
//! `(2p - 1) x (2q - 1)` whose Bernstein coefficients bound it from below, so all coefficients
//! positive proves `det J > 0` everywhere. The coefficients, with their analytic sparse
//! gradient, are the constraint values an optimizer keeps above a margin.

// Index loops follow the tensor-product formulas term by term.
#![allow(clippy::needless_range_loop)]

use nalgebra::DMatrix;

use super::reparam::Reparam;
use crate::spline::basis::basis_funs;

/// Plain 2D convolution `out[i][j] += sign * sum f[a][b] g[i-a][j-b]`, `f` of shape
/// `(m1+1) x (m2+1)`, `g` of `(n1+1) x (n2+1)`, `out` of `(m1+n1+1) x (m2+n2+1)`, row-major.
/// In the scaled Bernstein basis (`C(n, i) t^i (1-t)^(n-i)` with the binomial moved into the
/// coefficient) a product of polynomials is exactly this convolution, so the binomial weights
/// of the Bernstein product formula are applied once per span instead of once per term.
#[inline]
fn conv2(
    f: &[f64],
    (m1, m2): (usize, usize),
    g: &[f64],
    (n1, n2): (usize, usize),
    sign: f64,
    out: &mut [f64],
) {
    let w = m2 + n2 + 1;
    for a in 0..=m1 {
        for b in 0..=m2 {
            let fab = sign * f[a * (m2 + 1) + b];
            for c in 0..=n1 {
                let o = &mut out[(a + c) * w + b..(a + c) * w + b + n2 + 1];
                let gr = &g[c * (n2 + 1)..(c + 1) * (n2 + 1)];
                for (x, y) in o.iter_mut().zip(gr) {
                    *x += fab * y;
                }
            }
        }
    }
}

/// One knot span of one direction: its place and the Bezier extraction
/// `B_{first + r}(x) = sum_k ext[k][r] Bern_{k,p}((x - lo) / h)`.
#[derive(Debug, Clone, PartialEq)]
struct Span {
    first: usize,
    lo: f64,
    h: f64,
    /// `(p + 1) x (p + 1)`, row-major `[k][r]`, times `C(p, k)` (scaled Bernstein basis).
    ext: Vec<f64>,
    /// Bernstein coefficients of `d B_{first + r} / dx` (degree `p - 1`, per parameter unit):
    /// `p x (p + 1)`, row-major `[k][r]`, times `C(p - 1, k)`.
    dext: Vec<f64>,
}

fn extract_spans(kv: &crate::spline::KnotVector) -> Vec<Span> {
    let p = kv.degree();
    kv.spans()
        .into_iter()
        .map(|(s, lo, hi)| {
            let h = hi - lo;
            // Interpolate each basis function's piece at p + 1 equispaced nodes in the Bernstein
            // basis: exact (to rounding) for any knot vector, and well conditioned for the small
            // degrees supported.
            let m = DMatrix::<f64>::from_fn(p + 1, p + 1, |k, j| {
                bernstein(p, j, k as f64 / p.max(1) as f64)
            });
            let vals = DMatrix::<f64>::from_fn(p + 1, p + 1, |k, r| {
                basis_funs(kv, s, lo + h * k as f64 / p.max(1) as f64)[r]
            });
            let ext = m
                .lu()
                .solve(&vals)
                .unwrap_or_else(|| DMatrix::identity(p + 1, p + 1));
            let mut scaled = vec![0.0; (p + 1) * (p + 1)];
            let mut dscaled = vec![0.0; p * (p + 1)];
            for r in 0..=p {
                for k in 0..=p {
                    scaled[k * (p + 1) + r] = binomial(p, k) * ext[(k, r)];
                }
                for k in 0..p {
                    dscaled[k * (p + 1) + r] =
                        binomial(p - 1, k) * p as f64 / h * (ext[(k + 1, r)] - ext[(k, r)]);
                }
            }
            Span {
                first: s - p,
                lo,
                h,
                ext: scaled,
                dext: dscaled,
            }
        })
        .collect()
}

/// The binomial coefficient `C(n, k)` as a float (exact for the small degrees here).
fn binomial(n: usize, k: usize) -> f64 {
    let mut c = 1.0;
    for i in 0..k {
        c = c * (n - i) as f64 / (i + 1) as f64;
    }
    c
}

/// `Bern_{j,n}(t) = C(n, j) t^j (1 - t)^(n - j)`.
fn bernstein(n: usize, j: usize, t: f64) -> f64 {
    binomial(n, j) * t.powi(j as i32) * (1.0 - t).powi((n - j) as i32)
}

/// Scaled Bernstein coefficients of the partial derivatives of `D` on one span pair:
/// `du[c]` = `d D^c / du` (degree `(p-1, q)`), `dv[c]` = `d D^c / dv` (degree `(p, q-1)`).
#[derive(Debug, Clone)]
struct Fields {
    du: [Vec<f64>; 2],
    dv: [Vec<f64>; 2],
}

impl Fields {
    fn clear(&mut self) {
        for v in self.du.iter_mut().chain(self.dv.iter_mut()) {
            v.iter_mut().for_each(|x| *x = 0.0);
        }
    }
}

/// Constraint rows in compressed sparse row form: row `k` has columns
/// `cols[row_ptr[k]..row_ptr[k + 1]]` (free parameter indices `2 m + c`, increasing) with
/// values `vals[..]`. The pattern depends only on the layout (entries that happen to be zero
/// are kept), so an optimizer can allocate once.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SparseRows {
    pub n_cols: usize,
    pub row_ptr: Vec<usize>,
    pub cols: Vec<usize>,
    pub vals: Vec<f64>,
}

impl SparseRows {
    pub fn n_rows(&self) -> usize {
        self.row_ptr.len().saturating_sub(1)
    }

    /// `(column, value)` pairs of row `k`.
    pub fn row(&self, k: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let r = self.row_ptr[k]..self.row_ptr[k + 1];
        self.cols[r.clone()]
            .iter()
            .copied()
            .zip(self.vals[r].iter().copied())
    }
}

/// The Bernstein form of `det J_D` on every knot span of a reparameterization layout.
///
/// Constraint `k` is coefficient `(i, j)` (degree `(2p-1, 2q-1)`, row-major) of span
/// `(a, b)` (row-major over the non-empty spans, `u` slowest):
/// `k = (a * n_spans_v + b) * (2p) (2q) + i * 2q + j`. Values are dimensionless; identity gives 1.
///
/// By the convex hull property the coefficients bound `det J` from both sides on their span:
/// `margin <= c_k` certifies `det J >= margin` (no fold, and at most `1 / margin` local area
/// compression), and `c_k <= 1 / margin` bounds the expansion too. Since `D` maps the square
/// onto itself, `det J` averages to 1, so two-sided bounds are the natural guard against the
/// landmark-crowding degeneracy of SPEC 1.3.
#[derive(Debug, Clone, PartialEq)]
pub struct DetBernstein {
    p: usize,
    q: usize,
    nb2: usize,
    spans_u: Vec<Span>,
    spans_v: Vec<Span>,
    /// `1 / (C(2p-1, i) C(2q-1, j))`: back from the scaled basis, per output coefficient.
    out_scale: Vec<f64>,
    /// Free cell of each coefficient `(i, j)` (row-major), `usize::MAX` on the boundary.
    cells: Vec<usize>,
    n_free: usize,
}

/// Settings of the certificate.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct CertifyOptions {
    /// Halvings of a span (in both directions) before a span whose Bernstein coefficients are
    /// not all positive is declared undecided (default 8: cells of 1/256 of a span).
    pub max_depth: usize,
    /// Samples per direction for the reported sampled minimum (default 101).
    pub samples: usize,
    /// Budget of sub-patches over all spans; beyond it undecided spans stay undecided
    /// (default 200,000), so a near-tangent `det J` cannot stall a job.
    pub max_patches: usize,
}

impl Default for CertifyOptions {
    fn default() -> Self {
        Self {
            max_depth: 8,
            samples: 101,
            max_patches: 200_000,
        }
    }
}

/// What the certificate proves.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", tag = "status")]
pub enum CertificateStatus {
    /// Every (subdivided) Bernstein coefficient is positive: `det J > 0` on the whole square.
    Positive,
    /// `det J(at) = det <= 0` at an exact point: `D` folds there.
    Fold { at: [f64; 2], det: f64 },
    /// Neither proved within the subdivision depth (`det J` touches zero, or nearly).
    Undecided,
}

/// The Jacobian check of one reparameterization (SPEC 1.3 "min_jacobian" per shape).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct JacobianCheck {
    pub status: CertificateStatus,
    /// A proven lower bound of `det J` over the square (smallest coefficient after subdivision).
    pub lower_bound: f64,
    /// Smallest Bernstein coefficient before subdivision (the constraint values' minimum).
    pub bernstein_min: f64,
    /// Smallest `det J` on a `samples x samples` grid, and where.
    pub sampled_min: f64,
    pub sampled_at: [f64; 2],
    pub samples: usize,
    /// Sub-patches examined by the subdivision.
    pub patches: usize,
}

impl DetBernstein {
    /// Precomputes the span extraction for `reparam`'s layout (not its coefficients).
    pub fn new(reparam: &Reparam) -> Self {
        let [p, q] = reparam.degree();
        let [nb1, nb2] = reparam.size();
        let (d1, d2) = (2 * p - 1, 2 * q - 1);
        let out_scale = (0..=d1)
            .flat_map(|i| (0..=d2).map(move |j| 1.0 / (binomial(d1, i) * binomial(d2, j))))
            .collect();
        let cells = (0..nb1 * nb2)
            .map(|f| reparam.free_cell(f / nb2, f % nb2).unwrap_or(usize::MAX))
            .collect();
        Self {
            p,
            q,
            nb2,
            spans_u: extract_spans(reparam.knots_u()),
            spans_v: extract_spans(reparam.knots_v()),
            out_scale,
            cells,
            n_free: reparam.n_free(),
        }
    }

    /// Degree of `det J` per span, `(2p - 1, 2q - 1)`.
    pub fn det_degree(&self) -> (usize, usize) {
        (2 * self.p - 1, 2 * self.q - 1)
    }

    fn per_span(&self) -> usize {
        4 * self.p * self.q
    }

    /// Number of constraint values.
    pub fn n_constraints(&self) -> usize {
        self.spans_u.len() * self.spans_v.len() * self.per_span()
    }

    /// The parameter point each constraint belongs to (its coefficient's Greville point inside
    /// the span), e.g. to show where a constraint is active.
    pub fn locations(&self) -> Vec<[f64; 2]> {
        let (d1, d2) = self.det_degree();
        let mut out = Vec::with_capacity(self.n_constraints());
        for su in &self.spans_u {
            for sv in &self.spans_v {
                for i in 0..=d1 {
                    for j in 0..=d2 {
                        out.push([
                            su.lo + su.h * i as f64 / d1 as f64,
                            sv.lo + sv.h * j as f64 / d2 as f64,
                        ]);
                    }
                }
            }
        }
        out
    }

    /// The four derivative fields of `D` on a span pair in scaled Bernstein form, into `f`:
    /// `[D^u_u, D^v_u]` of degree `(p-1, q)` (`p (q+1)` each) then `[D^u_v, D^v_v]` of degree
    /// `(p, q-1)` (`(p+1) q` each). `t` is scratch of `2 (p+1) (2q+1)`.
    fn span_fields(&self, reparam: &Reparam, su: &Span, sv: &Span, f: &mut Fields, t: &mut [f64]) {
        let (p, q) = (self.p, self.q);
        let coef = reparam.coefficients();
        // Contract along v first: tv[c][r][l] = sum_s ext_v[l][s] b^c_rs and
        // tdv[c][r][l] = sum_s dext_v[l][s] b^c_rs.
        let (tv, tdv) = t.split_at_mut(2 * (p + 1) * (q + 1));
        tv.iter_mut().for_each(|x| *x = 0.0);
        tdv.iter_mut().for_each(|x| *x = 0.0);
        for r in 0..=p {
            for s in 0..=q {
                let b = coef[(su.first + r) * self.nb2 + sv.first + s];
                for c in 0..2 {
                    for l in 0..=q {
                        tv[(c * (p + 1) + r) * (q + 1) + l] += sv.ext[l * (q + 1) + s] * b[c];
                    }
                    for l in 0..q {
                        tdv[(c * (p + 1) + r) * q + l] += sv.dext[l * (q + 1) + s] * b[c];
                    }
                }
            }
        }
        f.clear();
        for c in 0..2 {
            for r in 0..=p {
                for k in 0..p {
                    let a = su.dext[k * (p + 1) + r];
                    for l in 0..=q {
                        f.du[c][k * (q + 1) + l] += a * tv[(c * (p + 1) + r) * (q + 1) + l];
                    }
                }
                for k in 0..=p {
                    let a = su.ext[k * (p + 1) + r];
                    for l in 0..q {
                        f.dv[c][k * q + l] += a * tdv[(c * (p + 1) + r) * q + l];
                    }
                }
            }
        }
    }

    /// `det = D^u_u D^v_v - D^u_v D^v_u` of one span into `out` (true Bernstein coefficients).
    fn span_det(&self, f: &Fields, out: &mut [f64]) {
        let (da, db) = ((self.p - 1, self.q), (self.p, self.q - 1));
        out.iter_mut().for_each(|x| *x = 0.0);
        conv2(&f.du[0], da, &f.dv[1], db, 1.0, out);
        conv2(&f.du[1], da, &f.dv[0], db, -1.0, out);
        for (x, w) in out.iter_mut().zip(&self.out_scale) {
            *x *= w;
        }
    }

    fn workspace(&self) -> (Fields, Vec<f64>) {
        let (p, q) = (self.p, self.q);
        (
            Fields {
                du: [vec![0.0; p * (q + 1)], vec![0.0; p * (q + 1)]],
                dv: [vec![0.0; (p + 1) * q], vec![0.0; (p + 1) * q]],
            },
            vec![0.0; 2 * (p + 1) * (2 * q + 1)],
        )
    }

    /// The constraint values: all Bernstein coefficients of `det J` (see the type's docs for
    /// the order). Their minimum is a lower bound of `det J` on the whole square.
    pub fn values(&self, reparam: &Reparam) -> Vec<f64> {
        let mut out = vec![0.0; self.n_constraints()];
        let ps = self.per_span();
        let (mut f, mut t) = self.workspace();
        let mut k = 0;
        for su in &self.spans_u {
            for sv in &self.spans_v {
                self.span_fields(reparam, su, sv, &mut f, &mut t);
                self.span_det(&f, &mut out[k * ps..(k + 1) * ps]);
                k += 1;
            }
        }
        out
    }

    /// The constraint values and their exact gradient with respect to the free parameters
    /// (`n_constraints x n_free`, sparse: each row involves the `(p+1)(q+1)` coefficients of
    /// its span, two parameters each).
    pub fn values_and_gradient(&self, reparam: &Reparam) -> (Vec<f64>, SparseRows) {
        let mut values = Vec::new();
        let mut rows = SparseRows::default();
        self.values_and_gradient_into(reparam, &mut values, &mut rows);
        (values, rows)
    }

    /// [`DetBernstein::values_and_gradient`] into caller-owned buffers, which keep their
    /// capacity between optimizer iterations.
    pub fn values_and_gradient_into(
        &self,
        reparam: &Reparam,
        values: &mut Vec<f64>,
        rows: &mut SparseRows,
    ) {
        let (p, q) = (self.p, self.q);
        let ps = self.per_span();
        let nloc = (p + 1) * (q + 1);
        values.clear();
        values.resize(self.n_constraints(), 0.0);
        rows.n_cols = self.n_free;
        rows.row_ptr.clear();
        rows.cols.clear();
        rows.vals.clear();
        rows.row_ptr.reserve(self.n_constraints() + 1);
        rows.cols.reserve(self.n_constraints() * 2 * nloc);
        rows.vals.reserve(self.n_constraints() * 2 * nloc);
        rows.row_ptr.push(0);
        let (mut f, mut t) = self.workspace();
        let mut block = vec![0.0; ps * 2 * nloc];
        let mut eu = vec![0.0; p * (q + 1)];
        let mut ev = vec![0.0; (p + 1) * q];
        let mut locals = Vec::with_capacity(nloc);
        let mut k = 0;
        for su in &self.spans_u {
            for sv in &self.spans_v {
                self.span_fields(reparam, su, sv, &mut f, &mut t);
                self.span_det(&f, &mut values[k * ps..(k + 1) * ps]);
                k += 1;
                self.span_row_block(su, sv, &f, &mut locals, &mut eu, &mut ev, &mut block);
                for c in 0..ps {
                    let w = self.out_scale[c];
                    for (ti, &(m, _, _)) in locals.iter().enumerate() {
                        rows.cols.push(2 * m);
                        rows.vals.push(w * block[2 * ti * ps + c]);
                        rows.cols.push(2 * m + 1);
                        rows.vals.push(w * block[(2 * ti + 1) * ps + c]);
                    }
                    rows.row_ptr.push(rows.cols.len());
                }
            }
        }
    }

    /// The free local coefficients of span pair `(su, sv)` into `locals` (`(free cell, r, s)`,
    /// in increasing free-cell order) and the scaled Bernstein form of `d det / d b` for each
    /// into `block` (`2 ti ps..` for `b^u` of local `ti`, then `b^v`), given the span's fields
    /// `f`. `eu`, `ev` are scratch of `p (q+1)` and `(p+1) q`; `block` holds `ps 2 (p+1)(q+1)`.
    #[allow(clippy::too_many_arguments)]
    fn span_row_block(
        &self,
        su: &Span,
        sv: &Span,
        f: &Fields,
        locals: &mut Vec<(usize, usize, usize)>,
        eu: &mut [f64],
        ev: &mut [f64],
        block: &mut [f64],
    ) {
        let (p, q) = (self.p, self.q);
        let ps = self.per_span();
        let (da, db) = ((p - 1, q), (p, q - 1));
        locals.clear();
        for r in 0..=p {
            for s in 0..=q {
                let m = self.cells[(su.first + r) * self.nb2 + sv.first + s];
                if m != usize::MAX {
                    locals.push((m, r, s));
                }
            }
        }
        let nl = locals.len();
        block[..ps * 2 * nl].iter_mut().for_each(|x| *x = 0.0);
        for (ti, &(_, r, s)) in locals.iter().enumerate() {
            // Scaled Bernstein form of d/du and d/dv of basis function (r, s).
            for kk in 0..p {
                for l in 0..=q {
                    eu[kk * (q + 1) + l] = su.dext[kk * (p + 1) + r] * sv.ext[l * (q + 1) + s];
                }
            }
            for kk in 0..=p {
                for l in 0..q {
                    ev[kk * q + l] = su.ext[kk * (p + 1) + r] * sv.dext[l * (q + 1) + s];
                }
            }
            let (gu, gv) = block[2 * ti * ps..(2 * ti + 2) * ps].split_at_mut(ps);
            // d det / d b^u_rs = Eu D^v_v - Ev D^v_u.
            conv2(eu, da, &f.dv[1], db, 1.0, gu);
            conv2(&f.du[1], da, ev, db, -1.0, gu);
            // d det / d b^v_rs = D^u_u Ev - Eu D^u_v.
            conv2(&f.du[0], da, ev, db, 1.0, gv);
            conv2(eu, da, &f.dv[0], db, -1.0, gv);
        }
    }

    /// The span pairs in constraint order with their weights (`per_span` each), skipping the
    /// spans whose weights are all zero.
    fn weighted_spans<'a>(
        &'a self,
        weights: &'a [f64],
    ) -> impl Iterator<Item = (&'a Span, &'a Span, &'a [f64])> + 'a {
        let ps = self.per_span();
        self.spans_u
            .iter()
            .flat_map(move |su| self.spans_v.iter().map(move |sv| (su, sv)))
            .zip(weights.chunks_exact(ps))
            .filter(|(_, w)| w.iter().any(|&x| x != 0.0))
            .map(|((su, sv), w)| (su, sv, w))
    }

    /// `sum_k weights[k] grad c_k grad c_k^T`, the Gauss-Newton part of the Hessian of
    /// `sum_k phi_k(c_k)` with `weights[k] = phi_k''(c_k)`, over the parameters it touches:
    /// `(params, matrix)` with `params` increasing and `matrix` dense row-major
    /// `params.len()` squared; `None` if every weight is zero. Only spans with a non-zero weight
    /// are visited.
    pub fn weighted_outer(
        &self,
        reparam: &Reparam,
        weights: &[f64],
    ) -> Option<(Vec<usize>, Vec<f64>)> {
        let (p, q) = (self.p, self.q);
        let ps = self.per_span();
        let nloc = (p + 1) * (q + 1);
        // The parameters of the active spans, and where each sits in the compressed matrix.
        let mut map = vec![usize::MAX; self.n_free];
        for (su, sv, _) in self.weighted_spans(weights) {
            for r in 0..=p {
                for s in 0..=q {
                    let m = self.cells[(su.first + r) * self.nb2 + sv.first + s];
                    if m != usize::MAX {
                        map[2 * m] = 0;
                        map[2 * m + 1] = 0;
                    }
                }
            }
        }
        let params: Vec<usize> = (0..self.n_free).filter(|&i| map[i] == 0).collect();
        if params.is_empty() {
            return None;
        }
        for (c, &i) in params.iter().enumerate() {
            map[i] = c;
        }
        let n = params.len();
        let mut out = vec![0.0; n * n];
        let (mut f, mut t) = self.workspace();
        let mut eu = vec![0.0; p * (q + 1)];
        let mut ev = vec![0.0; (p + 1) * q];
        let mut block = vec![0.0; ps * 2 * nloc];
        let mut locals = Vec::with_capacity(nloc);
        let mut cols = Vec::with_capacity(2 * nloc);
        let mut row = Vec::with_capacity(2 * nloc);
        for (su, sv, w) in self.weighted_spans(weights) {
            self.span_fields(reparam, su, sv, &mut f, &mut t);
            self.span_row_block(su, sv, &f, &mut locals, &mut eu, &mut ev, &mut block);
            cols.clear();
            for &(m, _, _) in locals.iter() {
                cols.push(map[2 * m]);
                cols.push(map[2 * m + 1]);
            }
            for (c, &wc) in w.iter().enumerate() {
                if wc == 0.0 {
                    continue;
                }
                let sc = self.out_scale[c];
                row.clear();
                for ti in 0..locals.len() {
                    row.push(sc * block[2 * ti * ps + c]);
                    row.push(sc * block[(2 * ti + 1) * ps + c]);
                }
                for (&a, &ra) in cols.iter().zip(&row) {
                    let wa = wc * ra;
                    let line = &mut out[a * n..(a + 1) * n];
                    for (&b, &rb) in cols.iter().zip(&row) {
                        line[b] += wa * rb;
                    }
                }
            }
        }
        Some((params, out))
    }

    /// `grad += sum_k weights[k] d c_k / d params` (`weights` one per constraint, `grad`
    /// `n_free` long) without forming the constraint Jacobian: only spans with a non-zero
    /// weight are visited, so a barrier that is active on a few spans costs a few spans. Equal
    /// to the row sums of [`DetBernstein::values_and_gradient`].
    pub fn accumulate_weighted_gradient(
        &self,
        reparam: &Reparam,
        weights: &[f64],
        grad: &mut [f64],
    ) {
        let (p, q) = (self.p, self.q);
        let ps = self.per_span();
        let nloc = (p + 1) * (q + 1);
        let (mut f, mut t) = self.workspace();
        let mut eu = vec![0.0; p * (q + 1)];
        let mut ev = vec![0.0; (p + 1) * q];
        let mut block = vec![0.0; ps * 2 * nloc];
        let mut locals = Vec::with_capacity(nloc);
        for (su, sv, w) in self.weighted_spans(weights) {
            self.span_fields(reparam, su, sv, &mut f, &mut t);
            self.span_row_block(su, sv, &f, &mut locals, &mut eu, &mut ev, &mut block);
            for (ti, &(m, _, _)) in locals.iter().enumerate() {
                let (gu, gv) = block[2 * ti * ps..(2 * ti + 2) * ps].split_at(ps);
                let (mut au, mut av) = (0.0, 0.0);
                for c in 0..ps {
                    let wc = w[c] * self.out_scale[c];
                    au += wc * gu[c];
                    av += wc * gv[c];
                }
                grad[2 * m] += au;
                grad[2 * m + 1] += av;
            }
        }
    }

    /// Proves `det J > 0` on the whole square, or finds a point where it is not: spans whose
    /// Bernstein coefficients are not all positive are halved (de Casteljau) until every
    /// piece's coefficients are positive, a piece's corner (an exact value) is `<= 0`, or
    /// `max_depth` is reached. Also reports the sampled minimum on a grid.
    pub fn certify(&self, reparam: &Reparam, opts: &CertifyOptions) -> JacobianCheck {
        let values = self.values(reparam);
        let (d1, d2) = self.det_degree();
        let ps = self.per_span();
        let bernstein_min = values.iter().copied().fold(f64::INFINITY, f64::min);
        let mut lower_bound = f64::INFINITY;
        let mut fold: Option<([f64; 2], f64)> = None;
        let mut undecided = false;
        let mut patches = 0;
        let mut k = 0;
        for su in &self.spans_u {
            for sv in &self.spans_v {
                let c = &values[k * ps..(k + 1) * ps];
                k += 1;
                let mut stack = vec![(c.to_vec(), [su.lo, sv.lo], [su.h, sv.h], 0usize)];
                while let Some((c, lo, h, depth)) = stack.pop() {
                    patches += 1;
                    let min = c.iter().copied().fold(f64::INFINITY, f64::min);
                    if min > 0.0 {
                        lower_bound = lower_bound.min(min);
                        continue;
                    }
                    let corners = [
                        (c[0], [lo[0], lo[1]]),
                        (c[d2], [lo[0], lo[1] + h[1]]),
                        (c[d1 * (d2 + 1)], [lo[0] + h[0], lo[1]]),
                        (c[d1 * (d2 + 1) + d2], [lo[0] + h[0], lo[1] + h[1]]),
                    ];
                    if let Some(&(det, at)) = corners.iter().find(|x| x.0 <= 0.0) {
                        lower_bound = lower_bound.min(min);
                        if fold.is_none_or(|f| det < f.1) {
                            fold = Some((at, det));
                        }
                        continue;
                    }
                    if depth >= opts.max_depth || patches >= opts.max_patches {
                        lower_bound = lower_bound.min(min);
                        undecided = true;
                        continue;
                    }
                    let half = [0.5 * h[0], 0.5 * h[1]];
                    for (qu, qv, piece) in subdivide(&c, d1, d2) {
                        let plo = [lo[0] + qu as f64 * half[0], lo[1] + qv as f64 * half[1]];
                        stack.push((piece, plo, half, depth + 1));
                    }
                }
            }
        }
        let status = match (fold, undecided) {
            (Some((at, det)), _) => CertificateStatus::Fold { at, det },
            (None, true) => CertificateStatus::Undecided,
            (None, false) => CertificateStatus::Positive,
        };
        let (sampled_min, sampled_at) = sampled_min_det(reparam, opts.samples);
        JacobianCheck {
            status,
            lower_bound,
            bernstein_min,
            sampled_min,
            sampled_at,
            samples: opts.samples,
            patches,
        }
    }
}

/// The full Jacobian check of one reparameterization with default settings: what a model
/// reports as `min_jacobian` for each shape (`sampled_min`, with the certified `lower_bound`).
pub fn check_jacobian(reparam: &Reparam) -> JacobianCheck {
    DetBernstein::new(reparam).certify(reparam, &CertifyOptions::default())
}

/// De Casteljau at `t = 1/2` in both directions: the four quarter patches
/// `(0|1 in u, 0|1 in v, coefficients)` of a `(d1+1) x (d2+1)` Bernstein patch.
fn subdivide(c: &[f64], d1: usize, d2: usize) -> Vec<(usize, usize, Vec<f64>)> {
    let w = d2 + 1;
    let split = |x: &[f64]| -> (Vec<f64>, Vec<f64>) {
        let d = x.len() - 1;
        let mut work = x.to_vec();
        let mut left = vec![0.0; d + 1];
        let mut right = vec![0.0; d + 1];
        left[0] = work[0];
        right[d] = work[d];
        for level in 1..=d {
            for i in 0..=d - level {
                work[i] = 0.5 * (work[i] + work[i + 1]);
            }
            left[level] = work[0];
            right[d - level] = work[d - level];
        }
        (left, right)
    };
    // Split every column (along u), then every row (along v) of each half.
    let mut halves = [vec![0.0; c.len()], vec![0.0; c.len()]];
    for j in 0..w {
        let col: Vec<f64> = (0..=d1).map(|i| c[i * w + j]).collect();
        let (l, r) = split(&col);
        for i in 0..=d1 {
            halves[0][i * w + j] = l[i];
            halves[1][i * w + j] = r[i];
        }
    }
    let mut out = Vec::with_capacity(4);
    for (qu, half) in halves.iter().enumerate() {
        let mut lo = vec![0.0; c.len()];
        let mut hi = vec![0.0; c.len()];
        for i in 0..=d1 {
            let (l, r) = split(&half[i * w..(i + 1) * w]);
            lo[i * w..(i + 1) * w].copy_from_slice(&l);
            hi[i * w..(i + 1) * w].copy_from_slice(&r);
        }
        out.push((qu, 0, lo));
        out.push((qu, 1, hi));
    }
    out
}

/// The smallest `det J` of `D` on an `n x n` grid over the unit square, and where. A sample
/// check alone can miss a fold between points; see [`DetBernstein::certify`].
pub fn sampled_min_det(reparam: &Reparam, n: usize) -> (f64, [f64; 2]) {
    let t = crate::spline::knots::linspace(0.0, 1.0, n.max(2));
    let mut best = (f64::INFINITY, [0.0, 0.0]);
    for &u in &t {
        for &v in &t {
            let d = reparam.det_jacobian(u, v);
            if d < best.0 {
                best = (d, [u, v]);
            }
        }
    }
    best
}

/// `det J` of `D` at the points of an `n x n` grid over the unit square (u slowest, both ends
/// included) and its exact gradient in the free parameters: the sampled form of constraint
/// (14d) that the paper gives its optimizer, kept for comparisons with optimizers that take it.
/// Unlike the Bernstein coefficients it proves nothing between the points.
pub fn sampled_det_and_gradient(reparam: &Reparam, n: usize) -> (Vec<f64>, SparseRows) {
    use crate::spline::MAX_DEGREE;
    use crate::spline::basis::ders_basis_funs;
    let t = crate::spline::knots::linspace(0.0, 1.0, n.max(2));
    let [p, q] = reparam.degree();
    let nb2 = reparam.size()[1];
    let (ku, kv) = (reparam.knots_u(), reparam.knots_v());
    let coef = reparam.coefficients();
    let mut values = Vec::with_capacity(t.len() * t.len());
    let mut rows = SparseRows {
        n_cols: reparam.n_free(),
        row_ptr: vec![0],
        ..Default::default()
    };
    for &u in &t {
        let su = ku.find_span(u);
        let mut a = [[0.0; MAX_DEGREE + 1]; 2];
        ders_basis_funs(ku, su, u, &mut a);
        for &v in &t {
            let sv = kv.find_span(v);
            let mut b = [[0.0; MAX_DEGREE + 1]; 2];
            ders_basis_funs(kv, sv, v, &mut b);
            // j[c][d] = d D^c / d u_d.
            let mut j = [[0.0; 2]; 2];
            for r in 0..=p {
                for s in 0..=q {
                    let c = coef[(su - p + r) * nb2 + sv - q + s];
                    let (wu, wv) = (a[1][r] * b[0][s], a[0][r] * b[1][s]);
                    for k in 0..2 {
                        j[k][0] += wu * c[k];
                        j[k][1] += wv * c[k];
                    }
                }
            }
            values.push(j[0][0] * j[1][1] - j[0][1] * j[1][0]);
            // det is linear in each coefficient: d det / d b^u = wu J^v_v - wv J^v_u,
            // d det / d b^v = J^u_u wv - J^u_v wu. Free cells increase with (r, s).
            for r in 0..=p {
                for s in 0..=q {
                    if let Some(m) = reparam.free_cell(su - p + r, sv - q + s) {
                        let (wu, wv) = (a[1][r] * b[0][s], a[0][r] * b[1][s]);
                        rows.cols.push(2 * m);
                        rows.vals.push(wu * j[1][1] - wv * j[1][0]);
                        rows.cols.push(2 * m + 1);
                        rows.vals.push(j[0][0] * wv - j[0][1] * wu);
                    }
                }
            }
            rows.row_ptr.push(rows.cols.len());
        }
    }
    (values, rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weighted_gradient_equals_the_weighted_row_sums() {
        let r = crate::ssm::reparam::tests::perturbed(&ReparamOptions::default(), 0.02, 21);
        let det = DetBernstein::new(&r);
        let (_, rows) = det.values_and_gradient(&r);
        // Weights on a scattering of constraints only (most spans inactive).
        let w: Vec<f64> = (0..det.n_constraints())
            .map(|k| {
                if k % 37 == 3 {
                    (k % 5) as f64 - 2.5
                } else {
                    0.0
                }
            })
            .collect();
        let mut want = vec![0.0; r.n_free()];
        for (k, wk) in w.iter().enumerate() {
            for (col, v) in rows.row(k) {
                want[col] += wk * v;
            }
        }
        let mut got = vec![0.0; r.n_free()];
        det.accumulate_weighted_gradient(&r, &w, &mut got);
        let scale = want.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        for (a, b) in got.iter().zip(&want) {
            assert!((a - b).abs() <= 1e-12 * scale, "{a} vs {b}");
        }
    }
    #[test]
    fn weighted_outer_equals_the_weighted_row_outer_products() {
        let r = crate::ssm::reparam::tests::perturbed(&ReparamOptions::default(), 0.02, 23);
        let det = DetBernstein::new(&r);
        let (_, rows) = det.values_and_gradient(&r);
        let n = r.n_free();
        let w: Vec<f64> = (0..det.n_constraints())
            .map(|k| {
                // A few constraints on a few spans (16 coefficients per span).
                if (k / 16) % 9 == 2 && k % 3 == 0 {
                    0.5 + (k % 7) as f64
                } else {
                    0.0
                }
            })
            .collect();
        let mut want = vec![0.0; n * n];
        for (k, &wk) in w.iter().enumerate() {
            for (a, va) in rows.row(k) {
                for (b, vb) in rows.row(k) {
                    want[a * n + b] += wk * va * vb;
                }
            }
        }
        let (params, got) = det.weighted_outer(&r, &w).unwrap();
        let k = params.len();
        assert!(k < n && params.windows(2).all(|p| p[0] < p[1]));
        let scale = want.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        assert!(scale > 0.0);
        // Every non-zero entry of the full matrix is in the compressed one, equal.
        for a in 0..n {
            for b in 0..n {
                let at = |i: usize| params.iter().position(|&p| p == i);
                let v = match (at(a), at(b)) {
                    (Some(i), Some(j)) => got[i * k + j],
                    _ => 0.0,
                };
                assert!((v - want[a * n + b]).abs() <= 1e-12 * scale, "{a} {b}: {v}");
            }
        }
        assert!(
            det.weighted_outer(&r, &vec![0.0; det.n_constraints()])
                .is_none()
        );
    }

    use crate::ssm::reparam::ReparamOptions;
    use crate::ssm::reparam::tests::perturbed;

    /// Evaluates a Bernstein patch at local `(t, s)` in `[0, 1]^2`.
    fn eval_patch(c: &[f64], d1: usize, d2: usize, t: f64, s: f64) -> f64 {
        let mut acc = 0.0;
        for i in 0..=d1 {
            for j in 0..=d2 {
                acc += c[i * (d2 + 1) + j] * bernstein(d1, i, t) * bernstein(d2, j, s);
            }
        }
        acc
    }

    #[test]
    fn identity_has_det_one_everywhere() {
        let r = Reparam::identity(&ReparamOptions::default()).unwrap();
        let db = DetBernstein::new(&r);
        assert_eq!(db.det_degree(), (3, 3));
        assert_eq!(db.n_constraints(), 10 * 10 * 16);
        assert!(db.values(&r).iter().all(|&x| (x - 1.0).abs() < 1e-12));
        let c = db.certify(&r, &CertifyOptions::default());
        assert_eq!(c.status, CertificateStatus::Positive);
        assert!((c.lower_bound - 1.0).abs() < 1e-12 && (c.sampled_min - 1.0).abs() < 1e-12);
        assert_eq!(check_jacobian(&r), c);
    }

    #[test]
    fn bernstein_form_reproduces_det_j() {
        for (opts, amp) in [
            (ReparamOptions::default(), 0.03),
            (
                ReparamOptions {
                    control: [7, 6],
                    degree: [3, 2],
                },
                0.05,
            ),
        ] {
            let r = perturbed(&opts, amp, 21);
            let db = DetBernstein::new(&r);
            let v = db.values(&r);
            let (d1, d2) = db.det_degree();
            let ps = (d1 + 1) * (d2 + 1);
            let mut k = 0;
            for su in &db.spans_u {
                for sv in &db.spans_v {
                    let c = &v[k * ps..(k + 1) * ps];
                    k += 1;
                    for &(t, s) in &[(0.0, 0.0), (0.3, 0.8), (1.0, 0.45), (0.77, 1.0)] {
                        // Evaluate inside the span (nudged off a shared knot so the span is
                        // unambiguous; the polynomial is continuous anyway).
                        let u = su.lo + su.h * t;
                        let w = sv.lo + sv.h * s;
                        let want = r.det_jacobian(
                            u.clamp(su.lo, su.lo + su.h * (1.0 - 1e-12)),
                            w.clamp(sv.lo, sv.lo + sv.h * (1.0 - 1e-12)),
                        );
                        let got = eval_patch(c, d1, d2, t, s);
                        assert!(
                            (got - want).abs() < 1e-9,
                            "span ({},{}) {got} vs {want}",
                            su.lo,
                            sv.lo
                        );
                    }
                }
            }
            // Convex hull property: the coefficients bound det J from below.
            let c = db.certify(&r, &CertifyOptions::default());
            assert!(c.bernstein_min <= c.sampled_min + 1e-12);
            assert!(c.lower_bound <= c.sampled_min + 1e-12);
            assert!(c.lower_bound >= c.bernstein_min - 1e-12);
        }
    }

    #[test]
    fn gradient_matches_central_differences() {
        let opts = ReparamOptions {
            control: [8, 7],
            degree: [2, 2],
        };
        let r = perturbed(&opts, 0.04, 17);
        let db = DetBernstein::new(&r);
        let (v0, g) = db.values_and_gradient(&r);
        assert_eq!(g.n_rows(), v0.len());
        assert_eq!(v0, db.values(&r));
        // Reused buffers give the same result.
        let (mut v1, mut g1) = (vec![7.0; 3], g.clone());
        db.values_and_gradient_into(&r, &mut v1, &mut g1);
        assert_eq!((v1, g1), (v0.clone(), g.clone()));
        let x = r.params();
        let h = 1e-6;
        // Dense copy of the sparse gradient.
        let mut dense = vec![vec![0.0; x.len()]; v0.len()];
        for (k, row) in dense.iter_mut().enumerate() {
            let mut last = None;
            for (c, val) in g.row(k) {
                assert!(last.is_none_or(|l| c > l), "columns not increasing");
                last = Some(c);
                row[c] = val;
            }
        }
        for p in 0..x.len() {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[p] += h;
            xm[p] -= h;
            let vp = db.values(&Reparam::from_params(&opts, &xp).unwrap());
            let vm = db.values(&Reparam::from_params(&opts, &xm).unwrap());
            for k in 0..v0.len() {
                let fd = (vp[k] - vm[k]) / (2.0 * h);
                assert!(
                    (fd - dense[k][p]).abs() < 1e-6 * (1.0 + fd.abs()),
                    "constraint {k} param {p}: {} vs fd {fd}",
                    dense[k][p]
                );
            }
        }
    }

    /// Regression: a 21 x 21 sample check with margin 0.05 accepted a reparameterization whose
    /// det J dips to -0.03 between the sample points. The certificate must catch it.
    #[test]
    fn r_fold_between_sample_points_is_detected() {
        // 13 x 13 quadratic: knots at k / 11, off the 0.05 sample grid. Moving b^u_(4,3) by
        // delta gives det J = 1 + delta B_4'(u) B_3(v), whose minimum sits at the knot u = 3/11
        // (B_4' = 11) and the middle of B_3's support v = 2.5/11 (B_3 = 3/4):
        // 1 + delta * 8.25 = -0.03.
        let opts = ReparamOptions {
            control: [13, 13],
            degree: [2, 2],
        };
        let mut r = Reparam::identity(&opts).unwrap();
        let mut x = r.params();
        let delta = -1.03 / 8.25;
        let m = r.free_cell(4, 3).unwrap();
        x[2 * m] += delta;
        r.set_params(&x).unwrap();
        let true_min = r.det_jacobian(3.0 / 11.0, 2.5 / 11.0);
        assert!((true_min + 0.03).abs() < 1e-12, "{true_min}");

        let (grid_min, _) = sampled_min_det(&r, 21);
        assert!(
            grid_min > 0.05,
            "the coarse grid should miss the dip: {grid_min}"
        );

        let db = DetBernstein::new(&r);
        assert!(db.values(&r).iter().any(|&v| v < 0.0));
        let c = db.certify(&r, &CertifyOptions::default());
        match c.status {
            CertificateStatus::Fold { at, det } => {
                assert!(det < 0.0);
                assert!((r.det_jacobian(at[0], at[1]) - det).abs() < 1e-9);
            }
            s => panic!("fold not detected: {s:?}"),
        }
        assert!(c.lower_bound <= -0.03 + 1e-12);
    }

    #[test]
    fn positive_but_uncertified_coefficients_are_resolved_by_subdivision() {
        // The same dip made slightly positive (min det 0.02): some raw Bernstein coefficients
        // are negative, yet subdivision proves positivity.
        let opts = ReparamOptions {
            control: [13, 13],
            degree: [2, 2],
        };
        let mut r = Reparam::identity(&opts).unwrap();
        let mut x = r.params();
        let m = r.free_cell(4, 3).unwrap();
        x[2 * m] += -0.98 / 8.25;
        r.set_params(&x).unwrap();
        let db = DetBernstein::new(&r);
        let c = db.certify(&r, &CertifyOptions::default());
        assert_eq!(c.status, CertificateStatus::Positive, "{c:?}");
        assert!(c.lower_bound > 0.0 && c.lower_bound <= 0.02 + 1e-12);
        assert!(c.bernstein_min < c.lower_bound);
    }

    /// Cost of the constraint values and gradient for the default 12 x 12 layout; run with
    /// `cargo test --lib ssm::jacobian -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn timing_constraints() {
        let opts = ReparamOptions::default();
        let r = perturbed(&opts, 0.02, 3);
        let db = DetBernstein::new(&r);
        let reps = 200;
        // CPU time of this thread: wall time on a shared machine measures the neighbours.
        let cpu = || crate::spline::thread_cpu_seconds().unwrap_or(f64::NAN);
        let c0 = cpu();
        for _ in 0..reps {
            std::hint::black_box(db.values_and_gradient(&r));
        }
        let t1 = (cpu() - c0) / reps as f64 * 1e6;
        let c0 = cpu();
        for _ in 0..reps {
            std::hint::black_box(db.values(&r));
        }
        let t2 = (cpu() - c0) / reps as f64 * 1e6;
        let c0 = cpu();
        let mut c = db.certify(&r, &CertifyOptions::default());
        for _ in 1..20 {
            c = std::hint::black_box(db.certify(&r, &CertifyOptions::default()));
        }
        let t3 = (cpu() - c0) / 20.0 * 1e6;
        println!(
            "12x12 deg 2: {} constraints, cpu: values {t2:.1} us, values+gradient {t1:.1} us, \
             certify (101^2 samples) {t3:.0} us, {c:?}",
            db.n_constraints()
        );
    }

    #[test]
    fn sampled_det_gradient_matches_central_differences() {
        let opts = ReparamOptions::default();
        let r = perturbed(&opts, 0.02, 8);
        let n = 9;
        let (values, rows) = sampled_det_and_gradient(&r, n);
        assert_eq!(values.len(), n * n);
        assert_eq!(rows.n_rows(), n * n);
        let t = crate::spline::knots::linspace(0.0, 1.0, n);
        for (k, v) in values.iter().enumerate() {
            assert!((v - r.det_jacobian(t[k / n], t[k % n])).abs() < 1e-12);
        }
        // det J is quadratic in the parameters, so central differences are exact up to
        // rounding.
        let x = r.params();
        let h = 1e-4;
        let mut dense = vec![0.0; n * n * x.len()];
        for k in 0..n * n {
            for (col, v) in rows.row(k) {
                dense[k * x.len() + col] += v;
            }
        }
        let mut worst = 0.0f64;
        for col in 0..x.len() {
            let mut xp = x.clone();
            xp[col] += h;
            let fp = sampled_det_and_gradient(&Reparam::from_params(&opts, &xp).unwrap(), n).0;
            xp[col] -= 2.0 * h;
            let fm = sampled_det_and_gradient(&Reparam::from_params(&opts, &xp).unwrap(), n).0;
            for k in 0..n * n {
                let fd = (fp[k] - fm[k]) / (2.0 * h);
                worst = worst.max((fd - dense[k * x.len() + col]).abs());
            }
        }
        assert!(worst < 1e-8, "largest gradient error {worst}");
    }

    #[test]
    fn subdivision_preserves_the_polynomial() {
        let c: Vec<f64> = (0..16).map(|k| ((k * 7) % 5) as f64 - 1.5).collect();
        for (qu, qv, piece) in subdivide(&c, 3, 3) {
            for &(t, s) in &[(0.0, 0.0), (0.25, 0.6), (1.0, 1.0)] {
                let a = eval_patch(&piece, 3, 3, t, s);
                let b = eval_patch(&c, 3, 3, 0.5 * (qu as f64 + t), 0.5 * (qv as f64 + s));
                assert!((a - b).abs() < 1e-12);
            }
        }
    }
}
