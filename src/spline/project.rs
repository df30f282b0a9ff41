//! Closest-point projection of 3D points onto a B-spline surface: a k-d tree over a dense sample
//! grid gives the start, then a bound-constrained Newton iteration on `|S(u, v) - p|^2`.
//! Used for surface-to-mesh distances (SPEC 1.2 step 10) and model fitting.

use std::num::NonZero;
use std::sync::OnceLock;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

use super::SplineError;
use super::nearest::{Kept, MAX_NEAREST, SampleCells};
use super::polynomial::PolynomialSurface;
use super::surface::{BSplineSurface, SurfaceDerivs};
use crate::mesh::Point3;
use crate::mesh::closest::{DistanceStats, stats_of};
use crate::mesh::vec3::{cross, dot, sub};

/// Settings of the projection.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct ProjectOptions {
    /// Sample grid `[m, n]` for the start points; denser than the control net so that the
    /// nearest sample lies in the basin of the true closest point (default 4 x the net, at
    /// least 16).
    pub samples: Option<[usize; 2]>,
    /// How many nearest samples start a Newton run; the best result wins (default 2).
    pub starts: usize,
    /// Newton iterations per start (default 30).
    pub max_iterations: usize,
    /// Stop when a step moves the parameters by less than this (default 1e-12).
    pub tolerance: f64,
}

impl Default for ProjectOptions {
    fn default() -> Self {
        Self {
            samples: None,
            starts: 2,
            max_iterations: 30,
            tolerance: 1e-12,
        }
    }
}

/// The result for one query point.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ClosestPoint {
    /// Parameters of the closest point found.
    pub u: f64,
    pub v: f64,
    /// `S(u, v)` (mm).
    pub point: Point3,
    /// `|S(u, v) - p|` (mm).
    pub distance: f64,
    /// Newton iterations of the winning start.
    pub iterations: usize,
    /// Whether the winning start met the tolerance (or a stationarity test) before the cap.
    pub converged: bool,
}

/// Where a projection on the polynomial patches ended, with the patches' derivatives there:
/// the warm start of the next projection of a nearby point ([`Projector::project_from_foot`]),
/// which then skips its first evaluation (the same one, so the same bits).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Foot {
    pub u: f64,
    pub v: f64,
    derivs: SurfaceDerivs,
    /// The unit normal there (zero where the tangents are parallel).
    normal: Point3,
    /// The samples nearest to the point last projected, where its starts came from the cells:
    /// the next run's starts from them alone while the point stays near.
    kept: Option<Kept>,
}

impl Foot {
    fn new(c: &ClosestPoint, derivs: SurfaceDerivs) -> Self {
        let n = cross(derivs.su, derivs.sv);
        let l = dot(n, n).sqrt();
        Foot {
            u: c.u,
            v: c.v,
            derivs,
            normal: if l > 0.0 { n.map(|x| x / l) } else { [0.0; 3] },
            kept: None,
        }
    }

    /// A guess of the distance from `p` to the surface, for a `p` near this foot: its
    /// distance to the tangent plane here. Neither a bound nor exact (off by about the
    /// curvature times the squared move along the plane); for ordering work only, never for
    /// a result.
    pub fn estimate(&self, p: Point3) -> f64 {
        let r = sub(p, self.derivs.s);
        if self.normal == [0.0; 3] {
            dot(r, r).sqrt()
        } else {
            dot(r, self.normal).abs()
        }
    }
}

/// A surface prepared for many projections (the samples' cells are built once, their k-d tree
/// on its first use).
pub struct Projector<'a> {
    surface: &'a BSplineSurface,
    /// The same surface as polynomial patches, for [`Projector::project_from`].
    patches: PolynomialSurface,
    /// Parameters of the samples: sample `i * n + j` at `(us[i], vs[j])`.
    us: Vec<f64>,
    vs: Vec<f64>,
    /// Parameter distance between neighbouring samples, `[u, v]`.
    spacing: [f64; 2],
    /// The samples, `i * n + j`: what the tree is built from.
    samples: Vec<Point3>,
    /// The k-d tree of the samples, built on first use: most projections near the surface
    /// take their starts from the cells, and the tree costs as much to build as the rest.
    /// `None` if it could not be built (kiddo refuses only more items than its `u32` indices
    /// hold, billions of samples): the projection then starts from the domain's centre.
    tree: OnceLock<Option<ImmutableKdTree<f64, 3>>>,
    /// Mean distance between neighbouring samples (mm).
    step: f64,
    /// The same samples in cells: the starts of points near the surface without the tree.
    cells: Option<SampleCells>,
    opts: ProjectOptions,
}

