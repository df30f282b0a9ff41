//! Training a shape model from raw meshes (SPEC 1.3): preprocess every mesh (the stages before
//! alignment of all side by side, then the reference's alignment and the rest, then the others'
//! aligned to it, in parallel and deterministic), take landmarks on a regular grid,
//! optionally optimize the correspondence, then PCA and a `ShapeModel` with a report of what was
//! done. Pure domain: no I/O; progress and cancellation through a callback.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::correspond::{CorrespondenceReport, optimize_correspondence};
use super::evaluate::{EvaluateOptions, ModelEvaluation, evaluate_on, prepare};
use super::landmarks::LandmarkGrid;
use super::model::{ModelError, ShapeModel};
use super::optimize::{OptimizeOptions, OptimizeStatus};
use super::pca::{PcaError, Weighting};
use super::reparam::{Reparam, ReparamOptions};
use crate::mesh::{Mesh, Point3};
use crate::preprocess::{
    self, Decimated, PreprocessError, PreprocessOptions, Preprocessed, Reference, Stage,
};
use crate::spline::BSplineSurface;

/// How landmarks are put into correspondence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Minimum description length over the reparameterizations D_i (eq. 14).
    Mdl,
    /// The identity: landmark l of every shape at the same parameter u_l.
    None,
}

/// Correspondence options (SPEC 2), all defaulted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CorrespondenceOptions {
    pub method: Method,
    /// Coefficients of D_i per direction (eq. 13).
    pub reparam_control: usize,
    /// Degree of D_i per direction.
    pub reparam_degree: usize,
    /// Landmarks per direction: a `landmarks x landmarks` grid of parameters.
    pub landmarks: usize,
    /// Stop when |DL_k - DL_(k-1)| / DL_0 falls below this.
    pub tolerance: f64,
    /// Iteration cap (default 2,000).
    pub max_iterations: usize,
    /// Wall-clock budget of the optimization in seconds (default none); a run that spends it
    /// records `convergence: time_budget`.
    pub time_budget_seconds: Option<f64>,
    /// Covariance weighting: `area` (eq. 4, the default guard against landmark crowding) or
    /// `uniform` (eq. 5).
    pub weighting: Weighting,
}

impl Default for CorrespondenceOptions {
    fn default() -> Self {
        Self {
            method: Method::Mdl,
            reparam_control: 12,
            reparam_degree: 2,
            landmarks: 51,
            tolerance: 1e-6,
            max_iterations: 2000,
            time_budget_seconds: None,
            weighting: Weighting::Area,
        }
    }
}

/// Evaluation options (SPEC 2 `evaluation` of `POST /v1/models`), all defaulted; recorded
/// with the request in the provenance, and the values used in the model's `evaluation`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvaluationRequest {
    /// Seeded random model samples behind specificity (default 100).
    pub specificity_samples: usize,
    /// Every `landmark_stride`-th landmark enters the distances; default (none) keeps about
    /// 400 landmarks spread over every row and column of the grid.
    pub landmark_stride: Option<usize>,
    /// Mode counts evaluated: 1..=min(n_S - 1, max_modes) (default 10).
    pub max_modes: usize,
    /// Leave-out scheme of generalization: every shape in turn up to this many shapes
    /// (default 50), beyond it this many evenly spaced shapes, each against the exact model of
    /// all the others.
    pub max_left_out: usize,
    /// Specificity's nearest training surface: searched among every shape up to this many
    /// (default 100), beyond it among this many nearest by landmark distance.
    pub nearest_candidates: usize,
}

impl Default for EvaluationRequest {
    fn default() -> Self {
        Self {
            specificity_samples: SPECIFICITY_SAMPLES,
            landmark_stride: None,
            max_modes: MAX_EVAL_MODES,
            max_left_out: MAX_LEFT_OUT,
            nearest_candidates: NEAREST_CANDIDATES,
        }
    }
}

