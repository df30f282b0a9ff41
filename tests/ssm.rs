//! Issue 4's must-show clauses for the correspondence optimization and the SSM: on the six
//! synthetic aortas (seeds 1..6) and on the 20 SynthAorta cases of `../shared/data/aorta/`
//! (skipped with a reason when the folder is absent), DL decreases, generalization, specificity
//! and compactness at 1-3 modes are no worse after optimization (and better on at least two),
//! every D_i has a certified positive det J, the first two modes' share is printed; on
//! SynthAorta, whose shared vertex order gives the true correspondence, the optimized landmarks
//! are closer to it than the identity's; and training is the same with 1 and 2 threads.
//!
//! Each cohort is preprocessed once per test binary (`OnceLock`). The in-suite SynthAorta test
//! uses 8 cases and a reduced resolution; the default-option run on all 20 is ignored (slow in
//! the dev profile): `cargo test --test ssm -- --include-ignored --nocapture` prints every figure.

use std::path::PathBuf;
use std::sync::OnceLock;

use aorta_ssm::mesh::closest::MeshLocator;
use aorta_ssm::mesh::io::{self, Format, ReadLimits};
use aorta_ssm::mesh::vec3::dist;
use aorta_ssm::mesh::{Mesh, Point3};
use aorta_ssm::preprocess::{PreprocessOptions, Preprocessed, Reference, Stage, preprocess};
use aorta_ssm::spline::BSplineSurface;
use aorta_ssm::ssm::evaluate::{ModeValue, evaluate_reference};
use aorta_ssm::ssm::train::{
    CorrespondenceOptions, Method, ModelRun, build_model, evaluate_options,
};
use aorta_ssm::synth::{self, SynthOptions};
use rayon::prelude::*;

fn data_dir() -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/aorta");
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("skipping: no test meshes at {}", dir.display());
        None
    }
}

/// Preprocesses `meshes` against the first (which keeps its aligned mesh as the reference).
fn preprocess_all(meshes: &[Mesh]) -> Vec<Preprocessed> {
    let first = preprocess(
        &meshes[0],
        None,
        &PreprocessOptions::default(),
        &mut |_, _| true,
    )
    .expect("reference preprocesses");
    let reference = Reference {
        mesh: first
            .meshes
            .iter()
            .find(|(s, _)| *s == Stage::Aligned)
            .map(|(_, m)| m.clone())
            .expect("aligned mesh kept"),
        anchors: first.report.anchors,
        seed_point: first.report.seed_point,
    };
    let options = PreprocessOptions {
        keep_meshes: false,
        ..PreprocessOptions::default()
    };
    let rest: Vec<Preprocessed> = meshes[1..]
        .par_iter()
        .enumerate()
        .map(|(k, m)| {
            preprocess(m, Some(&reference), &options, &mut |_, _| true)
                .unwrap_or_else(|e| panic!("shape {}: {e}", k + 1))
        })
        .collect();
    let mut out = vec![first];
    out.extend(rest);
    out
}

/// The six synthetic aortas (seeds 1..6, 20,000 faces each), preprocessed once.
fn synth_cohort() -> &'static [BSplineSurface] {
    static COHORT: OnceLock<Vec<BSplineSurface>> = OnceLock::new();
    COHORT.get_or_init(|| {
        let meshes: Vec<Mesh> = (1..=6u64)
            .into_par_iter()
            .map(|seed| {
                synth::generate(&SynthOptions {
                    target_faces: 20_000,
                    ..SynthOptions::with_seed(seed)
                })
                .expect("synth")
                .mesh
            })
            .collect();
        preprocess_all(&meshes)
            .into_iter()
            .map(|p| p.surface)
            .collect()
    })
}

/// The SynthAorta cases (raw meshes in their shared vertex order) and their preprocessing.
struct SynthAorta {
    raw: Vec<Mesh>,
    pre: Vec<Preprocessed>,
}

fn synthaorta() -> Option<&'static SynthAorta> {
    static CASES: OnceLock<Option<SynthAorta>> = OnceLock::new();
    CASES
        .get_or_init(|| {
            let dir = data_dir()?.join("synthaorta");
            let raw: Vec<Mesh> = (1..=20)
                .map(|k| {
                    let name = dir.join(format!("synthaorta_case{k:03}.obj"));
                    let bytes = std::fs::read(&name).unwrap_or_else(|e| panic!("{name:?}: {e}"));
                    io::read(&bytes, Format::Obj, &ReadLimits::default())
                        .unwrap_or_else(|e| panic!("{name:?}: {e}"))
                })
                .collect();
            let pre = preprocess_all(&raw);
            Some(SynthAorta { raw, pre })
        })
        .as_ref()
}

fn at(curve: &[ModeValue], modes: usize) -> ModeValue {
    *curve
        .iter()
        .find(|p| p.modes == modes)
        .unwrap_or_else(|| panic!("no value at {modes} modes"))
}

