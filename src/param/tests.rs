//! End-to-end tests of `parametrize` and `sample_grid` on tubes with known answers.

use super::fixtures::{bent_tube, bulged_tube, cylinder, tube};
use super::*;
use crate::mesh::{Topology, vec3};
use std::f64::consts::TAU;

/// The generatrix promises: simple, ends on the loops, loops touched only at the ends.
fn check_generatrix(p: &Parametrization) {
    let g = &p.generatrix.path;
    let mut s = g.clone();
    s.sort_unstable();
    s.dedup();
    assert_eq!(s.len(), g.len(), "the generatrix repeats a vertex");
    assert_eq!(p.bottom_loop[0], g[0]);
    assert_eq!(p.top_loop[0], *g.last().unwrap());
    for v in &g[1..g.len() - 1] {
        assert!(!p.bottom_loop.contains(v) && !p.top_loop.contains(v));
    }
}

/// Every parameter triangle counter-clockwise, every uv inside the unit square.
fn check_embedding(p: &Parametrization) {
    for f in p.mesh.faces() {
        assert!(
            stretch::signed_area(f.map(|i| p.uv[i])) > 0.0,
            "flipped face {f:?}"
        );
    }
    for q in &p.uv {
        assert!(
            (0.0..=1.0).contains(&q[0]) && (0.0..=1.0).contains(&q[1]),
            "{q:?}"
        );
    }
}

#[test]
fn cylinder_parametrization_is_the_analytic_one() {
    let (r, len, n_theta, n_z) = (10.0, 40.0, 100, 50); // 9,800 faces
    let mesh = cylinder(r, len, n_theta, n_z);
    let (p, rep) = parametrize(&mesh, &ParamOptions::default()).unwrap();
    check_generatrix(&p);
    check_embedding(&p);
    assert_eq!(rep.flipped_triangles, 0);
    assert_eq!(rep.split_edges, 0);
    // The default seed faces -y: angle 3 pi / 2, vertex index 75 of its ring.
    let seed = p.generatrix.seed();
    assert_eq!(seed % n_theta, 75);
    assert!(p.generatrix.path.iter().all(|&v| v % n_theta == 75));
    let theta_a = TAU * 75.0 / n_theta as f64;
    let mut max_err = [0.0f64; 2];
    for (k, q) in p.uv.iter().enumerate() {
        let x = p.mesh.vertices()[k];
        let on_copy = k >= mesh.n_vertices();
        let mut u = (x[1].atan2(x[0]) - theta_a).rem_euclid(TAU) / TAU;
        if on_copy || (u > 0.999 && q[0] > 0.5) {
            u = if u < 1e-9 { 1.0 } else { u };
        }
        max_err[0] = max_err[0].max((q[0] - u).abs());
        max_err[1] = max_err[1].max((q[1] - x[2] / len).abs());
    }
    assert!(
        max_err[0] < 1e-3 && max_err[1] < 1e-3,
        "max |du|, |dv| = {max_err:?}"
    );
    // Its stretch is the analytic map's (the optimum up to discretization).
    let analytic: Vec<[f64; 2]> = (0..p.mesh.n_vertices())
        .map(|k| {
            let x = p.mesh.vertices()[k];
            let mut u = (x[1].atan2(x[0]) - theta_a).rem_euclid(TAU) / TAU;
            if k >= mesh.n_vertices() || u > 1.0 - 1e-9 {
                u = if k >= mesh.n_vertices() { 1.0 } else { 0.0 };
            }
            [u, x[2] / len]
        })
        .collect();
    let topo = Topology::build(&p.mesh);
    let best = stretch::measure(&p.mesh, &topo, &analytic).normalized;
    let ratio = rep.stretch.stretch / best;
    assert!((0.99..1.01).contains(&ratio), "stretch {ratio} x analytic");
    assert!(rep.stretch.stretch <= rep.stretch.history[0]);
    assert_eq!(p.seed_point(), mesh.vertices()[seed]);
    // With the exact cut the seed point is where the mid-plane ray towards -y leaves the tube,
    // its vertex the nearest one.
    let exact_opts = ParamOptions {
        exact_cut: true,
        ..ParamOptions::default()
    };
    let (pe, re) = parametrize(&mesh, &exact_opts).unwrap();
    let a = pe.seed_point();
    assert!(
        vec3::dist(a, [0.0, -r, 0.5 * len]) < 0.01,
        "seed point {a:?}"
    );
    let half_cell = 0.5 * (len / (n_z - 1) as f64).hypot(TAU * r / n_theta as f64);
    assert!(re.seed_offset_mm < half_cell, "{}", re.seed_offset_mm);
    let flat = p.flat_mesh();
    let area: f64 = flat
        .faces()
        .iter()
        .map(|f| stretch::signed_area(f.map(|i| p.uv[i])))
        .sum();
    assert!(
        (area - 1.0).abs() < 1e-9,
        "the parameter mesh tiles the unit square"
    );
}

