//! PCA of a shape set through its n_S x n_S Gram matrix (eqs. 5-9), so the cost grows with
//! landmarks x shapes, never landmarks squared; optionally with per-landmark weights, the
//! discretized continuous covariance of eq. 4 (area elements of the mean shape).

use crate::mesh::Point3;
use nalgebra::DMatrix;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PcaError {
    #[error("a shape model needs at least 2 shapes, got {0}")]
    TooFewShapes(usize),
    #[error(
        "shape {shape} has {got} landmarks, shape 0 has {expected}; every shape needs the same landmark grid"
    )]
    LandmarkCount {
        shape: usize,
        expected: usize,
        got: usize,
    },
    #[error("{got} landmark weights for {expected} landmarks")]
    WeightCount { expected: usize, got: usize },
    #[error("a landmark weight is negative, NaN, or they sum to zero")]
    BadWeights,
}

/// A shape model's PCA (SPEC 1.3): mean, eigenvalues (mm^2, descending, n_S - 1 of them), the
/// Gram eigenvectors `v_k` (one entry per shape) and the modes in landmark space.
#[derive(Debug, Clone, PartialEq)]
pub struct Pca {
    /// n_P points (mm).
    pub mean: Vec<Point3>,
    /// lambda_k, k = 1..n_S-1, descending (mm^2).
    pub eigenvalues: Vec<f64>,
    /// v_k for each kept mode: n_S entries each, unit length, orthogonal to the all-ones vector.
    pub gram_vectors: Vec<Vec<f64>>,
    /// phi_k: n_P vectors each, normalized so the weighted mean square over landmarks is 1; a shape
    /// `mean + b sqrt(lambda_k) phi_k` moves the landmarks by `b sqrt(lambda_k)` in (weighted) RMS.
    pub modes: Vec<Vec<Point3>>,
    /// Per-landmark weights used, normalized to mean 1 (all 1 for the uniform covariance of eq. 5).
    pub weights: Vec<f64>,
    /// The factor c of E = c Xc^T W Xc: 1 / ((n_S - 1) sum(w)).
    pub c: f64,
}

impl Pca {
    pub fn n_shapes(&self) -> usize {
        self.gram_vectors.first().map_or(0, |v| v.len())
    }

    /// Each training shape's coefficients in standard deviations: beta_(i,k) = sqrt(n_S - 1) v_(k,i).
    pub fn scores(&self) -> Vec<Vec<f64>> {
        let n = self.n_shapes();
        let s = ((n.max(2) - 1) as f64).sqrt();
        (0..n)
            .map(|i| self.gram_vectors.iter().map(|v| s * v[i]).collect())
            .collect()
    }

    /// Share of the total variance explained by each mode, cumulative (compactness).
    pub fn cumulative_variance(&self) -> Vec<f64> {
        let total: f64 = self.eigenvalues.iter().sum();
        let mut acc = 0.0;
        self.eigenvalues
            .iter()
            .map(|l| {
                acc += l;
                if total > 0.0 { acc / total } else { 1.0 }
            })
            .collect()
    }

    /// mean + sum_k beta_k sqrt(lambda_k) phi_k; missing coefficients are zero.
    pub fn synthesize(&self, beta: &[f64]) -> Vec<Point3> {
        let mut out = self.mean.clone();
        for (k, &b) in beta.iter().enumerate().take(self.modes.len()) {
            let s = b * self.eigenvalues[k].max(0.0).sqrt();
            if s == 0.0 {
                continue;
            }
            for (o, m) in out.iter_mut().zip(&self.modes[k]) {
                for d in 0..3 {
                    o[d] += s * m[d];
                }
            }
        }
        out
    }
}

