//! Label images on `POST /v1/meshes` (issue 16): synthetic aortas voxelized on an oblique
//! CT-like grid, written by nibabel and pynrrd (the writers TotalSegmentator and Slicer users
//! have), uploaded, compared with the source surface, preprocessed; a two-label mask with
//! `?label=`; and a corpus of bad images, every one a 4xx problem while the server keeps serving.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

use aorta_ssm::bench::image::{Grid, SynthSolid, nifti1_header, rotation, voxelize};
use aorta_ssm::mesh::closest::{MeshLocator, distance_stats};
use aorta_ssm::mesh::{Mesh, Point3, vec3};
use serde_json::{Value, json};
use sha2::{Digest, Sha256};

use crate::helpers::{TestApp, problem};

/// The Python with nibabel and pynrrd (`AORTA_SSM_PYTHON`); `None` (skip) when absent, a
/// failure when `AORTA_SSM_REQUIRE_TOOLS=1`.
fn python_with_writers() -> Option<PathBuf> {
    let require = std::env::var("AORTA_SSM_REQUIRE_TOOLS").is_ok_and(|v| v == "1");
    let found = std::env::var_os("AORTA_SSM_PYTHON")
        .map(PathBuf::from)
        .filter(|p| {
            Command::new(p)
                .args(["-c", "import nibabel, nrrd, numpy"])
                .status()
                .is_ok_and(|s| s.success())
        });
    if found.is_none() {
        assert!(
            !require,
            "AORTA_SSM_REQUIRE_TOOLS=1 but AORTA_SSM_PYTHON has no nibabel/pynrrd/numpy"
        );
        eprintln!("skipped: set AORTA_SSM_PYTHON to a python with nibabel, pynrrd and numpy");
    }
    found
}

/// Writes `volume` (uint8, first axis fastest) with `affine` (RAS) as NIfTI-1 `.nii.gz` and
/// NIfTI-2 `.nii` by nibabel, and as gzip NRRD in LPS by pynrrd.
const WRITER: &str = r#"
import json, sys
import numpy as np, nibabel as nib, nrrd
spec = json.load(open(sys.argv[1]))
nx, ny, nz = spec["dims"]
vol = np.fromfile(spec["raw"], dtype=np.uint8).reshape((nz, ny, nx)).transpose(2, 1, 0)
A = np.array(spec["affine"] + [[0.0, 0.0, 0.0, 1.0]])
img = nib.Nifti1Image(vol, A)
img.set_qform(A, code=1)
img.set_sform(A, code=1)
nib.save(img, spec["nii_gz"])
img2 = nib.Nifti2Image(vol, A)
img2.set_sform(A, code=1)
nib.save(img2, spec["nii2"])
lps = np.diag([-1.0, -1.0, 1.0]) @ A[:3, :]
header = {
    "space": "left-posterior-superior",
    "space directions": lps[:, :3].T,
    "space origin": lps[:, 3],
    "kinds": ["domain", "domain", "domain"],
    "encoding": "gzip",
}
nrrd.write(spec["nrrd"], vol, header, index_order="F")
"#;

struct Written {
    nii_gz: Vec<u8>,
    nii2: Vec<u8>,
    nrrd: Vec<u8>,
}

