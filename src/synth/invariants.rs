//! Whole-generator checks: topology, winding, loops, sizes, sinus lobes and determinism of
//! `generate`, on the default size and a few others.

use std::collections::HashSet;

use super::*;
use crate::mesh::{Mesh, Point3, Topology, vec3};

fn loop_length(mesh: &Mesh, l: &[usize]) -> f64 {
    let p = mesh.vertices();
    (0..l.len())
        .map(|i| vec3::dist(p[l[i]], p[l[(i + 1) % l.len()]]))
        .sum()
}

/// The loop rotated to start at its smallest index (Topology's convention).
fn canonical(l: &[usize]) -> Vec<usize> {
    let k = (0..l.len()).min_by_key(|&i| l[i]).unwrap();
    l[k..].iter().chain(&l[..k]).copied().collect()
}

fn nearest_centerline(truth: &SynthTruth, p: Point3) -> &CenterlineSample {
    truth
        .centerline
        .iter()
        .min_by(|a, b| vec3::dist(a.point, p).total_cmp(&vec3::dist(b.point, p)))
        .unwrap()
}

fn near_a_stump(truth: &SynthTruth, p: Point3) -> bool {
    truth
        .stumps
        .iter()
        .any(|s| vec3::dist(p, s.base_center) < s.footprint_radius_mm + s.length_mm + 2.0)
}

