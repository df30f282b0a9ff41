//! Fits that cover the scan (issue 15): leave-one-out fits of a synthetic cohort of full-length
//! open tubes whose lengths differ by +-20 %. Each scan is the whole left-out tube (both ends
//! open, the model's ends), densely meshed and moved to a far pose; the model is a PCA of the
//! other tubes' landmark grids. Each fitted end must land within 3 mm of the scan's end, and the
//! whole-scan scan-to-fit RMS must stay within 1.5 times the model's generalization error.
//!
//! The second test does the same over the 20 SynthAorta cases (capped tubes with branch stubs):
//! each preprocessed whole length (trim fractions 0 and 1), a model of the other 19, the raw case
//! fitted in a far pose. There the bound holds on the aorta wall the model describes (the fit's
//! coverage by part); the lids and branch stubs no branchless model covers are reported with the
//! whole scan.
//!
//! Both run in about 30 s together in a debug build (the SynthAorta one is skipped where its
//! meshes are not in `../shared/data`):
//! `cargo test --test fit_coverage -- --nocapture --test-threads 1` (figures in BENCHMARKS.md,
//! "Fit coverage"). Both fit with `end_to_end` `auto` (the default),
//! which must turn the term on for these scans, the first with `end_trim: None` (the model's
//! shapes are untrimmed grids: its ends are the scan's end loops), the second with the
//! whole-length trim its training used; `AORTA_SSM_END_TO_END=0` switches the term off, for the
//! comparison.

use std::path::PathBuf;

use aorta_ssm::mesh::align::Similarity;
use aorta_ssm::mesh::io::{self, Format, ReadLimits};
use aorta_ssm::mesh::trim::TrimOptions;
use aorta_ssm::mesh::vec3::dist;
use aorta_ssm::mesh::{Mesh, Point3};
use aorta_ssm::preprocess::{PreprocessOptions, Reference, Stage, preprocess};
use aorta_ssm::spline::GridOrder;
use aorta_ssm::spline::fit::{FitOptions as SplineFit, fit_uniform_grid};
use aorta_ssm::ssm::evaluate::{EvaluateOptions, evaluate};
use aorta_ssm::ssm::fit::{EndToEnd, FitOptions, fit};
use aorta_ssm::ssm::model::{ShapeModel, weld_seam, welded_grid_faces};
use aorta_ssm::ssm::pca::{Weighting, pca};
use aorta_ssm::synth::{SynthOptions, TubeShape, generate};

const GRID: [usize; 2] = [33, 41];
const CASES: u64 = 10;

/// The trimming of a whole-length model: planes at the ends themselves (the first and last of
/// 256 cross-sections, a fraction of a mm inside an end loop or a cap's rim).
fn whole_length_trim() -> TrimOptions {
    TrimOptions {
        fractions: [0.0, 1.0],
        margin_mm: 0.0,
        sections: 256,
        ..TrimOptions::default()
    }
}

fn end_to_end() -> EndToEnd {
    if std::env::var("AORTA_SSM_END_TO_END").as_deref() == Ok("0") {
        EndToEnd::Off
    } else {
        EndToEnd::Auto
    }
}

