//! Model quality as a function of the number of modes (SPEC 1.3, paper section 4):
//! generalization (leave-one-out reconstruction error), specificity (error of seeded random
//! model samples to the nearest training shape) and compactness (cumulative variance), each
//! with its standard error.
//!
//! Generalization and specificity are landmark-to-SURFACE distances: a reconstructed or sampled
//! landmark is compared with the closest point of the training surface, not with the landmark of
//! the same index, because landmark-to-landmark errors reward a bad correspondence (landmarks
//! crowded together reconstruct each other well while missing most of the surface).

use crate::mesh::Point3;
use crate::spline::BSplineSurface;
use crate::spline::SplineError;
use crate::spline::project::{ClosestPoint, Foot, ProjectOptions, Projector};
use crate::ssm::pca::{
    Pca, PcaError, Weighting, area_weights, mean_shape, normalized_weights, pca, sorted_eigen,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;

/// Settings of the evaluation.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct EvaluateOptions {
    /// Random model samples for specificity (default 100; reported).
    pub specificity_samples: usize,
    /// Seed of the specificity samples (default 0; reported).
    pub seed: u64,
    /// Distances use every `landmark_stride`-th landmark (default 1: all), to bound the cost
    /// of specificity (`samples x modes x shapes x landmarks` projections).
    pub landmark_stride: usize,
    /// Curves stop at this many modes (default 20), bounding the cost for large sets.
    pub max_modes: usize,
    /// Generalization leaves out every shape in turn up to this many shapes (default 50);
    /// beyond, this many evenly spaced shapes (`k n_S / max_left_out`, k = 0..max_left_out),
    /// each against the exact model of all the others (reported as `left_out`).
    pub max_left_out: usize,
    /// Specificity's nearest training surface is searched among every shape up to this many
    /// shapes (default 100); beyond, among this many shapes nearest to the sample by
    /// landmark distance (reported as `nearest_candidates`), which can only over-estimate.
    pub nearest_candidates: usize,
    pub project: ProjectOptions,
}

impl Default for EvaluateOptions {
    fn default() -> Self {
        Self {
            specificity_samples: 100,
            seed: 0,
            landmark_stride: 1,
            max_modes: 20,
            max_left_out: 50,
            nearest_candidates: 100,
            project: ProjectOptions::default(),
        }
    }
}

/// Why a model could not be evaluated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvaluateError {
    #[error("generalization needs at least 3 shapes (a leave-one-out model of 2), got {0}")]
    TooFewShapes(usize),
    #[error("{surfaces} surfaces but {landmarks} landmark sets; give one per shape")]
    CountMismatch { surfaces: usize, landmarks: usize },
    #[error(
        "specificity_samples, landmark_stride, max_modes, max_left_out and nearest_candidates \
         must be at least 1"
    )]
    BadOptions,
    #[error(transparent)]
    Pca(#[from] PcaError),
    #[error(transparent)]
    Spline(#[from] SplineError),
}

/// One point of a curve: the value for the first `modes` modes and its standard error.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModeValue {
    pub modes: usize,
    pub value: f64,
    pub std_error: f64,
}

/// The three curves (SPEC model `evaluation` fields).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelEvaluation {
    /// Mean landmark-to-surface distance of the left-out shape's reconstruction (mm), modes
    /// 1..=n_S-2; standard error over the left-out shapes.
    pub generalization: Vec<ModeValue>,
    /// Mean landmark-to-surface distance of a random sample to the nearest training surface
    /// (mm), modes 1..=n_S-1; standard error over the samples.
    pub specificity: Vec<ModeValue>,
    /// Cumulative variance sum_(m<=M) lambda_m (mm^2), modes 1..=n_S-1; standard error
    /// sum_(m<=M) sqrt(2 / n_S) lambda_m (the sampling error of eigenvalues).
    pub compactness: Vec<ModeValue>,
    pub specificity_samples: usize,
    pub seed: u64,
    /// Shapes left out in turn for generalization (n_S unless `max_left_out` sampled them).
    #[serde(default)]
    pub left_out: usize,
    /// Shapes searched for each specificity sample's nearest surface (n_S unless
    /// `nearest_candidates` limited it).
    #[serde(default)]
    pub nearest_candidates: usize,
}

fn model(shapes: &[Vec<Point3>], grid: [usize; 2], weighting: Weighting) -> Result<Pca, PcaError> {
    let w = match weighting {
        Weighting::Area => Some(area_weights(&mean_shape(shapes), grid)),
        Weighting::Uniform => None,
    };
    pca(shapes, w.as_deref())
}

