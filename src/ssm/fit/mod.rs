//! Fitting a shape model to a raw patient scan (SPEC 1.4): several starts (principal axes, flips,
//! slides), each iterated a little and the best kept by a robust symmetric score; then pairs both
//! ways with boundary, normal and distance rejection and joint Gauss-Newton steps of pose and
//! Mahalanobis-regularized mode coefficients; optionally a smooth non-rigid refinement.

pub mod coverage;
mod ends;
mod pairs;
mod refine;
mod solve;
mod split;
mod start;

pub use ends::EndToEnd;

use std::time::Instant;

use rayon::prelude::*;

use super::model::{ModelError, ShapeModel};
use crate::mesh::align::{AlignError, Similarity};
use crate::mesh::closest::{DistanceStats, distance_stats};
use crate::mesh::trim::TrimOptions;
use crate::mesh::vec3::{add, dist, scale};
use crate::mesh::{Mesh, Point3};
use pairs::{PairRules, Scan, Surface};
use solve::Step;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("the scan has {0} vertices; a fit needs at least 4 not in one plane")]
    ScanTooSmall(usize),
    #[error("the model has no landmarks or no faces; train or import a complete model")]
    EmptyModel,
    #[error("initial alignment failed: {0}")]
    Align(#[from] AlignError),
    #[error(
        "no closest-point pairs survived outlier rejection; check that the scan shows the same anatomy and units (mm)"
    )]
    NoPairs,
    #[error("a fit option is out of range: {0}")]
    BadOption(&'static str),
    #[error("the refinement system could not be solved: {0}")]
    Refine(String),
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// Options of the non-rigid refinement after the model fit.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct RefineOptions {
    /// Weight of the membrane term sum over grid edges |d_k - d_l|^2 relative to a data pair;
    /// larger keeps the displacement smoother.
    pub smoothness: f64,
    /// Weight of |d_k|^2 pulling the displacement back to the model where the scan has no data.
    pub stay: f64,
    /// Pair-and-solve rounds.
    pub rounds: usize,
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            smoothness: 1.0,
            stay: 0.02,
            rounds: 3,
        }
    }
}

/// Options of `fit`; lengths in mm.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct FitOptions {
    /// Weight eta of the Mahalanobis prior eta |beta|^2 (beta in standard deviations).
    pub regularization: f64,
    /// Expected residual of a good pair, sigma (mm): the data term is
    /// (n_P / n_pairs) sum |r|^2 / sigma^2, i.e. it counts as one observation per landmark so the
    /// prior keeps its meaning whatever the scan's resolution.
    pub noise_mm: f64,
    pub max_iterations: usize,
    /// Stop when the fitted surface moves by less than this RMS distance (mm) in an iteration.
    pub tolerance_mm: f64,
    /// Pairs farther than this multiple of the median pair distance are dropped ...
    pub outlier_factor: f64,
    /// ... but never a pair closer than this (mm).
    pub min_outlier_mm: f64,
    /// Pairs whose normals differ by more than this (degrees) are dropped.
    pub max_normal_angle_deg: f64,
    /// Scan vertices used per iteration for the scan-to-model pairs (all when fewer).
    pub samples: usize,
    /// Estimate a uniform scale in the pose.
    pub allow_scale: bool,
    /// Standard deviation of log(scale) in a log-normal prior about 1: how much a scan's size
    /// may differ from the model's (a trained model's shapes are scaled to its reference). It
    /// breaks the tie between the pose scale and the shape modes where the scan says little
    /// about length (cut ends); 0 switches it off.
    pub scale_sd: f64,
    /// The non-rigid refinement; `None` returns the pure model fit.
    pub refine: Option<RefineOptions>,
    /// Pull the fitted end rings onto the scan's ends (`ends.rs`): the model's ends lie where
    /// `end_trim` (the trimming its training meshes went through) cuts the scan, and the
    /// end-ring landmarks are paired with those planes. `auto` (the default) turns it on when
    /// the scan holds both ends (two end loops once its flat caps are opened), `on` and `off`
    /// decide; `true` / `false` are read as on / off. Scans whose ends do not match the
    /// model's in size, span and direction get no end pairs either way.
    pub end_to_end: EndToEnd,
    /// The trimming that made the model's ends (SPEC 1.2 stage 3): the preprocessing default
    /// (`fractions` 0.05 / 0.95) for a model trained with it, `fractions` [0, 1] and
    /// `margin_mm` 0 for one trained whole length; `null` for a model of untrimmed shapes,
    /// whose ends are the scan's end loops themselves (the rims of its caps once opened).
    pub end_trim: Option<TrimOptions>,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            regularization: 1.0,
            noise_mm: 1.0,
            max_iterations: 40,
            tolerance_mm: 1e-2,
            outlier_factor: 3.0,
            min_outlier_mm: 2.0,
            max_normal_angle_deg: 60.0,
            samples: 4000,
            allow_scale: true,
            scale_sd: 0.1,
            refine: Some(RefineOptions::default()),
            end_to_end: EndToEnd::Auto,
            end_trim: Some(TrimOptions::default()),
        }
    }
}