fn far_pose() -> Similarity {
    let (s, c) = 0.4f64.sin_cos();
    Similarity {
        rotation: [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
        translation: [30.0, -20.0, 15.0],
        scale: 1.0,
    }
}

/// A tube's grid over `share` of the safe length between the cuts (u around, seam duplicated).
fn tube_grid(shape: &TubeShape, share: f64, [nu, nv]: [usize; 2]) -> Vec<Point3> {
    let lo = shape.root_cut.u_bounds().1 + 1.0;
    let hi = shape.distal_cut.u_bounds().0 - 1.0;
    let hi = lo + share * (hi - lo);
    (0..nu)
        .flat_map(|i| {
            let th = std::f64::consts::TAU * i as f64 / (nu - 1) as f64;
            (0..nv).map(move |j| shape.point(lo + (hi - lo) * j as f64 / (nv - 1) as f64, th))
        })
        .collect()
}

fn ring_centroid(points: &[Point3], [nu, nv]: [usize; 2], j: usize) -> Point3 {
    let mut c = [0.0; 3];
    for i in 0..nu - 1 {
        for d in 0..3 {
            c[d] += points[i * nv + j][d] / (nu - 1) as f64;
        }
    }
    c
}

#[test]
fn leave_one_out_fits_cover_full_length_tubes_of_varying_length() {
    // Lengths 0.8 .. 1.2 of a common 80 % of each tube's safe length: +-20 %.
    let shapes: Vec<TubeShape> = (1..=CASES)
        .map(|seed| {
            generate(&SynthOptions {
                target_faces: 10_000,
                ..SynthOptions::with_seed(seed)
            })
            .unwrap()
            .truth
            .shape
        })
        .collect();
    let share = |k: usize| 0.8 * (0.8 + 0.4 * k as f64 / (CASES - 1) as f64);
    let grids: Vec<Vec<Point3>> = shapes
        .iter()
        .enumerate()
        .map(|(k, s)| tube_grid(s, share(k), GRID))
        .collect();
    let surfaces: Vec<_> = grids
        .iter()
        .map(|x| {
            fit_uniform_grid(x, GRID, GridOrder::USlowest, &SplineFit::default())
                .unwrap()
                .0
        })
        .collect();
    let g = evaluate(
        &surfaces,
        &grids,
        GRID,
        Weighting::Uniform,
        &EvaluateOptions {
            specificity_samples: 4,
            ..Default::default()
        },
    )
    .unwrap();
    let pose = far_pose();
    eprintln!(
        "| case | length | fitted ends from the scan's (mm) | scan->fit RMS whole / covered (mm) \
         | ratio to generalization | area within 2 mm | scan beyond the ends (mm) | iterations |"
    );
    let mut failures = Vec::new();
    for k in 0..CASES as usize {
        let others: Vec<Vec<Point3>> = (0..CASES as usize)
            .filter(|&i| i != k)
            .map(|i| grids[i].clone())
            .collect();
        let model = ShapeModel::from_pca(&pca(&others, None).unwrap(), GRID).unwrap();
        let generalization = g
            .generalization
            .iter()
            .find(|m| m.modes == model.n_modes())
            .map(|m| m.value)
            .unwrap();
        // The scan: the whole left-out tube, dense, open at both ends, in a far pose.
        let dense = [97, 161];
        let pts = pose.apply_all(&tube_grid(&shapes[k], share(k), dense));
        let scan = Mesh::new(
            weld_seam(&pts, dense),
            welded_grid_faces(dense[0], dense[1]),
        )
        .unwrap();
        let fitted = fit(
            &model,
            &scan,
            &FitOptions {
                end_to_end: end_to_end(),
                // The model's shapes are untrimmed grids: its ends are the scan's end loops.
                end_trim: None,
                ..FitOptions::default()
            },
        )
        .unwrap();
        let r = &fitted.report;
        // Both ends are open loops: `auto` turns the term on.
        assert_eq!(r.end_to_end, end_to_end() == EndToEnd::Auto, "case {k}");
        let ends: Vec<f64> = [(0, 0), (GRID[1] - 1, dense[1] - 1)]
            .iter()
            .map(|&(j, js)| {
                dist(
                    ring_centroid(&fitted.points, GRID, j),
                    ring_centroid(&pts, dense, js),
                )
            })
            .collect();
        let ratio = r.scan_to_fit.rms / generalization;
        eprintln!(
            "case {k} (length x{:.2}): fitted ends {:.2} / {:.2} mm from the scan's; \
             scan->fit rms whole {:.3} mm, covered {:.3} mm; generalization at {} modes {generalization:.3} \
             mm (ratio {ratio:.2}); area within 2 mm {:.3}; beyond ends {:.1} / {:.1} mm; \
             {} iterations, end pairs rms {:?} mm, {:.1} s",
            share(k) / 0.8,
            ends[0],
            ends[1],
            r.scan_to_fit.rms,
            r.coverage.scan_to_fit_covered.rms,
            model.n_modes(),
            r.coverage.area_within_2mm,
            r.coverage.beyond_proximal_mm,
            r.coverage.beyond_distal_mm,
            r.iterations,
            r.end_rms_mm,
            r.seconds
        );
        eprintln!(
            "| {k} | {:.2} | {:.2} / {:.2} | {:.3} / {:.3} | {ratio:.2} | {:.3} | {:.1} / {:.1} | {} |",
            share(k) / 0.8,
            ends[0],
            ends[1],
            r.scan_to_fit.rms,
            r.coverage.scan_to_fit_covered.rms,
            r.coverage.area_within_2mm,
            r.coverage.beyond_proximal_mm,
            r.coverage.beyond_distal_mm,
            r.iterations
        );
        if ends.iter().any(|&e| e > 3.0) || ratio > 1.5 {
            failures.push(k);
        }
    }
    assert!(failures.is_empty(), "cases failing: {failures:?}");
}

fn data_dir() -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/aorta/synthaorta");
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("skipping: no SynthAorta meshes at {}", dir.display());
        None
    }
}

