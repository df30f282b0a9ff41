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
/// Triangle quality (1 equilateral) below which a strip step may take the other candidate.
const SLIVER: f64 = 0.2;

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
        FLARE_RATIO * radius_mm + h_max
    }

    /// Radius of the wall disk the stump replaces at grid spacing `h`, mm.
    pub fn footprint_radius(&self, h: f64) -> f64 {
        Self::reach(self.radius_mm, h)
    }

    /// Radius of the stump's base ring on the wall, a little inside the footprint, mm.
    fn base_ring_radius(&self, h: f64) -> f64 {
        self.footprint_radius(h) - 1.2 * h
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
    let mut lower_angles: Vec<f64> = Vec::with_capacity(boundary.len());
    for &v in boundary {
        let [x, y] = local(points[v]);
        let a = y.atan2(x);
        let unwrapped = lower_angles
            .last()
            .map_or(a, |&prev| prev + wrap_angle(a - prev));
        lower_angles.push(unwrapped);
    }
    let a0 = lower_angles[0];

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
    for ring in 0..n_rings {
        let m = spec.n_around(h, ring);
        let s = ring as f64 / (n_rings - 1) as f64;
        let first = points.len();
        for k in 0..m {
            let phi = a0 + tau * k as f64 / m as f64;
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
        let upper_angles: Vec<f64> = (0..m).map(|k| a0 + tau * k as f64 / m as f64).collect();
        let in_wall: Option<&dyn Fn(Point3) -> [f64; 2]> =
            if ring == 0 { Some(&local) } else { None };
        zip(
            &lower,
            &lower_angles,
            &upper,
            &upper_angles,
            points,
            in_wall,
            faces,
        );
        lower = upper;
        lower_angles = upper_angles;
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
/// chart, angles unwrapped from about the same start): `lower.len() + upper.len()` triangles
/// wound like the wall.
///
/// It advances on whichever loop's next vertex comes first in angle, which keeps the two loops
/// in step; where that triangle would be a sliver (a staircase edge pointing at the centre) or,
/// with `in_wall` (a projection onto the chart plane), wound the wrong way, it takes the other
/// candidate for that one step if that is better shaped.
fn zip(
    lower: &[usize],
    lower_angles: &[f64],
    upper: &[usize],
    upper_angles: &[f64],
    points: &[Point3],
    in_wall: Option<&dyn Fn(Point3) -> [f64; 2]>,
    faces: &mut Vec<Face>,
) {
    let (n_l, n_u) = (lower.len(), upper.len());
    let tau = std::f64::consts::TAU;
    let next_l = |i: usize| {
        lower_angles
            .get(i + 1)
            .copied()
            .unwrap_or(lower_angles[0] + tau)
    };
    let next_u = |k: usize| {
        upper_angles
            .get(k + 1)
            .copied()
            .unwrap_or(upper_angles[0] + tau)
    };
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
    let (mut i, mut k) = (0, 0);
    while i < n_l || k < n_u {
        let by_lower = [lower[(i + 1) % n_l], lower[i % n_l], upper[k % n_u]];
        let by_upper = [upper[k % n_u], upper[(k + 1) % n_u], lower[i % n_l]];
        let mut advance_lower = k == n_u || (i < n_l && next_l(i) <= next_u(k));
        if i < n_l && k < n_u {
            let (pref, alt) = if advance_lower {
                (by_lower, by_upper)
            } else {
                (by_upper, by_lower)
            };
            let (sp, sa) = (score(pref), score(alt));
            // Only a near tie in angle may be overruled, and only by a decent triangle: the
            // loops then never drift more than half a step apart.
            let step = tau / n_u.min(n_l) as f64;
            let near_tie = (next_l(i) - next_u(k)).abs() < step;
            if near_tie && sp < SLIVER && sa >= SLIVER {
                advance_lower = !advance_lower;
            }
        }
        if advance_lower {
            faces.push(by_lower);
            i += 1;
        } else {
            faces.push(by_upper);
            k += 1;
        }
    }
}
