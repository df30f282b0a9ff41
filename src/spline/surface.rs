//! Tensor-product B-spline surfaces `S(u, v) = sum_ij B_i(u) B_j(v) P_ij` in 3D: evaluation of the
//! point and its first and second partial derivatives, fast evaluation on a regular grid, and a
//! triangle mesh of a sampled grid.

use super::basis::{BasisRow, basis_funs, basis_funs_d1, ders_basis_funs};
use super::knots::{KnotVector, linspace};
use super::{MAX_DEGREE, SplineError};
use crate::mesh::{Mesh, MeshError, Point3};

/// A tensor B-spline surface over the parameter rectangle of its two knot vectors (the unit
/// square for clamped uniform knots).
///
/// The control net is `nu x nv` points stored row-major: `control[i * nv + j]` is `P_ij`,
/// `i` along `u`, `j` along `v`. Units are those of the control points (mm in the pipeline).
///
/// Serialized as `{ku, kv, control}`; deserialization checks the sizes and finiteness again.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "RawSurface")]
pub struct BSplineSurface {
    ku: KnotVector,
    kv: KnotVector,
    control: Vec<Point3>,
}

#[derive(serde::Deserialize)]
struct RawSurface {
    ku: KnotVector,
    kv: KnotVector,
    control: Vec<Point3>,
}

impl TryFrom<RawSurface> for BSplineSurface {
    type Error = SplineError;
    fn try_from(r: RawSurface) -> Result<Self, SplineError> {
        BSplineSurface::new(r.ku, r.kv, r.control)
    }
}

/// A surface point with its partial derivatives at `(u, v)`; units mm, mm per parameter unit,
/// mm per parameter unit squared.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceDerivs {
    pub s: Point3,
    pub su: Point3,
    pub sv: Point3,
    pub suu: Point3,
    pub suv: Point3,
    pub svv: Point3,
}

impl BSplineSurface {
    /// A surface from two knot vectors and a row-major `nu x nv` control net.
    pub fn new(ku: KnotVector, kv: KnotVector, control: Vec<Point3>) -> Result<Self, SplineError> {
        let expected = ku.n_basis() * kv.n_basis();
        if control.len() != expected {
            return Err(SplineError::WrongLength {
                what: "control points (nu * nv)",
                expected,
                got: control.len(),
            });
        }
        if control.iter().flatten().any(|x| !x.is_finite()) {
            return Err(SplineError::NonFinite {
                what: "control point",
            });
        }
        Ok(Self { ku, kv, control })
    }

    /// A surface on clamped uniform knots over the unit square, degree `[pu, pv]`,
    /// `[nu, nv]` control points.
    pub fn clamped(
        degree: [usize; 2],
        size: [usize; 2],
        control: Vec<Point3>,
    ) -> Result<Self, SplineError> {
        let ku = KnotVector::clamped_uniform(size[0], degree[0])?;
        let kv = KnotVector::clamped_uniform(size[1], degree[1])?;
        Self::new(ku, kv, control)
    }

    /// Degrees `[pu, pv]`.
    pub fn degree(&self) -> [usize; 2] {
        [self.ku.degree(), self.kv.degree()]
    }

    /// Control net size `[nu, nv]`.
    pub fn size(&self) -> [usize; 2] {
        [self.ku.n_basis(), self.kv.n_basis()]
    }

    pub fn knots_u(&self) -> &KnotVector {
        &self.ku
    }

    pub fn knots_v(&self) -> &KnotVector {
        &self.kv
    }

    /// The row-major `nu x nv` control net.
    pub fn control(&self) -> &[Point3] {
        &self.control
    }

    /// Replaces the control net (same size), e.g. after an alignment transform.
    pub fn set_control(&mut self, control: Vec<Point3>) -> Result<(), SplineError> {
        *self = Self::new(self.ku.clone(), self.kv.clone(), control)?;
        Ok(())
    }

    /// The surface with every control point mapped by `f` (affine maps commute with
    /// evaluation, so this transforms the whole surface exactly).
    pub fn map_control(&self, f: impl Fn(Point3) -> Point3) -> Result<Self, SplineError> {
        Self::new(
            self.ku.clone(),
            self.kv.clone(),
            self.control.iter().map(|&p| f(p)).collect(),
        )
    }

    /// `sum_r sum_c a[r] b[c] P[(iu + r), (iv + c)]` over the local `(pu+1) x (pv+1)` block.
    #[inline]
    fn contract(&self, iu: usize, iv: usize, a: &BasisRow, b: &BasisRow) -> Point3 {
        let nv = self.kv.n_basis();
        let (pu, pv) = (self.ku.degree(), self.kv.degree());
        let mut out = [0.0; 3];
        for r in 0..=pu {
            let row = &self.control[(iu + r) * nv + iv..(iu + r) * nv + iv + pv + 1];
            let mut acc = [0.0; 3];
            for (c, p) in row.iter().enumerate() {
                acc[0] += b[c] * p[0];
                acc[1] += b[c] * p[1];
                acc[2] += b[c] * p[2];
            }
            out[0] += a[r] * acc[0];
            out[1] += a[r] * acc[1];
            out[2] += a[r] * acc[2];
        }
        out
    }