/// What the fit did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FitReport {
    /// Mode coefficients in standard deviations, one per model mode.
    pub coefficients: Vec<f64>,
    /// Model frame -> scan frame.
    pub pose: Similarity,
    /// Distances from the fitted landmarks to the scan surface (includes landmarks over the
    /// scan's holes and beyond its cut ends, where the scan has no data).
    pub fit_to_scan: DistanceStats,
    /// Distances from every scan vertex to the fitted surface (the whole scan, parts beyond
    /// the fitted ends included).
    pub scan_to_fit: DistanceStats,
    /// How much of the scan the fit covers, with the scan-to-fit distances on the covered part
    /// and on the whole scan (absent from fits stored before it existed: zeros).
    #[serde(default)]
    pub coverage: coverage::Coverage,
    /// Pose-and-coefficient iterations from the chosen start.
    pub iterations: usize,
    pub converged: bool,
    /// Pairs (both directions) kept in the last model iteration.
    pub pairs: usize,
    /// Whether the end-to-end term was on (`end_to_end` on, or `auto` and the scan holds both
    /// ends); absent from fits stored before `auto` existed.
    #[serde(default)]
    pub end_to_end: bool,
    /// With `end_to_end`: whether the scan's ends were taken for the model's (end pairs in
    /// the last model iteration), and the RMS distance (mm) of the fitted end rings (before
    /// the refinement) from the planes there; `null` without end pairs.
    #[serde(default)]
    pub end_rms_mm: Option<f64>,
    /// RMS (mm) of the pairs kept in the last model iteration.
    pub pair_rms_mm: f64,
    /// Robust score (truncated symmetric mean square, mm^2) of every starting pose tried, after
    /// a few iterations each.
    pub start_scores: Vec<f64>,
    /// Which start won (index into `start_scores`).
    pub chosen_start: usize,
    /// Whether the non-rigid refinement ran.
    pub refined: bool,
    /// RMS (mm) of the refinement displacement from the model fit.
    pub refinement_rms_mm: f64,
    pub seconds: f64,
    /// Seconds by stage: `setup` (scan BVH, topology, normals, the split into parts), `starts`,
    /// `iterations`, `refine`, `statistics`.
    pub stage_seconds: Vec<(String, f64)>,
}

/// A fitted surface: landmarks on the model's grid in the scan's frame (mm).
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    /// n_P points, scan frame, mm (after the refinement when it ran).
    pub points: Vec<Point3>,
    /// The pure model fit (before refinement), scan frame.
    pub model_points: Vec<Point3>,
    pub report: FitReport,
}

/// Most cross-sections the end trimming may sample (work bound).
const MAX_END_SECTIONS: usize = 1024;
/// Iterations every starting pose gets before the starts are compared.
const START_ITERATIONS: usize = 5;
/// Scan samples and landmarks per iteration while comparing starts.
const START_SAMPLES: usize = 800;
const START_LANDMARKS: usize = 600;
/// Scan samples and landmarks per iteration of the first main stage.
const MEDIUM_SAMPLES: usize = 1500;
const MEDIUM_LANDMARKS: usize = 1200;
/// Iterations at least granted to the full sample after the medium stage.
const FULL_ITERATIONS: usize = 2;
/// The pair RMS counts as settled when an iteration improves it by less than this share.
const PLATEAU: f64 = 0.01;
/// End pairs closer than this RMS (mm) count as settled.
const END_SETTLED_MM: f64 = 0.2;
/// The start score truncates distances at this share of the model's mean radius.
const SCORE_CAP_SHARE: f64 = 0.2;

/// A start's truncated score, its pose and its mode coefficients.
type Scored = (f64, Similarity, Vec<f64>);