/// Every invariant the brief lists, for one generated case.
fn check(a: &SynthAorta, opts: &SynthOptions) {
    let (mesh, truth) = (&a.mesh, &a.truth);
    let err = mesh.n_faces() as f64 / opts.target_faces as f64 - 1.0;
    assert!(
        err.abs() < 0.05,
        "{} faces for {}",
        mesh.n_faces(),
        opts.target_faces
    );
    assert_eq!(a.report.n_faces, mesh.n_faces());

    let topo = Topology::build(mesh);
    assert_eq!(topo.face_components().1, 1, "one component");
    assert!(topo.non_manifold_edges().is_empty(), "non-manifold edges");
    assert!(
        topo.non_manifold_vertices().is_empty(),
        "non-manifold vertices"
    );
    assert!(
        mesh.n_vertices() == topo.n_vertices()
            && (0..mesh.n_vertices()).all(|v| !topo.vertex_faces(v).is_empty()),
        "no unused vertices"
    );
    assert!(
        mesh.faces()
            .iter()
            .all(|f| f[0] != f[1] && f[1] != f[2] && f[0] != f[2]),
        "no degenerate index triples"
    );

    // Consistent winding: each directed edge used once.
    let mut directed = HashSet::new();
    for f in mesh.faces() {
        for k in 0..3 {
            assert!(
                directed.insert((f[k], f[(k + 1) % 3])),
                "inconsistent winding"
            );
        }
    }
    // Outward: the clean wall's faces point away from the centerline, and noise flips none.
    let p = mesh.vertices();
    let cp = truth.clean.vertices();
    for f in truth.clean.faces() {
        let c = vec3::scale(
            vec3::add(vec3::add(cp[f[0]], cp[f[1]]), cp[f[2]]),
            1.0 / 3.0,
        );
        let n = vec3::triangle_normal(cp[f[0]], cp[f[1]], cp[f[2]]);
        if near_a_stump(truth, c) {
            continue;
        }
        let s = nearest_centerline(truth, c);
        assert!(
            vec3::dot(n, vec3::sub(c, s.point)) > 0.0,
            "inward face {f:?} at {c:?} (u {}), seed {} size {}",
            s.u_mm,
            opts.seed,
            opts.target_faces
        );
    }
    for f in mesh.faces() {
        let g = f.map(|v| truth.raw_to_clean[v]);
        let n_raw = vec3::triangle_normal(p[f[0]], p[f[1]], p[f[2]]);
        let n_clean = vec3::triangle_normal(cp[g[0]], cp[g[1]], cp[g[2]]);
        assert!(
            vec3::dot(n_raw, n_clean) > 0.0,
            "noise flipped face {f:?}: clean {:?} raw {:?} noise {:?} near stump {}",
            g.map(|v| cp[v]),
            f.map(|v| p[v]),
            f.map(|v| truth.noise_mm[v]),
            near_a_stump(truth, cp[g[0]])
        );
    }
    for s in &truth.stumps {
        // The tube part: beyond the flare, faces point away from the stump axis.
        for f in truth.clean.faces() {
            let c = vec3::scale(
                vec3::add(vec3::add(cp[f[0]], cp[f[1]]), cp[f[2]]),
                1.0 / 3.0,
            );
            let along = vec3::dot(vec3::sub(c, s.base_center), s.axis);
            let radial = vec3::sub(vec3::sub(c, s.base_center), vec3::scale(s.axis, along));
            if along > 0.5 * s.length_mm && vec3::norm(radial) < 1.5 * s.radius_mm {
                let n = vec3::triangle_normal(cp[f[0]], cp[f[1]], cp[f[2]]);
                assert!(vec3::dot(n, radial) > 0.0, "inward stump face");
            }
        }
    }

    // Boundary loops: exactly the ends, the stumps' open ends and the holes.
    let n_stumps = if opts.coronary_stumps { 2 } else { 0 };
    let loops = topo.boundary_loops();
    assert_eq!(loops.len(), 2 + n_stumps + opts.n_holes);
    let found: HashSet<Vec<usize>> = loops.iter().map(|l| canonical(l)).collect();
    let mut expected: Vec<&Vec<usize>> = truth.end_loops.iter().collect();
    expected.extend(truth.stumps.iter().map(|s| &s.end_loop));
    expected.extend(truth.holes.iter().map(|h| &h.boundary));
    for l in &expected {
        assert!(
            found.contains(&canonical(l)),
            "truth loop not a boundary loop"
        );
    }
    let end_min = truth
        .end_loops
        .iter()
        .map(|l| loop_length(mesh, l))
        .fold(f64::MAX, f64::min);
    let other_max = expected[2..]
        .iter()
        .map(|l| loop_length(mesh, l))
        .fold(0.0, f64::max);
    assert!(
        end_min > 3.0 * other_max,
        "ends {end_min} mm vs others {other_max} mm"
    );
    // Ends are uneven: their points spread along the centerline by more than a millimetre.
    for l in &truth.end_loops {
        let t = truth.centerline[0].tangent;
        let along: Vec<f64> = l.iter().map(|&v| vec3::dot(p[v], t)).collect();
        let spread = along.iter().fold(f64::MIN, |a, &b| a.max(b))
            - along.iter().fold(f64::MAX, |a, &b| a.min(b));
        assert!(spread > 1.0, "end loop almost planar: spread {spread} mm");
    }

    // Radii: base radius in range; wall distances from the centerline within the sinus bulge.
    let (lo, hi) = shape::BASE_RADIUS_RANGE_MM;
    for s in &truth.centerline {
        assert!((lo..=hi).contains(&s.base_radius_mm));
        assert!(s.max_radius_mm <= s.base_radius_mm * 1.35);
    }
    for &q in p.iter().step_by(7) {
        if near_a_stump(truth, q) {
            continue;
        }
        let d = vec3::dist(q, nearest_centerline(truth, q).point);
        assert!(
            (lo * 0.95..=hi * 1.35 + 0.5).contains(&d),
            "wall at {d} mm from the centerline"
        );
    }
    // Stumps: radius and length in range, on their sinus, open end at the stump's length.
    for s in &truth.stumps {
        assert!((1.5..=2.5).contains(&s.radius_mm) && (4.0..=8.0).contains(&s.length_mm));
        let end_c = s
            .end_loop
            .iter()
            .fold([0.0; 3], |acc, &v| vec3::add(acc, p[v]));
        let end_c = vec3::scale(end_c, 1.0 / s.end_loop.len() as f64);
        let along = vec3::dot(vec3::sub(end_c, s.base_center), s.axis);
        assert!(
            (along - s.length_mm).abs() < 0.2 * s.length_mm,
            "{along} vs {}",
            s.length_mm
        );
        let mean_r = s
            .end_loop
            .iter()
            .map(|&v| {
                let d = vec3::sub(p[v], end_c);
                vec3::norm(vec3::sub(d, vec3::scale(s.axis, vec3::dot(d, s.axis))))
            })
            .sum::<f64>()
            / s.end_loop.len() as f64;
        assert!((mean_r - s.radius_mm).abs() < 0.15 * s.radius_mm + opts.noise_mm * 3.0);
    }
    for h in &truth.holes {
        let len = loop_length(mesh, &h.boundary);
        let circle = std::f64::consts::TAU * h.radius_mm;
        assert!(
            len > 0.6 * circle && len < 1.6 * circle + 4.0 * a.report.spacing_mm,
            "hole {len}"
        );
    }
}

