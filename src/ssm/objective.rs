//! The correspondence objective (SPEC 1.3, eq. 14a): the description length of the SSM built
//! from the landmarks `S_i(D_i(u_l))`, and its analytic gradient with respect to the free
//! coefficients of every non-reference `D_i`.
//!
//! Gradient structure (SPEC 1.3): with `E = c Xc^T W Xc` and `v_k` orthogonal to the ones
//! vector, `d lambda_k / d x_(i,l) = 2 c w_l v_(k,i) y_(k,l)` where `y_(k,l) = sum_j v_(k,j)
//! (x_(j,l) - mean_l)` is mode k at landmark l, so `g_(i,l) = df/dx_(i,l) = sum_k f'(lambda_k)
//! 2 c w_l v_(k,i) y_(k,l)`. With the area weights of eq. 4 the weights depend on the mean
//! shape, which adds `(1/n_S) df/dmean_l` to every shape's `g_(i,l)` (the same vector for all
//! shapes, so still linear in shapes x landmarks). Each coefficient's derivative is then
//! `sum_l (g_(i,l) . dS_i/du_c(D_i(u_l))) B(u_l)` over the `(p+1)(q+1)` support of each
//! landmark: `O(n_S^2 n_P + n_S n_P (p+1)(q+1))`, no `n_P x n_P` matrix anywhere.

use crate::mesh::Point3;
use crate::spline::{BSplineSurface, PolynomialSurface};
use crate::ssm::description_length::{description_length, lambda_cut, mode_length_derivative};
use crate::ssm::landmarks::{LandmarkError, LandmarkGrid};
use crate::ssm::pca::{
    PcaError, Weighting, area_weights, area_weights_backward, area_weights_backward_with_normals,
    area_weights_with_normals_into, pca, sorted_eigen,
};
use crate::ssm::reparam::{Landmarks, Reparam, ReparamError, ReparamOptions};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par};
use rayon::prelude::*;