impl EvaluationRequest {
    /// Checks the options before any work (the API answers 400 with the message).
    pub fn validate(&self, landmarks: usize) -> Result<(), TrainError> {
        let bad = |m: String| Err(TrainError::BadOptions(m));
        if !(1..=10_000).contains(&self.specificity_samples) {
            return bad(format!(
                "evaluation.specificity_samples must be 1..=10000, not {}",
                self.specificity_samples
            ));
        }
        let np = landmarks * landmarks;
        if let Some(s) = self.landmark_stride
            && !(1..=np).contains(&s)
        {
            return bad(format!(
                "evaluation.landmark_stride must be 1..={np} (the landmarks), not {s}"
            ));
        }
        if !(1..=100).contains(&self.max_modes) {
            return bad(format!(
                "evaluation.max_modes must be 1..=100, not {}",
                self.max_modes
            ));
        }
        if !(1..=100_000).contains(&self.max_left_out) {
            return bad(format!(
                "evaluation.max_left_out must be 1..=100000, not {}",
                self.max_left_out
            ));
        }
        if !(1..=100_000).contains(&self.nearest_candidates) {
            return bad(format!(
                "evaluation.nearest_candidates must be 1..=100000, not {}",
                self.nearest_candidates
            ));
        }
        Ok(())
    }
}

/// Everything `train` needs besides the meshes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainOptions {
    pub preprocess: PreprocessOptions,
    pub correspondence: CorrespondenceOptions,
    pub evaluation: EvaluationRequest,
    /// Index of the reference mesh (aligned to nothing; every other mesh is aligned to it).
    pub reference: usize,
}

/// Why training failed; each variant says what to change.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("{0} shapes given; a model needs at least 3")]
    TooFewShapes(usize),
    #[error("reference index {index} is outside the {n} meshes")]
    BadReference { index: usize, n: usize },
    #[error("bad correspondence option: {0}")]
    BadOptions(String),
    #[error("preprocessing mesh {index} failed: {source}")]
    Preprocess {
        index: usize,
        #[source]
        source: PreprocessError,
    },
    #[error(
        "correspondence method `mdl` is not available in this build yet; use `none` (the identity correspondence)"
    )]
    MdlUnavailable,
    #[error("the correspondence optimization failed: {0}")]
    Correspondence(String),
    #[error("the model evaluation failed: {0}")]
    Evaluate(String),
    #[error(transparent)]
    Pca(#[from] PcaError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("cancelled")]
    Cancelled,
}

impl TrainError {
    /// A stable machine-readable code.
    pub fn code(&self) -> String {
        match self {
            TrainError::TooFewShapes(_) => "too_few_shapes".into(),
            TrainError::BadReference { .. } => "bad_reference".into(),
            TrainError::BadOptions(_) => "bad_options".into(),
            TrainError::Preprocess { source, .. } => format!("preprocess.{}", source.code()),
            TrainError::MdlUnavailable => "mdl_unavailable".into(),
            TrainError::Correspondence(_) => "correspondence".into(),
            TrainError::Evaluate(_) => "evaluate".into(),
            TrainError::Pca(_) => "pca".into(),
            TrainError::Model(_) => "model".into(),
            TrainError::Cancelled => "cancelled".into(),
        }
    }
}

/// The DL record of a run (eqs. 10-11); for `none` one value, initial = final.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DlRecord {
    pub initial: f64,
    #[serde(rename = "final")]
    pub final_: f64,
    pub iterations: usize,
    /// DL after every iteration, the initial value first.
    pub history: Vec<f64>,
    /// How the run ended (absent in models trained before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub convergence: Option<Convergence>,
}

/// How the correspondence run ended (SPEC 2 `description_length.convergence`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Convergence {
    /// The relative DL change fell below the tolerance in the last barrier stage, or no
    /// descent step was left (the gradient vanishes to rounding), or `method: none`.
    Converged,
    /// The iteration cap ended the run.
    IterationCap,
    /// The wall-clock budget ended the run.
    TimeBudget,
}

impl Convergence {
    pub fn from_status(s: OptimizeStatus) -> Self {
        match s {
            OptimizeStatus::Converged | OptimizeStatus::Stalled | OptimizeStatus::Cancelled => {
                Convergence::Converged
            }
            OptimizeStatus::MaxIterations => Convergence::IterationCap,
            OptimizeStatus::TimeBudget => Convergence::TimeBudget,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Convergence::Converged => "converged",
            Convergence::IterationCap => "iteration_cap",
            Convergence::TimeBudget => "time_budget",
        }
    }
}

