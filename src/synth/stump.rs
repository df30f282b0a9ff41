//! A cut-off coronary artery: a short tube rising from the wall with a flared base, joined to the
//! hole its footprint leaves by a strip of triangles (a manifold junction), open at its far end.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::grid::{Chart, wrap_angle};
use super::shape::TubeShape;
use crate::mesh::{Face, Point3, vec3};

/// Height above the wall where the straight tube starts, mm (keeps the flare off the wall).
const LIFT_MM: f64 = 0.3;
/// Share of the stump's length over which the base flares out to the wall.
const FLARE_SHARE: f64 = 0.35;
/// Footprint radius over stump radius: the flare reaches about this far on the wall.
const FLARE_RATIO: f64 = 1.8;

/// Where and how one stump grows; every length in mm.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct StumpSpec {
    /// Index of the sinus it sits on (0 left coronary, 1 right coronary).
    pub sinus: usize,
    pub u_c: f64,
    pub theta_c: f64,
    pub radius_mm: f64,
    pub length_mm: f64,
    /// Axis tilt off the wall normal, as tangents along `e_u` and `e_theta`.
    pub tilt: [f64; 2],
    /// Relative obliquity of the open end and its direction (radians in the stump frame).
    pub end_tilt: f64,
    pub end_angle: f64,
}

impl StumpSpec {
    /// Draws a stump on `sinus` of `shape`, placed high enough that its footprint at grid
    /// spacing up to `h_max` (mm) stays 1.5 cells clear of the root cut.
    pub fn sample(rng: &mut ChaCha8Rng, shape: &TubeShape, sinus: usize, h_max: f64) -> Self {
        let radius_mm = rng.random_range(1.5..2.5);
        let length_mm = rng.random_range(4.0..8.0);
        let theta_jitter: f64 = rng.random_range(-0.12..0.12);
        let height_share: f64 = rng.random_range(0.6..0.85);
        // Coronary ostia sit in the upper part of their sinus, tilted up towards the arch.
        let tilt = [rng.random_range(0.0..0.35), rng.random_range(-0.15..0.15)];
        let end_tilt = rng.random_range(0.0..0.15);
        let end_angle = rng.random_range(0.0..std::f64::consts::TAU);
        let theta_c = (shape.sinus_angles[sinus] + theta_jitter).rem_euclid(std::f64::consts::TAU);
        // The root cut's highest point under the footprint (a footprint spans well under
        // 0.6 rad of a wall at least 12 mm in radius).
        let root_max = (0..=24)
            .map(|k| shape.root_u(theta_c - 0.6 + 0.05 * k as f64))
            .fold(f64::MIN, f64::max);
        // 1.15: on the inside of the bend |∂S/∂u| is down to 0.88, so a chart distance spans more u.
        let u_min = root_max + 1.15 * Self::reach(radius_mm, h_max) + 1.5 * h_max;
        Self {
            sinus,
            u_c: (height_share * shape.sinus_length_mm).max(u_min),
            theta_c,
            radius_mm,
            length_mm,
            tilt,
            end_tilt,
            end_angle,
        }
    }

    /// Largest footprint radius this stump can have at grid spacing up to `h_max`, mm.
    pub fn reach(radius_mm: f64, h_max: f64) -> f64 {
        FLARE_RATIO * radius_mm + 1.5 * h_max
    }

    /// Radius of the wall disk the stump replaces at grid spacing `h`, mm.
    pub fn footprint_radius(&self, h: f64) -> f64 {
        Self::reach(self.radius_mm, h)
    }

    /// Radius of the stump's base ring on the wall, mm: inside the footprint by more than the
    /// 0.82 h a staircase boundary vertex can stray inwards (half the diagonal of a cell
    /// stretched 30 % by a sinus), so the junction strip is never a sliver.
    fn base_ring_radius(&self, h: f64) -> f64 {
        self.footprint_radius(h) - 1.6 * h
    }

    /// Rings from the base (on the wall) to the open end.
    pub fn n_rings(&self, h: f64) -> usize {
        let arc = self.base_ring_radius(h) - self.radius_mm + self.length_mm;
        ((arc / h).ceil() as usize).max(3) + 1
    }

    /// Flare weight at relative height `t`: 0 on the wall, 1 from `FLARE_SHARE` on, with zero
    /// slope at the top so the flare meets the straight tube smoothly.
    fn flare(t: f64) -> f64 {
        1.0 - (1.0 - (t / FLARE_SHARE).min(1.0)).powi(2)
    }

