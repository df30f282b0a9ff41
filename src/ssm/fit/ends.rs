//! The end-to-end term: when the scan holds both of the model's ends (an open tube's two end
//! loops, or a capped tube's two caps, as `mesh::centerline::find_ends` finds them), every
//! landmark of the model's two end rings is paired with the nearest point of the matching scan
//! end, measured along the tube's axis there. Without it the pairs never see the scan beyond the
//! model's end rings (those pairs are rejected, rightly, while the model is shorter), and a fit
//! slid along the tube stays half covered.
//!
//! The pull is one-sided: a landmark is paired only while the scan's end lies beyond it
//! (outward along the axis). A scan that stops short of the model (a cut end, a partial scan)
//! has its end inside the fitted ring and does not squeeze the model onto the cut: its
//! uncovered part is reported by `coverage.rs` instead.

use super::pairs::{Pair, Surface};
use crate::mesh::align::Similarity;
use crate::mesh::centerline::find_ends;
use crate::mesh::vec3::{add, dist, dot, normalize, scale, sub};
use crate::mesh::{Mesh, Point3, Topology};

/// Share of the data term the end pairs carry together.
pub(super) const END_WEIGHT: f64 = 0.15;

/// One end of the scan: its vertices (scan frame), centroid and mean radius (mm).
pub(super) struct ScanEnd {
    pub points: Vec<Point3>,
    pub centroid: Point3,
    pub radius: f64,
}

/// The scan's two ends, when it has two.
pub(super) fn scan_ends(mesh: &Mesh, topo: &Topology) -> Option<[ScanEnd; 2]> {
    let ends = find_ends(mesh, topo, None).ok()?;
    let make = |set: &[usize]| -> Option<ScanEnd> {
        if set.len() < 3 {
            return None;
        }
        let points: Vec<Point3> = set.iter().map(|&v| mesh.vertices()[v]).collect();
        let centroid = mean(&points);
        let radius = points.iter().map(|p| dist(*p, centroid)).sum::<f64>() / points.len() as f64;
        (radius > 0.0).then_some(ScanEnd {
            points,
            centroid,
            radius,
        })
    };
    Some([make(&ends.bottom)?, make(&ends.top)?])
}

fn mean(points: &[Point3]) -> Point3 {
    scale(
        points.iter().fold([0.0; 3], |a, &p| add(a, p)),
        1.0 / points.len().max(1) as f64,
    )
}

/// The end pairs for the current surface and pose (`t`: scan -> model), each pair's weight
/// the share of `END_WEIGHT`; empty when the scan's ends are not the model's: a scan end's
/// radius (model frame) outside 0.5..2 times its ring's, or the scan's ends much closer
/// together than the model's (a partial scan whose cut or hole was taken for an end).
pub(super) fn end_pairs(
    ends: &[ScanEnd; 2],
    surface: &Surface,
    t: &Similarity,
    nu: usize,
) -> Vec<Pair> {
    let nv = surface.nv;
    let ring = |j: usize| -> Vec<usize> { (0..nu).map(|i| i * nv + j).collect() };
    let rings = [ring(0), ring(nv - 1)];
    let inner = [ring(1), ring(nv - 2)];
    let centre = |r: &[usize]| mean(&r.iter().map(|&k| surface.points[k]).collect::<Vec<_>>());
    let ring_c = [centre(&rings[0]), centre(&rings[1])];
    let ring_r: Vec<f64> = (0..2)
        .map(|e| {
            rings[e]
                .iter()
                .map(|&k| dist(surface.points[k], ring_c[e]))
                .sum::<f64>()
                / nu as f64
        })
        .collect();
    let scan_c = [t.apply(ends[0].centroid), t.apply(ends[1].centroid)];
    // Which scan end is the proximal one: the assignment with the nearer centroids.
    let straight = dist(scan_c[0], ring_c[0]) + dist(scan_c[1], ring_c[1]);
    let crossed = dist(scan_c[1], ring_c[0]) + dist(scan_c[0], ring_c[1]);
    let order = if straight <= crossed { [0, 1] } else { [1, 0] };
    let model_span = dist(ring_c[0], ring_c[1]);
    if dist(scan_c[0], scan_c[1]) < 0.5 * model_span {
        return Vec::new();
    }
    for e in 0..2 {
        let r = ends[order[e]].radius * t.scale;
        if !(r > 0.5 * ring_r[e] && r < 2.0 * ring_r[e]) {
            return Vec::new();
        }
    }
    let inv = t.inverse();
    let mut out = Vec::with_capacity(2 * nu);
    for e in 0..2 {
        let axis = normalize(sub(ring_c[e], centre(&inner[e])));
        let end = &ends[order[e]];
        for &k in &rings[e] {
            let x = inv.apply(surface.points[k]);
            let q = end
                .points
                .iter()
                .copied()
                .min_by(|a, b| dist(*a, x).total_cmp(&dist(*b, x)))
                .expect("an end has points");
            if dot(sub(t.apply(q), surface.points[k]), axis) <= 0.0 {
                continue;
            }
            out.push(Pair {
                scan: q,
                verts: [k; 3],
                bary: [1.0, 0.0, 0.0],
                normal: axis,
                weight: 0.0,
            });
        }
    }
    let w = END_WEIGHT / out.len().max(1) as f64;
    out.iter_mut().for_each(|p| p.weight = w);
    out
}
