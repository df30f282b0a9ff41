//! Sparse square systems assembled from triplets and solved by faer's sparse Cholesky (symmetric
//! positive definite: Laplacian fairing, harmonic fields) or sparse LU (general: mean-value
//! embeddings, whose weights are not symmetric). A `Pattern` keeps the sorting and the symbolic
//! factorization of one sparsity pattern for systems refactored with new values (stretch
//! iterations).

use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, Lu, SymbolicLlt, SymbolicLu};
use faer::sparse::{Argsort, Pair, SparseColMat, SymbolicSparseColMat, Triplet};
use faer::{Mat, Side};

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

    fn matrix(&self) -> Result<SparseColMat<usize, f64>, SolveError> {
        SparseColMat::try_new_from_triplets(self.n, self.n, &self.entries)
            .map_err(|e| SolveError::Assembly(format!("{e:?}")))
    }

    /// Factors a symmetric positive definite matrix (both triangles stored; the lower is read).
    pub fn factor_spd(&self) -> Result<Factor, SolveError> {
        let m = self.matrix()?;
        let llt = m.sp_cholesky(Side::Lower).map_err(llt_error)?;
        Ok(Factor {
            n: self.n,
            inner: Inner::Llt(llt),
        })
    }

    /// Factors a general square matrix by LU with partial pivoting.
    pub fn factor_lu(&self) -> Result<Factor, SolveError> {
        let m = self.matrix()?;
        let lu = m.sp_lu().map_err(|_| SolveError::Singular)?;
        Ok(Factor {
            n: self.n,
            inner: Inner::Lu(lu),
        })
    }
}

/// The sparsity pattern of a square n x n matrix, given as the (row, col) of every entry in
/// assembly order (repeats are summed), analysed once: `factor_lu` / `factor_spd` then take
/// only the values, in the same order, and do only the numeric factorization. The symbolic
/// part (fill-reducing ordering, elimination tree, supernodes) is computed on first use and
/// kept.
pub struct Pattern {
    n: usize,
    n_entries: usize,
    symbolic: SymbolicSparseColMat<usize>,
    argsort: Argsort<usize>,
    lu: Option<SymbolicLu<usize>>,
    llt: Option<SymbolicLlt<usize>>,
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
            n,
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
                let s = SymbolicLu::try_new(m.symbolic()).map_err(|_| SolveError::Singular)?;
                self.lu = Some(s.clone());
                s
            }
        };
        let lu =
            Lu::try_new_with_symbolic(symbolic, m.as_ref()).map_err(|_| SolveError::Singular)?;
        Ok(Factor {
            n: self.n,
            inner: Inner::Lu(lu),
        })
    }

    /// Cholesky of the symmetric positive definite matrix with these `values` (both triangles
    /// stored; the lower is read).
    pub fn factor_spd(&mut self, values: &[f64]) -> Result<Factor, SolveError> {
        let m = self.matrix(values)?;
        let symbolic = match &self.llt {
            Some(s) => s.clone(),
            None => {
                let s = SymbolicLlt::try_new(m.symbolic(), Side::Lower)
                    .map_err(|e| SolveError::Assembly(format!("{e:?}")))?;
                self.llt = Some(s.clone());
                s
            }
        };
        let llt =
            Llt::try_new_with_symbolic(symbolic, m.as_ref(), Side::Lower).map_err(llt_error)?;
        Ok(Factor {
            n: self.n,
            inner: Inner::Llt(llt),
        })
    }
}

fn llt_error(e: faer::sparse::linalg::LltError) -> SolveError {
    match e {
        faer::sparse::linalg::LltError::Numeric(
            faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot { index },
        ) => SolveError::NotPositiveDefinite { index },
        other => SolveError::Assembly(format!("{other:?}")),
    }
}

enum Inner {
    Llt(Llt<usize, f64>),
    Lu(Lu<usize, f64>),
}

/// A factored matrix, reusable for many right-hand sides.
pub struct Factor {
    n: usize,
    inner: Inner,
}

impl Factor {
    /// Solves A X = B for right-hand-side columns `rhs[j]` (each of length n).
    pub fn solve(&self, rhs: &[Vec<f64>]) -> Result<Vec<Vec<f64>>, SolveError> {
        let mut b = Mat::<f64>::from_fn(self.n, rhs.len(), |i, j| rhs[j][i]);
        match &self.inner {
            Inner::Llt(f) => f.solve_in_place(b.as_mut()),
            Inner::Lu(f) => f.solve_in_place(b.as_mut()),
        }
        let out: Vec<Vec<f64>> = (0..rhs.len())
            .map(|j| (0..self.n).map(|i| b[(i, j)]).collect())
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
