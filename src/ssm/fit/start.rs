//! Candidate starting poses of a fit: the scan's principal axes onto the mean's, every proper
//! flip, and (when the scan is longer than the model) slid to either end and the middle.

use nalgebra::{Matrix3, Vector3};

use crate::mesh::Point3;
use crate::mesh::align::{Similarity, principal_axes};
use crate::mesh::vec3::{dot, sub};

/// The four proper sign patterns of the principal axes: every way two frames can agree.
const FLIPS: [[f64; 3]; 4] = [
    [1.0, 1.0, 1.0],
    [1.0, -1.0, -1.0],
    [-1.0, 1.0, -1.0],
    [-1.0, -1.0, 1.0],
];

/// Extent (mm) of `points` along `axis` through `c`: (min, max).
fn extent(points: &[Point3], c: Point3, axis: Vector3<f64>) -> (f64, f64) {
    let a = [axis[0], axis[1], axis[2]];
    points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            let s = dot(sub(*p, c), a);
            (lo.min(s), hi.max(s))
        })
}

/// Scan -> model similarities to try. The scale is the ratio of the spreads across the main
/// axis (a scan longer than the model shares its girth, not its length), or 1 without scale.
pub(super) fn candidates(scan: &[Point3], mean: &[Point3], allow_scale: bool) -> Vec<Similarity> {
    let (cs, axes_s, var_s) = principal_axes(scan);
    let (cm, axes_m, var_m) = principal_axes(mean);
    let s0 = if allow_scale {
        let r = ((var_m[1] + var_m[2]) / (var_s[1] + var_s[2]).max(1e-300)).sqrt();
        if r.is_finite() {
            r.clamp(0.5, 2.0)
        } else {
            1.0
        }
    } else {
        1.0
    };
    let axis_m: Vector3<f64> = axes_m.column(0).into_owned();
    let (slo, shi) = extent(scan, cs, axes_s.column(0).into_owned());
    let (mlo, mhi) = extent(mean, cm, axis_m);
    let spare = 0.5 * (s0 * (shi - slo) - (mhi - mlo));
    // Slides of the model along the scan: only worth trying when the scan is clearly longer.
    let slides: Vec<f64> = if spare > 0.05 * (mhi - mlo) {
        vec![0.0, -spare, spare]
    } else {
        vec![0.0]
    };
    let mut out = Vec::with_capacity(FLIPS.len() * slides.len());
    for f in FLIPS {
        let r: Matrix3<f64> =
            axes_m * Matrix3::from_diagonal(&Vector3::from(f)) * axes_s.transpose();
        for &slide in &slides {
            let t = Vector3::from(cm) + axis_m * slide - r * Vector3::from(cs) * s0;
            out.push(Similarity {
                rotation: std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)])),
                translation: [t[0], t[1], t[2]],
                scale: s0,
            });
        }
    }
    out
}
