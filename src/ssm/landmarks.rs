//! Landmarks of a shape set: `x_(i,l) = S_i(D_i(u_l))` on a regular parameter grid (SPEC 1.3,
//! default 51 x 51), with the surface tangents `dS_i/du` there for the chain rule.
//!
//! Grid convention: `[nu, nv]`, u slowest, landmark `i * nv + j` at `(i / (nu-1), j / (nv-1))`.

use crate::spline::BSplineSurface;
use crate::spline::knots::linspace;
use crate::ssm::reparam::{GridBasis, Landmarks, PointBasis, Reparam};
use rayon::prelude::*;

/// Why a landmark grid could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LandmarkError {
    #[error("a landmark grid needs at least 2 x 2 points, got {nu} x {nv}")]
    GridTooSmall { nu: usize, nv: usize },
    #[error("{surfaces} surfaces but {reparams} reparameterizations; give one per shape")]
    CountMismatch { surfaces: usize, reparams: usize },
}

/// The landmark parameters `u_l` and the reparameterization basis precomputed there (depends
/// only on the grid and the layout of `D`, not on its coefficients).
#[derive(Debug, Clone, PartialEq)]
pub struct LandmarkGrid {
    /// `[nu, nv]`.
    pub size: [usize; 2],
    /// `u_l` (parameter units), `nu * nv`, u slowest.
    pub points: Vec<[f64; 2]>,
    basis: PointBasis,
    /// The same basis kept separable (rows along u and v), for the optimizer's inner loop.
    tensor: GridBasis,
}

impl LandmarkGrid {
    /// The `[nu, nv]` grid for reparameterizations laid out like `layout`.
    pub fn new(layout: &Reparam, size: [usize; 2]) -> Result<Self, LandmarkError> {
        let [nu, nv] = size;
        if nu < 2 || nv < 2 {
            return Err(LandmarkError::GridTooSmall { nu, nv });
        }
        let (tu, tv) = (linspace(0.0, 1.0, nu), linspace(0.0, 1.0, nv));
        let points: Vec<[f64; 2]> = tu
            .iter()
            .flat_map(|&u| tv.iter().map(move |&v| [u, v]))
            .collect();
        let basis = PointBasis::new(layout, &points);
        let tensor = GridBasis::new(layout, &tu, &tv);
        Ok(Self {
            size,
            points,
            basis,
            tensor,
        })
    }

    pub fn n_points(&self) -> usize {
        self.points.len()
    }

    /// The precomputed basis of `D` at the grid (for the chain rule to the free parameters).
    pub fn basis(&self) -> &PointBasis {
        &self.basis
    }

    /// The same basis in separable form (cheaper per point on a grid).
    pub fn grid_basis(&self) -> &GridBasis {
        &self.tensor
    }

    /// One shape's landmarks and tangents.
    pub fn landmarks(&self, surface: &BSplineSurface, reparam: &Reparam) -> Landmarks {
        let mut out = Landmarks::default();
        self.basis.landmarks(surface, reparam, &mut out);
        out
    }

    /// Every shape's landmarks, in parallel over shapes (deterministic: shapes are independent).
    pub fn landmarks_all(
        &self,
        surfaces: &[BSplineSurface],
        reparams: &[Reparam],
    ) -> Result<Vec<Landmarks>, LandmarkError> {
        if surfaces.len() != reparams.len() {
            return Err(LandmarkError::CountMismatch {
                surfaces: surfaces.len(),
                reparams: reparams.len(),
            });
        }
        Ok(surfaces
            .par_iter()
            .zip(reparams.par_iter())
            .map(|(s, r)| self.landmarks(s, r))
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ssm::reparam::ReparamOptions;

    #[test]
    fn identity_landmarks_are_the_surface_grid_u_slowest() {
        let s = crate::spline::surface::tests::wavy([2, 2], [8, 9]);
        let r = Reparam::identity(&ReparamOptions::default()).unwrap();
        let g = LandmarkGrid::new(&r, [5, 7]).unwrap();
        let lm = g.landmarks(&s, &r);
        assert_eq!(lm.x.len(), 35);
        for i in 0..5 {
            for j in 0..7 {
                let p = s.point(i as f64 / 4.0, j as f64 / 6.0);
                assert!(crate::mesh::vec3::dist(p, lm.x[i * 7 + j]) < 1e-12);
            }
        }
        let all = g
            .landmarks_all(&[s.clone(), s], &[r.clone(), r.clone()])
            .unwrap();
        assert_eq!(all[0], all[1]);
        assert!(matches!(
            LandmarkGrid::new(&r, [1, 4]),
            Err(LandmarkError::GridTooSmall { .. })
        ));
        assert!(matches!(
            g.landmarks_all(&[], &[r]),
            Err(LandmarkError::CountMismatch { .. })
        ));
    }
}
