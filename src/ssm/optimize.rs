//! The constrained optimizer of the correspondence (SPEC 1.3, eq. 14): minimize the description
//! length over the free coefficients of every non-reference `D_i`, keeping each `D_i` a
//! diffeomorphism certified by the Bernstein coefficients of its `det J`.
//!
//! Method: an interior-point (barrier) method with a structured quasi-Newton step, not SLSQP.
//! Each shape contributes `(spans) x 4pq` constraints (1,600 for 12 x 12, degree 2) and 200
//! variables; SLSQP would solve a dense quadratic subproblem over all `(n_S - 1) 200` variables
//! and all constraints at every iteration (O(n^3), hopeless at 100 shapes), while here an
//! iteration is one objective gradient (see `objective`), the barrier's sparse gradient and
//! Gauss-Newton Hessian per shape, one small Cholesky factorization per shape, and a `2m x 2m`
//! solve (`quasi_newton`): linear in shapes.
//!
//! The barrier acts on every Bernstein coefficient `c` of `det J_i`, two-sided:
//! `det_min < c < det_max`. `c > det_min > 0` certifies `det J > 0` everywhere (no fold) and at
//! most `1 / det_min` local area compression; `c < det_max` bounds expansion. Both guard the
//! landmark-crowding degeneracy (SPEC 1.3) together with the area-weighted covariance. The
//! barrier term `mu phi(s)` with `phi(s) = s - 1 - ln s` for `s < 1` and 0 above (C1 at `s = 1`)
//! is zero unless a coefficient comes within a band of its bound, so the optimum in the
//! interior is the DL optimum itself, and it goes to infinity at the bound: the backtracking
//! line search (which rejects any trial outside the bounds) never leaves the feasible set.
//!
//! The step solves `(B + G) d = -grad`, where `B` is the L-BFGS model of DL alone (its pairs
//! use DL's gradient) and `G = mu sum phi''(c_k) grad c_k grad c_k^T` is the barrier's
//! Gauss-Newton Hessian, exact and block diagonal by shape. Plain L-BFGS on DL + barrier has to
//! learn the barrier's stiff directions (one per active constraint, curvature growing as
//! `1 / mu`) from its few pairs, and crawls along the bounds; with `G` exact, the step is a
//! Newton step across the bounds and a quasi-Newton step along them.
//!
//! mu is lowered in stages (the barrier method's continuation): each time the relative DL
//! change falls below the tolerance, mu is multiplied by `barrier_reduction` and the run goes on
//! from the same point, keeping its pairs (they model DL, not the barrier), `barrier_stages`
//! times in all (default 6: mu = 0.01 down to 1e-7; the barrier's share of the final DL is then
//! about mu per active constraint). On the `optimize` bench case this ends at DL 11.3630 in 140
//! iterations, against 11.3632 for SciPy's SLSQP on the same lower Bernstein bounds (202
//! iterations, about 2,000 times the time) and 11.383 for plain L-BFGS with four stages
//! (BENCHMARKS.md, "SLSQP comparison").

use crate::ssm::jacobian::DetBernstein;
use crate::ssm::objective::{Objective, ObjectiveError};
use crate::ssm::quasi_newton::{Block, Memory, solve};
use crate::ssm::reparam::Reparam;
use rayon::prelude::*;
use std::time::Instant;

/// Settings of the optimizer.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct OptimizeOptions {
    /// Iteration cap (default 2,000: the bench cohorts, SynthAorta-20 and 100 shapes converge
    /// well inside it).
    pub max_iterations: usize,
    /// Wall-clock budget of the run (seconds; default none): the run stops after the first
    /// iteration that ends past it, status `time_budget`. A run that stops on it depends on
    /// the machine's speed, so it is not reproducible bit for bit.
    pub time_budget_seconds: Option<f64>,
    /// Stop when |DL_k - DL_(k-1)| / DL_0 < tolerance (default 1e-6).
    pub tolerance: f64,
    /// Lower bound of every Bernstein coefficient of det J (default 0.2: no fold, at most 5x
    /// local area compression).
    pub det_min: f64,
    /// Upper bound of every Bernstein coefficient of det J (default 5: at most 5x expansion).
    pub det_max: f64,
    /// Barrier weight mu of the first stage (DL units, default 0.01).
    pub barrier_weight: f64,
    /// Barrier stages (default 6): each time a stage converges, mu is multiplied by
    /// `barrier_reduction` and the run goes on from there, so the iterates approach the
    /// constrained optimum rather than the optimum of DL plus a fixed barrier.
    pub barrier_stages: usize,
    /// Factor on mu from one stage to the next (default 0.1).
    pub barrier_reduction: f64,
    /// Width of the barrier band as a share of the distance from the bound to 1 (the
    /// identity's value), default 0.5: no barrier for c in [0.6, 3] with the default bounds.
    pub barrier_band: f64,
    /// Largest change of any coefficient in one iteration (parameter units, default 0.02,
    /// a fifth of the default coefficient spacing), so a step cannot jump over a region.
    pub max_step: f64,
    /// L-BFGS memory (default 10).
    pub memory: usize,
}