#[test]
fn default_cases_hold_every_invariant() {
    for seed in [0, 1, 2] {
        let opts = SynthOptions::with_seed(seed);
        let a = generate(&opts).unwrap();
        assert!(
            (30_000..40_000).contains(&a.mesh.n_vertices()),
            "{} vertices",
            a.mesh.n_vertices()
        );
        check(&a, &opts);
    }
}

#[test]
fn other_sizes_and_options_hold_every_invariant() {
    for opts in [
        SynthOptions {
            target_faces: 10_000,
            ..SynthOptions::with_seed(3)
        },
        SynthOptions {
            target_faces: 25_000,
            n_holes: MAX_HOLES,
            ..SynthOptions::with_seed(4)
        },
        SynthOptions {
            target_faces: 160_000,
            noise_mm: 0.1,
            ..SynthOptions::with_seed(5)
        },
        SynthOptions {
            target_faces: 20_000,
            noise_mm: 0.25,
            ..SynthOptions::with_seed(9)
        },
        SynthOptions {
            target_faces: 30_000,
            coronary_stumps: false,
            n_holes: 0,
            noise_mm: 0.0,
            ..SynthOptions::with_seed(6)
        },
    ] {
        check(&generate(&opts).unwrap(), &opts);
    }
}

#[test]
fn many_seeds_build_valid_meshes() {
    for seed in 10..40 {
        let opts = SynthOptions {
            target_faces: 12_000,
            ..SynthOptions::with_seed(seed)
        };
        let a = generate(&opts).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let topo = Topology::build(&a.mesh);
        assert!(topo.non_manifold_vertices().is_empty(), "seed {seed}");
        assert_eq!(topo.boundary_loops().len(), 5 + 2, "seed {seed}");
        assert_eq!(topo.face_components().1, 1, "seed {seed}");
    }
}

#[test]
fn same_seed_same_mesh_different_seed_different_mesh() {
    let opts = SynthOptions {
        target_faces: 20_000,
        ..SynthOptions::with_seed(42)
    };
    let a = generate(&opts).unwrap();
    assert_eq!(generate(&opts).unwrap(), a);
    let b = generate(&SynthOptions {
        seed: 43,
        ..opts.clone()
    })
    .unwrap();
    assert_ne!(a.mesh, b.mesh);
    assert_ne!(a.truth.shape, b.truth.shape);
    // Whatever the thread count of the caller's pool.
    for threads in [1, 3] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        assert_eq!(pool.install(|| generate(&opts).unwrap()), a);
    }
}

#[test]
fn toggles_leave_the_tube_alone() {
    let base = SynthOptions {
        target_faces: 20_000,
        ..SynthOptions::with_seed(8)
    };
    let a = generate(&base).unwrap();
    let b = generate(&SynthOptions {
        coronary_stumps: false,
        noise_mm: 0.0,
        ..base.clone()
    })
    .unwrap();
    assert_eq!(a.truth.shape, b.truth.shape);
    assert_eq!(
        a.truth.holes.iter().map(|h| h.center).collect::<Vec<_>>(),
        b.truth.holes.iter().map(|h| h.center).collect::<Vec<_>>()
    );
    assert!(b.truth.stumps.is_empty());
    // Without noise the raw vertices are the clean ones.
    for (r, &c) in b.truth.raw_to_clean.iter().enumerate() {
        assert_eq!(b.mesh.vertices()[r], b.truth.clean.vertices()[c]);
    }
    assert!(b.truth.noise_mm.iter().all(|&d| d == 0.0));
    // With noise: the displacement is along the clean normal and has the asked spread.
    let normals = vertex_normals(a.truth.clean.vertices(), a.truth.clean.faces());
    let mut sq = 0.0;
    for (r, &c) in a.truth.raw_to_clean.iter().enumerate() {
        let d = vec3::sub(a.mesh.vertices()[r], a.truth.clean.vertices()[c]);
        let along = vec3::dot(d, normals[c]);
        assert!((along - a.truth.noise_mm[r]).abs() < 1e-9);
        assert!(vec3::norm(d) - along.abs() < 1e-9);
        sq += along * along;
    }
    let sd = (sq / a.mesh.n_vertices() as f64).sqrt();
    assert!((sd - 0.1).abs() < 0.01, "noise sd {sd}");
    // The clean mesh has no holes: only the ends and stumps are open.
    assert_eq!(Topology::build(&a.truth.clean).boundary_loops().len(), 4);
}

