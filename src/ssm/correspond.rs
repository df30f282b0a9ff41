//! Correspondence optimization end to end (SPEC 1.3): from the preprocessed surfaces to the
//! optimized reparameterizations `D_i`, the landmarks `S_i(D_i(u_l))`, the SSM built from them,
//! and the record a training job stores (DL history, lambda_cut, min Jacobian per shape,
//! iterations, seconds).

use crate::mesh::Point3;
use crate::spline::BSplineSurface;
use crate::ssm::jacobian::{CertifyOptions, DetBernstein, JacobianCheck};
use crate::ssm::objective::{Objective, ObjectiveError};
use crate::ssm::optimize::{
    Callbacks, OptimizeError, OptimizeOptions, OptimizeReport, OptimizeStatus, optimize,
};
use crate::ssm::pca::{Pca, PcaError, Weighting, area_weights, mean_shape, pca};
use crate::ssm::reparam::{Reparam, ReparamOptions};

/// Settings of a correspondence run (every field has the SPEC default).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct CorrespondenceOptions {
    /// Landmark grid `[nu, nv]` (default 51 x 51).
    pub landmarks: [usize; 2],
    /// Layout of each `D_i` (default 12 x 12, degree 2).
    pub reparam: ReparamOptions,
    /// Covariance weighting (default area, eq. 4; see [`Weighting`]).
    pub weighting: Weighting,
    /// `false` skips the optimization: the identity correspondence (SPEC `method: "none"`).
    pub optimize: bool,
    pub optimizer: OptimizeOptions,
    /// Settings of the final det J certificate per shape.
    pub certify: CertifyOptions,
}

impl Default for CorrespondenceOptions {
    fn default() -> Self {
        Self {
            landmarks: [51, 51],
            reparam: ReparamOptions::default(),
            weighting: Weighting::Area,
            optimize: true,
            optimizer: OptimizeOptions::default(),
            certify: CertifyOptions::default(),
        }
    }
}

impl CorrespondenceOptions {
    /// The objective of a run with these options over `surfaces`, shape `reference` fixed to
    /// the identity and `lambda_cut` from the identity landmarks.
    pub fn objective<'a>(
        &self,
        surfaces: &'a [BSplineSurface],
        reference: usize,
    ) -> Result<Objective<'a>, ObjectiveError> {
        Objective::new(
            surfaces,
            reference,
            &self.reparam,
            self.landmarks,
            self.weighting,
            None,
        )
    }
}

/// Why a correspondence run failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CorrespondError {
    #[error(transparent)]
    Objective(#[from] ObjectiveError),
    #[error(transparent)]
    Optimize(#[from] OptimizeError),
    #[error(transparent)]
    Pca(#[from] PcaError),
}

/// The optimized correspondence and the model built on it.
#[derive(Debug, Clone)]
pub struct CorrespondenceResult {
    /// `D_i` per shape (the reference's is the identity).
    pub reparams: Vec<Reparam>,
    /// Landmarks `S_i(D_i(u_l))` per shape (mm), on the grid `[nu, nv]`, u slowest.
    pub landmarks: Vec<Vec<Point3>>,
    /// The SSM of those landmarks, with the run's weighting.
    pub pca: Pca,
}

/// The DL record in the SPEC's model fields.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DescriptionLengthRecord {
    pub initial: f64,
    #[serde(rename = "final")]
    pub final_: f64,
    pub iterations: usize,
    /// DL at the start and after every iteration.
    pub history: Vec<f64>,
}

/// What a correspondence run did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CorrespondenceReport {
    pub status: OptimizeStatus,
    pub reference: usize,
    pub grid: [usize; 2],
    pub weighting: Weighting,
    /// Fixed from the identity landmarks (eq. 11), so the run's DL values compare.
    pub lambda_cut: f64,
    pub description_length: DescriptionLengthRecord,
    /// The det J certificate of each `D_i` (SPEC `min_jacobian`, one per shape).
    pub min_jacobian: Vec<JacobianCheck>,
    /// Objective + gradient evaluations and the free parameters optimized.
    pub evaluations: usize,
    pub n_params: usize,
    pub seconds: f64,
    /// The optimizer's own record (empty history when `optimize` is false).
    pub optimizer: Option<OptimizeReport>,
}

/// Optimizes the correspondence of `surfaces` (aligned, same orientation of u and v) with
/// shape `reference` fixed to the identity; `callbacks` gets progress after each iteration and
/// may cancel between iterations (the result is then the last iterate, status `cancelled`).
pub fn optimize_correspondence(
    surfaces: &[BSplineSurface],
    reference: usize,
    options: &CorrespondenceOptions,
    callbacks: &mut dyn Callbacks,
) -> Result<(CorrespondenceResult, CorrespondenceReport), CorrespondError> {
    if rayon::current_thread_index().is_none() {
        // Called from outside the rayon pool, every parallel region of every evaluation would
        // wake a pool thread and put this one to sleep until it is done: on a busy machine
        // that wake-up costs more than the evaluation. Run the whole run on a pool thread
        // instead (`scope` moves it there), where parallel regions start without a hand-off.
        return rayon::scope(|_| run(surfaces, reference, options, callbacks));
    }
    run(surfaces, reference, options, callbacks)
}