#[test]
fn uneven_rings_with_tutte_weights_are_relaxed_by_stretch_minimization() {
    // Rings crowded towards the bottom: uniform weights put them at even v, far from z / L.
    let (r, len) = (10.0, 40.0);
    let mesh = tube(64, 33, |th, t| [r * th.cos(), r * th.sin(), len * t * t]);
    let opts = ParamOptions {
        weights: WeightKind::Uniform,
        ..ParamOptions::default()
    };
    let (p, rep) = parametrize(&mesh, &opts).unwrap();
    check_embedding(&p);
    let h = &rep.stretch.history;
    assert!(rep.stretch.iterations >= 3, "{:?}", rep.stretch);
    assert!(rep.stretch.stretch < 0.95 * h[0], "{:?}", rep.stretch);
    assert!(
        h[..=rep.stretch.best_iteration]
            .windows(2)
            .all(|w| w[1] <= w[0])
    );
    // v moves towards the arc-length answer z / L.
    let err = |uv: &[[f64; 2]]| {
        uv.iter()
            .zip(p.mesh.vertices())
            .map(|(q, x)| (q[1] - x[2] / len).abs())
            .fold(0.0f64, f64::max)
    };
    let tutte_err = 0.25; // at t = 1/2 Tutte gives v = 0.5 where z / L = 0.25
    assert!(
        err(&p.uv) < 0.5 * tutte_err,
        "max |v - z/L| = {}",
        err(&p.uv)
    );
}

#[test]
fn sampling_a_cylinder_gives_points_on_it() {
    let (r, len, n_theta) = (10.0, 40.0, 80);
    let mesh = cylinder(r, len, n_theta, 30);
    let (p, _) = parametrize(&mesh, &ParamOptions::default()).unwrap();
    let (nu, nv) = (51, 51);
    let q = sample_grid(&p, nu, nv).unwrap();
    assert_eq!(q.len(), nu * nv);
    let sagitta = r * (1.0 - (std::f64::consts::PI / n_theta as f64).cos());
    for (k, x) in q.iter().enumerate() {
        let (i, j) = (k % nu, k / nu);
        let rho = x[0].hypot(x[1]);
        assert!(rho <= r + 1e-9 && rho >= r - sagitta - 1e-9, "radius {rho}");
        let z = len * j as f64 / (nv - 1) as f64;
        assert!((x[2] - z).abs() < 0.05, "row {j} at z {} not {z}", x[2]);
        if i == 0 {
            let last = q[j * nu + nu - 1];
            assert!(vec3::dist(*x, last) < 1e-9, "both cut sides meet");
        }
    }
    assert!(matches!(
        sample_grid(&p, 1, 3),
        Err(SampleError::GridTooSmall { .. })
    ));
}

#[test]
fn bent_and_bulged_tubes_have_no_flips() {
    for (name, mesh) in [
        ("bent", bent_tube(8.0, 40.0, 72, 60)),
        ("bulged", bulged_tube(12.0, 50.0, 90, 55)),
    ] {
        for weights in [WeightKind::MeanValue, WeightKind::Uniform] {
            let opts = ParamOptions {
                weights,
                ..ParamOptions::default()
            };
            let (p, rep) = parametrize(&mesh, &opts).unwrap_or_else(|e| panic!("{name}: {e}"));
            check_generatrix(&p);
            check_embedding(&p);
            assert_eq!(rep.flipped_triangles, 0, "{name}");
            assert!(rep.stretch.stretch <= rep.stretch.history[0]);
            let q = sample_grid(&p, 51, 51).unwrap();
            assert!(q.iter().all(|x| x.iter().all(|c| c.is_finite())));
        }
    }
}