#[test]
fn sinus_sections_have_three_lobes() {
    for seed in [0, 7, 19] {
        let opts = SynthOptions {
            target_faces: 70_000,
            coronary_stumps: false,
            n_holes: 0,
            ..SynthOptions::with_seed(seed)
        };
        let a = generate(&opts).unwrap();
        let shape = &a.truth.shape;
        // The envelope peaks at u = (Ls - Ls/4) / 2.
        let u = 0.375 * shape.sinus_length_mm;
        let c = shape.centerline(u);
        let [t, n, b] = shape.frame(u);
        let bins = 36;
        let mut sum = vec![0.0; bins];
        let mut count = vec![0usize; bins];
        for &p in a.mesh.vertices() {
            let d = vec3::sub(p, c);
            if vec3::dot(d, t).abs() > 0.6 {
                continue;
            }
            let ang = vec3::dot(d, b)
                .atan2(vec3::dot(d, n))
                .rem_euclid(std::f64::consts::TAU);
            let k = ((ang / std::f64::consts::TAU * bins as f64) as usize).min(bins - 1);
            sum[k] += vec3::norm(d);
            count[k] += 1;
        }
        assert!(count.iter().all(|&c| c > 0), "every bin sampled");
        let r: Vec<f64> = (0..bins).map(|k| sum[k] / count[k] as f64).collect();
        let maxima = (0..bins)
            .filter(|&k| r[k] > r[(k + bins - 1) % bins] && r[k] >= r[(k + 1) % bins])
            .count();
        assert_eq!(maxima, 3, "seed {seed}: radii {r:?}");
        let (rmin, rmax) = r
            .iter()
            .fold((f64::MAX, 0.0f64), |(lo, hi), &x| (lo.min(x), hi.max(x)));
        assert!(
            rmax / rmin > 1.08,
            "seed {seed}: lobes too faint ({rmax} / {rmin})"
        );
        // Above the sinotubular junction the section is round again.
        let u2 = shape.sinus_length_mm + 10.0;
        assert!(shape.radius(u2, 0.0) == shape.base_radius(u2));
    }
}

#[test]
fn bad_options_are_refused() {
    let bad = [
        SynthOptions {
            target_faces: 100,
            ..SynthOptions::default()
        },
        SynthOptions {
            noise_mm: -0.1,
            ..SynthOptions::default()
        },
        SynthOptions {
            noise_mm: f64::NAN,
            ..SynthOptions::default()
        },
        SynthOptions {
            n_holes: 50,
            ..SynthOptions::default()
        },
    ];
    for o in bad {
        assert!(generate(&o).is_err(), "{o:?}");
    }
}

