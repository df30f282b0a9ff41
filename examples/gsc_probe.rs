//! Diagnostic of issue 16's last Must show (`cargo run --example gsc_probe`): the six synthetic
//! aortas as label images and as meshes, preprocessed as training does, compared shape by shape
//! against the analytic solid (trim planes, radius, seed, pose), then G/S/C of both models.
//! Env: SX/SY/SZ voxel mm, OBLIQUE, MASK_SMOOTH, CAPS_OFF, STEPPED_OFF, FRACTIONS=a,b,
//! METHODS=none|mdl|both|skip, ROLL_W (the alignment's roll anchor weight, 0.05), EXACT_OFF.

use aorta_ssm::bench::image::{Grid, SynthSolid, nifti1_header, rotation, voxelize};
use aorta_ssm::mesh::closest::{MeshLocator, distance_stats};
use aorta_ssm::mesh::image::{self, ImageLimits, MaskOptions};
use aorta_ssm::mesh::io::{self, Encoding, Format, ReadLimits};
use aorta_ssm::mesh::{Mesh, Point3, vec3};
use aorta_ssm::preprocess::{self, PreprocessOptions, Preprocessed, Reference, Stage};
use aorta_ssm::ssm::train::{self, CorrespondenceOptions, Method};

fn env_f(name: &str, d: f64) -> f64 {
    std::env::var(name)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(d)
}

/// Arc length u of the solid's centerline point nearest to world `p`, and (signed radial
/// deviation from the wall, theta).
fn locate(solid: &SynthSolid, p: Point3) -> (f64, f64, f64) {
    let q = vec3::sub(p, solid.offset);
    let sh = &solid.shape;
    let mut best = (f64::INFINITY, solid.u0);
    let mut u = solid.u0 - 20.0;
    while u <= solid.u1 + 20.0 {
        let d = vec3::dist(q, sh.centerline(u));
        if d < best.0 {
            best = (d, u);
        }
        u += 0.5;
    }
    let mut u = best.1;
    for _ in 0..8 {
        let c = sh.centerline(u);
        let [t, n, _] = sh.frame(u);
        let d = vec3::sub(q, c);
        let fu = vec3::dot(d, t);
        let dfu = -1.0 + sh.curvature * vec3::dot(d, n);
        u -= fu / dfu;
    }
    let [_, n, b] = sh.frame(u);
    let d = vec3::sub(q, sh.centerline(u));
    let theta = vec3::dot(d, b).atan2(vec3::dot(d, n));
    (u, vec3::norm(d) - sh.radius(u, theta), theta)
}

fn roundtrip(mesh: &Mesh, f: Format) -> Mesh {
    io::read(
        &io::write(mesh, f, Encoding::Binary),
        f,
        &ReadLimits::default(),
    )
    .unwrap()
}

fn preprocess_all(meshes: &[Mesh], o: &PreprocessOptions) -> Vec<Preprocessed> {
    let mut ro = o.clone();
    ro.keep_meshes = true;
    let r = preprocess::preprocess(&meshes[0], None, &ro, &mut |_, _| true).unwrap();
    let reference = Reference {
        mesh: r
            .meshes
            .iter()
            .find(|(s, _)| *s == Stage::Aligned)
            .unwrap()
            .1
            .clone(),
        anchors: r.report.anchors,
        seed_point: r.report.seed_point,
    };
    let mut out = vec![r];
    for m in &meshes[1..] {
        out.push(preprocess::preprocess(m, Some(&reference), o, &mut |_, _| true).unwrap());
    }
    out
}