/// Fits `model` to `scan` (see the module docs). The scan may be in any pose and have holes,
/// noise, branch stumps and cut ends; its units must be mm.
pub fn fit(model: &ShapeModel, scan: &Mesh, opts: &FitOptions) -> Result<Fit, FitError> {
    let started = Instant::now();
    validate(opts)?;
    if model.mean.is_empty() || model.faces.is_empty() {
        return Err(FitError::EmptyModel);
    }
    if scan.n_vertices() < 4 {
        return Err(FitError::ScanTooSmall(scan.n_vertices()));
    }
    // Validates the grid against the landmarks.
    model.mesh(model.mean.clone())?;
    let sign = pairs::outward_sign(&model.mean, &model.faces);
    let mut stages: Vec<(String, f64)> = Vec::new();
    let mut lap = Instant::now();
    let mut mark = |name: &str| {
        stages.push((name.to_string(), lap.elapsed().as_secs_f64()));
        lap = Instant::now();
    };
    let scan_data = Scan::new(scan);
    // Preprocessing's stages on the scan: its parts for the coverage, and its ends.
    let scan_split = split::split(scan, opts.end_trim.as_ref());
    let end_to_end = match opts.end_to_end {
        EndToEnd::On => true,
        EndToEnd::Off => false,
        EndToEnd::Auto => scan_split.both_ends,
    };
    let scan_ends = if end_to_end {
        ends::scan_ends(&scan_split, opts.end_trim.as_ref())
    } else {
        None
    };
    // Only the labels live on: the stages' meshes are dropped here, before the iterations.
    let face_parts = {
        let stages = scan_split;
        stages.face_parts
    };
    mark("setup");
    let basis = scaled_basis(model);
    let np = model.n_landmarks();
    let engine = Engine {
        model,
        scan: &scan_data,
        sign,
        step: Step {
            mean: &model.mean,
            basis: &basis,
            centre: centroid(&model.mean),
            data_weight: np as f64 / (opts.noise_mm * opts.noise_mm),
            regularization: opts.regularization,
            allow_scale: opts.allow_scale,
            scale_prior: if opts.scale_sd > 0.0 {
                1.0 / (opts.scale_sd * opts.scale_sd)
            } else {
                0.0
            },
        },
        rules: PairRules {
            cos_max: opts.max_normal_angle_deg.to_radians().cos(),
            outlier_factor: opts.outlier_factor,
            min_outlier_mm: opts.min_outlier_mm,
        },
        tolerance: opts.tolerance_mm,
        scan_ends: scan_ends.as_ref(),
    };

    // Every start gets a few full pose-and-coefficient iterations on a coarse sample; the best
    // by a robust symmetric score goes on. Comparing after the shape has adapted (not after a
    // rigid ICP alone) is what tells a flipped or slid tube from the right one.
    let coarse = Sets {
        samples: stride(scan.n_vertices(), START_SAMPLES.min(opts.samples)),
        landmarks: stride(np, START_LANDMARKS),
    };
    let cap = (SCORE_CAP_SHARE * mean_radius(model)).max(opts.min_outlier_mm);
    // The starts are independent: they run in parallel, and the best is chosen in index order
    // afterwards (the first of equal scores), so the result does not depend on the threads.
    // The mean as it is, and as a scan of it would be: a closed tube's seam row once, not twice (a doubled
    // row shifts the centroid and tilts the principal axes towards the seam, which turns the
    // start about the tube's axis when its cross-axes are nearly equal).
    // Both are tried: which of the two starts best is the scan's matter, and the score decides.
    let mean_mesh = model.mesh(model.mean.clone())?;
    let mut candidates = start::candidates(scan.vertices(), &model.mean, opts.allow_scale);
    if mean_mesh.n_vertices() != model.mean.len() {
        candidates.extend(start::candidates(
            scan.vertices(),
            mean_mesh.vertices(),
            opts.allow_scale,
        ));
    }
    let tried: Vec<Result<Option<Scored>, FitError>> = candidates
        .into_par_iter()
        .map(|t0| {
            match engine.iterate(t0, vec![0.0; model.n_modes()], START_ITERATIONS, &coarse) {
                Ok(run) => {
                    let surface =
                        Surface::new(model.sample(&run.beta)?, &model.faces, model.grid[1], sign);
                    let s = pairs::truncated_score(
                        &scan_data,
                        &surface,
                        &run.t,
                        &coarse.samples,
                        &coarse.landmarks,
                        engine.rules.cos_max,
                        cap,
                    );
                    Ok(Some((s, run.t, run.beta)))
                }
                // A start that loses every pair or diverges is just a bad start.
                Err(_) => Ok(None),
            }
        })
        .collect();
    let mut best: Option<(f64, Similarity, Vec<f64>)> = None;
    let mut start_scores = Vec::with_capacity(tried.len());
    let mut chosen_start = 0;
    for (i, r) in tried.into_iter().enumerate() {
        let score = match r? {
            Some((s, t, beta)) => {
                if best.as_ref().is_none_or(|b| s < b.0) {
                    best = Some((s, t, beta));
                    chosen_start = i;
                }
                s
            }
            None => f64::INFINITY,
        };
        start_scores.push(score);
    }
    let Some((_, t0, beta0)) = best else {
        return Err(FitError::NoPairs);
    };
    // Most of the way on a medium sample, the last iterations on the full one: the pose and
    // coefficients settle long before the sample size matters.
    let medium = Sets {
        samples: stride(scan.n_vertices(), MEDIUM_SAMPLES.min(opts.samples)),
        landmarks: stride(np, MEDIUM_LANDMARKS),
    };
    mark("starts");
    let first = engine.iterate(t0, beta0, opts.max_iterations, &medium)?;
    let full = Sets {
        samples: stride(scan.n_vertices(), opts.samples),
        landmarks: (0..np).collect(),
    };
    let left = opts
        .max_iterations
        .saturating_sub(first.iterations)
        .max(FULL_ITERATIONS);
    let mut run = engine.iterate(first.t, first.beta, left, &full)?;
    run.iterations += first.iterations;
    let (t, beta) = (run.t, run.beta.clone());

    mark("iterations");
    let model_pts = model.sample(&beta)?;
    let (points_model_frame, refinement_rms_mm) = match &opts.refine {
        Some(r) => {
            let refined = refine::refine(&scan_data, &t, model, &model_pts, sign, opts, r)?;
            let ms = refined
                .iter()
                .zip(&model_pts)
                .map(|(a, b)| dist(*a, *b).powi(2))
                .sum::<f64>()
                / np as f64;
            (refined, ms.sqrt())
        }
        None => (model_pts.clone(), 0.0),
    };
    let pose = t.inverse();
    let points = pose.apply_all(&points_model_frame);
    let model_points = pose.apply_all(&model_pts);
    mark("refine");
    let fitted = model.mesh(points.clone())?;
    let (fit_to_scan, coverage) = rayon::join(
        || distance_stats(&points, &scan_data.loc),
        || coverage::coverage(scan, &fitted, model.grid[1], Some(&face_parts)),
    );
    let scan_to_fit = coverage.scan_to_fit_whole;
    mark("statistics");
    let report = FitReport {
        coefficients: beta,
        pose,
        fit_to_scan,
        scan_to_fit,
        coverage,
        iterations: run.iterations,
        converged: run.converged,
        pairs: run.pairs,
        end_to_end,
        end_rms_mm: run.end_rms,
        pair_rms_mm: run.rms,
        start_scores,
        chosen_start,
        refined: opts.refine.is_some(),
        refinement_rms_mm,
        seconds: started.elapsed().as_secs_f64(),
        stage_seconds: stages,
    };
    Ok(Fit {
        points,
        model_points,
        report,
    })
}