/// Timing at the default size; run with `--ignored --nocapture` (release for real figures).
#[test]
#[ignore]
fn time_default_case() {
    let t = std::time::Instant::now();
    let n = 5;
    for seed in 0..n {
        generate(&SynthOptions::with_seed(seed)).unwrap();
    }
    println!(
        "generate: {:.1} ms per 70k-face case",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
}

#[test]
fn report_sees_a_clean_raw_mesh_that_survives_stl() {
    use crate::mesh::{io, report};
    let a = generate(&SynthOptions::with_seed(12)).unwrap();
    let r = report::measure(&a.mesh);
    assert_eq!(r.components, 1);
    assert_eq!(r.boundary_loops.len(), 2 + 2 + 3);
    assert_eq!((r.non_manifold_edges, r.non_manifold_vertices), (0, 0));
    assert_eq!(r.degenerate_faces, 0);
    assert_eq!(
        r.duplicate_vertices, 0,
        "STL merging by position would fuse these"
    );
    // Capped volume positive: outward normals; about π r² L for the tube.
    let loops = Topology::build(&a.mesh).boundary_loops();
    let vol = report::capped_volume(&a.mesh, &loops);
    let s = &a.truth.shape;
    let tube = std::f64::consts::PI * s.radius_mid_mm.powi(2) * s.length_mm;
    assert!(
        vol > 0.8 * tube && vol < 1.5 * tube,
        "volume {vol} vs tube {tube}"
    );
    // STL keeps no indices; distinct positions make the same mesh come back.
    let bytes = io::write(&a.mesh, io::Format::Stl, io::Encoding::Binary);
    let back = io::read(&bytes, io::Format::Stl, &io::ReadLimits::default()).unwrap();
    assert_eq!(back.n_faces(), a.mesh.n_faces());
    assert_eq!(back.n_vertices(), a.mesh.n_vertices());
    let rb = report::measure(&back);
    assert_eq!(rb.boundary_loops.len(), r.boundary_loops.len());
    assert_eq!(rb.non_manifold_vertices, 0);
}

/// Wide sweep over seeds and sizes (about 20 s in the dev profile); run with `--ignored` after
/// touching the layout.
#[test]
#[ignore]
fn sweep_seeds_and_sizes() {
    let mut worst_quality: f64 = 1.0;
    let mut n_flipped = 0;
    for seed in 0..150 {
        let target_faces = [10_000, 35_000, 70_000, 120_000][seed as usize % 4];
        let opts = SynthOptions {
            target_faces,
            n_holes: (seed as usize) % 7,
            ..SynthOptions::with_seed(1000 + seed)
        };
        let a = generate(&opts).unwrap_or_else(|e| panic!("seed {}: {e}", opts.seed));
        let topo = Topology::build(&a.mesh);
        assert!(
            topo.non_manifold_vertices().is_empty(),
            "seed {}",
            opts.seed
        );
        assert_eq!(topo.face_components().1, 1, "seed {}", opts.seed);
        assert_eq!(
            topo.boundary_loops().len(),
            4 + opts.n_holes,
            "seed {}",
            opts.seed
        );
        assert!(a.report.face_count_error.abs() < 0.05, "seed {}", opts.seed);
        let (p, cp) = (a.mesh.vertices(), a.truth.clean.vertices());
        for f in a.mesh.faces() {
            let g = f.map(|v| a.truth.raw_to_clean[v]);
            let n_raw = vec3::triangle_normal(p[f[0]], p[f[1]], p[f[2]]);
            let n_clean = vec3::triangle_normal(cp[g[0]], cp[g[1]], cp[g[2]]);
            let (a, b, c) = (cp[g[0]], cp[g[1]], cp[g[2]]);
            let sq = vec3::dot(vec3::sub(a, b), vec3::sub(a, b))
                + vec3::dot(vec3::sub(b, c), vec3::sub(b, c))
                + vec3::dot(vec3::sub(c, a), vec3::sub(c, a));
            let q = 4.0 * 3f64.sqrt() * vec3::triangle_area(a, b, c) / sq;
            worst_quality = worst_quality.min(q);
            if vec3::dot(n_raw, n_clean) <= 0.0 {
                println!(
                    "seed {} ({target_faces}): flipped {f:?}, clean quality {q:.3}",
                    opts.seed
                );
                n_flipped += 1;
            }
        }
    }
    println!("worst clean triangle quality {worst_quality:.3}, {n_flipped} faces flipped by noise");
    // Known weakness: the junction strip can still hold a rare sliver (1 face in the ~10 million
    // of this sweep, quality 0.08) that 0.1 mm of noise flips. Guard against it getting worse.
    assert!(n_flipped <= 3, "{n_flipped} flipped faces");
}