impl<'a> Projector<'a> {
    /// Samples the surface and buckets the samples into cells.
    pub fn new(surface: &'a BSplineSurface, opts: ProjectOptions) -> Result<Self, SplineError> {
        let [nu, nv] = surface.size();
        let [m, n] = opts.samples.unwrap_or([(4 * nu).max(16), (4 * nv).max(16)]);
        if m < 2 || n < 2 {
            return Err(SplineError::GridTooSmall { m, n });
        }
        if !(opts.tolerance.is_finite() && opts.tolerance > 0.0) {
            return Err(SplineError::NonFinite {
                what: "projection tolerance (must be > 0)",
            });
        }
        let us = surface.knots_u().uniform_parameters(m);
        let vs = surface.knots_v().uniform_parameters(n);
        let pts = surface.eval_grid(&us, &vs);
        let step = mean_step(&pts, m, n);
        let cells = SampleCells::new(&pts, CELL_SPACINGS * step);
        let spacing = [
            (us[m - 1] - us[0]) / (m - 1) as f64,
            (vs[n - 1] - vs[0]) / (n - 1) as f64,
        ];
        Ok(Self {
            surface,
            patches: PolynomialSurface::new(surface),
            us,
            vs,
            spacing,
            samples: pts,
            tree: OnceLock::new(),
            step,
            cells,
            opts,
        })
    }

    /// The indices (sample `i * n + j`) of the `starts` samples nearest to `p`, nearest first, as
    /// the k-d tree gives them (`ordered`: also in its order): from the cells where they are
    /// certain, else from the tree. `distance`: `p`'s distance to some point of the surface
    /// (`INFINITY` if unknown), to skip the cells where they cannot answer. `None` for more
    /// starts than the stack array holds.
    fn starts(
        &self,
        p: Point3,
        ordered: bool,
        distance: f64,
    ) -> Option<([u32; MAX_NEAREST], usize)> {
        let k = self.opts.starts.max(1);
        if k > MAX_NEAREST {
            return None;
        }
        // From farther than 1.5 cell edges the cells never certify (their block's faces are
        // nearer than the nearest sample): straight to the tree.
        if let Some(near) = self
            .cells
            .as_ref()
            .filter(|c| distance <= 1.5 * c.edge())
            .and_then(|c| c.nearest(p, k, ordered))
        {
            return Some((near, k));
        }
        let mut out = [u32::MAX; MAX_NEAREST];
        let Some(tree) = self.tree() else {
            return Some((out, 0));
        };
        let found = tree
            .query(&p)
            .nearest_n::<SquaredEuclidean<f64>>(NonZero::new(k).unwrap_or(NonZero::<usize>::MIN))
            .execute();
        for (o, s) in out.iter_mut().zip(&found) {
            *o = s.item;
        }
        Some((out, found.len().min(k)))
    }

    /// The samples' k-d tree, built on the first call.
    fn tree(&self) -> Option<&ImmutableKdTree<f64, 3>> {
        self.tree
            .get_or_init(|| ImmutableKdTree::new_from_slice(&self.samples).ok())
            .as_ref()
    }

    /// The `starts` nearest samples by the k-d tree, nearest first.
    fn tree_starts(&self, p: Point3) -> Vec<u32> {
        let k = NonZero::new(self.opts.starts.max(1)).unwrap_or(NonZero::<usize>::MIN);
        self.tree().map_or_else(Vec::new, |t| {
            t.query(&p)
                .nearest_n::<SquaredEuclidean<f64>>(k)
                .execute()
                .iter()
                .map(|s| s.item)
                .collect()
        })
    }

    /// The closest point of the surface to `p` (mm).
    pub fn project(&self, p: Point3) -> ClosestPoint {
        self.global(p, |u, v| self.surface.derivs(u, v), false).0
    }

    /// [`Projector::project`] with the surface evaluated from its polynomial patches and
    /// Newton's quadratic stop: the same closest point, its distance within
    /// [`QUICK_DISTANCE_TOLERANCE`] (1e-13 mm) of the converged one, each evaluation several
    /// times cheaper and fewer of them per run.
    /// For many projections whose figures need not be bit for bit those of `project` (the
    /// model evaluation, the preprocessing's fit report).
    pub fn project_quick(&self, p: Point3) -> ClosestPoint {
        self.global(p, |u, v| self.patches.d2(u, v), true).0
    }

    /// [`Projector::project_quick`], with where it ended as a warm start for
    /// [`Projector::project_from_foot`].
    pub fn project_quick_foot(&self, p: Point3) -> (ClosestPoint, Foot) {
        let (c, derivs) = self.global(p, |u, v| self.patches.d2(u, v), true);
        (c, Foot::new(&c, derivs))
    }

    /// The global search: a Newton run from each of the `starts` nearest samples, the best
    /// result.
    fn global(
        &self,
        p: Point3,
        derivs: impl Fn(f64, f64) -> SurfaceDerivs + Copy,
        quadratic: bool,
    ) -> (ClosestPoint, SurfaceDerivs) {
        let near = self.starts(p, true, f64::INFINITY);
        let slow;
        let items: &[u32] = match &near {
            Some((near, count)) => &near[..*count],
            None => {
                slow = self.tree_starts(p);
                &slow
            }
        };
        let mut best: Option<(ClosestPoint, SurfaceDerivs)> = None;
        for &item in items {
            let (u0, v0) = self.param(item);
            let c = newton(
                self.surface,
                derivs,
                p,
                (u0, v0),
                None,
                &self.opts,
                quadratic,
            );
            if best.is_none_or(|b| c.0.distance < b.0.distance) {
                best = Some(c);
            }
        }
        best.unwrap_or_else(|| {
            newton(
                self.surface,
                derivs,
                p,
                (0.5, 0.5),
                None,
                &self.opts,
                quadratic,
            )
        })
    }

