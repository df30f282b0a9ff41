//! The whole SPEC 1.2 chain with no manual step: synthetic raw aortas (thresholds of issue 3),
//! the real meshes of `../shared/data/aorta/` (figures printed), and bad input that must fail
//! with a `PreprocessError` rather than a panic or a wrong surface.
//!
//! Fast set (dev profile): `cargo test --test preprocess`. The full-size sweep of seeds 2..6 is
//! `#[ignore]`d: `cargo test --release --test preprocess -- --ignored --nocapture`.

use std::path::PathBuf;
use std::time::Instant;

use aorta_ssm::mesh::io::{self, Format, ReadLimits};
use aorta_ssm::mesh::{Mesh, Topology};
use aorta_ssm::preprocess::{PreprocessError, PreprocessOptions, Preprocessed, Stage, preprocess};
use aorta_ssm::synth::{self, SynthOptions};

fn data_dir() -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/aorta");
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("skipping: no test meshes at {}", dir.display());
        None
    }
}

fn run(mesh: &Mesh) -> Result<Preprocessed, PreprocessError> {
    preprocess(mesh, None, &PreprocessOptions::default(), &mut |_, _| true)
}

/// One line of figures per case: loops after filling, flips, fit distances, stage times.
fn figures(name: &str, p: &Preprocessed, seconds: f64) -> usize {
    let filled_loops = p
        .meshes
        .iter()
        .find(|(s, _)| *s == Stage::Filled)
        .map(|(_, m)| Topology::build(m).boundary_loops().len())
        .unwrap_or(usize::MAX);
    let stages: Vec<String> = p
        .stages
        .iter()
        .map(|s| format!("{} {:.3}s", s.name, s.seconds))
        .collect();
    let r = &p.report;
    eprintln!(
        "{name}: {seconds:.2} s; caps opened {}; filled loops {filled_loops}; holes filled {} \
         ({} stumps); flipped {}; surface->mesh rms {:.4} max {:.4} mm; mesh->surface rms {:.4} \
         max {:.4} mm; stretch {:?} after {} iterations, {:.4} -> {:.4}; [{}]",
        r.holes.caps.opened,
        r.holes.holes.len(),
        r.holes
            .holes
            .iter()
            .filter(|h| h.kind == aorta_ssm::mesh::holes::HoleKind::Stump)
            .count(),
        r.param.flipped_triangles,
        r.surface_to_mesh.rms,
        r.surface_to_mesh.max,
        r.mesh_to_surface.rms,
        r.mesh_to_surface.max,
        r.param.stretch.status,
        r.param.stretch.iterations,
        r.param.stretch.history[0],
        r.param.stretch.stretch,
        stages.join(", ")
    );
    filled_loops
}

/// The stretch report describes the returned parametrization: its value is the lowest of the
/// history (the kept iterate), the iterates up to it decrease, and when the loop stopped because
/// E rose, the rejected iterate is the last entry and is higher.
fn check_stretch_report(name: &str, p: &Preprocessed) {
    use aorta_ssm::param::StretchStatus;
    let s = &p.report.param.stretch;
    assert_eq!(s.stretch, s.history[s.best_iteration], "{name}: {s:?}");
    assert!(s.history.iter().all(|&e| e >= s.stretch), "{name}: {s:?}");
    assert!(
        s.history[..=s.best_iteration]
            .windows(2)
            .all(|w| w[1] <= w[0]),
        "{name}: {s:?}"
    );
    if s.status == StretchStatus::Increased {
        assert_eq!(s.best_iteration + 2, s.history.len(), "{name}: {s:?}");
        assert!(s.history.last().unwrap() > &s.stretch, "{name}: {s:?}");
        assert!(
            s.stretch < s.history[0] || s.best_iteration == 0,
            "{name}: {s:?}"
        );
    }
}