impl DlRecord {
    /// The run's ending in words, for the API and the CLI report.
    pub fn convergence_message(&self) -> Option<String> {
        let c = self.convergence?;
        let it = self.iterations;
        let last = match self.history.as_slice() {
            [.., a, b] if self.initial != 0.0 => Some((a - b).abs() / self.initial.abs()),
            _ => None,
        };
        let still = last.map_or(String::new(), |r| {
            format!("; the last iteration still changed DL by {r:.1e} of its initial value")
        });
        Some(match c {
            Convergence::Converged => format!(
                "converged after {it} iterations: DL {:.6} -> {:.6}",
                self.initial, self.final_
            ),
            Convergence::IterationCap => format!(
                "not converged: stopped at the iteration cap after {it} iterations{still}; \
                 raise max_iterations to go on"
            ),
            Convergence::TimeBudget => format!(
                "not converged: stopped by the time budget after {it} iterations{still}; \
                 raise time_budget_seconds to go on"
            ),
        })
    }
}

/// One stage's wall time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    pub stage: String,
    pub seconds: f64,
}

/// Per shape: how well its surface fits its mesh (mm).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeFit {
    pub fit_rms_mm: f64,
    pub fit_max_mm: f64,
}

/// What training did and measured (the model itself is in [`Trained::model`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    pub n_shapes: usize,
    pub reference: usize,
    /// Fixed from the initial landmarks, so DL values of one run compare (eq. 11).
    pub lambda_cut: f64,
    pub description_length: DlRecord,
    /// Smallest Jacobian determinant of each D_i (1 for the identity).
    pub min_jacobian: Vec<f64>,
    pub shapes: Vec<ShapeFit>,
    pub timings: Vec<Timing>,
    pub evaluation: Evaluation,
    /// The correspondence run: status, lambda_cut, the det J certificate of each D_i,
    /// evaluations, the optimizer's record.
    pub correspondence: CorrespondenceReport,
}

/// A trained model with its report.
#[derive(Debug, Clone)]
pub struct Trained {
    pub model: ShapeModel,
    /// The preprocessed, aligned training surfaces.
    pub surfaces: Vec<BSplineSurface>,
    /// The final `D_i` of every shape.
    pub reparams: Vec<Reparam>,
    /// The landmarks of every shape as used for the PCA (n_S x n_P, mm): for evaluation.
    pub landmarks: Vec<Vec<Point3>>,
    pub report: TrainReport,
}

/// Progress sink: (stage, fraction 0..1) -> keep going? Shared by the parallel preprocessing.
pub type TrainProgress<'a> = dyn Fn(&str, f64) -> bool + Sync + 'a;

/// Whether `Method::Mdl` is implemented in this build (the API refuses it early when not).
pub const MDL_AVAILABLE: bool = true;

/// Checks the options before any work (the API calls this too, to answer 400 early).
pub fn validate(options: &CorrespondenceOptions) -> Result<(), TrainError> {
    let o = options;
    let bad = |m: String| Err(TrainError::BadOptions(m));
    if !(3..=401).contains(&o.landmarks) {
        return bad(format!("landmarks must be 3..=401, not {}", o.landmarks));
    }
    if !(1..=5).contains(&o.reparam_degree) {
        return bad(format!(
            "reparam_degree must be 1..=5, not {}",
            o.reparam_degree
        ));
    }
    if o.reparam_control <= o.reparam_degree || o.reparam_control > 64 {
        return bad(format!(
            "reparam_control must exceed reparam_degree ({}) and be at most 64, not {}",
            o.reparam_degree, o.reparam_control
        ));
    }
    if !(o.tolerance.is_finite() && o.tolerance > 0.0) {
        return bad(format!("tolerance must be positive, not {}", o.tolerance));
    }
    if let Some(b) = o.time_budget_seconds
        && !(b.is_finite() && b > 0.0)
    {
        return bad(format!(
            "time_budget_seconds must be a positive number of seconds, not {b}"
        ));
    }
    if o.max_iterations > 100_000 {
        return bad(format!(
            "max_iterations must be at most 100000, not {}",
            o.max_iterations
        ));
    }
    Ok(())
}