/// Why the objective could not be set up or evaluated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObjectiveError {
    #[error("the reference shape index {reference} is out of range for {n} shapes")]
    BadReference { reference: usize, n: usize },
    #[error("expected {expected} parameters ((n_S - 1) x free coefficients), got {got}")]
    WrongLength { expected: usize, got: usize },
    #[error("lambda_cut must be positive and finite, got {0}")]
    BadLambdaCut(f64),
    #[error(transparent)]
    Pca(#[from] PcaError),
    #[error(transparent)]
    Reparam(#[from] ReparamError),
    #[error(transparent)]
    Landmarks(#[from] LandmarkError),
}

/// Description length of a landmark set and its gradient in the landmarks.
#[derive(Debug, Clone, PartialEq)]
pub struct DlGradient {
    /// f (dimensionless).
    pub value: f64,
    /// lambda_k (mm^2), descending.
    pub eigenvalues: Vec<f64>,
    /// `g_(i,l) = df / dx_(i,l)` (mm^-1), `n_S x n_P`.
    pub gradient: Vec<Vec<Point3>>,
}

/// The description length of `shapes` (`n_S` landmark sets on the `grid`) and its gradient in
/// every landmark, with `weighting` (area weights from the mean shape, or uniform).
pub fn dl_landmark_gradient(
    shapes: &[Vec<Point3>],
    grid: [usize; 2],
    weighting: Weighting,
    lambda_cut: f64,
) -> Result<DlGradient, PcaError> {
    let n = shapes.len();
    if n < 2 {
        return Err(PcaError::TooFewShapes(n));
    }
    let np = shapes[0].len();
    let mean = crate::ssm::pca::mean_shape(shapes);
    let raw = match weighting {
        Weighting::Area => {
            if grid[0] * grid[1] != np {
                return Err(PcaError::WeightCount {
                    expected: np,
                    got: grid[0] * grid[1],
                });
            }
            Some(area_weights(&mean, grid))
        }
        Weighting::Uniform => None,
    };
    let p = pca(shapes, raw.as_deref())?;
    let value = description_length(&p.eigenvalues, lambda_cut);
    let fp: Vec<f64> = p
        .eigenvalues
        .iter()
        .map(|&l| mode_length_derivative(l, lambda_cut))
        .collect();
    // y_(k,l) = sum_j v_(k,j) (x_(j,l) - mean_l), in parallel over modes (independent).
    let y: Vec<Vec<Point3>> = p
        .gram_vectors
        .par_iter()
        .map(|v| {
            (0..np)
                .map(|l| {
                    let mut acc = [0.0; 3];
                    for (j, s) in shapes.iter().enumerate() {
                        for d in 0..3 {
                            acc[d] += v[j] * (s[l][d] - mean[l][d]);
                        }
                    }
                    acc
                })
                .collect()
        })
        .collect();
    // Through the mean's area weights: df/dw_l = c sum_k f'_k |y_(k,l)|^2.
    let through_mean: Option<Vec<Point3>> = match weighting {
        Weighting::Area => {
            let h: Vec<f64> = (0..np)
                .map(|l| {
                    p.c * y
                        .iter()
                        .zip(&fp)
                        .map(|(yk, f)| f * crate::mesh::vec3::dot(yk[l], yk[l]))
                        .sum::<f64>()
                })
                .collect();
            let mut dm = area_weights_backward(&mean, grid, &h);
            dm.iter_mut()
                .for_each(|g| *g = crate::mesh::vec3::scale(*g, 1.0 / n as f64));
            Some(dm)
        }
        Weighting::Uniform => None,
    };
    let gradient = (0..n)
        .into_par_iter()
        .map(|i| {
            // a_k = 2 c f'_k v_(k,i): shape i's coefficient of each mode.
            let a: Vec<f64> = p
                .gram_vectors
                .iter()
                .zip(&fp)
                .map(|(v, f)| 2.0 * p.c * f * v[i])
                .collect();
            (0..np)
                .map(|l| {
                    let mut g = [0.0; 3];
                    for (yk, ak) in y.iter().zip(&a) {
                        for d in 0..3 {
                            g[d] += ak * yk[l][d];
                        }
                    }
                    let w = p.weights[l];
                    let mut g = g.map(|x| x * w);
                    if let Some(dm) = &through_mean {
                        for d in 0..3 {
                            g[d] += dm[l][d];
                        }
                    }
                    g
                })
                .collect()
        })
        .collect();
    Ok(DlGradient {
        value,
        eigenvalues: p.eigenvalues,
        gradient,
    })
}

/// The objective over a fixed shape set: parameters are the free coefficients of every
/// non-reference `D_i`, concatenated in shape order (the reference's `D` is the identity).
#[derive(Debug, Clone)]
pub struct Objective<'a> {
    surfaces: &'a [BSplineSurface],
    /// The surfaces as per-span polynomials, for the landmarks of every evaluation.
    polynomials: Vec<PolynomialSurface>,
    reference: usize,
    layout: Reparam,
    opts: ReparamOptions,
    grid: LandmarkGrid,
    weighting: Weighting,
    lambda_cut: f64,
    /// From this many shapes on, the Gram matrix and the landmark gradient are blocked matrix
    /// products instead of one fused pass over the landmarks.
    blocked_from: usize,
    scratch: Scratch,
}

/// Shapes from which [`Objective`] switches to blocked products (measured with `bench
/// --workload scale`: the fused pass wins at 6 shapes, the products from about 12).
const BLOCKED_FROM_SHAPES: usize = 12;

/// Row blocks per shape in the parallel landmark pass (five shapes on two threads would
/// otherwise split three to two).
const LANDMARK_ROW_BLOCKS: usize = 4;

/// Buffers reused from one evaluation to the next, so an evaluation allocates (almost)
/// nothing: landmarks as one column per shape (`3 n_P` per shape, shape after shape, so a
/// shape's landmarks are contiguous), tangents, the mean with its area elements and triangle
/// normals, the weights, the Gram matrix, the gradient operator `M` and the landmark gradient.
#[derive(Debug, Default)]
struct Workspace {
    reparams: Vec<Reparam>,
    /// The reference's landmarks and tangents are in place (they never change).
    reference_ready: bool,
    /// `x[3 (i n_P + l) + d]`: coordinate d of landmark l of shape i.
    x: Vec<f64>,
    su: Vec<Point3>,
    sv: Vec<Point3>,
    mean: Vec<Point3>,
    area: Vec<f64>,
    /// Unit normal of every triangle of the mean's landmark grid (for the backward pass).
    normals: Vec<Point3>,
    w: Vec<f64>,
    /// Upper triangle of `Xc^T W Xc`, `n_S x n_S` row-major.
    gram: Vec<f64>,
    /// The Gram eigenvectors `v_k` (`n_S - 1` of them, each `n_S` long).
    v: Vec<Vec<f64>>,
    /// `M = 2 c V F' V^T` (`n_S x n_S`, row-major), so that `g_l = w_l M xc_l`.
    m: Vec<f64>,
    /// `df/dx` in the layout of `x`.
    g: Vec<f64>,
    /// `df/dw_l` (`n_P`).
    h: Vec<f64>,
    /// df/dmean through the area weights (`n_P`).
    dmean: Vec<Point3>,
    /// One landmark's centred coordinates in every shape: all x, then all y, then all z.
    xt: Vec<f64>,
    /// With many shapes: the centred landmarks and the weighted ones, in the layout of `x`.
    xc: Vec<f64>,
    wxc: Vec<f64>,
}

/// A lock around the workspace; cloning an objective gives the clone its own empty one.
#[derive(Debug, Default)]
struct Scratch(std::sync::Mutex<Workspace>);

impl Clone for Scratch {
    fn clone(&self) -> Self {
        Scratch::default()
    }
}

/// One evaluation: value, spectrum and the landmarks it was computed from.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    pub value: f64,
    pub eigenvalues: Vec<f64>,
}