/// Scan vertices and model landmarks that take part in an iteration.
struct Sets {
    samples: Vec<usize>,
    landmarks: Vec<usize>,
}

struct Engine<'a> {
    model: &'a ShapeModel,
    scan: &'a Scan<'a>,
    sign: f64,
    step: Step<'a>,
    rules: PairRules,
    tolerance: f64,
    scan_ends: Option<&'a [ends::ScanEnd; 2]>,
}

struct Run {
    t: Similarity,
    beta: Vec<f64>,
    iterations: usize,
    converged: bool,
    pairs: usize,
    rms: f64,
    /// RMS (mm, scan frame) of the end pairs in the last iteration, when there were any.
    end_rms: Option<f64>,
}

impl Engine<'_> {
    /// Pairs, then one joint step of pose and coefficients, until the surface stops moving.
    fn iterate(
        &self,
        mut t: Similarity,
        mut beta: Vec<f64>,
        max_iterations: usize,
        sets: &Sets,
    ) -> Result<Run, FitError> {
        let mut run = Run {
            t,
            beta: beta.clone(),
            iterations: 0,
            converged: false,
            pairs: 0,
            rms: f64::INFINITY,
            end_rms: None,
        };
        let mut prev_rms = f64::INFINITY;
        let mut prev_end_rms = None;
        for it in 1..=max_iterations {
            let surface = Surface::new(
                self.model.sample(&beta)?,
                &self.model.faces,
                self.model.grid[1],
                self.sign,
            );
            let (mut pairs, rms) = pairs::collect(
                self.scan,
                &surface,
                &t,
                &sets.samples,
                &sets.landmarks,
                &self.rules,
            );
            if pairs.is_empty() {
                return Err(FitError::NoPairs);
            }
            let mut end_rms = None;
            if let Some(e) = self.scan_ends {
                let end = ends::end_pairs(e, &surface, &t, self.model.grid[0]);
                if !end.is_empty() {
                    let ms = end
                        .iter()
                        .map(|p| dist(t.apply(p.scan), surface.points[p.verts[0]]).powi(2))
                        .sum::<f64>()
                        / end.len() as f64;
                    end_rms = Some(ms.sqrt() / t.scale);
                    let keep = 1.0 - ends::END_WEIGHT;
                    pairs.iter_mut().for_each(|p| p.weight *= keep);
                    pairs.extend(end);
                }
            }
            run.iterations = it;
            run.pairs = pairs.len();
            run.rms = rms;
            run.end_rms = end_rms;
            let (next, b) = solve::step(&self.step, &pairs, &t, &beta);
            if !(next.scale.is_finite() && next.scale > 1e-3 && next.scale < 1e3) {
                return Err(FitError::Align(AlignError::Diverged(next.scale)));
            }
            // Converged when the fitted surface (scan frame) stops moving: the pair RMS alone
            // can stall while pose and shape still slide along a flat valley.
            let moved = self.movement(&t, &surface.points, &next, &b, &sets.landmarks)?;
            t = next;
            beta = b;
            run.t = t;
            run.beta = beta.clone();
            // Pair re-selection jitters the surface by a few hundredths of a mm per
            // iteration along the tube's flat directions, so a plateau of the pair RMS is
            // convergence too; with end pairs, only once the ends have settled as well (the
            // surface pairs barely change while the fit slides along the tube to its ends).
            let ends_settled = match (end_rms, prev_end_rms) {
                (None, _) => true,
                (Some(e), _) if e < END_SETTLED_MM => true,
                (Some(e), Some(p)) => e > p * (1.0 - PLATEAU),
                (Some(_), None) => false,
            };
            if moved < self.tolerance
                || (it >= 2 && rms > prev_rms * (1.0 - PLATEAU) && ends_settled)
            {
                run.converged = true;
                break;
            }
            prev_rms = rms;
            prev_end_rms = end_rms;
        }
        Ok(run)
    }

    /// RMS distance (mm, scan frame) that the landmarks `landmarks` move from (t, old) to
    /// (next, beta).
    fn movement(
        &self,
        t: &Similarity,
        old: &[Point3],
        next: &Similarity,
        beta: &[f64],
        landmarks: &[usize],
    ) -> Result<f64, FitError> {
        let new = self.model.sample(beta)?;
        let (a, b) = (t.inverse(), next.inverse());
        let ms = landmarks
            .iter()
            .map(|&k| dist(a.apply(old[k]), b.apply(new[k])).powi(2))
            .sum::<f64>()
            / landmarks.len().max(1) as f64;
        Ok(ms.sqrt())
    }
}

