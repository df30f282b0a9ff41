//! The trained statistical shape model: mean, modes and eigenvalues on a landmark grid, with the
//! grid's triangulation, so that sampling, fitting and export all speak one type.

use super::pca::Pca;
use crate::mesh::{Face, Mesh, MeshError, Point3};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("{given} coefficients for a model with {modes} modes; give at most {modes}")]
    TooManyCoefficients { given: usize, modes: usize },
    #[error("coefficient {index} is not finite")]
    NonFiniteCoefficient { index: usize },
    #[error("mode {k} does not exist: the model has modes 0..{modes}")]
    NoSuchMode { k: usize, modes: usize },
    #[error("the landmark grid {nu} x {nv} does not match the {n} landmarks")]
    GridMismatch { nu: usize, nv: usize, n: usize },
    #[error(transparent)]
    Mesh(#[from] MeshError),
}

/// A statistical shape model (SPEC 1.3/1.4). Landmarks are numbered u slowest on an
/// `grid[0] x grid[1]` grid (u around the tube, v along it); lengths in mm, eigenvalues in mm^2.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ShapeModel {
    pub grid: [usize; 2],
    /// n_P points.
    pub mean: Vec<Point3>,
    /// n_modes x n_P; each normalized so its weighted mean square over the landmarks is 1.
    pub modes: Vec<Vec<Point3>>,
    /// lambda_k, descending.
    pub eigenvalues: Vec<f64>,
    /// Landmark weights used by the PCA (mean 1; all 1 for the uniform covariance).
    pub weights: Vec<f64>,
    /// Triangles of the landmark grid (the faces of every sample).
    pub faces: Vec<Face>,
    /// Each training shape's coefficients in standard deviations, n_S x n_modes.
    pub scores: Vec<Vec<f64>>,
}

impl ShapeModel {
    /// The model of a PCA on a `grid` of landmarks.
    pub fn from_pca(pca: &Pca, grid: [usize; 2]) -> Result<Self, ModelError> {
        let [nu, nv] = grid;
        if nu * nv != pca.mean.len() || nu < 2 || nv < 2 {
            return Err(ModelError::GridMismatch {
                nu,
                nv,
                n: pca.mean.len(),
            });
        }
        Ok(Self {
            grid,
            mean: pca.mean.clone(),
            modes: pca.modes.clone(),
            eigenvalues: pca.eigenvalues.clone(),
            weights: pca.weights.clone(),
            faces: grid_faces(nu, nv),
            scores: pca.scores(),
        })
    }

    pub fn n_modes(&self) -> usize {
        self.modes.len()
    }

    pub fn n_landmarks(&self) -> usize {
        self.mean.len()
    }

    /// Share of the total variance of each mode (sums to 1).
    pub fn explained_variance(&self) -> Vec<f64> {
        let total: f64 = self.eigenvalues.iter().sum();
        self.eigenvalues
            .iter()
            .map(|l| if total > 0.0 { l / total } else { 0.0 })
            .collect()
    }

    /// mean + sum_m beta_m sqrt(lambda_m) phi_m (beta in standard deviations; missing ones are 0).
    pub fn sample(&self, beta: &[f64]) -> Result<Vec<Point3>, ModelError> {
        if beta.len() > self.n_modes() {
            return Err(ModelError::TooManyCoefficients {
                given: beta.len(),
                modes: self.n_modes(),
            });
        }
        if let Some(index) = beta.iter().position(|b| !b.is_finite()) {
            return Err(ModelError::NonFiniteCoefficient { index });
        }
        let mut out = self.mean.clone();
        for (k, &b) in beta.iter().enumerate() {
            let s = b * self.eigenvalues[k].max(0.0).sqrt();
            if s != 0.0 {
                for (o, m) in out.iter_mut().zip(&self.modes[k]) {
                    o[0] += s * m[0];
                    o[1] += s * m[1];
                    o[2] += s * m[2];
                }
            }
        }
        Ok(out)
    }

    /// Mode k at `sd` standard deviations: mean + sd sqrt(lambda_k) phi_k.
    pub fn mode(&self, k: usize, sd: f64) -> Result<Vec<Point3>, ModelError> {
        if k >= self.n_modes() {
            return Err(ModelError::NoSuchMode {
                k,
                modes: self.n_modes(),
            });
        }
        let mut beta = vec![0.0; k + 1];
        beta[k] = sd;
        self.sample(&beta)
    }

    /// The triangle mesh of landmark positions on this model's grid.
    pub fn mesh(&self, points: Vec<Point3>) -> Result<Mesh, ModelError> {
        Ok(Mesh::new(points, self.faces.clone())?)
    }
}

/// Two triangles per grid quad, u slowest (`i * nv + j`), wound along S_u x S_v like
/// `spline::surface::grid_mesh`; the seam u = 0 / u = 1 is not stitched.
pub fn grid_faces(nu: usize, nv: usize) -> Vec<Face> {
    let mut faces = Vec::with_capacity(2 * (nu - 1) * (nv - 1));
    for i in 0..nu - 1 {
        for j in 0..nv - 1 {
            let (a, b, c, d) = (
                i * nv + j,
                (i + 1) * nv + j,
                (i + 1) * nv + j + 1,
                i * nv + j + 1,
            );
            faces.push([a, b, c]);
            faces.push([a, c, d]);
        }
    }
    faces
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ssm::pca::pca;

    fn model() -> ShapeModel {
        let shapes: Vec<Vec<Point3>> = (0..5)
            .map(|s| {
                (0..12)
                    .map(|l| {
                        [
                            l as f64 + 0.1 * s as f64,
                            (l * l) as f64 * 0.01 * s as f64,
                            (s * l) as f64 * 0.02,
                        ]
                    })
                    .collect()
            })
            .collect();
        ShapeModel::from_pca(&pca(&shapes, None).unwrap(), [3, 4]).unwrap()
    }

    #[test]
    fn zero_coefficients_give_the_mean_exactly() {
        let m = model();
        assert_eq!(m.sample(&[0.0, 0.0]).unwrap(), m.mean);
        assert_eq!(m.sample(&[]).unwrap(), m.mean);
    }

    #[test]
    fn a_mode_at_three_sd_moves_the_landmarks_by_three_sqrt_lambda_in_rms() {
        let m = model();
        for k in 0..m.n_modes() {
            let p = m.mode(k, 3.0).unwrap();
            let ms: f64 = p
                .iter()
                .zip(&m.mean)
                .map(|(a, b)| crate::mesh::vec3::dist(*a, *b).powi(2))
                .sum::<f64>()
                / 12.0;
            assert!((ms.sqrt() - 3.0 * m.eigenvalues[k].sqrt()).abs() < 1e-9);
        }
    }

    #[test]
    fn bad_coefficients_are_refused() {
        let m = model();
        assert!(matches!(
            m.sample(&[0.0; 9]),
            Err(ModelError::TooManyCoefficients { .. })
        ));
        assert!(matches!(
            m.sample(&[f64::NAN]),
            Err(ModelError::NonFiniteCoefficient { index: 0 })
        ));
        assert!(matches!(m.mode(7, 1.0), Err(ModelError::NoSuchMode { .. })));
        assert_eq!(grid_faces(3, 4).len(), 12);
    }
}