impl<'a> Objective<'a> {
    /// Sets up the objective; `lambda_cut` `None` fixes it from the identity landmarks (SPEC
    /// 1.3: l_min is not differentiable, so it is fixed once per run and recorded).
    pub fn new(
        surfaces: &'a [BSplineSurface],
        reference: usize,
        opts: &ReparamOptions,
        grid: [usize; 2],
        weighting: Weighting,
        lambda_cut_value: Option<f64>,
    ) -> Result<Self, ObjectiveError> {
        let n = surfaces.len();
        if n < 2 {
            return Err(PcaError::TooFewShapes(n).into());
        }
        if reference >= n {
            return Err(ObjectiveError::BadReference { reference, n });
        }
        let layout = Reparam::identity(opts)?;
        let grid = LandmarkGrid::new(&layout, grid)?;
        let mut me = Self {
            surfaces,
            polynomials: surfaces.iter().map(PolynomialSurface::new).collect(),
            reference,
            layout,
            opts: opts.clone(),
            grid,
            weighting,
            lambda_cut: 1.0,
            blocked_from: BLOCKED_FROM_SHAPES,
            scratch: Scratch::default(),
        };
        let cut = match lambda_cut_value {
            Some(c) => c,
            None => {
                let x0 = me.initial_params();
                let lm = me.landmarks(&x0)?;
                let xs: Vec<Vec<Point3>> = lm.into_iter().map(|l| l.x).collect();
                lambda_cut(&xs, me.grid.size)
            }
        };
        if !(cut.is_finite() && cut > 0.0) {
            return Err(ObjectiveError::BadLambdaCut(cut));
        }
        me.lambda_cut = cut;
        Ok(me)
    }

    pub fn lambda_cut(&self) -> f64 {
        self.lambda_cut
    }

    /// The same objective with the blocked products from `shapes` shapes on (tests compare
    /// the two evaluation paths).
    #[cfg(test)]
    fn with_blocked_from(mut self, shapes: usize) -> Self {
        self.blocked_from = shapes;
        self
    }

    pub fn n_shapes(&self) -> usize {
        self.surfaces.len()
    }

    pub fn reference(&self) -> usize {
        self.reference
    }

    pub fn grid(&self) -> &LandmarkGrid {
        &self.grid
    }

    pub fn weighting(&self) -> Weighting {
        self.weighting
    }

    pub fn reparam_options(&self) -> &ReparamOptions {
        &self.opts
    }

    /// Free parameters per shape.
    pub fn n_free(&self) -> usize {
        self.layout.n_free()
    }

    /// Total parameters, `(n_S - 1) n_free`.
    pub fn n_params(&self) -> usize {
        (self.n_shapes() - 1) * self.n_free()
    }

    /// The identity correspondence.
    pub fn initial_params(&self) -> Vec<f64> {
        let id = self.layout.params();
        (0..self.n_shapes() - 1).flat_map(|_| id.clone()).collect()
    }

    /// The parameter block of shape `i` (`None` for the reference).
    pub fn block(&self, i: usize) -> Option<std::ops::Range<usize>> {
        use std::cmp::Ordering::*;
        let nf = self.n_free();
        match i.cmp(&self.reference) {
            Less => Some(i * nf..(i + 1) * nf),
            Equal => None,
            Greater => Some((i - 1) * nf..i * nf),
        }
    }

    /// The non-reference shapes in order: the ones with a parameter block.
    pub fn free_shapes(&self) -> Vec<usize> {
        (0..self.n_shapes())
            .filter(|&i| i != self.reference)
            .collect()
    }

    /// Every shape's `D_i` (the reference's is the identity).
    pub fn reparams(&self, x: &[f64]) -> Result<Vec<Reparam>, ObjectiveError> {
        if x.len() != self.n_params() {
            return Err(ObjectiveError::WrongLength {
                expected: self.n_params(),
                got: x.len(),
            });
        }
        (0..self.n_shapes())
            .map(|i| {
                let mut r = self.layout.clone();
                if let Some(b) = self.block(i) {
                    r.set_params(&x[b])?;
                }
                Ok(r)
            })
            .collect()
    }

    /// Every shape's landmarks and tangents at `x`.
    pub fn landmarks(&self, x: &[f64]) -> Result<Vec<Landmarks>, ObjectiveError> {
        let r = self.reparams(x)?;
        Ok(self.grid.landmarks_all(self.surfaces, &r)?)
    }

    /// f(x).
    pub fn value(&self, x: &[f64]) -> Result<Evaluation, ObjectiveError> {
        let mut ws = self.workspace();
        self.spectrum(&mut ws, x)
    }

