//! Decimation (SPEC 1.2 stage 5, paper 3.1.3): quadric-error edge collapse (Garland-Heckbert)
//! down to a target face count, keeping boundary loops fixed and the surface manifold.
//!
//! Choices, and why:
//! - **Boundary vertices are locked**: they never move and are never removed, so every boundary
//!   loop (the tube's trimmed ends) comes out as the same single loop through the same points.
//!   An interior vertex may collapse *onto* a locked one. Boundary quadrics would let the ends
//!   coarsen too, but would move their vertices, which the later stages (generatrix end points,
//!   arc-length boundary parametrization) should not have to care about.
//! - Vertices on non-manifold edges or at bow-tie fans are locked as well, so a slightly
//!   defective input decimates everywhere else and is never made worse.
//! - Quadrics are area-weighted plane quadrics, so the cost does not depend on how finely a
//!   region happened to be meshed; the report also gives the cost as an RMS plane distance (mm).
//! - The new position solves the 3x3 quadric system; when that system is ill-conditioned (flat
//!   or cylindrical patches make it rank 1 or 2) or its solution leaves the edge's neighbourhood,
//!   the best point of the edge segment is taken instead (the minimum of the quadric along the
//!   segment, compared with its endpoints and midpoint).
//! - A collapse is refused if it breaks the link condition, leaves an interior vertex with fewer
//!   than three neighbours, turns any surviving adjacent face's normal by more than
//!   `max_normal_change_deg`, or makes a face degenerate or a sliver worse than `min_quality`.
//! - The priority queue is an indexed 4-ary heap over the edges, updated in place (see
//!   `EdgeQueue` for why not a lazy heap).
//!
//! Hand-written rather than taken from a crate: none in Cargo.toml decimates, and the stage needs
//! the locking and report above.

use super::vec3::{add, cross, dot, norm, scale, sub};
use super::{Mesh, MeshError, Point3};
use rayon::prelude::*;
use smallvec::SmallVec;

/// Settings for `decimate`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct DecimateOptions {
    /// Number of faces to reach (at most; see `DecimateStatus::ParityOneBelow`). Default 10,000,
    /// the paper's decimated size.
    pub target_faces: usize,
    /// Largest allowed change of an adjacent face's normal in one collapse, degrees, in (0, 180].
    /// Default 45. Also what keeps faces from flipping.
    pub max_normal_change_deg: f64,
    /// Triangle quality `4 sqrt(3) area / (sum of squared edge lengths)` (1 for equilateral, 0
    /// for degenerate) below which a collapse may not push a face, in [0, 1). Faces already
    /// worse than this may still improve. Default 0.1.
    pub min_quality: f64,
}

impl Default for DecimateOptions {
    fn default() -> Self {
        Self {
            target_faces: 10_000,
            max_normal_change_deg: 45.0,
            min_quality: 0.1,
        }
    }
}

/// How decimation ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DecimateStatus {
    /// The output has exactly `target_faces` faces.
    Reached,
    /// Every collapse removes two faces and the locked boundary fixes the parity of the face
    /// count, so the exact target was unreachable: the output has `target_faces - 1`.
    ParityOneBelow,
    /// The input had no more than `target_faces` faces; only unreferenced vertices were dropped.
    AlreadyAtTarget,
    /// No remaining collapse passes the manifold, normal and sliver tests; the output has more
    /// faces than the target. Relax `max_normal_change_deg` or `min_quality` to go further.
    NoValidCollapse,
}

/// What decimation did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DecimateReport {
    pub input_vertices: usize,
    pub input_faces: usize,
    pub output_vertices: usize,
    pub output_faces: usize,
    pub target_faces: usize,
    /// Edge collapses performed.
    pub collapses: usize,
    /// Collapses popped from the queue but refused (link condition, valence, normal, sliver).
    pub rejected_collapses: usize,
    /// Vertices that could not move: boundary, non-manifold edge or bow-tie vertices.
    pub locked_vertices: usize,
    /// Largest quadric cost of a performed collapse (area-weighted squared plane distance,
    /// mm^2 * mm^2).
    pub max_quadric_error: f64,
    /// Largest RMS distance (mm) of a collapse's new position to the planes of the faces its
    /// quadric summarizes (the cost divided by their total area, square-rooted).
    pub max_error_mm: f64,
    pub status: DecimateStatus,
}

/// Why `decimate` refused its input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecimateError {
    #[error("target_faces must be at least 1")]
    ZeroTarget,
    #[error("max_normal_change_deg is {value}; use a value in (0, 180]")]
    BadNormalThreshold { value: f64 },
    #[error("min_quality is {value}; use a value in [0, 1)")]
    BadMinQuality { value: f64 },
    #[error("face {face} repeats a vertex; run repair (drop degenerate faces) before decimating")]
    RepeatedVertex { face: usize },
    #[error("the mesh has {n_vertices} vertices; decimation supports at most 2^32 - 1")]
    TooManyVertices { n_vertices: usize },
    #[error("the decimated mesh is invalid: {0}")]
    Output(#[from] MeshError),
}

/// Quadric-error edge collapse of `mesh` to `options.target_faces` faces.
///
/// Returns a compact mesh (no unreferenced vertices; surviving vertices keep their relative
/// order, faces their order and winding) and a report. Locked vertices (see module docs) keep
/// their exact coordinates.
pub fn decimate(
    mesh: &Mesh,
    options: &DecimateOptions,
) -> Result<(Mesh, DecimateReport), DecimateError> {
    if options.target_faces == 0 {
        return Err(DecimateError::ZeroTarget);
    }
    let deg = options.max_normal_change_deg;
    if !(deg > 0.0 && deg <= 180.0) {
        return Err(DecimateError::BadNormalThreshold { value: deg });
    }
    let q = options.min_quality;
    if !(0.0..1.0).contains(&q) {
        return Err(DecimateError::BadMinQuality { value: q });
    }
    if mesh.n_vertices() >= u32::MAX as usize {
        return Err(DecimateError::TooManyVertices {
            n_vertices: mesh.n_vertices(),
        });
    }
    if let Some(face) = mesh
        .faces()
        .iter()
        .position(|f| f[0] == f[1] || f[1] == f[2] || f[2] == f[0])
    {
        return Err(DecimateError::RepeatedVertex { face });
    }

    let mut state = State::new(mesh, options);
    let (collapses, rejected, max_cost, max_rms2) = state.run(options.target_faces);
    let n_faces = state.n_faces;
    let status = if mesh.n_faces() <= options.target_faces {
        DecimateStatus::AlreadyAtTarget
    } else if n_faces == options.target_faces {
        DecimateStatus::Reached
    } else if n_faces + 1 == options.target_faces {
        DecimateStatus::ParityOneBelow
    } else {
        DecimateStatus::NoValidCollapse
    };
    let locked_vertices = state.locked.iter().filter(|&&l| l).count();
    let out = state.into_mesh()?;
    let report = DecimateReport {
        input_vertices: mesh.n_vertices(),
        input_faces: mesh.n_faces(),
        output_vertices: out.n_vertices(),
        output_faces: out.n_faces(),
        target_faces: options.target_faces,
        collapses,
        rejected_collapses: rejected,
        locked_vertices,
        max_quadric_error: max_cost,
        max_error_mm: max_rms2.sqrt(),
        status,
    };
    Ok((out, report))
}

