//! Known-answer tests of the whole hole-filling stage: side holes and stumps on a cylinder, a
//! hole on a sphere, and the error cases.

use super::*;
use crate::mesh::holes::testmesh;
use crate::mesh::vec3::{dot, norm, triangle_normal};

/// Every interior edge's two faces agree in orientation (normals less than 90 degrees apart
/// and each edge used once in each direction): no flipped faces, no folds.
fn check_oriented(m: &Mesh, max_angle_deg: f64) {
    let t = Topology::build(m);
    assert!(t.non_manifold_edges().is_empty());
    assert!(t.non_manifold_vertices().is_empty());
    let v = m.vertices();
    let normal = |f: Face| triangle_normal(v[f[0]], v[f[1]], v[f[2]]);
    let cos_max = max_angle_deg.to_radians().cos();
    for e in t.edges() {
        if e.faces.len() != 2 {
            continue;
        }
        let (f, g) = (m.faces()[e.faces[0]], m.faces()[e.faces[1]]);
        let (nf, ng) = (normal(f), normal(g));
        let c = dot(nf, ng) / (norm(nf) * norm(ng));
        assert!(c > cos_max, "edge {:?}: normals {c} apart", e.v);
        let dir = |f: Face| (0..3).any(|k| f[k] == e.v[0] && f[(k + 1) % 3] == e.v[1]);
        assert_ne!(dir(f), dir(g), "edge {:?} used twice in one direction", e.v);
    }
}

/// Interior edges whose two faces' normals are more than 90 degrees apart.
fn count_folds(m: &Mesh) -> usize {
    let t = Topology::build(m);
    let v = m.vertices();
    let normal = |f: Face| triangle_normal(v[f[0]], v[f[1]], v[f[2]]);
    t.edges()
        .iter()
        .filter(|e| {
            e.faces.len() == 2
                && dot(normal(m.faces()[e.faces[0]]), normal(m.faces()[e.faces[1]])) < 0.0
        })
        .count()
}

/// Largest distance of the faces' vertices that are not in `original` from the surface
/// `distance(p)`; every vertex is checked when `original` is 0.
fn max_deviation(m: &Mesh, first_new: usize, distance: impl Fn(Point3) -> f64) -> f64 {
    m.vertices()[first_new..]
        .iter()
        .map(|&p| distance(p).abs())
        .fold(0.0, f64::max)
}

#[test]
fn side_hole_in_a_cylinder_is_filled_onto_the_cylinder() {
    let r = 10.0;
    let (m, hole) = testmesh::cylinder_with_side_hole(r, 40.0, 3.0);
    let (out, rep) = fill_holes(&m, &HoleOptions::default()).unwrap();
    assert_eq!(rep.holes.len(), 1);
    let h = &rep.holes[0];
    assert_eq!(h.kind, HoleKind::Direct, "{:?}", h.protrusion);
    assert_eq!(h.loop_vertices.len(), hole.len());
    assert_eq!(h.faces_removed, 0);
    assert!(
        h.vertices_added > 5,
        "refined to the surrounding density: {h:?}"
    );
    assert!(h.fairing_residual < 1e-8, "{h:?}");
    assert_eq!(h.flipped_faces, 0);
    assert_eq!(Topology::build(&out).boundary_loops().len(), 2);
    assert_eq!(rep.faces_out, out.n_faces());
    assert_eq!(out.n_faces(), m.n_faces() + h.faces_added);
    let dev = max_deviation(&out, m.n_vertices(), |p| p[0].hypot(p[1]) - r);
    assert!(dev < 0.05, "patch within 0.05 mm of the cylinder: {dev}");
    check_oriented(&out, 30.0);
}