fn angle_deg(r: [[f64; 3]; 3]) -> f64 {
    let tr = r[0][0] + r[1][1] + r[2][2];
    ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

fn main() {
    let spacing = [env_f("SX", 0.7), env_f("SY", 0.7), env_f("SZ", 1.25)];
    let oblique = env_f("OBLIQUE", 1.0);
    let smooth_mm = env_f("MASK_SMOOTH", 0.0);
    let methods: Vec<Method> = match std::env::var("METHODS").as_deref() {
        Ok("both") => vec![Method::None, Method::Mdl],
        Ok("mdl") => vec![Method::Mdl],
        Ok("skip") => vec![],
        _ => vec![Method::None],
    };
    let mut o = PreprocessOptions::default();
    o.trim.min_aspect = 1.0;
    o.keep_meshes = false;
    // The roll fixed by the shape and the exact cut (issue 16), unless EXACT_OFF is set.
    o.align.roll_weight = env_f("ROLL_W", 0.05);
    o.param.exact_cut = std::env::var("EXACT_OFF").is_err();
    if std::env::var("CAPS_OFF").is_ok() {
        o.holes.caps.open = false;
    }
    if std::env::var("STEPPED_OFF").is_ok() {
        o.holes.caps.stepped = false;
    }
    if let Ok(f) = std::env::var("FRACTIONS") {
        let v: Vec<f64> = f.split(',').map(|x| x.parse().unwrap()).collect();
        o.trim.fractions = [v[0], v[1]];
    }
    let (mut imgs, mut meshes, mut solids) = (Vec::new(), Vec::new(), Vec::new());
    for seed in 1..=6u64 {
        let solid = SynthSolid::new(seed, [-25.0 + seed as f64, 140.0, -380.0]).unwrap();
        let (lo, hi) = solid.bounds();
        let grid = Grid::covering(
            lo,
            hi,
            spacing,
            rotation([0.3 * oblique, -0.2 * oblique, 0.25 * oblique]),
        );
        let mut file = nifti1_header(&grid);
        file.extend_from_slice(&voxelize(&solid, &grid, 1));
        let s = image::surface_from_image(
            &file,
            None,
            &MaskOptions {
                label: None,
                smooth_mm,
            },
            &ImageLimits::default(),
        )
        .unwrap();
        let truth = MeshLocator::new(&solid.surface(0.25));
        let d = distance_stats(s.mesh.vertices(), &truth);
        eprintln!(
            "seed {seed}: image {} faces, to truth rms {:.3} max {:.3}; u0 {:.2} u1 {:.2}",
            s.mesh.n_faces(),
            d.rms,
            d.max,
            solid.u0,
            solid.u1
        );
        imgs.push(roundtrip(&s.mesh, Format::Ply));
        meshes.push(roundtrip(&solid.surface(1.0), Format::Stl));
        solids.push(solid);
    }
    let pi = preprocess_all(&imgs, &o);
    let pm = preprocess_all(&meshes, &o);
    // Cap opening counts towards the `filled` stage.
    for (name, p) in [("img", &pi), ("msh", &pm)] {
        let total: f64 = p.iter().flat_map(|x| &x.stages).map(|r| r.seconds).sum();
        let filled: f64 = p
            .iter()
            .flat_map(|x| &x.stages)
            .filter(|r| r.name == "filled")
            .map(|r| r.seconds)
            .sum();
        println!(
            "{name}: preprocessing {total:.2} s for 6 shapes, of which filled (with caps) {filled:.2} s"
        );
    }
    println!(
        "seed src caps end_src cl_len kept  u_bot  u_top  tilt_b tilt_t | fit: dr_mean dr_rms  abs_rms | seed_theta | stage radii"
    );
    for (k, solid) in solids.iter().enumerate() {
        for (name, p) in [("img", &pi[k]), ("msh", &pm[k])] {
            let r = &p.report;
            let inv = r.transform.inverse();
            let [b, t] = r.trim.planes;
            let (ub, _, _) = locate(solid, b.point);
            let (ut, _, _) = locate(solid, t.point);
            let tilt = |pl: &aorta_ssm::mesh::trim::Plane, u: f64| {
                let [tan, _, _] = solid.shape.frame(u);
                vec3::dot(pl.normal, tan)
                    .abs()
                    .clamp(-1.0, 1.0)
                    .acos()
                    .to_degrees()
            };
            let dense = p.surface.sample_grid(101, 101);
            let mut dr = Vec::new();
            for q in &dense {
                let w = inv.apply(*q);
                let (u, e, _) = locate(solid, w);
                if u > solid.u0 + 1.0 && u < solid.u1 - 1.0 {
                    dr.push(e);
                }
            }
            let n = dr.len() as f64;
            let mean = dr.iter().sum::<f64>() / n;
            let rms = (dr.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt();
            let arms = (dr.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
            let (_, _, th) = locate(solid, inv.apply(r.seed_point));
            println!(
                "{} {name} {} {:?} {:.2} {:.2} {:+.2} {:+.2} {:.2} {:.2} | {:+.4} {:.4} {:.4} | {:+.2} | smooth r {:.3}->{:.3} vol_off {:+.4} disp {:.3}",
                k + 1,
                r.holes.caps.opened,
                r.trim.end_source,
                r.trim.centerline_length_mm,
                r.trim.kept_length_mm,
                ub - solid.u0,
                solid.u1 - ut,
                tilt(&b, ub),
                tilt(&t, ut),
                mean,
                rms,
                arms,
                th.to_degrees(),
                r.smooth.mean_radius_before,
                r.smooth.mean_radius_after,
                r.smooth.volume_offset,
                r.smooth.mean_displacement,
            );
        }
        // Pose: the world-to-aligned similarity of image vs mesh; landmark grids in world.
        let ti = &pi[k].report.transform;
        let tm = &pm[k].report.transform;
        let rel = ti.after(&tm.inverse());
        let gi: Vec<Point3> = pi[k].grid.iter().map(|q| ti.inverse().apply(*q)).collect();
        let gm: Vec<Point3> = pm[k].grid.iter().map(|q| tm.inverse().apply(*q)).collect();
        let mut du = 0.0;
        let mut dth = 0.0;
        let mut dd = 0.0;
        for (a, b) in gi.iter().zip(&gm) {
            let (ua, _, ta) = locate(solid, *a);
            let (ub, _, tb) = locate(solid, *b);
            du += ua - ub;
            let mut x = ta - tb;
            while x > std::f64::consts::PI {
                x -= std::f64::consts::TAU;
            }
            while x < -std::f64::consts::PI {
                x += std::f64::consts::TAU;
            }
            dth += x;
            dd += vec3::dist(*a, *b);
        }
        let nn = gi.len() as f64;
        println!(
            "{} pose img-vs-msh: rot {:.3} deg, shift {:.3} mm, scale {:.5}; landmarks world: mean dist {:.3} mm, mean du {:+.3} mm, mean dtheta {:+.3} deg; align rms img {:?} msh {:?}",
            k + 1,
            angle_deg(rel.rotation),
            vec3::norm(rel.translation),
            rel.scale,
            dd / nn,
            du / nn,
            (dth / nn).to_degrees(),
            pi[k].report.align.as_ref().map(|a| a.rms_mm),
            pm[k].report.align.as_ref().map(|a| a.rms_mm),
        );
    }
    for method in methods {
        let c = CorrespondenceOptions {
            method,
            landmarks: 31,
            ..Default::default()
        };
        let run = |p: &[Preprocessed]| {
            train::build_model(
                p.iter().map(|s| s.surface.clone()).collect(),
                0,
                &c,
                &|_, _| true,
            )
            .unwrap()
        };
        let a = run(&pi);
        let b = run(&pm);
        println!(
            "method {method:?}: DL img {:.4}->{:.4} ({} it, {:?}), msh {:.4}->{:.4} ({} it, {:?})",
            a.description_length.initial,
            a.description_length.final_,
            a.description_length.iterations,
            a.description_length.convergence,
            b.description_length.initial,
            b.description_length.final_,
            b.description_length.iterations,
            b.description_length.convergence,
        );
        let mut worst: f64 = 0.0;
        for (name, x, y) in [
            (
                "G",
                &a.evaluation.optimized.generalization,
                &b.evaluation.optimized.generalization,
            ),
            (
                "S",
                &a.evaluation.optimized.specificity,
                &b.evaluation.optimized.specificity,
            ),
            (
                "C",
                &a.evaluation.optimized.compactness,
                &b.evaluation.optimized.compactness,
            ),
        ] {
            for (p, q) in x.iter().zip(y) {
                let rel = (p.value - q.value).abs() / p.value.max(q.value);
                worst = worst.max(rel);
                println!(
                    "  {name} {} modes: img {:.4} msh {:.4} ({:.1} %)",
                    p.modes,
                    p.value,
                    q.value,
                    100.0 * rel
                );
            }
        }
        println!("  worst {:.1} %", 100.0 * worst);
    }
}
