//! The clean analytic aorta wall of one synthetic case: a gently curved centerline, a tapering
//! radius with three sinus bulges at the root, and two uneven (oblique, wavy) end cuts.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use crate::mesh::{Point3, vec3};

/// Smallest and largest base (non-sinus) radius any seed can produce, mm.
pub const BASE_RADIUS_RANGE_MM: (f64, f64) = (12.0, 16.0);

/// A non-planar end cut: the arc-length position of the cut as a function of the angle,
/// `u(θ) = offset + tilt cos(θ - tilt_angle) + wave2 sin(2θ + phase2) + wave3 sin(3θ + phase3)`.
///
/// `tilt` makes the cut oblique, the waves make it wavy; all in mm of centerline arc length.
#[derive(Debug, Clone, PartialEq)]
pub struct EndCut {
    pub offset_mm: f64,
    pub tilt_mm: f64,
    pub tilt_angle: f64,
    pub wave2_mm: f64,
    pub phase2: f64,
    pub wave3_mm: f64,
    pub phase3: f64,
}

impl EndCut {
    /// Arc length of the cut at angle `theta` (radians), mm.
    pub fn u_at(&self, theta: f64) -> f64 {
        self.offset_mm
            + self.tilt_mm * (theta - self.tilt_angle).cos()
            + self.wave2_mm * (2.0 * theta + self.phase2).sin()
            + self.wave3_mm * (3.0 * theta + self.phase3).sin()
    }

    /// Bounds `[min, max]` of `u_at` over all angles (a safe over-estimate: offset ± amplitudes).
    pub fn u_bounds(&self) -> (f64, f64) {
        let a = self.tilt_mm.abs() + self.wave2_mm.abs() + self.wave3_mm.abs();
        (self.offset_mm - a, self.offset_mm + a)
    }
}

/// The clean wall `S(u, θ) = c(u) + r(u, θ) (cos θ N(u) + sin θ B(u))` of one case.
///
/// `u` is centerline arc length in mm (0 at the nominal root, `length_mm` at the nominal distal
/// end), `θ` the angle in radians measured from the Frenet normal `N` towards the binormal `B`.
/// The centerline is a helix of small curvature and torsion, rigidly placed so that `c(0)` is the
/// origin and `c'(0) = +z` (root at the bottom, the tube running up +z).
#[derive(Debug, Clone, PartialEq)]
pub struct TubeShape {
    /// Nominal centerline length between the mean root and mean distal cut, mm.
    pub length_mm: f64,
    /// Centerline curvature, 1/mm (its inverse, 120-250 mm, is the bend radius).
    pub curvature: f64,
    /// Centerline torsion, 1/mm.
    pub torsion: f64,
    /// Base radius at mid-length, mm.
    pub radius_mid_mm: f64,
    /// Relative change of the base radius from mid-length to either end (negative: narrows
    /// distally).
    pub taper: f64,
    /// Length of the sinus region from `u = 0` to the sinotubular junction, mm.
    pub sinus_length_mm: f64,
    /// Angles of the three sinus centres (left coronary, right coronary, non-coronary), radians.
    pub sinus_angles: [f64; 3],
    /// Peak relative bulge of each sinus (0.15-0.30: a radius up to 30 % above the base).
    pub sinus_amplitudes: [f64; 3],
    /// von Mises concentration of a sinus lobe around its angle (larger: narrower lobes).
    pub sinus_concentration: f64,
    pub root_cut: EndCut,
    pub distal_cut: EndCut,
    /// Helix radius and pitch parameter (`h(s) = (a cos s/c, a sin s/c, b s/c)`, `c² = a² + b²`).
    helix_a: f64,
    helix_b: f64,
    /// Rows map helix coordinates to the world: `[N(0), B(0), T(0)]`.
    rotation: [Point3; 3],
}