/// Trains a model from raw meshes (mm). Deterministic: each mesh is preprocessed on its own and
/// the results kept in input order, so the thread count cannot change the model.
pub fn train(
    meshes: &[Mesh],
    options: &TrainOptions,
    progress: &TrainProgress<'_>,
) -> Result<Trained, TrainError> {
    let n = meshes.len();
    if n < 3 {
        return Err(TrainError::TooFewShapes(n));
    }
    if options.reference >= n {
        return Err(TrainError::BadReference {
            index: options.reference,
            n,
        });
    }
    validate(&options.correspondence)?;
    options
        .evaluation
        .validate(options.correspondence.landmarks)?;
    let mut timings = Vec::new();

    // Every mesh's first half (repair to decimation) side by side, the reference's among them:
    // none of it depends on the reference. Then the reference's second half alone (everything
    // else aligns to its aligned mesh and takes its seed), then the others' side by side.
    let t = Instant::now();
    let r = options.reference;
    // Each shape's own fraction of its chain (f64 bits); the preprocessing's progress is their
    // mean, whichever half of which shape is running.
    let fractions: Vec<AtomicU64> = (0..n).map(|_| AtomicU64::new(0)).collect();
    let step = |i: usize, stage: Stage, f: f64| {
        fractions[i].store(f.to_bits(), Ordering::Relaxed);
        let shapes: f64 = fractions
            .iter()
            .map(|x| f64::from_bits(x.load(Ordering::Relaxed)))
            .sum();
        progress(
            &format!("preprocess.{}", stage.name()),
            0.8 * shapes / n as f64,
        )
    };
    let mut ref_options = options.preprocess.clone();
    // The aligned mesh is the reference geometry, so the reference run must keep it.
    ref_options.keep_meshes = true;
    let mut others_options = options.preprocess.clone();
    // Stage meshes are not needed for training; dropping them saves memory per shape.
    others_options.keep_meshes = false;
    let options_of = |i: usize| {
        if i == r {
            &ref_options
        } else {
            &others_options
        }
    };
    let mut firsts: Vec<Option<Result<Decimated, TrainError>>> = (0..n)
        .into_par_iter()
        .map(|i| {
            Some(
                preprocess::preprocess_to_decimated(&meshes[i], options_of(i), &mut |s, f| {
                    step(i, s, f)
                })
                .map_err(|e| train_error(i, e)),
            )
        })
        .collect();
    let reference_first = firsts[r].take().expect("every mesh has a first half")?;
    let reference_pre =
        preprocess::preprocess_from_decimated(reference_first, None, &ref_options, &mut |s, f| {
            step(r, s, f)
        })
        .map_err(|e| train_error(r, e))?;
    let reference = Reference::of(&reference_pre).ok_or_else(|| TrainError::Preprocess {
        index: r,
        source: PreprocessError::Internal("the aligned mesh was not kept".into()),
    })?;
    let others: Vec<(usize, Result<Preprocessed, TrainError>)> = firsts
        .into_par_iter()
        .enumerate()
        .filter(|(i, _)| *i != r)
        .map(|(i, first)| {
            let out = first
                .expect("every mesh has a first half")
                .and_then(|first| {
                    preprocess::preprocess_from_decimated(
                        first,
                        Some(&reference),
                        &others_options,
                        &mut |s, f| step(i, s, f),
                    )
                    .map_err(|e| train_error(i, e))
                });
            (i, out)
        })
        .collect();
    let mut surfaces: Vec<Option<Preprocessed>> = (0..n).map(|_| None).collect();
    surfaces[r] = Some(reference_pre);
    // The first failure in input order, so the error too is deterministic.
    for (i, out) in others {
        surfaces[i] = Some(out?);
    }
    let surfaces: Vec<Preprocessed> = surfaces.into_iter().flatten().collect();
    timings.push(Timing {
        stage: "preprocess".into(),
        seconds: t.elapsed().as_secs_f64(),
    });
    if !progress("landmarks", 0.8) {
        return Err(TrainError::Cancelled);
    }

    let shapes: Vec<BSplineSurface> = surfaces.iter().map(|s| s.surface.clone()).collect();
    let fits = surfaces
        .iter()
        .map(|s| ShapeFit {
            fit_rms_mm: s.report.surface_to_mesh.rms,
            fit_max_mm: s.report.surface_to_mesh.max,
        })
        .collect();
    train_surfaces(shapes, fits, timings, options, progress)
}