#[test]
fn explicit_seed_and_bottom_rules_are_followed() {
    let mesh = cylinder(5.0, 20.0, 40, 21);
    let opts = ParamOptions {
        seed: SeedRule::Point {
            point: [5.0, 0.1, 7.0],
        },
        bottom: BottomLoop::Nearest {
            point: [0.0, 0.0, 30.0],
        },
        ..ParamOptions::default()
    };
    let (p, rep) = parametrize(&mesh, &opts).unwrap();
    assert_eq!(rep.seed_vertex, 7 * 40); // ring 7 (z = 7), angle 0
    assert!(
        p.bottom_loop.iter().all(|&v| v >= 20 * 40),
        "the top ring is the bottom now"
    );
    check_embedding(&p);
    let opts = ParamOptions {
        seed: SeedRule::Vertex { vertex: 10_000 },
        ..ParamOptions::default()
    };
    assert!(matches!(
        parametrize(&mesh, &opts),
        Err(ParamError::VertexOutOfRange { .. })
    ));
}

#[test]
fn what_is_not_a_two_loop_tube_is_refused() {
    let cyl = cylinder(5.0, 20.0, 12, 6);
    let (v, f) = cyl.clone().into_parts();
    // A hole: drop one face of ring 2 (three loops, Euler -1).
    let mut f1 = f.clone();
    f1.remove(2 * (2 * 12 + 3));
    let holed = Mesh::new(v.clone(), f1).unwrap();
    assert!(matches!(
        parametrize(&holed, &ParamOptions::default()),
        Err(ParamError::NotTwoLoops { loops: 3 })
    ));
    // A flat sheet: one loop.
    let sheet = Mesh::new(
        vec![[0.0; 3], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
        vec![[0, 1, 2], [0, 2, 3]],
    )
    .unwrap();
    assert!(matches!(
        parametrize(&sheet, &ParamOptions::default()),
        Err(ParamError::NotTwoLoops { loops: 1 })
    ));
    // Two tubes.
    let n = v.len();
    let mut v2 = v.clone();
    v2.extend(v.iter().map(|p| [p[0] + 50.0, p[1], p[2]]));
    let mut f2 = f.clone();
    f2.extend(f.iter().map(|t| t.map(|i| i + n)));
    assert!(matches!(
        parametrize(&Mesh::new(v2, f2).unwrap(), &ParamOptions::default()),
        Err(ParamError::Components { components: 2 })
    ));
    // One face wound backwards.
    let mut f3 = f.clone();
    f3[5].swap(1, 2);
    assert!(matches!(
        parametrize(&Mesh::new(v, f3).unwrap(), &ParamOptions::default()),
        Err(ParamError::NotOriented { .. })
    ));
}

#[test]
fn ear_triangle_on_the_bottom_loop_is_split_and_not_flipped() {
    let (mut v, mut f) = cylinder(10.0, 40.0, 24, 9).into_parts();
    let x = v.len();
    let mid = vec3::scale(vec3::add(v[3], v[4]), 0.5);
    v.push([mid[0], mid[1], -1.0]);
    f.push([4, 3, x]);
    let (p, rep) = parametrize(&Mesh::new(v, f).unwrap(), &ParamOptions::default()).unwrap();
    assert_eq!(rep.split_edges, 1);
    assert_eq!(rep.flipped_triangles, 0);
    check_embedding(&p);
    assert_eq!(p.source.last(), Some(&None));
}

// Real meshes read from disk; the attribute repeats the module's for the tidy check, which
// treats only code after `#[cfg(test)]` as test code.
#[cfg(test)]
mod real_data {
    use super::*;

    /// A real descending aorta (`med_lib/aorta.stl`, see the data README), repaired and trimmed by two
    /// horizontal planes into a branch-free tube: zero flips, a simple generatrix, samples near it.
    #[test]
    fn real_descending_aorta_parametrizes_without_flips() {
        use crate::mesh::trim::{TrimOptions, trim};
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/data/aorta/med_lib/aorta.stl");
        let Ok(bytes) = std::fs::read(&path) else {
            eprintln!("skipping: {} is absent", path.display());
            return;
        };
        let (raw, _) = crate::mesh::io::read_any(&bytes, None, None, &Default::default()).unwrap();
        let (mesh, _) = crate::mesh::repair::repair(&raw, &Default::default()).unwrap();
        // The centerline runs from the open distal end over the arch to the capped ascending end;
        // its first 70% is the descending aorta and the arch.
        let opts = TrimOptions {
            fractions: [0.05, 0.7],
            ..TrimOptions::default()
        };
        let (tube, _, _) = trim(&mesh, &opts).unwrap();
        let t0 = std::time::Instant::now();
        let (p, rep) = parametrize(&tube, &ParamOptions::default()).unwrap();
        eprintln!(
            "med_lib tube: {} vertices, {} faces, {:.2} s, report {rep:?}",
            tube.n_vertices(),
            tube.n_faces(),
            t0.elapsed().as_secs_f64()
        );
        check_generatrix(&p);
        check_embedding(&p);
        assert_eq!(rep.flipped_triangles, 0);
        assert!(rep.stretch.stretch <= rep.stretch.history[0]);
        let q = sample_grid(&p, 51, 51).unwrap();
        // Samples lie on the mesh: each within a small distance of some tube vertex's neighbourhood.
        let edge = crate::mesh::geodesic::path_length(&tube, &tube.faces()[0][..2]);
        let near = |x: &Point3| {
            tube.vertices()
                .iter()
                .map(|v| vec3::dist(*v, *x))
                .fold(f64::INFINITY, f64::min)
        };
        assert!(q.iter().all(|x| near(x) < 10.0 * edge));
    }

    /// The aortic root and ascending aorta of a real subject (`aorta_lib/V2_aorta.stl`, the paper's
    /// anatomy, with the three sinuses), trimmed below the arch branches: zero flips.
    #[test]
    fn real_aortic_root_parametrizes_without_flips() {
        use crate::mesh::trim::{TrimOptions, trim};
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/data/aorta/aorta_lib/V2_aorta.stl");
        let Ok(bytes) = std::fs::read(&path) else {
            eprintln!("skipping: {} is absent", path.display());
            return;
        };
        let (raw, _) = crate::mesh::io::read_any(&bytes, None, None, &Default::default()).unwrap();
        let (mesh, _) = crate::mesh::repair::repair(&raw, &Default::default()).unwrap();
        // The centerline runs root -> arch -> descending; its first third is root and ascending.
        let opts = TrimOptions {
            fractions: [0.1, 0.35],
            ..TrimOptions::default()
        };
        let (tube, _, _) = trim(&mesh, &opts).unwrap();
        let t0 = std::time::Instant::now();
        let (p, rep) = parametrize(&tube, &ParamOptions::default()).unwrap();
        eprintln!(
            "V2 root: {} vertices, {} faces, {:.2} s, report {rep:?}",
            tube.n_vertices(),
            tube.n_faces(),
            t0.elapsed().as_secs_f64()
        );
        check_generatrix(&p);
        check_embedding(&p);
        assert_eq!(rep.flipped_triangles, 0);
        assert!(rep.stretch.stretch <= rep.stretch.history[0]);
        assert_eq!(sample_grid(&p, 51, 51).unwrap().len(), 51 * 51);
    }
}

#[test]
fn any_seed_on_a_bulged_tube_gives_a_simple_cut_and_no_flips() {
    let mesh = bulged_tube(12.0, 50.0, 48, 30);
    let last = mesh.n_vertices() - 1; // on the top loop
    for seed in (0..mesh.n_vertices()).step_by(97).chain([last]) {
        let opts = ParamOptions {
            seed: SeedRule::Vertex { vertex: seed },
            ..ParamOptions::default()
        };
        let (p, rep) = parametrize(&mesh, &opts).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        assert_eq!(p.generatrix.seed(), seed);
        check_generatrix(&p);
        check_embedding(&p);
        assert_eq!(rep.flipped_triangles, 0, "seed {seed}");
    }
}

#[test]
fn noisy_irregular_tube_has_no_flips() {
    // Radial noise of 30% of the ring spacing and shifted rings: triangles of many shapes.
    let hash = |i: usize| {
        let x = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11;
        x as f64 / (1u64 << 53) as f64 - 0.5
    };
    let (r, len, n_theta, n_z) = (12.0, 60.0, 64, 40);
    let spacing = TAU * r / n_theta as f64;
    let base = bulged_tube(r, len, n_theta, n_z);
    let v: Vec<Point3> = base
        .vertices()
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let rho = p[0].hypot(p[1]);
            let s = 1.0 + 0.3 * spacing * hash(k) / rho;
            let dz = if k < n_theta || k >= n_theta * (n_z - 1) {
                0.0
            } else {
                0.3 * len / n_z as f64 * hash(k + 7919)
            };
            [p[0] * s, p[1] * s, p[2] + dz]
        })
        .collect();
    let mesh = base.with_vertices(v).unwrap();
    for weights in [WeightKind::MeanValue, WeightKind::Uniform] {
        let opts = ParamOptions {
            weights,
            ..ParamOptions::default()
        };
        let (p, rep) = parametrize(&mesh, &opts).unwrap();
        check_generatrix(&p);
        check_embedding(&p);
        assert_eq!(rep.flipped_triangles, 0);
        assert!(rep.stretch.stretch <= rep.stretch.history[0]);
    }
}

