//! Training a shape model from raw meshes (SPEC 1.3): preprocess every mesh (the reference first,
//! the others aligned to it, in parallel and deterministic), take landmarks on a regular grid,
//! optionally optimize the correspondence, then PCA and a `ShapeModel` with a report of what was
//! done. Pure domain: no I/O; progress and cancellation through a callback.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::description_length::{description_length, lambda_cut};
use super::model::{ModelError, ShapeModel};
use super::pca::{PcaError, pca};
use crate::mesh::{Mesh, Point3};
use crate::preprocess::{self, PreprocessError, PreprocessOptions, Preprocessed, Reference, Stage};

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
    pub max_iterations: usize,
}

impl Default for CorrespondenceOptions {
    fn default() -> Self {
        Self {
            method: Method::Mdl,
            reparam_control: 12,
            reparam_degree: 2,
            landmarks: 51,
            tolerance: 1e-6,
            max_iterations: 200,
        }
    }
}

/// Everything `train` needs besides the meshes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainOptions {
    pub preprocess: PreprocessOptions,
    pub correspondence: CorrespondenceOptions,
    /// Index of the reference mesh (aligned to nothing; every other mesh is aligned to it).
    pub reference: usize,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            preprocess: PreprocessOptions::default(),
            correspondence: CorrespondenceOptions::default(),
            reference: 0,
        }
    }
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
}

/// A trained model with its report.
#[derive(Debug, Clone)]
pub struct Trained {
    pub model: ShapeModel,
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
    let mut timings = Vec::new();