fn synthetic(seed: u64, faces: usize) {
    let aorta = synth::generate(&SynthOptions {
        seed,
        target_faces: faces,
        ..SynthOptions::default()
    })
    .expect("synthetic aorta");
    let t = Instant::now();
    let p = run(&aorta.mesh).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
    let loops = figures(
        &format!("synth seed {seed} ({faces} faces)"),
        &p,
        t.elapsed().as_secs_f64(),
    );
    assert_eq!(loops, 2, "seed {seed}: boundary loops after filling");
    check_stretch_report(&format!("seed {seed}"), &p);
    assert_eq!(p.report.param.flipped_triangles, 0, "seed {seed}: flips");
    assert!(
        p.report.surface_to_mesh.rms < 0.1,
        "seed {seed}: fit rms {}",
        p.report.surface_to_mesh.rms
    );
    assert!(
        p.report.surface_to_mesh.max < 0.5,
        "seed {seed}: fit max {}",
        p.report.surface_to_mesh.max
    );
}

#[test]
fn synthetic_seed1_full_size() {
    synthetic(1, 70_000);
}

#[test]
fn synthetic_seeds_2_to_6_reduced() {
    for seed in 2..=6 {
        synthetic(seed, 30_000);
    }
}

/// Full size for every seed; slow in the dev profile.
/// `cargo test --release --test preprocess -- --ignored --nocapture`
#[test]
#[ignore]
fn synthetic_seeds_2_to_6_full_size() {
    for seed in 2..=6 {
        synthetic(seed, 70_000);
    }
}

/// r3: at 20,000 faces (the scale workload's cohort) these seeds' oblique distal ends reach
/// farther below the centerline's last cross-section than the 5 % fraction, so the top plane
/// crossed the end loop itself and trimming failed ("the top end is 0 boundary loops").
#[test]
fn r3_oblique_ends_at_20k_faces_trim_clean() {
    for seed in [10, 73, 76] {
        synthetic(seed, 20_000);
    }
}

/// One seed through the whole chain, or the reason it failed; figures for the sweep.
fn sweep_case(seed: u64, faces: usize) -> Result<(f64, f64), String> {
    let aorta = synth::generate(&SynthOptions {
        seed,
        target_faces: faces,
        ..SynthOptions::default()
    })
    .map_err(|e| format!("synth: {e}"))?;
    let options = PreprocessOptions {
        keep_meshes: false,
        ..PreprocessOptions::default()
    };
    let p = preprocess(&aorta.mesh, None, &options, &mut |_, _| true).map_err(|e| e.to_string())?;
    let r = &p.report;
    if r.param.flipped_triangles != 0 {
        return Err(format!("{} flipped triangles", r.param.flipped_triangles));
    }
    if r.surface_to_mesh.rms >= 0.1 || r.surface_to_mesh.max >= 0.5 {
        return Err(format!(
            "fit rms {:.4} max {:.4} mm",
            r.surface_to_mesh.rms, r.surface_to_mesh.max
        ));
    }
    Ok((r.surface_to_mesh.rms, r.surface_to_mesh.max))
}