fn write_with_python(python: &Path, dir: &Path, grid: &Grid, volume: &[u8]) -> Written {
    let raw = dir.join("volume.raw");
    std::fs::write(&raw, volume).unwrap();
    let paths = ["mask.nii.gz", "mask2.nii", "mask.nrrd"].map(|n| dir.join(n));
    let spec = json!({
        "raw": raw, "dims": grid.dims, "affine": grid.affine.0,
        "nii_gz": paths[0], "nii2": paths[1], "nrrd": paths[2],
    });
    let spec_path = dir.join("spec.json");
    std::fs::write(&spec_path, spec.to_string()).unwrap();
    let script = dir.join("write.py");
    std::fs::write(&script, WRITER).unwrap();
    let out = Command::new(python)
        .arg(&script)
        .arg(&spec_path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "writer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let [a, b, c] = paths.map(|p| std::fs::read(p).unwrap());
    Written {
        nii_gz: a,
        nii2: b,
        nrrd: c,
    }
}

/// The source: synthetic aorta 3 at scanner-like coordinates, on a grid of 0.7 x 0.7 x 1.25 mm
/// with oblique axes and a non-zero origin; the grid reaches 25 mm further in +x, where a ball
/// of label 2 sits apart from the aorta (label 1).
struct Case {
    solid: SynthSolid,
    grid: Grid,
    volume: Vec<u8>,
    ball: (Point3, f64),
}

fn case(seed: u64) -> Case {
    let solid = SynthSolid::new(seed, [-25.0, 140.0, -380.0]).unwrap();
    let (lo, mut hi) = solid.bounds();
    let ball_centre = [hi[0] + 12.0, 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2])];
    hi[0] += 25.0;
    let grid = Grid::covering(lo, hi, [0.7, 0.7, 1.25], rotation([0.3, -0.2, 0.25]));
    let mut volume = voxelize(&solid, &grid, 1);
    let [nx, ny, _] = grid.dims;
    for (idx, v) in volume.iter_mut().enumerate() {
        let p = grid.affine.apply([
            (idx % nx) as f64,
            ((idx / nx) % ny) as f64,
            (idx / (nx * ny)) as f64,
        ]);
        if vec3::dist(p, ball_centre) <= 7.0 {
            assert_eq!(*v, 0, "the ball must not touch the aorta");
            *v = 2;
        }
    }
    Case {
        solid,
        grid,
        volume,
        ball: (ball_centre, 7.0),
    }
}

async fn mesh_vertices(app: &TestApp, id: &str) -> Mesh {
    let body: Value = app
        .get(&format!("/v1/meshes/{id}/file?format=json"))
        .await
        .json()
        .await
        .unwrap();
    let vertices: Vec<Point3> = serde_json::from_value(body["vertices"].clone()).unwrap();
    let faces: Vec<[usize; 3]> = serde_json::from_value(body["faces"].clone()).unwrap();
    Mesh::new(vertices, faces).unwrap()
}

fn sha256_hex(b: &[u8]) -> String {
    Sha256::digest(b)
        .iter()
        .map(|x| format!("{x:02x}"))
        .collect()
}

