//! How much of the scan a fit covers (SPEC 1.4): the share of scan area within 2 mm of the
//! fitted surface, the scan length beyond each fitted end, and the scan-to-fit distances on the
//! covered part and on the whole scan, so a fit that stops short of the scan says so; and the
//! same distances by part of the scan (`split.rs`): the aorta wall the model describes, the
//! branch stubs and lids no branchless model covers, and what lies beyond the model's trim.

use rayon::prelude::*;

use crate::mesh::closest::{DistanceStats, MeshLocator, stats_of};
use crate::mesh::vec3::{add, dot, normalize, scale, sub, triangle_area};
use crate::mesh::{Mesh, Point3};

/// Distance (mm) within which scan area counts as covered.
pub const COVERED_MM: f64 = 2.0;

/// A fit's coverage of the scan.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Coverage {
    /// Share (0..1) of the scan's area within 2 mm of the fitted surface (a triangle counts by
    /// the share of its corners within 2 mm).
    pub area_within_2mm: f64,
    /// Scan length (mm) beyond the fitted proximal end (grid ring v = 0): the farthest a scan
    /// vertex whose closest fitted point is on that end ring lies past the ring's plane, along
    /// the tube's axis there; 0 when the fit reaches the scan's end.
    pub beyond_proximal_mm: f64,
    /// The same beyond the fitted distal end (ring v = 1).
    pub beyond_distal_mm: f64,
    /// Scan-to-fit distances over the covered part: the scan vertices whose closest fitted
    /// point is not on a fitted end ring (the part of the scan between the fit's ends).
    pub scan_to_fit_covered: DistanceStats,
    /// Scan-to-fit distances over every scan vertex (the whole scan, beyond the ends too).
    pub scan_to_fit_whole: DistanceStats,
    /// The same by part of the scan; absent from fits stored before it existed.
    #[serde(default)]
    pub parts: Option<CoverageParts>,
}

/// Which part of the scan a face belongs to: the first preprocessing stage that would remove
/// it (`split.rs`), or the wall.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum ScanPart {
    /// The aorta wall the model describes.
    Wall,
    /// Beyond the model's training trim (`FitOptions::end_trim`): between a trim plane and the
    /// scan's end.
    BeyondTrim,
    /// A branch stub: a protruding tube that hole filling cuts off (its walls; its lid is a lid).
    BranchStub,
    /// A flat cap (of an end or of a branch) that preprocessing opens.
    Lid,
}

/// Coverage of one part of the scan.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PartCoverage {
    /// Share (0..1) of the scan's area in this part.
    pub area_share: f64,
    /// Scan-to-fit distances over the part's vertices (a vertex where the part meets another
    /// counts for the one a preprocessing stage removes, never for the wall).
    pub scan_to_fit: DistanceStats,
}

/// The coverage by part of the scan; the shares add up to 1.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CoverageParts {
    /// The aorta wall the model describes: what a fit should cover.
    pub wall: PartCoverage,
    /// Branch stubs (a branchless model does not reach into them).
    pub branch_stubs: PartCoverage,
    /// Flat caps of the ends and branches.
    pub lids: PartCoverage,
    /// Scan beyond the model's training trim at either end.
    pub beyond_trim: PartCoverage,
}

impl Default for Coverage {
    fn default() -> Self {
        Self {
            area_within_2mm: 0.0,
            beyond_proximal_mm: 0.0,
            beyond_distal_mm: 0.0,
            scan_to_fit_covered: stats_of(Vec::new()),
            scan_to_fit_whole: stats_of(Vec::new()),
            parts: None,
        }
    }
}

