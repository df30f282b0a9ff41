//! Fits that cover the scan (issue 15): leave-one-out fits of a synthetic cohort of full-length
//! open tubes whose lengths differ by +-20 %. Each scan is the whole left-out tube (both ends
//! open, the model's ends), densely meshed and moved to a far pose; the model is a PCA of the
//! other tubes' landmark grids. Each fitted end must land within 3 mm of the scan's end, and the
//! whole-scan scan-to-fit RMS must stay within 1.5 times the model's generalization error.
//!
//! Slow in a debug build: `cargo test --release --test fit_coverage -- --ignored --nocapture`
//! (figures in BENCHMARKS.md, "Fit coverage"); `AORTA_SSM_END_TO_END=1` switches the end-to-end
//! term on.

use aorta_ssm::mesh::align::Similarity;
use aorta_ssm::mesh::vec3::dist;
use aorta_ssm::mesh::{Mesh, Point3};
use aorta_ssm::spline::GridOrder;
use aorta_ssm::spline::fit::{FitOptions as SplineFit, fit_uniform_grid};
use aorta_ssm::ssm::evaluate::{EvaluateOptions, evaluate};
use aorta_ssm::ssm::fit::{FitOptions, fit};
use aorta_ssm::ssm::model::{ShapeModel, weld_seam, welded_grid_faces};
use aorta_ssm::ssm::pca::{Weighting, pca};
use aorta_ssm::synth::{SynthOptions, TubeShape, generate};

const GRID: [usize; 2] = [33, 41];
const CASES: u64 = 10;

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
#[ignore = "a leave-one-out cohort: run with --release -- --ignored"]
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
    let (s, c) = 0.4f64.sin_cos();
    let pose = Similarity {
        rotation: [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
        translation: [30.0, -20.0, 15.0],
        scale: 1.0,
    };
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
        let end_to_end = std::env::var("AORTA_SSM_END_TO_END").as_deref() == Ok("1");
        let fitted = fit(
            &model,
            &scan,
            &FitOptions {
                end_to_end,
                ..FitOptions::default()
            },
        )
        .unwrap();
        let r = &fitted.report;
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
             {} iterations, {:.1} s",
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
            r.seconds
        );
        if ends.iter().any(|&e| e > 3.0) || ratio > 1.5 {
            failures.push(k);
        }
    }
    assert!(failures.is_empty(), "cases failing: {failures:?}");
}