    fn workspace(&self) -> std::sync::MutexGuard<'_, Workspace> {
        // A panic elsewhere cannot leave the buffers inconsistent: each evaluation overwrites
        // everything it reads.
        self.scratch.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Landmarks, mean, weights, Gram matrix and its spectrum at `x`, into `ws`; the Gram
    /// eigenvectors are left in `ws.v`.
    fn spectrum(&self, ws: &mut Workspace, x: &[f64]) -> Result<Evaluation, ObjectiveError> {
        let n = self.n_shapes();
        let np = self.grid.n_points();
        if x.len() != self.n_params() {
            return Err(ObjectiveError::WrongLength {
                expected: self.n_params(),
                got: x.len(),
            });
        }
        if ws.reparams.len() != n || ws.x.len() != 3 * np * n {
            ws.reparams = vec![self.layout.clone(); n];
            ws.x = vec![0.0; 3 * np * n];
            ws.g = vec![0.0; 3 * np * n];
            ws.su = vec![[0.0; 3]; n * np];
            ws.sv = vec![[0.0; 3]; n * np];
            ws.gram = vec![0.0; n * n];
            ws.m = vec![0.0; n * n];
            ws.xt = vec![0.0; 3 * n];
            ws.reference_ready = false;
        }
        for i in 0..n {
            if let Some(b) = self.block(i) {
                ws.reparams[i].set_params(&x[b])?;
            }
        }
        // Landmarks and tangents, in parallel over shapes; each shape writes its own slices.
        let basis = self.grid.grid_basis();
        let Workspace {
            reparams,
            x: xm,
            su,
            sv,
            reference_ready,
            ..
        } = &mut *ws;
        // The reference's D is the identity for good: its landmarks are computed once.
        let skip_reference = *reference_ready;
        let reference = self.reference;
        // Each shape's rows in blocks, so that two threads share five shapes evenly; every
        // point is computed the same way whatever the split.
        let [nu, nv] = self.grid.size;
        let block = nu.div_ceil(LANDMARK_ROW_BLOCKS).max(1);
        xm.par_chunks_mut(3 * np)
            .zip(su.par_chunks_mut(np))
            .zip(sv.par_chunks_mut(np))
            .zip(self.polynomials.par_iter().zip(reparams.par_iter()))
            .enumerate()
            .filter(|(i, _)| !(skip_reference && *i == reference))
            .for_each(|(_, (((xc, su), sv), (s, r)))| {
                xc.par_chunks_mut(3 * nv * block)
                    .zip(su.par_chunks_mut(nv * block))
                    .zip(sv.par_chunks_mut(nv * block))
                    .enumerate()
                    .for_each(|(b, ((xc, su), sv))| {
                        let rows = b * block..((b + 1) * block).min(nu);
                        basis.landmark_rows_into_polynomial(s, r, rows, xc, su, sv);
                    });
            });
        *reference_ready = true;
        // Mean (shape order fixed) and weights.
        let inv_n = 1.0 / n as f64;
        {
            let Workspace { x: xm, mean, .. } = &mut *ws;
            mean.clear();
            mean.extend((0..np).map(|l| {
                let mut m = [0.0; 3];
                for i in 0..n {
                    let p = &xm[3 * (i * np + l)..3 * (i * np + l) + 3];
                    m[0] += p[0];
                    m[1] += p[1];
                    m[2] += p[2];
                }
                m.map(|v| v * inv_n)
            }));
        }
        ws.w.clear();
        match self.weighting {
            Weighting::Area => {
                let Workspace {
                    mean,
                    area,
                    normals,
                    ..
                } = &mut *ws;
                area_weights_with_normals_into(mean, self.grid.size, area, normals);
                let sum: f64 = area.iter().sum();
                if !(sum.is_finite() && sum > 0.0) {
                    return Err(PcaError::BadWeights.into());
                }
                let k = np as f64 / sum;
                ws.w.extend(ws.area.iter().map(|a| a * k));
            }
            Weighting::Uniform => ws.w.resize(np, 1.0),
        }
        // E = c Xc^T W Xc: in one pass over the landmarks for a few shapes; for many, the
        // n_S^2 n_P products dominate and go to faer's blocked SIMD product.
        {
            let Workspace {
                x: xm,
                mean,
                w,
                xt,
                xc,
                wxc,
                gram,
                ..
            } = &mut *ws;
            if n >= self.blocked_from {
                centre_and_weigh(xm, mean, w, n, xc, wxc);
                blocked_gram(xc, wxc, 3 * np, n, gram);
            } else {
                weighted_gram(xm, mean, w, xt, gram);
            }
        }
        let c = 1.0 / ((n - 1) as f64 * np as f64);
        let gram = &ws.gram;
        let (eigenvalues, vectors) = sorted_eigen(n, |i, j| c * gram[i.min(j) * n + i.max(j)]);
        ws.v = vectors;
        Ok(Evaluation {
            value: description_length(&eigenvalues, self.lambda_cut),
            eigenvalues,
        })
    }