/// Weighted least-squares coefficients (in units of sqrt(lambda_k) phi_k, i.e. standard
/// deviations) of `x - mean` on the first `m` modes. The modes are w-orthogonal with weighted
/// mean square 1, so each coefficient is a weighted projection.
fn project_on_modes(p: &Pca, x: &[Point3], m: usize) -> Vec<f64> {
    let np = x.len() as f64;
    (0..m.min(p.modes.len()))
        .map(|k| {
            let s = p.eigenvalues[k].max(0.0).sqrt();
            if s == 0.0 {
                return 0.0;
            }
            let dot: f64 = (0..x.len())
                .map(|l| {
                    let d = crate::mesh::vec3::sub(x[l], p.mean[l]);
                    p.weights[l] * crate::mesh::vec3::dot(d, p.modes[k][l])
                })
                .sum();
            dot / np / s
        })
        .collect()
}

fn mean_and_se(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    if values.len() < 2 {
        return (mean, 0.0);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

/// Mean distance of every `stride`-th point of `x` to the surface.
fn mean_distance(proj: &Projector, x: &[Point3], stride: usize) -> f64 {
    let pts: Vec<Point3> = x.iter().step_by(stride).copied().collect();
    let d: f64 = proj.project_all(&pts).iter().map(|c| c.distance).sum();
    d / pts.len() as f64
}

/// Evaluates the model of `landmarks` (one set per shape on `grid`, u slowest) against the
/// training `surfaces` they were taken from.
///
/// The figures are those of [`evaluate_reference`] (the tests hold them equal to 1e-9 mm),
/// computed without its two costs:
/// - Generalization needs, per left-out shape, only the eigenpairs of the other shapes'
///   n_S - 1 square Gram matrix and its cross products with the left-out shape: the
///   coefficients `phi_k . W (x_i - mean)` are `v_k . Xc^T W (x_i - mean) / sqrt((n - 1)
///   lambda_k)`, and the modes are formed only at the landmarks the distances use, not at
///   every landmark for every mode. From 12 shapes on the Gram matrix is faer's blocked
///   product (a fixed row split, so the bits do not depend on the thread count).
/// - Specificity's distances (samples x modes x shapes x landmarks of them) are each one
///   Newton run on the surface's polynomial patches, started from where the same landmark's
///   closest point was one mode count before (from the mean's closest points at first): the
///   sample moves by one mode's share. A run that does not converge or ends on the domain's
///   boundary (a closed tube's seam) takes the global projection too. Generalization's few
///   distances take the global projection, as the reference.
/// - Specificity's nearest surface: every landmark keeps a lower bound of its distance to
///   every surface (exact where last projected, less the distance from there to where the
///   landmark is now: the distance to a set is 1-Lipschitz). The last mode count's nearest shape is tried
///   first, then the others by their bounds; a shape whose bounds already exceed the best
///   complete sum is skipped, and a sum stops once its exact part plus the remaining bounds
///   exceeds it. The minimum stays exact.
pub fn evaluate(
    surfaces: &[BSplineSurface],
    landmarks: &[Vec<Point3>],
    grid: [usize; 2],
    weighting: Weighting,
    options: &EvaluateOptions,
) -> Result<ModelEvaluation, EvaluateError> {
    check_inputs(surfaces.len(), landmarks.len(), options)?;
    evaluate_on(
        &prepare(surfaces, options)?,
        landmarks,
        grid,
        weighting,
        options,
    )
}

/// The training surfaces prepared for [`evaluate_on`] with `options.project`: one
/// [`Projector`] each, built in parallel.
pub fn prepare<'s>(
    surfaces: &'s [BSplineSurface],
    options: &EvaluateOptions,
) -> Result<Vec<Projector<'s>>, EvaluateError> {
    Ok(surfaces
        .par_iter()
        .map(|s| Projector::new(s, options.project.clone()))
        .collect::<Result<Vec<_>, _>>()?)
}