    /// Vertices around ring `ring` (of `n_rings`): its circumference over `h`, so the rings
    /// thin out from the wide base to the tube and every strip has near-square triangles.
    pub fn n_around(&self, h: f64, ring: usize) -> usize {
        let t = ring as f64 / (self.n_rings(h) - 1) as f64;
        let w = Self::flare(t);
        let rho = (1.0 - w) * self.base_ring_radius(h) + w * self.radius_mm;
        ((std::f64::consts::TAU * rho / h).round() as usize).max(8)
    }

    /// Faces of the stump and its junction strip when the footprint boundary has
    /// `n_boundary` vertices (every strip between two loops of `a` and `b` vertices has
    /// `a + b` triangles).
    pub fn n_faces(&self, h: f64, n_boundary: usize) -> usize {
        let n_rings = self.n_rings(h);
        let mut n = n_boundary + self.n_around(h, 0);
        for ring in 0..n_rings - 1 {
            n += self.n_around(h, ring) + self.n_around(h, ring + 1);
        }
        n
    }
}

/// What building a stump produced: its axis and the open end's loop.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct BuiltStump {
    pub axis: Point3,
    /// Last ring, in the winding of its faces (vertex indices into the wall's point list).
    pub end_loop: Vec<usize>,
}

/// Appends the stump's vertices to `points` and its faces (junction strip, then tube) to
/// `faces`.
///
/// `boundary` is the footprint's loop (counter-clockwise in the chart). Each strip between two
/// loops is zipped greedily, always adding the better-shaped of the two possible next triangles;
/// on the junction strip, which lies in the wall, a triangle must also keep the wall's winding
/// in the chart, so the strip cannot fold.
#[allow(clippy::too_many_arguments)]
pub(crate) fn build(
    spec: &StumpSpec,
    shape: &TubeShape,
    chart: &Chart,
    h: f64,
    boundary: &[usize],
    points: &mut Vec<Point3>,
    faces: &mut Vec<Face>,
) -> BuiltStump {
    let n_rings = spec.n_rings(h);
    let tau = std::f64::consts::TAU;
    // The ring starts where the boundary starts, so both zips begin with a short edge.
    let local = |p: Point3| {
        let d = vec3::sub(p, chart.center);
        [vec3::dot(d, chart.e_u), vec3::dot(d, chart.e_theta)]
    };
    let [x0, y0] = local(points[boundary[0]]);
    let a0 = y0.atan2(x0);

    // Tube frame: axis tilted off the normal, (e1, e2) with e1 x e2 = -axis like (e_u, e_theta).
    let axis = vec3::normalize(vec3::add(
        chart.normal,
        vec3::add(
            vec3::scale(chart.e_u, spec.tilt[0]),
            vec3::scale(chart.e_theta, spec.tilt[1]),
        ),
    ));
    let e1 = vec3::normalize(vec3::sub(
        chart.e_u,
        vec3::scale(axis, vec3::dot(chart.e_u, axis)),
    ));
    let e2 = vec3::cross(e1, axis);
    let r_base = spec.base_ring_radius(h);

    let mut lower: Vec<usize> = boundary.to_vec();
    // Rays of boundary edges that point at the centre (a staircase's risers): a base-ring vertex
    // on such a ray could only be joined to that edge by a sliver, so it is nudged off it.
    let m0 = spec.n_around(h, 0);
    let step0 = tau / m0 as f64;
    let angle_of = |v: usize| {
        let [x, y] = local(points[v]);
        y.atan2(x)
    };
    let risers: Vec<f64> = (0..boundary.len())
        .filter_map(|i| {
            let (a, b) = (
                angle_of(boundary[i]),
                angle_of(boundary[(i + 1) % boundary.len()]),
            );
            (wrap_angle(b - a).abs() < 0.35 * step0).then_some(a + 0.5 * wrap_angle(b - a))
        })
        .collect();
    let base_angle = |k: usize| {
        let mut phi = a0 + step0 * k as f64;
        for &ray in &risers {
            let d = wrap_angle(phi - ray);
            if d.abs() < 0.35 * step0 {
                phi = ray + 0.35 * step0 * if d < 0.0 { -1.0 } else { 1.0 };
            }
        }
        phi
    };
    for ring in 0..n_rings {
        let m = spec.n_around(h, ring);
        let s = ring as f64 / (n_rings - 1) as f64;
        let first = points.len();
        for k in 0..m {
            let phi = if ring == 0 {
                base_angle(k)
            } else {
                a0 + tau * k as f64 / m as f64
            };
            let (u, t) = chart.to_param([r_base * phi.cos(), r_base * phi.sin()]);
            let base = shape.point(u, t);
            if ring == 0 {
                points.push(base);
                continue;
            }
            let t = s * (1.0 + spec.end_tilt * (phi - a0 - spec.end_angle).cos());
            let height = LIFT_MM + t * (spec.length_mm - LIFT_MM);
            let radial = vec3::add(vec3::scale(e1, phi.cos()), vec3::scale(e2, phi.sin()));
            let tube = vec3::add(
                chart.center,
                vec3::add(
                    vec3::scale(axis, height),
                    vec3::scale(radial, spec.radius_mm),
                ),
            );
            let w = StumpSpec::flare(t);
            points.push(vec3::add(base, vec3::scale(vec3::sub(tube, base), w)));
        }
        let upper: Vec<usize> = (first..first + m).collect();
        let in_wall: Option<&dyn Fn(Point3) -> [f64; 2]> =
            if ring == 0 { Some(&local) } else { None };
        zip(&lower, &upper, points, in_wall, faces);
        lower = upper;
    }
    BuiltStump {
        axis,
        end_loop: lower,
    }
}

