//! The preprocessing pipeline of SPEC 1.2: raw mesh to aligned, parametrized, fitted B-spline
//! surface. `pipeline.rs` runs the stages; this file holds their options, names and errors.

pub mod pipeline;

pub use pipeline::{
    Decimated, PreprocessReport, Preprocessed, Reference, preprocess, preprocess_from_decimated,
    preprocess_to_decimated,
};

use crate::mesh::align::{AlignError, AlignOptions};
use crate::mesh::decimate::{DecimateError, DecimateOptions};
use crate::mesh::holes::{HoleError, HoleOptions};
use crate::mesh::repair::{RepairError, RepairOptions};
use crate::mesh::smooth::{SmoothError, SmoothOptions};
use crate::mesh::trim::{TrimError, TrimOptions};
use crate::param::{ParamError, ParamOptions, sample::SampleError};
use crate::spline::SplineError;
use crate::spline::fit::FitOptions;

/// Every option of every stage, all defaulted (SPEC 1.2).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct PreprocessOptions {
    pub repair: RepairOptions,
    pub holes: HoleOptions,
    pub trim: TrimOptions,
    pub smooth: SmoothOptions,
    pub decimate: DecimateOptions,
    pub align: AlignOptions,
    pub param: ParamOptions,
    /// Regular sampling grid in the parameter domain [nu, nv] (default 51 x 51).
    pub grid: [usize; 2],
    pub fit: FitOptions,
    /// Keep every stage's mesh in the result (the service stores them for `?stage=`).
    pub keep_meshes: bool,
}

impl Default for PreprocessOptions {
    fn default() -> Self {
        Self {
            repair: RepairOptions::default(),
            holes: HoleOptions::default(),
            trim: TrimOptions::default(),
            smooth: SmoothOptions::default(),
            decimate: DecimateOptions::default(),
            align: AlignOptions::default(),
            param: ParamOptions::default(),
            grid: [51, 51],
            fit: FitOptions::default(),
            keep_meshes: true,
        }
    }
}

/// The stages, in the names the API uses for `?stage=`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    Repaired,
    Filled,
    Trimmed,
    Smoothed,
    Decimated,
    Aligned,
    Parametrization,
    Sampled,
    Fitted,
}

impl Stage {
    pub const ALL: [Stage; 9] = [
        Stage::Repaired,
        Stage::Filled,
        Stage::Trimmed,
        Stage::Smoothed,
        Stage::Decimated,
        Stage::Aligned,
        Stage::Parametrization,
        Stage::Sampled,
        Stage::Fitted,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Repaired => "repaired",
            Stage::Filled => "filled",
            Stage::Trimmed => "trimmed",
            Stage::Smoothed => "smoothed",
            Stage::Decimated => "decimated",
            Stage::Aligned => "aligned",
            Stage::Parametrization => "parametrization",
            Stage::Sampled => "sampled",
            Stage::Fitted => "fitted",
        }
    }

    pub fn from_name(name: &str) -> Option<Stage> {
        Stage::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// One row of the stages table: the paper's Table 1, measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StageRecord {
    pub name: String,
    pub vertices: usize,
    pub faces: usize,
    pub seconds: f64,
}

/// Why preprocessing stopped, by stage; each wraps the stage's own error, which says how to fix.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PreprocessError {
    #[error("repair: {0}")]
    Repair(RepairError),
    #[error("hole filling: {0}")]
    Holes(HoleError),
    #[error("trimming: {0}")]
    Trim(TrimError),
    #[error("smoothing: {0}")]
    Smooth(SmoothError),
    #[error("decimation: {0}")]
    Decimate(DecimateError),
    #[error("alignment: {0}")]
    Align(AlignError),
    #[error("parametrization: {0}")]
    Param(ParamError),
    #[error("sampling: {0}")]
    Sample(SampleError),
    #[error("B-spline fitting: {0}")]
    Fit(SplineError),
    #[error("the mesh is not a tube: {0}")]
    NotATube(String),
    #[error("cancelled")]
    Cancelled,
    #[error("internal error: {0}")]
    Internal(String),
}

impl PreprocessError {
    /// The stage that failed, for job error codes (`preprocess.<stage>`).
    pub fn code(&self) -> &'static str {
        match self {
            PreprocessError::Repair(_) => "repair",
            PreprocessError::Holes(_) => "hole_filling",
            PreprocessError::Trim(_) => "trimming",
            PreprocessError::Smooth(_) => "smoothing",
            PreprocessError::Decimate(_) => "decimation",
            PreprocessError::Align(_) => "alignment",
            PreprocessError::Param(_) => "parametrization",
            PreprocessError::Sample(_) => "sampling",
            PreprocessError::Fit(_) => "fitting",
            PreprocessError::NotATube(_) => "not_a_tube",
            PreprocessError::Cancelled => "cancelled",
            PreprocessError::Internal(_) => "internal",
        }
    }
}