    /// The point `S(u, v)` (mm). Parameters outside the domain extend the boundary pieces.
    pub fn point(&self, u: f64, v: f64) -> Point3 {
        let su = self.ku.find_span(u);
        let sv = self.kv.find_span(v);
        let a = basis_funs(&self.ku, su, u);
        let b = basis_funs(&self.kv, sv, v);
        self.contract(su - self.ku.degree(), sv - self.kv.degree(), &a, &b)
    }

    /// `S`, `S_u`, `S_v` at `(u, v)`: what landmark gradients need. One pass over the local
    /// control block for all three (this is the optimizer's inner loop).
    #[inline]
    pub fn d1(&self, u: f64, v: f64) -> (Point3, Point3, Point3) {
        let (pu, pv) = (self.ku.degree(), self.kv.degree());
        let nv = self.kv.n_basis();
        let spu = self.ku.find_span(u);
        let spv = self.kv.find_span(v);
        let (a, da) = basis_funs_d1(&self.ku, spu, u);
        let (b, db) = basis_funs_d1(&self.kv, spv, v);
        let (iu, iv) = (spu - pu, spv - pv);
        let (mut s, mut su, mut sv) = ([0.0; 3], [0.0; 3], [0.0; 3]);
        for r in 0..=pu {
            let start = (iu + r) * nv + iv;
            let row = &self.control[start..start + pv + 1];
            let (mut c0, mut c1) = ([0.0; 3], [0.0; 3]);
            for (c, p) in row.iter().enumerate() {
                for k in 0..3 {
                    c0[k] += b[c] * p[k];
                    c1[k] += db[c] * p[k];
                }
            }
            for k in 0..3 {
                s[k] += a[r] * c0[k];
                su[k] += da[r] * c0[k];
                sv[k] += a[r] * c1[k];
            }
        }
        (s, su, sv)
    }

    /// The point and all partial derivatives up to order two at `(u, v)`.
    pub fn derivs(&self, u: f64, v: f64) -> SurfaceDerivs {
        let spu = self.ku.find_span(u);
        let spv = self.kv.find_span(v);
        let mut a = [[0.0; MAX_DEGREE + 1]; 3];
        let mut b = [[0.0; MAX_DEGREE + 1]; 3];
        ders_basis_funs(&self.ku, spu, u, &mut a);
        ders_basis_funs(&self.kv, spv, v, &mut b);
        let (iu, iv) = (spu - self.ku.degree(), spv - self.kv.degree());
        SurfaceDerivs {
            s: self.contract(iu, iv, &a[0], &b[0]),
            su: self.contract(iu, iv, &a[1], &b[0]),
            sv: self.contract(iu, iv, &a[0], &b[1]),
            suu: self.contract(iu, iv, &a[2], &b[0]),
            suv: self.contract(iu, iv, &a[1], &b[1]),
            svv: self.contract(iu, iv, &a[0], &b[2]),
        }
    }

    /// The unit normal `S_u x S_v / |S_u x S_v|` (zero where the surface is degenerate).
    pub fn normal(&self, u: f64, v: f64) -> Point3 {
        let (_, su, sv) = self.d1(u, v);
        crate::mesh::vec3::normalize(crate::mesh::vec3::cross(su, sv))
    }

    /// The points `S(us[i], vs[j])`, row-major `us.len() x vs.len()`. The basis of each row and
    /// column is computed once, and each row first contracts the control net along `u` into a
    /// curve's control polygon, so the cost is `O(m nu nv + m n pv)` instead of `m n` full
    /// evaluations with span searches.
    pub fn eval_grid(&self, us: &[f64], vs: &[f64]) -> Vec<Point3> {
        let (pu, pv) = (self.ku.degree(), self.kv.degree());
        let nv = self.kv.n_basis();
        let col: Vec<(usize, BasisRow)> = vs
            .iter()
            .map(|&v| {
                let s = self.kv.find_span(v);
                (s - pv, basis_funs(&self.kv, s, v))
            })
            .collect();
        let mut out = Vec::with_capacity(us.len() * vs.len());
        let mut curve = vec![[0.0; 3]; nv];
        for &u in us {
            let s = self.ku.find_span(u);
            let a = basis_funs(&self.ku, s, u);
            let iu = s - pu;
            // Control polygon of the iso-curve at this u.
            for (j, c) in curve.iter_mut().enumerate() {
                let mut acc = [0.0; 3];
                for r in 0..=pu {
                    let p = self.control[(iu + r) * nv + j];
                    acc[0] += a[r] * p[0];
                    acc[1] += a[r] * p[1];
                    acc[2] += a[r] * p[2];
                }
                *c = acc;
            }
            for (iv, b) in &col {
                let mut acc = [0.0; 3];
                for c in 0..=pv {
                    let p = curve[iv + c];
                    acc[0] += b[c] * p[0];
                    acc[1] += b[c] * p[1];
                    acc[2] += b[c] * p[2];
                }
                out.push(acc);
            }
        }
        out
    }

