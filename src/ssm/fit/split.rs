//! The scan split into the parts its coverage is reported on, by preprocessing's own stages run
//! on the scan: flat caps opened (`open_caps`: the lids), holes classified and branch stubs cut
//! (`fill_holes`' protrusion rule and `stump_cut_faces`: the stubs), the model's training trim
//! (`end_trim`: what lies beyond it), and the rest, the aorta wall the model describes.
//!
//! The same stages give the end-to-end term its planes (`ends.rs`), so they run once per fit.
//! Each scan face is labelled by the first stage that would remove it. Nothing is measured in
//! the model's frame: the split needs no pose.

use std::collections::HashSet;

use super::coverage::ScanPart;
use crate::mesh::holes::{self, HoleKind, HoleOptions, HoleReport};
use crate::mesh::trim::{self, TrimOptions, TrimReport};
use crate::mesh::vec3::{dot, sub};
use crate::mesh::{Mesh, Point3, Topology};

/// The scan after the preprocessing stages, with the part of every scan face.
pub(super) struct ScanStages {
    /// The scan with its caps opened and, when it is open at both ends, its holes filled (the
    /// opened scan when filling failed): what preprocessing trims.
    pub base: Mesh,
    /// Whether the scan shows two end loops once its caps are opened (an open tube, or a capped
    /// one whose caps were found) and its holes could be filled between them.
    pub both_ends: bool,
    /// `base` cut by the model's training trim, when one is given and the cut succeeds.
    pub trimmed: Option<(Mesh, TrimReport)>,
    /// Per scan face (the scan's face order): which part it belongs to.
    pub face_parts: Vec<ScanPart>,
}

/// Runs the stages on `scan`; `trim_options` is the model's training trim (`None`: a model of
/// untrimmed shapes, nothing lies beyond it).
pub(super) fn split(scan: &Mesh, trim_options: Option<&TrimOptions>) -> ScanStages {
    let hole_options = HoleOptions::default();
    let (opened, _) = holes::open_caps(scan, &hole_options);
    // `open_caps` keeps the scan's vertices and the order of the faces it keeps: the faces it
    // dropped are the lids.
    let mut face_parts = vec![ScanPart::Wall; scan.n_faces()];
    let mut scan_face = Vec::with_capacity(opened.n_faces());
    let mut next = 0;
    for (fi, f) in scan.faces().iter().enumerate() {
        if opened.faces().get(next) == Some(f) {
            scan_face.push(fi);
            next += 1;
        } else {
            face_parts[fi] = ScanPart::Lid;
        }
    }
    // As preprocessing does: a tube open at both ends has its holes filled before the cut (so
    // a hole is not taken for an end); a capped one is cut as it is.
    let open_ends = Topology::build(&opened).boundary_loops().len() >= 2;
    let filled = if open_ends {
        holes::fill_holes(&opened, &hole_options).ok()
    } else {
        None
    };
    if let Some((_, report)) = &filled {
        for (f, stub) in stub_faces(&opened, report).into_iter().enumerate() {
            if stub {
                face_parts[scan_face[f]] = ScanPart::BranchStub;
            }
        }
    }
    let both_ends = filled.is_some();
    let base = filled.map(|(m, _)| m).unwrap_or(opened);
    // The aspect rule refuses blobs as training inputs; here the model says the scan is a tube.
    let trimmed = trim_options.and_then(|t| {
        let t = TrimOptions {
            min_aspect: 0.0,
            ..t.clone()
        };
        trim::trim(&base, &t).ok().map(|(m, r, _)| (m, r))
    });
    if let Some((cut, report)) = &trimmed {
        let beyond = beyond_trim(scan.vertices(), cut, report);
        for (fi, f) in scan.faces().iter().enumerate() {
            if face_parts[fi] == ScanPart::Wall && f.iter().filter(|&&v| beyond[v]).count() >= 2 {
                face_parts[fi] = ScanPart::BeyondTrim;
            }
        }
    }
    ScanStages {
        base,
        both_ends,
        trimmed,
        face_parts,
    }
}

/// Per face of `opened` (the scan with its caps opened, which `report` filled): whether the
/// removal of a type-2 hole (a branch stub) takes it off, cut as `fill_holes` cuts it.
fn stub_faces(opened: &Mesh, report: &HoleReport) -> Vec<bool> {
    let mut out = vec![false; opened.n_faces()];
    if report.holes.iter().all(|h| h.kind != HoleKind::Stump) {
        return out;
    }
    let topo = Topology::build(opened);
    let mut protected = vec![false; opened.n_vertices()];
    for &v in report.end_loops.iter().flatten() {
        protected[v] = true;
    }
    for h in report.holes.iter().filter(|h| h.kind == HoleKind::Stump) {
        // A cut `fill_holes` refused would have failed the filling: there is none here.
        if let Ok(remove) =
            holes::stump_cut_faces(opened, &topo, &h.loop_vertices, &h.protrusion, &protected)
        {
            out.iter_mut().zip(remove).for_each(|(o, r)| *o |= r);
        }
    }
    out
}

