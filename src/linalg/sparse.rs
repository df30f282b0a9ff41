//! Sparse square systems assembled from triplets and solved by faer's sparse Cholesky (symmetric
//! positive definite: Laplacian fairing, harmonic fields) or sparse LU (general: mean-value
//! embeddings, whose weights are not symmetric). A `Pattern` keeps the sorting and the symbolic
//! factorization of one sparsity pattern for systems refactored with new values (stretch
//! iterations).

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::linalg::cholesky as spchol;
use faer::sparse::linalg::lu as splu;
use faer::sparse::{
    Argsort, Pair, SparseColMat, SymbolicSparseColMat, SymbolicSparseColMatRef, Triplet,
};
use faer::{Conj, Mat, Par, Side};
use std::sync::Arc;

/// Why a sparse system could not be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolveError {
    #[error(
        "the matrix is not positive definite (pivot {index}); is a boundary condition missing?"
    )]
    NotPositiveDefinite { index: usize },
    #[error("the matrix is singular; is a boundary condition missing?")]
    Singular,
    #[error("the system could not be assembled: {0}")]
    Assembly(String),
    #[error("the solution is not finite")]
    NonFinite,
}

/// A square n x n matrix under assembly; repeated (row, col) entries are summed.
#[derive(Debug, Clone)]
pub struct Triplets {
    n: usize,
    entries: Vec<Triplet<usize, usize, f64>>,
}

impl Triplets {
    pub fn new(n: usize) -> Self {
        Self {
            n,
            entries: Vec::new(),
        }
    }

    pub fn with_capacity(n: usize, nnz: usize) -> Self {
        Self {
            n,
            entries: Vec::with_capacity(nnz),
        }
    }

    pub fn n(&self) -> usize {
        self.n
    }

    /// Adds `value` at (row, col); both must be below `n`.
    pub fn add(&mut self, row: usize, col: usize, value: f64) {
        debug_assert!(row < self.n && col < self.n);
        self.entries.push(Triplet::new(row, col, value));
    }

    /// The compressed columns, repeated entries summed in the order they were added; with
    /// `lower_only`, the entries above the diagonal are left out (what a Cholesky of the lower
    /// triangle reads).
    ///
    /// By hand rather than faer's `try_new_from_triplets`: a counting sort by column and a
    /// short sort within each column cost a fraction of faer's general sort (the harmonic
    /// field's 800,000 triplets of a 70,000-face mesh), and the sums have a defined order.
    fn matrix(&self, lower_only: bool) -> Result<SparseColMat<usize, f64>, SolveError> {
        let n = self.n;
        if let Some(e) = self.entries.iter().find(|e| e.row >= n || e.col >= n) {
            return Err(SolveError::Assembly(format!(
                "entry ({}, {}) outside the {n} x {n} matrix",
                e.row, e.col
            )));
        }
        let kept = |e: &&Triplet<usize, usize, f64>| !lower_only || e.row >= e.col;
        let mut start = vec![0usize; n + 1];
        for e in self.entries.iter().filter(kept) {
            start[e.col + 1] += 1;
        }
        for c in 0..n {
            start[c + 1] += start[c];
        }
        // (row, value) by column, each column in the order its entries were added.
        let mut by_column = vec![(0usize, 0.0f64); start[n]];
        let mut next = start.clone();
        for e in self.entries.iter().filter(kept) {
            by_column[next[e.col]] = (e.row, e.val);
            next[e.col] += 1;
        }
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::with_capacity(by_column.len());
        let mut values = Vec::with_capacity(by_column.len());
        col_ptr.push(0);
        for c in 0..n {
            let column = &mut by_column[start[c]..start[c + 1]];
            // Stable: repeated entries stay in the order they were added, and are summed so.
            column.sort_by_key(|&(row, _)| row);
            for &(row, value) in column.iter() {
                if row_idx.len() > col_ptr[c] && row_idx.last() == Some(&row) {
                    *values.last_mut().expect("a row index has its value") += value;
                } else {
                    row_idx.push(row);
                    values.push(value);
                }
            }
            col_ptr.push(row_idx.len());
        }
        let symbolic = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx);
        Ok(SparseColMat::new(symbolic, values))
    }

    /// Factors a symmetric positive definite matrix (both triangles stored; the lower is read).
    pub fn factor_spd(&self) -> Result<Factor, SolveError> {
        let m = self.matrix(true)?;
        let symbolic = symbolic_cholesky(m.symbolic())?;
        cholesky(symbolic, &m)
    }

    /// Factors a general square matrix by LU with partial pivoting.
    pub fn factor_lu(&self) -> Result<Factor, SolveError> {
        let m = self.matrix(false)?;
        lu(symbolic_lu(&m)?, &m)
    }
}

