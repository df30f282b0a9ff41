//! End-to-end tests of `parametrize` and `sample_grid` on tubes with known answers.

use super::fixtures::{bent_tube, bulged_tube, cylinder, tube};
use super::*;
use crate::mesh::Topology;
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