    // The reference alone first: everything else aligns to its aligned mesh and takes its seed.
    let t = Instant::now();
    let r = options.reference;
    let done = AtomicUsize::new(0);
    let step = |stage: Stage, f: f64| {
        let shapes = done.load(Ordering::Relaxed) as f64 + f;
        progress(
            &format!("preprocess.{}", stage.name()),
            0.8 * shapes / n as f64,
        )
    };
    let mut ref_options = options.preprocess.clone();
    // The aligned mesh is the reference geometry, so the reference run must keep it.
    ref_options.keep_meshes = true;
    let reference_pre = run_one(&meshes[r], None, &ref_options, r, &step)?;
    done.fetch_add(1, Ordering::Relaxed);
    let reference = Reference {
        mesh: reference_pre
            .meshes
            .iter()
            .find(|(s, _)| *s == Stage::Aligned)
            .map(|(_, m)| m.clone())
            .ok_or_else(|| TrainError::Preprocess {
                index: r,
                source: PreprocessError::Internal("the aligned mesh was not kept".into()),
            })?,
        anchors: reference_pre.report.anchors,
        seed_point: reference_pre.report.seed_point,
    };
    let mut others_options = options.preprocess.clone();
    // Stage meshes are not needed for training; dropping them saves memory per shape.
    others_options.keep_meshes = false;
    let others: Vec<(usize, Result<Preprocessed, TrainError>)> = (0..n)
        .into_par_iter()
        .filter(|&i| i != r)
        .map(|i| {
            let out = run_one(&meshes[i], Some(&reference), &others_options, i, &step);
            done.fetch_add(1, Ordering::Relaxed);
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

    let t = Instant::now();
    let l = options.correspondence.landmarks;
    let grid = [l, l];
    let landmarks: Vec<Vec<Point3>> = surfaces
        .par_iter()
        .map(|s| s.surface.sample_grid(l, l))
        .collect();
    let cut = lambda_cut(&landmarks, grid);
    timings.push(Timing {
        stage: "landmarks".into(),
        seconds: t.elapsed().as_secs_f64(),
    });
    if !progress("pca", 0.9) {
        return Err(TrainError::Cancelled);
    }

    // The correspondence: identity landmarks (`none`), or the MDL optimization of the D_i
    // (eq. 14) started from them, with lambda_cut fixed from the identity landmarks.
    let t = Instant::now();
    let c = &options.correspondence;
    let (final_landmarks, p, dl_record, min_jacobian) = match c.method {
        Method::None => {
            let p = pca(&landmarks, None)?;
            let dl = description_length(&p.eigenvalues, cut);
            let record = DlRecord {
                initial: dl,
                final_: dl,
                iterations: 0,
                history: vec![dl],
            };
            // The identity map has det J = 1 everywhere.
            (landmarks.clone(), p, record, vec![1.0; n])
        }
        Method::Mdl => {
            let copts = crate::ssm::correspond::CorrespondenceOptions {
                landmarks: grid,
                reparam: crate::ssm::reparam::ReparamOptions {
                    control: [c.reparam_control, c.reparam_control],
                    degree: [c.reparam_degree, c.reparam_degree],
                },
                optimizer: crate::ssm::optimize::OptimizeOptions {
                    max_iterations: c.max_iterations,
                    tolerance: c.tolerance,
                    ..Default::default()
                },
                ..Default::default()
            };
            let shapes: Vec<crate::spline::BSplineSurface> =
                surfaces.iter().map(|s| s.surface.clone()).collect();
            let mut callbacks = MdlCallbacks {
                progress,
                max: c.max_iterations.max(1),
                cancelled: false,
            };
            let (result, rep) =
                crate::ssm::correspond::optimize_correspondence(&shapes, r, &copts, &mut callbacks)
                    .map_err(|e| TrainError::Correspondence(e.to_string()))?;
            if callbacks.cancelled {
                return Err(TrainError::Cancelled);
            }
            let d = &rep.description_length;
            let record = DlRecord {
                initial: d.initial,
                final_: d.final_,
                iterations: d.iterations,
                history: d.history.clone(),
            };
            let min_j = rep.min_jacobian.iter().map(|j| j.lower_bound).collect();
            (result.landmarks, result.pca, record, min_j)
        }
    };
    let model = ShapeModel::from_pca(&p, grid)?;
    timings.push(Timing {
        stage: "correspondence".into(),
        seconds: t.elapsed().as_secs_f64(),
    });
    if !progress("evaluate", 0.93) {
        return Err(TrainError::Cancelled);
    }

    let t = Instant::now();
    let initial = measures(&landmarks, EVAL_SEED)?;
    let optimized = if c.method == Method::None {
        initial.clone()
    } else {
        measures(&final_landmarks, EVAL_SEED)?
    };
    timings.push(Timing {
        stage: "evaluate".into(),
        seconds: t.elapsed().as_secs_f64(),
    });
    progress("done", 1.0);

    let report = TrainReport {
        n_shapes: n,
        reference: r,
        lambda_cut: cut,
        description_length: dl_record,
        min_jacobian,
        shapes: surfaces
            .iter()
            .map(|s| ShapeFit {
                fit_rms_mm: s.report.surface_to_mesh.rms,
                fit_max_mm: s.report.surface_to_mesh.max,
            })
            .collect(),
        timings,
        evaluation: Evaluation {
            initial,
            optimized,
            seed: EVAL_SEED,
            specificity_samples: SPECIFICITY_SAMPLES,
        },
    };
    Ok(Trained {
        model,
        landmarks: final_landmarks,
        report,
    })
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
pub const MAX_EVAL_MODES: usize = 20;

/// One point of a model-quality curve (section 4): value at `modes` modes, mm or mm^2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeasurePoint {
    pub modes: usize,
    pub value: f64,
    pub std_error: f64,
}

/// Generalization (mm), specificity (mm) and compactness (mm^2) by number of modes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Measures {
    pub generalization: Vec<MeasurePoint>,
    pub specificity: Vec<MeasurePoint>,
    pub compactness: Vec<MeasurePoint>,
}

/// The measures for the initial (identity) and the optimized correspondence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    pub initial: Measures,
    pub optimized: Measures,
    pub seed: u64,
    pub specificity_samples: usize,
}

/// Mean landmark distance between two corresponding point sets (mm).
fn shape_distance(a: &[Point3], b: &[Point3]) -> f64 {
    let n = a.len().max(1) as f64;
    a.iter()
        .zip(b)
        .map(|(p, q)| crate::mesh::vec3::dist(*p, *q))
        .sum::<f64>()
        / n
}