fn run(
    surfaces: &[BSplineSurface],
    reference: usize,
    options: &CorrespondenceOptions,
    callbacks: &mut dyn Callbacks,
) -> Result<(CorrespondenceResult, CorrespondenceReport), CorrespondError> {
    let start = std::time::Instant::now();
    let obj = options.objective(surfaces, reference)?;
    let x0 = obj.initial_params();
    let initial = obj.value(&x0)?.value;
    let (x, opt) = if options.optimize {
        let (x, rep) = optimize(&obj, &x0, &options.optimizer, callbacks)?;
        (x, Some(rep))
    } else {
        (x0, None)
    };
    let reparams = obj.reparams(&x)?;
    let landmarks: Vec<Vec<Point3>> = obj.landmarks(&x)?.into_iter().map(|l| l.x).collect();
    let weights = match options.weighting {
        Weighting::Area => Some(area_weights(&mean_shape(&landmarks), options.landmarks)),
        Weighting::Uniform => None,
    };
    let model = pca(&landmarks, weights.as_deref())?;
    // The same evaluation path as the history, so `final` equals the last history entry.
    let final_dl = obj.value(&x)?.value;
    let det = DetBernstein::new(&reparams[reference]);
    let min_jacobian = reparams
        .iter()
        .map(|r| det.certify(r, &options.certify))
        .collect();
    let (status, history, iterations, evaluations) = match &opt {
        Some(r) => (r.status, r.dl_history.clone(), r.iterations, r.evaluations),
        None => (OptimizeStatus::Converged, vec![initial], 0, 1),
    };
    let report = CorrespondenceReport {
        status,
        reference,
        grid: options.landmarks,
        weighting: options.weighting,
        lambda_cut: obj.lambda_cut(),
        description_length: DescriptionLengthRecord {
            initial,
            final_: final_dl,
            iterations,
            history,
        },
        min_jacobian,
        evaluations,
        n_params: obj.n_params(),
        seconds: start.elapsed().as_secs_f64(),
        optimizer: opt,
    };
    Ok((
        CorrespondenceResult {
            reparams,
            landmarks,
            pca: model,
        },
        report,
    ))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::mesh::vec3::dist;
    use crate::ssm::jacobian::CertificateStatus;
    use crate::ssm::optimize::NoCallbacks;

    /// The bulged tube of `objective::tests::tube`, with its control net placed at warped
    /// parameters `(t + a t (1 - t))`: approximately the same surface reparameterized.
    pub(crate) fn warped_tube(n: usize, bulge: f64, at: f64, wu: f64, wv: f64) -> BSplineSurface {
        let warp = |t: f64, a: f64| t + a * t * (1.0 - t);
        let mut control = Vec::with_capacity(n * n);
        for i in 0..n {
            let th = std::f64::consts::TAU * warp(i as f64 / (n - 1) as f64, wu);
            for j in 0..n {
                let t = warp(j as f64 / (n - 1) as f64, wv);
                let r = 12.0
                    * (1.0 + bulge * (-((t - at) / 0.15).powi(2)).exp() * (1.0 + 0.5 * th.cos()));
                control.push([r * th.cos(), r * th.sin(), 100.0 * t]);
            }
        }
        BSplineSurface::clamped([2, 2], [n, n], control).unwrap()
    }

    fn rms_to_reference(lm: &[Vec<Point3>], reference: usize) -> f64 {
        let mut acc = 0.0;
        let mut count = 0;
        for (i, s) in lm.iter().enumerate() {
            if i == reference {
                continue;
            }
            for (a, b) in s.iter().zip(&lm[reference]) {
                acc += dist(*a, *b).powi(2);
                count += 1;
            }
        }
        (acc / count as f64).sqrt()
    }

    /// The bulged tube `T(u, v)` (u around, v along, mm) sampled at `phi(u, v) = (u, v) +
    /// sin(pi u) sin(pi v) (a, b)` (a diffeomorphism fixing the boundary pointwise for
    /// `|a|, |b| < 1 / pi`, like every `D_i`) and fitted with 24 x 24 quadratic control points:
    /// the same shape, reparameterized by `phi`.
    pub(crate) fn reparameterized_tube(a: f64, b: f64) -> BSplineSurface {
        use crate::spline::GridOrder;
        use crate::spline::fit::{FitOptions, fit_uniform_grid};
        use std::f64::consts::PI;
        let m = 60;
        let mut pts = Vec::with_capacity(m * m);
        for i in 0..m {
            for j in 0..m {
                let (u, v) = (i as f64 / (m - 1) as f64, j as f64 / (m - 1) as f64);
                let s = (PI * u).sin() * (PI * v).sin();
                let (u, v) = (u + a * s, v + b * s);
                let th = 2.0 * PI * u;
                let r = 12.0
                    * (1.0 + 0.4 * (-((v - 0.5) / 0.15).powi(2)).exp() * (1.0 + 0.5 * th.cos()));
                pts.push([r * th.cos(), r * th.sin(), 100.0 * v]);
            }
        }
        let opts = FitOptions {
            control: [24, 24],
            ..Default::default()
        };
        fit_uniform_grid(&pts, [m, m], GridOrder::USlowest, &opts)
            .unwrap()
            .0
    }

    #[test]
    fn reparameterized_copies_are_brought_back_to_the_identity_correspondence() {
        let surfaces = vec![
            reparameterized_tube(0.0, 0.0),
            reparameterized_tube(0.12, 0.1),
            reparameterized_tube(-0.1, 0.12),
            reparameterized_tube(0.06, -0.12),
        ];
        let options = CorrespondenceOptions {
            landmarks: [21, 21],
            reparam: ReparamOptions {
                control: [8, 8],
                degree: [2, 2],
            },
            ..Default::default()
        };
        let identity = CorrespondenceOptions {
            optimize: false,
            ..options.clone()
        };
        let (r0, rep0) =
            optimize_correspondence(&surfaces, 0, &identity, &mut NoCallbacks).unwrap();
        let (r1, rep1) = optimize_correspondence(&surfaces, 0, &options, &mut NoCallbacks).unwrap();
        let (e0, e1) = (
            rms_to_reference(&r0.landmarks, 0),
            rms_to_reference(&r1.landmarks, 0),
        );
        println!(
            "landmark RMS to the reference: identity {e0:.3} mm, optimized {e1:.3} mm; DL {} -> {} \
             in {} iterations ({:?})",
            rep1.description_length.initial,
            rep1.description_length.final_,
            rep1.description_length.iterations,
            rep1.status
        );
        assert_eq!(rep0.description_length.iterations, 0);
        assert!(e1 < 0.02 * e0, "identity {e0} vs optimized {e1}");
        assert!(rep1.description_length.final_ < rep1.description_length.initial);
        assert_eq!(rep1.min_jacobian.len(), 4);
        for c in &rep1.min_jacobian {
            assert_eq!(c.status, CertificateStatus::Positive);
            assert!(c.lower_bound > 0.0);
        }
        assert_eq!(r1.reparams[0], Reparam::identity(&options.reparam).unwrap());
        let json = serde_json::to_value(&rep1).unwrap();
        assert!(json["description_length"]["final"].is_number());
    }

    /// The SPEC 4 "optimize" workload: 6 shapes, 30 x 30 degree-2 surfaces, 12 x 12 degree-2
    /// reparameterizations, 51 x 51 landmarks, tolerance 1e-6. Run with
    /// `cargo test --release --lib ssm::correspond -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn timing_optimize_workload() {
        let surfaces: Vec<BSplineSurface> = (0..6)
            .map(|k| {
                let k = k as f64;
                warped_tube(
                    30,
                    0.2 + 0.05 * k,
                    0.35 + 0.05 * k,
                    0.1 * (k - 2.5),
                    0.08 * (2.5 - k),
                )
            })
            .collect();
        let options = CorrespondenceOptions::default();
        let obj = Objective::new(
            &surfaces,
            0,
            &options.reparam,
            [51, 51],
            Weighting::Area,
            None,
        )
        .unwrap();
        let x = obj.initial_params();
        let mut g = vec![0.0; obj.n_params()];
        let reps = 50;
        let t = std::time::Instant::now();
        for _ in 0..reps {
            std::hint::black_box(obj.value_and_gradient(&x, &mut g).unwrap());
        }
        let ms = t.elapsed().as_secs_f64() * 1e3 / reps as f64;
        // Breakdown: value alone (landmarks, weights, Gram, spectrum), and the barrier.
        let t = std::time::Instant::now();
        for _ in 0..reps {
            std::hint::black_box(obj.value(&x).unwrap());
        }
        let ms_value = t.elapsed().as_secs_f64() * 1e3 / reps as f64;
        let layout = Reparam::identity(&options.reparam).unwrap();
        let det = DetBernstein::new(&layout);
        let t = std::time::Instant::now();
        for _ in 0..reps {
            for _ in 0..5 {
                std::hint::black_box(det.values_and_gradient(&layout));
            }
        }
        let ms_barrier = t.elapsed().as_secs_f64() * 1e3 / reps as f64;
        println!(
            "value {ms_value:.3} ms, value+gradient {ms:.3} ms, 5 det J gradients {ms_barrier:.3} ms"
        );
        if std::env::var_os("AORTA_SSM_PROFILE_LOOP").is_some() {
            for _ in 0..2000 {
                std::hint::black_box(obj.value_and_gradient(&x, &mut g).unwrap());
            }
        }
        let (_, rep) = optimize_correspondence(&surfaces, 0, &options, &mut NoCallbacks).unwrap();
        println!(
            "{{\"workload\":\"optimize\",\"ms_per_eval\":{ms:.3},\"dl_initial\":{},\"dl_final\":{},\
             \"iterations\":{},\"evaluations\":{},\"seconds\":{:.3},\"status\":\"{:?}\",\"threads\":{}}}",
            rep.description_length.initial,
            rep.description_length.final_,
            rep.description_length.iterations,
            rep.evaluations,
            rep.seconds,
            rep.status,
            rayon::current_num_threads()
        );
    }
}