/// The part of [`train`] after preprocessing: correspondence, PCA and evaluation of the
/// preprocessed, aligned `surfaces` (shape `options.reference` the reference), with each one's
/// fit to its mesh and the timings so far. A training fanned out over a worker pool
/// preprocesses the meshes in separate jobs and calls this, so the model is the one `train`
/// makes in one process.
pub fn train_surfaces(
    surfaces: Vec<BSplineSurface>,
    fits: Vec<ShapeFit>,
    mut timings: Vec<Timing>,
    options: &TrainOptions,
    progress: &TrainProgress<'_>,
) -> Result<Trained, TrainError> {
    let n = surfaces.len();
    let r = options.reference;
    let run = build_model_with(
        surfaces,
        r,
        &options.correspondence,
        &options.evaluation,
        progress,
    )?;
    progress("done", 1.0);
    timings.extend(run.timings.iter().cloned());
    let report = TrainReport {
        n_shapes: n,
        reference: r,
        lambda_cut: run.correspondence.lambda_cut,
        description_length: run.description_length.clone(),
        min_jacobian: run.min_jacobian.clone(),
        shapes: fits,
        timings,
        evaluation: run.evaluation.clone(),
        correspondence: run.correspondence.clone(),
    };
    Ok(Trained {
        model: run.model,
        surfaces: run.surfaces,
        reparams: run.reparams,
        landmarks: run.landmarks,
        report,
    })
}

/// A model built from preprocessed surfaces: what [`build_model`] returns.
#[derive(Debug, Clone)]
pub struct ModelRun {
    pub model: ShapeModel,
    /// The training surfaces (aligned), as given.
    pub surfaces: Vec<BSplineSurface>,
    /// `D_i` per shape (identity for the reference, and for all under `none`).
    pub reparams: Vec<Reparam>,
    /// The identity landmarks `S_i(u_l)` (n_S x n_P, mm).
    pub initial_landmarks: Vec<Vec<Point3>>,
    /// The landmarks of the model, `S_i(D_i(u_l))`.
    pub landmarks: Vec<Vec<Point3>>,
    pub description_length: DlRecord,
    /// Certified lower bound of det J per shape.
    pub min_jacobian: Vec<f64>,
    pub evaluation: Evaluation,
    pub correspondence: CorrespondenceReport,
    pub timings: Vec<Timing>,
}

/// Correspondence, PCA and evaluation of already preprocessed, aligned `surfaces` with shape
/// `reference` fixed (training after preprocessing; the cohort tests call it directly).
/// Progress runs 0.8..0.93 of the training job; `false` from `progress` cancels.
pub fn build_model(
    surfaces: Vec<BSplineSurface>,
    reference: usize,
    c: &CorrespondenceOptions,
    progress: &TrainProgress<'_>,
) -> Result<ModelRun, TrainError> {
    build_model_with(
        surfaces,
        reference,
        c,
        &EvaluationRequest::default(),
        progress,
    )
}