impl Default for OptimizeOptions {
    fn default() -> Self {
        Self {
            max_iterations: 2000,
            time_budget_seconds: None,
            tolerance: 1e-6,
            det_min: 0.2,
            det_max: 5.0,
            barrier_weight: 0.01,
            barrier_stages: 6,
            barrier_reduction: 0.1,
            barrier_band: 0.5,
            max_step: 0.02,
            memory: 10,
        }
    }
}

/// Why the optimizer could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OptimizeError {
    #[error(
        "need 0 < det_min < 1 < det_max, 0 < barrier_band <= 1, positive barrier_weight, \
         max_step and tolerance, memory >= 1, barrier_stages >= 1, 0 < barrier_reduction <= 1, \
         a positive time_budget_seconds if any; got {0}"
    )]
    BadOptions(String),
    #[error(
        "the starting point violates the det J bounds (smallest Bernstein coefficient {min}, \
         largest {max}); start from the identity or widen det_min / det_max"
    )]
    InfeasibleStart { min: f64, max: f64 },
    #[error(transparent)]
    Objective(#[from] ObjectiveError),
}

/// How the run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OptimizeStatus {
    /// The relative DL change fell below the tolerance.
    Converged,
    /// `max_iterations` reached.
    MaxIterations,
    /// `time_budget_seconds` spent.
    TimeBudget,
    /// No descent step found (the gradient of the barrier objective vanishes numerically).
    Stalled,
    /// The cancellation callback asked to stop; the state is the last accepted iterate.
    Cancelled,
}

/// One progress report (after each iteration).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Progress {
    pub iteration: usize,
    pub max_iterations: usize,
    pub description_length: f64,
    pub elapsed_seconds: f64,
}

/// Hooks the training job provides: progress after every iteration, cancellation checked
/// between iterations.
pub trait Callbacks: Send {
    fn progress(&mut self, _progress: &Progress) {}
    fn cancelled(&self) -> bool {
        false
    }
}

/// No progress reports, never cancelled.
pub struct NoCallbacks;
impl Callbacks for NoCallbacks {}

/// What the optimizer did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OptimizeReport {
    pub status: OptimizeStatus,
    pub iterations: usize,
    /// DL at the start and after every iteration (`iterations + 1` values).
    pub dl_history: Vec<f64>,
    /// Objective + barrier evaluations (each with its gradient).
    pub evaluations: usize,
    /// Smallest and largest Bernstein coefficient of det J per shape at the end.
    pub bernstein_min: Vec<f64>,
    pub bernstein_max: Vec<f64>,
    /// Norm of the final gradient of DL + barrier.
    pub gradient_norm: f64,
    pub seconds: f64,
}

/// The barrier, its first and its second derivative in `c` for one coefficient; `None`
/// outside the bounds.
fn barrier(c: f64, o: &OptimizeOptions) -> Option<(f64, f64, f64)> {
    if c.is_nan() || c <= o.det_min || c >= o.det_max {
        return None;
    }
    let lo_band = o.barrier_band * (1.0 - o.det_min);
    let hi_band = o.barrier_band * (o.det_max - 1.0);
    let (mut v, mut d, mut dd) = (0.0, 0.0, 0.0);
    let s = (c - o.det_min) / lo_band;
    if s < 1.0 {
        v += s - 1.0 - s.ln();
        d += (1.0 - 1.0 / s) / lo_band;
        dd += 1.0 / (s * s * lo_band * lo_band);
    }
    let s = (o.det_max - c) / hi_band;
    if s < 1.0 {
        v += s - 1.0 - s.ln();
        d -= (1.0 - 1.0 / s) / hi_band;
        dd += 1.0 / (s * s * hi_band * hi_band);
    }
    let mu = o.barrier_weight;
    Some((mu * v, mu * d, mu * dd))
}