/// Many seeds at two sizes: every one must go through with no flips and the fit bounds (the
/// two loops after filling are checked by `fill_holes` and the decimated mesh's end loops).
/// Release, minutes: `cargo test --release --test preprocess sweep -- --ignored --nocapture`;
/// `AORTA_SSM_SWEEP="20000:1-120,70000:1-40"` overrides the default seeds.
#[test]
#[ignore]
fn sweep_many_seeds() {
    use rayon::prelude::*;
    let spec = std::env::var("AORTA_SSM_SWEEP").unwrap_or_else(|_| "20000:1-120,70000:1-40".into());
    let mut failures = Vec::new();
    for part in spec.split(',') {
        let (faces, range) = part.split_once(':').expect("FACES:FIRST-LAST");
        let faces: usize = faces.parse().expect("faces");
        let (a, b) = range.split_once('-').expect("FIRST-LAST");
        let seeds: Vec<u64> = (a.parse().expect("seed")..=b.parse().expect("seed")).collect();
        let t = Instant::now();
        type Case = (u64, Result<(f64, f64), String>);
        let results: Vec<Case> = seeds
            .par_iter()
            .map(|&seed| (seed, sweep_case(seed, faces)))
            .collect();
        let ok: Vec<(u64, (f64, f64))> = results
            .iter()
            .filter_map(|(s, r)| r.as_ref().ok().map(|x| (*s, *x)))
            .collect();
        let worst_rms = ok.iter().max_by(|a, b| a.1.0.total_cmp(&b.1.0));
        let worst_max = ok.iter().max_by(|a, b| a.1.1.total_cmp(&b.1.1));
        eprintln!(
            "{faces} faces, seeds {range}: {} of {} through in {:.0} s; worst rms {:?}, worst max {:?} (seed, (rms, max) mm)",
            ok.len(),
            seeds.len(),
            t.elapsed().as_secs_f64(),
            worst_rms,
            worst_max
        );
        for (seed, r) in &results {
            if let Err(e) = r {
                eprintln!("  seed {seed} at {faces} faces: {e}");
                failures.push(format!("seed {seed} at {faces} faces: {e}"));
            }
        }
    }
    assert!(failures.is_empty(), "failed: {failures:#?}");
}

fn real(dir: &std::path::Path, name: &str, format: Format) -> Result<(), String> {
    let bytes = std::fs::read(dir.join(name)).map_err(|e| format!("{name}: {e}"))?;
    let mesh = io::read(&bytes, format, &ReadLimits::default()).map_err(|e| format!("{e}"))?;
    let t = Instant::now();
    match run(&mesh) {
        Ok(p) => {
            let loops = figures(name, &p, t.elapsed().as_secs_f64());
            if loops != 2 {
                return Err(format!("{loops} loops after filling"));
            }
            if p.report.param.flipped_triangles != 0 {
                return Err(format!("{} flipped", p.report.param.flipped_triangles));
            }
            // Regression guard for the capped SynthAorta cases (issue 3): with the flat caps of
            // the ends and of the three arch vessels opened and the stubs cut, the fit is
            // 0.06-0.09 mm RMS, 0.46-0.85 mm max (it was 0.28-0.42, 4-6 mm with the stubs kept).
            let r = &p.report;
            if name.starts_with("synthaorta/")
                && (r.holes.caps.opened != 5
                    || r.surface_to_mesh.rms >= 0.15
                    || r.surface_to_mesh.max >= 1.5)
            {
                return Err(format!(
                    "{} caps opened, fit rms {:.3} max {:.3} mm",
                    r.holes.caps.opened, r.surface_to_mesh.rms, r.surface_to_mesh.max
                ));
            }
            Ok(())
        }
        Err(e) => {
            eprintln!(
                "{name}: FAILED after {:.2} s: {e}",
                t.elapsed().as_secs_f64()
            );
            Err(e.to_string())
        }
    }
}

/// Every real mesh must go through (two loops, no flips); the figures are printed.
#[test]
fn real_meshes_go_through() {
    let Some(dir) = data_dir() else { return };
    let mut cases = vec![
        ("aorta_lib/V2_aorta.stl".to_string(), Format::Stl),
        ("med_lib/aorta.stl".to_string(), Format::Stl),
        ("vmtk/aorta-surface-open-ends.stl".to_string(), Format::Stl),
    ];
    for k in 1..=20 {
        cases.push((format!("synthaorta/synthaorta_case{k:03}.obj"), Format::Obj));
    }
    let failures: Vec<String> = cases
        .iter()
        .filter_map(|(name, f)| real(&dir, name, *f).err().map(|e| format!("{name}: {e}")))
        .collect();
    assert!(failures.is_empty(), "failed: {failures:#?}");
}

