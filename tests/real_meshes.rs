//! The mesh report, repair and smoothing on the real test meshes of `shared/data/aorta/`,
//! checked against the figures of that folder's README (measured there with trimesh).
//!
//! The folder is `../shared/data/aorta` from the crate root (or `AORTA_SSM_DATA`, for a
//! worktree elsewhere); each test skips with a printed reason when it is absent.

use std::f64::consts::PI;
use std::path::PathBuf;
use std::time::Instant;

use aorta_ssm::mesh::io::{self, Format, ReadLimits};
use aorta_ssm::mesh::report::{self, MeshReport};
use aorta_ssm::mesh::{Mesh, repair, smooth};

fn data_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("AORTA_SSM_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/aorta"));
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "skipping: no test meshes at {} (set AORTA_SSM_DATA to the data folder)",
            dir.display()
        );
        None
    }
}

fn load(dir: &std::path::Path, name: &str, format: Format) -> Mesh {
    let bytes = std::fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    io::read(&bytes, format, &ReadLimits::default()).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// Measures, printing the time, and checks the defects every stored mesh is free of.
fn measure_clean(name: &str, mesh: &Mesh) -> MeshReport {
    let t = Instant::now();
    let r = report::measure(mesh);
    eprintln!(
        "{name}: {} vertices, {} faces, loops {:?}, area {:.1} mm^2, measured in {:.1} ms",
        r.vertices,
        r.faces,
        r.boundary_loops
            .iter()
            .map(|l| l.vertices)
            .collect::<Vec<_>>(),
        r.area,
        t.elapsed().as_secs_f64() * 1e3
    );
    assert_eq!(r.components, 1, "{name}");
    assert_eq!(
        (r.non_manifold_edges, r.non_manifold_vertices),
        (0, 0),
        "{name}"
    );
    assert_eq!((r.degenerate_faces, r.duplicate_vertices), (0, 0), "{name}");
    r
}

/// Loop vertex counts, largest first (the README lists loops by size, not length).
fn loop_sizes(r: &MeshReport) -> Vec<usize> {
    let mut sizes: Vec<usize> = r.boundary_loops.iter().map(|l| l.vertices).collect();
    sizes.sort_unstable_by(|a, b| b.cmp(a));
    sizes
}

/// The README gives each loop's approximate diameter (twice the mean distance to its centroid):
/// a loop's length should be close to pi times that.
fn check_loop_length(r: &MeshReport, vertices: usize, diameter: f64) {
    let l = r
        .boundary_loops
        .iter()
        .find(|l| l.vertices == vertices)
        .unwrap_or_else(|| panic!("no loop of {vertices} vertices"));
    let ratio = l.length / (PI * diameter);
    assert!(
        (0.95..1.1).contains(&ratio),
        "loop of {vertices}: length {} vs pi x {diameter}",
        l.length
    );
}

/// Repair keeps a clean mesh's counts and turns it outward (`reversed` when it came inward);
/// smoothing then keeps its radius and volume.
fn check_repair_and_smooth(name: &str, mesh: &Mesh, reversed: bool) -> f64 {
    let t = Instant::now();
    let (fixed, rr) = repair::repair(mesh, &repair::RepairOptions::default()).unwrap();
    let repair_ms = t.elapsed().as_secs_f64() * 1e3;
    assert_eq!(
        (fixed.n_vertices(), fixed.n_faces()),
        (mesh.n_vertices(), mesh.n_faces())
    );
    assert_eq!(
        rr.reversed_components,
        usize::from(reversed),
        "{name}: {rr:?}"
    );
    assert_eq!(rr.flipped_faces, if reversed { mesh.n_faces() } else { 0 });
    assert_eq!(rr.winding_conflicts, 0);
    assert!(rr.capped_volume > 0.0);
    let t = Instant::now();
    let (_, sr) = smooth::smooth(&fixed, &smooth::SmoothOptions::default()).unwrap();
    eprintln!(
        "{name}: repair {repair_ms:.1} ms, capped volume {:.0} mm^3; smooth {:.1} ms, mean \
         displacement {:.3} mm, radius change {:+.3} %, volume change {:+.1e} %, volume offset \
         {:+.3} mm",
        rr.capped_volume,
        t.elapsed().as_secs_f64() * 1e3,
        sr.mean_displacement,
        100.0 * sr.radius_change,
        100.0 * sr.volume.as_ref().expect("closed loops").relative_change,
        sr.volume_offset,
    );
    assert!(sr.radius_change.abs() < 0.01, "{name}: {sr:?}");
    // Taubin alone inflates the coarse SynthAorta tubes by about 2 % in volume; the default
    // volume restoration takes that back to rounding level.
    assert!(sr.volume.expect("closed loops").relative_change.abs() < 1e-9);
    rr.capped_volume
}

#[test]
fn v2_aorta_matches_its_readme() {
    let Some(dir) = data_dir() else { return };
    let name = "aorta_lib/V2_aorta.stl";
    let m = load(&dir, name, Format::Stl);
    let r = measure_clean(name, &m);
    assert_eq!((r.vertices, r.faces), (20000, 39789));
    assert_eq!(loop_sizes(&r), vec![74, 53, 39, 33, 18]);
    for (n, d) in [(74, 25.7), (53, 23.3), (39, 14.9), (33, 13.5), (18, 7.3)] {
        check_loop_length(&r, n, d);
    }
    let (min, max) = ([-43.5, -62.6, -82.2], [32.4, 58.2, 63.7]);
    for k in 0..3 {
        assert!((r.bbox.min[k] - min[k]).abs() < 0.06 && (r.bbox.max[k] - max[k]).abs() < 0.06);
    }
    // README: outward normals (signed volume > 0).
    check_repair_and_smooth(name, &m, false);
}

#[test]
fn med_lib_aorta_matches_its_readme() {
    let Some(dir) = data_dir() else { return };
    let name = "med_lib/aorta.stl";
    let m = load(&dir, name, Format::Stl);
    let r = measure_clean(name, &m);
    assert_eq!((r.vertices, r.faces), (16273, 32466));
    assert_eq!(loop_sizes(&r), vec![78]);
    check_loop_length(&r, 78, 19.6);
    assert_eq!(r.bbox.min, [0.0, 0.0, 0.0]);
    assert_eq!(r.bbox.max, [70.0, 107.0, 445.0]);
    // README: the normals point inward.
    check_repair_and_smooth(name, &m, true);
}

#[test]
fn vmtk_open_ends_match_its_readme() {
    let Some(dir) = data_dir() else { return };
    let name = "vmtk/aorta-surface-open-ends.stl";
    let m = load(&dir, name, Format::Stl);
    let r = measure_clean(name, &m);
    assert_eq!((r.vertices, r.faces), (6068, 11887));
    assert_eq!(loop_sizes(&r), vec![113, 72, 66]);
    for (n, d) in [(113, 15.4), (72, 8.8), (66, 8.8)] {
        check_loop_length(&r, n, d);
    }
    // README: the normals appear inward.
    check_repair_and_smooth(name, &m, true);
}

#[test]
fn every_synthaorta_case_matches_its_readme() {
    let Some(dir) = data_dir() else { return };
    for i in 1..=20 {
        let name = format!("synthaorta/synthaorta_case{i:03}.obj");
        let m = load(&dir, &name, Format::Obj);
        let r = measure_clean(&name, &m);
        assert_eq!((r.vertices, r.faces), (3330, 6656), "{name}");
        assert!(r.boundary_loops.is_empty(), "{name}: watertight");
        // README: consistent outward winding, volume about 108-182 mL.
        let volume = check_repair_and_smooth(&name, &m, false);
        assert!((105e3..185e3).contains(&volume), "{name}: {volume} mm^3");
    }
}
