//! The Abaqus shells run as exported in CalculiX (issue 15): a sample of a synthetic model (its
//! seam rows pulled 0.3 mm apart, as a fit may leave them), a fit of a raw synthetic scan, and a
//! straight tube, each pressurized from the lumen (E = 1 MPa, nu = 0.45, 0.016 MPa) with both
//! end node sets held, at 1 and 2 mm. Every run must finish without an error, the seam must
//! stay closed under load, and the straight tube's radial displacement must follow Laplace's law.
//!
//! CalculiX is `ccx` on the PATH (Debian `calculix-ccx`) or `AORTA_SSM_CCX`. Without it the test
//! prints why it skips, unless `AORTA_SSM_REQUIRE_TOOLS=1` (CI), where it fails.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use aorta_ssm::export::shell::{ShellOptions, quad_shell, to_inp};
use aorta_ssm::mesh::Point3;
use aorta_ssm::ssm::fit::{FitOptions, fit};
use aorta_ssm::ssm::model::ShapeModel;
use aorta_ssm::ssm::pca::pca;
use aorta_ssm::synth::{SynthOptions, TubeShape, generate};

const GRID: [usize; 2] = [37, 41];
const E_MPA: f64 = 1.0;
const NU: f64 = 0.45;
const P_MPA: f64 = 0.016;

fn ccx() -> Option<PathBuf> {
    let candidate = std::env::var_os("AORTA_SSM_CCX")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("ccx"));
    let found = Command::new(&candidate)
        .arg("-v")
        .output()
        .map(|o| o.status.success() || !o.stdout.is_empty())
        .unwrap_or(false);
    if found {
        return Some(candidate);
    }
    let why = format!(
        "CalculiX ({}) not found: install Debian's calculix-ccx or set AORTA_SSM_CCX",
        candidate.display()
    );
    if std::env::var("AORTA_SSM_REQUIRE_TOOLS").as_deref() == Ok("1") {
        panic!("{why}");
    }
    eprintln!("skipping: {why}");
    None
}

/// Landmarks of a synthetic tube on GRID (u around with the seam duplicated, v along).
fn landmarks(shape: &TubeShape) -> Vec<Point3> {
    let lo = shape.root_cut.u_bounds().1 + 1.0;
    let hi = shape.distal_cut.u_bounds().0 - 1.0;
    let [nu, nv] = GRID;
    (0..nu)
        .flat_map(|i| {
            let theta = std::f64::consts::TAU * i as f64 / (nu - 1) as f64;
            (0..nv).map(move |j| shape.point(lo + (hi - lo) * j as f64 / (nv - 1) as f64, theta))
        })
        .collect()
}

/// Straight tubes along z of radius `r`, length 150 mm, on GRID.
fn straight(r: f64, len: f64) -> Vec<Point3> {
    let [nu, nv] = GRID;
    (0..nu)
        .flat_map(|i| {
            let th = std::f64::consts::TAU * i as f64 / (nu - 1) as f64;
            (0..nv).map(move |j| [r * th.cos(), r * th.sin(), len * j as f64 / (nv - 1) as f64])
        })
        .collect()
}

/// The result of one CalculiX run.
struct Run {
    nodes: Vec<Point3>,
    displacement: Vec<Point3>,
    thinned: usize,
}

/// Exports `points` as the deck, appends a static step (ends held as `ends`, pressure on
/// INNER), runs CalculiX, and reads the nodal displacements back.
fn run(
    ccx: &Path,
    dir: &Path,
    name: &str,
    model: &ShapeModel,
    points: &[Point3],
    t: f64,
    distal_dofs: &str,
) -> Run {
    let shell = quad_shell(points, model.grid, model.is_closed_tube()).unwrap();
    let opts = ShellOptions {
        thickness_mm: t,
        normals: true,
    };
    let deck = to_inp(&shell, name, &opts).unwrap();
    // The exported deck, then the user's step: nothing in the deck is edited.
    let mut inp = deck.text.clone();
    inp.push_str(&format!(
        "*STEP\n*STATIC\n*BOUNDARY\nEND_PROXIMAL, 1, 3\nEND_DISTAL, {distal_dofs}\n\
         *DSLOAD\nINNER, P, {P_MPA}\n*NODE PRINT, NSET=ALL_NODES\nU\n*END STEP\n"
    ));
    assert!(inp.contains(&format!("*ELASTIC\n{E_MPA:.1}, {NU}\n")));
    let job = format!("{name}_t{t}");
    std::fs::write(dir.join(format!("{job}.inp")), &inp).unwrap();
    let out = Command::new(ccx)
        .arg("-i")
        .arg(&job)
        .current_dir(dir)
        .env("OMP_NUM_THREADS", "1")
        .output()
        .expect("running ccx");
    let log =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{job}: ccx failed\n{log}");
    assert!(
        !log.contains("*ERROR") && !log.to_lowercase().contains("nonpositive jacobian"),
        "{job}: {log}"
    );
    assert!(log.contains("Job finished"), "{job}: {log}");
    let dat = std::fs::read_to_string(dir.join(format!("{job}.dat"))).unwrap();
    let mut u: HashMap<usize, Point3> = HashMap::new();
    for line in dat.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() == 4
            && let (Ok(id), Ok(x), Ok(y), Ok(z)) = (
                f[0].parse::<usize>(),
                f[1].parse::<f64>(),
                f[2].parse::<f64>(),
                f[3].parse::<f64>(),
            )
        {
            u.insert(id, [x, y, z]);
        }
    }
    assert_eq!(
        u.len(),
        shell.nodes.len(),
        "{job}: displacements of every node"
    );
    let displacement: Vec<Point3> = (1..=shell.nodes.len()).map(|k| u[&k]).collect();
    assert!(displacement.iter().flatten().all(|x| x.is_finite()));
    Run {
        nodes: shell.nodes,
        displacement,
        thinned: deck.thinned.len(),
    }
}