    /// The closest point found by a Newton run from the parameters `(u0, v0)` (e.g. those of
    /// a nearby point already projected), the surface evaluated from its polynomial patches
    /// (the same values up to rounding, several times cheaper than the Cox-de Boor recursion),
    /// with the result the global search ([`Projector::project_quick`]) gives, to within its
    /// stop: the global search's starts (`p`'s nearest samples) within two sample spacings of the
    /// run's end would end there too, so Newton runs only from the others, and the best
    /// result wins as in the global search. Where no start is that near (the point is near
    /// two sheets of the surface, across a closed tube's seam or far off), the runs from the
    /// starts alone decide; where the warm run does not converge, the global search.
    pub fn project_from(&self, p: Point3, u0: f64, v0: f64) -> ClosestPoint {
        self.warm(p, (u0, v0), None, None).0
    }

    /// [`Projector::project_from`] started from where an earlier projection ended (its
    /// derivatives there spare the first evaluation, and the samples kept from its starts'
    /// search the next search while the point stays near: the same result, bit for bit),
    /// with where this one ended.
    pub fn project_from_foot(&self, p: Point3, start: &Foot) -> (ClosestPoint, Foot) {
        self.warm(
            p,
            (start.u, start.v),
            Some(start.derivs),
            start.kept.as_ref(),
        )
    }

    /// [`Projector::project_from`] from `(u0, v0)`, with the patches' derivatives there and
    /// the samples kept near the last point if known.
    fn warm(
        &self,
        p: Point3,
        start: (f64, f64),
        at_start: Option<SurfaceDerivs>,
        kept: Option<&Kept>,
    ) -> (ClosestPoint, Foot) {
        let quick = |uv: (f64, f64), at: Option<SurfaceDerivs>| {
            newton(
                self.surface,
                |u, v| self.patches.d2(u, v),
                p,
                uv,
                at,
                &self.opts,
                true,
            )
        };
        let (c, derivs) = quick(start, at_start);
        let starts = if c.converged {
            self.near_starts(p, c.distance, kept)
        } else {
            None
        };
        let Some((items, count, kept)) = starts else {
            return self.project_quick_foot(p);
        };
        let mut covered = false;
        let mut best: Option<(ClosestPoint, SurfaceDerivs)> = None;
        for &item in &items[..count] {
            if self.in_box(item, c.u, c.v) {
                covered = true;
                continue;
            }
            let r = quick(self.param(item), None);
            if best.is_none_or(|b| r.0.distance < b.0.distance) {
                best = Some(r);
            }
        }
        // The foot (its normal) only of the run that is kept.
        let (c, derivs) = match best {
            Some(b) if !covered || b.0.distance < c.distance => b,
            _ if covered => (c, derivs),
            _ => return self.project_quick_foot(p),
        };
        let mut foot = Foot::new(&c, derivs);
        foot.kept = kept;
        (c, foot)
    }

    /// The parameters of sample `item`.
    fn param(&self, item: u32) -> (f64, f64) {
        let n = self.vs.len();
        (self.us[item as usize / n], self.vs[item as usize % n])
    }

    /// Whether sample `item` lies within two sample spacings of `(u, v)`.
    fn in_box(&self, item: u32, u: f64, v: f64) -> bool {
        let (su, sv) = self.param(item);
        (su - u).abs() <= 2.0 * self.spacing[0] && (sv - v).abs() <= 2.0 * self.spacing[1]
    }

    /// The starts [`Projector::project`] would take for `p` (its `starts` nearest samples),
    /// as a set, for a point about `distance` off the surface, with the samples the cells'
    /// scan saw (for the next point nearby). First from the samples `kept` near the last
    /// point, where they certify the answer alone (about a sixth of a scan's cost). Else: the
    /// nearest samples of such a point lie about sqrt(distance^2 + step^2) away (its foot
    /// among them, about a sample step apart), and the cells within that ball give them
    /// exactly when the estimate holds (the scan certifies itself), at a fraction of the 27
    /// cells' cost; else the full search. `None` for more starts than [`MAX_NEAREST`].
    fn near_starts(
        &self,
        p: Point3,
        distance: f64,
        kept: Option<&Kept>,
    ) -> Option<([u32; MAX_NEAREST], usize, Option<Kept>)> {
        let k = self.opts.starts.max(1);
        if let Some(cells) = &self.cells {
            if let Some(kept) = kept
                && let Some(items) = cells.nearest_kept(kept, p, k)
            {
                return Some((items, k, Some(*kept)));
            }
            let bound = (distance * distance + self.step * self.step).sqrt();
            if bound <= WITHIN_CELLS * cells.edge()
                && let Some((items, kept)) = cells.nearest_within_keeping(p, k, bound)
            {
                return Some((items, k, kept));
            }
        }
        self.starts(p, false, distance)
            .map(|(items, count)| (items, count, None))
    }