    /// The `m x n` grid of points at equally spaced parameters over the domain (row-major,
    /// `u` slowest), both ends included.
    pub fn sample_grid(&self, m: usize, n: usize) -> Vec<Point3> {
        self.eval_grid(
            &self.ku.uniform_parameters(m),
            &self.kv.uniform_parameters(n),
        )
    }

    /// A triangle mesh of the `m x n` sample grid: vertex `i * n + j` is `S(u_i, v_j)`, each
    /// grid quad split into two triangles wound so their normals follow `S_u x S_v`. The seam
    /// `u = 0` / `u = 1` of a cut-open tube is not stitched: the vertices stay distinct so the
    /// grid structure (and the landmark numbering) is kept.
    pub fn grid_mesh(&self, m: usize, n: usize) -> Result<Mesh, MeshError> {
        grid_mesh_from_points(self.sample_grid(m, n), m, n)
    }
}

/// Triangulates a row-major `m x n` grid of points (see [`BSplineSurface::grid_mesh`]).
pub fn grid_mesh_from_points(points: Vec<Point3>, m: usize, n: usize) -> Result<Mesh, MeshError> {
    let mut faces = Vec::with_capacity(2 * m.saturating_sub(1) * n.saturating_sub(1));
    for i in 0..m.saturating_sub(1) {
        for j in 0..n.saturating_sub(1) {
            let a = i * n + j;
            let b = (i + 1) * n + j;
            let c = (i + 1) * n + j + 1;
            let d = i * n + j + 1;
            faces.push([a, b, c]);
            faces.push([a, c, d]);
        }
    }
    Mesh::new(points, faces)
}