/// [`build_model`] with the evaluation options `e`.
pub fn build_model_with(
    surfaces: Vec<BSplineSurface>,
    reference: usize,
    c: &CorrespondenceOptions,
    e: &EvaluationRequest,
    progress: &TrainProgress<'_>,
) -> Result<ModelRun, TrainError> {
    e.validate(c.landmarks)?;
    let n = surfaces.len();
    if n < 3 {
        return Err(TrainError::TooFewShapes(n));
    }
    if reference >= n {
        return Err(TrainError::BadReference {
            index: reference,
            n,
        });
    }
    validate(c)?;
    let mut timings = Vec::new();
    let grid = [c.landmarks, c.landmarks];
    // The correspondence: the identity (`none`), or the MDL optimization of the D_i (eq. 14)
    // started from it. Both go through `optimize_correspondence`, so the weighting, lambda_cut
    // (fixed from the identity landmarks) and the det J certificates are the same code.
    let t = Instant::now();
    let copts = correspondence_options(c, grid);
    let mut callbacks = MdlCallbacks {
        progress,
        max: c.max_iterations.max(1),
        cancelled: false,
    };
    let (result, rep) = optimize_correspondence(&surfaces, reference, &copts, &mut callbacks)
        .map_err(|e| TrainError::Correspondence(e.to_string()))?;
    if callbacks.cancelled {
        return Err(TrainError::Cancelled);
    }
    let d = &rep.description_length;
    let description_length = DlRecord {
        initial: d.initial,
        final_: d.final_,
        iterations: d.iterations,
        history: d.history.clone(),
        convergence: Some(Convergence::from_status(rep.status)),
    };
    // The certified lower bound per shape; a map that is exactly the identity (the reference,
    // every shape under `none`) has det J = 1 everywhere, which its Bernstein coefficients
    // only reproduce up to rounding.
    let layout =
        Reparam::identity(&copts.reparam).map_err(|e| TrainError::BadOptions(e.to_string()))?;
    let min_jacobian: Vec<f64> = rep
        .min_jacobian
        .iter()
        .zip(&result.reparams)
        .map(|(j, d)| if *d == layout { 1.0 } else { j.lower_bound })
        .collect();
    let model = ShapeModel::from_pca(&result.pca, grid)?;
    timings.push(Timing {
        stage: "correspondence".into(),
        seconds: t.elapsed().as_secs_f64(),
    });
    if !progress("evaluate", 0.93) {
        return Err(TrainError::Cancelled);
    }

    // Section 4's measures with landmark-to-surface distances (`ssm::evaluate`), for the
    // identity landmarks and for the optimized ones, against the same training surfaces.
    let t = Instant::now();
    let lgrid =
        LandmarkGrid::new(&layout, grid).map_err(|e| TrainError::BadOptions(e.to_string()))?;
    let initial_landmarks: Vec<Vec<Point3>> = surfaces
        .par_iter()
        .map(|s| lgrid.landmarks(s, &layout).x)
        .collect();
    let eval_options = evaluate_options_with(grid, e);
    // One preparation of the surfaces (their projectors) for both evaluations.
    let projectors =
        prepare(&surfaces, &eval_options).map_err(|e| TrainError::Evaluate(e.to_string()))?;
    let ev = |lm: &[Vec<Point3>]| {
        evaluate_on(&projectors, lm, grid, c.weighting, &eval_options)
            .map_err(|e| TrainError::Evaluate(e.to_string()))
    };
    let initial = ev(&initial_landmarks)?;
    let optimized = if c.method == Method::None {
        initial.clone()
    } else {
        ev(&result.landmarks)?
    };
    let (left_out, nearest_candidates) = (optimized.left_out, optimized.nearest_candidates);
    // The projectors borrow the surfaces the run hands on.
    drop(projectors);
    timings.push(Timing {
        stage: "evaluate".into(),
        seconds: t.elapsed().as_secs_f64(),
    });
    Ok(ModelRun {
        model,
        surfaces,
        reparams: result.reparams,
        initial_landmarks,
        landmarks: result.landmarks,
        description_length,
        min_jacobian,
        evaluation: Evaluation {
            initial,
            optimized,
            seed: eval_options.seed,
            specificity_samples: eval_options.specificity_samples,
            landmark_stride: eval_options.landmark_stride,
            max_modes: eval_options.max_modes,
            distance: "landmark_to_surface".into(),
            leave_out: if left_out == n {
                "leave_one_out".into()
            } else {
                "leave_one_out_evenly_spaced_subset".into()
            },
            left_out_shapes: left_out,
            nearest_candidates,
        },
        correspondence: rep,
        timings,
    })
}

/// The `ssm::correspond` settings of the API's correspondence options on a `grid`.
pub fn correspondence_options(
    c: &CorrespondenceOptions,
    grid: [usize; 2],
) -> crate::ssm::correspond::CorrespondenceOptions {
    crate::ssm::correspond::CorrespondenceOptions {
        landmarks: grid,
        reparam: ReparamOptions {
            control: [c.reparam_control, c.reparam_control],
            degree: [c.reparam_degree, c.reparam_degree],
        },
        weighting: c.weighting,
        optimize: c.method == Method::Mdl,
        optimizer: OptimizeOptions {
            max_iterations: c.max_iterations,
            time_budget_seconds: c.time_budget_seconds,
            tolerance: c.tolerance,
            ..Default::default()
        },
        ..Default::default()
    }
}