/// [`evaluate`] against training surfaces already [`prepare`]d with the same `options`, so
/// that several landmark sets on the same surfaces (training's identity and optimized
/// correspondences) share one preparation.
pub fn evaluate_on(
    projectors: &[Projector<'_>],
    landmarks: &[Vec<Point3>],
    grid: [usize; 2],
    weighting: Weighting,
    options: &EvaluateOptions,
) -> Result<ModelEvaluation, EvaluateError> {
    let n = landmarks.len();
    check_inputs(projectors.len(), n, options)?;
    let np = landmarks[0].len();
    for (i, s) in landmarks.iter().enumerate() {
        if s.len() != np {
            return Err(PcaError::LandmarkCount {
                shape: i,
                expected: np,
                got: s.len(),
            }
            .into());
        }
    }
    let used: Vec<usize> = (0..np).step_by(options.landmark_stride).collect();
    // Generalization.
    let m_loo = (n - 2).min(options.max_modes);
    let left_out: Vec<usize> = if n <= options.max_left_out {
        (0..n).collect()
    } else {
        (0..options.max_left_out)
            .map(|k| k * n / options.max_left_out)
            .collect()
    };
    let loo: Vec<Result<Vec<f64>, PcaError>> = left_out
        .par_iter()
        .map(|&i| {
            let members: Vec<usize> = (0..n).filter(|&j| j != i).collect();
            let sub = SubModel::new(landmarks, &members, grid, weighting, &used, m_loo)?;
            let s = sub.coefficients_scaled(landmarks, &members, &landmarks[i]);
            let mut x: Vec<Point3> = used.iter().map(|&l| sub.mean[l]).collect();
            let recon: Vec<Vec<Point3>> = (0..m_loo)
                .map(|k| {
                    sub.add_mode(&mut x, k, s[k]);
                    x.clone()
                })
                .collect();
            // Per landmark the first mode count's distance by the global search, each next
            // one's started from the last closest point (`project_from`, which takes the
            // global search wherever the start could matter: a reconstruction can lie a few
            // mm off its shape, near a sinus bulge or the seam, with more than one local
            // closest point).
            let proj = &projectors[i];
            let d: Vec<Vec<f64>> = (0..x.len())
                .into_par_iter()
                .map(|t| {
                    let (c, mut foot) = proj.project_quick_foot(recon[0][t]);
                    let mut out = Vec::with_capacity(m_loo);
                    out.push(c.distance);
                    for r in &recon[1..] {
                        let c;
                        (c, foot) = proj.project_from_foot(r[t], &foot);
                        out.push(c.distance);
                    }
                    out
                })
                .collect();
            // Summed in landmark order, as the reference sums them.
            Ok((0..m_loo)
                .map(|k| d.iter().map(|v| v[k]).sum::<f64>() / x.len() as f64)
                .collect())
        })
        .collect();
    let loo = loo.into_iter().collect::<Result<Vec<_>, _>>()?;
    let generalization = curve(&loo, m_loo);

    // Specificity: the draws in a fixed order up front (as the reference), so the results do
    // not depend on the thread count; sample s with m modes uses the first m entries of draw s.
    let all: Vec<usize> = (0..n).collect();
    let nm = (n - 1).min(options.max_modes);
    let full = SubModel::new(landmarks, &all, grid, weighting, &used, nm)?;
    let draws = draws(options, nm);
    let candidates = n.min(options.nearest_candidates);
    let used_lm: Vec<Vec<Point3>> = landmarks
        .iter()
        .map(|s| used.iter().map(|&l| s[l]).collect())
        .collect();
    // The mean's used landmarks projected onto every surface: the warm starts of every
    // sample's projections and the start of its lower bounds.
    let mean_used: Vec<Point3> = used.iter().map(|&l| full.mean[l]).collect();
    let at_mean: Vec<Vec<(ClosestPoint, Foot)>> = projectors
        .par_iter()
        .map(|p| mean_used.iter().map(|&x| p.project_quick_foot(x)).collect())
        .collect();
    let spec: Vec<Vec<f64>> = draws
        .par_iter()
        .map(|beta| {
            let mut x = mean_used.clone();
            let mut warm: Vec<Vec<Foot>> = at_mean
                .iter()
                .map(|c| c.iter().map(|c| c.1).collect())
                .collect();
            // lb[j][t] <= |x_t - S_j|: the exact distance d where x_t was last projected onto
            // S_j (at the point a, kept in `anchor`), less |x_t - a| (the distance to a set is
            // 1-Lipschitz). Measured from a, not summed over the modes' steps since: steps
            // along different modes partly cancel, so this bound is never looser.
            let mut anchor: Vec<Vec<(Point3, f64)>> = at_mean
                .iter()
                .map(|c| {
                    mean_used
                        .iter()
                        .zip(c)
                        .map(|(&a, c)| (a, c.0.distance))
                        .collect()
                })
                .collect();
            let mut lb: Vec<Vec<f64>> = at_mean
                .iter()
                .map(|c| c.iter().map(|c| c.0.distance).collect())
                .collect();
            let mut order_scratch = Vec::with_capacity(x.len());
            let mut est = vec![vec![0.0; x.len()]; n];
            (0..nm)
                .map(|k| {
                    let sd = beta[k] * full.eigenvalues[k].max(0.0).sqrt();
                    full.add_mode(&mut x, k, sd);
                    if sd != 0.0 {
                        for (l, a) in lb.iter_mut().zip(&anchor) {
                            for ((l, &(p, d)), xt) in l.iter_mut().zip(a).zip(&x) {
                                let moved = crate::mesh::vec3::norm(crate::mesh::vec3::sub(*xt, p));
                                *l = (d - moved).max(0.0);
                            }
                        }
                    }
                    let mut order: Vec<usize> = (0..n).collect();
                    if candidates < n {
                        // The shapes nearest by landmark distance.
                        let d2: Vec<f64> = used_lm
                            .iter()
                            .map(|y| {
                                x.iter()
                                    .zip(y)
                                    .map(|(a, b)| {
                                        let d = crate::mesh::vec3::sub(*a, *b);
                                        crate::mesh::vec3::dot(d, d)
                                    })
                                    .sum::<f64>()
                            })
                            .collect();
                        order.sort_by(|&a, &b| d2[a].total_cmp(&d2[b]).then(a.cmp(&b)));
                        order.truncate(candidates);
                    }
                    // The likely nearest first (by the sum of each landmark's distance
                    // estimated from where it was last projected): the best complete sum
                    // comes early and the others stop, or never start. The order decides
                    // the work only, never the result.
                    let bound: Vec<f64> = lb.iter().map(|l| l.iter().sum()).collect();
                    let mut guess = vec![0.0; n];
                    if order.len() > 1 {
                        for &j in &order {
                            for ((e, f), &p) in est[j].iter_mut().zip(&warm[j]).zip(&x) {
                                *e = f.estimate(p);
                            }
                            guess[j] = est[j].iter().sum();
                        }
                    }
                    order.sort_by(|&a, &b| guess[a].total_cmp(&guess[b]).then(a.cmp(&b)));
                    let mut best = f64::INFINITY;
                    for &j in &order {
                        if bound[j] > best {
                            continue;
                        }
                        if let Some(d) = bounded_sum(
                            &projectors[j],
                            &x,
                            &mut warm[j],
                            &mut lb[j],
                            &mut anchor[j],
                            &est[j],
                            bound[j],
                            best,
                            &mut order_scratch,
                        ) && d < best
                        {
                            best = d;
                        }
                    }
                    best / x.len() as f64
                })
                .collect()
        })
        .collect();
    let specificity = curve(&spec, nm);
    let compactness = compactness(&full.eigenvalues, nm, n);
    Ok(ModelEvaluation {
        generalization,
        specificity,
        compactness,
        specificity_samples: options.specificity_samples,
        seed: options.seed,
        left_out: left_out.len(),
        nearest_candidates: candidates,
    })
}

impl ModelEvaluation {
    /// The largest difference of any value or standard error from `other`'s, per curve
    /// (generalization, specificity, compactness), over the mode counts both have.
    pub fn largest_difference(&self, other: &ModelEvaluation) -> [f64; 3] {
        let mut out = [0.0f64; 3];
        for (o, (ca, cb)) in out.iter_mut().zip([
            (&self.generalization, &other.generalization),
            (&self.specificity, &other.specificity),
            (&self.compactness, &other.compactness),
        ]) {
            for (x, y) in ca.iter().zip(cb) {
                *o = o
                    .max((x.value - y.value).abs())
                    .max((x.std_error - y.std_error).abs());
            }
        }
        out
    }
}

/// Mean and standard error per mode count of `values[item][m - 1]`, m = 1..=modes.
fn curve(values: &[Vec<f64>], modes: usize) -> Vec<ModeValue> {
    (1..=modes)
        .map(|m| {
            let v: Vec<f64> = values.iter().map(|e| e[m - 1]).collect();
            let (value, std_error) = mean_and_se(&v);
            ModeValue {
                modes: m,
                value,
                std_error,
            }
        })
        .collect()
}

/// The specificity samples' standard normal coefficients, `nm` per sample, drawn up front in
/// a fixed order from the seed (so nothing depends on the thread count).
fn draws(options: &EvaluateOptions, nm: usize) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    (0..options.specificity_samples)
        .map(|_| (0..nm).map(|_| StandardNormal.sample(&mut rng)).collect())
        .collect()
}