impl TubeShape {
    /// Draws one case's proportions from `rng` (the ranges are the anatomy the brief asks for).
    pub fn sample(rng: &mut ChaCha8Rng) -> Self {
        let length_mm = rng.random_range(70.0..90.0);
        let bend_radius: f64 = rng.random_range(120.0..250.0);
        let curvature = 1.0 / bend_radius;
        let torsion = rng.random_range(-0.002..0.002);
        // Keeps the base radius inside BASE_RADIUS_RANGE_MM: 12.6 * 0.975 > 12, 15.4 * 1.025 < 16.
        let radius_mid_mm = rng.random_range(12.6..15.4);
        let taper = rng.random_range(-0.05..0.05);
        let sinus_length_mm = rng.random_range(15.0..25.0);
        let phi0: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let mut sinus_angles = [0.0; 3];
        let mut sinus_amplitudes = [0.0; 3];
        for k in 0..3 {
            let jitter: f64 = rng.random_range(-0.15..0.15);
            sinus_angles[k] = (phi0 + k as f64 * std::f64::consts::TAU / 3.0 + jitter)
                .rem_euclid(std::f64::consts::TAU);
            sinus_amplitudes[k] = rng.random_range(0.15..0.30);
        }
        let sinus_concentration = rng.random_range(3.5..5.0);
        let root_cut = EndCut {
            offset_mm: 1.5,
            tilt_mm: rng.random_range(0.5..1.5),
            tilt_angle: rng.random_range(0.0..std::f64::consts::TAU),
            wave2_mm: rng.random_range(0.2..0.8),
            phase2: rng.random_range(0.0..std::f64::consts::TAU),
            wave3_mm: rng.random_range(0.0..0.3),
            phase3: rng.random_range(0.0..std::f64::consts::TAU),
        };
        let distal_cut = EndCut {
            offset_mm: 1.5 + length_mm,
            tilt_mm: rng.random_range(1.0..4.0),
            tilt_angle: rng.random_range(0.0..std::f64::consts::TAU),
            wave2_mm: rng.random_range(0.3..1.5),
            phase2: rng.random_range(0.0..std::f64::consts::TAU),
            wave3_mm: rng.random_range(0.0..0.6),
            phase3: rng.random_range(0.0..std::f64::consts::TAU),
        };
        Self::new(
            length_mm,
            curvature,
            torsion,
            radius_mid_mm,
            taper,
            sinus_length_mm,
            sinus_angles,
            sinus_amplitudes,
            sinus_concentration,
            root_cut,
            distal_cut,
        )
    }