fn add(a: Point3, b: Point3) -> Point3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn dist(a: Point3, b: Point3) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The seam after loading: for every ring, the deformed node nearest to where grid row u = 1
/// was exported must be the deformed row u = 0 (one node), or lie within 0.01 mm of it.
fn seam_gap(points: &[Point3], r: &Run) -> f64 {
    let [nu, nv] = GRID;
    let deformed: Vec<Point3> = r
        .nodes
        .iter()
        .zip(&r.displacement)
        .map(|(x, u)| add(*x, *u))
        .collect();
    (0..nv)
        .map(|j| {
            let last = points[(nu - 1) * nv + j];
            let k = (0..r.nodes.len())
                .min_by(|&a, &b| dist(r.nodes[a], last).total_cmp(&dist(r.nodes[b], last)))
                .unwrap();
            dist(deformed[k], deformed[j])
        })
        .fold(0.0, f64::max)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median radial displacement of the straight tube's middle third (away from the held ends).
fn radial_median(r: &Run, len: f64) -> f64 {
    median(
        r.nodes
            .iter()
            .zip(&r.displacement)
            .filter(|(x, _)| x[2] > len / 3.0 && x[2] < 2.0 * len / 3.0)
            .map(|(x, u)| (u[0] * x[0] + u[1] * x[1]) / x[0].hypot(x[1]))
            .collect(),
    )
}

#[test]
fn exported_shells_hold_pressure_in_calculix() {
    let Some(ccx) = ccx() else { return };
    let dir = tempfile::tempdir().unwrap();
    let cases: Vec<_> = (1..=6)
        .map(|seed| {
            generate(&SynthOptions {
                target_faces: 20_000,
                ..SynthOptions::with_seed(seed)
            })
            .unwrap()
        })
        .collect();
    let shapes: Vec<Vec<Point3>> = cases[..5]
        .iter()
        .map(|c| landmarks(&c.truth.shape))
        .collect();
    let model = ShapeModel::from_pca(&pca(&shapes, None).unwrap(), GRID).unwrap();
    assert!(model.is_closed_tube());
    let [nu, nv] = GRID;

    // A sample whose seam rows a fit left 0.3 mm apart.
    let mut sample = model.sample(&[1.0, -0.5, 0.5]).unwrap();
    for p in &mut sample[(nu - 1) * nv..] {
        p[0] += 0.3;
    }
    // A fit of the sixth case's raw scan (holes, noise, stumps).
    let fitted = fit(
        &model,
        &cases[5].mesh,
        &FitOptions {
            max_iterations: 10,
            ..FitOptions::default()
        },
    )
    .unwrap();
    for (name, points) in [("sample", &sample), ("fit", &fitted.points)] {
        for t in [1.0, 2.0] {
            let r = run(&ccx, dir.path(), name, &model, points, t, "1, 3");
            assert_eq!(r.nodes.len(), (nu - 1) * nv, "{name}: one seam row");
            let gap = seam_gap(points, &r);
            let umed = median(
                r.displacement
                    .iter()
                    .map(|u| (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt())
                    .collect(),
            );
            eprintln!(
                "{name} t = {t} mm: seam gap after loading {gap:.2e} mm, median |u| {umed:.3} mm, \
                 {} elements thinned",
                r.thinned
            );
            assert!(gap < 0.01, "{name} t = {t}: seam gap {gap} mm");
            // A pressurized tube inflates: no sheet opening up (the issue saw 48 mm medians).
            assert!(
                umed > 0.05 && umed < 10.0,
                "{name} t = {t}: median |u| {umed}"
            );
        }
    }

    // A straight tube of radius 12 mm: Laplace's law, u = p r^2 / (E t), with one end free to
    // slide along the axis (no axial stress); with both ends held the axial strain is zero and
    // the hoop strain (1 - nu^2) times as large.
    let (radius, len) = (12.0, 150.0);
    let tubes: Vec<Vec<Point3>> = [11.0, 12.0, 13.0]
        .iter()
        .map(|&r| straight(r, len))
        .collect();
    let tube_model = ShapeModel::from_pca(&pca(&tubes, None).unwrap(), GRID).unwrap();
    for t in [1.0, 2.0] {
        let laplace = P_MPA * radius * radius / (E_MPA * t);
        let free = run(
            &ccx,
            dir.path(),
            "straight_free",
            &tube_model,
            &tube_model.mean,
            t,
            "1, 2",
        );
        let held = run(
            &ccx,
            dir.path(),
            "straight_held",
            &tube_model,
            &tube_model.mean,
            t,
            "1, 3",
        );
        let (uf, uh) = (radial_median(&free, len), radial_median(&held, len));
        eprintln!(
            "straight tube r = {radius} t = {t}: median radial displacement {uf:.4} mm with a \
             sliding end, {uh:.4} mm with both ends held; Laplace {laplace:.4} mm, \
             (1 - nu^2) Laplace {:.4} mm",
            (1.0 - NU * NU) * laplace
        );
        assert!(
            (uf / laplace - 1.0).abs() < 0.10,
            "t = {t}: {uf} vs {laplace}"
        );
        assert!(
            (uh / ((1.0 - NU * NU) * laplace) - 1.0).abs() < 0.10,
            "t = {t}: {uh} vs (1 - nu^2) {laplace}"
        );
        assert!(seam_gap(&tube_model.mean, &held) < 0.01);
    }
}