#[tokio::test]
async fn label_images_from_nibabel_and_pynrrd_land_on_the_source_surface() {
    let Some(python) = python_with_writers() else {
        return;
    };
    let c = case(3);
    let dir = tempfile::tempdir().unwrap();
    let files = write_with_python(&python, dir.path(), &c.grid, &c.volume);
    let app = TestApp::spawn().await;
    let source = MeshLocator::new(&c.solid.surface(0.25));
    let spacing = [0.7f64, 0.7, 1.25];
    let diagonal = spacing.iter().map(|s| s * s).sum::<f64>().sqrt();
    let label_voxels = c.volume.iter().filter(|&&v| v == 1).count() as u64;

    let uploads: [(&str, &Vec<u8>, Option<&str>, &str, &str, &str); 3] = [
        (
            "nifti-1",
            &files.nii_gz,
            Some("application/x-nifti"),
            "label=1",
            "RAS",
            "sform",
        ),
        (
            "nrrd",
            &files.nrrd,
            None,
            "format=nrrd&label=1",
            "LPS",
            "space directions",
        ),
        ("nifti-2", &files.nii2, None, "label=1", "RAS", "sform"),
    ];
    let mut first_id = None;
    for (format, bytes, ct, query, space, source_field) in uploads {
        let (status, m) = app.upload_ok(bytes.clone(), ct, query).await;
        assert_eq!(status, 201, "{m}");
        let img = &m["image"];
        assert_eq!(m["format"], format, "{m}");
        assert_eq!(m["sha256"], sha256_hex(bytes).as_str());
        assert_eq!(m["bytes"], bytes.len());
        assert_eq!(img["dimensions"], json!(c.grid.dims));
        for a in 0..3 {
            assert!(
                (img["spacing"][a].as_f64().unwrap() - spacing[a]).abs() < 1e-4,
                "{img}"
            );
        }
        assert_eq!(img["label"], 1.0);
        assert_eq!(img["labels"], json!([1.0, 2.0]));
        assert_eq!(img["voxels"], label_voxels);
        assert_eq!(img["frame"]["space"], space);
        assert_eq!(img["frame"]["source"], source_field);
        assert_eq!(m["boundary_loops"], json!([]), "closed");
        assert_eq!(m["non_manifold_edges"], 0);
        assert_eq!(m["components"], 1);

        let id = m["id"].as_str().unwrap().to_string();
        let mesh = mesh_vertices(&app, &id).await;
        // LPS to the source's RAS.
        let ras: Vec<Point3> = mesh
            .vertices()
            .iter()
            .map(|p| {
                if space == "LPS" {
                    [-p[0], -p[1], p[2]]
                } else {
                    *p
                }
            })
            .collect();
        let d = distance_stats(&ras, &source);
        println!(
            "{format}: {} vertices, to the source surface RMS {:.3} mm, p95 {:.3} mm, max {:.3} mm (voxel diagonal {diagonal:.3} mm)",
            ras.len(),
            d.rms,
            d.p95,
            d.max
        );
        assert!(
            d.max <= diagonal,
            "{format}: max {} > voxel diagonal",
            d.max
        );
        first_id.get_or_insert(id);
    }
    // The same file and label again: the same mesh.
    let (status, again) = app
        .upload_ok(files.nii_gz.clone(), Some("application/x-nifti"), "label=1")
        .await;
    assert_eq!(status, 200);
    assert_eq!(again["id"], first_id.clone().unwrap().as_str());

    // Preprocessing the extracted surface: the fitted B-spline stays within 0.1 mm RMS.
    let id = first_id.unwrap();
    let resp = app
        .client
        .post(app.url(&format!("/v1/meshes/{id}/preprocess")))
        .json(&json!({}))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 202);
    let job: Value = resp.json().await.unwrap();
    app.run_pending_jobs().await;
    let job = app.job(job["id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let sid = job["result"]["surface_id"].as_str().unwrap();
    let s: Value = app
        .get(&format!("/v1/surfaces/{sid}"))
        .await
        .json()
        .await
        .unwrap();
    let rms = s["fit_rms_mm"].as_f64().unwrap();
    println!(
        "preprocessed: fit RMS {rms:.4} mm, max {} mm",
        s["fit_max_mm"]
    );
    assert!(rms < 0.1, "fit RMS {rms}");
}

#[tokio::test]
async fn a_two_label_mask_gives_only_the_chosen_structure() {
    let Some(python) = python_with_writers() else {
        return;
    };
    let c = case(5);
    let dir = tempfile::tempdir().unwrap();
    let files = write_with_python(&python, dir.path(), &c.grid, &c.volume);
    let app = TestApp::spawn().await;
    let (centre, radius) = c.ball;
    let diagonal = (0.49f64 + 0.49 + 1.5625).sqrt();

    let (_, ball) = app
        .upload_ok(files.nii_gz.clone(), Some("application/x-nifti"), "label=2")
        .await;
    let mesh = mesh_vertices(&app, ball["id"].as_str().unwrap()).await;
    for p in mesh.vertices() {
        let d = (vec3::dist(*p, centre) - radius).abs();
        assert!(d <= diagonal, "a label-2 vertex {d} mm off the ball");
    }
    let (_, aorta) = app
        .upload_ok(files.nrrd.clone(), Some("application/x-nrrd"), "label=1")
        .await;
    let lps = mesh_vertices(&app, aorta["id"].as_str().unwrap()).await;
    for p in lps.vertices() {
        let ras = [-p[0], -p[1], p[2]];
        assert!(
            vec3::dist(ras, centre) > radius + diagonal,
            "the ball leaked into label 1"
        );
    }
    // Every non-zero voxel: both structures found, the larger (the aorta) kept.
    let (_, all) = app
        .upload_ok(files.nii_gz.clone(), Some("application/x-nifti"), "")
        .await;
    assert_eq!(all["image"]["components"], 2, "{all}");
    assert_eq!(all["image"]["label"], Value::Null);
    assert_eq!(all["vertices"], aorta["vertices"]);
    // A label the image does not have.
    let p = problem(
        app.upload(files.nii_gz.clone(), Some("application/x-nifti"), "label=9")
            .await,
        422,
    )
    .await;
    assert_eq!(p["code"], "image_empty_label");
    assert!(p["detail"].as_str().unwrap().contains("1, 2"), "{p}");
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

/// A small valid NIfTI-1 label image (a 6 x 6 x 6 block of label 1 in a 10^3 grid).
fn small_nifti() -> (Vec<u8>, usize) {
    let grid = Grid {
        dims: [10, 10, 10],
        affine: aorta_ssm::mesh::image::Affine::from_columns(
            [[0.7, 0.0, 0.0], [0.0, 0.7, 0.0], [0.0, 0.0, 1.25]],
            [-10.0, 20.0, 30.0],
        ),
    };
    let mut f = nifti1_header(&grid);
    let header_len = f.len();
    for k in 0..10 {
        for j in 0..10 {
            for i in 0..10 {
                let inside = [i, j, k].iter().all(|&x| (2..8).contains(&x));
                f.push(u8::from(inside));
            }
        }
    }
    (f, header_len)
}

#[tokio::test]
async fn bad_images_are_problems_and_the_server_keeps_serving() {
    let app = TestApp::spawn_with(|c| c.max_image_voxels = 64 * 64 * 64).await;
    let (good, h) = small_nifti();
    let set_i16 =
        |f: &mut Vec<u8>, at: usize, v: i16| f[at..at + 2].copy_from_slice(&v.to_le_bytes());
    let set_f32 =
        |f: &mut Vec<u8>, at: usize, v: f32| f[at..at + 4].copy_from_slice(&v.to_le_bytes());

    let mut lying = good.clone();
    set_i16(&mut lying, 46, 40); // dim[3] 10 -> 40: 3x the data there is
    let mut datatype = good.clone();
    set_i16(&mut datatype, 70, 32); // complex64
    set_i16(&mut datatype, 72, 64);
    let mut zero = good.clone();
    set_i16(&mut zero, 44, 0);
    let mut nan = good.clone();
    set_f32(&mut nan, 280 + 16 + 4, f32::NAN); // srow_y[1]
    let mut singular = good.clone();
    for c in 0..3 {
        set_f32(&mut singular, 280 + 32 + 4 * c, 0.0); // srow_z = 0: a flat transform
    }
    // A bomb: the header claims 2048^3 voxels and a gigabyte of zeros follows, compressed to
    // about ten megabytes: refused from the header, before decompressing the data.
    let mut bomb_header = good[..h].to_vec();
    for (i, d) in [2048i16, 2048, 2048].iter().enumerate() {
        set_i16(&mut bomb_header, 42 + 2 * i, *d);
    }
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(&bomb_header).unwrap();
    let zeros = vec![0u8; 1 << 20];
    for _ in 0..1024 {
        e.write_all(&zeros).unwrap();
    }
    let bomb = e.finish().unwrap();
    assert!(bomb.len() < 16 << 20, "{}", bomb.len());
    let mut empty = good[..h].to_vec();
    empty.resize(good.len(), 0);
    // The first deflate byte after the 10-byte gzip header: block type 3 is reserved.
    let mut corrupt = gzip(&good);
    corrupt[10] = 0xff;

    let nrrd_detached =
        b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 4 4 4\nencoding: raw\ndata file: mask.raw\n"
            .to_vec();
    let mut nrrd_short = b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 4 4 4\nspace: RAS\nspace directions: (1,0,0) (0,1,0) (0,0,1)\nencoding: raw\n\n".to_vec();
    nrrd_short.extend_from_slice(&[1u8; 20]);
    let nrrd_type =
        b"NRRD0004\ntype: block\ndimension: 3\nsizes: 4 4 4\nencoding: raw\n\n".to_vec();

    let nii = Some("application/x-nifti");
    let corpus: Vec<(&str, Vec<u8>, Option<&str>, u16, &str)> = vec![
        (
            "truncated header",
            good[..200].to_vec(),
            nii,
            400,
            "image_truncated",
        ),
        (
            "truncated data",
            good[..good.len() - 100].to_vec(),
            None,
            400,
            "image_data_length",
        ),
        (
            "truncated gzip",
            gzip(&good)[..120].to_vec(),
            nii,
            400,
            "image_bad_compression|image_data_length|image_truncated",
        ),
        (
            "lying header",
            lying.clone(),
            None,
            400,
            "image_data_length",
        ),
        (
            "lying header, gzip",
            gzip(&lying),
            None,
            400,
            "image_data_length",
        ),
        ("bad datatype", datatype, None, 422, "image_bad_datatype"),
        ("zero-sized", zero, None, 422, "image_zero_size"),
        (
            "NaN transform",
            gzip(&nan),
            None,
            422,
            "image_bad_transform",
        ),
        (
            "singular transform",
            singular,
            nii,
            422,
            "image_bad_transform",
        ),
        ("gzip bomb", bomb, None, 413, "image_too_large"),
        ("empty label", empty, None, 422, "image_empty_label"),
        ("corrupt gzip", corrupt, nii, 400, "image_bad_compression"),
        (
            "detached NRRD",
            nrrd_detached,
            None,
            422,
            "image_unsupported",
        ),
        (
            "short NRRD",
            nrrd_short,
            Some("application/x-nrrd"),
            400,
            "image_data_length",
        ),
        (
            "NRRD block type",
            nrrd_type,
            None,
            422,
            "image_bad_datatype",
        ),
    ];
    for (what, bytes, content_type, status, code) in corpus {
        let resp = app.upload(bytes, content_type, "").await;
        let p = problem(resp, status).await;
        let got = p["code"].as_str().unwrap_or("");
        assert!(code.split('|').any(|c| c == got), "{what}: {p}");
        app.assert_alive().await;
    }
    // Options: smoothing out of range, a label that is not a number.
    let p = problem(app.upload(good.clone(), None, "smooth=100").await, 400).await;
    assert_eq!(p["code"], "image_bad_option");
    problem(app.upload(good.clone(), None, "label=abc").await, 400).await;
    // The voxel limit is configurable: 64^3 here, so 80^3 is too large.
    let mut big = good[..h].to_vec();
    for i in 0..3 {
        set_i16(&mut big, 42 + 2 * i, 80);
    }
    big.resize(h + 80 * 80 * 80, 1);
    let p = problem(app.upload(big, None, "").await, 413).await;
    assert_eq!(p["code"], "image_too_large");

    // And a good image still goes in, by its bytes alone, smoothed or not.
    let (status, m) = app.upload_ok(good.clone(), None, "").await;
    assert_eq!(status, 201);
    assert_eq!(m["image"]["voxels"], 216);
    assert_eq!(m["image"]["component_voxels"], 216);
    assert_eq!(m["format"], "nifti-1");
    let (_, smoothed) = app.upload_ok(gzip(&good), None, "smooth=0.7").await;
    assert_eq!(smoothed["image"]["smooth_mm"], 0.7);
    assert_ne!(smoothed["id"], m["id"]);
}

/// Trains a model (`POST /v1/models`, correspondence `none`) from `ids` and returns its JSON.
async fn train_from(app: &TestApp, name: &str, ids: &[String]) -> Value {
    let resp = app
        .client
        .post(app.url("/v1/models"))
        // The synthetic solids are short tubes (about 55 mm long, 30 mm across): the trim's
        // aspect rule (2 by default) is relaxed for them. The roll is fixed by the shape, the cut
        // is exact, and the decimation keeps its triangles near equilateral (quality 0.4, not
        // 0.1: decimating a smooth mesh otherwise leaves a third of its faces long along the
        // axis, where the embedding crowds the parameters), so a voxel surface and a mesh of
        // one solid correspond alike.
        .json(&json!({"name": name, "mesh_ids": ids,
                      "preprocess": {"trim": {"min_aspect": 1.0},
                                     "decimate": {"min_quality": 0.4},
                                     "align": {"roll_weight": 0.05},
                                     "param": {"exact_cut": true}},
                      "correspondence": {"method": "none", "landmarks": 31}}))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 202);
    let accepted: Value = resp.json().await.unwrap();
    // One preprocess job per mesh, then the training.
    assert_eq!(app.run_pending_jobs().await, ids.len() + 1);
    let job = app.job(accepted["job"]["id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let id = accepted["model"]["id"].as_str().unwrap();
    let m: Value = app
        .get(&format!("/v1/models/{id}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(m["status"], "ready", "{m}");
    m
}

/// Issue 16: six synthetic aortas, each voxelized on an oblique CT-like grid (0.7 x 0.7 x 1.25
/// mm) and uploaded as a gzip NIfTI-1 label image (our own writer, the benchmark's), train a
/// model over HTTP from the mesh ids the uploads gave; the same six solids' surfaces, uploaded
/// as meshes, train another. Generalization, specificity and compactness of the two agree
/// within 10 % at every mode count.
#[tokio::test]
async fn models_from_label_images_and_from_meshes_agree() {
    let app = TestApp::spawn().await;
    let (mut from_images, mut from_meshes) = (Vec::new(), Vec::new());
    for seed in 1..=6u64 {
        let solid = SynthSolid::new(seed, [-25.0 + seed as f64, 140.0, -380.0]).unwrap();
        let (lo, hi) = solid.bounds();
        let grid = Grid::covering(lo, hi, [0.7, 0.7, 1.25], rotation([0.3, -0.2, 0.25]));
        let mut file = nifti1_header(&grid);
        file.extend_from_slice(&voxelize(&solid, &grid, 1));
        let (status, m) = app
            .upload_ok(gzip(&file), Some("application/x-nifti"), "")
            .await;
        assert_eq!(status, 201, "{m}");
        assert_eq!(m["image"]["dimensions"], json!(grid.dims), "{m}");
        from_images.push(m["id"].as_str().unwrap().to_string());
        let stl = aorta_ssm::mesh::io::write(
            &solid.surface(1.0),
            aorta_ssm::mesh::io::Format::Stl,
            aorta_ssm::mesh::io::Encoding::Binary,
        );
        let (_, m) = app.upload_ok(stl, Some("model/stl"), "").await;
        from_meshes.push(m["id"].as_str().unwrap().to_string());
    }
    let a = train_from(&app, "from images", &from_images).await;
    let b = train_from(&app, "from meshes", &from_meshes).await;
    assert_eq!(a["n_shapes"], 6);
    assert_eq!(
        a["provenance"]["inputs"].as_array().unwrap().len(),
        6,
        "{}",
        a["provenance"]
    );
    let mut worst: f64 = 0.0;
    for measure in ["generalization", "specificity", "compactness"] {
        let pa = a["evaluation"]["optimized"][measure].as_array().unwrap();
        let pb = b["evaluation"]["optimized"][measure].as_array().unwrap();
        assert_eq!(pa.len(), pb.len(), "{measure}");
        assert!(!pa.is_empty());
        for (x, y) in pa.iter().zip(pb) {
            assert_eq!(x["modes"], y["modes"]);
            let modes = x["modes"].clone();
            let (x, y) = (x["value"].as_f64().unwrap(), y["value"].as_f64().unwrap());
            let rel = (x - y).abs() / x.max(y);
            worst = worst.max(rel);
            println!(
                "{measure} at {modes} modes: from images {x:.4}, from meshes {y:.4} ({:.1} %)",
                100.0 * rel
            );
        }
    }
    println!("largest relative difference {:.1} %", 100.0 * worst);
    assert!(
        worst <= 0.10,
        "G/S/C differ by up to {:.1} %",
        100.0 * worst
    );
}
