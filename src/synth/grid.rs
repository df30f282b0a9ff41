//! The wall's structured grid: `n_s` rings from the root cut to the distal cut, `n_theta`
//! vertices around each, quads split in two; and the local tangent-plane chart around a point.

use super::shape::TubeShape;
use crate::mesh::{Face, Point3, vec3};
use std::f64::consts::TAU;

/// Grid of the wall: vertex `(i, j)` sits at `s = i / (n_s - 1)` between the cuts and
/// `θ = 2π j / n_theta`; quad `(i, j)` spans vertices `i..=i+1` and `j..=j+1` (`j` wraps).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct WallGrid {
    pub n_s: usize,
    pub n_theta: usize,
}

impl WallGrid {
    /// Sizes the grid for a target edge length `h` (mm) on `shape`'s mean circumference and
    /// length.
    pub fn for_spacing(shape: &TubeShape, h: f64) -> Self {
        let mean_radius = shape.radius_mid_mm * (1.0 + 0.05);
        let mean_length = shape.distal_cut.offset_mm - shape.root_cut.offset_mm;
        let n_theta = ((TAU * mean_radius / h).round() as usize).max(24);
        let n_s = ((mean_length / h).round() as usize + 1).max(8);
        Self { n_s, n_theta }
    }

    pub fn n_vertices(&self) -> usize {
        self.n_s * self.n_theta
    }

    pub fn n_quads(&self) -> usize {
        (self.n_s - 1) * self.n_theta
    }

    pub fn vertex(&self, i: usize, j: usize) -> usize {
        i * self.n_theta + j % self.n_theta
    }

    /// `(i, j)` of quad `q`.
    pub fn quad_ij(&self, q: usize) -> (usize, usize) {
        (q / self.n_theta, q % self.n_theta)
    }

    pub fn quad(&self, i: usize, j: usize) -> usize {
        i * self.n_theta + j % self.n_theta
    }

    /// `(u, θ)` of a point at fractional grid position `(i, j)`.
    pub fn param(&self, shape: &TubeShape, i: f64, j: f64) -> (f64, f64) {
        let theta = TAU * j / self.n_theta as f64;
        let s = i / (self.n_s - 1) as f64;
        let (u0, u1) = (shape.root_u(theta), shape.distal_u(theta));
        (u0 + s * (u1 - u0), theta)
    }

    /// The four corners of quad `(i, j)` in counter-clockwise order seen from outside.
    pub fn quad_corners(&self, i: usize, j: usize) -> [usize; 4] {
        [
            self.vertex(i, j),
            self.vertex(i, j + 1),
            self.vertex(i + 1, j + 1),
            self.vertex(i + 1, j),
        ]
    }

    /// Splits quad `(i, j)` along its shorter diagonal (better triangles on the stretched rows
    /// of the sinuses), keeping the outward winding.
    pub fn quad_triangles(&self, i: usize, j: usize, points: &[Point3]) -> [Face; 2] {
        let [a, b, c, d] = self.quad_corners(i, j);
        if vec3::dist(points[a], points[c]) <= vec3::dist(points[b], points[d]) {
            [[a, b, c], [a, c, d]]
        } else {
            [[a, b, d], [b, c, d]]
        }
    }
}

/// The tangent plane of the wall at `(u_c, θ_c)`, with local coordinates `(x, y)` in mm:
/// `[x, y] = J [u - u_c, wrap(θ - θ_c)]`, `J` the first-order map onto an orthonormal tangent
/// basis `e_u` (along `∂S/∂u`) and `e_theta` (the rest of `∂S/∂θ`).
///
/// Looking from outside, `x -> y` turns clockwise (`e_u × e_theta` points inward), the same
/// handedness as the grid's `(i, j)`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Chart {
    pub u_c: f64,
    pub theta_c: f64,
    pub center: Point3,
    pub normal: Point3,
    pub e_u: Point3,
    pub e_theta: Point3,
    j: [[f64; 2]; 2],
    j_inv: [[f64; 2]; 2],
}