/// Shape quality of triangle `(a, b, c)`: `4√3 · area / Σ edge²` (1 equilateral, 0 degenerate).
fn quality(a: Point3, b: Point3, c: Point3) -> f64 {
    let area = vec3::triangle_area(a, b, c);
    let sq = vec3::dot(vec3::sub(a, b), vec3::sub(a, b))
        + vec3::dot(vec3::sub(b, c), vec3::sub(b, c))
        + vec3::dot(vec3::sub(c, a), vec3::sub(c, a));
    4.0 * 3f64.sqrt() * area / sq
}

/// Triangulates the strip between a lower and an upper loop (both counter-clockwise in the
/// chart, starting at vertices of about the same angle): `lower.len() + upper.len()` triangles
/// wound like the wall.
///
/// Every such strip is a monotone path from `(0, 0)` to `(n_lower, n_upper)` through the grid of
/// "how far along each loop"; dynamic programming picks the path whose worst triangle is best
/// shaped (then the best total), the optimal contour tiling of Fuchs, Kedem and Uselton with a
/// max-min objective. A few hundred states per strip. With `in_wall` (a projection onto the
/// chart plane), a triangle wound the wrong way there scores far below any other.
fn zip(
    lower: &[usize],
    upper: &[usize],
    points: &[Point3],
    in_wall: Option<&dyn Fn(Point3) -> [f64; 2]>,
    faces: &mut Vec<Face>,
) {
    let (n_l, n_u) = (lower.len(), upper.len());
    // Wall winding is clockwise in the chart: negative signed area.
    let winds_right = |f: Face| {
        in_wall.is_none_or(|proj| {
            let [a, b, c] = f.map(|v| proj(points[v]));
            (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]) < 0.0
        })
    };
    let score = |f: Face| {
        let q = quality(points[f[0]], points[f[1]], points[f[2]]);
        if winds_right(f) { q } else { q - 10.0 }
    };
    let by_lower = |i: usize, k: usize| [lower[(i + 1) % n_l], lower[i], upper[k % n_u]];
    let by_upper = |i: usize, k: usize| [upper[k], upper[(k + 1) % n_u], lower[i % n_l]];
    // best[i][k] = (worst quality, total quality) of the best path to (i, k), and the step
    // that got there (true: along the lower loop).
    let w = n_u + 1;
    let mut best = vec![(f64::NEG_INFINITY, 0.0, false); (n_l + 1) * w];
    best[0] = (f64::INFINITY, 0.0, false);
    let better = |a: (f64, f64), b: (f64, f64)| a.0 > b.0 || (a.0 == b.0 && a.1 > b.1);
    for i in 0..=n_l {
        for k in 0..=n_u {
            if i == 0 && k == 0 {
                continue;
            }
            let mut cell = (f64::NEG_INFINITY, 0.0, false);
            if i > 0 {
                let (m, t, _) = best[(i - 1) * w + k];
                let q = score(by_lower(i - 1, k));
                cell = (m.min(q), t + q, true);
            }
            if k > 0 {
                let (m, t, _) = best[i * w + k - 1];
                let q = score(by_upper(i, k - 1));
                let cand = (m.min(q), t + q);
                if better(cand, (cell.0, cell.1)) {
                    cell = (cand.0, cand.1, false);
                }
            }
            best[i * w + k] = cell;
        }
    }
    let mut steps = Vec::with_capacity(n_l + n_u);
    let (mut i, mut k) = (n_l, n_u);
    while i > 0 || k > 0 {
        let along_lower = best[i * w + k].2;
        if along_lower {
            i -= 1;
            steps.push(by_lower(i, k));
        } else {
            k -= 1;
            steps.push(by_upper(i, k));
        }
    }
    faces.extend(steps.into_iter().rev());
}