/// Prints the must-show figures of a run and checks its clauses. "No worse" is exact for
/// generalization and compactness (deterministic); specificity is a sampled estimate, so it
/// may exceed the initial value by at most one standard error of the difference.
fn check_must_show(name: &str, run: &ModelRun) {
    let d = &run.description_length;
    let ev = run.model.explained_variance();
    let e = &run.evaluation;
    println!(
        "{name}: DL {:.3} -> {:.3} ({:+.1} %) in {} iterations ({:?}); min det J {:?}; first two \
         modes {:.1} % of the variance",
        d.initial,
        d.final_,
        100.0 * (d.final_ - d.initial) / d.initial,
        d.iterations,
        run.correspondence.status,
        run.min_jacobian
            .iter()
            .map(|j| (j * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>(),
        100.0 * (ev[0] + ev.get(1).copied().unwrap_or(0.0))
    );
    let measures = [
        (
            "generalization mm",
            &e.initial.generalization,
            &e.optimized.generalization,
            false,
        ),
        (
            "specificity mm",
            &e.initial.specificity,
            &e.optimized.specificity,
            true,
        ),
        (
            "compactness mm^2",
            &e.initial.compactness,
            &e.optimized.compactness,
            false,
        ),
    ];
    let mut better = 0;
    let mut worse = Vec::new();
    for (what, a, b, sampled) in measures {
        let row: Vec<String> = (1..=3)
            .map(|m| {
                let (x, y) = (at(a, m), at(b, m));
                format!(
                    "{m}: {:.4} +- {:.4} -> {:.4} +- {:.4}",
                    x.value, x.std_error, y.value, y.std_error
                )
            })
            .collect();
        println!("  {what}: {}", row.join(", "));
        for m in 1..=3 {
            let (x, y) = (at(a, m), at(b, m));
            let slack = if sampled {
                x.std_error.hypot(y.std_error)
            } else {
                1e-9 * x.value
            };
            if y.value > x.value + slack {
                worse.push(format!("{what} at {m} modes: {} -> {}", x.value, y.value));
            }
        }
        if (1..=3).all(|m| at(b, m).value < at(a, m).value) {
            better += 1;
        }
    }
    assert!(
        worse.is_empty(),
        "{name}: worse after optimization: {worse:?}"
    );
    assert!(
        d.final_ < d.initial,
        "{name}: DL {} -> {}",
        d.initial,
        d.final_
    );
    assert_eq!(d.history.len(), d.iterations + 1);
    assert!(
        run.min_jacobian.iter().all(|&j| j > 0.0),
        "{name}: min det J {:?}",
        run.min_jacobian
    );
    assert!(
        better >= 2,
        "{name}: only {better} of the three measures improved at 1-3 modes"
    );
}

#[test]
fn mdl_on_the_synthetic_cohort_lowers_dl_and_improves_the_model() {
    let surfaces = synth_cohort().to_vec();
    let t = std::time::Instant::now();
    let run =
        build_model(surfaces, 0, &CorrespondenceOptions::default(), &|_, _| true).expect("build");
    println!(
        "synthetic cohort (6 shapes): built in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    check_must_show("synthetic cohort", &run);
    matches_the_reference_evaluation("synthetic cohort", &run, &CorrespondenceOptions::default());
}

/// The fast evaluation `run` holds equals the direct computation (`evaluate_reference`: a
/// fresh PCA per left-out shape, global projections) to 1e-9 mm, for the identity and the
/// optimized landmarks, with the options training used.
fn matches_the_reference_evaluation(name: &str, run: &ModelRun, options: &CorrespondenceOptions) {
    let grid = [options.landmarks, options.landmarks];
    let eo = evaluate_options(grid);
    for (side, lm, fast) in [
        ("initial", &run.initial_landmarks, &run.evaluation.initial),
        ("optimized", &run.landmarks, &run.evaluation.optimized),
    ] {
        let t = std::time::Instant::now();
        let slow = evaluate_reference(&run.surfaces, lm, grid, options.weighting, &eo)
            .expect("reference evaluation");
        let mut worst: f64 = 0.0;
        for (ca, cb) in [
            (&fast.generalization, &slow.generalization),
            (&fast.specificity, &slow.specificity),
            (&fast.compactness, &slow.compactness),
        ] {
            assert_eq!(ca.len(), cb.len(), "{name} {side}");
            for (x, y) in ca.iter().zip(cb) {
                assert_eq!(x.modes, y.modes);
                worst = worst
                    .max((x.value - y.value).abs())
                    .max((x.std_error - y.std_error).abs());
            }
        }
        println!(
            "{name}, {side}: fast evaluation vs reference ({:.1} s): largest difference {worst:.2e}",
            t.elapsed().as_secs_f64()
        );
        assert!(
            worst <= 1e-9,
            "{name} {side}: {worst:e}\n{fast:?}\n{slow:?}"
        );
    }
}

/// Distance (mm, in the aligned frame) from each landmark of every non-reference shape to its
/// true correspondent: the reference's landmark located on the reference's raw mesh (face and
/// barycentric coordinates, after undoing its alignment), carried to shape i's raw mesh by the
/// shared vertex order, and aligned with shape i's transform. Mean over landmarks and shapes.
fn true_correspondence_error(
    cases: &SynthAorta,
    landmarks: &[Vec<Point3>],
    reference: usize,
) -> f64 {
    let pre = &cases.pre;
    let back = pre[reference].report.transform.inverse();
    let locator = MeshLocator::new(&cases.raw[reference]);
    let located: Vec<_> = landmarks[reference]
        .iter()
        .map(|&p| locator.closest(back.apply(p)))
        .collect();
    let mut sum = 0.0;
    let mut count = 0usize;
    for (i, lm) in landmarks.iter().enumerate() {
        if i == reference {
            continue;
        }
        let v = cases.raw[i].vertices();
        let f = cases.raw[i].faces();
        let t = &pre[i].report.transform;
        for (x, c) in lm.iter().zip(&located) {
            let tri = f[c.face];
            let mut q = [0.0; 3];
            for k in 0..3 {
                for d in 0..3 {
                    q[d] += c.bary[k] * v[tri[k]][d];
                }
            }
            sum += dist(*x, t.apply(q));
            count += 1;
        }
    }
    sum / count as f64
}

/// The must-show clauses and the distance to the true correspondence on the first `n`
/// SynthAorta cases with `options`.
fn synthaorta_run(n: usize, options: &CorrespondenceOptions) {
    let Some(cases) = synthaorta() else {
        return;
    };
    let surfaces: Vec<BSplineSurface> = cases.pre[..n].iter().map(|p| p.surface.clone()).collect();
    let t = std::time::Instant::now();
    let run = build_model(surfaces, 0, options, &|_, _| true).expect("build");
    let name = format!(
        "SynthAorta ({n} shapes, {0} x {0} landmarks, {1} x {1} D_i)",
        options.landmarks, options.reparam_control
    );
    println!("{name}: built in {:.1} s", t.elapsed().as_secs_f64());
    let e0 = true_correspondence_error(cases, &run.initial_landmarks, 0);
    let e1 = true_correspondence_error(cases, &run.landmarks, 0);
    println!(
        "{name}: mean distance to the true correspondent: identity {e0:.3} mm, optimized \
         {e1:.3} mm ({:+.1} %)",
        100.0 * (e1 - e0) / e0
    );
    check_must_show(&name, &run);
    if n <= 8 {
        matches_the_reference_evaluation(&name, &run, options);
    }
    assert!(e1 < e0, "optimized {e1} mm vs identity {e0} mm");
}

#[test]
fn mdl_on_synthaorta_moves_landmarks_towards_the_true_correspondence() {
    let options = CorrespondenceOptions {
        landmarks: 21,
        reparam_control: 8,
        max_iterations: 60,
        ..Default::default()
    };
    synthaorta_run(8, &options);
}

/// All 20 cases with the default options (51 x 51 landmarks, 12 x 12 D_i, 200 iterations).
#[test]
#[ignore = "about 6 minutes in the dev profile on the shared 2-core machine; figures in BENCHMARKS.md"]
fn mdl_on_all_20_synthaorta_cases_with_default_options() {
    synthaorta_run(20, &CorrespondenceOptions::default());
}

#[test]
fn training_is_the_same_with_one_and_two_threads() {
    let surfaces = synth_cohort().to_vec();
    let options = CorrespondenceOptions {
        method: Method::Mdl,
        landmarks: 21,
        reparam_control: 8,
        max_iterations: 25,
        ..Default::default()
    };
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool")
            .install(|| build_model(surfaces.clone(), 0, &options, &|_, _| true))
            .expect("build")
    };
    let (a, b) = (run(1), run(2));
    assert!(a.description_length.iterations > 0);
    assert_eq!(
        a.description_length.history.len(),
        b.description_length.history.len()
    );
    let close = |x: f64, y: f64| (x - y).abs() <= 1e-9 * (1.0 + x.abs());
    for (x, y) in a
        .description_length
        .history
        .iter()
        .zip(&b.description_length.history)
    {
        assert!(close(*x, *y), "DL {x} vs {y}");
    }
    for (p, q) in a.model.mean.iter().zip(&b.model.mean) {
        assert!((0..3).all(|d| close(p[d], q[d])));
    }
    for (p, q) in a.model.eigenvalues.iter().zip(&b.model.eigenvalues) {
        assert!(close(*p, *q));
    }
    for (ma, mb) in a.model.modes.iter().zip(&b.model.modes) {
        for (p, q) in ma.iter().zip(mb) {
            assert!((0..3).all(|d| close(p[d], q[d])));
        }
    }
    for (ra, rb) in a.reparams.iter().zip(&b.reparams) {
        for (p, q) in ra.coefficients().iter().zip(rb.coefficients()) {
            assert!(close(p[0], q[0]) && close(p[1], q[1]));
        }
    }
    assert_eq!(a.evaluation, b.evaluation);
    println!(
        "1 and 2 threads: {} iterations, bitwise equal model: {}",
        a.description_length.iterations,
        a.model == b.model
    );
}