/// Factors the symmetric positive definite n x n matrix whose lower triangle has the pattern
/// `col_ptr` / `row_idx` (compressed columns, rows ascending and distinct within each) and the
/// values that `values(col_ptr, row_idx)` returns in the pattern's order. The fill-reducing
/// ordering and the symbolic factorization read the pattern only, so they run on the pool
/// beside `values`; the result is [`Triplets::factor_spd`]'s for the same matrix.
pub fn factor_spd_lower(
    n: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    values: impl FnOnce(&[usize], &[usize]) -> Vec<f64> + Send,
) -> Result<Factor, SolveError> {
    let well_formed = col_ptr.len() == n + 1
        && col_ptr[0] == 0
        && col_ptr.windows(2).all(|w| w[0] <= w[1])
        && col_ptr[n] == row_idx.len()
        && (0..n).all(|c| {
            let rows = &row_idx[col_ptr[c]..col_ptr[c + 1]];
            rows.first().is_none_or(|&r| r >= c)
                && rows.last().is_none_or(|&r| r < n)
                && rows.windows(2).all(|w| w[0] < w[1])
        });
    if !well_formed {
        return Err(SolveError::Assembly(format!(
            "not the lower triangle of a {n} x {n} matrix in compressed columns"
        )));
    }
    let symbolic = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx);
    let (analysed, values) = rayon::join(
        || symbolic_cholesky(symbolic.as_ref()),
        || values(symbolic.col_ptr(), symbolic.row_idx()),
    );
    if values.len() != symbolic.row_idx().len() {
        return Err(SolveError::Assembly(format!(
            "{} values for a pattern of {} entries",
            values.len(),
            symbolic.row_idx().len()
        )));
    }
    cholesky(analysed?, &SparseColMat::new(symbolic, values))
}

/// The sparsity pattern of a square n x n matrix, given as the (row, col) of every entry in
/// assembly order (repeats are summed), analysed once: `factor_lu` / `factor_spd` then take
/// only the values, in the same order, and do only the numeric factorization. The symbolic
/// part (fill-reducing ordering, elimination tree, supernodes) is computed on first use and
/// kept.
pub struct Pattern {
    n_entries: usize,
    symbolic: SymbolicSparseColMat<usize>,
    argsort: Argsort<usize>,
    lu: Option<Arc<splu::SymbolicLu<usize>>>,
    llt: Option<Arc<spchol::SymbolicCholesky<usize>>>,
}

impl Pattern {
    /// The pattern of `entries` (row, col), each below `n`.
    pub fn new(n: usize, entries: &[(usize, usize)]) -> Result<Self, SolveError> {
        if let Some(&(r, c)) = entries.iter().find(|(r, c)| *r >= n || *c >= n) {
            return Err(SolveError::Assembly(format!(
                "entry ({r}, {c}) outside the {n} x {n} matrix"
            )));
        }
        let pairs: Vec<Pair<usize, usize>> =
            entries.iter().map(|&(r, c)| Pair::new(r, c)).collect();
        let (symbolic, argsort) = SymbolicSparseColMat::try_new_from_indices(n, n, &pairs)
            .map_err(|e| SolveError::Assembly(format!("{e:?}")))?;
        Ok(Self {
            n_entries: entries.len(),
            symbolic,
            argsort,
            lu: None,
            llt: None,
        })
    }

    fn matrix(&self, values: &[f64]) -> Result<SparseColMat<usize, f64>, SolveError> {
        if values.len() != self.n_entries {
            return Err(SolveError::Assembly(format!(
                "{} values for a pattern of {} entries",
                values.len(),
                self.n_entries
            )));
        }
        SparseColMat::new_from_argsort(self.symbolic.clone(), &self.argsort, values)
            .map_err(|e| SolveError::Assembly(format!("{e:?}")))
    }