/// Cumulative variance of the first `modes` eigenvalues of an `n`-shape model, each with
/// its standard error `sqrt(2 / n)` times the value (the sampling error of eigenvalues).
fn compactness(eigenvalues: &[f64], modes: usize, n: usize) -> Vec<ModeValue> {
    let k = (2.0 / n as f64).sqrt();
    let mut acc = 0.0;
    eigenvalues
        .iter()
        .take(modes)
        .enumerate()
        .map(|(m, l)| {
            acc += l;
            ModeValue {
                modes: m + 1,
                value: acc,
                std_error: k * acc,
            }
        })
        .collect()
}

/// Sum of the distances of `x` to the projector's surface, each Newton run started from the
/// landmark's foot in `warm` (which is then set to where the run ended); `lb` (lower bounds of
/// each distance, summing to `lb_sum`) set to the exact distances found and `anchor` to where
/// they were found; `None` as soon as the exact partial sum plus the remaining lower bounds
/// exceeds `bound` (a sum that cannot be the smallest).
///
/// When a sum can stop, the landmarks that should raise it most (`est`, a guess of each
/// distance from its foot, less `lb`) go first, so a sum that cannot win stops early; a
/// complete sum is added up in landmark order, as the reference adds it. `order` is scratch
/// space.
#[allow(clippy::too_many_arguments)]
fn bounded_sum(
    proj: &Projector,
    x: &[Point3],
    warm: &mut [Foot],
    lb: &mut [f64],
    anchor: &mut [(Point3, f64)],
    est: &[f64],
    lb_sum: f64,
    bound: f64,
    order: &mut Vec<usize>,
) -> Option<f64> {
    order.clear();
    order.extend(0..x.len());
    let first = LIKELIEST_FIRST.min(x.len());
    if first > 0 && first < x.len() && bound.is_finite() {
        let gain = |t: usize| est[t] - lb[t];
        let by_gain = |&a: &usize, &b: &usize| gain(b).total_cmp(&gain(a)).then(a.cmp(&b));
        order.select_nth_unstable_by(first - 1, by_gain);
        order[..first].sort_unstable_by(by_gain);
    }
    let mut sum = 0.0;
    let mut rest = lb_sum;
    for &t in order.iter() {
        rest -= lb[t];
        let c;
        (c, warm[t]) = proj.project_from_foot(x[t], &warm[t]);
        lb[t] = c.distance;
        anchor[t] = (x[t], c.distance);
        sum += c.distance;
        // `rest` shrunk by a relative 1e-12, so its rounding never stops the smallest sum.
        if sum + rest.max(0.0) * (1.0 - 1e-12) > bound {
            return None;
        }
    }
    // Every distance is exact now: the sum in landmark order.
    Some(lb.iter().sum())
}