#[test]
fn hole_in_a_sphere_is_filled_onto_the_sphere() {
    // Two polar openings are the "ends"; a small hole on the equator is filled.
    let r = 10.0;
    let (v, f) = testmesh::sphere(r, 4);
    let m = testmesh::punch(&v, &f, |c| {
        c[2].abs() > 0.8 * r || crate::mesh::vec3::dist(c, [r, 0.0, 0.0]) < 2.5
    });
    let (out, rep) = fill_holes(&m, &HoleOptions::default()).unwrap();
    assert_eq!(rep.holes.len(), 1);
    assert_eq!(rep.holes[0].kind, HoleKind::Direct);
    assert_eq!(Topology::build(&out).boundary_loops().len(), 2);
    let dev = max_deviation(&out, m.n_vertices(), |p| norm(p) - r);
    assert!(dev < 0.05, "patch within 0.05 mm of the sphere: {dev}");
    check_oriented(&out, 30.0);
}

#[test]
fn side_tube_is_cut_off_and_the_cylinder_restored() {
    let r = 10.0;
    let (m, tube) = testmesh::cylinder_with_side_tube(r, 60.0, 3.0, 8.0);
    let (out, rep) = fill_holes(&m, &HoleOptions::default()).unwrap();
    assert_eq!(rep.holes.len(), 1);
    let h = &rep.holes[0];
    assert_eq!(h.loop_vertices.len(), tube.stump_loop.len());
    assert_eq!(h.kind, HoleKind::Stump, "{:?}", h.protrusion);
    assert!(h.protrusion.ratio >= h.protrusion.tau);
    assert!(h.faces_removed > 0 && h.faces_added > 0);
    assert_eq!(h.flipped_faces, 0);
    assert_eq!(Topology::build(&out).boundary_loops().len(), 2);
    // The whole result lies on the plain cylinder: the tube is gone, the patch is faired.
    // The cut lies about one tube radius onto the wall, so the hole spans some 70 degrees of
    // the cylinder's arc; the thin plate bends with it to within 4 % of the radius (a flat
    // cap would sag by 2 mm).
    let dev = max_deviation(&out, 0, |p| p[0].hypot(p[1]) - r);
    assert!(
        dev < 0.04 * r,
        "result within 0.4 mm of the cylinder: {dev}"
    );
    let in_patch = max_deviation(&out, out.n_vertices() - h.vertices_added, |p| {
        p[0].hypot(p[1]) - r
    });
    assert_eq!(
        dev, in_patch,
        "the largest deviation is in the patch, nothing of the tube is left"
    );
    check_oriented(&out, 30.0);
}

#[test]
fn a_stump_and_a_small_hole_are_told_apart() {
    let r = 10.0;
    let (m, _) = testmesh::cylinder_with_side_tube(r, 60.0, 3.0, 8.0);
    // Punch a small hole on the far side as well.
    let (v, f) = m.into_parts();
    let m = testmesh::punch(&v, &f, |c| {
        crate::mesh::vec3::dist(c, [-r, 0.0, 15.0]) < 2.5
    });
    let (out, rep) = fill_holes(&m, &HoleOptions::default()).unwrap();
    let kinds: Vec<HoleKind> = rep.holes.iter().map(|h| h.kind).collect();
    assert_eq!(
        kinds.iter().filter(|&&k| k == HoleKind::Stump).count(),
        1,
        "{kinds:?}"
    );
    assert_eq!(
        kinds.iter().filter(|&&k| k == HoleKind::Direct).count(),
        1,
        "{kinds:?}"
    );
    assert_eq!(Topology::build(&out).boundary_loops().len(), 2);
    check_oriented(&out, 30.0);
}