impl Chart {
    pub fn new(shape: &TubeShape, u_c: f64, theta_c: f64) -> Self {
        let (su, st) = shape.tangents(u_c, theta_c);
        let e_u = vec3::normalize(su);
        let st_perp = vec3::sub(st, vec3::scale(e_u, vec3::dot(st, e_u)));
        let e_theta = vec3::normalize(st_perp);
        let j = [
            [vec3::dot(su, e_u), vec3::dot(st, e_u)],
            [0.0, vec3::dot(st, e_theta)],
        ];
        let det = j[0][0] * j[1][1];
        let j_inv = [[j[1][1] / det, -j[0][1] / det], [0.0, j[0][0] / det]];
        Self {
            u_c,
            theta_c,
            center: shape.point(u_c, theta_c),
            normal: shape.normal(u_c, theta_c),
            e_u,
            e_theta,
            j,
            j_inv,
        }
    }

    /// Local `(x, y)` in mm of parameter point `(u, θ)`.
    pub fn to_local(&self, u: f64, theta: f64) -> [f64; 2] {
        let du = u - self.u_c;
        let dt = wrap_angle(theta - self.theta_c);
        [
            self.j[0][0] * du + self.j[0][1] * dt,
            self.j[1][0] * du + self.j[1][1] * dt,
        ]
    }

    /// Parameter point `(u, θ)` of local `(x, y)`.
    pub fn to_param(&self, xy: [f64; 2]) -> (f64, f64) {
        let du = self.j_inv[0][0] * xy[0] + self.j_inv[0][1] * xy[1];
        let dt = self.j_inv[1][0] * xy[0] + self.j_inv[1][1] * xy[1];
        (self.u_c + du, self.theta_c + dt)
    }
}

/// `a` wrapped into `(-π, π]`.
pub(crate) fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w > std::f64::consts::PI { w - TAU } else { w }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn chart_round_trips_and_matches_distances() {
        let shape = TubeShape::sample(&mut ChaCha8Rng::seed_from_u64(2));
        let chart = Chart::new(&shape, 12.0, 6.1);
        let (u, t) = chart.to_param([0.7, -0.4]);
        let xy = chart.to_local(u, t);
        assert!((xy[0] - 0.7).abs() < 1e-12 && (xy[1] + 0.4).abs() < 1e-12);
        // Across the 2π seam too.
        let (u, t) = chart.to_param([0.0, 3.0]);
        let xy = chart.to_local(u, t.rem_euclid(TAU));
        assert!((xy[1] - 3.0).abs() < 1e-9);
        // First order: |S(p) - S(c)| ~ |(x, y)| for small offsets.
        let p = shape.point(u, t);
        assert!((vec3::dist(p, chart.center) - 3.0).abs() < 0.05);
        assert!(
            vec3::dot(vec3::cross(chart.e_u, chart.e_theta), chart.normal) < -0.99,
            "x -> y turns clockwise seen from outside"
        );
    }

    #[test]
    fn quad_triangles_wind_outward() {
        let shape = TubeShape::sample(&mut ChaCha8Rng::seed_from_u64(4));
        let grid = WallGrid::for_spacing(&shape, 2.0);
        let pts: Vec<Point3> = (0..grid.n_s)
            .flat_map(|i| (0..grid.n_theta).map(move |j| (i, j)))
            .map(|(i, j)| {
                let (u, t) = grid.param(&shape, i as f64, j as f64);
                shape.point(u, t)
            })
            .collect();
        for (i, j) in [(0, 0), (5, grid.n_theta - 1), (grid.n_s - 2, 7)] {
            let (u, t) = grid.param(&shape, i as f64 + 0.5, j as f64 + 0.5);
            let out = shape.normal(u, t);
            for f in grid.quad_triangles(i, j, &pts) {
                let n = vec3::triangle_normal(pts[f[0]], pts[f[1]], pts[f[2]]);
                assert!(vec3::dot(n, out) > 0.0);
            }
        }
    }
}
