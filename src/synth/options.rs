//! What a synthetic case should contain (`SynthOptions`) and how a corruption should damage a
//! mesh (`CorruptOptions`), with their defaults and checks.

use super::SynthError;

/// Smallest and largest `target_faces` the layout can honour within 5 %.
pub const TARGET_FACES_RANGE: (usize, usize) = (10_000, 4_000_000);
/// Most holes the wall can take away from the ends and the stumps.
pub const MAX_HOLES: usize = 12;
/// Largest normal noise, mm: more than this folds the ~0.5 mm triangles of the default size.
pub const MAX_NOISE_MM: f64 = 1.0;

/// Options of `generate`; `Default` gives the paper's raw size with two stumps and three holes.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthOptions {
    /// Seeds every random choice (ChaCha8); the same seed gives the identical mesh.
    pub seed: u64,
    /// Face count of the raw mesh to aim at (met within 5 %).
    pub target_faces: usize,
    /// Standard deviation of the Gaussian displacement along the vertex normal, mm (0: none).
    /// No face flips while it stays below about a third of the grid spacing
    /// (`SynthReport::spacing_mm`, 0.45 mm at the default size); beyond, the thin stumps fold.
    pub noise_mm: f64,
    /// Number of small holes punched into the wall (each 2-4 mm across).
    pub n_holes: usize,
    /// Whether the left and right coronary sinuses carry a cut-off coronary stump.
    pub coronary_stumps: bool,
}

impl Default for SynthOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            target_faces: 70_000,
            noise_mm: 0.1,
            n_holes: 3,
            coronary_stumps: true,
        }
    }
}

impl SynthOptions {
    /// The defaults with another seed.
    pub fn with_seed(seed: u64) -> Self {
        Self {
            seed,
            ..Self::default()
        }
    }

    pub(crate) fn validate(&self) -> Result<(), SynthError> {
        let (min, max) = TARGET_FACES_RANGE;
        if !(min..=max).contains(&self.target_faces) {
            return Err(SynthError::TargetFacesOutOfRange {
                given: self.target_faces,
                min,
                max,
            });
        }
        check_noise(self.noise_mm)?;
        if self.n_holes > MAX_HOLES {
            return Err(SynthError::TooManyHoles {
                given: self.n_holes,
                max: MAX_HOLES,
            });
        }
        Ok(())
    }
}

/// Options of `corrupt`: damage a clean or raw mesh the way a poor scan would.
#[derive(Debug, Clone, PartialEq)]
pub struct CorruptOptions {
    pub seed: u64,
    /// Share of the surface area to remove, in `[0, 0.9]`.
    pub drop_share: f64,
    /// Number of patches the removed area is split into (at least 1 when `drop_share > 0`).
    pub n_patches: usize,
    /// Standard deviation of the Gaussian displacement along the vertex normal, mm.
    pub noise_mm: f64,
    /// Whether to cut one end (chosen by the seed) along a wavy, oblique line.
    pub cut_end: bool,
    /// Mean depth of the end cut from the mesh's extreme along its long axis, mm.
    pub cut_depth_mm: f64,
    /// Amplitude of the cut's waviness and obliquity, mm.
    pub cut_wave_mm: f64,
}

impl Default for CorruptOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            drop_share: 0.1,
            n_patches: 4,
            noise_mm: 0.1,
            cut_end: true,
            cut_depth_mm: 6.0,
            cut_wave_mm: 2.0,
        }
    }
}

impl CorruptOptions {
    pub(crate) fn validate(&self) -> Result<(), SynthError> {
        if !(0.0..=0.9).contains(&self.drop_share) {
            return Err(SynthError::DropShareOutOfRange {
                given: self.drop_share,
            });
        }
        if self.drop_share > 0.0 && self.n_patches == 0 {
            return Err(SynthError::NoPatches);
        }
        check_noise(self.noise_mm)?;
        if self.cut_end
            && !(self.cut_depth_mm.is_finite()
                && self.cut_wave_mm.is_finite()
                && self.cut_depth_mm > 0.0
                && self.cut_wave_mm >= 0.0)
        {
            return Err(SynthError::BadEndCut {
                depth_mm: self.cut_depth_mm,
                wave_mm: self.cut_wave_mm,
            });
        }
        Ok(())
    }
}

fn check_noise(noise_mm: f64) -> Result<(), SynthError> {
    if !(noise_mm.is_finite() && (0.0..=MAX_NOISE_MM).contains(&noise_mm)) {
        return Err(SynthError::NoiseOutOfRange {
            given: noise_mm,
            max: MAX_NOISE_MM,
        });
    }
    Ok(())
}
