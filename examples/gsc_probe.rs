//! Diagnostic of issue 16's last Must show (`cargo run --example gsc_probe`): the six synthetic
//! aortas as label images and as meshes, preprocessed as training does, compared shape by shape
//! against the analytic solid (trim planes, radius, seed, pose), then G/S/C of both models.
//! Env: SX/SY/SZ voxel mm, OBLIQUE, MASK_SMOOTH, CAPS_OFF, STEPPED_OFF, FRACTIONS=a,b,
//! METHODS=none|mdl|both|skip, ROLL_W (the alignment's roll anchor weight, 0.05), EXACT_OFF,
//! DEC_Q (the decimation's `min_quality`, 0.4 as the test asks), STRETCH_IT and STRETCH_TOL (the
//! stretch minimization's cap and tolerance), VERTS (also the parametrization's vertices near the
//! cut at mid-height, and the aligned meshes' triangle quality).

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
    o.keep_meshes = std::env::var("VERTS").is_ok();
    // The roll fixed by the shape and the exact cut (issue 16), unless EXACT_OFF is set.
    o.align.roll_weight = env_f("ROLL_W", 0.05);
    o.param.exact_cut = std::env::var("EXACT_OFF").is_err();
    if let Ok(v) = std::env::var("STRETCH_IT") {
        o.param.stretch.max_iterations = v.parse().unwrap();
    }
    o.param.stretch.tolerance = env_f("STRETCH_TOL", o.param.stretch.tolerance);
    o.decimate.min_quality = env_f("DEC_Q", 0.4);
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
        // The parametrization's vertices near the cut at mid-height: their angle from the seed
        // less 360 u, by u bin.
        if std::env::var("VERTS").is_ok() {
            for (name, pp) in [("img", &pi[k]), ("msh", &pm[k])] {
                let aligned = &pp
                    .meshes
                    .iter()
                    .find(|(s, _)| *s == Stage::Aligned)
                    .unwrap()
                    .1;
                let mut po = o.param.clone();
                po.bottom = aorta_ssm::param::BottomLoop::Nearest {
                    point: pp.report.anchors.bottom,
                };
                po.seed = aorta_ssm::param::SeedRule::Point {
                    point: pp.report.seed_point,
                };
                let (par, _) = aorta_ssm::param::parametrize(aligned, &po).unwrap();
                let pv = aligned.vertices();
                let qs: Vec<f64> = aligned
                    .faces()
                    .iter()
                    .map(|f| {
                        let (a, b, c) = (pv[f[0]], pv[f[1]], pv[f[2]]);
                        let l2 = vec3::dot(vec3::sub(a, b), vec3::sub(a, b))
                            + vec3::dot(vec3::sub(b, c), vec3::sub(b, c))
                            + vec3::dot(vec3::sub(c, a), vec3::sub(c, a));
                        4.0 * 3f64.sqrt() * vec3::triangle_area(a, b, c) / l2
                    })
                    .collect();
                let mean_q = qs.iter().sum::<f64>() / qs.len() as f64;
                let low = qs.iter().filter(|&&q| q < 0.4).count() as f64 / qs.len() as f64;
                println!(
                    "{} {name} aligned mesh {} faces, quality mean {mean_q:.3}, below 0.4 {:.1} %",
                    k + 1,
                    aligned.n_faces(),
                    100.0 * low
                );
                let inv = pp.report.transform.inverse();
                let (_, _, ts) = locate(solid, inv.apply(pp.report.seed_point));
                let bins = [
                    -0.06, -0.04, -0.03, -0.02, -0.01, 0.0, 0.01, 0.02, 0.03, 0.04, 0.06,
                ];
                let mut acc = vec![(0.0, 0usize); bins.len() - 1];
                for (q, x) in par.uv.iter().zip(par.mesh.vertices()) {
                    if (q[1] - 0.5).abs() > 0.05 {
                        continue;
                    }
                    let u = if q[0] > 0.5 { q[0] - 1.0 } else { q[0] };
                    let Some(b) = (0..bins.len() - 1).find(|&b| u >= bins[b] && u < bins[b + 1])
                    else {
                        continue;
                    };
                    let (_, _, t) = locate(solid, inv.apply(*x));
                    let d = (t - ts + 3.0 * std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                        - std::f64::consts::PI;
                    acc[b].0 += d.to_degrees() - 360.0 * u;
                    acc[b].1 += 1;
                }
                let row: String = acc
                    .iter()
                    .map(|(s, n)| format!(" {:+.1}({n})", s / (*n).max(1) as f64))
                    .collect();
                println!(
                    "{} {name} vertices at v 0.45-0.55, angle from seed less 360 u by u bin -0.06..0.06:{row}",
                    k + 1
                );
            }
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
        // The axial and angular differences along v (rows j of the u-slowest grid).
        let [_, nv] = o.grid;
        let nu = gi.len() / nv;
        let mut prof = String::new();
        for j in [0, nv / 8, nv / 4, nv / 2, 3 * nv / 4, 7 * nv / 8, nv - 1] {
            let (mut su, mut st) = (0.0, 0.0);
            for i in 0..nu {
                let (ua, _, ta) = locate(solid, gi[i * nv + j]);
                let (ub, _, tb) = locate(solid, gm[i * nv + j]);
                su += ua - ub;
                st += (ta - tb + 3.0 * std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                    - std::f64::consts::PI;
            }
            prof += &format!(
                " v{j}:{:+.2}mm/{:+.1}deg",
                su / nu as f64,
                (st / nu as f64).to_degrees()
            );
        }
        println!("{} profile img-msh:{prof}", k + 1);
        // Round the two loops and the middle row: the turn at u = i / 8.
        for j in [0, nv / 8, nv / 4, nv / 2, 3 * nv / 4, nv - 1] {
            let mut row = String::new();
            for i in [0, 1, 2, 3, 6, 12, 25, 38, 44, 47, 48, 49, 50] {
                let i = i * (nu - 1) / 50;
                let (_, _, ta) = locate(solid, gi[i * nv + j]);
                let (_, _, tb) = locate(solid, gm[i * nv + j]);
                let x = (ta - tb + 3.0 * std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                    - std::f64::consts::PI;
                row += &format!(" {:+.1}", x.to_degrees());
            }
            println!("{}   row v{j} turn by u (deg):{row}", k + 1);
            if j == nv / 2 {
                for (name, g) in [("img", &gi), ("msh", &gm)] {
                    let (_, _, t0) = locate(solid, g[j]);
                    let mut row = String::new();
                    for i in [1, 2, 3, 6, 12, 25, 38, 44, 47, 48, 49] {
                        let i = i * (nu - 1) / 50;
                        let (_, _, t) = locate(solid, g[i * nv + j]);
                        let x = (t - t0).rem_euclid(std::f64::consts::TAU).to_degrees()
                            - 360.0 * i as f64 / (nu - 1) as f64;
                        row += &format!(" {:+.1}", x);
                    }
                    println!(
                        "{}     {name} v{j} angle from the cut less 360 u:{row}",
                        k + 1
                    );
                }
            }
        }
        {
            let (a, b) = (&pi[k].report.param, &pm[k].report.param);
            println!(
                "{} cut to geodesic (first, kept) mm: img {:?} msh {:?}",
                k + 1,
                a.cut_to_geodesic_mm,
                b.cut_to_geodesic_mm
            );
            println!(
                "{} stretch img {:?} it {} E {:.5}; msh {:?} it {} E {:.5}",
                k + 1,
                a.stretch.status,
                a.stretch.best_iteration,
                a.stretch.history[a.stretch.best_iteration],
                b.stretch.status,
                b.stretch.best_iteration,
                b.stretch.history[b.stretch.best_iteration],
            );
        }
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