    /// Projects many points in parallel (deterministic: each point is independent).
    pub fn project_all(&self, points: &[Point3]) -> Vec<ClosestPoint> {
        points.par_iter().map(|&p| self.project(p)).collect()
    }

    /// Distances of `points` (e.g. the preprocessed mesh's vertices) to the surface, summarized
    /// as RMS, 95th percentile, max, mean and share within 1 mm (SPEC 1.2 step 10).
    pub fn distance_stats(&self, points: &[Point3]) -> DistanceStats {
        stats_of(
            points
                .par_iter()
                .map(|&p| self.project(p).distance)
                .collect(),
        )
    }
}

/// Cell edge of [`SampleCells`] in mean sample steps: a point within about a step of the
/// surface finds its nearest samples in the 27 cells around it.
const CELL_SPACINGS: f64 = 2.0;

/// [`Projector::near_starts`] scans the cells within its corner bound up to this many cell
/// edges; beyond, the k-d tree (whose cost grows more slowly with the distance).
const WITHIN_CELLS: f64 = 3.0;

/// The distance change (mm) below which [`newton`]'s quadratic stop ends a run: far under the
/// 1e-9 mm to which the evaluation's figures are held equal to the reference's. Not looser:
/// the stop extrapolates the next step from the last two, and at 1e-11 the figures of nearly
/// coincident surfaces (`ssm::evaluate`'s tests) drifted 2.6e-8 mm from the reference's.
const QUICK_DISTANCE_TOLERANCE: f64 = 1e-13;

/// [`newton`]'s model stop holds only where the Newton step moves the surface point by at most
/// this (mm): there the quadratic model of the distance is exact to far more digits than the
/// stop needs.
const MODEL_STOP_MOVE: f64 = 1e-5;

/// Mean distance between neighbouring samples of the `m x n` grid `pts` (u slowest), mm.
fn mean_step(pts: &[Point3], m: usize, n: usize) -> f64 {
    let mut sum = 0.0;
    let mut count = 0usize;
    for i in 0..m {
        for j in 0..n {
            let a = pts[i * n + j];
            if i + 1 < m {
                sum += crate::mesh::vec3::dist(a, pts[(i + 1) * n + j]);
                count += 1;
            }
            if j + 1 < n {
                sum += crate::mesh::vec3::dist(a, pts[i * n + j + 1]);
                count += 1;
            }
        }
    }
    sum / count.max(1) as f64
}