/// How many of the landmarks with the largest expected gain [`bounded_sum`] projects first.
const LIKELIEST_FIRST: usize = 64;

/// The PCA of the shapes `members` (the same mean, weights, Gram matrix and eigenpairs as
/// [`pca`] of those shapes), with its first modes formed only at the landmarks `used`.
struct SubModel {
    /// Every landmark.
    mean: Vec<Point3>,
    weights: Vec<f64>,
    eigenvalues: Vec<f64>,
    gram_vectors: Vec<Vec<f64>>,
    /// `modes[k][t]`: mode k at landmark `used[t]`.
    modes: Vec<Vec<Point3>>,
}

impl SubModel {
    fn new(
        landmarks: &[Vec<Point3>],
        members: &[usize],
        grid: [usize; 2],
        weighting: Weighting,
        used: &[usize],
        keep: usize,
    ) -> Result<Self, PcaError> {
        let n = members.len();
        if n < 2 {
            return Err(PcaError::TooFewShapes(n));
        }
        let np = landmarks[members[0]].len();
        let nf = n as f64;
        let mean: Vec<Point3> = (0..np)
            .map(|p| {
                let mut m = [0.0; 3];
                for &i in members {
                    for d in 0..3 {
                        m[d] += landmarks[i][p][d];
                    }
                }
                m.map(|x| x / nf)
            })
            .collect();
        let weights = match weighting {
            Weighting::Area => normalized_weights(Some(&area_weights(&mean, grid)), np)?,
            Weighting::Uniform => normalized_weights(None, np)?,
        };
        let mut gram = vec![0.0; n * n];
        if n >= GRAM_BLOCKED_FROM {
            // Xc and W Xc as column-major 3 n_P x n matrices for faer's blocked product.
            let rows = 3 * np;
            let mut xc = vec![0.0; rows * n];
            let mut wxc = vec![0.0; rows * n];
            xc.par_chunks_mut(rows)
                .zip(wxc.par_chunks_mut(rows))
                .zip(members.par_iter())
                .for_each(|((c, wc), &i)| {
                    for p in 0..np {
                        for d in 0..3 {
                            let v = landmarks[i][p][d] - mean[p][d];
                            c[3 * p + d] = v;
                            wc[3 * p + d] = weights[p] * v;
                        }
                    }
                });
            crate::ssm::objective::blocked_gram(&xc, &wxc, rows, n, &mut gram);
        } else {
            for a in 0..n {
                for b in a..n {
                    let (sa, sb) = (&landmarks[members[a]], &landmarks[members[b]]);
                    let mut acc = 0.0;
                    for p in 0..np {
                        let m = mean[p];
                        acc += weights[p]
                            * ((sa[p][0] - m[0]) * (sb[p][0] - m[0])
                                + (sa[p][1] - m[1]) * (sb[p][1] - m[1])
                                + (sa[p][2] - m[2]) * (sb[p][2] - m[2]));
                    }
                    gram[a * n + b] = acc;
                    gram[b * n + a] = acc;
                }
            }
        }
        let c = 1.0 / ((n - 1) as f64 * np as f64);
        let (eigenvalues, gram_vectors) = sorted_eigen(n, |a, b| c * gram[a.min(b) * n + a.max(b)]);
        let modes = gram_vectors
            .iter()
            .zip(&eigenvalues)
            .take(keep)
            .map(|(v, &l)| {
                let denom = ((n - 1) as f64 * l.max(0.0)).sqrt();
                used.iter()
                    .map(|&p| {
                        let mut m = [0.0; 3];
                        for (a, &i) in members.iter().enumerate() {
                            for d in 0..3 {
                                m[d] += (landmarks[i][p][d] - mean[p][d]) * v[a];
                            }
                        }
                        if denom > 0.0 {
                            m.map(|x| x / denom)
                        } else {
                            [0.0; 3]
                        }
                    })
                    .collect()
            })
            .collect();
        Ok(Self {
            mean,
            weights,
            eigenvalues,
            gram_vectors,
            modes,
        })
    }

