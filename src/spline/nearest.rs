//! The few sample points nearest to a query point, from a uniform grid of cubic cells over the
//! samples: for a point near the surface, a scan of the 27 cells around it (a fraction of a
//! k-d tree query's cost, with no allocation), answered only where the answer is certain.

use crate::mesh::Point3;
use crate::mesh::vec3::{dot, norm, sub};

/// The most nearest samples [`SampleCells::nearest`] finds (the projector's default is 2).
pub const MAX_NEAREST: usize = 7;

/// Two squared distances closer than this relative gap count as a tie: the answer is left to
/// the caller's exact search, whose rounding and tie order may differ from this scan's.
const TIE: f64 = 1e-12;

/// Sample points bucketed by cell, each cell's points stored together.
pub struct SampleCells {
    origin: Point3,
    /// Cell edge (mm).
    h: f64,
    inv_h: f64,
    dims: [usize; 3],
    /// The points of cell `(cx, cy, cz)` at `start[c]..start[c + 1]`, `c = (cz dims_y + cy)
    /// dims_x + cx` (x fastest, so a row of cells is one slice).
    start: Vec<u32>,
    points: Vec<Point3>,
    /// Index of each stored point in the slice it was built from.
    items: Vec<u32>,
    /// Which cells these are (unique in the process): a [`Kept`] answers only for the cells
    /// that made it, whatever foot a caller hands back.
    id: u64,
}

/// The next [`SampleCells`] id.
static NEXT_ID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