/// A UV sphere (closed, no boundary), radius `r`, centred at `c`.
fn sphere(r: f64, c: [f64; 3], n: usize) -> (Vec<[f64; 3]>, Vec<[usize; 3]>) {
    let mut v = vec![[c[0], c[1], c[2] + r]];
    for i in 1..n {
        let th = std::f64::consts::PI * i as f64 / n as f64;
        for j in 0..2 * n {
            let ph = std::f64::consts::PI * j as f64 / n as f64;
            v.push([
                c[0] + r * th.sin() * ph.cos(),
                c[1] + r * th.sin() * ph.sin(),
                c[2] + r * th.cos(),
            ]);
        }
    }
    v.push([c[0], c[1], c[2] - r]);
    let m = 2 * n;
    let ring = |i: usize, j: usize| 1 + (i - 1) * m + j % m;
    let mut f = Vec::new();
    for j in 0..m {
        f.push([0, ring(1, j), ring(1, j + 1)]);
    }
    for i in 1..n - 1 {
        for j in 0..m {
            f.push([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)]);
            f.push([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]);
        }
    }
    let south = v.len() - 1;
    for j in 0..m {
        f.push([south, ring(n - 1, j + 1), ring(n - 1, j)]);
    }
    (v, f)
}

/// An open tube along z, radius `r`, length `len`, `n` around and `k` along.
fn tube(r: f64, len: f64, x0: f64, n: usize, k: usize) -> (Vec<[f64; 3]>, Vec<[usize; 3]>) {
    let mut v = Vec::new();
    for i in 0..=k {
        for j in 0..n {
            let ph = 2.0 * std::f64::consts::PI * j as f64 / n as f64;
            v.push([x0 + r * ph.cos(), r * ph.sin(), len * i as f64 / k as f64]);
        }
    }
    let id = |i: usize, j: usize| i * n + j % n;
    let mut f = Vec::new();
    for i in 0..k {
        for j in 0..n {
            f.push([id(i, j), id(i, j + 1), id(i + 1, j + 1)]);
            f.push([id(i, j), id(i + 1, j + 1), id(i + 1, j)]);
        }
    }
    (v, f)
}

fn expect_error(name: &str, v: Vec<[f64; 3]>, f: Vec<[usize; 3]>) -> PreprocessError {
    let mesh = Mesh::new(v, f).expect("valid mesh");
    match std::panic::catch_unwind(|| run(&mesh)) {
        Ok(Ok(p)) => panic!(
            "{name}: preprocessed into a surface (rms {}), expected an error",
            p.report.surface_to_mesh.rms
        ),
        Ok(Err(e)) => {
            eprintln!("{name}: {} ({e})", e.code());
            e
        }
        Err(_) => panic!("{name}: panicked instead of returning a PreprocessError"),
    }
}

/// A closed sphere has two extremities but no tube between them: its end caps (the geodesic
/// disks about the extremities) leave a band far shorter than its diameter.
#[test]
fn closed_sphere_is_refused() {
    let (v, f) = sphere(15.0, [0.0; 3], 40);
    assert_eq!(expect_error("sphere", v, f).code(), "not_a_tube");
}

#[test]
fn two_equal_components_are_refused() {
    let (mut v, mut f) = tube(12.0, 150.0, 0.0, 60, 120);
    let (v2, f2) = tube(12.0, 150.0, 60.0, 60, 120);
    let off = v.len();
    v.extend(v2);
    f.extend(f2.into_iter().map(|t| [t[0] + off, t[1] + off, t[2] + off]));
    assert_eq!(expect_error("two tubes", v, f).code(), "not_a_tube");
}

#[test]
fn flat_sheet_is_refused() {
    let n = 80;
    let mut v = Vec::new();
    for i in 0..=n {
        for j in 0..=n {
            v.push([i as f64, j as f64, 0.0]);
        }
    }
    let id = |i: usize, j: usize| i * (n + 1) + j;
    let mut f = Vec::new();
    for i in 0..n {
        for j in 0..n {
            f.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            f.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    assert_eq!(expect_error("flat sheet", v, f).code(), "not_a_tube");
}