/// Symmetric 4x4 plane quadric `sum_f area_f (n_f . x + d_f)^2` in 10 coefficients
/// (xx xy xz yy yz zz xd yd zd dd), plus the total area it sums.
#[derive(Debug, Clone, Copy, Default)]
struct Quadric {
    a: [f64; 10],
    area: f64,
}

impl Quadric {
    /// Plane through `p` with unit normal `n`, weighted by `w`.
    fn plane(n: Point3, p: Point3, w: f64) -> Self {
        let d = -dot(n, p);
        let [x, y, z] = n;
        Self {
            a: [
                x * x,
                x * y,
                x * z,
                y * y,
                y * z,
                z * z,
                x * d,
                y * d,
                z * d,
                d * d,
            ]
            .map(|c| c * w),
            area: w,
        }
    }

    fn add(&self, o: &Self) -> Self {
        Self {
            a: std::array::from_fn(|k| self.a[k] + o.a[k]),
            area: self.area + o.area,
        }
    }

    /// `A p` (the 3x3 block times p).
    fn a_times(&self, p: Point3) -> Point3 {
        let a = &self.a;
        [
            a[0] * p[0] + a[1] * p[1] + a[2] * p[2],
            a[1] * p[0] + a[3] * p[1] + a[4] * p[2],
            a[2] * p[0] + a[4] * p[1] + a[5] * p[2],
        ]
    }

    fn b(&self) -> Point3 {
        [self.a[6], self.a[7], self.a[8]]
    }

    /// `p^T A p + 2 b.p + c`.
    fn eval(&self, p: Point3) -> f64 {
        dot(p, self.a_times(p)) + 2.0 * dot(self.b(), p) + self.a[9]
    }

    /// The minimizer `A^{-1} (-b)`, if A is well-conditioned: `det A / (tr A / 3)^3` (the
    /// product of the eigenvalues over the cube of their mean, in [0, 1] for a positive
    /// semi-definite A) must exceed 1e-3, so flat and cylindrical patches fall back.
    fn optimum(&self) -> Option<Point3> {
        let a = &self.a;
        let (xx, xy, xz, yy, yz, zz) = (a[0], a[1], a[2], a[3], a[4], a[5]);
        let c00 = yy * zz - yz * yz;
        let c01 = xz * yz - xy * zz;
        let c02 = xy * yz - xz * yy;
        let det = xx * c00 + xy * c01 + xz * c02;
        let mean = (xx + yy + zz) / 3.0;
        if !(mean > 0.0 && det > 1e-3 * mean * mean * mean) {
            return None;
        }
        let c11 = xx * zz - xz * xz;
        let c12 = xy * xz - xx * yz;
        let c22 = xx * yy - xy * xy;
        let r = scale(self.b(), -1.0 / det);
        Some([
            c00 * r[0] + c01 * r[1] + c02 * r[2],
            c01 * r[0] + c11 * r[1] + c12 * r[2],
            c02 * r[0] + c12 * r[1] + c22 * r[2],
        ])
    }

    /// Where to put the merged vertex of edge (p, q): the optimum if it is sound and within one
    /// edge length of the midpoint, else the best of the segment's midpoint, endpoints and its
    /// own minimum along the segment.
    fn placement(&self, p: Point3, q: Point3) -> Point3 {
        let e = sub(q, p);
        let mid = add(p, scale(e, 0.5));
        if let Some(x) = self.optimum() {
            let off = sub(x, mid);
            if dot(off, off) <= dot(e, e) {
                return x;
            }
        }
        // f(t) = Q(p + t e) = Q(p) + 2 t (A p + b).e + t^2 e.A e: one pass over the quadric,
        // then each candidate is three flops (this runs for most edges of a tube).
        let ap = self.a_times(p);
        let f0 = dot(p, ap) + 2.0 * dot(self.b(), p) + self.a[9];
        let slope = dot(add(ap, self.b()), e);
        let curv = dot(e, self.a_times(e));
        let f = |t: f64| f0 + t * (2.0 * slope + t * curv);
        let mut best = (0.5, f(0.5));
        let t_min = if curv > 0.0 {
            (-slope / curv).clamp(0.0, 1.0)
        } else {
            0.5
        };
        for t in [0.0, 1.0, t_min] {
            if f(t) < best.1 {
                best = (t, f(t));
            }
        }
        add(p, scale(e, best.0))
    }
}

/// A planned collapse: `remove` merges into `keep`, which moves to `p`.
#[derive(Debug, Clone, Copy)]
struct Plan {
    keep: u32,
    remove: u32,
    p: Point3,
    /// Quadric cost at `p` (non-negative).
    cost: f64,
    /// Area summed by the merged quadric (mm^2), for the report's mm figure.
    area: f64,
}

const NONE: u32 = u32::MAX;

/// The live faces or edges around one vertex. Inline up to ten (an interior vertex has about six
/// of each, a few more between collapses), so a collapse reads a vertex's list from the vertex's
/// own slot instead of through a pointer to a separate allocation: the loop is bound by such
/// loads. The same order and operations as a `Vec`.
type List = SmallVec<[u32; 10]>;

/// Indexed 4-ary min-heap of edges keyed by collapse cost: one slot per edge, updated in place
/// when a collapse changes an edge's cost. A lazy heap (push a new entry, drop stale ones on pop)
/// was measured first: 90 % of its pops were stale and they took half the run time. Keys pack
/// the cost's `f32` bits (a non-negative float's bits order like its value; `f32` resolves
/// priorities finely enough) above the edge id, so comparisons are single integer compares and
/// ties are deterministic. Four children per node halve the depth of a binary heap.
#[derive(Debug, Default)]
struct EdgeQueue {
    heap: Vec<u64>,
    /// Position of each edge in `heap`, or `NONE`.
    slot: Vec<u32>,
}

impl EdgeQueue {
    fn key(cost: f64, edge: u32) -> u64 {
        (((cost as f32).to_bits() as u64) << 32) | edge as u64
    }

    /// A queue over `n_edges` edge ids holding the given (cost, edge) pairs.
    fn new(n_edges: usize, items: impl Iterator<Item = (f64, u32)>) -> Self {
        let mut q = Self {
            heap: items.map(|(c, e)| Self::key(c, e)).collect(),
            slot: vec![NONE; n_edges],
        };
        for (i, &k) in q.heap.iter().enumerate() {
            q.slot[k as u32 as usize] = i as u32;
        }
        for i in (0..q.heap.len().div_ceil(4)).rev() {
            q.sift_down(i);
        }
        q
    }

    fn place(&mut self, i: usize, key: u64) {
        self.heap[i] = key;
        self.slot[key as u32 as usize] = i as u32;
    }