impl SampleCells {
    /// Buckets `points` into cubic cells of edge about `h` (mm; enlarged so that there are at
    /// most 8 cells per point). `None` for no points or a non-finite coordinate or `h`.
    pub fn new(points: &[Point3], h: f64) -> Option<Self> {
        if points.is_empty() || points.len() > u32::MAX as usize / 2 || !(h.is_finite() && h > 0.0)
        {
            return None;
        }
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in points {
            for a in 0..3 {
                if !p[a].is_finite() {
                    return None;
                }
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let extent = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
        let cells_for = |h: f64| -> f64 { extent.iter().map(|e| (e / h).floor() + 1.0).product() };
        let mut h = h;
        while cells_for(h) > 8.0 * points.len() as f64 {
            h *= 1.25;
        }
        let inv_h = 1.0 / h;
        let dims = extent.map(|e| (e * inv_h) as usize + 1);
        let cell_of = |p: &Point3| -> usize {
            let c: [usize; 3] =
                std::array::from_fn(|a| cell_index((p[a] - lo[a]) * inv_h, dims[a]));
            (c[2] * dims[1] + c[1]) * dims[0] + c[0]
        };
        let n_cells = dims[0] * dims[1] * dims[2];
        let mut start = vec![0u32; n_cells + 1];
        for p in points {
            start[cell_of(p) + 1] += 1;
        }
        for c in 0..n_cells {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut stored = vec![[0.0; 3]; points.len()];
        let mut items = vec![0u32; points.len()];
        for (i, p) in points.iter().enumerate() {
            let c = cell_of(p);
            let at = fill[c] as usize;
            fill[c] += 1;
            stored[at] = *p;
            items[at] = i as u32;
        }
        Some(Self {
            origin: lo,
            h,
            inv_h,
            dims,
            start,
            points: stored,
            items,
            id: NEXT_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
        })
    }

    /// The `k` (1..=[`MAX_NEAREST`]) points nearest to `p`, nearest first, as indices into the
    /// slice the cells were built from: the same set as an exact search (a k-d tree's), and with
    /// `ordered` the same order. `None` where that is not certain: the `k`-th and the next
    /// (with `ordered`, any two of the first `k + 1`) within [`TIE`] of each other, or `p` too
    /// far from the samples for the 27 cells scanned (the `k`-th farther than the nearest face
    /// of their block).
    pub fn nearest(&self, p: Point3, k: usize, ordered: bool) -> Option<[u32; MAX_NEAREST]> {
        if k == 0 || k > MAX_NEAREST || !p.iter().all(|x| x.is_finite()) {
            return None;
        }
        // The cell of p, clamped into the grid (a point outside sees the nearest cells).
        let c: [usize; 3] =
            std::array::from_fn(|a| cell_index((p[a] - self.origin[a]) * self.inv_h, self.dims[a]));
        let lo: [usize; 3] = std::array::from_fn(|a| c[a].saturating_sub(1));
        let hi: [usize; 3] = std::array::from_fn(|a| (c[a] + 1).min(self.dims[a] - 1));
        self.scan(p, k, ordered, lo, hi)
    }

    /// [`SampleCells::nearest`] for a point whose `k`-th nearest sample is known to lie within
    /// `bound` (mm; e.g. the distance of the `k`-th nearest of a few samples around it): only
    /// the cells meeting the ball of that radius are scanned, so for a point near the surface
    /// a few cells instead of 27, and a point farther off still gets an answer. The same set
    /// (with `ordered`, order) as an exact search, or `None` on a tie.
    pub fn nearest_within(
        &self,
        p: Point3,
        k: usize,
        ordered: bool,
        bound: f64,
    ) -> Option<[u32; MAX_NEAREST]> {
        if k == 0 || k > MAX_NEAREST || !p.iter().all(|x| x.is_finite()) || !(bound >= 0.0) {
            return None;
        }
        let (lo, hi) = self.ball(p, bound);
        self.scan(p, k, ordered, lo, hi)
    }

    /// [`SampleCells::nearest_within`] for an unordered answer, with what it scanned kept for
    /// the next query near `p` ([`SampleCells::nearest_kept`]): the [`KEPT`] nearest samples
    /// seen and a lower bound of the distance from `p` to every other sample (`None` for more
    /// than [`KEPT`] starts: nothing is kept). The answer is the one `nearest_within` gives
    /// (the same cells, the same `k + 1` nearest of them, the same tests).
    pub fn nearest_within_keeping(
        &self,
        p: Point3,
        k: usize,
        bound: f64,
    ) -> Option<([u32; MAX_NEAREST], Option<Kept>)> {
        if k > KEPT {
            return self.nearest_within(p, k, false, bound).map(|a| (a, None));
        }
        if k == 0 || !p.iter().all(|x| x.is_finite()) || !(bound >= 0.0) {
            return None;
        }
        let (lo, hi) = self.ball(p, bound);
        let best = self.scan_block(p, KEPT, [lo, hi]);
        let outside = self.outside(p, lo, hi);
        let answer = certified(&best, outside, k, false).map(|b| self.answer(b, k))?;
        let mut kept = Kept {
            cells: self.id,
            at: p,
            positions: [u32::MAX; KEPT],
            count: 0,
            clear: outside.min(best[KEPT].0.sqrt()),
        };
        for (slot, &(d2, at)) in kept.positions.iter_mut().zip(&best[..KEPT]) {
            if d2.is_finite() {
                *slot = at;
                kept.count += 1;
            }
        }
        Some((answer, Some(kept)))
    }

    /// The `k` samples nearest to `p` (unordered, as [`SampleCells::nearest_within`] with
    /// `ordered` off gives them) from a [`Kept`] scan near `p` alone, without the cells: every
    /// sample not kept lies at least `clear - |p - at|` from `p` (the triangle inequality), so
    /// where the `k`-th nearest kept sample is nearer than that and apart from the next kept
    /// one by [`TIE`], they are the `k` nearest of all. `None` otherwise (moved too far, or a
    /// tie), for the full search.
    pub fn nearest_kept(&self, kept: &Kept, p: Point3, k: usize) -> Option<[u32; MAX_NEAREST]> {
        let count = kept.count as usize;
        if kept.cells != self.id || k == 0 || k > count || !p.iter().all(|x| x.is_finite()) {
            return None;
        }
        let moved = norm(sub(p, kept.at));
        // Less a margin for the rounding of `moved` and of the kept distances.
        let clear = kept.clear - moved * (1.0 + 1e-12) - 1e-9 * (1.0 + self.h);
        let mut best = [(f64::INFINITY, u32::MAX); MAX_NEAREST + 1];
        // The projector's two starts with `k` a constant, as in `scan`.
        if k == 2 {
            for &at in &kept.positions[..count] {
                insert(&mut best, 2, self.distance2(p, at), at);
            }
        } else {
            for &at in &kept.positions[..count] {
                insert(&mut best, k, self.distance2(p, at), at);
            }
        }
        let b = certified(&best, clear, k, false)?;
        Some(self.answer(b, k))
    }

    /// The cells meeting the ball of radius `bound` around `p`, a hair wider, so that a
    /// sample within `bound` is certainly inside the block and strictly nearer than its faces
    /// (the rounding of the bound and of the assignment).
    fn ball(&self, p: Point3, bound: f64) -> ([usize; 3], [usize; 3]) {
        let r = bound * (1.0 + 1e-9) + 1e-9 * (1.0 + self.h);
        let cell = |x: f64, a: usize| -> usize {
            cell_index((x - self.origin[a]) * self.inv_h, self.dims[a])
        };
        (
            std::array::from_fn(|a| cell(p[a] - r, a)),
            std::array::from_fn(|a| cell(p[a] + r, a)),
        )
    }

    /// Squared distance from `p` to the stored point at `at`.
    #[inline(always)]
    fn distance2(&self, p: Point3, at: u32) -> f64 {
        let d = sub(self.points[at as usize], p);
        dot(d, d)
    }

    /// The items of the `k` nearest in `best`.
    fn answer(&self, best: &[(f64, u32); MAX_NEAREST + 1], k: usize) -> [u32; MAX_NEAREST] {
        let mut out = [u32::MAX; MAX_NEAREST];
        for s in 0..k {
            out[s] = self.items[best[s].1 as usize];
        }
        out
    }

    /// The `k` nearest of the points in the cells `lo..=hi`, if they are certainly the `k`
    /// nearest of all (nearer than the block's faces) and separated from the next by [`TIE`]
    /// (with `ordered`, every consecutive pair of the first `k + 1`).
    fn scan(
        &self,
        p: Point3,
        k: usize,
        ordered: bool,
        lo: [usize; 3],
        hi: [usize; 3],
    ) -> Option<[u32; MAX_NEAREST]> {
        // The projector's default of two starts through a copy with `k` a constant, whose
        // insertion the compiler unrolls.
        let best = if k == 2 {
            self.scan_block(p, 2, [lo, hi])
        } else {
            self.scan_block(p, k, [lo, hi])
        };
        certified(&best, self.outside(p, lo, hi), k, ordered).map(|b| self.answer(b, k))
    }

    /// The squared distances and positions of the `keep + 1` points of the cells
    /// `block[0]..=block[1]` nearest to `p`, ascending (the rest of the slots infinite),
    /// inlined into each caller.
    #[inline(always)]
    fn scan_block(
        &self,
        p: Point3,
        keep: usize,
        [lo, hi]: [[usize; 3]; 2],
    ) -> [(f64, u32); MAX_NEAREST + 1] {
        let mut best = [(f64::INFINITY, u32::MAX); MAX_NEAREST + 1];
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                let row = (z * self.dims[1] + y) * self.dims[0];
                let (a, b) = (
                    self.start[row + lo[0]] as usize,
                    self.start[row + hi[0] + 1] as usize,
                );
                // Positions in `points`; the items only of the winners, at the end.
                for (at, q) in (a..b).zip(&self.points[a..b]) {
                    let d = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
                    let d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                    insert(&mut best, keep, d2, at as u32);
                }
            }
        }
        best
    }
}

/// Inserts `(d2, at)` into the ascending `best[..=keep]` if it is nearer than the last, an
/// equal distance after those already there.
#[inline(always)]
fn insert(best: &mut [(f64, u32); MAX_NEAREST + 1], keep: usize, d2: f64, at: u32) {
    if d2 < best[keep].0 {
        let mut s = keep;
        while s > 0 && best[s - 1].0 > d2 {
            best[s] = best[s - 1];
            s -= 1;
        }
        best[s] = (d2, at);
    }
}

/// `best` (ascending squared distances) if its first `k` are certainly the `k` nearest of all
/// points: the `k`-th nearer than `clear` (every point not in `best` is at least that far)
/// and apart from the next by [`TIE`] (with `ordered`, every consecutive pair of the first
/// `k + 1`).
fn certified(
    best: &[(f64, u32); MAX_NEAREST + 1],
    clear: f64,
    k: usize,
    ordered: bool,
) -> Option<&[(f64, u32); MAX_NEAREST + 1]> {
    let dk = best[k - 1].0 * (1.0 + TIE);
    if !(clear > 0.0 && dk < clear * clear) {
        return None;
    }
    let separated = if ordered {
        (1..=k).all(|s| best[s - 1].0 * (1.0 + TIE) < best[s].0)
    } else {
        dk < best[k].0
    };
    separated.then_some(best)
}

/// How many samples a [`Kept`] scan keeps: the projector's two starts and two more. More
/// would let a point move farther before the kept samples stop answering, but each kept one
/// costs every scanned sample a longer insertion and every later answer a distance.
pub const KEPT: usize = 4;

/// What [`SampleCells::nearest_within_keeping`] scanned around a point `at`: the positions of
/// the [`KEPT`] samples nearest to it (`count` of them where the cells held fewer) and
/// `clear`, a lower bound of the distance from `at` to every other sample (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kept {
    /// The id of the cells scanned.
    cells: u64,
    at: Point3,
    positions: [u32; KEPT],
    count: u8,
    clear: f64,
}