/// PCA of `shapes` (each n_P landmarks, corresponding by index), with `weights` per landmark
/// (eq. 4 discretized) or uniform (eq. 5).
pub fn pca(shapes: &[Vec<Point3>], weights: Option<&[f64]>) -> Result<Pca, PcaError> {
    let n = shapes.len();
    if n < 2 {
        return Err(PcaError::TooFewShapes(n));
    }
    let np = shapes[0].len();
    for (i, s) in shapes.iter().enumerate() {
        if s.len() != np {
            return Err(PcaError::LandmarkCount {
                shape: i,
                expected: np,
                got: s.len(),
            });
        }
    }
    let w = normalized_weights(weights, np)?;
    let mean = mean_shape(shapes);
    let gram = gram_matrix(shapes, &mean, &w);
    let c = 1.0 / ((n - 1) as f64 * np as f64);
    let (eigenvalues, gram_vectors) = sorted_eigen(n, |i, j| c * gram[(i, j)]);
    let modes = gram_vectors
        .iter()
        .zip(&eigenvalues)
        .map(|(v, &l)| {
            let denom = ((n - 1) as f64 * l.max(0.0)).sqrt();
            (0..np)
                .map(|p| {
                    let mut m = [0.0; 3];
                    for i in 0..n {
                        for d in 0..3 {
                            m[d] += (shapes[i][p][d] - mean[p][d]) * v[i];
                        }
                    }
                    if denom > 0.0 {
                        m.map(|x| x / denom)
                    } else {
                        [0.0; 3]
                    }
                })
                .collect()
        })
        .collect();
    Ok(Pca {
        mean,
        eigenvalues,
        gram_vectors,
        modes,
        weights: w,
        c,
    })
}

/// How landmarks are weighted in the covariance.
///
/// `Area` (the default) is the discretized continuous covariance of eq. 4: each landmark counts
/// with the mean shape's surface area it stands for. The uniform sum of eq. 5 lets an optimizer
/// lower the description length by crowding landmarks into regions of little variation (every
/// landmark there counts fully although it covers almost no surface); with area weights a
/// crowded region's landmarks share that region's small area, so crowding buys nothing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Weighting {
    #[default]
    Area,
    Uniform,
}

/// Grid triangles of a landmark grid `[nu, nv]` (u slowest): each quad
/// `(i, j), (i+1, j), (i+1, j+1), (i, j+1)` split along its diagonal.
pub fn grid_triangles(grid: [usize; 2]) -> impl Iterator<Item = [usize; 3]> {
    let [nu, nv] = grid;
    (0..nu.saturating_sub(1)).flat_map(move |i| {
        (0..nv.saturating_sub(1)).flat_map(move |j| {
            let (a, b, c, d) = (
                i * nv + j,
                (i + 1) * nv + j,
                (i + 1) * nv + j + 1,
                i * nv + j + 1,
            );
            [[a, b, c], [a, c, d]]
        })
    })
}

/// Calls `f` with every grid triangle in [`grid_triangles`] order and its index there; plain
/// loops, which the compiler keeps tight where the iterator's nested `flat_map` is not.
#[inline(always)]
fn for_each_grid_triangle(grid: [usize; 2], mut f: impl FnMut(usize, [usize; 3])) {
    let [nu, nv] = grid;
    let mut k = 0;
    for i in 0..nu.saturating_sub(1) {
        for j in 0..nv.saturating_sub(1) {
            let (a, b, c, d) = (
                i * nv + j,
                (i + 1) * nv + j,
                (i + 1) * nv + j + 1,
                i * nv + j + 1,
            );
            f(k, [a, b, c]);
            f(k + 1, [a, c, d]);
            k += 2;
        }
    }
}

/// Area element of each landmark of `mean` (mm^2): a third of the area of every incident grid
/// triangle, so the weights sum to the area of the landmark mesh.
pub fn area_weights(mean: &[Point3], grid: [usize; 2]) -> Vec<f64> {
    let mut a = Vec::new();
    area_weights_into(mean, grid, &mut a);
    a
}