struct Point {
    x: Vec<f64>,
    reps: Vec<Reparam>,
    dl: f64,
    phi: f64,
    /// Gradient of DL + barrier.
    grad: Vec<f64>,
    /// Gradient of DL alone (the quasi-Newton pairs model DL's curvature only).
    dl_grad: Vec<f64>,
    /// Per non-reference shape (in order): the barrier's second derivative at each Bernstein
    /// coefficient, empty where the barrier is zero on the whole shape.
    curvature: Vec<Vec<f64>>,
    bmin: Vec<f64>,
    bmax: Vec<f64>,
}

/// One shape's barrier value, its gradient in that shape's parameters, its second derivatives
/// per coefficient (empty if all zero), and the smallest and largest Bernstein coefficient.
type ShapeBarrier = (f64, Vec<f64>, Vec<f64>, f64, f64);

/// DL + barrier and its gradient at `x` (whose maps are `reps`); `None` if some `D_i` is
/// outside the bounds.
fn evaluate(
    obj: &Objective,
    det: &DetBernstein,
    reps: Vec<Reparam>,
    x: &[f64],
    o: &OptimizeOptions,
) -> Result<Option<Point>, ObjectiveError> {
    let shapes = obj.free_shapes();
    let nf = obj.n_free();
    // Constraints first: a trial outside the bounds costs no objective evaluation. The
    // barrier gradient visits only the spans where the barrier is non-zero.
    let parts: Vec<Option<ShapeBarrier>> = shapes
        .par_iter()
        .map(|&i| {
            let vals = det.values(&reps[i]);
            let mut g = vec![0.0; nf];
            let mut dphi = vec![0.0; vals.len()];
            let mut ddphi = vec![0.0; vals.len()];
            let mut b = 0.0;
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            let mut active = false;
            for (k, &c) in vals.iter().enumerate() {
                let (v, d, dd) = barrier(c, o)?;
                lo = lo.min(c);
                hi = hi.max(c);
                b += v;
                dphi[k] = d;
                ddphi[k] = dd;
                active |= d != 0.0;
            }
            if active {
                det.accumulate_weighted_gradient(&reps[i], &dphi, &mut g);
            } else {
                ddphi.clear();
            }
            Some((b, g, ddphi, lo, hi))
        })
        .collect();
    let Some(parts) = parts.into_iter().collect::<Option<Vec<_>>>() else {
        return Ok(None);
    };
    let mut grad = vec![0.0; x.len()];
    let e = obj.value_and_gradient(x, &mut grad)?;
    let dl_grad = grad.clone();
    let mut phi = e.value;
    let mut bmin = vec![1.0; obj.n_shapes()];
    let mut bmax = vec![1.0; obj.n_shapes()];
    let mut curvature = Vec::with_capacity(shapes.len());
    for (&i, (b, g, dd, lo, hi)) in shapes.iter().zip(parts) {
        phi += b;
        let blk = obj.block(i).expect("non-reference shape");
        for (a, v) in grad[blk].iter_mut().zip(&g) {
            *a += v;
        }
        curvature.push(dd);
        bmin[i] = lo;
        bmax[i] = hi;
    }
    Ok(Some(Point {
        x: x.to_vec(),
        reps,
        dl: e.value,
        phi,
        grad,
        dl_grad,
        curvature,
        bmin,
        bmax,
    }))
}

/// The Gauss-Newton Hessian of the barrier at `p`, one block per shape on which it is non-zero
/// (restricted to the parameters its active spans touch). Coefficients whose barrier curvature
/// is below `floor` are left out: against the model's `delta I` they change nothing, and they
/// would only widen the blocks.
fn barrier_blocks(obj: &Objective, det: &DetBernstein, p: &Point, floor: f64) -> Vec<Block> {
    let shapes = obj.free_shapes();
    shapes
        .par_iter()
        .zip(&p.curvature)
        .filter(|(_, dd)| !dd.is_empty())
        .filter_map(|(&i, dd)| {
            let kept: Vec<f64> = dd
                .iter()
                .map(|&w| if w >= floor { w } else { 0.0 })
                .collect();
            let (params, mat) = det.weighted_outer(&p.reps[i], &kept)?;
            let offset = obj.block(i).expect("non-reference shape").start;
            Some(Block {
                idx: params.iter().map(|a| a + offset).collect(),
                mat,
            })
        })
        .collect()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// How much of the model the next direction uses; a failed line search falls back one level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Model {
    /// L-BFGS pairs plus the barrier's Hessian.
    Full,
    /// `delta I` plus the barrier's Hessian (the pairs are cleared).
    Scaled,
    /// Steepest descent, capped by `max_step`.
    Gradient,
}