    /// Inserts `edge` or changes its cost.
    fn set(&mut self, edge: u32, cost: f64) {
        let key = Self::key(cost, edge);
        let i = self.slot[edge as usize];
        if i == NONE {
            self.heap.push(key);
            let last = self.heap.len() - 1;
            self.place(last, key);
            self.sift_up(last);
        } else {
            let i = i as usize;
            let old = self.heap[i];
            self.place(i, key);
            if key < old {
                self.sift_up(i);
            } else {
                self.sift_down(i);
            }
        }
    }

    /// Takes `edge` out of the queue if it is in it.
    fn remove(&mut self, edge: u32) {
        let i = self.slot[edge as usize];
        if i == NONE {
            return;
        }
        self.slot[edge as usize] = NONE;
        let last = self.heap.pop().expect("a queued edge is in the heap");
        let i = i as usize;
        if i < self.heap.len() {
            // The last key fills the hole and moves whichever way restores the order.
            self.place(i, last);
            self.sift_up(i);
            let j = self.slot[last as u32 as usize] as usize;
            self.sift_down(j);
        }
    }

    /// The cheapest edge, removed from the queue.
    fn pop(&mut self) -> Option<u32> {
        let top = *self.heap.first()?;
        self.remove(top as u32);
        Some(top as u32)
    }

    fn sift_up(&mut self, mut i: usize) {
        let key = self.heap[i];
        while i > 0 {
            let parent = (i - 1) / 4;
            if self.heap[parent] <= key {
                break;
            }
            let moved = self.heap[parent];
            self.place(i, moved);
            i = parent;
        }
        self.place(i, key);
    }

    fn sift_down(&mut self, mut i: usize) {
        let n = self.heap.len();
        let key = self.heap[i];
        loop {
            let first = 4 * i + 1;
            if first >= n {
                break;
            }
            let mut m = first;
            for c in first + 1..(first + 4).min(n) {
                if self.heap[c] < self.heap[m] {
                    m = c;
                }
            }
            if self.heap[m] >= key {
                break;
            }
            let moved = self.heap[m];
            self.place(i, moved);
            i = m;
        }
        self.place(i, key);
    }
}

/// The mesh being decimated: positions in input coordinates, quadrics in coordinates centred
/// on the bounding box (so their constant terms do not swamp small costs far from the origin).
struct State {
    pos: Vec<Point3>,
    quad: Vec<Quadric>,
    center: Point3,
    locked: Vec<bool>,
    boundary: Vec<bool>,
    alive: Vec<bool>,
    faces: Vec<[u32; 3]>,
    face_alive: Vec<bool>,
    /// Live faces around each vertex.
    vf: Vec<List>,
    /// Current end points of each edge (renamed as vertices merge).
    edges: Vec<[u32; 2]>,
    /// Live edges around each vertex.
    ve: Vec<List>,
    n_faces: usize,
    /// Scratch marks for neighbour tests, compared against `stamp`.
    mark: Vec<u32>,
    stamp: u32,
    queue: EdgeQueue,
    cos_max: f64,
    min_quality: f64,
}

/// Quality below which a face counts as degenerate whatever `min_quality` says.
const DEGENERATE_QUALITY: f64 = 1e-6;