    /// LU with partial pivoting of the matrix with these `values` (one per pattern entry).
    pub fn factor_lu(&mut self, values: &[f64]) -> Result<Factor, SolveError> {
        let m = self.matrix(values)?;
        let symbolic = match &self.lu {
            Some(s) => s.clone(),
            None => {
                let s = symbolic_lu(&m)?;
                self.lu = Some(s.clone());
                s
            }
        };
        lu(symbolic, &m)
    }

    /// Cholesky of the symmetric positive definite matrix with these `values` (both triangles
    /// stored; the lower is read).
    pub fn factor_spd(&mut self, values: &[f64]) -> Result<Factor, SolveError> {
        let m = self.matrix(values)?;
        let symbolic = match &self.llt {
            Some(s) => s.clone(),
            None => {
                let s = symbolic_cholesky(m.symbolic())?;
                self.llt = Some(s.clone());
                s
            }
        };
        cholesky(symbolic, &m)
    }
}

/// Every factorization and solve runs on one thread: faster here than faer's parallel ones at
/// these sizes (trimming's harmonic field, 34,000 unknowns: trimmed 0.052-0.053 s against
/// 0.062-0.067 s on two cores, `bench --workload preprocess`), and the factors are the same bits
/// on any pool.
const PAR: Par = Par::Seq;

/// Workspace of faer's layout `req`.
fn scratch(req: faer::dyn_stack::StackReq) -> Result<MemBuffer, SolveError> {
    MemBuffer::try_new(req).map_err(|e| SolveError::Assembly(format!("{e:?}")))
}

/// The symbolic LU (COLAMD ordering) of `m`, for faer's supernodal LU always: faer's own
/// choice takes its simplicial LU for the embeddings' systems (about 5,000 unknowns from a
/// 10,000-face mesh), which took 4.8 times the instructions of the supernodal one (callgrind,
/// `bench --workload preprocess`: 2.68 G against 0.46 G for twelve factorizations).
fn symbolic_lu(m: &SparseColMat<usize, f64>) -> Result<Arc<splu::SymbolicLu<usize>>, SolveError> {
    splu::factorize_symbolic_lu(
        m.symbolic(),
        splu::LuSymbolicParams {
            supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL,
            ..Default::default()
        },
    )
    .map(Arc::new)
    .map_err(|_| SolveError::Singular)
}

/// The numeric LU with partial pivoting of `m`, on one thread ([`PAR`]).
fn lu(
    symbolic: Arc<splu::SymbolicLu<usize>>,
    m: &SparseColMat<usize, f64>,
) -> Result<Factor, SolveError> {
    let mut numeric = splu::NumericLu::new();
    let mut mem = scratch(symbolic.factorize_numeric_lu_scratch::<f64>(PAR, Default::default()))?;
    symbolic
        .factorize_numeric_lu(
            &mut numeric,
            m.as_ref(),
            PAR,
            MemStack::new(&mut mem),
            Default::default(),
        )
        .map_err(|_| SolveError::Singular)?;
    Ok(Factor {
        inner: Inner::Lu(symbolic, numeric),
    })
}

/// The symbolic Cholesky (AMD ordering, faer's choice of simplicial or supernodal) of the
/// lower triangle of the pattern `m`.
fn symbolic_cholesky(
    m: SymbolicSparseColMatRef<'_, usize>,
) -> Result<Arc<spchol::SymbolicCholesky<usize>>, SolveError> {
    spchol::factorize_symbolic_cholesky(m, Side::Lower, Default::default(), Default::default())
        .map(Arc::new)
        .map_err(|e| SolveError::Assembly(format!("{e:?}")))
}

/// The numeric Cholesky of `m`'s lower triangle, on one thread ([`PAR`]).
fn cholesky(
    symbolic: Arc<spchol::SymbolicCholesky<usize>>,
    m: &SparseColMat<usize, f64>,
) -> Result<Factor, SolveError> {
    let mut values = vec![0.0; symbolic.len_val()];
    let mut mem = scratch(symbolic.factorize_numeric_llt_scratch::<f64>(PAR, Default::default()))?;
    symbolic
        .factorize_numeric_llt(
            &mut values,
            m.as_ref(),
            Side::Lower,
            Default::default(),
            PAR,
            MemStack::new(&mut mem),
            Default::default(),
        )
        .map_err(|e| match e {
            faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot { index } => {
                SolveError::NotPositiveDefinite { index }
            }
        })?;
    Ok(Factor {
        inner: Inner::Llt(symbolic, values),
    })
}

