//! Regular sampling of a parametrized surface: grid points of the unit square located in the
//! parameter mesh (bucket grid) and interpolated barycentrically in 3D (paper 3.2.4, eqs. 23-24).

use super::Parametrization;
use super::stretch::signed_area;
use crate::mesh::{Face, Point3};

/// Why a sample could not be taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SampleError {
    #[error("a sampling grid needs at least 2 x 2 points (got {nu} x {nv}) to include the borders")]
    GridTooSmall { nu: usize, nv: usize },
    #[error(
        "parameter point ({u}, {v}) lies in no parameter triangle; the parametrization does not \
         cover the unit square (are triangles flipped?)"
    )]
    Outside { u: f64, v: f64 },
    #[error("uv has {got} entries, the mesh has {expected} vertices")]
    Length { got: usize, expected: usize },
}

/// Barycentric coordinates are accepted down to this (rounding on shared edges and the border).
const INSIDE_EPS: f64 = 1e-9;
/// A point this far outside every triangle (in barycentric units) is still snapped to the nearest;
/// farther is an error. It only matters where rounding left a sliver gap.
const SNAP_EPS: f64 = 1e-6;

/// Finds the parameter triangle containing a point: triangles are binned by their bounding boxes
/// into a square grid of buckets, so a query tests only the few triangles of its bucket.
///
/// Written by hand rather than with a k-d tree (kiddo), because nearest vertices do not identify
/// the containing triangle.
#[derive(Debug, Clone)]
pub struct Locator<'a> {
    uv: &'a [[f64; 2]],
    faces: &'a [Face],
    min: [f64; 2],
    cell: [f64; 2],
    nb: usize,
    buckets: Vec<Vec<usize>>,
}

impl<'a> Locator<'a> {
    /// Bins the non-degenerate, counter-clockwise triangles `faces` over the points `uv`.
    pub fn new(uv: &'a [[f64; 2]], faces: &'a [Face]) -> Self {
        let mut min = [f64::INFINITY; 2];
        let mut max = [f64::NEG_INFINITY; 2];
        for q in uv {
            for c in 0..2 {
                min[c] = min[c].min(q[c]);
                max[c] = max[c].max(q[c]);
            }
        }
        // About two triangles per bucket.
        let nb = ((faces.len() as f64 / 2.0).sqrt().ceil() as usize).max(1);
        let cell = [0, 1].map(|c| ((max[c] - min[c]) / nb as f64).max(f64::MIN_POSITIVE));
        let mut loc = Self {
            uv,
            faces,
            min,
            cell,
            nb,
            buckets: vec![Vec::new(); nb * nb],
        };
        for (fi, f) in faces.iter().enumerate() {
            let q = f.map(|i| uv[i]);
            let a = signed_area(q);
            if a.is_nan() || a <= 0.0 {
                continue;
            }
            let lo = loc.cell_of([
                q.iter().map(|x| x[0]).fold(f64::INFINITY, f64::min),
                q.iter().map(|x| x[1]).fold(f64::INFINITY, f64::min),
            ]);
            let hi = loc.cell_of([
                q.iter().map(|x| x[0]).fold(f64::NEG_INFINITY, f64::max),
                q.iter().map(|x| x[1]).fold(f64::NEG_INFINITY, f64::max),
            ]);
            for j in lo[1]..=hi[1] {
                for i in lo[0]..=hi[0] {
                    loc.buckets[j * nb + i].push(fi);
                }
            }
        }
        loc
    }

    fn cell_of(&self, m: [f64; 2]) -> [usize; 2] {
        [0, 1].map(|c| {
            let x = ((m[c] - self.min[c]) / self.cell[c]).floor();
            (x.max(0.0) as usize).min(self.nb - 1)
        })
    }

    /// Barycentric coordinates of `m` in face `fi` by area fractions (eq. 24).
    fn barycentric(&self, fi: usize, m: [f64; 2]) -> [f64; 3] {
        let q = self.faces[fi].map(|i| self.uv[i]);
        let a = signed_area(q);
        [
            signed_area([m, q[1], q[2]]) / a,
            signed_area([q[0], m, q[2]]) / a,
            signed_area([q[0], q[1], m]) / a,
        ]
    }

    /// The face containing `m` and the barycentric coordinates there (non-negative, summing to
    /// 1), or `None` when `m` is outside the parameter mesh.
    ///
    /// Among candidates the face where `m` is deepest inside wins, so a point on a shared edge or
    /// on the square's border gets a definite face. When rounding leaves `m` in no face of its
    /// bucket, the neighbouring buckets are searched and the nearest face (within `SNAP_EPS`) is
    /// used, its coordinates clamped.
    pub fn locate(&self, m: [f64; 2]) -> Option<(usize, [f64; 3])> {
        let c = self.cell_of(m);
        let mut best: Option<(usize, [f64; 3], f64)> = None;
        for ring in 0..=1usize {
            let (i0, i1) = (c[0].saturating_sub(ring), (c[0] + ring).min(self.nb - 1));
            let (j0, j1) = (c[1].saturating_sub(ring), (c[1] + ring).min(self.nb - 1));
            for j in j0..=j1 {
                for i in i0..=i1 {
                    for &fi in &self.buckets[j * self.nb + i] {
                        let b = self.barycentric(fi, m);
                        let depth = b[0].min(b[1]).min(b[2]);
                        if best.is_none_or(|(_, _, d)| depth > d) {
                            best = Some((fi, b, depth));
                        }
                    }
                }
            }
            if best.is_some_and(|(_, _, d)| d >= -INSIDE_EPS) {
                break;
            }
        }
        let (fi, b, depth) = best?;
        if depth < -SNAP_EPS {
            return None;
        }
        let b = b.map(|x| x.max(0.0));
        let s = b[0] + b[1] + b[2];
        Some((fi, b.map(|x| x / s)))
    }
}