    /// f(x) and df/dx into `grad` (`n_params` long, overwritten). Parallel over shapes where
    /// shapes are independent; every cross-shape sum runs in a fixed order on one thread, so
    /// the result is bitwise the same for any thread count.
    pub fn value_and_gradient(
        &self,
        x: &[f64],
        grad: &mut [f64],
    ) -> Result<Evaluation, ObjectiveError> {
        if grad.len() != self.n_params() {
            return Err(ObjectiveError::WrongLength {
                expected: self.n_params(),
                got: grad.len(),
            });
        }
        let mut guard = self.workspace();
        let ws = &mut *guard;
        let e = self.spectrum(ws, x)?;
        let n = self.n_shapes();
        let np = self.grid.n_points();
        let c = 1.0 / ((n - 1) as f64 * np as f64);
        // g_(i,l) = w_l sum_k 2 c f'_k v_(k,i) y_(k,l) with y_(k,l) = sum_j v_(k,j) xc_(j,l),
        // that is g_l = w_l M xc_l with M = 2 c V F' V^T (n_S x n_S), and df/dw_l = c sum_k
        // f'_k |y_(k,l)|^2 = xc_l^T M xc_l / 2: one pass over the landmarks, no modes stored.
        if n >= self.blocked_from {
            // M = (V F') V^T as one faer product (n_S^3: a second at 1,000 shapes in loops),
            // stored column-major: m[j n + i] = sum_k f_k v_(k,i) v_(k,j), as the loop below.
            let k = ws.v.len();
            let f: Vec<f64> = e
                .eigenvalues
                .iter()
                .map(|&l| 2.0 * c * mode_length_derivative(l, self.lambda_cut))
                .collect();
            let vs = Mat::<f64>::from_fn(n, k, |i, kk| f[kk] * ws.v[kk][i]);
            let vm = Mat::<f64>::from_fn(n, k, |j, kk| ws.v[kk][j]);
            matmul(
                MatMut::from_column_major_slice_mut(&mut ws.m, n, n),
                Accum::Replace,
                vm.as_ref(),
                vs.transpose(),
                1.0,
                Par::Seq,
            );
        } else {
            ws.m.iter_mut().for_each(|m| *m = 0.0);
            for (v, &l) in ws.v.iter().zip(&e.eigenvalues) {
                let f = 2.0 * c * mode_length_derivative(l, self.lambda_cut);
                for (i, &vi) in v.iter().enumerate() {
                    let a = f * vi;
                    for (m, &vj) in ws.m[i * n..(i + 1) * n].iter_mut().zip(v) {
                        *m += a * vj;
                    }
                }
            }
        }
        {
            let Workspace {
                x: xm,
                mean,
                w,
                xt,
                xc,
                m,
                g,
                h,
                ..
            } = &mut *ws;
            if n >= self.blocked_from {
                // G = Xc M (M is symmetric up to rounding; read as stored), then h and w.
                blocked_gradient(xc, m, 3 * np, n, g);
                h.clear();
                h.resize(np, 0.0);
                for (gc, xcc) in g.chunks_exact_mut(3 * np).zip(xc.chunks_exact(3 * np)) {
                    for (l, (gl, xl)) in gc.chunks_exact_mut(3).zip(xcc.chunks_exact(3)).enumerate()
                    {
                        h[l] += 0.5 * (xl[0] * gl[0] + xl[1] * gl[1] + xl[2] * gl[2]);
                        let wl = w[l];
                        gl.iter_mut().for_each(|v| *v *= wl);
                    }
                }
            } else {
                landmark_gradient_pass(xm, mean, w, m, xt, g, h);
            }
        }
        // Through the mean's area weights: back to the mean, shared by every shape with
        // weight 1/n.
        if self.weighting == Weighting::Area {
            let Workspace {
                mean,
                area,
                normals,
                h,
                dmean,
                g,
                ..
            } = &mut *ws;
            area_weights_backward_with_normals(mean, self.grid.size, area, normals, h, dmean);
            let inv_n = 1.0 / n as f64;
            for (i, col) in g.chunks_exact_mut(3 * np).enumerate() {
                if i == self.reference {
                    continue;
                }
                for (gl, dm) in col.chunks_exact_mut(3).zip(dmean.iter()) {
                    for d in 0..3 {
                        gl[d] += inv_n * dm[d];
                    }
                }
            }
        }
        // Chain rule to each non-reference shape's parameters.
        let nf = self.n_free();
        let shapes = self.free_shapes();
        let basis = self.grid.grid_basis();
        let wsr = &*ws;
        grad.par_chunks_mut(nf)
            .zip(shapes.par_iter())
            .for_each(|(gb, &i)| {
                gb.iter_mut().for_each(|v| *v = 0.0);
                basis.landmark_gradient_flat(
                    &wsr.su[i * np..(i + 1) * np],
                    &wsr.sv[i * np..(i + 1) * np],
                    &wsr.g[3 * i * np..3 * (i + 1) * np],
                    gb,
                );
            });
        Ok(e)
    }
}