/// Minimizes DL over the free parameters from `x0` (e.g. `obj.initial_params()`), returning
/// the final parameters and the report.
pub fn optimize(
    obj: &Objective,
    x0: &[f64],
    o: &OptimizeOptions,
    callbacks: &mut dyn Callbacks,
) -> Result<(Vec<f64>, OptimizeReport), OptimizeError> {
    let ok = o.det_min > 0.0
        && o.det_min < 1.0
        && o.det_max > 1.0
        && o.barrier_band > 0.0
        && o.barrier_band <= 1.0
        && o.barrier_weight > 0.0
        && o.max_step > 0.0
        && o.tolerance > 0.0
        && o.memory >= 1
        && o.barrier_stages >= 1
        && o.barrier_reduction > 0.0
        && o.barrier_reduction <= 1.0
        && o.time_budget_seconds
            .is_none_or(|b| b.is_finite() && b > 0.0);
    if !ok {
        return Err(OptimizeError::BadOptions(format!("{o:?}")));
    }
    let start = Instant::now();
    let layout = Reparam::identity(obj.reparam_options()).map_err(ObjectiveError::from)?;
    let det = DetBernstein::new(&layout);
    let reps = obj.reparams(x0)?;
    let bounds = |reps: &[Reparam]| {
        let (mut min, mut max) = (f64::INFINITY, f64::NEG_INFINITY);
        for r in reps {
            for c in det.values(r) {
                min = min.min(c);
                max = max.max(c);
            }
        }
        (min, max)
    };
    let Some(mut cur) = evaluate(obj, &det, reps.clone(), x0, o)? else {
        let (min, max) = bounds(&reps);
        return Err(OptimizeError::InfeasibleStart { min, max });
    };
    let mut evaluations = 1;
    let dl0 = cur.dl.abs().max(f64::MIN_POSITIVE);
    let mut history = vec![cur.dl];
    let mut mem = Memory::new(o.memory);
    let mut status = OptimizeStatus::MaxIterations;
    let mut iterations = 0;
    // The options of the current barrier stage (only `barrier_weight` changes).
    let mut stage = o.clone();
    let mut stages_left = o.barrier_stages - 1;
    let mut model = Model::Full;
    while iterations < o.max_iterations {
        if callbacks.cancelled() {
            status = OptimizeStatus::Cancelled;
            break;
        }
        if model == Model::Scaled {
            mem.clear();
        }
        // A constraint row's gradient has about 18 entries of order 10 (the basis functions'
        // slopes on a 12 x 12 layout), so a coefficient whose barrier curvature is below
        // 1e-6 delta adds about 2e-3 delta or less to the model: left out (on the bench case
        // this keeps the DL to 1e-9 and narrows the blocks by a tenth; 1e-4 would change it).
        let mut d: Vec<f64> = match (model, mem.delta()) {
            (Model::Gradient, _) | (_, None) => None,
            (_, Some(delta)) => solve(
                &mem,
                &barrier_blocks(obj, &det, &cur, 1e-6 * delta),
                &cur.grad,
            ),
        }
        .map_or_else(
            || cur.grad.iter().map(|v| -v).collect(),
            |r| r.iter().map(|v| -v).collect(),
        );
        let mut slope = dot(&d, &cur.grad);
        if slope.is_nan() || slope >= 0.0 {
            // Not a descent direction (a non-finite model): steepest descent.
            model = Model::Gradient;
            d = cur.grad.iter().map(|v| -v).collect();
            slope = dot(&d, &cur.grad);
        }
        let dmax = d.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        if dmax.is_nan() || dmax <= 0.0 || slope.is_nan() || slope >= 0.0 {
            status = OptimizeStatus::Stalled;
            break;
        }
        // Step 1 for model directions, capped by max_step per coefficient; steepest descent
        // (no curvature known yet) starts at the cap.
        let mut alpha = if model == Model::Gradient || mem.delta().is_none() {
            o.max_step / dmax
        } else {
            1.0f64.min(o.max_step / dmax)
        };
        let mut accepted = None;
        for _ in 0..30 {
            let xt: Vec<f64> = cur.x.iter().zip(&d).map(|(x, d)| x + alpha * d).collect();
            let reps = obj.reparams(&xt)?;
            evaluations += 1;
            if let Some(p) = evaluate(obj, &det, reps, &xt, &stage)? {
                if p.phi <= cur.phi + 1e-4 * alpha * slope {
                    accepted = Some(p);
                    break;
                }
            }
            alpha *= 0.5;
        }
        let Some(next) = accepted else {
            // A poor model (stale pairs, or a scaling far off): fall back one level.
            model = match model {
                Model::Full if mem.delta().is_some() => Model::Scaled,
                Model::Full | Model::Scaled => Model::Gradient,
                Model::Gradient => {
                    status = OptimizeStatus::Stalled;
                    break;
                }
            };
            continue;
        };
        model = Model::Full;
        let s: Vec<f64> = next.x.iter().zip(&cur.x).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = next
            .dl_grad
            .iter()
            .zip(&cur.dl_grad)
            .map(|(a, b)| a - b)
            .collect();
        mem.push(s, y);
        cur = next;
        iterations += 1;
        history.push(cur.dl);
        callbacks.progress(&Progress {
            iteration: iterations,
            max_iterations: o.max_iterations,
            description_length: cur.dl,
            elapsed_seconds: start.elapsed().as_secs_f64(),
        });
        let n = history.len();
        if (history[n - 1] - history[n - 2]).abs() / dl0 < o.tolerance {
            if stages_left == 0 {
                status = OptimizeStatus::Converged;
                break;
            }
            // Next stage: a weaker barrier, from the same point (feasible for any mu). The
            // pairs model DL alone, so they stay.
            stages_left -= 1;
            stage.barrier_weight *= o.barrier_reduction;
            evaluations += 1;
            if let Some(p) = evaluate(obj, &det, cur.reps.clone(), &cur.x, &stage)? {
                cur = p;
            }
        }
        if o.time_budget_seconds
            .is_some_and(|b| start.elapsed().as_secs_f64() >= b)
        {
            status = OptimizeStatus::TimeBudget;
            break;
        }
    }
    let gradient_norm = dot(&cur.grad, &cur.grad).sqrt();
    let report = OptimizeReport {
        status,
        iterations,
        dl_history: history,
        evaluations,
        bernstein_min: cur.bmin,
        bernstein_max: cur.bmax,
        gradient_norm,
        seconds: start.elapsed().as_secs_f64(),
    };
    Ok((cur.x, report))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ssm::jacobian::{CertificateStatus, CertifyOptions};
    use crate::ssm::objective::tests::tube_set;
    use crate::ssm::pca::Weighting;
    use crate::ssm::reparam::ReparamOptions;

    #[test]
    fn barrier_is_c1_and_zero_inside() {
        let o = OptimizeOptions::default();
        assert_eq!(barrier(1.0, &o), Some((0.0, 0.0, 0.0)));
        assert_eq!(barrier(0.2, &o), None);
        assert_eq!(barrier(5.0, &o), None);
        for c in [0.25, 0.45, 0.59999, 0.61, 3.5, 4.9] {
            let h = 1e-7;
            let fd = (barrier(c + h, &o).unwrap().0 - barrier(c - h, &o).unwrap().0) / (2.0 * h);
            assert!((fd - barrier(c, &o).unwrap().1).abs() < 1e-6, "{c}");
        }
        // The second derivative (the barrier's Hessian) away from the band's edge.
        for c in [0.21, 0.25, 0.45, 3.5, 4.9] {
            let h = 1e-6;
            let fd = (barrier(c + h, &o).unwrap().1 - barrier(c - h, &o).unwrap().1) / (2.0 * h);
            let dd = barrier(c, &o).unwrap().2;
            assert!(
                dd > 0.0 && (fd - dd).abs() < 1e-5 * dd.max(1.0),
                "{c}: {fd} vs {dd}"
            );
        }
    }

    struct Count(usize, usize);
    impl Callbacks for Count {
        fn progress(&mut self, _p: &Progress) {
            self.0 += 1;
        }
        fn cancelled(&self) -> bool {
            self.0 >= self.1
        }
    }

    #[test]
    fn dl_decreases_and_every_map_stays_certified() {
        let surfaces = tube_set();
        let opts = ReparamOptions {
            control: [8, 8],
            degree: [2, 2],
        };
        let obj = Objective::new(&surfaces, 0, &opts, [21, 21], Weighting::Area, None).unwrap();
        let o = OptimizeOptions {
            max_iterations: 40,
            ..Default::default()
        };
        let (x, rep) = optimize(&obj, &obj.initial_params(), &o, &mut NoCallbacks).unwrap();
        println!(
            "{:?} {} it, DL {:?}",
            rep.status, rep.iterations, rep.dl_history
        );
        let h = &rep.dl_history;
        assert_eq!(h.len(), rep.iterations + 1);
        assert!(rep.iterations > 0);
        assert!(h.last().unwrap() < &(h[0] - 1e-3), "DL {h:?}");
        let det = DetBernstein::new(&Reparam::identity(&opts).unwrap());
        for r in obj.reparams(&x).unwrap() {
            let c = det.certify(&r, &CertifyOptions::default());
            assert_eq!(c.status, CertificateStatus::Positive);
            assert!(c.bernstein_min > o.det_min);
        }
        // Cancellation is honoured between iterations.
        let mut cb = Count(0, 3);
        let (_, rep) = optimize(&obj, &obj.initial_params(), &o, &mut cb).unwrap();
        assert_eq!(rep.status, OptimizeStatus::Cancelled);
        assert_eq!(rep.iterations, 3);
    }

    #[test]
    fn later_barrier_stages_go_on_lowering_the_dl() {
        let surfaces = tube_set();
        let opts = ReparamOptions {
            control: [8, 8],
            degree: [2, 2],
        };
        let obj = Objective::new(&surfaces, 0, &opts, [21, 21], Weighting::Area, None).unwrap();
        let run = |o: OptimizeOptions| {
            let (x, rep) = optimize(&obj, &obj.initial_params(), &o, &mut NoCallbacks).unwrap();
            assert_eq!(rep.status, OptimizeStatus::Converged, "{o:?}");
            (x, *rep.dl_history.last().unwrap(), rep.iterations)
        };
        let o = OptimizeOptions {
            max_iterations: 400,
            ..Default::default()
        };
        let (_, d1, i1) = run(OptimizeOptions {
            barrier_stages: 1,
            ..o.clone()
        });
        let (x, d, i) = run(o.clone());
        // A much longer run: a tolerance 1e3 times tighter, mu down to 1e-11.
        let (_, best, ib) = run(OptimizeOptions {
            max_iterations: 3000,
            tolerance: 1e-9,
            barrier_stages: 10,
            ..o.clone()
        });
        println!("DL one stage {d1} in {i1}, default {d} in {i}, long run {best} in {ib}");
        assert!(d < d1 - 1e-3, "default stages {d} against one {d1}");
        // The default run ends at the constrained optimum, within 1e-4 of it (relative): the
        // barrier's bias (about mu per active constraint) is gone and the structured step
        // does not crawl along the bounds.
        assert!(
            d - best < 1e-4 * best.abs(),
            "default {d} against the long run's {best}"
        );
        // Still feasible and certified after the weakest barrier.
        let det = DetBernstein::new(&Reparam::identity(&opts).unwrap());
        for r in obj.reparams(&x).unwrap() {
            let c = det.certify(&r, &CertifyOptions::default());
            assert_eq!(c.status, CertificateStatus::Positive);
            assert!(c.bernstein_min > o.det_min);
        }
    }

    #[test]
    fn bad_options_and_infeasible_starts_are_errors() {
        let surfaces = tube_set();
        let opts = ReparamOptions {
            control: [6, 6],
            degree: [2, 2],
        };
        let obj = Objective::new(&surfaces, 0, &opts, [11, 11], Weighting::Area, None).unwrap();
        let bad = OptimizeOptions {
            det_min: 1.5,
            ..Default::default()
        };
        assert!(matches!(
            optimize(&obj, &obj.initial_params(), &bad, &mut NoCallbacks),
            Err(OptimizeError::BadOptions(_))
        ));
        for bad in [
            OptimizeOptions {
                barrier_stages: 0,
                ..Default::default()
            },
            OptimizeOptions {
                barrier_reduction: 0.0,
                ..Default::default()
            },
            OptimizeOptions {
                barrier_reduction: 1.5,
                ..Default::default()
            },
        ] {
            assert!(matches!(
                optimize(&obj, &obj.initial_params(), &bad, &mut NoCallbacks),
                Err(OptimizeError::BadOptions(_))
            ));
        }
        // Swap the u of coefficients (1, 1) and (2, 1) of one map: a fold.
        let mut x = obj.initial_params();
        x.swap(0, 8);
        assert!(matches!(
            optimize(&obj, &x, &OptimizeOptions::default(), &mut NoCallbacks),
            Err(OptimizeError::InfeasibleStart { .. })
        ));
    }
}