/// [`area_weights`] into `out` (resized to `mean.len()`), allocating nothing once sized.
pub fn area_weights_into(mean: &[Point3], grid: [usize; 2], out: &mut Vec<f64>) {
    out.clear();
    out.resize(mean.len(), 0.0);
    for t in grid_triangles(grid) {
        let area = crate::mesh::vec3::triangle_area(mean[t[0]], mean[t[1]], mean[t[2]]) / 3.0;
        for &v in &t {
            out[v] += area;
        }
    }
}

/// Back-propagation through [`area_weights`] followed by [`normalized_weights`]: given
/// `df/dw_l` for the normalized weights `w_l = n_P a_l / sum(a)`, returns `df/dmean_p`
/// (mm^-1 times f's unit), `n_P` long. Degenerate (zero-area) triangles contribute nothing.
pub fn area_weights_backward(mean: &[Point3], grid: [usize; 2], df_dw: &[f64]) -> Vec<Point3> {
    let (mut a, mut normals, mut out) = (Vec::new(), Vec::new(), Vec::new());
    area_weights_with_normals_into(mean, grid, &mut a, &mut normals);
    area_weights_backward_with_normals(mean, grid, &a, &normals, df_dw, &mut out);
    out
}

/// [`area_weights_into`] that also keeps every grid triangle's unit normal (in
/// [`grid_triangles`] order; `[0; 3]` for a degenerate triangle) for
/// [`area_weights_backward_with_normals`], so the backward pass needs no cross product or
/// square root of its own. The same areas as [`area_weights_into`].
pub fn area_weights_with_normals_into(
    mean: &[Point3],
    grid: [usize; 2],
    area: &mut Vec<f64>,
    normals: &mut Vec<Point3>,
) {
    use crate::mesh::vec3::{cross, norm, sub};
    area.clear();
    area.resize(mean.len(), 0.0);
    normals.clear();
    for_each_grid_triangle(grid, |_, t| {
        let (pa, pb, pc) = (mean[t[0]], mean[t[1]], mean[t[2]]);
        let n = cross(sub(pb, pa), sub(pc, pa));
        let len = norm(n);
        // `triangle_area` is half the cross product's norm; a third goes to each corner.
        let third = len / 6.0;
        for &v in &t {
            area[v] += third;
        }
        normals.push(if len.is_nan() || len <= 0.0 {
            [0.0; 3]
        } else {
            n.map(|x| x / len)
        });
    });
}

/// [`area_weights_backward`] from the forward pass's areas `a` and triangle `normals`
/// ([`area_weights_with_normals_into`]), into `out` (resized to `mean.len()`).
pub fn area_weights_backward_with_normals(
    mean: &[Point3],
    grid: [usize; 2],
    a: &[f64],
    normals: &[Point3],
    df_dw: &[f64],
    out: &mut Vec<Point3>,
) {
    use crate::mesh::vec3::{cross, sub};
    let np = mean.len();
    let total: f64 = a.iter().sum();
    out.clear();
    out.resize(np, [0.0; 3]);
    if total.is_nan() || total <= 0.0 {
        return;
    }
    // w_l = n a_l / A: df/da_m = n / A (df/dw_m - sum_l df/dw_l a_l / A), and
    // dA_t/dp_a = n^ x (p_c - p_b) / 2 and cyclically.
    let avg: f64 = df_dw.iter().zip(a).map(|(g, a)| g * a).sum::<f64>() / total;
    let k = np as f64 / total;
    let [nu, nv] = grid;
    assert_eq!(
        normals.len(),
        2 * nu.saturating_sub(1) * nv.saturating_sub(1),
        "one normal per grid triangle (area_weights_with_normals_into)"
    );
    for_each_grid_triangle(grid, |ti, t| {
        let nh = &normals[ti];
        if *nh == [0.0; 3] {
            return;
        }
        // 0.5 s with s = k (sum of the corners' df/dw - 3 avg) / 3.
        let s = k * (df_dw[t[0]] + df_dw[t[1]] + df_dw[t[2]] - 3.0 * avg) / 6.0;
        let (pa, pb, pc) = (mean[t[0]], mean[t[1]], mean[t[2]]);
        for (v, e) in [
            (t[0], sub(pc, pb)),
            (t[1], sub(pa, pc)),
            (t[2], sub(pb, pa)),
        ] {
            let g = cross(*nh, e);
            for d in 0..3 {
                out[v][d] += s * g[d];
            }
        }
    });
}

