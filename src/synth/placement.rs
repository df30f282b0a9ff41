//! Where the coronary stumps and the holes go: drawn per seed, kept apart from each other and
//! from the uneven ends so that every footprint closes into its own boundary loop.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::SynthError;
use super::shape::TubeShape;
use super::stump::StumpSpec;
use crate::mesh::vec3;

/// Largest grid spacing any allowed `target_faces` gives, mm; margins are sized for it so the
/// placement does not depend on the resolution.
pub(crate) const H_MAX_MM: f64 = 1.4;
/// Gap kept between footprints and from the ends, mm (beyond the footprint radii).
const GAP_MM: f64 = 2.0 * H_MAX_MM + 1.0;
const HOLE_TRIES: usize = 1000;

/// A hole in the wall: a disk of `radius_mm` around `(u_c, θ_c)`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct HoleSpec {
    pub u_c: f64,
    pub theta_c: f64,
    pub radius_mm: f64,
}

/// Stumps on the left (0) and right (1) coronary sinuses.
pub(crate) fn place_stumps(rng: &mut ChaCha8Rng, shape: &TubeShape) -> Vec<StumpSpec> {
    (0..2)
        .map(|sinus| StumpSpec::sample(rng, shape, sinus, H_MAX_MM))
        .collect()
}

/// `n_holes` holes 2-4 mm across, away from the ends, the stumps and each other.
pub(crate) fn place_holes(
    rng: &mut ChaCha8Rng,
    shape: &TubeShape,
    stumps: &[StumpSpec],
    n_holes: usize,
) -> Result<Vec<HoleSpec>, SynthError> {
    let root_max = shape.root_cut.u_bounds().1;
    let distal_min = shape.distal_cut.u_bounds().0;
    let stump_centres: Vec<_> = stumps
        .iter()
        .map(|s| (shape.point(s.u_c, s.theta_c), s.footprint_radius(H_MAX_MM)))
        .collect();
    let mut holes: Vec<HoleSpec> = Vec::with_capacity(n_holes);
    let mut centres = Vec::with_capacity(n_holes);
    for _ in 0..n_holes {
        let radius_mm: f64 = rng.random_range(1.0..2.0);
        let (lo, hi) = (
            root_max + radius_mm + GAP_MM,
            distal_min - radius_mm - GAP_MM,
        );
        let mut placed = false;
        for _ in 0..HOLE_TRIES {
            let u_c = rng.random_range(lo..hi);
            let theta_c = rng.random_range(0.0..std::f64::consts::TAU);
            let p = shape.point(u_c, theta_c);
            let clear_of_stumps = stump_centres
                .iter()
                .all(|&(q, r)| vec3::dist(p, q) > radius_mm + r + GAP_MM);
            let clear_of_holes = centres
                .iter()
                .zip(&holes)
                .all(|(&q, hole)| vec3::dist(p, q) > radius_mm + hole.radius_mm + GAP_MM);
            if clear_of_stumps && clear_of_holes {
                holes.push(HoleSpec {
                    u_c,
                    theta_c,
                    radius_mm,
                });
                centres.push(p);
                placed = true;
                break;
            }
        }
        if !placed {
            return Err(SynthError::NoRoomForHoles {
                placed: holes.len(),
                asked: n_holes,
            });
        }
    }
    Ok(holes)
}