    /// The least-squares coefficients of `x - mean` on the formed modes (as
    /// `project_on_modes`), times `sqrt(lambda_k)`: mm along each unit-RMS mode. Through the
    /// Gram form: one weighted cross product of `x` with every member, no mode at every landmark.
    fn coefficients_scaled(
        &self,
        landmarks: &[Vec<Point3>],
        members: &[usize],
        x: &[Point3],
    ) -> Vec<f64> {
        let n = members.len();
        let np = x.len() as f64;
        let cross: Vec<f64> = members
            .iter()
            .map(|&j| {
                let s = &landmarks[j];
                let mut acc = 0.0;
                for (p, m) in self.mean.iter().enumerate() {
                    acc += self.weights[p]
                        * ((x[p][0] - m[0]) * (s[p][0] - m[0])
                            + (x[p][1] - m[1]) * (s[p][1] - m[1])
                            + (x[p][2] - m[2]) * (s[p][2] - m[2]));
                }
                acc
            })
            .collect();
        (0..self.modes.len())
            .map(|k| {
                let l = self.eigenvalues[k].max(0.0);
                let s = l.sqrt();
                let denom = ((n - 1) as f64 * l).sqrt();
                if s == 0.0 || denom == 0.0 {
                    return 0.0;
                }
                let dot: f64 = self.gram_vectors[k]
                    .iter()
                    .zip(&cross)
                    .map(|(v, g)| v * g)
                    .sum::<f64>()
                    / denom;
                // beta_k sqrt(lambda_k), beta_k = dot / n_P / sqrt(lambda_k).
                (dot / np / s) * s
            })
            .collect()
    }

    /// `x += sd * mode_k` at the used landmarks (nothing for a zero `sd`, as `synthesize`).
    fn add_mode(&self, x: &mut [Point3], k: usize, sd: f64) {
        if sd == 0.0 {
            return;
        }
        for (o, m) in x.iter_mut().zip(&self.modes[k]) {
            for d in 0..3 {
                o[d] += sd * m[d];
            }
        }
    }
}

/// Left-out models of at least this many shapes get their Gram matrix from faer's blocked
/// product (as the objective's, `objective::BLOCKED_FROM_SHAPES`).
const GRAM_BLOCKED_FROM: usize = 12;