/// Weights scaled to mean 1, so eigenvalues keep the units and size of eq. 5's.
pub fn normalized_weights(weights: Option<&[f64]>, np: usize) -> Result<Vec<f64>, PcaError> {
    match weights {
        None => Ok(vec![1.0; np]),
        Some(w) => {
            if w.len() != np {
                return Err(PcaError::WeightCount {
                    expected: np,
                    got: w.len(),
                });
            }
            let sum: f64 = w.iter().sum();
            if w.iter().any(|x| !(x.is_finite() && *x >= 0.0)) || sum.is_nan() || sum <= 0.0 {
                return Err(PcaError::BadWeights);
            }
            Ok(w.iter().map(|x| x * np as f64 / sum).collect())
        }
    }
}

pub fn mean_shape(shapes: &[Vec<Point3>]) -> Vec<Point3> {
    let n = shapes.len() as f64;
    let np = shapes[0].len();
    (0..np)
        .map(|p| {
            let mut m = [0.0; 3];
            for s in shapes {
                for d in 0..3 {
                    m[d] += s[p][d];
                }
            }
            m.map(|x| x / n)
        })
        .collect()
}

/// G = Xc^T W Xc (n_S x n_S).
fn gram_matrix(shapes: &[Vec<Point3>], mean: &[Point3], w: &[f64]) -> DMatrix<f64> {
    let n = shapes.len();
    let mut g = DMatrix::zeros(n, n);
    for i in 0..n {
        for j in i..n {
            let mut acc = 0.0;
            for p in 0..mean.len() {
                let (a, b) = (shapes[i][p], shapes[j][p]);
                let m = mean[p];
                acc += w[p]
                    * ((a[0] - m[0]) * (b[0] - m[0])
                        + (a[1] - m[1]) * (b[1] - m[1])
                        + (a[2] - m[2]) * (b[2] - m[2]));
            }
            g[(i, j)] = acc;
            g[(j, i)] = acc;
        }
    }
    g
}

