//! The optimizer's step: a limited-memory BFGS model of the description length's curvature plus
//! an exact block-diagonal term (the Gauss-Newton Hessian of the barrier), solved together:
//! `(B + G) r = g`.
//!
//! Why not plain L-BFGS on DL + barrier: near the bounds the barrier's curvature grows as
//! `1 / mu` along each active constraint's gradient, so the Hessian of the sum has as many stiff
//! directions as there are active constraints (tens to hundreds), far more than an L-BFGS memory
//! can learn, and the iterates crawl along the bounds. Here the memory sees the DL gradient only
//! (its pairs stay valid when mu changes), and the barrier's curvature, known in closed form,
//! enters exactly. `B` is the compact form of Byrd, Nocedal and Schnabel (1994),
//! `B = delta I - W M0^-1 W^T` with `W = [delta S, Y]` and
//! `M0 = [[delta S^T S, L], [L^T, -D]]`; with `A = delta I + G` (block diagonal, one Cholesky
//! factor per block) the Sherman-Morrison-Woodbury identity gives
//! `(A - W M0^-1 W^T)^-1 = A^-1 + A^-1 W (M0 - W^T A^-1 W)^-1 W^T A^-1`, so a step costs one
//! factorization per block and a `2m x 2m` solve: linear in the number of shapes.
//! No crate offers L-BFGS with a structured (non-diagonal) initial matrix, hence this module.
//! The block factorizations are faer's dense Cholesky, run sequentially (`Par::Seq`) inside
//! the per-block tasks, so the step is bitwise the same for any thread count.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::{cholesky_in_place, cholesky_in_place_scratch};
use faer::linalg::cholesky::llt::solve::solve_in_place_with_conj;
use faer::{Conj, Mat, Par};
use nalgebra::DMatrix;
use rayon::prelude::*;
use std::collections::VecDeque;

/// The curvature pairs `(s, y)`, their inner products, and the scaling
/// `delta = y^T y / s^T y` of the newest one.
#[derive(Debug, Clone, Default)]
pub struct Memory {
    pairs: VecDeque<(Vec<f64>, Vec<f64>)>,
    /// Per pair `i`: `[s_i^T s_j, s_i^T y_j, y_i^T s_j, y_i^T y_j]` for every pair `j`, in
    /// the pairs' order (kept up to date on each push, `O(m n)`).
    products: VecDeque<Vec<[f64; 4]>>,
    capacity: usize,
    delta: Option<f64>,
}

impl Memory {
    pub fn new(capacity: usize) -> Self {
        Self {
            pairs: VecDeque::with_capacity(capacity),
            products: VecDeque::with_capacity(capacity),
            capacity: capacity.max(1),
            delta: None,
        }
    }

    /// Stores the pair if its curvature `s^T y` is safely positive (BFGS needs it); returns
    /// whether it was stored. The oldest pair goes when the memory is full.
    pub fn push(&mut self, s: Vec<f64>, y: Vec<f64>) -> bool {
        let (sy, yy, ss) = (dot(&s, &y), dot(&y, &y), dot(&s, &s));
        let curved = sy.is_finite() && yy.is_finite() && yy > 0.0 && sy > 1e-12 * (yy * ss).sqrt();
        if !curved {
            return false;
        }
        if self.pairs.len() == self.capacity {
            self.pairs.pop_front();
            self.products.pop_front();
            self.products.iter_mut().for_each(|row| {
                row.remove(0);
            });
        }
        let mut row: Vec<[f64; 4]> = self
            .pairs
            .iter()
            .map(|(sj, yj)| [dot(&s, sj), dot(&s, yj), dot(&y, sj), dot(&y, yj)])
            .collect();
        for (other, p) in self.products.iter_mut().zip(&row) {
            // Pair j's row gains the new pair i: s_j^T s_i, s_j^T y_i, y_j^T s_i, y_j^T y_i.
            other.push([p[0], p[2], p[1], p[3]]);
        }
        row.push([ss, sy, sy, yy]);
        self.products.push_back(row);
        self.pairs.push_back((s, y));
        self.delta = Some(yy / sy);
        true
    }

    /// Forgets the pairs but keeps the last scaling.
    pub fn clear(&mut self) {
        self.pairs.clear();
        self.products.clear();
    }

    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    /// The scaling of `B`'s initial matrix `delta I`, once a pair has been stored.
    pub fn delta(&self) -> Option<f64> {
        self.delta
    }
}