/// Bound-constrained Newton on `f(u, v) = |S(u, v) - p|^2 / 2` from `(u0, v0)`. Falls back to
/// Gauss-Newton where the full Hessian is not positive definite (far from the surface, on the
/// concave side of a tight bend), and backtracks so `f` never increases.
/// `derivs` evaluates the surface (the B-spline itself, or its polynomial patches).
/// `quadratic`: also stop once two full Newton steps in a row (positive definite Hessian, no
/// backtracking) contract so fast that the next one, extrapolated at the last step's rate of
/// contraction (pessimistic for Newton's quadratic convergence), would move the parameters by
/// less than the tolerance, or would change the distance by less than
/// [`QUICK_DISTANCE_TOLERANCE`]: saves the evaluations that would only confirm digits the
/// distance does not have. The distance is stationary at the minimum, so a parameter error `e`
/// changes it by about `|J e|^2 / (2 d)` (at most `|J e|`, for a point on the surface), with
/// `|J e| <= e sqrt(|S_u|^2 + |S_v|^2)`.
fn newton(
    s: &BSplineSurface,
    derivs: impl Fn(f64, f64) -> SurfaceDerivs,
    p: Point3,
    (u0, v0): (f64, f64),
    at_start: Option<SurfaceDerivs>,
    opts: &ProjectOptions,
    quadratic: bool,
) -> (ClosestPoint, SurfaceDerivs) {
    let (ulo, uhi) = s.knots_u().domain();
    let (vlo, vhi) = s.knots_v().domain();
    let (mut u, mut v) = (u0.clamp(ulo, uhi), v0.clamp(vlo, vhi));
    // A start inside the domain is not moved by the clamp, so derivatives taken there hold.
    let mut d = match at_start {
        Some(d) if (u, v) == (u0, v0) => d,
        _ => derivs(u, v),
    };
    let mut r = sub(d.s, p);
    let mut f = 0.5 * dot(r, r);
    let mut iterations = 0;
    let mut converged = false;
    // The last full Newton step's move (infinite after any other step).
    let mut last_move = f64::INFINITY;
    while iterations < opts.max_iterations {
        iterations += 1;
        let g = [dot(r, d.su), dot(r, d.sv)];
        let gn = [
            [dot(d.su, d.su), dot(d.su, d.sv)],
            [dot(d.su, d.sv), dot(d.sv, d.sv)],
        ];
        let full = [
            [gn[0][0] + dot(r, d.suu), gn[0][1] + dot(r, d.suv)],
            [gn[1][0] + dot(r, d.suv), gn[1][1] + dot(r, d.svv)],
        ];
        // Coordinates held at a bound that the descent direction pushes against.
        let fix_u = (u <= ulo && g[0] > 0.0) || (u >= uhi && g[0] < 0.0);
        let fix_v = (v <= vlo && g[1] > 0.0) || (v >= vhi && g[1] < 0.0);
        let gscale = (gn[0][0] + gn[1][1]).max(f64::MIN_POSITIVE);
        let pg = [
            if fix_u { 0.0 } else { g[0] },
            if fix_v { 0.0 } else { g[1] },
        ];
        // Stationary (in the projected sense) to rounding: nothing left to gain.
        if (pg[0].abs() + pg[1].abs()) <= 1e-15 * gscale.sqrt() * (1.0 + f.sqrt()) {
            converged = true;
            break;
        }
        let (step, newton_step) = solve_step(&full, &gn, pg, fix_u, fix_v);
        if quadratic && newton_step && {
            // The step to the Newton model's minimum would lower d^2 = 2 f by g.s (H s = g); where
            // that step moves the surface point by under `MODEL_STOP_MOVE` the model is exact
            // to a relative 1e-6 (the next terms are of the move over the curvature radius),
            // so this is the distance still to gain, doubled for safety. A free coordinate
            // held at a bound gains less than this unconstrained model says.
            let je = (step[0] * step[0] + step[1] * step[1]).sqrt() * gscale.sqrt();
            let gain = 2.0 * (pg[0] * step[0] + pg[1] * step[1]);
            let distance = (2.0 * f).sqrt();
            je <= MODEL_STOP_MOVE
                && gain >= 0.0
                && distance - (2.0 * f - gain).max(0.0).sqrt() < QUICK_DISTANCE_TOLERANCE
        } {
            converged = true;
            break;
        }
        // Backtracking on the clamped step.
        let mut t = 1.0;
        let mut accepted = false;
        for _ in 0..40 {
            let un = (u - t * step[0]).clamp(ulo, uhi);
            let vn = (v - t * step[1]).clamp(vlo, vhi);
            let dn = derivs(un, vn);
            let rn = sub(dn.s, p);
            let fn_ = 0.5 * dot(rn, rn);
            // Near the minimum the gain drops below the rounding of f; accept such steps so
            // the iteration can still reach the parameter tolerance.
            if fn_ <= f * (1.0 + 8.0 * f64::EPSILON) {
                let moved = (un - u).abs() + (vn - v).abs();
                u = un;
                v = vn;
                d = dn;
                r = rn;
                f = fn_;
                accepted = true;
                let full_step = newton_step && t == 1.0;
                if moved < opts.tolerance
                    || (quadratic && full_step && last_move.is_finite() && {
                        let next = moved * (moved / last_move);
                        let je = next * (dot(d.su, d.su) + dot(d.sv, d.sv)).sqrt();
                        next < opts.tolerance
                            || je.min(je * je / (2.0 * (2.0 * f).sqrt())) < QUICK_DISTANCE_TOLERANCE
                    })
                {
                    converged = true;
                }
                last_move = if full_step { moved } else { f64::INFINITY };
                break;
            }
            t *= 0.5;
        }
        if !accepted {
            // No decrease along the Newton direction: at a minimum to rounding.
            converged = true;
        }
        if converged {
            break;
        }
    }
    (
        ClosestPoint {
            u,
            v,
            point: d.s,
            distance: (2.0 * f).sqrt(),
            iterations,
            converged,
        },
        d,
    )
}