/// Every `step`-th index of 0..n so that about `count` remain (all when fewer).
fn stride(n: usize, count: usize) -> Vec<usize> {
    let step = n.div_ceil(count.max(1)).max(1);
    (0..n).step_by(step).collect()
}

fn centroid(points: &[Point3]) -> Point3 {
    let s = points.iter().fold([0.0; 3], |a, &p| add(a, p));
    scale(s, 1.0 / points.len().max(1) as f64)
}

/// Mean distance (mm) of the mean's landmarks to their ring's centroid: the tube's radius.
fn mean_radius(model: &ShapeModel) -> f64 {
    let [nu, nv] = model.grid;
    let mut sum = 0.0;
    for j in 0..nv {
        let ring: Vec<Point3> = (0..nu).map(|i| model.mean[i * nv + j]).collect();
        let c = centroid(&ring);
        sum += ring.iter().map(|p| dist(*p, c)).sum::<f64>() / nu as f64;
    }
    sum / nv as f64
}

/// Checks `opts` without fitting, so a service can refuse bad options before it queues a job.
pub fn validate(o: &FitOptions) -> Result<(), FitError> {
    let pos = |x: f64| x.is_finite() && x > 0.0;
    if !(o.regularization.is_finite() && o.regularization >= 0.0) {
        return Err(FitError::BadOption(
            "regularization must be finite and >= 0",
        ));
    }
    if !pos(o.noise_mm)
        || !pos(o.outlier_factor)
        || o.min_outlier_mm.is_nan()
        || o.min_outlier_mm < 0.0
    {
        return Err(FitError::BadOption(
            "noise_mm and outlier_factor must be > 0, min_outlier_mm >= 0",
        ));
    }
    if !(o.max_normal_angle_deg > 0.0 && o.max_normal_angle_deg <= 180.0) {
        return Err(FitError::BadOption(
            "max_normal_angle_deg must be in (0, 180]",
        ));
    }
    if o.max_iterations == 0 || o.samples == 0 {
        return Err(FitError::BadOption(
            "max_iterations and samples must be at least 1",
        ));
    }
    if !(o.scale_sd.is_finite() && o.scale_sd >= 0.0) {
        return Err(FitError::BadOption("scale_sd must be finite and >= 0"));
    }
    if !(o.tolerance_mm.is_finite() && o.tolerance_mm >= 0.0) {
        return Err(FitError::BadOption("tolerance_mm must be finite and >= 0"));
    }
    if let Some(t) = &o.end_trim {
        validate_trim(t)?;
    }
    if let Some(r) = &o.refine
        && !(r.smoothness >= 0.0 && r.stay > 0.0 && r.smoothness.is_finite() && r.stay.is_finite())
    {
        return Err(FitError::BadOption(
            "refine.smoothness must be >= 0 and refine.stay > 0",
        ));
    }
    Ok(())
}