/// One block of the exact term: a dense symmetric positive semi-definite matrix over the
/// parameters `idx` (global indices; blocks must not overlap), row-major `idx.len()` squared.
#[derive(Debug, Clone, PartialEq)]
pub struct Block {
    pub idx: Vec<usize>,
    pub mat: Vec<f64>,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The blocks' Cholesky factors of `delta I + G_b` (lower triangles); `None` if one fails.
struct Factors<'a> {
    blocks: &'a [Block],
    llt: Vec<Mat<f64>>,
    delta: f64,
}

impl<'a> Factors<'a> {
    fn new(blocks: &'a [Block], delta: f64) -> Option<Self> {
        let llt: Option<Vec<_>> = blocks
            .par_iter()
            .map(|b| {
                let k = b.idx.len();
                let mut a = Mat::from_fn(k, k, |r, c| {
                    b.mat[r * k + c] + if r == c { delta } else { 0.0 }
                });
                let mut buf = MemBuffer::new(cholesky_in_place_scratch::<f64>(
                    k,
                    Par::Seq,
                    Default::default(),
                ));
                cholesky_in_place(
                    a.as_mut(),
                    Default::default(),
                    Par::Seq,
                    MemStack::new(&mut buf),
                    Default::default(),
                )
                .ok()?;
                Some(a)
            })
            .collect();
        Some(Self {
            blocks,
            llt: llt?,
            delta,
        })
    }

    /// `(delta I + G_b)^-1 x` for the columns of `x`, in place.
    fn solve_block(l: &Mat<f64>, x: &mut Mat<f64>) {
        let mut buf = MemBuffer::new(StackReq::EMPTY);
        solve_in_place_with_conj(
            l.as_ref(),
            Conj::No,
            x.as_mut(),
            Par::Seq,
            MemStack::new(&mut buf),
        );
    }

    /// `A^-1 v` for each column `v` of `cols` (each `n` long), in place:
    /// `v / delta` outside the blocks, the block's solve inside.
    fn apply(&self, cols: &mut [Vec<f64>]) {
        let solved: Vec<Mat<f64>> = self
            .blocks
            .par_iter()
            .zip(&self.llt)
            .map(|(b, l)| {
                let mut x = Mat::from_fn(b.idx.len(), cols.len(), |r, c| cols[c][b.idx[r]]);
                Self::solve_block(l, &mut x);
                x
            })
            .collect();
        let inv = 1.0 / self.delta;
        for c in cols.iter_mut() {
            c.iter_mut().for_each(|v| *v *= inv);
        }
        for (b, x) in self.blocks.iter().zip(solved) {
            for (j, c) in cols.iter_mut().enumerate() {
                for (r, &i) in b.idx.iter().enumerate() {
                    c[i] = x[(r, j)];
                }
            }
        }
    }
}