/// Surface points at parameters `params` (eq. 23): q = beta_1 p_1 + beta_2 p_2 + beta_3 p_3 in the
/// parameter triangle containing each; mm.
pub fn sample_points(
    vertices: &[Point3],
    faces: &[Face],
    uv: &[[f64; 2]],
    params: &[[f64; 2]],
) -> Result<Vec<Point3>, SampleError> {
    if uv.len() != vertices.len() {
        return Err(SampleError::Length {
            got: uv.len(),
            expected: vertices.len(),
        });
    }
    let loc = Locator::new(uv, faces);
    params
        .iter()
        .map(|&m| {
            let (fi, b) = loc
                .locate(m)
                .ok_or(SampleError::Outside { u: m[0], v: m[1] })?;
            let f = faces[fi];
            Ok([0, 1, 2].map(|c| (0..3).map(|k| b[k] * vertices[f[k]][c]).sum()))
        })
        .collect()
}

/// The regular `nu x nv` parameter grid, borders included: point `(i, j)` is
/// `(i / (nu - 1), j / (nv - 1))`, stored at `j * nu + i` (row-major, v slowest).
pub fn grid_params(nu: usize, nv: usize) -> Result<Vec<[f64; 2]>, SampleError> {
    if nu < 2 || nv < 2 {
        return Err(SampleError::GridTooSmall { nu, nv });
    }
    Ok((0..nv)
        .flat_map(|j| {
            (0..nu).map(move |i| [i as f64 / (nu - 1) as f64, j as f64 / (nv - 1) as f64])
        })
        .collect())
}

/// Samples the parametrized surface on the regular `nu x nv` grid (paper default 51 x 51),
/// borders included; `nu * nv` points in mm, row-major with v slowest (index `j * nu + i`, see
/// `grid_params`). Row j = 0 lies on the bottom loop, j = nv - 1 on the top loop; columns i = 0
/// and i = nu - 1 both lie on the generatrix, or with a [`super::CutShift`] on the exact cut
/// through the seed point (each row shifted round the tube).
pub fn sample_grid(
    param: &Parametrization,
    nu: usize,
    nv: usize,
) -> Result<Vec<Point3>, SampleError> {
    let mut params = grid_params(nu, nv)?;
    if let Some(shift) = &param.cut_shift {
        for q in &mut params {
            *q = shift.apply(*q);
        }
    }
    sample_points(
        param.mesh.vertices(),
        param.mesh.faces(),
        &param.uv,
        &params,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two triangles covering the unit square, lifted to z = 2u + 3v (linear, so barycentric
    /// interpolation is exact).
    fn square() -> (Vec<Point3>, Vec<Face>, Vec<[f64; 2]>) {
        let uv = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let p = uv
            .iter()
            .map(|q| [q[0], q[1], 2.0 * q[0] + 3.0 * q[1]])
            .collect();
        (p, vec![[0, 1, 2], [0, 2, 3]], uv)
    }

    #[test]
    fn linear_surface_is_sampled_exactly_including_borders_and_corners() {
        let (p, f, uv) = square();
        let params = grid_params(11, 7).unwrap();
        assert_eq!(params.len(), 77);
        assert_eq!(params[0], [0.0, 0.0]);
        assert_eq!(params[10], [1.0, 0.0]);
        assert_eq!(params[76], [1.0, 1.0]);
        let q = sample_points(&p, &f, &uv, &params).unwrap();
        for (m, x) in params.iter().zip(&q) {
            assert!((x[0] - m[0]).abs() < 1e-14 && (x[1] - m[1]).abs() < 1e-14);
            assert!((x[2] - 2.0 * m[0] - 3.0 * m[1]).abs() < 1e-13);
        }
    }

    #[test]
    fn points_outside_are_errors_and_tiny_gaps_snap() {
        let (p, f, uv) = square();
        assert!(matches!(
            sample_points(&p, &f, &uv, &[[1.5, 0.5]]),
            Err(SampleError::Outside { .. })
        ));
        let q = sample_points(&p, &f, &uv, &[[1.0 + 1e-12, 0.5]]).unwrap();
        assert!((q[0][0] - 1.0).abs() < 1e-12);
        assert!(matches!(
            grid_params(1, 5),
            Err(SampleError::GridTooSmall { nu: 1, nv: 5 })
        ));
    }

    #[test]
    fn locator_finds_the_containing_triangle_of_a_fine_mesh() {
        // k x k grid, every point tested against brute force.
        let k = 20;
        let mut uv = Vec::new();
        for j in 0..k {
            for i in 0..k {
                uv.push([i as f64 / (k - 1) as f64, j as f64 / (k - 1) as f64]);
            }
        }
        let mut faces = Vec::new();
        for j in 0..k - 1 {
            for i in 0..k - 1 {
                let a = j * k + i;
                faces.push([a, a + 1, a + k + 1]);
                faces.push([a, a + k + 1, a + k]);
            }
        }
        let loc = Locator::new(&uv, &faces);
        for t in 0..200 {
            let m = [
                (t as f64 * 0.618034) % 1.0,
                (t as f64 * 0.381966 + 0.1) % 1.0,
            ];
            let (fi, b) = loc.locate(m).unwrap();
            assert!(b.iter().all(|&x| x >= 0.0));
            assert!((b.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            let q = faces[fi].map(|i| uv[i]);
            let back = [0, 1].map(|c| (0..3).map(|k| b[k] * q[k][c]).sum::<f64>());
            assert!((back[0] - m[0]).abs() < 1e-12 && (back[1] - m[1]).abs() < 1e-12);
        }
    }
}