/// The end trimming's rules (`FitOptions::end_trim`).
fn validate_trim(t: &TrimOptions) -> Result<(), FitError> {
    let [f0, f1] = t.fractions;
    if !((0.0..=1.0).contains(&f0) && (0.0..=1.0).contains(&f1) && f0 < f1) {
        return Err(FitError::BadOption(
            "end_trim.fractions must satisfy 0 <= bottom < top <= 1",
        ));
    }
    let finite = |p: &Point3| p.iter().all(|x| x.is_finite());
    if !(t.margin_mm.is_finite() && t.margin_mm >= 0.0)
        || !(t.min_aspect.is_finite() && t.min_aspect >= 0.0)
        || !(3..=MAX_END_SECTIONS).contains(&t.sections)
        || t.planes
            .iter()
            .flatten()
            .any(|p| !finite(&p.point) || !finite(&p.normal))
        || t.ends.iter().flatten().any(|p| !finite(p))
    {
        return Err(FitError::BadOption(
            "end_trim: margin_mm and min_aspect finite and >= 0, sections 3..=1024, points finite",
        ));
    }
    Ok(())
}

/// sqrt(lambda_m) phi_m, n_modes x n_P: the derivative of every landmark by beta_m.
fn scaled_basis(model: &ShapeModel) -> Vec<Vec<Point3>> {
    model
        .modes
        .iter()
        .zip(&model.eigenvalues)
        .map(|(phi, l)| phi.iter().map(|p| scale(*p, l.max(0.0).sqrt())).collect())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::closest::{MeshLocator, stats_of};
    use crate::ssm::pca::pca;
    use crate::synth::{CorruptOptions, SynthAorta, SynthOptions, TubeShape, corrupt, generate};

    const GRID: [usize; 2] = [33, 41];

    /// Landmarks of a synthetic tube at (fraction of the safe length, angle): corresponding
    /// points across cases, `TRIM_MM` inside the highest root cut and the lowest distal cut, as
    /// preprocessing trims a raw mesh: a model is shorter than the raw scans it is fitted to.
    /// (With the model reaching the ragged ends, the scan no longer shows where the model ends:
    /// the fit trades scale against the modes freely in length, 1.45 mm RMS on this case.)
    fn raw_landmarks(shape: &TubeShape) -> Vec<Point3> {
        const TRIM_MM: f64 = 5.0;
        let lo = shape.root_cut.u_bounds().1 + TRIM_MM;
        let hi = shape.distal_cut.u_bounds().0 - TRIM_MM;
        let [nu, nv] = GRID;
        let mut out = Vec::with_capacity(nu * nv);
        for i in 0..nu {
            let theta = std::f64::consts::TAU * i as f64 / (nu - 1) as f64;
            for j in 0..nv {
                out.push(shape.point(lo + (hi - lo) * j as f64 / (nv - 1) as f64, theta));
            }
        }
        out
    }

    /// Landmarks of every case, similarity-aligned to the first (known correspondence), so the
    /// model's modes hold shape, not pose or size, as a trained model's do.
    fn landmarks(cases: &[SynthAorta], with_scale: bool) -> Vec<Vec<Point3>> {
        let raw: Vec<Vec<Point3>> = cases
            .iter()
            .map(|c| raw_landmarks(&c.truth.shape))
            .collect();
        let w = vec![1.0; raw[0].len()];
        raw.iter()
            .map(|x| crate::mesh::align::umeyama(x, &raw[0], &w, with_scale).apply_all(x))
            .collect()
    }

    /// The model's evaluation as training reports it: landmark-to-surface distances
    /// (`ssm::evaluate`), each shape's surface a B-spline fitted to its landmark grid.
    fn generalization_of(shapes: &[Vec<Point3>]) -> crate::ssm::evaluate::ModelEvaluation {
        use crate::spline::GridOrder;
        use crate::spline::fit::{FitOptions as SplineFit, fit_uniform_grid};
        let surfaces: Vec<_> = shapes
            .iter()
            .map(|x| {
                fit_uniform_grid(x, GRID, GridOrder::USlowest, &SplineFit::default())
                    .unwrap()
                    .0
            })
            .collect();
        let options = crate::ssm::evaluate::EvaluateOptions {
            specificity_samples: 4,
            ..Default::default()
        };
        crate::ssm::evaluate::evaluate(
            &surfaces,
            shapes,
            GRID,
            crate::ssm::pca::Weighting::Uniform,
            &options,
        )
        .unwrap()
    }

    fn cohort(n: u64) -> Vec<SynthAorta> {
        (0..n)
            .map(|seed| {
                generate(&SynthOptions {
                    seed,
                    target_faces: 20_000,
                    noise_mm: 0.0,
                    n_holes: 0,
                    coronary_stumps: false,
                })
                .unwrap()
            })
            .collect()
    }

    #[test]
    fn leave_one_out_fit_of_a_corrupted_scan_follows_the_clean_surface() {
        let cases = cohort(6);
        // Rigidly aligned landmarks keep the size in the modes, so the pose is rigid. (A
        // scale-normalized model with a similarity pose is printed below: there the scan's cut
        // end leaves length unobserved and the fit trades scale against the modes.)
        let shapes = landmarks(&cases[..5], false);
        let model = ShapeModel::from_pca(&pca(&shapes, None).unwrap(), GRID).unwrap();
        // The model's ends are hand-placed 5 mm inside the cuts, not where a trim of the scan
        // puts them, and the scan is cut short at one end: not a scan that holds the model's
        // ends, though `auto` cannot tell (both ends are open loops).
        let rigid = FitOptions {
            allow_scale: false,
            end_to_end: EndToEnd::Off,
            ..FitOptions::default()
        };
        let left_out = &cases[5];
        let scan = corrupt(
            &left_out.mesh,
            &CorruptOptions {
                seed: 7,
                drop_share: 0.15,
                n_patches: 4,
                noise_mm: 0.3,
                cut_end: true,
                ..Default::default()
            },
        )
        .unwrap();
        // A pose far from the model frame: rotated about x by 0.5 rad and moved.
        let (s, c) = 0.5f64.sin_cos();
        let pose = Similarity {
            rotation: [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]],
            translation: [40.0, -25.0, 10.0],
            scale: 1.0,
        };
        let scan = pose.apply_mesh(&scan);
        let clean = pose.apply_mesh(&left_out.truth.clean);
        let clean_loc = MeshLocator::new(&clean);
        let fitted = fit(&model, &scan, &rigid).unwrap();
        let mean_only = distance_stats(&fitted.report.pose.apply_all(&model.mean), &clean_loc);
        let to_clean = distance_stats(&fitted.points, &clean_loc);
        let model_to_clean = distance_stats(&fitted.model_points, &clean_loc);
        // Where the scan has data (a fitted point within 1 mm of it) and where it has none
        // (holes, the cut end): the first follows the scan, the second is the model's guess.
        let scan_loc = MeshLocator::new(&scan);
        let (mut with, mut without) = (Vec::new(), Vec::new());
        for p in &fitted.points {
            let d = clean_loc.closest(*p).distance;
            if scan_loc.closest(*p).distance <= 1.0 {
                with.push(d);
            } else {
                without.push(d);
            }
        }
        let (with, without) = (stats_of(with), stats_of(without));
        // The model's generalization error at its mode count (leave-one-out over all six).
        let g = generalization_of(&landmarks(&cases, false));
        let g4 = g
            .generalization
            .iter()
            .find(|m| m.modes == model.n_modes())
            .unwrap()
            .value;
        eprintln!(
            "LOO fit: fitted->clean RMS {:.3} mm (p95 {:.3}, max {:.3}; with data {:.3} on {}, \
             without {:.3} on {}); model-only {:.3}; mean in the fitted pose {:.3}; \
             generalization at {} modes {g4:.3}; report {:?}",
            to_clean.rms,
            to_clean.p95,
            to_clean.max,
            with.rms,
            with.n_points,
            without.rms,
            without.n_points,
            model_to_clean.rms,
            mean_only.rms,
            model.n_modes(),
            fitted.report
        );
        // For the record: a scale-normalized model and a similarity pose.
        let normalized = landmarks(&cases[..5], true);
        let model_s = ShapeModel::from_pca(&pca(&normalized, None).unwrap(), GRID).unwrap();
        let fitted_s = fit(
            &model_s,
            &scan,
            &FitOptions {
                end_to_end: EndToEnd::Off,
                ..FitOptions::default()
            },
        )
        .unwrap();
        let raw: Vec<Vec<Point3>> = cases
            .iter()
            .map(|c| raw_landmarks(&c.truth.shape))
            .collect();
        let w = vec![1.0; raw[0].len()];
        let true_scale = crate::mesh::align::umeyama(&raw[5], &raw[0], &w, true).scale;
        eprintln!(
            "LOO similarity variant: fitted->clean RMS {:.3} mm; scale true {:.4}, fitted {:.4}",
            distance_stats(&fitted_s.points, &clean_loc).rms,
            1.0 / true_scale,
            fitted_s.report.pose.scale
        );
        assert!(
            fitted.report.converged
                || fitted.report.iterations >= FitOptions::default().max_iterations
        );
        // The bound (1.5 x generalization), here on an analytic-tube case against
        // landmark-to-surface generalization (what training reports): 1.46 (0.380 vs 0.261 mm;
        // 1.82 before the residuals were measured in the scan's frame). The preprocessed
        // cohorts are checked in `tests/fit.rs`.
        assert!(
            to_clean.rms <= 1.5 * g4,
            "fitted RMS to the clean surface {} vs generalization {g4}",
            to_clean.rms
        );
        assert!(with.rms < 0.3, "where the scan has data: {with:?}");
        assert!(
            model_to_clean.rms < mean_only.rms,
            "the modes should explain part of the shape"
        );
        assert!(fitted.report.scan_to_fit.within_1mm > 0.9);
        // The refinement keeps the closed tube closed: the seam columns are one.
        let [nu, nv] = GRID;
        assert!(model.is_closed_tube());
        assert!((0..nv).all(|j| fitted.points[j] == fitted.points[(nu - 1) * nv + j]));
    }

    #[test]
    fn a_model_sample_in_a_new_pose_is_recovered() {
        let cases = cohort(5);
        let shapes = landmarks(&cases, true);
        let model = ShapeModel::from_pca(&pca(&shapes, None).unwrap(), GRID).unwrap();
        let beta = [0.8, -0.5, 0.3];
        let target = model.mesh(model.sample(&beta).unwrap()).unwrap();
        let pose = Similarity {
            rotation: [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
            translation: [5.0, 3.0, -2.0],
            scale: 1.0,
        };
        let scan = pose.apply_mesh(&target);
        // The model's ends are the scan's end loops (`end_trim: None`): `auto` pulls the end
        // rings onto them.
        let opts = FitOptions {
            regularization: 1e-6,
            refine: None,
            end_trim: None,
            ..Default::default()
        };
        let f = fit(&model, &scan, &opts).unwrap();
        for (k, b) in beta.iter().enumerate() {
            assert!(
                (f.report.coefficients[k] - b).abs() < 0.05,
                "{:?}",
                f.report.coefficients
            );
        }
        assert!(
            f.report.fit_to_scan.rms < 0.05,
            "{:?}",
            f.report.fit_to_scan
        );
    }

    #[test]
    fn bad_options_are_refused() {
        let shapes: Vec<Vec<Point3>> = (0..3)
            .map(|s| {
                (0..12)
                    .map(|l| [l as f64, (s * l) as f64 * 0.1, (l % 3) as f64])
                    .collect()
            })
            .collect();
        let model = ShapeModel::from_pca(&pca(&shapes, None).unwrap(), [3, 4]).unwrap();
        let scan = model.mesh(model.mean.clone()).unwrap();
        let bad = FitOptions {
            noise_mm: 0.0,
            ..Default::default()
        };
        assert!(matches!(
            fit(&model, &scan, &bad),
            Err(FitError::BadOption(_))
        ));
        let tiny = Mesh::new(
            vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            vec![[0, 1, 2]],
        )
        .unwrap();
        assert!(matches!(
            fit(&model, &tiny, &FitOptions::default()),
            Err(FitError::ScanTooSmall(3))
        ));
    }
}