/// The direct computation of [`evaluate`]'s figures, kept as the reference the tests compare
/// it with: a fresh PCA of the n_S - 1 other shapes per left-out shape, and every distance by
/// a global projection (sample-tree search, two Newton starts). It ignores `max_left_out` and
/// `nearest_candidates` (every shape is left out and searched). Slow: for tests and checks.
pub fn evaluate_reference(
    surfaces: &[BSplineSurface],
    landmarks: &[Vec<Point3>],
    grid: [usize; 2],
    weighting: Weighting,
    options: &EvaluateOptions,
) -> Result<ModelEvaluation, EvaluateError> {
    let n = landmarks.len();
    check_inputs(surfaces.len(), n, options)?;
    let stride = options.landmark_stride;
    let projectors = surfaces
        .iter()
        .map(|s| Projector::new(s, options.project.clone()))
        .collect::<Result<Vec<_>, _>>()?;

    // Generalization: errors[i][m - 1] for left-out shape i with m modes.
    let m_loo = (n - 2).min(options.max_modes);
    let loo: Vec<Result<Vec<f64>, PcaError>> = (0..n)
        .into_par_iter()
        .map(|i| {
            let rest: Vec<Vec<Point3>> = (0..n)
                .filter(|&j| j != i)
                .map(|j| landmarks[j].clone())
                .collect();
            let p = model(&rest, grid, weighting)?;
            let beta = project_on_modes(&p, &landmarks[i], m_loo);
            Ok((1..=m_loo)
                .map(|m| mean_distance(&projectors[i], &p.synthesize(&beta[..m]), stride))
                .collect())
        })
        .collect();
    let loo = loo.into_iter().collect::<Result<Vec<_>, _>>()?;
    let generalization = curve(&loo, m_loo);

    // Specificity: the draws are made up front in a fixed order, so results do not depend on
    // the thread count; sample s with m modes uses the first m entries of draw s.
    let full = model(landmarks, grid, weighting)?;
    let nm = full.modes.len().min(options.max_modes);
    let draws = draws(options, nm);
    let spec: Vec<Vec<f64>> = draws
        .par_iter()
        .map(|beta| {
            (1..=nm)
                .map(|m| {
                    let x = full.synthesize(&beta[..m]);
                    projectors
                        .iter()
                        .map(|pr| mean_distance(pr, &x, stride))
                        .fold(f64::INFINITY, f64::min)
                })
                .collect()
        })
        .collect();
    let specificity = curve(&spec, nm);
    let compactness = compactness(&full.eigenvalues, nm, n);
    Ok(ModelEvaluation {
        generalization,
        specificity,
        compactness,
        specificity_samples: options.specificity_samples,
        seed: options.seed,
        left_out: n,
        nearest_candidates: n,
    })
}

fn check_inputs(surfaces: usize, n: usize, options: &EvaluateOptions) -> Result<(), EvaluateError> {
    if surfaces != n {
        return Err(EvaluateError::CountMismatch {
            surfaces,
            landmarks: n,
        });
    }
    if n < 3 {
        return Err(EvaluateError::TooFewShapes(n));
    }
    check_options(options)
}