/// The coverage of `scan` by `fitted`, the welded or whole-grid mesh of a fit on a grid with
/// `nv` landmarks along the tube (vertex k on ring `k % nv`, as both numberings have it);
/// `face_parts` (one per scan face) gives the coverage by part, `None` none.
pub fn coverage(
    scan: &Mesh,
    fitted: &Mesh,
    nv: usize,
    face_parts: Option<&[ScanPart]>,
) -> Coverage {
    let loc = MeshLocator::new(fitted);
    let fv = fitted.vertices();
    let ring = |k: usize| k % nv;
    // Per scan vertex: distance, and which end ring (0 / 1) its closest point lies on, if one.
    let hits: Vec<(f64, Option<usize>)> = scan
        .vertices()
        .par_iter()
        .map(|&p| {
            let cp = loc.closest(p);
            let face = loc.faces()[cp.face];
            let live = || (0..3).filter(|&a| cp.bary[a] > 1e-9).map(|a| ring(face[a]));
            let end = if live().all(|j| j == 0) {
                Some(0)
            } else if live().all(|j| j == nv - 1) {
                Some(1)
            } else {
                None
            };
            (cp.distance, end)
        })
        .collect();
    let (mut covered_area, mut area) = (0.0, 0.0);
    for f in scan.faces() {
        let a = triangle_area(
            scan.vertices()[f[0]],
            scan.vertices()[f[1]],
            scan.vertices()[f[2]],
        );
        let near = f.iter().filter(|&&v| hits[v].0 <= COVERED_MM).count();
        area += a;
        covered_area += a * near as f64 / 3.0;
    }
    // Each fitted end: its ring's centroid and the axis pointing out of the fit there.
    let ring_centroid = |j: usize| {
        let pts: Vec<Point3> = (0..fv.len())
            .filter(|&k| ring(k) == j)
            .map(|k| fv[k])
            .collect();
        scale(
            pts.iter().fold([0.0; 3], |a, &p| add(a, p)),
            1.0 / pts.len().max(1) as f64,
        )
    };
    let beyond = |end: usize| {
        let (j, inner) = if end == 0 { (0, 1) } else { (nv - 1, nv - 2) };
        let c = ring_centroid(j);
        let axis = normalize(sub(c, ring_centroid(inner)));
        scan.vertices()
            .iter()
            .zip(&hits)
            .filter(|(_, h)| h.1 == Some(end))
            .map(|(p, _)| dot(sub(*p, c), axis))
            .fold(0.0f64, f64::max)
    };
    let covered: Vec<f64> = hits.iter().filter(|h| h.1.is_none()).map(|h| h.0).collect();
    Coverage {
        area_within_2mm: if area > 0.0 { covered_area / area } else { 0.0 },
        beyond_proximal_mm: beyond(0),
        beyond_distal_mm: beyond(1),
        scan_to_fit_covered: stats_of(covered),
        scan_to_fit_whole: stats_of(hits.iter().map(|h| h.0).collect()),
        parts: face_parts.map(|fp| by_part(scan, fp, &hits)),
    }
}

/// Area shares and distances by part; a vertex takes the highest part of its faces (`ScanPart`'s
/// order), so the wall's vertices are those whose every face is wall.
fn by_part(scan: &Mesh, face_parts: &[ScanPart], hits: &[(f64, Option<usize>)]) -> CoverageParts {
    let p = scan.vertices();
    let mut vertex_part = vec![ScanPart::Wall; p.len()];
    let mut area = [0.0; 4];
    for (f, &part) in scan.faces().iter().zip(face_parts) {
        area[part as usize] += triangle_area(p[f[0]], p[f[1]], p[f[2]]);
        for &v in f {
            vertex_part[v] = vertex_part[v].max(part);
        }
    }
    let total: f64 = area.iter().sum();
    let of = |part: ScanPart| PartCoverage {
        area_share: if total > 0.0 {
            area[part as usize] / total
        } else {
            0.0
        },
        scan_to_fit: stats_of(
            hits.iter()
                .zip(&vertex_part)
                .filter(|(_, vp)| **vp == part)
                .map(|(h, _)| h.0)
                .collect(),
        ),
    };
    CoverageParts {
        wall: of(ScanPart::Wall),
        branch_stubs: of(ScanPart::BranchStub),
        lids: of(ScanPart::Lid),
        beyond_trim: of(ScanPart::BeyondTrim),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ssm::model::{weld_seam, welded_grid_faces};

    fn tube(nu: usize, nv: usize, z0: f64, z1: f64) -> Mesh {
        let pts: Vec<Point3> = (0..nu)
            .flat_map(|i| {
                let th = std::f64::consts::TAU * i as f64 / (nu - 1) as f64;
                (0..nv).map(move |j| {
                    let z = z0 + (z1 - z0) * j as f64 / (nv - 1) as f64;
                    [10.0 * th.cos(), 10.0 * th.sin(), z]
                })
            })
            .collect();
        Mesh::new(weld_seam(&pts, [nu, nv]), welded_grid_faces(nu, nv)).unwrap()
    }

    #[test]
    fn a_fit_that_stops_short_reports_the_scan_beyond_its_ends() {
        let scan = tube(41, 61, 0.0, 120.0);
        // The fit covers z 20..100 of the scan's 0..120.
        let fit = tube(33, 41, 20.0, 100.0);
        let c = coverage(&scan, &fit, 41, None);
        assert!((c.beyond_proximal_mm - 20.0).abs() < 1e-6, "{c:?}");
        assert!((c.beyond_distal_mm - 20.0).abs() < 1e-6, "{c:?}");
        // 80 of 120 mm covered, give or take the 2 mm band and the polygon's chord.
        assert!((c.area_within_2mm - 84.0 / 120.0).abs() < 0.03, "{c:?}");
        assert!(c.scan_to_fit_covered.max < 0.2);
        assert!(c.scan_to_fit_whole.max > 19.0);
        assert!(c.scan_to_fit_whole.n_points == scan.n_vertices());
        // A fit over the whole scan covers it.
        let c = coverage(&scan, &tube(33, 41, 0.0, 120.0), 41, None);
        assert!(c.beyond_proximal_mm < 1e-6 && c.beyond_distal_mm < 1e-6);
        assert!(c.area_within_2mm > 0.999);
    }
}