enum Inner {
    /// The symbolic Cholesky and the factor's values.
    Llt(Arc<spchol::SymbolicCholesky<usize>>, Vec<f64>),
    /// The symbolic LU and the factors' values and row pivots.
    Lu(Arc<splu::SymbolicLu<usize>>, splu::NumericLu<usize, f64>),
}

/// A factored matrix, reusable for many right-hand sides.
pub struct Factor {
    inner: Inner,
}

impl Factor {
    /// The matrix's dimension.
    fn n(&self) -> usize {
        match &self.inner {
            Inner::Llt(symbolic, _) => symbolic.nrows(),
            Inner::Lu(symbolic, _) => symbolic.nrows(),
        }
    }

    /// Solves A X = B for right-hand-side columns `rhs[j]` (each of length n).
    pub fn solve(&self, rhs: &[Vec<f64>]) -> Result<Vec<Vec<f64>>, SolveError> {
        let n = self.n();
        let mut b = Mat::<f64>::from_fn(n, rhs.len(), |i, j| rhs[j][i]);
        match &self.inner {
            Inner::Llt(symbolic, values) => {
                let mut mem = scratch(symbolic.solve_in_place_scratch::<f64>(rhs.len(), PAR))?;
                spchol::LltRef::new(symbolic, values).solve_in_place_with_conj(
                    Conj::No,
                    b.as_mut(),
                    PAR,
                    MemStack::new(&mut mem),
                );
            }
            Inner::Lu(symbolic, numeric) => {
                let mut mem = scratch(symbolic.solve_in_place_scratch::<f64>(rhs.len(), PAR))?;
                splu::LuRef::new_unchecked(symbolic, numeric).solve_in_place_with_conj(
                    Conj::No,
                    b.as_mut(),
                    PAR,
                    MemStack::new(&mut mem),
                );
            }
        }
        let out: Vec<Vec<f64>> = (0..rhs.len())
            .map(|j| (0..n).map(|i| b[(i, j)]).collect())
            .collect();
        if out.iter().flatten().all(|x| x.is_finite()) {
            Ok(out)
        } else {
            Err(SolveError::NonFinite)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 1D Dirichlet Laplacian: -x[i-1] + 2 x[i] - x[i+1] = h^2, exact answer a parabola.
    fn laplacian_1d(n: usize) -> Triplets {
        let mut t = Triplets::new(n);
        for i in 0..n {
            t.add(i, i, 2.0);
            if i > 0 {
                t.add(i, i - 1, -1.0);
            }
            if i + 1 < n {
                t.add(i, i + 1, -1.0);
            }
        }
        t
    }

    #[test]
    fn cholesky_and_lu_solve_a_laplacian() {
        let n = 50;
        let h = 1.0 / (n as f64 + 1.0);
        let rhs = vec![vec![h * h * 2.0; n]];
        for factor in [
            laplacian_1d(n).factor_spd().unwrap(),
            laplacian_1d(n).factor_lu().unwrap(),
        ] {
            let x = factor.solve(&rhs).unwrap();
            for i in 0..n {
                let s = (i as f64 + 1.0) * h;
                assert!((x[0][i] - s * (1.0 - s)).abs() < 1e-10);
            }
        }
    }

    #[test]
    fn a_pattern_refactors_new_values_like_a_fresh_factorization() {
        let n = 40;
        let t = laplacian_1d(n);
        let entries: Vec<(usize, usize)> = t.entries.iter().map(|e| (e.row, e.col)).collect();
        let mut pattern = Pattern::new(n, &entries).unwrap();
        let rhs = vec![
            (0..n)
                .map(|i| (i as f64 * 0.37).sin())
                .collect::<Vec<f64>>(),
        ];
        for round in 0..3 {
            // New values on the same pattern each round: a shifted, non-symmetric variant.
            let values: Vec<f64> = t
                .entries
                .iter()
                .map(|e| {
                    e.val * (1.0 + 0.1 * round as f64)
                        + if e.row < e.col {
                            0.05 * round as f64
                        } else {
                            0.0
                        }
                })
                .collect();
            let mut fresh = Triplets::new(n);
            for (e, &v) in t.entries.iter().zip(&values) {
                fresh.add(e.row, e.col, v);
            }
            let want = fresh.factor_lu().unwrap().solve(&rhs).unwrap();
            let got = pattern.factor_lu(&values).unwrap().solve(&rhs).unwrap();
            for i in 0..n {
                assert!(
                    (want[0][i] - got[0][i]).abs() < 1e-12,
                    "round {round} row {i}"
                );
            }
            if round == 0 {
                let spd = pattern.factor_spd(&values).unwrap().solve(&rhs).unwrap();
                for i in 0..n {
                    assert!((want[0][i] - spd[0][i]).abs() < 1e-10);
                }
            }
        }
        assert!(matches!(
            pattern.factor_lu(&[1.0]),
            Err(SolveError::Assembly(_))
        ));
        assert!(matches!(
            Pattern::new(2, &[(0, 2)]),
            Err(SolveError::Assembly(_))
        ));
    }

    #[test]
    fn assembly_matches_faers_and_sums_repeats_in_order() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for n in [1usize, 2, 7, 40] {
            let mut t = Triplets::new(n);
            for _ in 0..6 * n {
                let (r, c) = (rng.random_range(0..n), rng.random_range(0..n));
                t.add(r, c, rng.random_range(-1.0..1.0));
            }
            let faers = SparseColMat::try_new_from_triplets(n, n, &t.entries).unwrap();
            for lower_only in [false, true] {
                let ours = t.matrix(lower_only).unwrap();
                for c in 0..n {
                    for r in 0..n {
                        let want = if lower_only && r < c {
                            None
                        } else {
                            faers.get(r, c).copied()
                        };
                        let got = ours.get(r, c).copied();
                        assert_eq!(want.is_some(), got.is_some(), "({r}, {c}) of {n}");
                        if let (Some(w), Some(g)) = (want, got) {
                            assert!((w - g).abs() <= 1e-15 * (1.0 + w.abs()));
                        }
                    }
                }
            }
        }
        // Repeats are summed in the order they were added: (1e16 + 1) - 1e16 rounds to 0.
        let mut t = Triplets::new(1);
        for v in [1e16, 1.0, -1e16] {
            t.add(0, 0, v);
        }
        assert_eq!(t.matrix(false).unwrap().get(0, 0), Some(&0.0));
        let mut bad = Triplets::new(2);
        bad.entries.push(Triplet::new(0, 2, 1.0));
        assert!(matches!(bad.factor_spd(), Err(SolveError::Assembly(_))));
    }

    /// A lower triangle given as a pattern and its values factors as the same matrix from
    /// triplets does, bit for bit; a malformed pattern or a wrong count of values is an error.
    #[test]
    fn a_lower_pattern_factors_like_the_triplets() {
        let n = 30;
        let t = laplacian_1d(n);
        let lower = t.matrix(true).unwrap();
        let (col_ptr, row_idx) = (
            lower.symbolic().col_ptr().to_vec(),
            lower.symbolic().row_idx().to_vec(),
        );
        let values = lower.val().to_vec();
        let rhs = vec![(0..n).map(|i| (i as f64 * 0.7).cos()).collect::<Vec<f64>>()];
        let want = t.factor_spd().unwrap().solve(&rhs).unwrap();
        let got = factor_spd_lower(n, col_ptr.clone(), row_idx.clone(), |c, r| {
            assert_eq!((c, r), (&col_ptr[..], &row_idx[..]));
            values.clone()
        })
        .unwrap()
        .solve(&rhs)
        .unwrap();
        assert_eq!(want, got);
        let upper_entry = factor_spd_lower(2, vec![0, 1, 2], vec![1, 0], |_, _| vec![1.0; 2]);
        assert!(matches!(upper_entry, Err(SolveError::Assembly(_))));
        let short = factor_spd_lower(2, vec![0, 1], vec![0], |_, _| vec![1.0]);
        assert!(matches!(short, Err(SolveError::Assembly(_))));
        let few = factor_spd_lower(2, vec![0, 1, 2], vec![0, 1], |_, _| vec![1.0]);
        assert!(matches!(few, Err(SolveError::Assembly(_))));
    }

    #[test]
    fn indefinite_matrix_is_reported() {
        let mut t = Triplets::new(2);
        t.add(0, 0, 1.0);
        t.add(1, 1, -1.0);
        assert!(matches!(
            t.factor_spd(),
            Err(SolveError::NotPositiveDefinite { .. })
        ));
    }
}
