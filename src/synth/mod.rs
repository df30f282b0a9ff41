//! Synthetic raw aortas for tests and benchmarks (SPEC 5): an open, gently curved tube with three
//! sinus bulges, two coronary stumps, small holes, noise and uneven ends, deterministic per seed.
//!
//! `generate` builds a case with its ground truth; `corrupt` damages any mesh the way a poor
//! scan would (missing patches, noise, a ragged end), for fitting tests.

mod corrupt;
mod footprint;
mod generate;
mod grid;
mod noise;
mod options;
mod placement;
pub mod shape;
mod stump;
mod truth;

pub use corrupt::corrupt;
pub use generate::generate;
pub use noise::vertex_normals;
pub use options::{CorruptOptions, MAX_HOLES, MAX_NOISE_MM, SynthOptions, TARGET_FACES_RANGE};
pub use shape::{EndCut, TubeShape};
pub use truth::{CenterlineSample, HoleTruth, StumpTruth, SynthAorta, SynthReport, SynthTruth};

/// Why a synthetic case could not be made or a mesh not corrupted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SynthError {
    #[error("target_faces {given} is outside {min}..={max}; pick a face count in that range")]
    TargetFacesOutOfRange {
        given: usize,
        min: usize,
        max: usize,
    },
    #[error("noise {given} mm is not in 0..={max} mm; use a smaller standard deviation")]
    NoiseOutOfRange { given: f64, max: f64 },
    #[error("{given} holes asked, at most {max} fit; ask for fewer")]
    TooManyHoles { given: usize, max: usize },
    #[error(
        "only {placed} of {asked} holes found room away from the ends and stumps; ask for fewer"
    )]
    NoRoomForHoles { placed: usize, asked: usize },
    #[error("drop_share {given} is not in 0..=0.9; give the share of area to remove")]
    DropShareOutOfRange { given: f64 },
    #[error("drop_share is positive but n_patches is 0; ask for at least one patch")]
    NoPatches,
    #[error(
        "end cut depth {depth_mm} mm / wave {wave_mm} mm: the depth must be positive, the wave not negative"
    )]
    BadEndCut { depth_mm: f64, wave_mm: f64 },
    #[error("corruption removed every face; lower drop_share or cut_depth_mm")]
    NothingLeft,
    #[error("internal layout failure ({what}); please report the seed and options")]
    Layout { what: &'static str },
}

#[cfg(test)]
mod invariants;