/// `r = (B + G)^-1 g` for the memory's `B` and the blocks' `G`; `None` before the memory has a
/// scaling, or if a factorization fails (a non-finite entry).
///
/// With `A = delta I + G`, `W = [delta S, Y]`, `u = A^-1 g` and `K = M0 - W^T A^-1 W`:
/// `r = u + A^-1 W K^-1 W^T u`. `A^-1` is `1 / delta` outside the blocks, so
/// `W^T A^-1 W = W^T W / delta + sum_b W_b^T (A_b^-1 - I / delta) W_b` needs the pairs' inner
/// products (kept by `Memory`) and the block rows only: `O(m n + m^2 k)` per solve besides the
/// factorizations, with `k` the block sizes.
pub fn solve(mem: &Memory, blocks: &[Block], g: &[f64]) -> Option<Vec<f64>> {
    let delta = mem.delta?;
    let n = g.len();
    let m = mem.pairs.len();
    let factors = Factors::new(blocks, delta)?;
    let mut u = vec![g.to_vec()];
    factors.apply(&mut u);
    let mut u = u.pop().expect("one column");
    if m == 0 {
        return u.iter().all(|v| v.is_finite()).then_some(u);
    }
    let pairs: Vec<&(Vec<f64>, Vec<f64>)> = mem.pairs.iter().collect();
    // Column j of W restricted to the rows `idx`.
    let w_at = |j: usize, i: usize| {
        if j < m {
            delta * pairs[j].0[i]
        } else {
            pairs[j - m].1[i]
        }
    };
    // W^T W / delta from the stored products.
    let pr: Vec<&Vec<[f64; 4]>> = mem.products.iter().collect();
    let wtw = |i: usize, j: usize| -> f64 {
        match (i < m, j < m) {
            (true, true) => delta * delta * pr[i][j][0],
            (true, false) => delta * pr[i][j - m][1],
            (false, true) => delta * pr[i - m][j][2],
            (false, false) => pr[i - m][j - m][3],
        }
    };
    let mut wtaw: Vec<f64> = (0..4 * m * m)
        .map(|e| wtw(e / (2 * m), e % (2 * m)) / delta)
        .collect();
    // The blocks' corrections: W_b^T (A_b^-1 W_b - W_b / delta).
    let corrections: Vec<Vec<f64>> = blocks
        .par_iter()
        .zip(&factors.llt)
        .map(|(b, l)| {
            let k = b.idx.len();
            let wb = Mat::from_fn(k, 2 * m, |r, j| w_at(j, b.idx[r]));
            let mut zb = wb.clone();
            Factors::solve_block(l, &mut zb);
            let mut out = vec![0.0; 4 * m * m];
            for i in 0..2 * m {
                for j in 0..2 * m {
                    out[i * 2 * m + j] = (0..k)
                        .map(|r| wb[(r, i)] * (zb[(r, j)] - wb[(r, j)] / delta))
                        .sum();
                }
            }
            out
        })
        .collect();
    for c in &corrections {
        wtaw.iter_mut().zip(c).for_each(|(a, v)| *a += v);
    }
    let k = DMatrix::from_fn(2 * m, 2 * m, |i, j| {
        let m0 = match (i < m, j < m) {
            (true, true) => delta * pr[i][j][0],
            (true, false) if i > j - m => pr[i][j - m][1],
            (false, true) if i - m < j => pr[j][i - m][1],
            (false, false) if i == j => -pr[i - m][i - m][1],
            _ => 0.0,
        };
        m0 - wtaw[i * 2 * m + j]
    });
    // W^T u, then t = K^-1 W^T u and r = u + A^-1 (W t).
    let wtu = nalgebra::DVector::from_fn(2 * m, |j, _| {
        if j < m {
            delta * dot(&pairs[j].0, &u)
        } else {
            dot(&pairs[j - m].1, &u)
        }
    });
    let t = k.lu().solve(&wtu)?;
    let mut wt = vec![0.0; n];
    for j in 0..m {
        let (a, b) = (delta * t[j], t[m + j]);
        for ((v, si), yi) in wt.iter_mut().zip(&pairs[j].0).zip(&pairs[j].1) {
            *v += a * si + b * yi;
        }
    }
    let mut wt = vec![wt];
    factors.apply(&mut wt);
    for (a, v) in u.iter_mut().zip(&wt[0]) {
        *a += v;
    }
    u.iter().all(|v| v.is_finite()).then_some(u)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn dense_solve(a: &[f64], n: usize, b: &[f64]) -> Vec<f64> {
        let m = DMatrix::from_fn(n, n, |i, j| a[i * n + j]);
        let x = m
            .lu()
            .solve(&nalgebra::DVector::from_fn(n, |i, _| b[i]))
            .unwrap();
        x.iter().copied().collect()
    }

    /// The compact form equals the BFGS recursion from `delta I` with the same pairs, so the
    /// structured solve must equal a dense solve of `B + G` built that way.
    #[test]
    fn structured_solve_equals_the_dense_bfgs_model_plus_blocks() {
        let n = 23;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        // A random SPD "true" Hessian gives pairs with positive curvature.
        let q: Vec<f64> = (0..n * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut h = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                h[i * n + j] = (0..n).map(|k| q[i * n + k] * q[j * n + k]).sum::<f64>();
            }
            h[i * n + i] += 0.5;
        }
        let mut mem = Memory::new(4);
        for _ in 0..6 {
            let s: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let y: Vec<f64> = (0..n).map(|i| dot(&h[i * n..(i + 1) * n], &s)).collect();
            assert!(mem.push(s, y));
        }
        assert_eq!(mem.len(), 4);
        let delta = mem.delta().unwrap();
        // Dense BFGS recursion over the stored pairs from delta I.
        let mut b = vec![0.0; n * n];
        (0..n).for_each(|i| b[i * n + i] = delta);
        for (s, y) in &mem.pairs {
            let bs: Vec<f64> = (0..n).map(|i| dot(&b[i * n..(i + 1) * n], s)).collect();
            let (sbs, sy) = (dot(s, &bs), dot(s, y));
            for i in 0..n {
                for j in 0..n {
                    b[i * n + j] += y[i] * y[j] / sy - bs[i] * bs[j] / sbs;
                }
            }
        }
        // Two blocks over disjoint index sets, PSD (rank-deficient on purpose).
        let blocks: Vec<Block> = [vec![1usize, 2, 7, 8], vec![12, 13, 14, 20, 21]]
            .into_iter()
            .map(|idx| {
                let k = idx.len();
                let v: Vec<f64> = (0..2 * k).map(|_| rng.random_range(-2.0..2.0)).collect();
                let mut mat = vec![0.0; k * k];
                for r in 0..k {
                    for c in 0..k {
                        mat[r * k + c] = 30.0 * (v[r] * v[c] + v[k + r] * v[k + c]);
                    }
                }
                Block { idx, mat }
            })
            .collect();
        let mut full = b.clone();
        for blk in &blocks {
            let k = blk.idx.len();
            for (r, &i) in blk.idx.iter().enumerate() {
                for (c, &j) in blk.idx.iter().enumerate() {
                    full[i * n + j] += blk.mat[r * k + c];
                }
            }
        }
        let g: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let want = dense_solve(&full, n, &g);
        let got = solve(&mem, &blocks, &g).unwrap();
        let scale = want.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        for (a, w) in got.iter().zip(&want) {
            assert!((a - w).abs() < 1e-9 * scale, "{a} vs {w}");
        }
        // Without pairs: (delta I + G)^-1 g.
        mem.clear();
        let mut a0 = vec![0.0; n * n];
        (0..n).for_each(|i| a0[i * n + i] = delta);
        for blk in &blocks {
            let k = blk.idx.len();
            for (r, &i) in blk.idx.iter().enumerate() {
                for (c, &j) in blk.idx.iter().enumerate() {
                    a0[i * n + j] += blk.mat[r * k + c];
                }
            }
        }
        let want = dense_solve(&a0, n, &g);
        let got = solve(&mem, &blocks, &g).unwrap();
        for (a, w) in got.iter().zip(&want) {
            assert!((a - w).abs() < 1e-9 * scale.max(1.0), "{a} vs {w}");
        }
    }

    #[test]
    fn bad_pairs_are_refused_and_one_pair_is_exact_along_s() {
        let mut mem = Memory::new(3);
        assert!(solve(&mem, &[], &[1.0, 2.0]).is_none());
        assert!(!mem.push(vec![1.0, 0.0], vec![-1.0, 0.0]));
        assert!(!mem.push(vec![1.0, 0.0], vec![f64::NAN, 0.0]));
        assert!(mem.is_empty() && mem.delta().is_none());
        assert!(mem.push(vec![1.0, 0.0], vec![2.0, 0.0]));
        assert_eq!(mem.delta(), Some(2.0));
        // B = diag(2, 2) after the pair (exact along s, delta elsewhere).
        let r = solve(&mem, &[], &[4.0, 2.0]).unwrap();
        assert!(
            (r[0] - 2.0).abs() < 1e-12 && (r[1] - 1.0).abs() < 1e-12,
            "{r:?}"
        );
        // A block that makes the model indefinite, or a non-finite one, fails the factorization:
        // no step (the optimizer falls back to a simpler model).
        for mat in [vec![-5.0], vec![f64::NAN]] {
            let b = [Block { idx: vec![1], mat }];
            assert!(solve(&mem, &b, &[4.0, 2.0]).is_none());
        }
        // A positive block on one parameter: (diag(2, 2) + 3 e_1 e_1^T)^-1 (4, 2) = (2, 0.4).
        let b = [Block {
            idx: vec![1],
            mat: vec![3.0],
        }];
        let r = solve(&mem, &b, &[4.0, 2.0]).unwrap();
        assert!(
            (r[0] - 2.0).abs() < 1e-12 && (r[1] - 0.4).abs() < 1e-12,
            "{r:?}"
        );
    }
}
