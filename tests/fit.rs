//! Fitting raw scans end to end (issue 5): leave-one-out on synthetic seeds 1..6 against the
//! model's generalization error, and figures (printed, `--nocapture`) on the real meshes.
//!
//! `cargo test --test fit -- --nocapture` prints every figure.

use std::path::PathBuf;
use std::time::Instant;

use aorta_ssm::mesh::align::Similarity;
use aorta_ssm::mesh::closest::{DistanceStats, MeshLocator, distance_stats};
use aorta_ssm::mesh::io::{self, Format, ReadLimits};
use aorta_ssm::mesh::{Mesh, Point3};
use aorta_ssm::preprocess::{PreprocessOptions, Preprocessed, Reference, Stage, preprocess};
use aorta_ssm::spline::surface::grid_mesh_from_points;
use aorta_ssm::ssm::evaluate::{EvaluateOptions, evaluate};
use aorta_ssm::ssm::fit::{FitOptions, fit};
use aorta_ssm::ssm::model::ShapeModel;
use aorta_ssm::ssm::pca::Weighting;
use aorta_ssm::ssm::pca::pca;
use aorta_ssm::synth::{self, CorruptOptions, SynthOptions};

/// Landmarks per direction: the training default.
const L: usize = 51;

fn data_dir() -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/aorta");
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("skipping: no test meshes at {}", dir.display());
        None
    }
}

/// What `ssm::train::train` does with method `none`: the reference (first mesh) preprocessed on
/// its own, every other mesh aligned to it; returns the preprocessed shapes.
fn preprocess_all(meshes: &[Mesh]) -> Vec<Preprocessed> {
    let opts = PreprocessOptions::default();
    let first = preprocess(&meshes[0], None, &opts, &mut |_, _| true).expect("reference");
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
    let mut out = vec![first];
    for (i, m) in meshes.iter().enumerate().skip(1) {
        let p = preprocess(m, Some(&reference), &opts, &mut |_, _| true)
            .unwrap_or_else(|e| panic!("mesh {i}: {e}"));
        out.push(p);
    }
    out
}

/// The figures of one leave-one-out fit.
struct Loo {
    /// Fitted surface -> the left-out shape's clean preprocessed surface.
    to_clean: DistanceStats,
    /// The pure model fit (before the refinement) -> the same surface.
    model_to_clean: DistanceStats,
    /// Mean landmark distance of the left-out shape's leave-one-out reconstruction (mm), at
    /// the model's number of modes (`ssm::evaluate`, landmark to surface, what a trained model reports).
    generalization: f64,
    modes: usize,
    seconds: f64,
}