/// Landmark `l`'s centred coordinates in every shape into `xt` (all x, then all y, then all
/// z; `3 n` long), from `x` in the workspace layout.
#[inline(always)]
fn centred(x: &[f64], mean: &[Point3], l: usize, xt: &mut [f64]) {
    let n = xt.len() / 3;
    let np = mean.len();
    let m = mean[l];
    let (x0, rest) = xt.split_at_mut(n);
    let (x1, x2) = rest.split_at_mut(n);
    for i in 0..n {
        let p = &x[3 * (i * np + l)..3 * (i * np + l) + 3];
        x0[i] = p[0] - m[0];
        x1[i] = p[1] - m[1];
        x2[i] = p[2] - m[2];
    }
}

/// `xc = x - mean` and `wxc = w xc` in the layout of `x` (resized).
/// Row blocks of the blocked products: a fixed split (not one per thread), so every sum is
/// rounded the same way whatever the thread count.
const PRODUCT_ROW_BLOCKS: usize = 8;

fn product_row_blocks(rows: usize) -> Vec<std::ops::Range<usize>> {
    let b = rows.div_ceil(PRODUCT_ROW_BLOCKS).max(1);
    (0..rows).step_by(b).map(|s| s..(s + b).min(rows)).collect()
}

/// `gram = A^T B` (`n x n`, column-major) for the column-major `rows x n` matrices `a` and `b`:
/// one sequential faer product per row block on the pool, the partial sums added in block
/// order.
pub(crate) fn blocked_gram(a: &[f64], b: &[f64], rows: usize, n: usize, gram: &mut [f64]) {
    let a = MatRef::from_column_major_slice(a, rows, n);
    let b = MatRef::from_column_major_slice(b, rows, n);
    let parts: Vec<Mat<f64>> = product_row_blocks(rows)
        .into_par_iter()
        .map(|r| {
            let mut out = Mat::zeros(n, n);
            let (ab, bb) = (a.subrows(r.start, r.len()), b.subrows(r.start, r.len()));
            matmul(
                out.as_mut(),
                Accum::Replace,
                ab.transpose(),
                bb,
                1.0,
                Par::Seq,
            );
            out
        })
        .collect();
    for j in 0..n {
        for i in 0..n {
            gram[j * n + i] = parts.iter().fold(0.0, |acc, p| acc + p[(i, j)]);
        }
    }
}

/// `g = A M` (`rows x n`, column-major) for the column-major `rows x n` matrix `a` and the
/// `n x n` matrix `m`: each row block is its own sequential faer product on the pool (a fixed
/// split, so the result does not depend on the thread count).
fn blocked_gradient(a: &[f64], m: &[f64], rows: usize, n: usize, g: &mut [f64]) {
    let a = MatRef::from_column_major_slice(a, rows, n);
    let m = MatRef::from_column_major_slice(m, n, n);
    let mut rest = MatMut::from_column_major_slice_mut(g, rows, n);
    let mut views = Vec::new();
    for r in product_row_blocks(rows) {
        let (top, bottom) = rest.split_at_row_mut(r.len());
        views.push((r, top));
        rest = bottom;
    }
    views.into_par_iter().for_each(|(r, out)| {
        matmul(
            out,
            Accum::Replace,
            a.subrows(r.start, r.len()),
            m,
            1.0,
            Par::Seq,
        );
    });
}

fn centre_and_weigh(
    x: &[f64],
    mean: &[Point3],
    w: &[f64],
    n: usize,
    xc: &mut Vec<f64>,
    wxc: &mut Vec<f64>,
) {
    let np = mean.len();
    xc.resize(3 * np * n, 0.0);
    wxc.resize(3 * np * n, 0.0);
    for ((src, c), wc) in x
        .chunks_exact(3 * np)
        .zip(xc.chunks_exact_mut(3 * np))
        .zip(wxc.chunks_exact_mut(3 * np))
    {
        for l in 0..np {
            for d in 0..3 {
                let v = src[3 * l + d] - mean[l][d];
                c[3 * l + d] = v;
                wc[3 * l + d] = w[l] * v;
            }
        }
    }
}