/// Issue 15: leave-one-out over the 20 SynthAorta cases, whole length. Every case is
/// preprocessed with the whole-length trim (flat caps opened, branch stubs filled, planes at the
/// ends), a model is the PCA of the other 19 landmark grids, and the raw left-out case (capped,
/// with its branch stubs) is fitted in a far pose. Each fitted end ring must land within 3 mm of
/// the left-out case's own whole-length end ring (its preprocessed grid, put back in the scan's
/// frame). The scan-to-fit RMS over the aorta wall the model describes (the fit's coverage by
/// part: the scan without its lids, branch stubs and what lies beyond the trim, as preprocessing
/// splits it) must stay within 1.5 times the model's generalization error at its mode count;
/// the whole-scan and the other parts' figures are printed.
#[test]
fn leave_one_out_fits_cover_the_synthaorta_cases() {
    let Some(dir) = data_dir() else { return };
    let raw: Vec<Mesh> = (1..=20)
        .map(|k| {
            let bytes = std::fs::read(dir.join(format!("synthaorta_case{k:03}.obj"))).unwrap();
            io::read(&bytes, Format::Obj, &ReadLimits::default()).unwrap()
        })
        .collect();
    let options = PreprocessOptions {
        trim: whole_length_trim(),
        ..PreprocessOptions::default()
    };
    let first = preprocess(&raw[0], None, &options, &mut |_, _| true).expect("case 1");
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
    let quiet = PreprocessOptions {
        keep_meshes: false,
        ..options.clone()
    };
    let mut pre = vec![first];
    for (i, m) in raw.iter().enumerate().skip(1) {
        pre.push(
            preprocess(m, Some(&reference), &quiet, &mut |_, _| true)
                .unwrap_or_else(|e| panic!("case {}: {e}", i + 1)),
        );
    }
    let grids: Vec<Vec<Point3>> = pre
        .iter()
        .map(|p| p.surface.sample_grid(GRID[0], GRID[1]))
        .collect();
    let surfaces: Vec<_> = pre.iter().map(|p| p.surface.clone()).collect();
    let g = evaluate(
        &surfaces,
        &grids,
        GRID,
        Weighting::Uniform,
        &EvaluateOptions {
            specificity_samples: 4,
            ..Default::default()
        },
    )
    .unwrap();
    let pose = far_pose();
    eprintln!(
        "| case | fitted ends from the case's ends (mm) | scan->fit RMS whole / covered (mm) \
         | aorta wall: share, RMS / p95 / max (mm) | ratio wall / generalization \
         | branch stubs: share, RMS / max | lids: share, RMS | beyond the trim: share, RMS \
         | area within 2 mm | scan beyond the ends (mm) | iterations |"
    );
    let (mut failures, mut over_bound) = (Vec::new(), Vec::new());
    for k in 0..raw.len() {
        let others: Vec<Vec<Point3>> = (0..raw.len())
            .filter(|&i| i != k)
            .map(|i| grids[i].clone())
            .collect();
        let model = ShapeModel::from_pca(&pca(&others, None).unwrap(), GRID).unwrap();
        let generalization = g
            .generalization
            .iter()
            .find(|m| m.modes == model.n_modes())
            .map(|m| m.value)
            .unwrap();
        let scan = pose.apply_mesh(&raw[k]);
        let fitted = fit(
            &model,
            &scan,
            &FitOptions {
                end_to_end: end_to_end(),
                end_trim: Some(whole_length_trim()),
                ..FitOptions::default()
            },
        )
        .unwrap();
        // The case's own whole-length end rings, in the scan's frame.
        let back = pose.after(&pre[k].report.transform.inverse());
        let truth = back.apply_all(&grids[k]);
        let ends: Vec<f64> = [0, GRID[1] - 1]
            .iter()
            .map(|&j| {
                dist(
                    ring_centroid(&fitted.points, GRID, j),
                    ring_centroid(&truth, GRID, j),
                )
            })
            .collect();
        let r = &fitted.report;
        let parts = r.coverage.parts.as_ref().expect("a fit reports its parts");
        let ratio = parts.wall.scan_to_fit.rms / generalization;
        let (w, st, l, b) = (
            &parts.wall,
            &parts.branch_stubs,
            &parts.lids,
            &parts.beyond_trim,
        );
        eprintln!(
            "| {} | {:.2} / {:.2} | {:.3} / {:.3} | {:.3}, {:.3} / {:.3} / {:.3} | {ratio:.2} \
             | {:.3}, {:.2} / {:.2} | {:.3}, {:.2} | {:.3}, {:.2} | {:.3} | {:.1} / {:.1} | {} |",
            k + 1,
            ends[0],
            ends[1],
            r.scan_to_fit.rms,
            r.coverage.scan_to_fit_covered.rms,
            w.area_share,
            w.scan_to_fit.rms,
            w.scan_to_fit.p95,
            w.scan_to_fit.max,
            st.area_share,
            st.scan_to_fit.rms,
            st.scan_to_fit.max,
            l.area_share,
            l.scan_to_fit.rms,
            b.area_share,
            b.scan_to_fit.rms,
            r.coverage.area_within_2mm,
            r.coverage.beyond_proximal_mm,
            r.coverage.beyond_distal_mm,
            r.iterations,
        );
        eprintln!(
            "  case {}: {} modes, generalization {generalization:.3} mm; end-to-end {}; vertices \
             wall {} stubs {} lids {} beyond {}; fit->scan {:.3}; scale {:.4}; start {} of {:?}; \
             {:.1} s",
            k + 1,
            model.n_modes(),
            r.end_to_end,
            w.scan_to_fit.n_points,
            st.scan_to_fit.n_points,
            l.scan_to_fit.n_points,
            b.scan_to_fit.n_points,
            r.fit_to_scan.rms,
            r.pose.scale,
            r.chosen_start,
            r.start_scores
                .iter()
                .map(|s| (s * 100.0).round() / 100.0)
                .collect::<Vec<_>>(),
            r.seconds
        );
        assert_eq!(
            r.end_to_end,
            end_to_end() == EndToEnd::Auto,
            "case {}",
            k + 1
        );
        if ends.iter().any(|&e| e > 3.0) {
            failures.push(k + 1);
        }
        if ratio > 1.5 {
            over_bound.push(k + 1);
        }
    }
    eprintln!("cases over 1.5 x generalization on the aorta wall: {over_bound:?}");
    assert!(
        failures.is_empty(),
        "cases with an end over 3 mm: {failures:?}"
    );
    assert!(
        over_bound.is_empty(),
        "cases whose aorta-wall scan->fit RMS exceeds 1.5 x generalization: {over_bound:?}"
    );
}