/// The evaluation settings training uses: `SPECIFICITY_SAMPLES` seeded samples, at most
/// `MAX_EVAL_MODES` modes, and a landmark stride that keeps about `EVAL_LANDMARKS` landmarks
/// per distance (coprime with the grid's row length, so the subset covers every row and
/// column instead of a few columns).
pub fn evaluate_options(grid: [usize; 2]) -> EvaluateOptions {
    evaluate_options_with(grid, &EvaluationRequest::default())
}

/// [`evaluate_options`] with the request's options (its stride, if given, as is).
pub fn evaluate_options_with(grid: [usize; 2], e: &EvaluationRequest) -> EvaluateOptions {
    let np = grid[0] * grid[1];
    let stride = e.landmark_stride.unwrap_or_else(|| {
        let mut stride = np.div_ceil(EVAL_LANDMARKS).max(1);
        while stride > 1 && gcd(stride, grid[1]) != 1 {
            stride += 1;
        }
        stride
    });
    EvaluateOptions {
        specificity_samples: e.specificity_samples,
        seed: EVAL_SEED,
        landmark_stride: stride,
        max_modes: e.max_modes,
        max_left_out: e.max_left_out,
        nearest_candidates: e.nearest_candidates,
        ..Default::default()
    }
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 { a } else { gcd(b, a % b) }
}

/// Reports optimizer iterations as job progress (0.8..0.9) and passes cancellation through.
struct MdlCallbacks<'a, 'b> {
    progress: &'a TrainProgress<'b>,
    max: usize,
    cancelled: bool,
}

impl crate::ssm::optimize::Callbacks for MdlCallbacks<'_, '_> {
    fn progress(&mut self, p: &crate::ssm::optimize::Progress) {
        let f = 0.8 + 0.1 * (p.iteration as f64 / self.max as f64).min(1.0);
        if !(self.progress)("correspondence", f) {
            self.cancelled = true;
        }
    }
    fn cancelled(&self) -> bool {
        self.cancelled
    }
}

/// Seed of the specificity samples (recorded in the provenance).
pub const EVAL_SEED: u64 = 20_260_101;
/// Random model samples per mode count for specificity.
pub const SPECIFICITY_SAMPLES: usize = 100;
/// Mode counts evaluated: 1..=min(available, this), bounding the cost for large training sets.
pub const MAX_EVAL_MODES: usize = 10;
/// About this many landmarks enter each landmark-to-surface distance (see [`evaluate_options`]).
pub const EVAL_LANDMARKS: usize = 400;
/// Generalization leaves out every shape up to this many (see [`EvaluationRequest`]).
pub const MAX_LEFT_OUT: usize = 50;
/// Specificity searches every shape's surface up to this many (see [`EvaluationRequest`]).
pub const NEAREST_CANDIDATES: usize = 100;

/// The measures for the initial (identity) and the optimized correspondence (SPEC 2
/// `evaluation {initial, optimized}`), with the settings behind them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    pub initial: ModelEvaluation,
    pub optimized: ModelEvaluation,
    pub seed: u64,
    pub specificity_samples: usize,
    /// Every `landmark_stride`-th landmark enters the distances.
    pub landmark_stride: usize,
    /// Mode counts evaluated: 1..=min(n_S - 1, max_modes).
    pub max_modes: usize,
    /// What generalization and specificity measure: `landmark_to_surface`.
    pub distance: String,
    /// `leave_one_out` (every shape left out in turn) or `leave_one_out_evenly_spaced_subset`
    /// (`left_out_shapes` of them, see [`EvaluationRequest::max_left_out`]).
    #[serde(default)]
    pub leave_out: String,
    #[serde(default)]
    pub left_out_shapes: usize,
    /// Shapes searched for each specificity sample's nearest surface.
    #[serde(default)]
    pub nearest_candidates: usize,
}