    /// A shape from explicit parameters; `curvature` must be positive (the Frenet frame needs it).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        length_mm: f64,
        curvature: f64,
        torsion: f64,
        radius_mid_mm: f64,
        taper: f64,
        sinus_length_mm: f64,
        sinus_angles: [f64; 3],
        sinus_amplitudes: [f64; 3],
        sinus_concentration: f64,
        root_cut: EndCut,
        distal_cut: EndCut,
    ) -> Self {
        // A helix with curvature κ and torsion τ has a = κ/(κ²+τ²), b = τ/(κ²+τ²).
        let k2 = curvature * curvature + torsion * torsion;
        let helix_a = curvature / k2;
        let helix_b = torsion / k2;
        let mut shape = Self {
            length_mm,
            curvature,
            torsion,
            radius_mid_mm,
            taper,
            sinus_length_mm,
            sinus_angles,
            sinus_amplitudes,
            sinus_concentration,
            root_cut,
            distal_cut,
            helix_a,
            helix_b,
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        };
        let [t0, n0, b0] = shape.helix_frame(0.0);
        shape.rotation = [n0, b0, t0];
        shape
    }

    fn helix_c(&self) -> f64 {
        (self.helix_a * self.helix_a + self.helix_b * self.helix_b).sqrt()
    }

    /// Helix point in its own coordinates at arc length `s`.
    fn helix_point(&self, s: f64) -> Point3 {
        let c = self.helix_c();
        let w = s / c;
        [
            self.helix_a * w.cos(),
            self.helix_a * w.sin(),
            self.helix_b * w,
        ]
    }

    /// Frenet frame `[T, N, B]` of the helix in its own coordinates.
    fn helix_frame(&self, s: f64) -> [Point3; 3] {
        let (a, b, c) = (self.helix_a, self.helix_b, self.helix_c());
        let w = s / c;
        let t = [-a * w.sin() / c, a * w.cos() / c, b / c];
        let n = [-w.cos(), -w.sin(), 0.0];
        let bn = [b * w.sin() / c, -b * w.cos() / c, a / c];
        [t, n, bn]
    }

    fn rotate(&self, v: Point3) -> Point3 {
        [
            vec3::dot(self.rotation[0], v),
            vec3::dot(self.rotation[1], v),
            vec3::dot(self.rotation[2], v),
        ]
    }

    /// Centerline point at arc length `u`, mm.
    pub fn centerline(&self, u: f64) -> Point3 {
        self.rotate(vec3::sub(self.helix_point(u), self.helix_point(0.0)))
    }

    /// Frenet frame `[T, N, B]` (unit tangent, normal, binormal) at arc length `u`.
    pub fn frame(&self, u: f64) -> [Point3; 3] {
        let [t, n, b] = self.helix_frame(u);
        [self.rotate(t), self.rotate(n), self.rotate(b)]
    }

    /// Base radius (no sinus bulge) at arc length `u`, mm: linear taper about mid-length.
    pub fn base_radius(&self, u: f64) -> f64 {
        self.radius_mid_mm * (1.0 + self.taper * (u / self.length_mm - 0.5))
    }

    /// Sinus envelope in `[0, 1]` along the centerline: `sin²` over `[-δ, Ls]` with
    /// `δ = Ls / 4`, so the root cut already shows lobes and the sinotubular junction at `Ls`
    /// joins the tube with zero slope.
    pub fn sinus_profile(&self, u: f64) -> f64 {
        let ls = self.sinus_length_mm;
        let delta = 0.25 * ls;
        if u <= -delta || u >= ls {
            return 0.0;
        }
        let x = std::f64::consts::PI * (u + delta) / (ls + delta);
        x.sin().powi(2)
    }

    /// Angular shape of the three lobes at full envelope: `Σ_k a_k exp(κ (cos(θ - θ_k) - 1))`.
    pub fn lobes(&self, theta: f64) -> f64 {
        (0..3)
            .map(|k| {
                self.sinus_amplitudes[k]
                    * (self.sinus_concentration * ((theta - self.sinus_angles[k]).cos() - 1.0))
                        .exp()
            })
            .sum()
    }

    /// Wall radius at `(u, θ)`, mm: base radius times `1 + envelope(u) · lobes(θ)`.
    pub fn radius(&self, u: f64, theta: f64) -> f64 {
        self.base_radius(u) * (1.0 + self.sinus_profile(u) * self.lobes(theta))
    }

    /// Wall point `S(u, θ)`, mm.
    pub fn point(&self, u: f64, theta: f64) -> Point3 {
        let [_, n, b] = self.frame(u);
        let r = self.radius(u, theta);
        let dir = vec3::add(vec3::scale(n, theta.cos()), vec3::scale(b, theta.sin()));
        vec3::add(self.centerline(u), vec3::scale(dir, r))
    }

    /// Partial derivatives `(∂S/∂u, ∂S/∂θ)` by central differences (mm per mm, mm per radian).
    ///
    /// Finite differences rather than a hand derivation: they are only used for local frames
    /// at a few stump and hole centres, where 1e-8 relative error is far below what matters.
    pub fn tangents(&self, u: f64, theta: f64) -> (Point3, Point3) {
        let h = 1e-4;
        let su = vec3::scale(
            vec3::sub(self.point(u + h, theta), self.point(u - h, theta)),
            0.5 / h,
        );
        let st = vec3::scale(
            vec3::sub(self.point(u, theta + h), self.point(u, theta - h)),
            0.5 / h,
        );
        (su, st)
    }

    /// Outward unit normal of the wall at `(u, θ)`: `∂S/∂θ × ∂S/∂u`, normalised.
    pub fn normal(&self, u: f64, theta: f64) -> Point3 {
        let (su, st) = self.tangents(u, theta);
        vec3::normalize(vec3::cross(st, su))
    }

    /// Arc length of the root cut at angle `theta`, mm.
    pub fn root_u(&self, theta: f64) -> f64 {
        self.root_cut.u_at(theta)
    }

    /// Arc length of the distal cut at angle `theta`, mm.
    pub fn distal_u(&self, theta: f64) -> f64 {
        self.distal_cut.u_at(theta)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn sample(seed: u64) -> TubeShape {
        TubeShape::sample(&mut ChaCha8Rng::seed_from_u64(seed))
    }

    #[test]
    fn centerline_starts_at_origin_along_z_with_unit_speed() {
        let s = sample(3);
        assert!(vec3::norm(s.centerline(0.0)) < 1e-12);
        let [t, n, b] = s.frame(0.0);
        assert!(vec3::dist(t, [0.0, 0.0, 1.0]) < 1e-12);
        for u in [0.0, 17.0, 55.0, 90.0] {
            let h = 1e-4;
            let d = vec3::scale(vec3::sub(s.centerline(u + h), s.centerline(u - h)), 0.5 / h);
            assert!((vec3::norm(d) - 1.0).abs() < 1e-7, "arc length parameter");
            let [t, n2, b2] = s.frame(u);
            assert!(vec3::dist(d, t) < 1e-7, "frame tangent is c'(u)");
            assert!(vec3::dot(n2, b2).abs() < 1e-12 && vec3::dot(t, n2).abs() < 1e-12);
            assert!(vec3::dist(vec3::cross(n2, b2), t) < 1e-12, "N x B = T");
        }
        assert!(vec3::dot(n, b).abs() < 1e-12);
    }

    #[test]
    fn centerline_curvature_matches_the_parameter() {
        let s = sample(11);
        let (u, h) = (40.0, 1e-3);
        let dd = vec3::scale(
            vec3::add(
                vec3::sub(s.centerline(u + h), vec3::scale(s.centerline(u), 2.0)),
                s.centerline(u - h),
            ),
            1.0 / (h * h),
        );
        assert!((vec3::norm(dd) - s.curvature).abs() < 1e-5 * s.curvature.max(1.0));
    }

    #[test]
    fn radii_stay_in_range_and_sinuses_end_at_the_junction() {
        for seed in 0..20 {
            let s = sample(seed);
            let (lo, hi) = BASE_RADIUS_RANGE_MM;
            for i in 0..=100 {
                let u = -5.0 + (s.length_mm + 15.0) * i as f64 / 100.0;
                let r = s.base_radius(u);
                assert!((lo..=hi).contains(&r), "seed {seed} u {u}: base radius {r}");
            }
            assert_eq!(s.sinus_profile(s.sinus_length_mm + 0.1), 0.0);
            let peak = (s.sinus_length_mm - 0.25 * s.sinus_length_mm) / 2.0;
            assert!((s.sinus_profile(peak) - 1.0).abs() < 1e-12);
            assert!(s.root_cut.u_bounds().1 < s.sinus_length_mm / 3.0);
            assert!(s.root_cut.u_bounds().0 > -0.25 * s.sinus_length_mm);
        }
    }

    #[test]
    fn lobes_have_three_maxima_at_the_sinus_angles() {
        let s = sample(5);
        let n = 720;
        let vals: Vec<f64> = (0..n)
            .map(|i| s.lobes(i as f64 * std::f64::consts::TAU / n as f64))
            .collect();
        let maxima: Vec<usize> = (0..n)
            .filter(|&i| vals[i] > vals[(i + n - 1) % n] && vals[i] >= vals[(i + 1) % n])
            .collect();
        assert_eq!(maxima.len(), 3, "{maxima:?}");
        for m in maxima {
            let theta = m as f64 * std::f64::consts::TAU / n as f64;
            let near = s.sinus_angles.iter().any(|&a| {
                let d = (theta - a).rem_euclid(std::f64::consts::TAU);
                d.min(std::f64::consts::TAU - d) < 0.1
            });
            assert!(near, "maximum at {theta} is not near a sinus angle");
        }
    }

    #[test]
    fn normal_points_away_from_the_centerline() {
        let s = sample(8);
        for (u, th) in [(5.0, 0.3), (30.0, 2.0), (70.0, 5.5)] {
            let n = s.normal(u, th);
            let out = vec3::sub(s.point(u, th), s.centerline(u));
            assert!(vec3::dot(n, out) > 0.9 * vec3::norm(out));
        }
    }
}