#[test]
fn surfaces_that_are_not_a_holed_tube_are_refused() {
    let (v, f) = testmesh::sphere(10.0, 2);
    let closed = Mesh::new(v.clone(), f.clone()).unwrap();
    assert_eq!(
        fill_holes(&closed, &HoleOptions::default()).unwrap_err(),
        HoleError::TooFewLoops { found: 0 }
    );
    let one_hole = testmesh::punch(&v, &f, |c| c[2] > 9.0);
    assert_eq!(
        fill_holes(&one_hole, &HoleOptions::default()).unwrap_err(),
        HoleError::TooFewLoops { found: 1 }
    );
    // Two disjoint copies: two components.
    let (cv, cf) = testmesh::cylinder(5.0, 10.0);
    let mut v2 = cv.clone();
    v2.extend(cv.iter().map(|p| [p[0] + 20.0, p[1], p[2]]));
    let mut f2 = cf.clone();
    f2.extend(cf.iter().map(|t| t.map(|k| k + cv.len())));
    let two = Mesh::new(v2, f2).unwrap();
    assert_eq!(
        fill_holes(&two, &HoleOptions::default()).unwrap_err(),
        HoleError::NotOneComponent { components: 2 }
    );
    // A fin: a third face on an inner edge (the diagonal of the first quad).
    let (mut fv, mut ff) = testmesh::cylinder(5.0, 10.0);
    fv.push([0.0, 0.0, 5.0]);
    let e = ff[0];
    ff.push([e[1], e[2], fv.len() - 1]);
    let fin = Mesh::new(fv, ff).unwrap();
    assert!(matches!(
        fill_holes(&fin, &HoleOptions::default()),
        Err(HoleError::NonManifold { .. })
    ));
}

/// Reads a real mesh from `../shared/data/aorta/` (or the folder in `AORTA_SSM_DATA`, for a
/// checkout elsewhere), repaired; `None` (with the reason printed) where it is absent.
fn real_mesh(rel: &str) -> Option<Mesh> {
    let dir = std::env::var_os("AORTA_SSM_DATA")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| {
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/aorta")
        });
    let path = dir.join(rel);
    let Ok(bytes) = std::fs::read(&path) else {
        eprintln!("skipped: {} not found", path.display());
        return None;
    };
    let m = crate::mesh::io::read(
        &bytes,
        crate::mesh::io::Format::Stl,
        &crate::mesh::io::ReadLimits::default(),
    )
    .unwrap();
    let (m, _) = crate::mesh::repair::repair(&m, &Default::default()).unwrap();
    Some(m)
}

/// The 99th percentile of the angle between adjacent face normals, degrees: how rough the
/// input surface itself is, to compare a patch's seam with.
fn dihedral_p99(m: &Mesh) -> f64 {
    let t = Topology::build(m);
    let v = m.vertices();
    let normal = |f: Face| triangle_normal(v[f[0]], v[f[1]], v[f[2]]);
    let mut a: Vec<f64> = t
        .edges()
        .iter()
        .filter(|e| e.faces.len() == 2)
        .map(|e| {
            let (nf, ng) = (normal(m.faces()[e.faces[0]]), normal(m.faces()[e.faces[1]]));
            (dot(nf, ng) / (norm(nf) * norm(ng)))
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees()
        })
        .collect();
    a.sort_by(f64::total_cmp);
    a[a.len() * 99 / 100]
}

fn print_report(name: &str, rep: &HoleReport) {
    eprintln!(
        "{name}: {} -> {} vertices, {} -> {} faces; ends of {} and {} vertices",
        rep.vertices_in,
        rep.vertices_out,
        rep.faces_in,
        rep.faces_out,
        rep.end_loops[0].len(),
        rep.end_loops[1].len()
    );
    for h in &rep.holes {
        let p = &h.protrusion;
        eprintln!(
            "  loop of {} vertices: {:?}, r = {:.2} mm, h = {:.2} mm, h/r = {:.2} (tau {}), cut at {:.2} mm, \
             removed {}, added {}, fairing residual {:.1e}, flipped {}, max dihedral {:.1} deg inside, {:.1} deg at the seam, \
             absorbed by {:?}",
            h.loop_vertices.len(),
            h.kind,
            p.radius,
            p.rejoin_distance,
            p.ratio,
            p.tau,
            p.cut_distance,
            h.faces_removed,
            h.faces_added,
            h.fairing_residual,
            h.flipped_faces,
            h.max_dihedral_deg,
            h.max_seam_dihedral_deg,
            h.absorbed_by
        );
    }
}