/// Mean and standard error of the mean.
fn mean_se(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    let var = if x.len() > 1 {
        x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (m, (var / n).sqrt())
}

/// Section 4's measures on landmark shapes (uniform PCA, as the model). Compactness C(M) =
/// sum of the first M eigenvalues with standard error sum sqrt(2 / n_S) lambda_m; generalization:
/// leave-one-out reconstruction error of each shape by the model of the others; specificity: mean
/// distance of `SPECIFICITY_SAMPLES` seeded random samples to their nearest training shape.
/// Written here until `ssm::evaluate` lands on main; deterministic (fixed seed, ordered sums).
pub fn measures(shapes: &[Vec<Point3>], seed: u64) -> Result<Measures, PcaError> {
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};
    let n = shapes.len();
    let full = pca(shapes, None)?;
    let m_all = full.eigenvalues.len().min(MAX_EVAL_MODES);
    let se_factor = (2.0 / n as f64).sqrt();
    let mut acc = 0.0;
    let mut acc_se = 0.0;
    let compactness = (1..=m_all)
        .map(|m| {
            acc += full.eigenvalues[m - 1];
            acc_se += se_factor * full.eigenvalues[m - 1];
            MeasurePoint {
                modes: m,
                value: acc,
                std_error: acc_se,
            }
        })
        .collect();

    // Leave-one-out: n - 1 shapes give n - 2 modes.
    let m_loo = n.saturating_sub(2).min(MAX_EVAL_MODES);
    let errors: Vec<Vec<f64>> = (0..n)
        .into_par_iter()
        .map(|i| {
            let others: Vec<Vec<Point3>> = (0..n)
                .filter(|&j| j != i)
                .map(|j| shapes[j].clone())
                .collect();
            let p = pca(&others, None)?;
            let y = &shapes[i];
            let np = y.len() as f64;
            let mut recon = p.mean.clone();
            let mut out = Vec::with_capacity(m_loo);
            for k in 0..m_loo {
                // Coefficient in mm: the modes are orthonormal in the mean-square inner product.
                let phi = &p.modes[k];
                let a = y
                    .iter()
                    .zip(&p.mean)
                    .zip(phi)
                    .map(|((yl, ml), f)| {
                        (yl[0] - ml[0]) * f[0] + (yl[1] - ml[1]) * f[1] + (yl[2] - ml[2]) * f[2]
                    })
                    .sum::<f64>()
                    / np;
                for (r, f) in recon.iter_mut().zip(phi) {
                    for d in 0..3 {
                        r[d] += a * f[d];
                    }
                }
                out.push(shape_distance(y, &recon));
            }
            Ok(out)
        })
        .collect::<Result<_, PcaError>>()?;
    let generalization = (0..m_loo)
        .map(|k| {
            let col: Vec<f64> = errors.iter().map(|e| e[k]).collect();
            let (value, std_error) = mean_se(&col);
            MeasurePoint {
                modes: k + 1,
                value,
                std_error,
            }
        })
        .collect();

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let betas: Vec<Vec<f64>> = (0..SPECIFICITY_SAMPLES)
        .map(|_| {
            (0..m_all)
                .map(|_| StandardNormal.sample(&mut rng))
                .collect()
        })
        .collect();
    let specificity = (1..=m_all)
        .map(|m| {
            let d: Vec<f64> = betas
                .par_iter()
                .map(|b| {
                    let s = full.synthesize(&b[..m]);
                    shapes
                        .iter()
                        .map(|t| shape_distance(&s, t))
                        .fold(f64::INFINITY, f64::min)
                })
                .collect();
            let (value, std_error) = mean_se(&d);
            MeasurePoint {
                modes: m,
                value,
                std_error,
            }
        })
        .collect();
    Ok(Measures {
        generalization,
        specificity,
        compactness,
    })
}

/// Preprocesses mesh `index`, reporting through the shared progress and stopping on cancel.
fn run_one(
    mesh: &Mesh,
    reference: Option<&Reference>,
    options: &PreprocessOptions,
    index: usize,
    step: &(dyn Fn(Stage, f64) -> bool + Sync),
) -> Result<Preprocessed, TrainError> {
    preprocess::preprocess(mesh, reference, options, &mut |stage, f| step(stage, f)).map_err(|e| {
        match e {
            PreprocessError::Cancelled => TrainError::Cancelled,
            source => TrainError::Preprocess { index, source },
        }
    })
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
    fn measures_of_a_one_mode_family_are_exact() {
        // Shapes x_i = base + t_i * dir: one mode carries all variance, so leave-one-out with
        // one mode reconstructs every shape exactly and compactness is the sample variance.
        let base: Vec<Point3> = (0..50)
            .map(|k| [k as f64, (k * k) as f64 * 0.01, 1.0])
            .collect();
        let ts = [-1.0, 0.0, 0.5, 2.0];
        let shapes: Vec<Vec<Point3>> = ts
            .iter()
            .map(|t| base.iter().map(|p| [p[0], p[1], p[2] + t]).collect())
            .collect();
        let m = measures(&shapes, 1).unwrap();
        let g = &m.generalization[0];
        assert!(g.value < 1e-9, "{g:?}");
        let mean = ts.iter().sum::<f64>() / 4.0;
        let var = ts.iter().map(|t| (t - mean) * (t - mean)).sum::<f64>() / 3.0;
        assert!(
            (m.compactness[0].value - var).abs() < 1e-9,
            "{:?} vs {var}",
            m.compactness
        );
        // Samples of a one-mode model lie on the line; their nearest shape is closer than the span.
        assert!(m.specificity[0].value > 0.0 && m.specificity[0].value < 3.0);
        assert_eq!(m, measures(&shapes, 1).unwrap());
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
}