/// Mesh `index`'s preprocessing error as training reports it (a cancel as the training's).
fn train_error(index: usize, e: PreprocessError) -> TrainError {
    match e {
        PreprocessError::Cancelled => TrainError::Cancelled,
        source => TrainError::Preprocess { index, source },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{SynthOptions, generate};

    fn synth(seed: u64) -> Mesh {
        let opts = SynthOptions {
            target_faces: 20_000,
            ..SynthOptions::with_seed(seed)
        };
        generate(&opts).expect("synth").mesh
    }

    fn none_options() -> TrainOptions {
        let mut o = TrainOptions::default();
        o.correspondence.method = Method::None;
        o.correspondence.landmarks = 21;
        o
    }

    #[test]
    fn mdl_training_lowers_the_description_length_with_certified_maps() {
        let meshes: Vec<Mesh> = (1..=3).map(synth).collect();
        let mut o = none_options();
        o.correspondence.method = Method::Mdl;
        o.correspondence.reparam_control = 6;
        o.correspondence.max_iterations = 30;
        let t = train(&meshes, &o, &|_, _| true).expect("train");
        let d = &t.report.description_length;
        assert!(d.final_ < d.initial, "DL {} -> {}", d.initial, d.final_);
        assert_eq!(d.history.len(), d.iterations + 1);
        assert_eq!(t.report.min_jacobian.len(), 3);
        assert!(
            t.report.min_jacobian.iter().all(|&j| j > 0.0),
            "{:?}",
            t.report.min_jacobian
        );
        assert_eq!(t.model.n_landmarks(), 441);
    }

    #[test]
    fn too_few_shapes_and_bad_options_are_errors() {
        let m = synth(1);
        let err = train(&[m.clone(), m.clone()], &none_options(), &|_, _| true).unwrap_err();
        assert!(matches!(err, TrainError::TooFewShapes(2)));
        let mut o = none_options();
        o.correspondence.landmarks = 1;
        let err = train(&[m.clone(), m.clone(), m.clone()], &o, &|_, _| true).unwrap_err();
        assert!(matches!(err, TrainError::BadOptions(_)), "{err}");
        let mut o = none_options();
        o.reference = 5;
        let err = train(&[m.clone(), m.clone(), m], &o, &|_, _| true).unwrap_err();
        assert!(matches!(err, TrainError::BadReference { index: 5, n: 3 }));
    }

    #[test]
    fn identity_training_gives_a_model_and_is_deterministic() {
        let meshes: Vec<Mesh> = (1..=3).map(synth).collect();
        let o = none_options();
        let a = train(&meshes, &o, &|_, _| true).expect("train");
        assert_eq!(a.model.grid, [21, 21]);
        assert_eq!(a.model.n_landmarks(), 441);
        assert_eq!(a.model.n_modes(), 2);
        assert!(a.model.eigenvalues[0] >= a.model.eigenvalues[1]);
        assert!(a.model.eigenvalues[1] > 0.0, "{:?}", a.model.eigenvalues);
        let d = &a.report.description_length;
        assert!(d.initial.is_finite() && d.initial == d.final_);
        // Single-threaded again: the same model to the last bit.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let b = pool
            .install(|| train(&meshes, &o, &|_, _| true))
            .expect("train");
        assert_eq!(a.model, b.model);
        // Cancellation stops it.
        let err = train(&meshes, &o, &|_, _| false).unwrap_err();
        assert!(matches!(err, TrainError::Cancelled));
    }

    #[test]
    fn preprocessing_progress_is_the_shapes_mean_fraction() {
        // Both halves of every shape report into one mean: never past the preprocessing's 0.8,
        // never back, and at its end every shape's chain is complete.
        let meshes: Vec<Mesh> = (1..=3).map(synth).collect();
        let seen = std::sync::Mutex::new(Vec::new());
        // One thread, so the reports arrive in the order they were computed.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        pool.install(|| {
            train(&meshes, &none_options(), &|stage, f| {
                seen.lock().unwrap().push((stage.to_string(), f));
                true
            })
        })
        .expect("train");
        let seen = seen.into_inner().unwrap();
        let pre: Vec<f64> = seen
            .iter()
            .filter(|(s, _)| s.starts_with("preprocess."))
            .map(|&(_, f)| f)
            .collect();
        assert!(pre.len() > 10, "{seen:?}");
        assert!(pre.windows(2).all(|w| w[0] <= w[1]), "{pre:?}");
        assert!((0.0..=0.8).contains(&pre[0]));
        assert!((pre[pre.len() - 1] - 0.8).abs() < 1e-12, "{pre:?}");
    }
}