impl State {
    fn new(mesh: &Mesh, options: &DecimateOptions) -> Self {
        let n = mesh.n_vertices();
        let pos = mesh.vertices().to_vec();
        let faces: Vec<[u32; 3]> = mesh.faces().iter().map(|f| f.map(|v| v as u32)).collect();
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in &pos {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let center = if n > 0 {
            std::array::from_fn(|k| 0.5 * (lo[k] + hi[k]))
        } else {
            [0.0; 3]
        };

        // The quadrics (summed in face order) beside the connectivity, which needs only the
        // faces: the mesh's topology (usually built by the stage before, so kept) lists the
        // undirected edges in (smaller, larger vertex) order with their faces.
        let (quad, (vf, edges, ve, boundary, locked)) = rayon::join(
            || {
                let mut quad = vec![Quadric::default(); n];
                for f in &faces {
                    let [a, b, c] = f.map(|v| sub(pos[v as usize], center));
                    let nrm = cross(sub(b, a), sub(c, a));
                    let len = norm(nrm);
                    if len > 0.0 {
                        let qf = Quadric::plane(scale(nrm, 1.0 / len), a, 0.5 * len);
                        for &v in f {
                            quad[v as usize] = quad[v as usize].add(&qf);
                        }
                    }
                }
                quad
            },
            || connectivity(mesh, &faces),
        );
        let mut state = Self {
            pos,
            quad,
            center,
            locked,
            boundary,
            alive: vec![true; n],
            n_faces: faces.len(),
            face_alive: vec![true; faces.len()],
            faces,
            vf,
            mark: vec![0; n],
            stamp: 0,
            ve,
            edges,
            queue: EdgeQueue::default(),
            cos_max: options.max_normal_change_deg.to_radians().cos(),
            min_quality: options.min_quality,
        };
        // Each plan reads the state only; collected in edge order.
        let initial: Vec<(f64, u32)> = (0..state.edges.len() as u32)
            .into_par_iter()
            .filter_map(|e| {
                let [a, b] = state.edges[e as usize];
                state.plan(a, b).map(|plan| (plan.cost, e))
            })
            .collect();
        state.queue = EdgeQueue::new(state.edges.len(), initial.into_iter());
        state
    }

    /// The collapse of edge (a, b), or `None` if both ends are locked.
    fn plan(&self, a: u32, b: u32) -> Option<Plan> {
        let (la, lb) = (self.locked[a as usize], self.locked[b as usize]);
        if la && lb {
            return None;
        }
        let q = self.quad[a as usize].add(&self.quad[b as usize]);
        let (keep, remove, p) = if la {
            (a, b, self.pos[a as usize])
        } else if lb {
            (b, a, self.pos[b as usize])
        } else {
            let pa = sub(self.pos[a as usize], self.center);
            let pb = sub(self.pos[b as usize], self.center);
            (a, b, add(q.placement(pa, pb), self.center))
        };
        let cost = q.eval(sub(p, self.center));
        Some(Plan {
            keep,
            remove,
            p,
            // Also maps -0.0 and NaN to +0.0, whose bits order correctly.
            cost: if cost > 0.0 { cost } else { 0.0 },
            area: q.area,
        })
    }

    /// Collapses cheapest-first until at most `target` faces remain or the queue runs dry.
    /// Returns (collapses, rejected, max cost, max cost / area).
    fn run(&mut self, target: usize) -> (usize, usize, f64, f64) {
        let (mut collapses, mut rejected) = (0, 0);
        let (mut max_cost, mut max_rms2) = (0.0f64, 0.0f64);
        while self.n_faces > target {
            let Some(e) = self.queue.pop() else { break };
            let [a, b] = self.edges[e as usize];
            let c = self.plan(a, b).expect("a queued edge has an unlocked end");
            // A refused edge stays out of the queue until a collapse next to it changes its cost.
            if !self.can_collapse(c.keep, c.remove, c.p) {
                rejected += 1;
                continue;
            }
            self.collapse(c.keep, c.remove, c.p);
            collapses += 1;
            max_cost = max_cost.max(c.cost);
            if c.area > 0.0 {
                max_rms2 = max_rms2.max(c.cost / c.area);
            }
        }
        (collapses, rejected, max_cost, max_rms2)
    }

    fn next_stamp(&mut self) -> u32 {
        self.stamp = self.stamp.wrapping_add(1);
        if self.stamp == 0 {
            self.mark.fill(0);
            self.stamp = 1;
        }
        self.stamp
    }

    /// Link condition, valence, and geometry tests for merging `r` into `k` at `p`.
    fn can_collapse(&mut self, k: u32, r: u32, p: Point3) -> bool {
        // The faces on edge (k, r) and their third vertices.
        let mut opposite = [u32::MAX; 2];
        let mut n_shared = 0;
        for &f in &self.vf[r as usize] {
            let face = self.faces[f as usize];
            if face.contains(&k) {
                if n_shared == 2 {
                    return false;
                }
                opposite[n_shared] = face.iter().copied().find(|&v| v != k && v != r).unwrap();
                n_shared += 1;
            }
        }
        if n_shared != 2 || opposite[0] == opposite[1] {
            return false;
        }
        // Link condition: the only common neighbours of k and r are the two opposite vertices.
        let s = self.next_stamp();
        for &f in &self.vf[k as usize] {
            for v in self.faces[f as usize] {
                self.mark[v as usize] = s;
            }
        }
        for &f in &self.vf[r as usize] {
            for v in self.faces[f as usize] {
                if v != k && v != r && !opposite.contains(&v) && self.mark[v as usize] == s {
                    return false;
                }
            }
        }
        // An interior vertex with three neighbours would be left with two (a folded pair).
        for o in opposite {
            if !self.boundary[o as usize] && self.vf[o as usize].len() <= 3 {
                return false;
            }
        }
        // Geometry of every face that survives and moves.
        for &v in &[k, r] {
            for &f in &self.vf[v as usize] {
                let face = self.faces[f as usize];
                if face.contains(&k) && face.contains(&r) {
                    continue;
                }
                let old = face.map(|w| self.pos[w as usize]);
                let new = face.map(|w| if w == v { p } else { self.pos[w as usize] });
                let (n0, q0) = normal_and_quality(old);
                let (n1, q1) = normal_and_quality(new);
                if q1 < DEGENERATE_QUALITY.max(self.min_quality) && q1 < q0 {
                    return false;
                }
                let (l0, l1) = (norm(n0), norm(n1));
                if l0 > 0.0 && l1 > 0.0 && dot(n0, n1) < self.cos_max * l0 * l1 {
                    return false;
                }
            }
        }
        true
    }

    /// Merges `r` into `k`, moves `k` to `p`, and queues the new edges around `k`.
    fn collapse(&mut self, k: u32, r: u32, p: Point3) {
        let (ku, ru) = (k as usize, r as usize);
        let r_faces = std::mem::take(&mut self.vf[ru]);
        for f in r_faces {
            let fu = f as usize;
            let face = self.faces[fu];
            if face.contains(&k) {
                self.face_alive[fu] = false;
                self.n_faces -= 1;
                for w in face {
                    if w != r {
                        let list = &mut self.vf[w as usize];
                        if let Some(i) = list.iter().position(|&g| g == f) {
                            list.swap_remove(i);
                        }
                    }
                }
            } else {
                for w in self.faces[fu].iter_mut() {
                    if *w == r {
                        *w = k;
                    }
                }
                self.vf[ku].push(f);
            }
        }
        self.alive[ru] = false;
        self.pos[ku] = p;
        self.quad[ku] = self.quad[ku].add(&self.quad[ru]);

        // Edges of r: (r, k) and (r, o) for the two opposite vertices o disappear (k already
        // has an edge to o); the link condition guarantees every other (r, w) becomes a new
        // (k, w).
        let r_edges = std::mem::take(&mut self.ve[ru]);
        let s = self.next_stamp();
        for &e in &self.ve[ku] {
            let [x, y] = self.edges[e as usize];
            self.mark[(x ^ y ^ k) as usize] = s;
        }
        for e in r_edges {
            let [x, y] = self.edges[e as usize];
            let w = x ^ y ^ r;
            if self.mark[w as usize] == s || w == k {
                self.queue.remove(e);
                let owner = if w == k { ku } else { w as usize };
                let list = &mut self.ve[owner];
                if let Some(i) = list.iter().position(|&g| g == e) {
                    list.swap_remove(i);
                }
            } else {
                self.edges[e as usize] = [k.min(w), k.max(w)];
                self.ve[ku].push(e);
            }
        }
        for i in 0..self.ve[ku].len() {
            let e = self.ve[ku][i];
            let [x, y] = self.edges[e as usize];
            match self.plan(x, y) {
                Some(plan) => self.queue.set(e, plan.cost),
                None => self.queue.remove(e),
            }
        }
    }

    /// The live faces over the referenced vertices, renumbered in their original order.
    fn into_mesh(self) -> Result<Mesh, MeshError> {
        let mut new_index = vec![u32::MAX; self.pos.len()];
        for (f, face) in self.faces.iter().enumerate() {
            if self.face_alive[f] {
                for &v in face {
                    new_index[v as usize] = 0;
                }
            }
        }
        let mut vertices = Vec::new();
        for (v, slot) in new_index.iter_mut().enumerate() {
            if *slot == 0 {
                *slot = vertices.len() as u32;
                vertices.push(self.pos[v]);
            }
        }
        let faces = self
            .faces
            .iter()
            .zip(&self.face_alive)
            .filter(|(_, alive)| **alive)
            .map(|(face, _)| face.map(|v| new_index[v as usize] as usize))
            .collect();
        Mesh::new(vertices, faces)
    }
}

/// What [`State`] needs of the faces alone, read off the mesh's topology: the live faces and
/// edges around each vertex (each list sized by degree up front: growing 10^5 small lists one
/// push at a time showed up in profiles), the undirected edges in (smaller, larger vertex) order, and which vertices are
/// on the boundary and which are locked (on the boundary, on a non-manifold edge, or a bow-tie).
#[allow(clippy::type_complexity)]
fn connectivity(
    mesh: &Mesh,
    faces: &[[u32; 3]],
) -> (Vec<List>, Vec<[u32; 2]>, Vec<List>, Vec<bool>, Vec<bool>) {
    let n = mesh.n_vertices();
    let topo = mesh.topology();
    // The topology lists each vertex's faces in face order, as pushing them face by face would.
    let vf: Vec<List> = (0..n)
        .map(|v| {
            let around = topo.vertex_faces(v);
            let mut list = List::with_capacity(around.len() + 4);
            list.extend(around.iter().map(|&f| f as u32));
            list
        })
        .collect();
    // Edges with their number of faces: 1 boundary, 2 interior, more non-manifold (no face
    // repeats a vertex here, so an edge's faces are its face sides).
    let topo_edges = topo.edges();
    let mut boundary = vec![false; n];
    let mut locked = vec![false; n];
    let mut edges: Vec<[u32; 2]> = Vec::with_capacity(topo_edges.len());
    // A vertex has as many edges as faces (interior) or one more (boundary).
    let mut ve: Vec<List> = vf
        .iter()
        .map(|l| List::with_capacity(l.len() + 4))
        .collect();
    for edge in topo_edges {
        let [a, b] = edge.v.map(|v| v as u32);
        match edge.faces.len() {
            1 => {
                for v in [a, b] {
                    boundary[v as usize] = true;
                    locked[v as usize] = true;
                }
            }
            2 => {}
            _ => {
                locked[a as usize] = true;
                locked[b as usize] = true;
            }
        }
        ve[a as usize].push(edges.len() as u32);
        ve[b as usize].push(edges.len() as u32);
        edges.push([a, b]);
    }
    let bow_tie: Vec<bool> = (0..n)
        .into_par_iter()
        .map_init(
            || (Vec::new(), Vec::new()),
            |scratch, v| !locked[v] && fan_count(v as u32, faces, &vf[v], scratch) > 1,
        )
        .collect();
    for (l, b) in locked.iter_mut().zip(bow_tie) {
        *l |= b;
    }
    (vf, edges, ve, boundary, locked)
}

/// Twice-area normal and quality `4 sqrt(3) area / sum of squared edge lengths` of a triangle.
fn normal_and_quality([a, b, c]: [Point3; 3]) -> (Point3, f64) {
    let (ab, bc, ca) = (sub(b, a), sub(c, b), sub(a, c));
    let n = cross(ab, sub(c, a));
    let l2 = dot(ab, ab) + dot(bc, bc) + dot(ca, ca);
    let q = if l2 > 0.0 {
        2.0 * 3f64.sqrt() * norm(n) / l2
    } else {
        0.0
    };
    (n, q)
}

/// Number of fans around `v`: groups of its faces connected through shared edges at `v`
/// (1 for a manifold vertex, more for a bow-tie).
///
/// `scratch` is reused between calls so the per-vertex pass allocates nothing.
fn fan_count(
    v: u32,
    faces: &[[u32; 3]],
    vf: &[u32],
    scratch: &mut (Vec<u32>, Vec<usize>),
) -> usize {
    if vf.len() <= 1 {
        return vf.len();
    }
    // Union-find over the spoke vertices; each face joins its two spokes.
    let (spokes, parent) = scratch;
    spokes.clear();
    parent.clear();
    fn find(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for &f in vf {
        let face = faces[f as usize];
        let at = face.iter().position(|&w| w == v).unwrap();
        let ends = [face[(at + 1) % 3], face[(at + 2) % 3]].map(|w| {
            spokes.iter().position(|&s| s == w).unwrap_or_else(|| {
                spokes.push(w);
                parent.push(parent.len());
                parent.len() - 1
            })
        });
        let (x, y) = (find(parent, ends[0]), find(parent, ends[1]));
        parent[x] = y;
    }
    (0..parent.len()).filter(|&i| find(parent, i) == i).count()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Topology;
    use crate::mesh::closest::{MeshLocator, distance_stats};
    use crate::mesh::vec3::normalize;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::f64::consts::PI;

    /// Open cylinder along z, `n_around` x `n_along` vertices, rings staggered by half a step,
    /// outward-facing, with optional radial noise (mm).
    fn cylinder(n_around: usize, n_along: usize, radius: f64, length: f64, noise: f64) -> Mesh {
        cylinder_seeded(n_around, n_along, radius, length, noise, 1)
    }

    fn cylinder_seeded(
        n_around: usize,
        n_along: usize,
        radius: f64,
        length: f64,
        noise: f64,
        seed: u64,
    ) -> Mesh {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut vertices = Vec::new();
        for j in 0..n_along {
            for i in 0..n_around {
                let t = 2.0 * PI * (i as f64 + 0.5 * (j % 2) as f64) / n_around as f64;
                let r = radius
                    + if noise > 0.0 {
                        rng.random_range(-noise..noise)
                    } else {
                        0.0
                    };
                let z = length * j as f64 / (n_along - 1) as f64;
                vertices.push([r * t.cos(), r * t.sin(), z]);
            }
        }
        let mut faces = Vec::new();
        for j in 0..n_along - 1 {
            for i in 0..n_around {
                let a = j * n_around + i;
                let b = j * n_around + (i + 1) % n_around;
                let c = (j + 1) * n_around + (i + 1) % n_around;
                let d = (j + 1) * n_around + i;
                if j % 2 == 0 {
                    faces.push([a, b, d]);
                    faces.push([b, c, d]);
                } else {
                    faces.push([a, b, c]);
                    faces.push([a, c, d]);
                }
            }
        }
        Mesh::new(vertices, faces).unwrap()
    }

    /// UV sphere (closed) of radius `r`.
    fn sphere(n_lat: usize, n_lon: usize, r: f64) -> Mesh {
        let mut vertices = vec![[0.0, 0.0, r]];
        for i in 1..n_lat {
            let th = PI * i as f64 / n_lat as f64;
            for j in 0..n_lon {
                let ph = 2.0 * PI * j as f64 / n_lon as f64;
                vertices.push([
                    r * th.sin() * ph.cos(),
                    r * th.sin() * ph.sin(),
                    r * th.cos(),
                ]);
            }
        }
        vertices.push([0.0, 0.0, -r]);
        let south = vertices.len() - 1;
        let at = |i: usize, j: usize| 1 + (i - 1) * n_lon + j % n_lon;
        let mut faces = Vec::new();
        for j in 0..n_lon {
            faces.push([0, at(1, j), at(1, j + 1)]);
            faces.push([south, at(n_lat - 1, j + 1), at(n_lat - 1, j)]);
        }
        for i in 1..n_lat - 1 {
            for j in 0..n_lon {
                faces.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                faces.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
        Mesh::new(vertices, faces).unwrap()
    }

    /// Points spread over a mesh: vertices, face centroids and edge midpoints.
    fn surface_samples(m: &Mesh) -> Vec<Point3> {
        let v = m.vertices();
        let mut out = v.to_vec();
        for f in m.faces() {
            let [a, b, c] = f.map(|i| v[i]);
            out.push(scale(add(add(a, b), c), 1.0 / 3.0));
            out.push(scale(add(a, b), 0.5));
            out.push(scale(add(b, c), 0.5));
            out.push(scale(add(c, a), 0.5));
        }
        out
    }

    /// Two-way Hausdorff distance, sampled.
    fn hausdorff(a: &Mesh, b: &Mesh) -> f64 {
        let (la, lb) = (MeshLocator::new(a), MeshLocator::new(b));
        let ab = distance_stats(&surface_samples(a), &lb).max;
        let ba = distance_stats(&surface_samples(b), &la).max;
        ab.max(ba)
    }

    /// Boundary loops as cycles of positions, each rotated to start at its smallest point.
    fn loop_positions(m: &Mesh) -> Vec<Vec<Point3>> {
        let mut loops: Vec<Vec<Point3>> = Topology::build(m)
            .boundary_loops()
            .into_iter()
            .map(|l| {
                let pts: Vec<Point3> = l.iter().map(|&v| m.vertices()[v]).collect();
                let start = (0..pts.len())
                    .min_by(|&i, &j| pts[i].partial_cmp(&pts[j]).unwrap())
                    .unwrap();
                let mut rotated = pts[start..].to_vec();
                rotated.extend_from_slice(&pts[..start]);
                rotated
            })
            .collect();
        loops.sort_by(|a, b| a[0].partial_cmp(&b[0]).unwrap());
        loops
    }

    /// The smallest cosine between an output face's normal and the input's normal at the
    /// nearest point to the face's centroid.
    fn worst_normal_agreement(input: &Mesh, output: &Mesh) -> f64 {
        let loc = MeshLocator::new(input);
        let (vi, vo) = (input.vertices(), output.vertices());
        output
            .faces()
            .iter()
            .map(|f| {
                let [a, b, c] = f.map(|i| vo[i]);
                let n = normalize(cross(sub(b, a), sub(c, a)));
                let g = loc.closest(scale(add(add(a, b), c), 1.0 / 3.0));
                let [x, y, z] = input.faces()[g.face].map(|i| vi[i]);
                dot(n, normalize(cross(sub(y, x), sub(z, x))))
            })
            .fold(1.0, f64::min)
    }

    /// Everything decimation promises, checked on one input; returns the output, the report, the
    /// Hausdorff distance (mm) and the largest turn of a face from the input's normal nearby
    /// (degrees).
    fn check(input: &Mesh, options: &DecimateOptions) -> (Mesh, DecimateReport, f64, f64) {
        let (out, report) = decimate(input, options).unwrap();
        assert_eq!(report.output_faces, out.n_faces());
        assert_eq!(report.output_vertices, out.n_vertices());
        let topo = Topology::build(&out);
        assert!(topo.non_manifold_edges().is_empty(), "non-manifold edges");
        assert!(
            topo.non_manifold_vertices().is_empty(),
            "non-manifold vertices"
        );
        let used: std::collections::HashSet<usize> =
            out.faces().iter().flatten().copied().collect();
        assert_eq!(used.len(), out.n_vertices(), "unreferenced vertices");
        assert_eq!(
            loop_positions(input),
            loop_positions(&out),
            "boundary loops changed"
        );
        let turn = worst_normal_agreement(input, &out).acos().to_degrees();
        assert!(
            turn < 90.0,
            "a face opposes the input's normal: turned {turn:.0} deg"
        );
        let h = hausdorff(input, &out);
        println!("{report:?}: Hausdorff {h:.3} mm, worst normal turn {turn:.1} deg");
        (out, report, h, turn)
    }

    #[test]
    fn cylinder_to_ten_percent_keeps_shape_loops_and_normals() {
        let input = cylinder(96, 60, 10.0, 40.0, 0.0);
        let target = input.n_faces() / 10 / 2 * 2;
        let options = DecimateOptions {
            target_faces: target,
            ..Default::default()
        };
        let (out, report, h, turn) = check(&input, &options);
        assert!(turn < 30.0, "a face turned {turn:.1} deg");
        assert_eq!(report.status, DecimateStatus::Reached, "{report:?}");
        assert_eq!(out.n_faces(), target);
        assert_eq!(report.locked_vertices, 2 * 96);
        // Quadric placement hugs the circle far better than the chord sag of an even ~16-gon
        // (0.19 mm); measured 0.03 mm.
        assert!(h < 0.1, "Hausdorff {h} mm, {report:?}");
        assert!(
            report.max_error_mm < 0.3 && report.max_error_mm > 0.0,
            "{report:?}"
        );
    }

    #[test]
    fn noisy_cylinder_stays_within_noise_and_sag() {
        let input = cylinder(80, 50, 10.0, 35.0, 0.05);
        let target = input.n_faces() / 10 / 2 * 2;
        let options = DecimateOptions {
            target_faces: target,
            ..Default::default()
        };
        let (out, report, h, turn) = check(&input, &options);
        assert!(turn < 30.0, "a face turned {turn:.1} deg");
        assert_eq!(out.n_faces(), target, "{report:?}");
        // Noise of +-0.05 mm; measured 0.17 mm.
        assert!(h < 0.3, "Hausdorff {h} mm, {report:?}");
    }

    #[test]
    fn random_tubes_keep_every_invariant() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for seed in 0..6 {
            let n_around = rng.random_range(16..60);
            let n_along = rng.random_range(8..30);
            let input = cylinder_seeded(n_around, n_along, 5.0, 12.0, 0.1, seed);
            let target = rng.random_range(input.n_faces() / 10..input.n_faces() / 2);
            let options = DecimateOptions {
                target_faces: target,
                ..Default::default()
            };
            let (out, report, _, _) = check(&input, &options);
            match report.status {
                DecimateStatus::Reached => assert_eq!(out.n_faces(), target),
                DecimateStatus::ParityOneBelow => assert_eq!(out.n_faces() + 1, target),
                DecimateStatus::NoValidCollapse => assert!(out.n_faces() > target),
                DecimateStatus::AlreadyAtTarget => unreachable!("target is below the input"),
            }
            assert_eq!(report.collapses * 2, input.n_faces() - out.n_faces());
        }
    }

    #[test]
    fn closed_sphere_keeps_its_topology() {
        let input = sphere(40, 80, 5.0);
        let options = DecimateOptions {
            target_faces: 600,
            ..Default::default()
        };
        let (out, report, h, turn) = check(&input, &options);
        assert!(turn < 30.0, "a face turned {turn:.1} deg");
        assert_eq!(report.status, DecimateStatus::Reached);
        assert_eq!(report.locked_vertices, 0);
        let topo = Topology::build(&out);
        let euler = out.n_vertices() as i64 - topo.edges().len() as i64 + out.n_faces() as i64;
        assert_eq!(euler, 2);
        assert!(h < 0.15, "Hausdorff {h} mm"); // measured 0.08 mm
    }

    #[test]
    fn odd_target_on_even_parity_ends_one_below() {
        let input = cylinder(40, 20, 10.0, 20.0, 0.0);
        let options = DecimateOptions {
            target_faces: 501,
            ..Default::default()
        };
        let (out, report) = decimate(&input, &options).unwrap();
        assert_eq!(report.status, DecimateStatus::ParityOneBelow);
        assert_eq!(out.n_faces(), 500);
    }

    #[test]
    fn small_input_is_returned_compacted() {
        let input = cylinder(12, 4, 1.0, 1.0, 0.0);
        let (mut v, f) = input.clone().into_parts();
        v.push([9.0, 9.0, 9.0]); // unreferenced
        let padded = Mesh::new(v, f).unwrap();
        let (out, report) = decimate(&padded, &DecimateOptions::default()).unwrap();
        assert_eq!(report.status, DecimateStatus::AlreadyAtTarget);
        assert_eq!(out, input);
    }

    #[test]
    fn strict_thresholds_stop_early_and_say_so() {
        let input = sphere(12, 24, 5.0);
        let options = DecimateOptions {
            target_faces: 8,
            max_normal_change_deg: 1.0,
            ..Default::default()
        };
        let (out, report) = decimate(&input, &options).unwrap();
        assert_eq!(report.status, DecimateStatus::NoValidCollapse);
        assert!(out.n_faces() > 8);
        assert!(report.rejected_collapses > 0);
    }

    #[test]
    fn bad_options_and_input_are_errors() {
        let input = cylinder(12, 4, 1.0, 1.0, 0.0);
        let with = |o: DecimateOptions| decimate(&input, &o).unwrap_err();
        let d = DecimateOptions::default;
        assert_eq!(
            with(DecimateOptions {
                target_faces: 0,
                ..d()
            }),
            DecimateError::ZeroTarget
        );
        assert!(matches!(
            with(DecimateOptions {
                max_normal_change_deg: 0.0,
                ..d()
            }),
            DecimateError::BadNormalThreshold { .. }
        ));
        assert!(matches!(
            with(DecimateOptions {
                max_normal_change_deg: f64::NAN,
                ..d()
            }),
            DecimateError::BadNormalThreshold { .. }
        ));
        assert!(matches!(
            with(DecimateOptions {
                min_quality: 1.0,
                ..d()
            }),
            DecimateError::BadMinQuality { .. }
        ));
        let bad = Mesh::new(vec![[0.0; 3], [1.0, 0.0, 0.0]], vec![[0, 1, 1]]).unwrap();
        assert_eq!(
            decimate(&bad, &d()).unwrap_err(),
            DecimateError::RepeatedVertex { face: 0 }
        );
    }

    #[test]
    fn non_manifold_parts_are_locked_not_broken() {
        // A cylinder with a fin: one extra triangle on an interior edge (3 faces on that edge).
        let input = cylinder(30, 20, 5.0, 10.0, 0.0);
        let (mut v, mut f) = input.into_parts();
        let e = f[300];
        v.push([0.0, 0.0, 5.0]);
        f.push([e[0], e[1], v.len() - 1]);
        let finned = Mesh::new(v, f).unwrap();
        let (out, report) = decimate(
            &finned,
            &DecimateOptions {
                target_faces: 200,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(report.locked_vertices >= 2 * 30 + 3);
        let topo = Topology::build(&out);
        assert_eq!(
            topo.non_manifold_edges().len(),
            1,
            "the fin edge stays, nothing else"
        );
        assert!(out.vertices().contains(&[0.0, 0.0, 5.0]));
    }

    #[test]
    fn edge_queue_matches_a_sorted_model() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let n = 300;
        let mut model = std::collections::BTreeMap::new();
        let initial: Vec<(f64, u32)> = (0..n as u32 / 2)
            .map(|e| (e as f64 * 0.37 % 5.0, e))
            .collect();
        let mut queue = EdgeQueue::new(n, initial.iter().copied());
        for &(c, e) in &initial {
            model.insert(e, c as f32);
        }
        for _ in 0..5000 {
            let e = rng.random_range(0..n as u32);
            match rng.random_range(0..3) {
                0 => {
                    let c = rng.random_range(0.0..10.0);
                    queue.set(e, c);
                    model.insert(e, c as f32);
                }
                1 => {
                    queue.remove(e);
                    model.remove(&e);
                }
                _ => {
                    let want = model
                        .iter()
                        .min_by(|a, b| a.1.total_cmp(b.1).then(a.0.cmp(b.0)))
                        .map(|(&e, _)| e);
                    assert_eq!(queue.pop(), want);
                    if let Some(e) = want {
                        model.remove(&e);
                    }
                }
            }
            assert_eq!(queue.heap.len(), model.len());
        }
    }

    /// The connectivity read off the mesh's topology is the one a sort of the face sides gives
    /// (the construction it replaced): the same edges in the same order, the same lists and
    /// flags, on a noisy tube, one with a fin (a non-manifold edge) and one with a bow-tie.
    #[test]
    fn connectivity_is_the_sorted_face_sides() {
        let tube = cylinder_seeded(30, 20, 5.0, 10.0, 0.2, 7);
        let (mut v, mut f) = tube.clone().into_parts();
        let e = f[300];
        v.push([0.0, 0.0, 5.0]);
        f.push([e[0], e[1], v.len() - 1]);
        let finned = Mesh::new(v.clone(), f.clone()).unwrap();
        // Two triangles hung off one tube vertex by that vertex alone.
        let w = f[10][0];
        let base = v.len();
        v.extend([
            [9.0, 0.0, 0.0],
            [9.0, 1.0, 0.0],
            [9.0, 0.0, 1.0],
            [9.0, 1.0, 1.0],
        ]);
        f.push([w, base, base + 1]);
        f.push([w, base + 2, base + 3]);
        let bow_tie = Mesh::new(v, f).unwrap();
        for m in [&tube, &finned, &bow_tie] {
            let faces: Vec<[u32; 3]> = m.faces().iter().map(|f| f.map(|v| v as u32)).collect();
            let (vf, edges, ve, boundary, locked) = connectivity(m, &faces);
            let mut keys: Vec<u64> = faces
                .iter()
                .flat_map(|f| {
                    (0..3).map(move |k| {
                        let (a, b) = (f[k], f[(k + 1) % 3]);
                        ((a.min(b) as u64) << 32) | a.max(b) as u64
                    })
                })
                .collect();
            keys.sort_unstable();
            let n = m.n_vertices();
            let (mut want_edges, mut want_ve) = (Vec::new(), vec![Vec::new(); n]);
            let (mut want_boundary, mut want_locked) = (vec![false; n], vec![false; n]);
            for run in keys.chunk_by(|x, y| x == y) {
                let (a, b) = ((run[0] >> 32) as u32, run[0] as u32);
                if run.len() != 2 {
                    want_locked[a as usize] = true;
                    want_locked[b as usize] = true;
                }
                if run.len() == 1 {
                    want_boundary[a as usize] = true;
                    want_boundary[b as usize] = true;
                }
                want_ve[a as usize].push(want_edges.len() as u32);
                want_ve[b as usize].push(want_edges.len() as u32);
                want_edges.push([a, b]);
            }
            let mut want_vf = vec![Vec::new(); n];
            for (fi, f) in faces.iter().enumerate() {
                for &v in f {
                    want_vf[v as usize].push(fi as u32);
                }
            }
            let s = &mut (Vec::new(), Vec::new());
            for v in 0..n {
                if !want_locked[v] && fan_count(v as u32, &faces, &want_vf[v], s) > 1 {
                    want_locked[v] = true;
                }
            }
            assert_eq!(edges, want_edges);
            assert!(ve.iter().map(|l| &l[..]).eq(want_ve.iter().map(|l| &l[..])));
            assert!(vf.iter().map(|l| &l[..]).eq(want_vf.iter().map(|l| &l[..])));
            assert_eq!(boundary, want_boundary);
            assert_eq!(locked, want_locked);
        }
        // The fin's edge and the bow-tie's vertex are locked.
        let faces: Vec<[u32; 3]> = bow_tie
            .faces()
            .iter()
            .map(|f| f.map(|v| v as u32))
            .collect();
        let locked = connectivity(&bow_tie, &faces).4;
        assert!(locked[w] && locked[e[0]] && locked[e[1]]);
    }

    #[test]
    fn fan_count_detects_bow_ties() {
        // Two triangles sharing only vertex 0.
        let faces = [[0, 1, 2], [0, 3, 4]];
        let s = &mut (Vec::new(), Vec::new());
        assert_eq!(fan_count(0, &faces, &[0, 1], s), 2);
        let faces = [[0, 1, 2], [0, 2, 3]];
        assert_eq!(fan_count(0, &faces, &[0, 1], s), 1);
    }

    #[test]
    fn quadric_optimum_and_placement() {
        // Three orthogonal planes through (1, 2, 3): the optimum is their intersection.
        let p = [1.0, 2.0, 3.0];
        let q = Quadric::plane([1.0, 0.0, 0.0], p, 1.0)
            .add(&Quadric::plane([0.0, 1.0, 0.0], p, 2.0))
            .add(&Quadric::plane([0.0, 0.0, 1.0], p, 0.5));
        let x = q.optimum().unwrap();
        assert!(crate::mesh::vec3::dist(x, p) < 1e-12);
        assert!(q.eval(x).abs() < 1e-12);
        assert!((q.eval([2.0, 2.0, 3.0]) - 1.0).abs() < 1e-12);
        // One plane (z = 0): singular, so placement keeps to the segment and its midpoint.
        let flat = Quadric::plane([0.0, 0.0, 1.0], [0.0; 3], 1.0);
        assert!(flat.optimum().is_none());
        assert_eq!(flat.placement([0.0; 3], [2.0, 0.0, 0.0]), [1.0, 0.0, 0.0]);
        // Segment crossing the plane: the best point is where it crosses.
        let x = flat.placement([0.0, 0.0, -1.0], [0.0, 0.0, 3.0]);
        assert!(x[2].abs() < 1e-12, "{x:?}");
    }

    /// A real mesh from `../shared/data/aorta/` (or the folder in `AORTA_SSM_DATA`, for a
    /// checkout elsewhere), repaired; `None`, with the reason printed, where it is absent.
    fn real_mesh(rel: &str) -> Option<Mesh> {
        let dir = std::env::var_os("AORTA_SSM_DATA")
            .map(std::path::PathBuf::from)
            .unwrap_or_else(|| {
                std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/aorta")
            });
        let path = dir.join(rel);
        let Ok(bytes) = std::fs::read(&path) else {
            println!("skipped: {} not found", path.display());
            return None;
        };
        let limits = crate::mesh::io::ReadLimits::default();
        let m = crate::mesh::io::read(&bytes, crate::mesh::io::Format::Stl, &limits).unwrap();
        Some(
            crate::mesh::repair::repair(&m, &Default::default())
                .unwrap()
                .0,
        )
    }

    #[test]
    fn real_aortas_decimate_cleanly() {
        for (rel, target, max_hausdorff) in [
            ("aorta_lib/V2_aorta.stl", 10_000, 0.4),
            ("med_lib/aorta.stl", 10_000, 1.0),
            ("vmtk/aorta-surface-open-ends.stl", 3_000, 0.4),
        ] {
            let Some(input) = real_mesh(rel) else {
                continue;
            };
            let n_loops = Topology::build(&input).boundary_loops().len();
            let options = DecimateOptions {
                target_faces: target,
                ..Default::default()
            };
            let (out, report, h, _) = check(&input, &options);
            println!("{rel}: {report:?}, Hausdorff {h:.3} mm");
            assert!(
                matches!(
                    report.status,
                    DecimateStatus::Reached | DecimateStatus::ParityOneBelow
                ),
                "{rel}: {report:?}"
            );
            assert!(out.n_faces() == target || out.n_faces() + 1 == target);
            assert_eq!(Topology::build(&out).boundary_loops().len(), n_loops);
            assert!(h < max_hausdorff, "{rel}: Hausdorff {h} mm");
        }
    }

    /// CPU seconds of this thread (Linux), so timings mean something on a loaded machine.
    fn thread_cpu_seconds() -> Option<f64> {
        let stat = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
        let rest = &stat[stat.rfind(')')? + 2..];
        let fields: Vec<&str> = rest.split(' ').collect();
        // utime and stime are fields 14 and 15 of the file, 12 and 13 after the name; clock
        // ticks at the usual 100 per second.
        let ticks: f64 = fields[11].parse::<f64>().ok()? + fields[12].parse::<f64>().ok()?;
        Some(ticks / 100.0)
    }

    /// Speed on the paper's raw size: 70,000 faces to 10,000. Run with release code generation
    /// for this crate only (the dependencies are already optimized in the dev profile):
    /// `cargo test --config 'profile.dev.package.aorta-ssm.opt-level=3'
    /// --config 'profile.dev.package.aorta-ssm.debug-assertions=false'
    /// --config 'profile.dev.package.aorta-ssm.overflow-checks=false'
    /// --config 'profile.dev.package.aorta-ssm.codegen-units=16' --config 'profile.dev.incremental=false'
    /// --lib decimate::tests::timing -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn timing_70k_to_10k() {
        let input = cylinder(250, 141, 12.0, 80.0, 0.05);
        assert_eq!(input.n_faces(), 70_000);
        let runs = 10;
        let (t, cpu) = (std::time::Instant::now(), thread_cpu_seconds());
        let mut result = None;
        for _ in 0..runs {
            result = Some(decimate(&input, &DecimateOptions::default()).unwrap());
        }
        let wall = t.elapsed().as_secs_f64() / runs as f64;
        let cpu = thread_cpu_seconds()
            .zip(cpu)
            .map(|(b, a)| (b - a) / runs as f64);
        let (out, report) = result.unwrap();
        println!(
            "decimate 70000 -> {} faces: {wall:.4} s wall, {cpu:?} s CPU per run, {report:?}",
            out.n_faces()
        );
        let loc = MeshLocator::new(&input);
        let samples = surface_samples(&out);
        let (t, cpu) = (std::time::Instant::now(), thread_cpu_seconds());
        let d: Vec<f64> = samples.iter().map(|&p| loc.closest(p).distance).collect();
        let cpu = thread_cpu_seconds().zip(cpu).map(|(b, a)| b - a);
        println!(
            "{} single-threaded closest-point queries on 70000 faces: {:.4} s wall, {cpu:?} s CPU, max {:.3} mm",
            d.len(),
            t.elapsed().as_secs_f64(),
            d.iter().fold(0.0f64, |a, &b| a.max(b))
        );
    }
}