/// V2_aorta: root inlet and descending outlet are the ends; the three arch-branch stubs are
/// type 2 and are cut off.
#[test]
fn real_v2_aorta_arch_branches_are_stumps() {
    let Some(m) = real_mesh("aorta_lib/V2_aorta.stl") else {
        return;
    };
    let t0 = std::time::Instant::now();
    eprintln!("V2_aorta input dihedral p99 {:.1} deg", dihedral_p99(&m));
    let (out, rep) = fill_holes(&m, &HoleOptions::default()).unwrap();
    eprintln!("V2_aorta filled in {:.2} s", t0.elapsed().as_secs_f64());
    print_report("V2_aorta", &rep);
    assert_eq!(rep.holes.len(), 3);
    assert!(rep.holes.iter().all(|h| h.kind == HoleKind::Stump));
    assert_eq!(Topology::build(&out).boundary_loops().len(), 2);
}

/// VMTK aorta with two iliacs: the aorta and the longer iliac end are the ends; the other
/// iliac is a whole attached branch (type 2), cut near the bifurcation.
#[test]
fn real_vmtk_iliac_is_a_branch() {
    let Some(m) = real_mesh("vmtk/aorta-surface-open-ends.stl") else {
        return;
    };
    eprintln!("vmtk input dihedral p99 {:.1} deg", dihedral_p99(&m));
    let (out, rep) = fill_holes(&m, &HoleOptions::default()).unwrap();
    print_report("vmtk", &rep);
    assert_eq!(rep.holes.len(), 1);
    assert_eq!(rep.holes[0].kind, HoleKind::Stump);
    assert_eq!(Topology::build(&out).boundary_loops().len(), 2);
}

/// The analytic wall of a synthetic case as a fine mesh (0.25 mm), to measure how far a patch
/// lies from the true surface.
fn analytic_wall(shape: &crate::synth::TubeShape) -> crate::mesh::closest::MeshLocator {
    let (u0, u1) = (-20.0, shape.length_mm + 20.0);
    let r = shape.radius_mid_mm * 1.5;
    let n_u = ((u1 - u0) / 0.25).ceil() as usize;
    let n_t = ((std::f64::consts::TAU * r) / 0.25).ceil() as usize;
    let mut v = Vec::with_capacity((n_u + 1) * n_t);
    for i in 0..=n_u {
        let u = u0 + (u1 - u0) * i as f64 / n_u as f64;
        for j in 0..n_t {
            v.push(shape.point(u, std::f64::consts::TAU * j as f64 / n_t as f64));
        }
    }
    let mut f = Vec::new();
    for i in 0..n_u {
        for j in 0..n_t {
            let (a, b) = (i * n_t + j, i * n_t + (j + 1) % n_t);
            f.push([a, b, a + n_t]);
            f.push([b, b + n_t, a + n_t]);
        }
    }
    crate::mesh::closest::MeshLocator::new(&Mesh::new(v, f).unwrap())
}