fn check_options(o: &EvaluateOptions) -> Result<(), EvaluateError> {
    if o.specificity_samples == 0
        || o.landmark_stride == 0
        || o.max_modes == 0
        || o.max_left_out == 0
        || o.nearest_candidates == 0
    {
        return Err(EvaluateError::BadOptions);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ssm::correspond::tests::reparameterized_tube;
    use crate::ssm::correspond::{CorrespondenceOptions, optimize_correspondence};
    use crate::ssm::optimize::NoCallbacks;
    use crate::ssm::reparam::ReparamOptions;

    #[test]
    fn optimized_correspondence_evaluates_better_than_the_identity() {
        let surfaces = vec![
            reparameterized_tube(0.0, 0.0),
            reparameterized_tube(0.12, 0.1),
            reparameterized_tube(-0.1, 0.12),
            reparameterized_tube(0.06, -0.12),
        ];
        let mut options = CorrespondenceOptions {
            landmarks: [15, 15],
            reparam: ReparamOptions {
                control: [8, 8],
                degree: [2, 2],
            },
            optimize: false,
            ..Default::default()
        };
        let (r0, _) = optimize_correspondence(&surfaces, 0, &options, &mut NoCallbacks).unwrap();
        options.optimize = true;
        let (r1, _) = optimize_correspondence(&surfaces, 0, &options, &mut NoCallbacks).unwrap();
        let eo = EvaluateOptions {
            specificity_samples: 20,
            seed: 3,
            landmark_stride: 2,
            ..Default::default()
        };
        let e0 = evaluate(&surfaces, &r0.landmarks, [15, 15], Weighting::Area, &eo).unwrap();
        let e1 = evaluate(&surfaces, &r1.landmarks, [15, 15], Weighting::Area, &eo).unwrap();
        println!("identity {e0:?}\noptimized {e1:?}");
        assert_eq!(e0.generalization.len(), 2);
        assert_eq!(e0.specificity.len(), 3);
        assert_eq!(e0.compactness.len(), 3);
        // All shapes are the same surface, so every landmark of the optimized model lies on it
        // and model samples stay on it too, while the identity correspondence blurs them.
        assert!(e1.specificity[2].value < 0.5 * e0.specificity[2].value);
        assert!(e1.compactness[2].value < 0.01 * e0.compactness[2].value);
        for c in e0.compactness.windows(2) {
            assert!(c[1].value >= c[0].value);
        }
        // Same seed, same numbers.
        let again = evaluate(&surfaces, &r0.landmarks, [15, 15], Weighting::Area, &eo).unwrap();
        assert_eq!(again, e0);
        // The same figures as the direct computation, for both correspondences and weightings.
        for lm in [&r0.landmarks, &r1.landmarks] {
            for w in [Weighting::Area, Weighting::Uniform] {
                let fast = evaluate(&surfaces, lm, [15, 15], w, &eo).unwrap();
                let slow = evaluate_reference(&surfaces, lm, [15, 15], w, &eo).unwrap();
                assert_same(&fast, &slow, 1e-9);
            }
        }
        // Sampled schemes: fewer left out, and a nearest surface among fewer candidates
        // (never nearer than the exact one).
        let sampled = EvaluateOptions {
            max_left_out: 2,
            nearest_candidates: 1,
            ..eo.clone()
        };
        let s0 = evaluate(
            &surfaces,
            &r0.landmarks,
            [15, 15],
            Weighting::Area,
            &sampled,
        )
        .unwrap();
        assert_eq!((s0.left_out, s0.nearest_candidates), (2, 1));
        assert_eq!((e0.left_out, e0.nearest_candidates), (4, 4));
        for (a, b) in s0.specificity.iter().zip(&e0.specificity) {
            assert!(a.value >= b.value - 1e-12, "{a:?} {b:?}");
        }
        assert_eq!(s0.compactness, e0.compactness);
        assert!(matches!(
            evaluate(
                &surfaces[..2],
                &r0.landmarks[..2],
                [15, 15],
                Weighting::Area,
                &eo
            ),
            Err(EvaluateError::TooFewShapes(2))
        ));
    }

    /// Every figure of `a` and `b` within `tol` (mm, mm^2), the same mode counts.
    pub(crate) fn assert_same(a: &ModelEvaluation, b: &ModelEvaluation, tol: f64) {
        for (ca, cb) in [
            (&a.generalization, &b.generalization),
            (&a.specificity, &b.specificity),
            (&a.compactness, &b.compactness),
        ] {
            assert_eq!(ca.len(), cb.len());
            for (x, y) in ca.iter().zip(cb) {
                assert_eq!(x.modes, y.modes);
                assert!(
                    (x.value - y.value).abs() <= tol && (x.std_error - y.std_error).abs() <= tol,
                    "{x:?} vs {y:?}"
                );
            }
        }
    }

    #[test]
    fn bad_options_are_refused() {
        let surfaces: Vec<BSplineSurface> =
            (0..3).map(|_| reparameterized_tube(0.0, 0.0)).collect();
        let layout = crate::ssm::reparam::Reparam::identity(&ReparamOptions::default()).unwrap();
        let g = crate::ssm::landmarks::LandmarkGrid::new(&layout, [5, 5]).unwrap();
        let lm: Vec<Vec<Point3>> = surfaces.iter().map(|s| g.landmarks(s, &layout).x).collect();
        for o in [
            EvaluateOptions {
                max_left_out: 0,
                ..Default::default()
            },
            EvaluateOptions {
                nearest_candidates: 0,
                ..Default::default()
            },
            EvaluateOptions {
                specificity_samples: 0,
                ..Default::default()
            },
        ] {
            assert_eq!(
                evaluate(&surfaces, &lm, [5, 5], Weighting::Area, &o),
                Err(EvaluateError::BadOptions)
            );
        }
        let mut short = lm.clone();
        short[2].pop();
        assert!(matches!(
            evaluate(
                &surfaces,
                &short,
                [5, 5],
                Weighting::Area,
                &EvaluateOptions::default()
            ),
            Err(EvaluateError::Pca(PcaError::LandmarkCount { .. }))
        ));
    }

    #[test]
    fn leave_one_out_reconstruction_of_a_linear_family_is_exact() {
        // Shapes x_i = a + t_i b with t spread: one mode explains all, so a left-out shape is
        // reconstructed exactly with 1 mode, and its landmarks lie on its own surface.
        let surfaces: Vec<BSplineSurface> = [0.0, 0.1, 0.25, 0.4]
            .iter()
            .map(|&t| {
                let base = reparameterized_tube(0.0, 0.0);
                base.map_control(|p| [p[0] * (1.0 + t), p[1] * (1.0 + t), p[2]])
                    .unwrap()
            })
            .collect();
        let layout = crate::ssm::reparam::Reparam::identity(&ReparamOptions::default()).unwrap();
        let g = crate::ssm::landmarks::LandmarkGrid::new(&layout, [11, 11]).unwrap();
        let lm: Vec<Vec<Point3>> = surfaces.iter().map(|s| g.landmarks(s, &layout).x).collect();
        let e = evaluate(
            &surfaces,
            &lm,
            [11, 11],
            Weighting::Uniform,
            &EvaluateOptions {
                specificity_samples: 5,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(e.generalization[0].value < 1e-6, "{:?}", e.generalization);
        let o = EvaluateOptions {
            specificity_samples: 5,
            ..Default::default()
        };
        let r = evaluate_reference(&surfaces, &lm, [11, 11], Weighting::Uniform, &o).unwrap();
        assert_same(&e, &r, 1e-9);
    }
}