/// `m` equally spaced parameters on `[0, 1]` (the landmark and sampling grids).
pub fn unit_parameters(m: usize) -> Vec<f64> {
    linspace(0.0, 1.0, m)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::mesh::vec3;

    /// A wavy, non-planar test surface with a deterministic pseudo-random control net.
    pub(crate) fn wavy(degree: [usize; 2], size: [usize; 2]) -> BSplineSurface {
        let [nu, nv] = size;
        let mut control = Vec::with_capacity(nu * nv);
        for i in 0..nu {
            for j in 0..nv {
                let x = i as f64 / (nu - 1) as f64;
                let y = j as f64 / (nv - 1) as f64;
                let h = ((i * 7 + j * 13) % 11) as f64 / 11.0;
                control.push([10.0 * x, 8.0 * y + 0.3 * h, (3.0 * x).sin() + h]);
            }
        }
        BSplineSurface::clamped(degree, size, control).unwrap()
    }

    #[test]
    fn reproduces_bilinear_plane_exactly() {
        // Control points at the Greville abscissae of a plane reproduce the plane.
        let ku = KnotVector::clamped_uniform(6, 2).unwrap();
        let kv = KnotVector::clamped_uniform(5, 3).unwrap();
        let (gu, gv) = (ku.greville(), kv.greville());
        let mut control = Vec::new();
        for &a in &gu {
            for &b in &gv {
                control.push([2.0 * a + b, -a + 3.0 * b, 1.0 + a - b]);
            }
        }
        let s = BSplineSurface::new(ku, kv, control).unwrap();
        for &(u, v) in &[(0.0, 0.0), (0.3, 0.7), (1.0, 1.0), (0.55, 0.01)] {
            let d = s.derivs(u, v);
            let want = [2.0 * u + v, -u + 3.0 * v, 1.0 + u - v];
            for k in 0..3 {
                assert!((d.s[k] - want[k]).abs() < 1e-13);
            }
            for k in 0..3 {
                assert!((d.su[k] - [2.0, -1.0, 1.0][k]).abs() < 1e-12);
                assert!((d.sv[k] - [1.0, 3.0, -1.0][k]).abs() < 1e-12);
                assert!(d.suu[k].abs() < 1e-10 && d.svv[k].abs() < 1e-10);
                assert!(d.suv[k].abs() < 1e-10);
            }
        }
    }

    #[test]
    fn corners_interpolate_control_points() {
        let s = wavy([2, 2], [8, 9]);
        let c = s.control();
        assert_eq!(s.point(0.0, 0.0), c[0]);
        let p = s.point(1.0, 1.0);
        for k in 0..3 {
            assert!((p[k] - c[8 * 9 - 1][k]).abs() < 1e-14);
        }
    }

    #[test]
    fn derivatives_match_central_differences() {
        for (deg, size) in [([2, 2], [30, 30]), ([3, 2], [7, 6]), ([1, 4], [5, 8])] {
            let s = wavy(deg, size);
            let h = 1e-6;
            for &(u, v) in &[(0.123, 0.456), (0.71, 0.29), (0.5021, 0.9013)] {
                let d = s.derivs(u, v);
                let (p, su, sv) = s.d1(u, v);
                // The fast first-order path agrees with the general one.
                assert!(vec3::dist(p, d.s) < 1e-13);
                assert!(vec3::dist(su, d.su) < 1e-11 * (1.0 + vec3::norm(su)));
                assert!(vec3::dist(sv, d.sv) < 1e-11 * (1.0 + vec3::norm(sv)));
                let fd_u = vec3::scale(vec3::sub(s.point(u + h, v), s.point(u - h, v)), 0.5 / h);
                let fd_v = vec3::scale(vec3::sub(s.point(u, v + h), s.point(u, v - h)), 0.5 / h);
                let fd_uu = vec3::scale(vec3::sub(s.d1(u + h, v).1, s.d1(u - h, v).1), 0.5 / h);
                let fd_uv = vec3::scale(vec3::sub(s.d1(u, v + h).1, s.d1(u, v - h).1), 0.5 / h);
                let fd_vv = vec3::scale(vec3::sub(s.d1(u, v + h).2, s.d1(u, v - h).2), 0.5 / h);
                for (a, b) in [
                    (d.su, fd_u),
                    (d.sv, fd_v),
                    (d.suu, fd_uu),
                    (d.suv, fd_uv),
                    (d.svv, fd_vv),
                ] {
                    let err = vec3::dist(a, b) / (1.0 + vec3::norm(a));
                    assert!(err < 1e-6, "{deg:?} at ({u},{v}): {a:?} vs {b:?}");
                }
            }
        }
    }

    #[test]
    fn grid_evaluation_equals_pointwise() {
        let s = wavy([2, 3], [12, 10]);
        let us = [0.0, 0.1, 0.33, 0.5, 0.999, 1.0];
        let vs = [0.0, 0.25, 0.8, 1.0];
        let g = s.eval_grid(&us, &vs);
        assert_eq!(g.len(), 24);
        for (i, &u) in us.iter().enumerate() {
            for (j, &v) in vs.iter().enumerate() {
                assert!(vec3::dist(g[i * 4 + j], s.point(u, v)) < 1e-13);
            }
        }
    }

    #[test]
    fn grid_mesh_is_oriented_along_su_cross_sv() {
        let s = wavy([2, 2], [10, 10]);
        let mesh = s.grid_mesh(21, 17).unwrap();
        assert_eq!(mesh.n_vertices(), 21 * 17);
        assert_eq!(mesh.n_faces(), 2 * 20 * 16);
        let v = mesh.vertices();
        for (f, face) in mesh.faces().iter().enumerate().step_by(37) {
            let n = vec3::triangle_normal(v[face[0]], v[face[1]], v[face[2]]);
            let cell = f / 2;
            let (i, j) = (cell / 16, cell % 16);
            let sn = s.normal((i as f64 + 0.5) / 20.0, (j as f64 + 0.5) / 16.0);
            assert!(vec3::dot(n, sn) > 0.0, "face {f} flipped");
        }
    }

    #[test]
    fn serde_round_trip_validates() {
        let s = wavy([2, 2], [5, 4]);
        let json = serde_json::to_string(&s).unwrap();
        let back: BSplineSurface = serde_json::from_str(&json).unwrap();
        // serde_json (without its float_roundtrip feature) may round the last bit.
        assert_eq!(back.knots_u(), s.knots_u());
        for (a, b) in back.control().iter().zip(s.control()) {
            assert!(vec3::dist(*a, *b) <= 1e-15 * (1.0 + vec3::norm(*b)));
        }
        let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
        v["control"].as_array_mut().unwrap().pop();
        assert!(serde_json::from_value::<BSplineSurface>(v).is_err());
    }

    #[test]
    fn wrong_sizes_are_errors() {
        assert!(matches!(
            BSplineSurface::clamped([2, 2], [4, 4], vec![[0.0; 3]; 15]),
            Err(SplineError::WrongLength { .. })
        ));
        assert!(matches!(
            BSplineSurface::clamped([2, 2], [3, 3], vec![[f64::NAN, 0.0, 0.0]; 9]),
            Err(SplineError::NonFinite { .. })
        ));
    }
}