/// The cell `floor(t)` clamped to `0..dims` (`t` in cell edges from the origin; NaN gives 0),
/// by a truncating cast and an integer clamp: the same index for every `t`, and several times
/// cheaper than a float `floor` (not in x86_64's baseline instruction set) and a cast to
/// `usize` (which saturates in two steps).
#[inline(always)]
fn cell_index(t: f64, dims: usize) -> usize {
    (t as i64).clamp(0, dims as i64 - 1) as usize
}

impl SampleCells {
    /// The cell edge (mm).
    pub fn edge(&self) -> f64 {
        self.h
    }

    /// Every point outside the cells `lo..=hi` is at least this far from `p` (the nearest face
    /// of the block with cells beyond it), less a margin for the rounding of the cell
    /// assignment.
    fn outside(&self, p: Point3, lo: [usize; 3], hi: [usize; 3]) -> f64 {
        let mut outside = f64::INFINITY;
        for a in 0..3 {
            if lo[a] > 0 {
                outside = outside.min(p[a] - (self.origin[a] + lo[a] as f64 * self.h));
            }
            if hi[a] + 1 < self.dims[a] {
                outside = outside.min(self.origin[a] + (hi[a] + 1) as f64 * self.h - p[a]);
            }
        }
        outside - 1e-9 * (1.0 + self.h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The `k` nearest by brute force, nearest first (ties by index).
    fn brute(points: &[Point3], p: Point3, k: usize) -> Vec<(f64, u32)> {
        let mut d: Vec<(f64, u32)> = points
            .iter()
            .enumerate()
            .map(|(i, q)| {
                let d = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
                (d[0] * d[0] + d[1] * d[1] + d[2] * d[2], i as u32)
            })
            .collect();
        d.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        d.truncate(k + 1);
        d
    }

    /// Samples of a wavy sheet, 60 x 40, 0.7 and 0.9 mm apart.
    fn wavy_sheet() -> Vec<Point3> {
        let mut pts = Vec::new();
        for i in 0..60 {
            for j in 0..40 {
                let (x, y) = (0.7 * i as f64, 0.9 * j as f64);
                pts.push([x, y, 2.0 * (0.2 * x).sin() * (0.15 * y).cos()]);
            }
        }
        pts
    }

    /// Uniform numbers in [0, 1) from a seeded linear congruential generator.
    fn uniform(mut seed: u64) -> impl FnMut() -> f64 {
        move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// A random point within half a millimetre of a random sample across the sheet and
    /// within `off` of it in height.
    fn near_a_sample(pts: &[Point3], rnd: &mut impl FnMut() -> f64, off: f64) -> Point3 {
        let q = pts[(rnd() * pts.len() as f64) as usize];
        [
            q[0] + rnd() - 0.5,
            q[1] + rnd() - 0.5,
            q[2] + off * (2.0 * rnd() - 1.0),
        ]
    }

    #[test]
    fn answers_are_the_exact_nearest_or_none() {
        // A wavy sheet of samples and query points near it, on it and far off it.
        let pts = wavy_sheet();
        let cells = SampleCells::new(&pts, 1.6).unwrap();
        let (mut answered, mut far_answered) = (0, 0);
        let mut rnd = uniform(12345u64);
        for t in 0..3000 {
            let off = [0.0, 0.3, 1.0, 3.0, 20.0][t % 5];
            let q = pts[(rnd() * pts.len() as f64) as usize];
            // 20 mm above or below; the others anywhere within their offset.
            let dz = if off == 20.0 {
                if rnd() < 0.5 { -off } else { off }
            } else {
                off * (2.0 * rnd() - 1.0)
            };
            let p = [q[0] + rnd() - 0.5, q[1] + rnd() - 0.5, q[2] + dz];
            for k in [1, 2, 3] {
                let exact = brute(&pts, p, k);
                for ordered in [false, true] {
                    if let Some(near) = cells.nearest(p, k, ordered) {
                        answered += 1;
                        if off == 20.0 {
                            far_answered += 1;
                        }
                        let mut got: Vec<u32> = near[..k].to_vec();
                        let mut want: Vec<u32> = exact[..k].iter().map(|e| e.1).collect();
                        if ordered {
                            assert_eq!(got, want, "{p:?} k {k}");
                        } else {
                            got.sort();
                            want.sort();
                            assert_eq!(got, want, "{p:?} k {k}");
                        }
                    }
                }
            }
        }
        // Near the sheet nearly everything is answered (4 of 5 points, 3 k, 2 orders: 14,400
        // questions); 20 mm off it nothing (beyond the two rings).
        assert!(answered > 13_000, "{answered}");
        assert_eq!(far_answered, 0);
    }

    #[test]
    fn answers_within_a_bound_are_the_exact_nearest_or_none() {
        // The wavy sheet again; the bound is the true k-th distance times a factor from 0.3
        // (a wrong bound: the answer must still be exact or absent) to 3.
        let pts = wavy_sheet();
        let cells = SampleCells::new(&pts, 1.6).unwrap();
        let mut rnd = uniform(777u64);
        let (mut asked, mut answered) = (0, 0);
        for t in 0..3000 {
            let p = near_a_sample(&pts, &mut rnd, [0.0, 0.3, 1.0, 3.0][t % 4]);
            for k in [1, 2, 3] {
                let exact = brute(&pts, p, k);
                let true_bound = exact[k - 1].0.sqrt();
                for factor in [0.3, 1.0, 1.2, 3.0] {
                    for ordered in [false, true] {
                        let valid = factor >= 1.0;
                        asked += valid as usize;
                        if let Some(near) = cells.nearest_within(p, k, ordered, factor * true_bound)
                        {
                            answered += valid as usize;
                            let mut got: Vec<u32> = near[..k].to_vec();
                            let mut want: Vec<u32> = exact[..k].iter().map(|e| e.1).collect();
                            if !ordered {
                                got.sort();
                                want.sort();
                            }
                            assert_eq!(got, want, "{p:?} k {k} factor {factor}");
                        }
                    }
                }
            }
        }
        // With a true bound only ties (none on this sheet but by chance) go unanswered.
        assert!(
            answered as f64 > 0.99 * asked as f64,
            "{answered} of {asked}"
        );
        assert_eq!(cells.nearest_within([0.0; 3], 1, false, f64::NAN), None);
    }

    #[test]
    fn answers_from_kept_samples_are_the_exact_nearest_or_none() {
        // Points near the wavy sheet scanned once, then moved by 0.001 to 3 mm in random
        // directions: each answer from the kept samples alone is the exact set, and small
        // moves are mostly answered.
        let pts = wavy_sheet();
        let cells = SampleCells::new(&pts, 1.6).unwrap();
        let mut rnd = uniform(4242u64);
        let mut answered = [0usize; 5];
        let mut asked = [0usize; 5];
        for t in 0..2000 {
            let p = near_a_sample(&pts, &mut rnd, [0.0, 0.3, 1.0][t % 3]);
            for k in [1, 2, 3] {
                let exact = brute(&pts, p, k);
                let bound = 1.2 * exact[k - 1].0.sqrt();
                let Some((near, kept)) = cells.nearest_within_keeping(p, k, bound) else {
                    continue;
                };
                let kept = kept.expect("up to KEPT starts, the scan keeps its samples");
                let mut got: Vec<u32> = near[..k].to_vec();
                let mut want: Vec<u32> = exact[..k].iter().map(|e| e.1).collect();
                got.sort();
                want.sort();
                assert_eq!(got, want, "{p:?} k {k}");
                assert_eq!(Some(near), cells.nearest_within(p, k, false, bound));
                for (i, size) in [1e-3, 0.03, 0.1, 0.5, 3.0].into_iter().enumerate() {
                    let dir = [2.0 * rnd() - 1.0, 2.0 * rnd() - 1.0, 2.0 * rnd() - 1.0];
                    let l = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
                    let moved = std::array::from_fn(|a| p[a] + size * dir[a] / l);
                    asked[i] += 1;
                    if let Some(near) = cells.nearest_kept(&kept, moved, k) {
                        answered[i] += 1;
                        let mut got: Vec<u32> = near[..k].to_vec();
                        let mut want: Vec<u32> =
                            brute(&pts, moved, k)[..k].iter().map(|e| e.1).collect();
                        got.sort();
                        want.sort();
                        assert_eq!(got, want, "{moved:?} k {k} from {p:?}");
                    }
                }
            }
        }
        // A micron's move keeps nearly every answer, 3 mm (several sample steps) almost none.
        assert!(
            answered[0] as f64 > 0.95 * asked[0] as f64,
            "{answered:?} of {asked:?}"
        );
        assert!(
            answered[2] as f64 > 0.3 * asked[2] as f64,
            "{answered:?} of {asked:?}"
        );
        assert!(answered[4] < asked[4] / 10, "{answered:?} of {asked:?}");
        // Samples kept by other cells (a foot handed to another surface's projector) are
        // never taken, even from the same points.
        let (_, kept) = cells.nearest_within_keeping(pts[0], 1, 1.0).unwrap();
        let kept = kept.unwrap();
        let twin = SampleCells::new(&pts, 1.6).unwrap();
        assert!(cells.nearest_kept(&kept, pts[0], 1).is_some());
        assert_eq!(twin.nearest_kept(&kept, pts[0], 1), None);
        assert_eq!(
            cells.nearest_kept(&Kept { count: 0, ..kept }, pts[0], 1),
            None
        );
        // More starts than a scan keeps: `nearest_within`'s answer, nothing kept.
        for k in KEPT + 1..=MAX_NEAREST {
            let p = [10.3, 12.1, 0.4];
            let bound = 1.2 * brute(&pts, p, k)[k - 1].0.sqrt();
            let near = cells.nearest_within(p, k, false, bound);
            assert!(near.is_some());
            assert_eq!(
                cells.nearest_within_keeping(p, k, bound),
                near.map(|a| (a, None))
            );
        }
    }

    #[test]
    fn ties_and_distant_points_are_left_to_the_exact_search() {
        // Two coincident samples (a closed tube's seam) tie for second place.
        let pts = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [5.0, 5.0, 5.0],
        ];
        let cells = SampleCells::new(&pts, 1.0).unwrap();
        let p = [0.1, 0.0, 0.0];
        assert_eq!(cells.nearest(p, 2, false), None);
        assert_eq!(cells.nearest(p, 2, true), None);
        // The first and the tied pair: a certain set, but not a certain order.
        let s = cells.nearest(p, 3, false).unwrap();
        let mut set = s[..3].to_vec();
        set.sort();
        assert_eq!(set, vec![0, 1, 2]);
        assert_eq!(cells.nearest(p, 3, true), None);
        assert_eq!(cells.nearest(p, 1, true).unwrap()[0], 0);
        // Just outside the samples' box (no cells beyond): still answered; far outside, not.
        assert_eq!(cells.nearest([5.5, 5.5, 5.5], 1, false).unwrap()[0], 3);
        assert_eq!(cells.nearest([40.0, 30.0, 2.0], 1, false), None);
        assert!(SampleCells::new(&[], 1.0).is_none());
        assert!(SampleCells::new(&[[f64::NAN, 0.0, 0.0]], 1.0).is_none());
    }
}