/// Trains a model (method none) on all shapes but the last, corrupts the last raw mesh the
/// issue's way (moved to a far pose), fits, and measures against the last shape's clean
/// preprocessed surface, mapped back to the raw frame by its preprocessing transform.
fn leave_last_out(raw: &[Mesh], scan: &Mesh, name: &str) -> Loo {
    let pre = preprocess_all(raw);
    let shapes: Vec<Vec<Point3>> = pre.iter().map(|p| p.surface.sample_grid(L, L)).collect();
    let n = shapes.len();
    let model = ShapeModel::from_pca(&pca(&shapes[..n - 1], None).unwrap(), [L, L]).unwrap();
    let modes = model.n_modes();
    let surfaces: Vec<_> = pre.iter().map(|p| p.surface.clone()).collect();
    let options = EvaluateOptions {
        specificity_samples: 4,
        ..Default::default()
    };
    let g = evaluate(&surfaces, &shapes, [L, L], Weighting::Uniform, &options).unwrap();
    let generalization = g
        .generalization
        .iter()
        .find(|m| m.modes == modes)
        .map(|m| m.value)
        .expect("generalization at the model's mode count");

    // The left-out shape's preprocessed surface, in its raw frame (the transform took the
    // decimated mesh, still in the raw frame, to the aligned frame).
    let last = &pre[n - 1];
    let back = last.report.transform.inverse();
    let dense = last.surface.sample_grid(2 * L, 2 * L);
    let clean = grid_mesh_from_points(back.apply_all(&dense), 2 * L, 2 * L).unwrap();

    // A pose far from the training frame: rotated about x by 0.5 rad and moved.
    let (s, c) = 0.5f64.sin_cos();
    let pose = Similarity {
        rotation: [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]],
        translation: [40.0, -25.0, 10.0],
        scale: 1.0,
    };
    let scan = pose.apply_mesh(scan);
    let clean_loc = MeshLocator::new(&pose.apply_mesh(&clean));

    let t = Instant::now();
    let fitted = fit(&model, &scan, &FitOptions::default()).unwrap();
    let seconds = t.elapsed().as_secs_f64();
    let to_clean = distance_stats(&fitted.points, &clean_loc);
    let model_to_clean = distance_stats(&fitted.model_points, &clean_loc);
    let r = &fitted.report;
    eprintln!(
        "{name}: fitted->clean rms {:.3} p95 {:.3} max {:.3} mm; model-only rms {:.3}; \
         generalization at {modes} modes {generalization:.3} mm (ratio {:.2}); \
         fit->scan rms {:.3} p95 {:.3} within 1 mm {:.3}; scan->fit rms {:.3} p95 {:.3} within \
         1 mm {:.3}; scale {:.4}; start {} of {:?}; {} iterations (converged {}); {seconds:.2} s",
        to_clean.rms,
        to_clean.p95,
        to_clean.max,
        model_to_clean.rms,
        to_clean.rms / generalization,
        r.fit_to_scan.rms,
        r.fit_to_scan.p95,
        r.fit_to_scan.within_1mm,
        r.scan_to_fit.rms,
        r.scan_to_fit.p95,
        r.scan_to_fit.within_1mm,
        r.pose.scale,
        r.chosen_start,
        r.start_scores
            .iter()
            .map(|s| (s * 100.0).round() / 100.0)
            .collect::<Vec<_>>(),
        r.iterations,
        r.converged,
    );
    Loo {
        to_clean,
        model_to_clean,
        generalization,
        modes,
        seconds,
    }
}

fn issue_corruption(seed: u64) -> CorruptOptions {
    CorruptOptions {
        seed,
        drop_share: 0.15,
        n_patches: 4,
        noise_mm: 0.3,
        cut_end: true,
        ..Default::default()
    }
}

/// Issue 5: train on seeds 1..5, corrupt seed 6's raw mesh (15 % of the surface dropped in
/// patches, 0.3 mm noise, one end cut unevenly), fit; the fitted surface's RMS distance to
/// seed 6's clean preprocessed surface is within 1.5 times the generalization error at the
/// model's number of modes.
#[test]
fn leave_one_out_on_synthetic_seeds_1_to_6() {
    let raw: Vec<Mesh> = (1..=6)
        .map(|seed| {
            synth::generate(&SynthOptions {
                target_faces: 30_000,
                ..SynthOptions::with_seed(seed)
            })
            .expect("synthetic aorta")
            .mesh
        })
        .collect();
    let scan = synth::corrupt(&raw[5], &issue_corruption(6)).unwrap();
    let loo = leave_last_out(&raw, &scan, "synth LOO seeds 1..5 -> 6");
    assert!(
        loo.to_clean.rms <= 1.5 * loo.generalization,
        "fitted RMS {:.3} mm vs 1.5 x generalization {:.3} mm at {} modes",
        loo.to_clean.rms,
        1.5 * loo.generalization,
        loo.modes
    );
    assert!(loo.model_to_clean.rms <= 1.5 * loo.generalization);
    assert!(loo.to_clean.p95 < 1.5, "p95 {}", loo.to_clean.p95);
    assert!(loo.seconds.is_finite());
}