/// Synthetic raw aortas (SPEC 5): the coronary stumps are type 2 and are cut off, the punched
/// holes are type 1; every patch lies near the analytic wall and the result is a clean tube.
#[test]
fn synthetic_aortas_stumps_and_holes() {
    for seed in 0..3 {
        let opts = crate::synth::SynthOptions {
            target_faces: 30_000,
            ..crate::synth::SynthOptions::with_seed(seed)
        };
        let case = crate::synth::generate(&opts).unwrap();
        let t0 = std::time::Instant::now();
        let (out, rep) = fill_holes(&case.mesh, &HoleOptions::default()).unwrap();
        let seconds = t0.elapsed().as_secs_f64();
        print_report(&format!("synth seed {seed} ({seconds:.2} s)"), &rep);
        let truth = &case.truth;
        let mut ends: Vec<Vec<usize>> = rep.end_loops.to_vec();
        let mut want: Vec<Vec<usize>> = truth.end_loops.to_vec();
        for l in ends.iter_mut().chain(want.iter_mut()) {
            l.sort_unstable();
        }
        ends.sort();
        want.sort();
        assert_eq!(
            ends, want,
            "seed {seed}: the two longest loops are the tube ends"
        );
        assert_eq!(rep.holes.len(), truth.stumps.len() + truth.holes.len());
        for h in &rep.holes {
            let first = h.loop_vertices[0];
            let is_stump = truth.stumps.iter().any(|s| s.end_loop.contains(&first));
            let expected = if is_stump {
                HoleKind::Stump
            } else {
                HoleKind::Direct
            };
            assert_eq!(h.kind, expected, "seed {seed}: {:?}", h.protrusion);
            assert_eq!(h.flipped_faces, 0, "seed {seed}");
        }
        assert_eq!(Topology::build(&out).boundary_loops().len(), 2);
        // The raw wall is noisy and its stump flares can already hold a folded edge, so the
        // result may not fold more than the input; the patches' own angles are in the report.
        let (folds_in, folds_out) = (count_folds(&case.mesh), count_folds(&out));
        eprintln!("  folded edges: {folds_in} in the raw mesh, {folds_out} after");
        assert!(
            folds_out <= folds_in,
            "seed {seed}: {folds_out} > {folds_in} folds"
        );
        check_oriented(&out, 180.0);
        // New vertices (the patches) lie near the true wall: within noise plus fairing error.
        let wall = analytic_wall(&truth.shape);
        let added: usize = rep.holes.iter().map(|h| h.vertices_added).sum();
        let dev = out.vertices()[out.n_vertices() - added..]
            .iter()
            .map(|&p| wall.closest(p).distance)
            .fold(0.0, f64::max);
        eprintln!("  patches within {dev:.3} mm of the analytic wall");
        assert!(dev < 0.5, "seed {seed}: patch {dev} mm from the wall");
    }
}

/// Timing at the paper's raw size (about 70,000 faces); run with `--ignored --nocapture`.
#[test]
#[ignore]
fn synthetic_aorta_full_size_timing() {
    let case = crate::synth::generate(&crate::synth::SynthOptions::with_seed(7)).unwrap();
    let t0 = std::time::Instant::now();
    let (out, rep) = fill_holes(&case.mesh, &HoleOptions::default()).unwrap();
    let seconds = t0.elapsed().as_secs_f64();
    print_report(&format!("synth seed 7 full size ({seconds:.2} s)"), &rep);
    assert_eq!(Topology::build(&out).boundary_loops().len(), 2);
}

/// A small hole right beside a stump's base goes with the stump's cut: it is reported as
/// absorbed by that hole, not filled twice.
#[test]
fn hole_beside_a_stump_is_absorbed_by_its_cut() {
    let r = 10.0;
    let (m, _) = testmesh::cylinder_with_side_tube(r, 60.0, 3.0, 8.0);
    let (v, f) = m.into_parts();
    // The tube's footprint reaches z = 33; the cut goes about one tube radius further.
    let m = testmesh::punch(&v, &f, |c| crate::mesh::vec3::dist(c, [r, 0.0, 34.8]) < 1.0);
    let (out, rep) = fill_holes(&m, &HoleOptions::default()).unwrap();
    assert_eq!(rep.holes.len(), 2);
    let stump = rep
        .holes
        .iter()
        .position(|h| h.kind == HoleKind::Stump)
        .unwrap();
    let other = 1 - stump;
    assert_eq!(
        rep.holes[other].absorbed_by,
        Some(stump),
        "{:?}",
        rep.holes[other]
    );
    assert_eq!(rep.holes[other].faces_added, 0);
    assert_eq!(Topology::build(&out).boundary_loops().len(), 2);
    check_oriented(&out, 30.0);
}