/// Per scan vertex: whether the trim removed it. A cut keeps the scan's own vertices bit for
/// bit (the points it adds lie on its planes), so a vertex is beyond the trim when it lies on
/// the cut-off side of a plane and is not among the trimmed mesh's vertices: a plane acts only
/// near its own end, and a vertex behind a plane's far extension (the other limb of an arch) is
/// still in the trimmed mesh.
fn beyond_trim(points: &[Point3], cut: &Mesh, report: &TrimReport) -> Vec<bool> {
    let key = |p: &Point3| p.map(f64::to_bits);
    let kept: HashSet<[u64; 3]> = cut.vertices().iter().map(key).collect();
    points
        .iter()
        .map(|p| {
            report
                .planes
                .iter()
                .any(|pl| dot(sub(*p, pl.point), pl.normal) < 0.0)
                && !kept.contains(&key(p))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::holes::testmesh::cylinder_with_capped_side_tube;
    use crate::mesh::vec3::{add, dist, scale};
    use crate::ssm::fit::coverage::coverage;
    use crate::ssm::model::{weld_seam, welded_grid_faces};

    #[test]
    fn a_tube_splits_into_wall_stub_lid_and_what_lies_beyond_the_trim() {
        let (scan, fan) = cylinder_with_capped_side_tube();
        let trim = TrimOptions {
            fractions: [0.1, 0.9],
            margin_mm: 0.0,
            ..TrimOptions::default()
        };
        let stages = split(&scan, Some(&trim));
        assert!(stages.both_ends);
        let p = scan.vertices();
        let centre = |f: &[usize; 3]| scale(add(add(p[f[0]], p[f[1]]), p[f[2]]), 1.0 / 3.0);
        let count = |part| stages.face_parts.iter().filter(|&&x| x == part).count();
        // The cap's fan is the lid; the branch's wall beyond the main wall is the stub.
        assert_eq!(count(ScanPart::Lid), fan);
        for (f, part) in scan.faces().iter().zip(&stages.face_parts) {
            let c = centre(f);
            let on_branch = c[0] > 11.0;
            let near_branch = dist(c, [10.0, 0.0, 30.0]) < 12.0;
            if c[0] > 17.9 {
                assert_eq!(*part, ScanPart::Lid, "{c:?}");
            } else if on_branch {
                assert_eq!(*part, ScanPart::BranchStub, "{c:?}");
            } else if c[2] < 5.0 || c[2] > 55.0 {
                assert_eq!(*part, ScanPart::BeyondTrim, "{c:?}");
            } else if c[2] > 7.0 && c[2] < 53.0 && !near_branch {
                assert_eq!(*part, ScanPart::Wall, "{c:?}");
            }
        }
        // The trimmed ends are where the fit's ends belong.
        let ends = super::super::ends::scan_ends(&stages, Some(&trim)).unwrap();
        let z: Vec<f64> = ends.iter().map(|e| e.point[2]).collect();
        assert!(
            (z[0] - 6.0).abs() < 1.0 && (z[1] - 54.0).abs() < 1.0,
            "{z:?}"
        );

        // A fit that is the main tube: the wall is covered, the stub and the lid are not.
        let (nu, nv) = (65, 61);
        let grid: Vec<Point3> = (0..nu)
            .flat_map(|i| {
                let th = std::f64::consts::TAU * i as f64 / (nu - 1) as f64;
                (0..nv).map(move |j| [10.0 * th.cos(), 10.0 * th.sin(), j as f64])
            })
            .collect();
        let fit = Mesh::new(weld_seam(&grid, [nu, nv]), welded_grid_faces(nu, nv)).unwrap();
        let c = coverage(&scan, &fit, nv, Some(&stages.face_parts));
        let parts = c.parts.clone().unwrap();
        let shares = parts.wall.area_share
            + parts.branch_stubs.area_share
            + parts.lids.area_share
            + parts.beyond_trim.area_share;
        assert!((shares - 1.0).abs() < 1e-9, "{parts:?}");
        assert!(parts.wall.scan_to_fit.rms < 0.1, "{parts:?}");
        assert!(parts.beyond_trim.scan_to_fit.rms < 0.1, "{parts:?}");
        assert!(parts.branch_stubs.scan_to_fit.max > 6.0, "{parts:?}");
        assert!(parts.lids.scan_to_fit.max > 7.0, "{parts:?}");
        // The whole-scan figures stay as they were, stubs and lid included.
        assert_eq!(c.scan_to_fit_whole.n_points, scan.n_vertices());
        assert_eq!(
            parts.wall.scan_to_fit.n_points
                + parts.branch_stubs.scan_to_fit.n_points
                + parts.lids.scan_to_fit.n_points
                + parts.beyond_trim.scan_to_fit.n_points,
            scan.n_vertices()
        );
        assert!(c.scan_to_fit_whole.rms > parts.wall.scan_to_fit.rms);
    }
}