/// Newton step `H^{-1} g` on the free coordinates; Gauss-Newton (plus a tiny ridge) when the
/// full Hessian is not positive definite. Also whether it was the full Newton step.
fn solve_step(
    full: &[[f64; 2]; 2],
    gn: &[[f64; 2]; 2],
    g: [f64; 2],
    fix_u: bool,
    fix_v: bool,
) -> ([f64; 2], bool) {
    let pd = |h: &[[f64; 2]; 2]| {
        let det = h[0][0] * h[1][1] - h[0][1] * h[1][0];
        match (fix_u, fix_v) {
            (false, false) => h[0][0] > 0.0 && det > 0.0,
            (true, false) => h[1][1] > 0.0,
            (false, true) => h[0][0] > 0.0,
            (true, true) => true,
        }
    };
    let use_full = pd(full);
    let mut h = if use_full { *full } else { *gn };
    let ridge = 1e-12 * (gn[0][0] + gn[1][1]).max(f64::MIN_POSITIVE);
    h[0][0] += ridge;
    h[1][1] += ridge;
    let step = match (fix_u, fix_v) {
        (true, true) => [0.0, 0.0],
        (true, false) => [0.0, g[1] / h[1][1]],
        (false, true) => [g[0] / h[0][0], 0.0],
        (false, false) => {
            let det = h[0][0] * h[1][1] - h[0][1] * h[1][0];
            [
                (h[1][1] * g[0] - h[0][1] * g[1]) / det,
                (h[0][0] * g[1] - h[1][0] * g[0]) / det,
            ]
        }
    };
    (step, use_full)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::vec3;
    use crate::spline::GridOrder;
    use crate::spline::fit::{FitOptions, fit_uniform_grid};
    use crate::spline::surface::tests::wavy;
    use std::f64::consts::PI;

    fn tube() -> BSplineSurface {
        let mut pts = Vec::new();
        for k in 0..51 {
            for l in 0..51 {
                let a = 2.0 * PI * k as f64 / 50.0;
                pts.push([12.0 * a.cos(), 12.0 * a.sin(), 60.0 * l as f64 / 50.0]);
            }
        }
        fit_uniform_grid(&pts, [51, 51], GridOrder::USlowest, &FitOptions::default())
            .unwrap()
            .0
    }

    /// The `k`-th of a sequence of points spread over `s` with `v` in `vs`, each
    /// `offs[k % offs.len()]` mm along the normal.
    fn spread(s: &BSplineSurface, k: usize, vs: (f64, f64), offs: &[f64]) -> Point3 {
        let u = (k as f64 * 0.618_034) % 1.0;
        let v = vs.0 + (vs.1 - vs.0) * ((k as f64 * 0.381_966) % 1.0);
        vec3::add(
            s.point(u, v),
            vec3::scale(s.normal(u, v), offs[k % offs.len()]),
        )
    }

    #[test]
    fn points_on_the_surface_project_to_themselves() {
        let s = wavy([2, 2], [12, 12]);
        let pr = Projector::new(&s, ProjectOptions::default()).unwrap();
        for &(u, v) in &[(0.137, 0.52), (0.9, 0.1), (0.0, 0.3), (1.0, 1.0)] {
            let c = pr.project(s.point(u, v));
            assert!(c.distance < 1e-9, "({u},{v}) -> {c:?}");
            assert!(c.converged);
        }
    }

    #[test]
    fn offsets_along_the_normal_are_recovered() {
        // Points pushed off the tube by a known distance along the normal, inside and outside.
        let s = tube();
        let pr = Projector::new(&s, ProjectOptions::default()).unwrap();
        for (i, &(u, v)) in [(0.1, 0.5), (0.37, 0.2), (0.81, 0.93), (0.55, 0.61)]
            .iter()
            .enumerate()
        {
            let off = if i % 2 == 0 { 2.5 } else { -3.0 };
            let q = vec3::add(s.point(u, v), vec3::scale(s.normal(u, v), off));
            let c = pr.project(q);
            assert!((c.distance - off.abs()).abs() < 1e-8, "{c:?}");
            assert!((c.u - u).abs() < 1e-7 && (c.v - v).abs() < 1e-7, "{c:?}");
        }
    }

    #[test]
    fn result_is_stationary_and_beats_dense_sampling() {
        let s = wavy([2, 2], [10, 10]);
        let pr = Projector::new(&s, ProjectOptions::default()).unwrap();
        let dense = s.sample_grid(301, 301);
        for q in [[3.0, 4.0, 2.5], [7.2, 1.1, -1.0], [5.0, 5.0, 0.7]] {
            let c = pr.project(q);
            let brute = dense
                .iter()
                .map(|&x| vec3::dist(x, q))
                .fold(f64::INFINITY, f64::min);
            assert!(c.distance <= brute + 1e-9, "{} vs {brute}", c.distance);
            if c.u > 0.0 && c.u < 1.0 && c.v > 0.0 && c.v < 1.0 {
                let d = s.derivs(c.u, c.v);
                let r = vec3::sub(c.point, q);
                let scale = vec3::norm(r) * (vec3::norm(d.su) + vec3::norm(d.sv));
                assert!(vec3::dot(r, d.su).abs() < 1e-10 * scale, "{c:?}");
                assert!(vec3::dot(r, d.sv).abs() < 1e-10 * scale, "{c:?}");
            }
        }
    }

    #[test]
    fn warm_started_projections_give_the_global_result() {
        // Off the tube by up to 3 mm, from good starts, poor starts and across the seam
        // (u = 0 = 1): always what the global search finds.
        let s = tube();
        let pr = Projector::new(&s, ProjectOptions::default()).unwrap();
        for (i, &(u, v)) in [
            (0.1, 0.5),
            (0.37, 0.2),
            (0.995, 0.93),
            (0.004, 0.61),
            (0.5, 1.0),
        ]
        .iter()
        .enumerate()
        {
            let off = [2.5, -3.0, 1.0, -0.5, 0.2][i];
            let q = vec3::add(s.point(u, v), vec3::scale(s.normal(u, v), off));
            let g = pr.project(q);
            for (u0, v0) in [(u, v), (u + 0.02, v - 0.03), (1.0 - u, v), (0.5, 0.5)] {
                let w = pr.project_from(q, u0.clamp(0.0, 1.0), v0.clamp(0.0, 1.0));
                assert!((w.distance - g.distance).abs() < 1e-9, "{w:?} vs {g:?}");
            }
        }
    }

    #[test]
    fn starts_from_the_cells_are_the_trees() {
        // Points on, near and far from the tube (inside and outside, across the seam): the
        // starts the cells give, where they give them, are the tree's, in its order.
        let s = tube();
        let pr = Projector::new(&s, ProjectOptions::default()).unwrap();
        let mut from_cells = 0;
        for k in 0..400 {
            let q = spread(&s, k, (0.0, 1.0), &[0.0, 0.3, -0.8, 1.5, -4.0, 9.0]);
            let tree = pr.tree_starts(q);
            for ordered in [true, false] {
                let (near, count) = pr.starts(q, ordered, f64::INFINITY).unwrap();
                let mut got = near[..count].to_vec();
                let mut want = tree.clone();
                if !ordered {
                    got.sort();
                    want.sort();
                }
                assert_eq!(got, want, "{q:?} ordered {ordered}");
            }
            from_cells += pr
                .cells
                .as_ref()
                .and_then(|c| c.nearest(q, 2, false))
                .is_some() as usize;
        }
        // The points within about a sample step of the surface.
        assert!(from_cells > 150, "{from_cells}");
    }

    #[test]
    fn near_starts_are_the_trees() {
        // Points near and off the tube (inside and outside, across the seam), each with its
        // distance: the starts are the tree's, as a set. Then the same points moved by up to
        // a sample step, their starts from the samples kept at the first: the tree's again.
        let s = tube();
        let pr = Projector::new(&s, ProjectOptions::default()).unwrap();
        let as_set = |near: [u32; MAX_NEAREST], count: usize| {
            let mut got = near[..count].to_vec();
            got.sort();
            got
        };
        let (mut moved, mut from_kept) = (0, 0);
        for k in 0..600 {
            let q = spread(&s, k, (0.0, 1.0), &[0.0, 0.3, -0.8, 1.5, -4.0, 9.0]);
            let c = pr.project(q);
            let (near, count, kept) = pr.near_starts(q, c.distance, None).unwrap();
            let mut want = pr.tree_starts(q);
            want.sort();
            assert_eq!(as_set(near, count), want, "{q:?}");
            let Some(kept) = kept else { continue };
            for (i, size) in [1e-3, 0.02, 0.1, 0.3, 1.0].into_iter().enumerate() {
                let dir = [0.48, -0.6 + 0.3 * i as f64, 0.64];
                let q = vec3::add(q, dir.map(|x| x * size * pr.step));
                let c = pr.project(q);
                let (near, count, again) = pr.near_starts(q, c.distance, Some(&kept)).unwrap();
                let mut want = pr.tree_starts(q);
                want.sort();
                assert_eq!(as_set(near, count), want, "{q:?}");
                moved += 1;
                from_kept += usize::from(again == Some(kept));
            }
        }
        // Most small moves are answered from the kept samples alone.
        assert!(4 * from_kept > 2 * moved, "{from_kept} of {moved}");
        // More starts than a scan keeps: the tree's set still, with nothing kept.
        let six = ProjectOptions {
            starts: 6,
            ..ProjectOptions::default()
        };
        let pr = Projector::new(&s, six).unwrap();
        for k in 0..120 {
            let q = spread(&s, k, (0.0, 1.0), &[0.0, 0.3, -0.8]);
            let c = pr.project(q);
            let (near, count, kept) = pr.near_starts(q, c.distance, None).unwrap();
            let mut want = pr.tree_starts(q);
            want.sort();
            assert_eq!(as_set(near, count), want, "{q:?}");
            assert_eq!(kept, None);
        }
    }

    #[test]
    fn warm_runs_across_the_seam_give_the_global_result() {
        // Points by the tube's seam (u = 0 = 1), started from either side of it and from the
        // middle: the global search's distance, whichever side the warm run ends on.
        let s = tube();
        let pr = Projector::new(&s, ProjectOptions::default()).unwrap();
        for k in 0..200 {
            let v = 0.05 + 0.9 * ((k as f64 * 0.618_034) % 1.0);
            let u = [0.0, 0.003, 0.997, 1.0, 0.01][k % 5];
            let off = [0.4, -0.6, 1.2, 0.0][k % 4];
            let q = vec3::add(s.point(u, v), vec3::scale(s.normal(u, v), off));
            let g = pr.project(q);
            for u0 in [0.0, 0.02, 0.98, 1.0, 0.5] {
                let w = pr.project_from(q, u0, v);
                assert!(
                    (w.distance - g.distance).abs() < 1e-9,
                    "{w:?} vs {g:?} from {u0}"
                );
            }
        }
    }

    #[test]
    fn runs_from_a_foot_are_those_from_its_parameters() {
        // A chain of nearby points, each projected from where the last ended: from the foot
        // (its derivatives reused) the same bits as from its parameters alone.
        let s = tube();
        let pr = Projector::new(&s, ProjectOptions::default()).unwrap();
        for k in 0..60 {
            let mut q = spread(&s, k, (0.1, 0.9), &[0.3]);
            let (first, mut foot) = pr.project_quick_foot(q);
            assert_eq!(first, pr.project_quick(q));
            for step in 0..6 {
                q = vec3::add(q, [0.2, -0.15 * step as f64, 0.25]);
                let plain = pr.project_from(q, foot.u, foot.v);
                let c;
                (c, foot) = pr.project_from_foot(q, &foot);
                assert_eq!(c, plain, "{q:?}");
                assert_eq!((foot.u, foot.v), (c.u, c.v));
            }
        }
    }

    #[test]
    fn quick_projections_agree_with_the_exact_ones() {
        // The patches and the quadratic stop: the same closest point, the distance within a
        // few times the stop's tolerance of the B-spline Newton run's.
        let s = tube();
        let pr = Projector::new(&s, ProjectOptions::default()).unwrap();
        for k in 0..300 {
            let q = spread(&s, k, (0.0, 1.0), &[0.0, 0.3, -0.8, 1.5, -4.0, 9.0]);
            let (a, b) = (pr.project(q), pr.project_quick(q));
            assert!(
                (a.distance - b.distance).abs() < 10.0 * QUICK_DISTANCE_TOLERANCE,
                "{a:?} vs {b:?}"
            );
            assert!(
                vec3::norm(vec3::sub(a.point, b.point)) < 1e-4,
                "{a:?} vs {b:?}"
            );
        }
    }

    #[test]
    fn warm_runs_stop_on_the_model_within_the_tolerance() {
        // Chains of moves from a few mm down to a nanometre, each run from the last foot:
        // every distance within a few times the stop's tolerance of the B-spline Newton run's,
        // and a point barely moved stops on its first Newton model, where it started, without
        // evaluating the surface again.
        let s = tube();
        let pr = Projector::new(&s, ProjectOptions::default()).unwrap();
        let mut model_stops = 0;
        for k in 0..80 {
            let mut q = spread(&s, k, (0.05, 0.95), &[0.4, -1.2, 2.5]);
            let (_, mut foot) = pr.project_quick_foot(q);
            for (i, size) in [2.0, 0.5, 0.1, 1e-2, 1e-4, 1e-6, 1e-9]
                .into_iter()
                .enumerate()
            {
                let dir = [0.6, -0.3 + 0.1 * i as f64, 0.74];
                q = vec3::add(q, dir.map(|x| x * size));
                let c;
                (c, foot) = pr.project_from_foot(q, &foot);
                let exact = pr.project(q);
                assert!(
                    (c.distance - exact.distance).abs() < 10.0 * QUICK_DISTANCE_TOLERANCE,
                    "{c:?} vs {exact:?}"
                );
                if size == 1e-9 {
                    assert_eq!(c.iterations, 1, "{c:?}");
                    model_stops += 1;
                }
            }
        }
        assert_eq!(model_stops, 80);
    }

    #[test]
    fn a_foot_estimates_nearby_distances() {
        // At the projected point itself the tangent plane gives the distance; a move along the
        // surface adds at most about the curvature times its square (along the axis, none).
        let s = tube();
        let pr = Projector::new(&s, ProjectOptions::default()).unwrap();
        for k in 0..100 {
            let q = spread(&s, k, (0.2, 0.8), &[0.5, -0.8, 2.0, 0.0]);
            let (c, foot) = pr.project_quick_foot(q);
            assert!((foot.estimate(q) - c.distance).abs() < 1e-9, "{q:?}");
            let moved = vec3::add(q, [0.0, 0.0, 0.5]);
            let exact = pr.project_quick(moved).distance;
            assert!((foot.estimate(moved) - exact).abs() < 0.05, "{moved:?}");
        }
    }

    #[test]
    fn points_beyond_the_boundary_project_onto_it() {
        // Beyond the v = 1 end of the tube along its axis: the closest point is on the top rim.
        let s = tube();
        let pr = Projector::new(&s, ProjectOptions::default()).unwrap();
        let c = pr.project([12.0, 0.5, 70.0]);
        assert_eq!(c.v, 1.0);
        let rim = s.point(c.u, 1.0);
        assert!(vec3::dist(rim, c.point) < 1e-12);
        assert!((c.distance - vec3::dist(rim, [12.0, 0.5, 70.0])).abs() < 1e-12);
        let all = pr.project_all(&[[0.0, 0.0, 30.0], [12.0, 0.0, 30.0]]);
        assert!((all[0].distance - 12.0).abs() < 1e-2);
        assert!(all[1].distance < 1e-2);
        let st = pr.distance_stats(&[[0.0, 0.0, 30.0], [12.0, 0.0, 30.0]]);
        assert_eq!(st.n_points, 2);
        assert!((st.max - all[0].distance).abs() < 1e-12);
        assert_eq!(st.within_1mm, 0.5);
    }
}
