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
use crate::spline::project::{ProjectOptions, Projector};
use crate::ssm::pca::{Pca, PcaError, Weighting, area_weights, mean_shape, pca};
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
    pub project: ProjectOptions,
}

impl Default for EvaluateOptions {
    fn default() -> Self {
        Self {
            specificity_samples: 100,
            seed: 0,
            landmark_stride: 1,
            max_modes: 20,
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
    #[error("specificity_samples, landmark_stride and max_modes must be at least 1")]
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
pub fn evaluate(
    surfaces: &[BSplineSurface],
    landmarks: &[Vec<Point3>],
    grid: [usize; 2],
    weighting: Weighting,
    options: &EvaluateOptions,
) -> Result<ModelEvaluation, EvaluateError> {
    let n = landmarks.len();
    if surfaces.len() != n {
        return Err(EvaluateError::CountMismatch {
            surfaces: surfaces.len(),
            landmarks: n,
        });
    }
    if n < 3 {
        return Err(EvaluateError::TooFewShapes(n));
    }
    if options.specificity_samples == 0 || options.landmark_stride == 0 || options.max_modes == 0 {
        return Err(EvaluateError::BadOptions);
    }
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
    let generalization = (1..=m_loo)
        .map(|m| {
            let v: Vec<f64> = loo.iter().map(|e| e[m - 1]).collect();
            let (value, std_error) = mean_and_se(&v);
            ModeValue {
                modes: m,
                value,
                std_error,
            }
        })
        .collect();

    // Specificity: the draws are made up front in a fixed order, so results do not depend on
    // the thread count; sample s with m modes uses the first m entries of draw s.
    let full = model(landmarks, grid, weighting)?;
    let nm = full.modes.len().min(options.max_modes);
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let draws: Vec<Vec<f64>> = (0..options.specificity_samples)
        .map(|_| (0..nm).map(|_| StandardNormal.sample(&mut rng)).collect())
        .collect();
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
    let specificity = (1..=nm)
        .map(|m| {
            let v: Vec<f64> = spec.iter().map(|e| e[m - 1]).collect();
            let (value, std_error) = mean_and_se(&v);
            ModeValue {
                modes: m,
                value,
                std_error,
            }
        })
        .collect();

    let k = (2.0 / n as f64).sqrt();
    let mut acc = 0.0;
    let compactness = full
        .eigenvalues
        .iter()
        .take(nm)
        .enumerate()
        .map(|(m, l)| {
            acc += l;
            ModeValue {
                modes: m + 1,
                value: acc,
                std_error: k * acc,
            }
        })
        .collect();
    Ok(ModelEvaluation {
        generalization,
        specificity,
        compactness,
        specificity_samples: options.specificity_samples,
        seed: options.seed,
    })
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
    }
}
