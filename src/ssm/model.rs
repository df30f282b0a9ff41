//! The trained statistical shape model: mean, modes and eigenvalues on a landmark grid, with the
//! grid's triangulation, so that sampling, fitting and export all speak one type.

use super::pca::Pca;
use crate::mesh::vec3::dist;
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

    /// Whether the model is a closed tube (u around it): decided once, from the mean, by
    /// [`seam_is_closed`]. Every shape of a closed model then has one seam by construction:
    /// [`ShapeModel::mesh`] and the FE shell make its rows u = 0 and u = 1 one row of nodes
    /// whatever a fit or a sample left between them.
    pub fn is_closed_tube(&self) -> bool {
        self.faces == grid_faces(self.grid[0], self.grid[1])
            && seam_is_closed(&self.mean, self.grid)
    }

    /// The triangle mesh of landmark positions on this model's grid. For a closed tube the seam
    /// rows are welded into one ([`weld_seam`], [`welded_grid_faces`]): `(nu - 1) nv` vertices,
    /// watertight but for the two end rings.
    pub fn mesh(&self, points: Vec<Point3>) -> Result<Mesh, ModelError> {
        let [nu, nv] = self.grid;
        if points.len() != nu * nv {
            return Err(ModelError::GridMismatch {
                nu,
                nv,
                n: points.len(),
            });
        }
        if self.is_closed_tube() {
            return Ok(Mesh::new(
                weld_seam(&points, self.grid),
                welded_grid_faces(nu, nv),
            )?);
        }
        Ok(Mesh::new(points, self.faces.clone())?)
    }
}

/// Whether a `grid` of points (u slowest) is a closed tube: at least 4 rows, and on every ring
/// j the gap between rows u = 0 and u = 1 is under half the spacing to their neighbour rows.
/// A trained model's seam closes to a few micrometres (its two rows are one cut of the tube,
/// evaluated on both sides), its rows are millimetres apart, so the rule has a wide margin; it
/// classifies the model, and the merge itself then needs no tolerance.
pub fn seam_is_closed(points: &[Point3], grid: [usize; 2]) -> bool {
    let [nu, nv] = grid;
    if nu < 4 || nv == 0 || points.len() != nu * nv {
        return false;
    }
    let p = |i: usize, j: usize| points[i * nv + j];
    (0..nv).all(|j| {
        let gap = dist(p(0, j), p(nu - 1, j));
        let spacing = dist(p(0, j), p(1, j)).min(dist(p(nu - 2, j), p(nu - 1, j)));
        gap.is_finite() && gap < 0.5 * spacing
    })
}

/// The `(nu - 1) nv` points of a closed tube's grid: rows 0..nu-1, row 0 the midpoint of the
/// two seam rows (so neither side of the seam is favoured).
pub fn weld_seam(points: &[Point3], grid: [usize; 2]) -> Vec<Point3> {
    let [nu, nv] = grid;
    let mut out = points[..(nu - 1) * nv].to_vec();
    for (j, o) in out.iter_mut().take(nv).enumerate() {
        let q = points[(nu - 1) * nv + j];
        *o = [
            0.5 * (o[0] + q[0]),
            0.5 * (o[1] + q[1]),
            0.5 * (o[2] + q[2]),
        ];
    }
    out
}

/// [`grid_faces`] of a closed tube whose row u = 1 is row u = 0: indices into the
/// `(nu - 1) nv` points of [`weld_seam`], the last quad row wrapping around.
pub fn welded_grid_faces(nu: usize, nv: usize) -> Vec<Face> {
    let ncol = nu - 1;
    grid_faces(nu, nv)
        .into_iter()
        .map(|f| f.map(|k| (k / nv % ncol) * nv + k % nv))
        .collect()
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

    /// Five shapes of 12 landmarks varying in several independent directions (a small LCG: the
    /// test needs variety, not statistics), so every mode has a real eigenvalue.
    fn model() -> ShapeModel {
        let mut state = 12345u64;
        let mut next = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let shapes: Vec<Vec<Point3>> = (0..5)
            .map(|_| {
                (0..12)
                    .map(|l| [l as f64 + next(), next(), 2.0 * next()])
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

    /// A closed tube's grid, seam row duplicated, with the second copy moved by `crack` mm.
    fn tube(nu: usize, nv: usize, crack: f64) -> Vec<Point3> {
        let mut pts: Vec<Point3> = (0..nu)
            .flat_map(|i| {
                let th = std::f64::consts::TAU * i as f64 / (nu - 1) as f64;
                (0..nv).map(move |j| [10.0 * th.cos(), 10.0 * th.sin(), 3.0 * j as f64])
            })
            .collect();
        for p in &mut pts[(nu - 1) * nv..] {
            p[0] += crack;
        }
        pts
    }

    #[test]
    fn a_closed_tube_meshes_watertight_but_for_its_two_ends_whatever_the_seam_gap() {
        let (nu, nv) = (13, 6);
        let shapes: Vec<Vec<Point3>> = (0..3)
            .map(|k| {
                let mut t = tube(nu, nv, 0.0);
                t.iter_mut().for_each(|p| p[2] *= 1.0 + 0.1 * k as f64);
                t
            })
            .collect();
        let model = ShapeModel::from_pca(&pca(&shapes, None).unwrap(), [nu, nv]).unwrap();
        assert!(model.is_closed_tube());
        // A fit that left 0.3 mm (or 2 mm) between the seam rows still gives one seam.
        for crack in [0.0, 0.3, 2.0] {
            let mesh = model.mesh(tube(nu, nv, crack)).unwrap();
            assert_eq!(mesh.n_vertices(), (nu - 1) * nv);
            let topo = crate::mesh::topology::Topology::build(&mesh);
            let loops = topo.boundary_loops();
            assert_eq!(loops.len(), 2, "crack {crack}");
            assert!(loops.iter().all(|l| l.len() == nu - 1));
            assert!((mesh.vertices()[0][0] - (10.0 + 0.5 * crack)).abs() < 1e-12);
        }
        // An open sheet (seam rows far apart) is left as it is.
        let sheet: Vec<Point3> = (0..nu)
            .flat_map(|i| (0..nv).map(move |j| [i as f64, j as f64, 0.0]))
            .collect();
        assert!(!seam_is_closed(&sheet, [nu, nv]));
        assert!(seam_is_closed(&tube(nu, nv, 0.3), [nu, nv]));
        assert!(!seam_is_closed(&tube(nu, nv, 4.0), [nu, nv]));
    }
}