/// The n - 1 largest eigenpairs of the symmetric `n x n` matrix `e(i, j)` (only `i >= j` is
/// read), descending, eigenvectors with a deterministic sign (largest-magnitude entry positive)
/// and projected orthogonal to the ones vector (which centering makes exact up to rounding).
///
/// faer's tridiagonalization and divide-and-conquer solver, on one thread (`Par::Seq`), so the
/// bits do not depend on the pool; O(n^3) but blocked, which is what matters from a few hundred
/// shapes on (the objective calls it once per evaluation). A matrix the solver cannot
/// decompose (non-finite entries) gives NaN eigenvalues, which every caller reports.
pub fn sorted_eigen(n: usize, e: impl Fn(usize, usize) -> f64) -> (Vec<f64>, Vec<Vec<f64>>) {
    use faer::dyn_stack::{MemBuffer, MemStack};
    use faer::linalg::evd::{ComputeEigenvectors, self_adjoint_evd, self_adjoint_evd_scratch};
    if n == 0 {
        return (Vec::new(), Vec::new());
    }
    let a = faer::Mat::<f64>::from_fn(n, n, |i, j| if i >= j { e(i, j) } else { 0.0 });
    let mut s = faer::diag::Diag::<f64>::zeros(n);
    let mut u = faer::Mat::<f64>::zeros(n, n);
    let par = faer::Par::Seq;
    let mut buf = MemBuffer::new(self_adjoint_evd_scratch::<f64>(
        n,
        ComputeEigenvectors::Yes,
        par,
        Default::default(),
    ));
    let ok = (0..n).all(|j| (j..n).all(|i| a[(i, j)].is_finite()))
        && self_adjoint_evd(
            a.as_ref(),
            s.as_mut(),
            Some(u.as_mut()),
            par,
            MemStack::new(&mut buf),
            Default::default(),
        )
        .is_ok();
    if !ok {
        return (vec![f64::NAN; n - 1], vec![vec![0.0; n]; n - 1]);
    }
    let s = s.column_vector();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| s[b].total_cmp(&s[a]).then(a.cmp(&b)));
    let mut values = Vec::with_capacity(n - 1);
    let mut vectors = Vec::with_capacity(n - 1);
    for &k in order.iter().take(n - 1) {
        let mut v: Vec<f64> = u.col(k).iter().copied().collect();
        let mean = v.iter().sum::<f64>() / n as f64;
        v.iter_mut().for_each(|x| *x -= mean);
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm > 0.0 {
            v.iter_mut().for_each(|x| *x /= norm);
        }
        let big = v
            .iter()
            .copied()
            .fold(0.0f64, |a, x| if x.abs() > a.abs() + 1e-12 { x } else { a });
        if big < 0.0 {
            v.iter_mut().for_each(|x| *x = -*x);
        }
        values.push(s[k].max(0.0));
        vectors.push(v);
    }
    (values, vectors)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::SymmetricEigen;

    fn random_shapes(n: usize, np: usize, seed: u64) -> Vec<Vec<Point3>> {
        // A small deterministic generator: the test needs variety, not statistics.
        let mut s = seed;
        let mut next = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        (0..n)
            .map(|_| (0..np).map(|_| [next(), next(), next()]).collect())
            .collect()
    }

    /// A centred Gram matrix of `n` random shapes of `np` landmarks (n x n, column-major).
    fn random_gram(n: usize, np: usize, seed: u64) -> DMatrix<f64> {
        let shapes = random_shapes(n, np, seed);
        let mean = mean_shape(&shapes);
        gram_matrix(&shapes, &mean, &vec![1.0; np]) / ((n - 1) as f64 * np as f64)
    }

    /// faer's decomposition against nalgebra's on the same matrix: eigenvalues to 1e-12 of the
    /// largest, eigenvectors (sign-fixed and centred the same way) to 1e-8 where the
    /// eigenvalues are well separated, and the n - 1 vectors orthonormal.
    fn check_against_nalgebra(n: usize, np: usize, seed: u64) -> (f64, f64) {
        let e = random_gram(n, np, seed);
        let t = std::time::Instant::now();
        let (values, vectors) = sorted_eigen(n, |i, j| e[(i, j)]);
        let faer_s = t.elapsed().as_secs_f64();
        let t = std::time::Instant::now();
        let eig = SymmetricEigen::new(e.clone());
        let nalgebra_s = t.elapsed().as_secs_f64();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let top = eig.eigenvalues[order[0]];
        assert_eq!(values.len(), n - 1);
        for (k, &o) in order.iter().take(n - 1).enumerate() {
            let l = eig.eigenvalues[o].max(0.0);
            assert!(
                (values[k] - l).abs() <= 1e-12 * top,
                "{k}: {} vs {l}",
                values[k]
            );
            let gap = |a: usize, b: usize| (eig.eigenvalues[a] - eig.eigenvalues[b]).abs();
            let separated =
                (k == 0 || gap(order[k - 1], o) > 1e-3 * top) && gap(o, order[k + 1]) > 1e-3 * top;
            if separated {
                let mut v: Vec<f64> = eig.eigenvectors.column(o).iter().copied().collect();
                let mean = v.iter().sum::<f64>() / n as f64;
                v.iter_mut().for_each(|x| *x -= mean);
                let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
                let sign = v
                    .iter()
                    .zip(&vectors[k])
                    .map(|(a, b)| a * b)
                    .sum::<f64>()
                    .signum();
                for (a, b) in v.iter().zip(&vectors[k]) {
                    assert!((sign * a / norm - b).abs() < 1e-8, "vector {k}");
                }
            }
        }
        for a in 0..n - 1 {
            for b in a..n - 1 {
                let d: f64 = vectors[a].iter().zip(&vectors[b]).map(|(x, y)| x * y).sum();
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((d - want).abs() < 1e-9, "v{a} . v{b} = {d}");
            }
        }
        (faer_s, nalgebra_s)
    }

    #[test]
    fn faer_eigenpairs_match_nalgebra() {
        for (n, seed) in [(3, 1), (6, 2), (13, 3), (60, 4)] {
            check_against_nalgebra(n, 30, seed);
        }
        // A non-finite matrix gives NaN eigenvalues, not a panic or a hang.
        let (values, _) = sorted_eigen(4, |i, j| if i == 2 && j == 1 { f64::NAN } else { 1.0 });
        assert!(values.iter().all(|v| v.is_nan()));
    }

    #[test]
    #[ignore = "timing at 1,000 shapes (a few seconds): cargo test --lib pca::tests::eigen_at_1000 -- --ignored --nocapture"]
    fn eigen_at_1000_shapes_faer_and_nalgebra() {
        let (f, a) = check_against_nalgebra(1000, 400, 5);
        println!(
            "1000 x 1000 Gram eigendecomposition: faer (Par::Seq) {f:.3} s, nalgebra {a:.3} s"
        );
    }

    #[test]
    #[ignore = "timing of pca at 1,000 shapes x 2,601 landmarks: cargo test --lib pca::tests::pca_at_1000 -- --ignored --nocapture"]
    fn pca_at_1000_shapes_timing() {
        let shapes = random_shapes(1000, 2601, 3);
        let w = normalized_weights(None, 2601).unwrap();
        let t = std::time::Instant::now();
        let mean = mean_shape(&shapes);
        let tm = t.elapsed().as_secs_f64();
        let t = std::time::Instant::now();
        let gram = gram_matrix(&shapes, &mean, &w);
        let tg = t.elapsed().as_secs_f64();
        let t = std::time::Instant::now();
        let p = pca(&shapes, None).unwrap();
        let total = t.elapsed().as_secs_f64();
        println!(
            "pca of 1000 x 2601: total {total:.2} s (mean {tm:.2} s, Gram {tg:.2} s; the rest \
             eigendecomposition and modes), {} modes, gram[0] {}",
            p.eigenvalues.len(),
            gram[(0, 0)]
        );
    }

    #[test]
    fn gram_eigenvalues_match_the_landmark_covariance() {
        let shapes = random_shapes(5, 40, 7);
        let p = pca(&shapes, None).unwrap();
        // The 3 n_P x 3 n_P covariance has the same non-zero spectrum.
        let np = 40;
        let mean = mean_shape(&shapes);
        let mut x = DMatrix::zeros(3 * np, 5);
        for i in 0..5 {
            for l in 0..np {
                for d in 0..3 {
                    x[(3 * l + d, i)] = shapes[i][l][d] - mean[l][d];
                }
            }
        }
        let cov = &x * x.transpose() / (4.0 * np as f64);
        let mut ev: Vec<f64> = SymmetricEigen::new(cov)
            .eigenvalues
            .iter()
            .copied()
            .collect();
        ev.sort_by(|a, b| b.total_cmp(a));
        for k in 0..4 {
            assert!(
                (ev[k] - p.eigenvalues[k]).abs() < 1e-12 * ev[0],
                "{k}: {} vs {}",
                ev[k],
                p.eigenvalues[k]
            );
        }
    }

    #[test]
    fn shapes_are_reconstructed_from_their_scores_and_modes_have_unit_rms() {
        let shapes = random_shapes(6, 30, 3);
        let p = pca(&shapes, None).unwrap();
        for (i, beta) in p.scores().iter().enumerate() {
            let rec = p.synthesize(beta);
            for l in 0..30 {
                for d in 0..3 {
                    assert!((rec[l][d] - shapes[i][l][d]).abs() < 1e-10);
                }
            }
        }
        for m in &p.modes {
            let ms = m
                .iter()
                .map(|x| x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
                .sum::<f64>()
                / 30.0;
            assert!((ms - 1.0).abs() < 1e-10);
        }
        assert_eq!(p.synthesize(&[]), p.mean);
    }

    #[test]
    fn weights_are_validated() {
        let shapes = random_shapes(3, 4, 1);
        assert_eq!(
            pca(&shapes, Some(&[1.0; 3])).unwrap_err(),
            PcaError::WeightCount {
                expected: 4,
                got: 3
            }
        );
        assert_eq!(
            pca(&shapes, Some(&[1.0, -1.0, 1.0, 1.0])).unwrap_err(),
            PcaError::BadWeights
        );
        assert_eq!(
            pca(&shapes[..1], None).unwrap_err(),
            PcaError::TooFewShapes(1)
        );
    }

    #[test]
    fn area_weights_with_normals_and_their_backward_pass() {
        // A bumpy 7 x 9 grid.
        let grid = [7, 9];
        let bumpy: Vec<Point3> = (0..63)
            .map(|l| {
                let (i, j) = ((l / 9) as f64, (l % 9) as f64);
                [i, j + 0.2 * i * i, 0.3 * (i * 0.7).sin() * (j * 0.4).cos()]
            })
            .collect();
        // With a collapsed quad the areas still add up, and its triangles get zero normals.
        let mut collapsed = bumpy.clone();
        collapsed[10] = collapsed[11];
        collapsed[19] = collapsed[11];
        for (mean, degenerate) in [(&bumpy, false), (&collapsed, true)] {
            let (mut a, mut normals) = (Vec::new(), Vec::new());
            area_weights_with_normals_into(mean, grid, &mut a, &mut normals);
            let expected = grid_triangles(grid).fold(vec![0.0; 63], |mut e, t| {
                let area = crate::mesh::vec3::triangle_area(mean[t[0]], mean[t[1]], mean[t[2]]);
                t.iter().for_each(|&v| e[v] += area / 3.0);
                e
            });
            for (x, y) in a.iter().zip(&expected) {
                assert!((x - y).abs() < 1e-14 * (1.0 + y), "{x} vs {y}");
            }
            assert_eq!(normals.len(), 96);
            let zero = normals.iter().filter(|n| **n == [0.0; 3]).count();
            assert_eq!(zero > 0, degenerate, "{zero} zero normals");
        }
        // The backward pass against central differences of sum_l df_dw_l w_l(mean).
        let df_dw: Vec<f64> = (0..63)
            .map(|l| ((l * 37 % 11) as f64 - 5.0) * 0.1)
            .collect();
        let f = |m: &[Point3]| -> f64 {
            let w = normalized_weights(Some(&area_weights(m, grid)), 63).unwrap();
            w.iter().zip(&df_dw).map(|(w, g)| w * g).sum()
        };
        let grad = area_weights_backward(&bumpy, grid, &df_dw);
        let h = 1e-6;
        let mut worst = 0.0f64;
        for l in 0..63 {
            for d in 0..3 {
                let mut m = bumpy.clone();
                m[l][d] += h;
                let fp = f(&m);
                m[l][d] -= 2.0 * h;
                let fm = f(&m);
                worst = worst.max(((fp - fm) / (2.0 * h) - grad[l][d]).abs());
            }
        }
        assert!(worst < 1e-8, "backward pass off by {worst}");
    }
}