#[test]
fn options_default_from_empty_json_and_round_trip() {
    let o: ParamOptions = serde_json::from_str("{}").unwrap();
    assert_eq!(o, ParamOptions::default());
    let o = ParamOptions {
        seed: SeedRule::Point {
            point: [1.0, 2.0, 3.0],
        },
        bottom: BottomLoop::Containing { vertex: 4 },
        weights: WeightKind::Uniform,
        ..ParamOptions::default()
    };
    let text = serde_json::to_string(&o).unwrap();
    assert_eq!(serde_json::from_str::<ParamOptions>(&text).unwrap(), o);
    let partial: ParamOptions =
        serde_json::from_str(r#"{"weights": "uniform", "stretch": {"max_iterations": 3}}"#)
            .unwrap();
    assert_eq!(partial.stretch.max_iterations, 3);
    assert_eq!(
        partial.stretch.tolerance,
        StretchOptions::default().tolerance
    );
}

#[test]
fn two_meshings_of_one_tube_give_the_same_landmarks_with_the_exact_cut() {
    // One bulged tube meshed twice: 41 x 27 vertices, and 64 x 35 turned by a third of a step,
    // so no vertex of one lies where a vertex of the other does. With the exact cut the seed, the
    // cut's ends and the grid's u = 0 line are the surface's, not the vertices': the two
    // landmark grids agree far better than when the cut follows each mesh's own vertices.
    let shape = |th: f64, t: f64| {
        let swell = (-((t - 0.4) / 0.15).powi(2)).exp() * 0.4 * (0.5 + 0.5 * (3.0 * th).cos());
        let rr = 12.0 * (1.0 + swell);
        [rr * th.cos(), rr * th.sin(), 50.0 * t]
    };
    let a = tube(41, 27, shape);
    let step = TAU / 64.0;
    let b = tube(64, 35, |th, t| shape(th + step / 3.0, t));
    let rms = |exact_cut: bool| {
        let opts = ParamOptions {
            exact_cut,
            ..ParamOptions::default()
        };
        let (pa, ra) = parametrize(&a, &opts).unwrap();
        let (pb, rb) = parametrize(&b, &opts).unwrap();
        for (p, r) in [(&pa, &ra), (&pb, &rb)] {
            check_generatrix(p);
            check_embedding(p);
            assert_eq!(r.cut_shift.is_some(), exact_cut, "{r:?}");
        }
        let (ga, gb) = (
            sample_grid(&pa, 21, 21).unwrap(),
            sample_grid(&pb, 21, 21).unwrap(),
        );
        let s: f64 = ga
            .iter()
            .zip(&gb)
            .map(|(x, y)| vec3::dist(*x, *y).powi(2))
            .sum();
        ((s / ga.len() as f64).sqrt(), ra, rb)
    };
    let (snapped, _, _) = rms(false);
    let (exact, ra, rb) = rms(true);
    eprintln!(
        "landmark RMS between the meshings: {snapped:.3} mm snapped, {exact:.3} mm exact; \
         shifts {:?} / {:?}",
        ra.cut_shift, rb.cut_shift
    );
    // 0.092 mm with the cut's edge path as traced, 0.097 mm with its vertices moved onto the
    // straightened geodesic (`exact::onto_guide`): on these even, near-equilateral meshings the
    // move costs a little; on the voxel surfaces against meshes of issue 16 it is what brings
    // G/S/C within 10 % (11.1 % without it; BENCHMARKS.md).
    assert!(
        exact < 0.85 * snapped && exact < 0.1,
        "exact cut {exact:.3} mm vs snapped {snapped:.3} mm"
    );
    // Both seeds are the one surface point: the mid-plane ray towards -y.
    let exact_opts = ParamOptions {
        exact_cut: true,
        ..ParamOptions::default()
    };
    let seed_dist = vec3::dist(
        parametrize(&a, &exact_opts).unwrap().0.seed_point(),
        parametrize(&b, &exact_opts).unwrap().0.seed_point(),
    );
    assert!(seed_dist < 0.1, "seeds {seed_dist} mm apart");
}

#[test]
fn the_exact_cut_follows_the_surface_geodesic_not_the_edges() {
    // A cylinder whose rings turn by half a step each: its vertices run in helices, so an edge
    // path along the axis must zigzag between them. With the exact cut the generatrix is traced
    // again near the straightened geodesic (the axial line through the seed point) and its
    // vertices are moved onto it, so the cut is that line up to the facets' sag.
    let (r, len, n_theta, n_z) = (12.0, 50.0, 48, 41);
    let step = TAU / n_theta as f64;
    let twisted = tube(n_theta, n_z, |th, t| {
        let th = th + 0.5 * step * t * (n_z - 1) as f64;
        [r * th.cos(), r * th.sin(), len * t]
    });
    let opts = ParamOptions {
        seed: SeedRule::Point {
            point: [r, 0.0, 0.5 * len],
        },
        exact_cut: true,
        ..ParamOptions::default()
    };
    let (p, report) = parametrize(&twisted, &opts).unwrap();
    check_generatrix(&p);
    check_embedding(&p);
    let [first, kept] = report.cut_to_geodesic_mm.expect("exact cut");
    eprintln!("generatrix to the geodesic: {first:.3} mm first, {kept:.3} mm traced near it");
    assert!(kept < first, "{first} -> {kept}");
    // The facets' sag at this resolution: r (1 - cos(step / 2)).
    let sag = r * (1.0 - (0.5 * step).cos());
    let path = &p.generatrix.path;
    for &v in &path[1..path.len() - 1] {
        let x = p.mesh.vertices()[v];
        let off = r * x[1].atan2(x[0]).abs();
        assert!(
            off < 0.05,
            "cut vertex {v} at {x:?} lies {off:.3} mm round from the line"
        );
        let radial = (x[0].hypot(x[1]) - r).abs();
        // On the guide: between two of its points (each on a facet) the chord sags a little
        // more than a facet does.
        assert!(
            radial <= 1.5 * sag,
            "cut vertex {v} left the surface by {radial}"
        );
    }
    // Without the exact cut the path zigzags by about a quarter step round the tube.
    let (snapped, _) = parametrize(
        &twisted,
        &ParamOptions {
            exact_cut: false,
            ..opts.clone()
        },
    )
    .unwrap();
    let spread = snapped
        .generatrix
        .path
        .iter()
        .map(|&v| {
            let x = snapped.mesh.vertices()[v];
            r * x[1].atan2(x[0]).abs()
        })
        .fold(0.0, f64::max);
    assert!(spread > 0.2, "the snapped path zigzags by {spread:.3} mm");
}