fn read(dir: &std::path::Path, name: &str, format: Format) -> Mesh {
    let bytes = std::fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    io::read(&bytes, format, &ReadLimits::default()).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// SynthAorta (real-derived population): train on cases 1..5, fit case 6 corrupted the issue's
/// way; figures printed, and the same bound as the synthetic cohort. Then the real single
/// subjects against that model, printed: their anatomy differs (root and branches, or the
/// abdominal aorta), so only the figures are reported.
#[test]
fn real_meshes_are_fitted_and_reported() {
    let Some(dir) = data_dir() else { return };
    let raw: Vec<Mesh> = (1..=6)
        .map(|k| {
            read(
                &dir,
                &format!("synthaorta/synthaorta_case{k:03}.obj"),
                Format::Obj,
            )
        })
        .collect();
    let scan = synth::corrupt(&raw[5], &issue_corruption(6)).unwrap();
    let loo = leave_last_out(&raw, &scan, "SynthAorta LOO cases 1..5 -> 6");
    assert!(
        loo.to_clean.rms <= 1.5 * loo.generalization,
        "SynthAorta: fitted RMS {:.3} mm vs 1.5 x generalization {:.3} mm",
        loo.to_clean.rms,
        1.5 * loo.generalization
    );

    let pre = preprocess_all(&raw[..5]);
    let shapes: Vec<Vec<Point3>> = pre.iter().map(|p| p.surface.sample_grid(L, L)).collect();
    let model = ShapeModel::from_pca(&pca(&shapes, None).unwrap(), [L, L]).unwrap();
    for (name, format) in [
        ("aorta_lib/V2_aorta.stl", Format::Stl),
        ("med_lib/aorta.stl", Format::Stl),
        ("vmtk/aorta-surface-open-ends.stl", Format::Stl),
    ] {
        let mesh = read(&dir, name, format);
        let t = Instant::now();
        match fit(&model, &mesh, &FitOptions::default()) {
            Ok(f) => {
                let r = &f.report;
                eprintln!(
                    "{name} vs SynthAorta 5-shape model: fit->scan rms {:.3} p95 {:.3} within 1 mm \
                     {:.3}; scan->fit rms {:.3} p95 {:.3} within 1 mm {:.3}; scale {:.3}; \
                     {} iterations; {:.2} s",
                    r.fit_to_scan.rms,
                    r.fit_to_scan.p95,
                    r.fit_to_scan.within_1mm,
                    r.scan_to_fit.rms,
                    r.scan_to_fit.p95,
                    r.scan_to_fit.within_1mm,
                    r.pose.scale,
                    r.iterations,
                    t.elapsed().as_secs_f64()
                );
                assert!(r.fit_to_scan.rms.is_finite() && r.scan_to_fit.rms.is_finite());
            }
            Err(e) => eprintln!("{name}: no fit: {e}"),
        }
    }
}

/// The `fit` and `sample` commands end to end on a model trained here (method none) and
/// written with `export_native`; bad input fails with a message, not a panic.
#[test]
fn cli_fit_and_sample_write_their_outputs() {
    use aorta_ssm::export::native::export_native;
    use aorta_ssm::ssm::train::{CorrespondenceOptions, Method, TrainOptions, train};
    use std::process::Command;

    let meshes: Vec<Mesh> = (1..=4)
        .map(|seed| {
            synth::generate(&SynthOptions {
                target_faces: 20_000,
                ..SynthOptions::with_seed(seed)
            })
            .unwrap()
            .mesh
        })
        .collect();
    let options = TrainOptions {
        correspondence: CorrespondenceOptions {
            method: Method::None,
            landmarks: 31,
            ..CorrespondenceOptions::default()
        },
        ..TrainOptions::default()
    };
    let trained = train(&meshes[..3], &options, &|_, _| true).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let model_path = dir.path().join("model.aortassm");
    std::fs::write(
        &model_path,
        export_native(&trained.model, &serde_json::json!({})),
    )
    .unwrap();
    let scan = synth::corrupt(&meshes[3], &issue_corruption(4)).unwrap();
    let scan_path = dir.path().join("scan.stl");
    std::fs::write(
        &scan_path,
        io::write(&scan, Format::Stl, io::Encoding::Binary),
    )
    .unwrap();

    let bin = env!("CARGO_BIN_EXE_aorta-ssm");
    let run = |args: &[&std::ffi::OsStr]| Command::new(bin).args(args).output().unwrap();
    let os = |s: &str| std::ffi::OsString::from(s);
    let path = |p: &std::path::Path| p.as_os_str().to_owned();

    let fitted = dir.path().join("fitted.vtk");
    let report = dir.path().join("fit.json");
    let out = run(&[
        &os("fit"),
        &os("--model"),
        &path(&model_path),
        &os("--scan"),
        &path(&scan_path),
        &os("--out"),
        &path(&fitted),
        &os("--report"),
        &path(&report),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mesh = io::read(
        &std::fs::read(&fitted).unwrap(),
        Format::Vtk,
        &ReadLimits::default(),
    )
    .unwrap();
    // One seam: a trained model is a closed tube, its rows u = 0 and u = 1 one row of vertices.
    assert!(trained.model.is_closed_tube());
    let [nu, nv] = trained.model.grid;
    assert_eq!(mesh.n_vertices(), (nu - 1) * nv);
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    let rms = r["fit_to_scan"]["rms"].as_f64().unwrap();
    assert!(rms.is_finite() && rms < 3.0, "fit->scan rms {rms}");
    assert_eq!(
        r["coefficients"].as_array().unwrap().len(),
        trained.model.n_modes()
    );

    let inp = dir.path().join("fitted.inp");
    let out = run(&[
        &os("fit"),
        &os("--model"),
        &path(&model_path),
        &os("--scan"),
        &path(&scan_path),
        &os("--out"),
        &path(&inp),
        &os("--no-refine"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&inp).unwrap();
    assert!(text.contains("*NODE") && text.contains("TYPE=S4"));

    let one = dir.path().join("one.obj");
    let out = run(&[
        &os("sample"),
        &os("--model"),
        &path(&model_path),
        &os("--coefficients"),
        &os("1,-0.5"),
        &os("--out"),
        &path(&one),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let sampled = io::read(
        &std::fs::read(&one).unwrap(),
        Format::Obj,
        &ReadLimits::default(),
    )
    .unwrap();
    // A closed tube's mesh has one seam row (the model's `mesh` welds it, as the CLI does).
    let expected = trained
        .model
        .mesh(trained.model.sample(&[1.0, -0.5]).unwrap())
        .unwrap();
    assert_eq!(sampled.vertices(), expected.vertices());

    let many = dir.path().join("many");
    let out = run(&[
        &os("sample"),
        &os("--model"),
        &path(&model_path),
        &os("--count"),
        &os("3"),
        &os("--seed"),
        &os("5"),
        &os("--out"),
        &path(&many),
        &os("--format"),
        &os("ply"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for k in 0..3 {
        assert!(many.join(format!("sample_{k:04}.ply")).is_file());
    }
    let c: serde_json::Value =
        serde_json::from_slice(&std::fs::read(many.join("coefficients.json")).unwrap()).unwrap();
    assert_eq!(c["coefficients"].as_array().unwrap().len(), 3);

    // Bad input: a scan given as the model, too many coefficients, no coefficients at all.
    for args in [
        vec![
            os("fit"),
            os("--model"),
            path(&scan_path),
            os("--scan"),
            path(&scan_path),
            os("--out"),
            path(&fitted),
        ],
        vec![
            os("sample"),
            os("--model"),
            path(&model_path),
            os("--coefficients"),
            os("1,2,3,4,5,6,7"),
            os("--out"),
            path(&one),
        ],
        vec![
            os("sample"),
            os("--model"),
            path(&model_path),
            os("--out"),
            path(&one),
        ],
    ] {
        let refs: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
        let out = run(&refs);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && !err.contains("panicked"), "{err}");
    }
}