/// The upper triangle of `sum_l w_l xc_l xc_l^T` (`n x n` row-major, `xc_l` the shapes'
/// centred coordinates at landmark l, dotted over x, y, z) into `gram`: one pass over the
/// landmarks in order, so the sum's rounding does not depend on the thread count.
fn weighted_gram(x: &[f64], mean: &[Point3], w: &[f64], xt: &mut [f64], gram: &mut [f64]) {
    let n = xt.len() / 3;
    gram.iter_mut().for_each(|g| *g = 0.0);
    for (l, &wl) in w.iter().enumerate() {
        centred(x, mean, l, xt);
        let (x0, rest) = xt.split_at(n);
        let (x1, x2) = rest.split_at(n);
        for i in 0..n {
            let a = [wl * x0[i], wl * x1[i], wl * x2[i]];
            let row = &mut gram[i * n + i..(i + 1) * n];
            for (((r, b0), b1), b2) in row.iter_mut().zip(&x0[i..]).zip(&x1[i..]).zip(&x2[i..]) {
                *r += a[0] * b0 + a[1] * b1 + a[2] * b2;
            }
        }
    }
}

/// `g_l = w_l M xc_l` for every shape and landmark (into `g`, the layout of `x`) and
/// `h_l = xc_l^T M xc_l / 2 = df/dw_l` (into `h`, resized to `n_P`).
fn landmark_gradient_pass(
    x: &[f64],
    mean: &[Point3],
    w: &[f64],
    m: &[f64],
    xt: &mut [f64],
    g: &mut [f64],
    h: &mut Vec<f64>,
) {
    let n = xt.len() / 3;
    let np = mean.len();
    h.clear();
    h.resize(np, 0.0);
    for (l, (&wl, hl)) in w.iter().zip(h.iter_mut()).enumerate() {
        centred(x, mean, l, xt);
        let (x0, rest) = xt.split_at(n);
        let (x1, x2) = rest.split_at(n);
        let mut quad = 0.0;
        for i in 0..n {
            let row = &m[i * n..(i + 1) * n];
            let mut q = [0.0; 3];
            for (((mij, a), b), c) in row.iter().zip(x0).zip(x1).zip(x2) {
                q[0] += mij * a;
                q[1] += mij * b;
                q[2] += mij * c;
            }
            quad += x0[i] * q[0] + x1[i] * q[1] + x2[i] * q[2];
            let gl = &mut g[3 * (i * np + l)..3 * (i * np + l) + 3];
            gl[0] = wl * q[0];
            gl[1] = wl * q[1];
            gl[2] = wl * q[2];
        }
        *hl = 0.5 * quad;
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::spline::BSplineSurface;

    /// A tube of varying radius with a bulge, as a degree-2 `n x n` B-spline surface (u around,
    /// v along; the control net is closed up to the seam so u = 0 and u = 1 coincide).
    pub(crate) fn tube(
        n: usize,
        radius: f64,
        bulge: f64,
        bulge_at: f64,
        tilt: f64,
    ) -> BSplineSurface {
        let mut control = Vec::with_capacity(n * n);
        for i in 0..n {
            let th = std::f64::consts::TAU * i as f64 / (n - 1) as f64;
            for j in 0..n {
                let t = j as f64 / (n - 1) as f64;
                let r = radius
                    * (1.0
                        + bulge
                            * (-((t - bulge_at) / 0.15).powi(2)).exp()
                            * (1.0 + 0.3 * th.cos()));
                control.push([r * th.cos() + tilt * t * t * 20.0, r * th.sin(), 100.0 * t]);
            }
        }
        BSplineSurface::clamped([2, 2], [n, n], control).unwrap()
    }

    pub(crate) fn tube_set() -> Vec<BSplineSurface> {
        vec![
            tube(12, 12.0, 0.2, 0.4, 0.0),
            tube(12, 11.0, 0.5, 0.6, 0.3),
            tube(12, 13.0, 0.1, 0.5, -0.2),
            tube(12, 12.5, 0.35, 0.3, 0.1),
        ]
    }

    fn lcg(seed: u64) -> impl FnMut() -> f64 {
        let mut s = seed;
        move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        }
    }

    fn check_landmark_gradient(weighting: Weighting) {
        let mut r = lcg(5);
        let grid = [5, 6];
        let shapes: Vec<Vec<Point3>> = (0..5)
            .map(|_| {
                (0..30)
                    .map(|l| {
                        let (i, j) = ((l / 6) as f64, (l % 6) as f64);
                        [i + 0.2 * r(), j + 0.2 * r(), 0.3 * r()]
                    })
                    .collect()
            })
            .collect();
        // A cut among the eigenvalues so both branches of f' are exercised.
        let ev = dl_landmark_gradient(&shapes, grid, weighting, 1.0)
            .unwrap()
            .eigenvalues;
        let cut = 0.5 * (ev[1] + ev[2]);
        let dl = dl_landmark_gradient(&shapes, grid, weighting, cut).unwrap();
        let h = 1e-6;
        let mut worst = 0.0f64;
        let scale = dl
            .gradient
            .iter()
            .flatten()
            .flat_map(|g| g.iter())
            .fold(0.0f64, |a, x| a.max(x.abs()));
        for i in 0..5 {
            for l in 0..30 {
                for d in 0..3 {
                    let mut sp = shapes.clone();
                    sp[i][l][d] += h;
                    let fp = dl_landmark_gradient(&sp, grid, weighting, cut)
                        .unwrap()
                        .value;
                    sp[i][l][d] -= 2.0 * h;
                    let fm = dl_landmark_gradient(&sp, grid, weighting, cut)
                        .unwrap()
                        .value;
                    let fd = (fp - fm) / (2.0 * h);
                    worst = worst.max((fd - dl.gradient[i][l][d]).abs() / scale);
                }
            }
        }
        assert!(worst < 1e-6, "{weighting:?}: relative error {worst}");
    }

    #[test]
    fn landmark_gradient_matches_central_differences_uniform() {
        check_landmark_gradient(Weighting::Uniform);
    }

    #[test]
    fn landmark_gradient_matches_central_differences_area() {
        check_landmark_gradient(Weighting::Area);
    }

    #[test]
    fn parameter_gradient_matches_central_differences() {
        let surfaces = tube_set();
        let opts = ReparamOptions {
            control: [7, 7],
            degree: [2, 2],
        };
        for weighting in [Weighting::Area, Weighting::Uniform] {
            let obj = Objective::new(&surfaces, 1, &opts, [13, 13], weighting, None).unwrap();
            assert!(obj.lambda_cut() > 0.0);
            let mut r = lcg(11);
            let x: Vec<f64> = obj
                .initial_params()
                .iter()
                .map(|v| v + 0.01 * r())
                .collect();
            let mut g = vec![0.0; obj.n_params()];
            let e = obj.value_and_gradient(&x, &mut g).unwrap();
            assert!((e.value - obj.value(&x).unwrap().value).abs() < 1e-12);
            let h = 1e-6;
            let gmax = g.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            let mut worst = 0.0f64;
            for k in 0..x.len() {
                let mut xp = x.clone();
                xp[k] += h;
                let fp = obj.value(&xp).unwrap().value;
                xp[k] -= 2.0 * h;
                let fm = obj.value(&xp).unwrap().value;
                let fd = (fp - fm) / (2.0 * h);
                worst = worst.max((fd - g[k]).abs() / gmax);
            }
            assert!(
                worst < 1e-5,
                "{weighting:?}: relative gradient error {worst}"
            );
        }
    }

    #[test]
    fn fused_and_blocked_paths_agree() {
        let surfaces = tube_set();
        let opts = ReparamOptions {
            control: [7, 7],
            degree: [2, 2],
        };
        for weighting in [Weighting::Area, Weighting::Uniform] {
            let fused = Objective::new(&surfaces, 2, &opts, [13, 11], weighting, None)
                .unwrap()
                .with_blocked_from(usize::MAX);
            let blocked = fused.clone().with_blocked_from(2);
            let mut r = lcg(3);
            let x: Vec<f64> = fused
                .initial_params()
                .iter()
                .map(|v| v + 0.01 * r())
                .collect();
            let (mut g1, mut g2) = (vec![0.0; x.len()], vec![0.0; x.len()]);
            let e1 = fused.value_and_gradient(&x, &mut g1).unwrap();
            let e2 = blocked.value_and_gradient(&x, &mut g2).unwrap();
            assert!((e1.value - e2.value).abs() < 1e-12 * e1.value.abs());
            let gmax = g1.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            for (a, b) in g1.iter().zip(&g2) {
                assert!((a - b).abs() < 1e-10 * gmax, "{weighting:?}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn blocked_path_is_bitwise_the_same_on_one_and_two_threads() {
        let surfaces = tube_set();
        let opts = ReparamOptions {
            control: [7, 7],
            degree: [2, 2],
        };
        let obj = Objective::new(&surfaces, 2, &opts, [13, 11], Weighting::Area, None)
            .unwrap()
            .with_blocked_from(2);
        let mut r = lcg(5);
        let x: Vec<f64> = obj
            .initial_params()
            .iter()
            .map(|v| v + 0.01 * r())
            .collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let mut g = vec![0.0; x.len()];
                let e = obj.value_and_gradient(&x, &mut g).unwrap();
                (
                    e.value.to_bits(),
                    g.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                )
            })
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn bad_inputs_are_errors() {
        let surfaces = tube_set();
        let opts = ReparamOptions::default();
        assert!(matches!(
            Objective::new(&surfaces, 9, &opts, [11, 11], Weighting::Area, None),
            Err(ObjectiveError::BadReference { .. })
        ));
        assert!(matches!(
            Objective::new(&surfaces[..1], 0, &opts, [11, 11], Weighting::Area, None),
            Err(ObjectiveError::Pca(PcaError::TooFewShapes(1)))
        ));
        let obj = Objective::new(&surfaces, 0, &opts, [11, 11], Weighting::Area, None).unwrap();
        assert!(matches!(
            obj.value(&[0.5]),
            Err(ObjectiveError::WrongLength { .. })
        ));
    }
}
