//! Sparse square systems assembled from triplets and solved by faer's sparse Cholesky (symmetric
//! positive definite: Laplacian fairing, harmonic fields) or sparse LU (general: mean-value
//! embeddings, whose weights are not symmetric).

use faer::linalg::solvers::Solve;
use faer::sparse::{SparseColMat, Triplet};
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
        let llt = m.sp_cholesky(Side::Lower).map_err(|e| match e {
            faer::sparse::linalg::LltError::Numeric(
                faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot { index },
            ) => SolveError::NotPositiveDefinite { index },
            other => SolveError::Assembly(format!("{other:?}")),
        })?;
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

enum Inner {
    Llt(faer::sparse::linalg::solvers::Llt<usize, f64>),
    Lu(faer::sparse::linalg::solvers::Lu<usize, f64>),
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
