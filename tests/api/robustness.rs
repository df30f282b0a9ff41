//! No request takes the server down (issue 12): structure-aware mutations of valid native model
//! files and of every mesh format answer 4xx problem+json, run in a child process under
//! `ulimit -v` so that a runaway allocation fails the test instead of passing by luck; and the
//! server is still up afterwards, with every job ended or queued and `/ready` 200.

use aorta_ssm::export::native::export_native;
use aorta_ssm::mesh::io::{Encoding, Format};
use proptest::prelude::*;
use serde_json::{Value, json};

use crate::helpers::{TestApp, problem, tube_bytes};
use crate::model_fixture::synth_model;

/// Address space of the child that runs the corpus: far more than any honest decode of these
/// small files needs (the server, its threads and SQLite included), far less than the
/// terabytes a header-given count used to ask for.
const CHILD_ADDRESS_SPACE_KB: u64 = 6 * 1024 * 1024;
const CHILD_ENV: &str = "AORTA_SSM_ROBUSTNESS_CHILD";

/// The issue's file: a valid-looking header with no modes, 10^12 shapes and `scores` of shape
/// `[10^12, 0]` (no bytes), padded to 720 bytes.
pub fn issue_720_byte_file() -> Vec<u8> {
    let arrays = json!([
        {"name": "mean", "dtype": "<f8", "shape": [1, 3], "offset": 0},
        {"name": "modes", "dtype": "<f8", "shape": [0, 1, 3], "offset": 0},
        {"name": "eigenvalues", "dtype": "<f8", "shape": [0], "offset": 0},
        {"name": "weights", "dtype": "<f8", "shape": [1], "offset": 0},
        {"name": "faces", "dtype": "<u8", "shape": [0, 3], "offset": 0},
        {"name": "scores", "dtype": "<f8", "shape": [1_000_000_000_000u64, 0], "offset": 0},
    ]);
    let header = json!({
        "grid": [1, 1], "n_landmarks": 1, "n_modes": 0, "n_shapes": 1_000_000_000_000u64,
        "metadata": {}, "arrays": arrays,
    });
    let mut file = with_header(&header, &[]);
    assert!(file.len() <= 720, "{}", file.len());
    file.resize(720, 0);
    file
}

/// A native file with `header` and `body` after it; the header is padded with spaces to
/// `pad_to` bytes when it is shorter, so array offsets of a mutated valid header stay right.
fn with_header_padded(header: &Value, body: &[u8], pad_to: usize) -> Vec<u8> {
    let mut h = serde_json::to_vec(header).unwrap();
    if h.len() < pad_to {
        h.resize(pad_to, b' ');
    }
    let mut out = b"AORTASSM".to_vec();
    out.extend_from_slice(&1u32.to_le_bytes());
    out.extend_from_slice(&(h.len() as u32).to_le_bytes());
    out.extend_from_slice(&h);
    out.extend_from_slice(body);
    out
}

fn with_header(header: &Value, body: &[u8]) -> Vec<u8> {
    with_header_padded(header, body, 0)
}

/// A valid native file and its parts.
struct NativeParts {
    file: Vec<u8>,
    header: Value,
    h_len: usize,
}

fn native_parts() -> NativeParts {
    let model = synth_model(4, [9, 7]);
    let file = export_native(&model, &json!({"note": "mutation corpus"}));
    let h_len = u32::from_le_bytes(file[12..16].try_into().unwrap()) as usize;
    let header: Value = serde_json::from_slice(&file[16..16 + h_len]).unwrap();
    NativeParts {
        file,
        header,
        h_len,
    }
}

/// One structural change of a native header; each breaks the file on its own.
#[derive(Debug, Clone)]
enum NativeMutation {
    Field(&'static str, Value),
    Grid(Value),
    Shape(usize, Value),
    Dtype(usize, &'static str),
    Offset(usize, Value),
    Rename(usize),
    Drop(usize),
    /// A second entry of the same name, with a wrong shape, listed first.
    ShadowedBy(usize, Value),
}

fn native_values(orig: u64) -> Vec<Value> {
    vec![
        json!(0),
        json!(1),
        json!(orig + 1),
        json!(orig.saturating_sub(1)),
        json!(1_000_000_000_000u64),
        json!(i64::MAX),
        json!(u64::MAX),
        json!(-1),
        json!(1.5),
        json!("7"),
        Value::Null,
    ]
}

fn native_mutations(parts: &NativeParts) -> Vec<NativeMutation> {
    let h = &parts.header;
    let mut out = Vec::new();
    for field in ["n_landmarks", "n_modes", "n_shapes"] {
        for v in native_values(h[field].as_u64().unwrap()) {
            // n_modes 1 less is still a mismatch with every modes/eigenvalues/scores shape.
            if v != h[field] {
                out.push(NativeMutation::Field(field, v));
            }
        }
    }
    for g in [
        json!([0, 0]),
        json!([1, 1]),
        json!([9, 8]),
        json!([1_000_000, 1_000_000]),
        json!([u64::MAX, 2]),
        json!([-1, 7]),
        json!([9, 7, 1]),
        json!([]),
    ] {
        out.push(NativeMutation::Grid(g));
    }
    let n_arrays = h["arrays"].as_array().unwrap().len();
    for k in 0..n_arrays {
        let shape = h["arrays"][k]["shape"].as_array().unwrap().clone();
        let mut shapes = vec![
            json!([]),
            json!([0]),
            json!([1]),
            json!([1_000_000_000_000u64, 0]),
            json!([1u64 << 62, 1u64 << 62]),
            json!([u64::MAX, 3]),
            json!([-1, 3]),
        ];
        let mut bigger = shape.clone();
        bigger[0] = json!(bigger[0].as_u64().unwrap() + 1);
        shapes.push(Value::Array(bigger));
        let mut extra = shape.clone();
        extra.push(json!(1));
        shapes.push(Value::Array(extra));
        let mut zeroed = shape.clone();
        zeroed[0] = json!(0);
        shapes.push(Value::Array(zeroed));
        for s in shapes {
            if s != Value::Array(shape.clone()) {
                out.push(NativeMutation::Shape(k, s));
            }
        }
        let dtype = h["arrays"][k]["dtype"].as_str().unwrap();
        for d in ["<f4", ">f8", "<i8", "", "<u8", "<f8"] {
            if d != dtype {
                out.push(NativeMutation::Dtype(k, d));
            }
        }
        let len = parts.file.len() as u64;
        for o in [
            json!(len),
            json!(len - 7),
            json!(u64::MAX),
            json!(i64::MAX),
            json!(-8),
            json!("0"),
        ] {
            out.push(NativeMutation::Offset(k, o));
        }
        out.push(NativeMutation::Rename(k));
        out.push(NativeMutation::Drop(k));
        out.push(NativeMutation::ShadowedBy(
            k,
            json!([1_000_000_000_000u64, 0]),
        ));
    }
    out
}

fn apply_native(header: &mut Value, m: &NativeMutation) {
    match m {
        NativeMutation::Field(f, v) => header[*f] = v.clone(),
        NativeMutation::Grid(g) => header["grid"] = g.clone(),
        NativeMutation::Shape(k, s) => header["arrays"][*k]["shape"] = s.clone(),
        NativeMutation::Dtype(k, d) => header["arrays"][*k]["dtype"] = json!(d),
        NativeMutation::Offset(k, o) => header["arrays"][*k]["offset"] = o.clone(),
        NativeMutation::Rename(k) => header["arrays"][*k]["name"] = json!("renamed"),
        NativeMutation::Drop(k) => {
            // Dropping by name keeps the other indices meaningful for combined mutations.
            header["arrays"][*k]["name"] = json!("dropped");
            header["arrays"][*k]["shape"] = json!([0]);
        }
        NativeMutation::ShadowedBy(k, s) => {
            let mut shadow = header["arrays"][*k].clone();
            shadow["shape"] = s.clone();
            header["arrays"].as_array_mut().unwrap().insert(0, shadow);
        }
    }
}

/// Whole-file damage: header length, version, magic and truncation.
fn native_byte_cases(parts: &NativeParts) -> Vec<(String, Vec<u8>)> {
    let f = &parts.file;
    let mut out = vec![(
        "the issue's 720-byte file".to_string(),
        issue_720_byte_file(),
    )];
    // The header is padded with spaces, so a length a few bytes off can still be valid JSON;
    // these reach into the JSON itself or well into the arrays.
    for h_len in [
        0u32,
        1,
        u32::MAX,
        parts.h_len as u32 + 64,
        parts.h_len as u32 - 300,
    ] {
        let mut b = f.clone();
        b[12..16].copy_from_slice(&h_len.to_le_bytes());
        out.push((format!("header length {h_len}"), b));
    }
    for v in [0u32, 2, u32::MAX] {
        let mut b = f.clone();
        b[8..12].copy_from_slice(&v.to_le_bytes());
        out.push((format!("version {v}"), b));
    }
    let mut b = f.clone();
    b[0] = b'X';
    out.push(("magic".into(), b));
    for cut in [0, 8, 15, 16, 17, 16 + parts.h_len, f.len() / 2, f.len() - 1] {
        out.push((format!("cut at {cut}"), f[..cut].to_vec()));
    }
    let mut b = f.clone();
    b[16] = b'[';
    out.push(("header not an object".into(), b));
    out
}

fn native_file(parts: &NativeParts, mutations: &[NativeMutation]) -> Vec<u8> {
    let mut header = parts.header.clone();
    for m in mutations {
        apply_native(&mut header, m);
    }
    with_header_padded(&header, &parts.file[16 + parts.h_len..], parts.h_len)
}

/// `bytes` with the first `from` (in the text part) replaced by `to`.
fn replace_once(bytes: &[u8], from: &str, to: &str) -> Vec<u8> {
    let from = from.as_bytes();
    let at = bytes
        .windows(from.len())
        .position(|w| w == from)
        .unwrap_or_else(|| panic!("`{}` not in the file", String::from_utf8_lossy(from)));
    let mut out = bytes[..at].to_vec();
    out.extend_from_slice(to.as_bytes());
    out.extend_from_slice(&bytes[at + from.len()..]);
    out
}

const HUGE_COUNTS: [&str; 7] = [
    "0",
    "1",
    "1000000000000",
    "9223372036854775807",
    "18446744073709551616",
    "-1",
    "1.5",
];

/// A binary (big-endian) classic VTK POLYDATA of the small tube, as other writers make it.
fn binary_vtk() -> Vec<u8> {
    let tube = crate::helpers::tube(12, 4);
    let mut out = format!(
        "# vtk DataFile Version 3.0\nbinary tube\nBINARY\nDATASET POLYDATA\nPOINTS {} float\n",
        tube.n_vertices()
    )
    .into_bytes();
    for p in tube.vertices() {
        for c in p {
            out.extend_from_slice(&(*c as f32).to_be_bytes());
        }
    }
    out.extend_from_slice(
        format!("\nPOLYGONS {} {}\n", tube.n_faces(), 4 * tube.n_faces()).as_bytes(),
    );
    for f in tube.faces() {
        out.extend_from_slice(&3i32.to_be_bytes());
        for &i in f {
            out.extend_from_slice(&(i as i32).to_be_bytes());
        }
    }
    out.push(b'\n');
    out
}

/// Structure-aware mutations of valid files of every format: each header count set to 0, 1,
/// huge, negative, fractional and off by one; list, cell and field sizes blown up; values made
/// non-finite; records cut. `(label, bytes, content type)`.
fn mesh_cases() -> Vec<(String, Vec<u8>, &'static str)> {
    let mut out = Vec::new();
    let n_v: usize = 60; // tube(12, 4)
    let n_f: usize = 96;
    let counts = |extra: &[usize]| -> Vec<String> {
        HUGE_COUNTS
            .iter()
            .map(|s| s.to_string())
            .chain(extra.iter().map(|n| n.to_string()))
            .collect()
    };
    let mut push = |label: String, bytes: Vec<u8>, ct: &'static str| out.push((label, bytes, ct));

    // STL binary: the triangle count against the size, and non-finite coordinates.
    let stl = tube_bytes(Format::Stl, Encoding::Binary);
    for n in [
        0u32,
        1,
        n_f as u32 - 1,
        n_f as u32 + 1,
        u32::MAX,
        i32::MAX as u32,
    ] {
        let mut b = stl.clone();
        b[80..84].copy_from_slice(&n.to_le_bytes());
        push(format!("stl count {n}"), b, "model/stl");
    }
    for cut in [84, 85, 84 + 50 * 3 + 1, stl.len() - 1] {
        push(format!("stl cut {cut}"), stl[..cut].to_vec(), "model/stl");
    }
    for x in [f32::NAN, f32::INFINITY] {
        let mut b = stl.clone();
        b[84 + 12..84 + 16].copy_from_slice(&x.to_le_bytes());
        push(format!("stl coordinate {x}"), b, "model/stl");
    }
    // STL ASCII.
    let stla = tube_bytes(Format::Stl, Encoding::Ascii);
    let first_vertex = {
        let s = String::from_utf8_lossy(&stla);
        let line = s
            .lines()
            .find(|l| l.trim_start().starts_with("vertex"))
            .unwrap();
        line.trim_start().to_string()
    };
    for v in ["vertex 1e999 0 0", "vertex nan 0 0", "vertex 1 2", "vertex"] {
        push(
            format!("stl ascii `{v}`"),
            replace_once(&stla, &first_vertex, v),
            "model/stl",
        );
    }
    push(
        "stl ascii no endloop".into(),
        replace_once(&stla, "endloop", "endlop"),
        "model/stl",
    );

    // OBJ: indices out of range, zero, negative past the start, overflowing; a lone polygon
    // of a hundred thousand corners (fans past a small face limit).
    let obj = tube_bytes(Format::Obj, Encoding::Ascii);
    let first_face = {
        let s = String::from_utf8_lossy(&obj);
        s.lines().find(|l| l.starts_with("f ")).unwrap().to_string()
    };
    for f in [
        "f 0 1 2",
        "f -1000000 1 2",
        "f 1 2 99999999999999999999",
        "f 1 2 1000000",
        "f 1 2",
        "f 1/1/1 2//2 x",
    ] {
        push(
            format!("obj `{f}`"),
            replace_once(&obj, &first_face, f),
            "model/obj",
        );
    }
    push(
        "obj nan vertex".into(),
        replace_once(&obj, "v ", "v nan 0 0\nv "),
        "model/obj",
    );
    let mut long_face = obj.clone();
    long_face.extend_from_slice(b"f");
    for _ in 0..100_000 {
        long_face.extend_from_slice(b" 1");
    }
    long_face.push(b'\n');
    push(
        "obj polygon of 100000 corners".into(),
        long_face,
        "model/obj",
    );

    // PLY, every body: element counts, list types, an element of no properties with a huge
    // count (it used to loop for ever), a format that disagrees with the body.
    for (enc, name) in [
        (Encoding::Ascii, "ascii"),
        (Encoding::Binary, "binary_little_endian"),
    ] {
        let ply = tube_bytes(Format::Ply, enc);
        for c in counts(&[n_v - 1, n_v + 1]) {
            push(
                format!("ply {name} vertex count {c}"),
                replace_once(
                    &ply,
                    &format!("element vertex {n_v}"),
                    &format!("element vertex {c}"),
                ),
                "application/x-ply",
            );
        }
        for c in counts(&[n_f + 1]) {
            push(
                format!("ply {name} face count {c}"),
                replace_once(
                    &ply,
                    &format!("element face {n_f}"),
                    &format!("element face {c}"),
                ),
                "application/x-ply",
            );
        }
        for list in [
            "property list int int vertex_indices",
            "property list uchar double vertex_indices",
            "property list uint64 int vertex_indices",
            "property list uchar vertex_indices",
        ] {
            push(
                format!("ply {name} `{list}`"),
                replace_once(&ply, "property list uchar int vertex_indices", list),
                "application/x-ply",
            );
        }
        for extra in [
            "element junk 9223372036854775807\n",
            "element junk 1000000000000\nproperty float a\n",
            "element junk 1000000000000\nproperty list int int a\n",
        ] {
            push(
                format!("ply {name} `{}`", extra.trim()),
                replace_once(&ply, "end_header\n", &format!("{extra}end_header\n")),
                "application/x-ply",
            );
        }
        let other = if enc == Encoding::Ascii {
            "binary_big_endian"
        } else {
            "ascii"
        };
        push(
            format!("ply {name} declared {other}"),
            replace_once(&ply, &format!("format {name}"), &format!("format {other}")),
            "application/x-ply",
        );
        push(
            format!("ply {name} cut"),
            ply[..ply.len() - 5].to_vec(),
            "application/x-ply",
        );
    }
    // A binary PLY whose first face says 255 (then 0) corners.
    let plyb = tube_bytes(Format::Ply, Encoding::Binary);
    let body = plyb.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    for k in [255u8, 0, 2] {
        let mut b = plyb.clone();
        b[body + 24 * n_v] = k;
        push(
            format!("ply binary first face of {k}"),
            b,
            "application/x-ply",
        );
    }

    // VTK ASCII and binary: POINTS, POLYGONS and skipped sections with blown-up sizes.
    let vtk = tube_bytes(Format::Vtk, Encoding::Ascii);
    let vtkb = binary_vtk();
    for (label, file, points) in [
        ("ascii", &vtk, format!("POINTS {n_v} double")),
        ("binary", &vtkb, format!("POINTS {n_v} float")),
    ] {
        for c in counts(&[n_v + 1]) {
            push(
                format!("vtk {label} points {c}"),
                replace_once(file, &points, &points.replace(&n_v.to_string(), &c)),
                "application/vnd.vtk",
            );
        }
        let polygons = format!("POLYGONS {n_f} {}", 4 * n_f);
        for p in [
            format!("POLYGONS {} {}", n_f + 1, 4 * n_f),
            format!("POLYGONS {n_f} {}", 4000 * n_f),
            "POLYGONS 1000000000000 4".to_string(),
            "POLYGONS 1 9223372036854775807".to_string(),
            format!("POLYGONS -1 {}", 4 * n_f),
            "POLYGONS 0 0".to_string(),
        ] {
            push(
                format!("vtk {label} `{p}`"),
                replace_once(file, &polygons, &p),
                "application/vnd.vtk",
            );
        }
        for extra in [
            "FIELD f 1\nx 1000000000 1000000000 double\n",
            "FIELD f 9223372036854775807\n",
            "VERTICES 1000000000000 1000000000000\n",
            "LINES 1 2\n2 0\n",
            "METADATA\nINFORMATION 1000000000000\n\n",
        ] {
            push(
                format!("vtk {label} `{}`", extra.lines().next().unwrap()),
                replace_once(file, &points, &format!("{extra}{points}")),
                "application/vnd.vtk",
            );
        }
        push(
            format!("vtk {label} cut"),
            file[..file.len() - 9].to_vec(),
            "application/vnd.vtk",
        );
    }
    // The 5.1 layout with offsets that lie.
    let modern_head = format!(
        "# vtk DataFile Version 5.1\nm\nASCII\nDATASET POLYDATA\nPOINTS 3 double\n0 0 0 1 0 0 0 1 0\n"
    );
    for cells in [
        "POLYGONS 2 3\nOFFSETS vtktypeint64\n0 3\nCONNECTIVITY vtktypeint64\n0 1 2\n",
        "POLYGONS 1000000000000 3\nOFFSETS vtktypeint64\n0 3\nCONNECTIVITY vtktypeint64\n0 1 2\n",
        "POLYGONS 2 1000000000000\nOFFSETS vtktypeint64\n0 1000000000000\nCONNECTIVITY vtktypeint64\n0 1 2\n",
        "POLYGONS 2 3\nOFFSETS vtktypeint64\n0 -3\nCONNECTIVITY vtktypeint64\n0 1 2\n",
        "POLYGONS 2 3\nOFFSETS vtktypeint64\n3 0\nCONNECTIVITY vtktypeint64\n0 1 2\n",
    ] {
        push(
            format!("vtk 5.1 `{}`", cells.lines().next().unwrap()),
            format!("{modern_head}{cells}").into_bytes(),
            "application/vnd.vtk",
        );
    }
    out
}

/// Uploads every mesh case and imports every native case (one at a time and, through
/// proptest, several mutations at once); every answer is a 4xx problem+json (a mesh mutation
/// that leaves a valid file may answer 2xx), never a 5xx or a dropped connection.
async fn run_corpus(app: &TestApp) -> (usize, usize) {
    let mut n = 0;
    for (label, bytes, ct) in mesh_cases() {
        let resp = app.upload(bytes, Some(ct), "").await;
        let status = resp.status().as_u16();
        if status >= 400 {
            assert!(status < 500, "{label}: {status}");
            problem(resp, status).await;
        } else {
            assert!(status == 200 || status == 201, "{label}: {status}");
        }
        n += 1;
    }
    let parts = native_parts();
    let mut files: Vec<(String, Vec<u8>)> = native_byte_cases(&parts);
    for m in native_mutations(&parts) {
        files.push((format!("{m:?}"), native_file(&parts, &[m])));
    }
    let mut m = 0;
    for (label, bytes) in files {
        let resp = import(app, bytes).await;
        let status = resp.status().as_u16();
        assert!((400..500).contains(&status), "{label}: {status}");
        problem(resp, status).await;
        m += 1;
    }
    (n, m)
}

async fn import(app: &TestApp, bytes: Vec<u8>) -> reqwest::Response {
    app.client
        .post(app.url("/v1/models/import"))
        .body(bytes)
        .send()
        .await
        .expect("the server answers")
}

/// The invariants that must hold after any amount of bad input: alive, ready, every job ended
/// or queued (nothing left running without a worker), no model `training` without a live job.
pub async fn assert_settled(app: &TestApp) {
    app.assert_alive().await;
    assert_eq!(app.get("/ready").await.status(), 200);
    let jobs: Value = app.get("/v1/jobs?limit=200").await.json().await.unwrap();
    let mut live = std::collections::HashSet::new();
    for j in jobs["items"].as_array().unwrap() {
        let state = j["state"].as_str().unwrap();
        assert!(
            ["queued", "succeeded", "failed", "cancelled"].contains(&state),
            "job left {state}: {j}"
        );
        if state == "queued" {
            live.insert(j["id"].as_str().unwrap().to_string());
        }
    }
    let models: Value = app.get("/v1/models?limit=200").await.json().await.unwrap();
    for m in models["items"].as_array().unwrap() {
        if m["status"] == "training" {
            assert!(
                live.contains(m["job_id"].as_str().unwrap()),
                "model training without a live job: {m}"
            );
        }
    }
}

/// The corpus itself; the parent test below runs it in a child process under `ulimit -v`.
#[test]
#[ignore = "run by decoder_mutations_answer_4xx_under_a_memory_limit in a memory-limited child"]
fn mutation_corpus_in_memory_limited_child() {
    if std::env::var_os(CHILD_ENV).is_none() {
        return;
    }
    // The guard is real: this process cannot even reserve 64 GiB.
    let mut probe: Vec<u8> = Vec::new();
    assert!(
        probe.try_reserve_exact(64 << 30).is_err(),
        "the address-space limit is not in force"
    );
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        // A small face limit, so the long OBJ polygon is refused by the limit, not by size.
        let app = TestApp::spawn_with(|c| c.max_faces = 50_000).await;
        let (meshes, natives) = run_corpus(&app).await;
        println!("corpus: {meshes} mesh files, {natives} native files");
        assert_settled(&app).await;
    });
    // Several mutations at once: still refused, server still serving.
    let app = rt.block_on(TestApp::spawn());
    let parts = native_parts();
    let all = native_mutations(&parts);
    let n = all.len();
    let config = ProptestConfig {
        cases: 64,
        ..ProptestConfig::default()
    };
    proptest!(config, |(picks in proptest::collection::vec(0..n, 1..4))| {
        let mut ms: Vec<NativeMutation> = picks.iter().map(|&i| all[i].clone()).collect();
        // A shadow is inserted at index 0 and shifts the others: applied last, so every other
        // mutation's index still names the array it was made for (a rename applied after a
        // shadow would rename the shadow away and leave a valid file).
        ms.sort_by_key(|m| matches!(m, NativeMutation::ShadowedBy(..)));
        let file = native_file(&parts, &ms);
        let status = rt.block_on(async {
            let resp = import(&app, file).await;
            let status = resp.status().as_u16();
            if status >= 400 {
                problem(resp, status).await;
            }
            status
        });
        prop_assert!((400..500).contains(&status), "{ms:?}: {status}");
    });
    rt.block_on(assert_settled(&app));
}

#[test]
fn decoder_mutations_answer_4xx_under_a_memory_limit() {
    let exe = std::env::current_exe().unwrap();
    let out = std::process::Command::new("sh")
        .arg("-c")
        .arg(format!(
            "ulimit -v {CHILD_ADDRESS_SPACE_KB} && exec \"$0\" \"$@\""
        ))
        .arg(&exe)
        .args([
            "robustness::mutation_corpus_in_memory_limited_child",
            "--exact",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, "1")
        // glibc reserves 64 MiB of address space per malloc arena and thread; two arenas keep
        // the child's honest footprint small next to the limit.
        .env("MALLOC_ARENA_MAX", "2")
        .output()
        .expect("the test binary runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stdout.contains("1 passed"),
        "the memory-limited corpus failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
    let line = stdout
        .lines()
        .find(|l| l.starts_with("corpus:"))
        .unwrap_or("corpus: ?");
    println!("{line} under ulimit -v {CHILD_ADDRESS_SPACE_KB}");
}

#[tokio::test]
async fn r12_the_720_byte_import_is_a_problem_and_the_server_keeps_serving() {
    let app = TestApp::spawn().await;
    let file = issue_720_byte_file();
    assert_eq!(file.len(), 720);
    let p = problem(import(&app, file).await, 400).await;
    assert_eq!(p["code"], "bad_model_file");
    assert!(p["detail"].as_str().unwrap().contains("n_shapes"), "{p}");
    app.assert_alive().await;
    assert_eq!(app.get("/ready").await.status(), 200);
}

/// A process that dies between a model's row and its training job's insert (the row names
/// the job before the job exists) leaves a model `training` with no job; the next start
/// settles it as `failed` with the reason, and leaves a model with a live job alone.
#[tokio::test]
async fn a_model_whose_job_was_never_queued_is_settled_at_the_restart() {
    use aorta_ssm::service::store::models::{self, ModelRecord, ModelStatus};

    let dir = tempfile::tempdir().unwrap();
    let app = TestApp::spawn_in(dir.path(), |_| {}).await;
    let mut ids = Vec::new();
    for n in [10, 11, 12] {
        let bytes =
            aorta_ssm::mesh::io::write(&crate::helpers::tube(n, 4), Format::Obj, Encoding::Ascii);
        let (_, m) = app.upload_ok(bytes, Some("model/obj"), "").await;
        ids.push(m["id"].as_str().unwrap().to_string());
    }
    let resp = app
        .client
        .post(app.url("/v1/models"))
        .json(&json!({"name": "live", "mesh_ids": ids, "correspondence": {"method": "none"}}))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 202);
    let accepted: Value = resp.json().await.unwrap();
    let live = accepted["model"]["id"].as_str().unwrap().to_string();
    assert_eq!(accepted["model"]["job_id"], accepted["job"]["id"]);

    // The state a crash between the two inserts leaves: the model row, naming a job id that
    // was never inserted.
    let orphan = uuid::Uuid::new_v4().to_string();
    let now = aorta_ssm::service::store::now_ms();
    models::insert(
        &app.state().db,
        &ModelRecord {
            id: orphan.clone(),
            tenant_id: "default".into(),
            name: "orphan".into(),
            status: ModelStatus::Training,
            job_id: uuid::Uuid::new_v4().to_string(),
            request: json!({"mesh_ids": ids}),
            summary: None,
            error: None,
            created_at: now,
            updated_at: now,
        },
    )
    .await
    .unwrap();
    let m: Value = app
        .get(&format!("/v1/models/{orphan}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(m["status"], "training");
    app.stop().await;

    let app = TestApp::spawn_in(dir.path(), |_| {}).await;
    let m: Value = app
        .get(&format!("/v1/models/{orphan}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(m["status"], "failed", "{m}");
    assert!(m["error"].as_str().unwrap().contains("never queued"), "{m}");
    let m: Value = app
        .get(&format!("/v1/models/{live}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(
        m["status"], "training",
        "a model with a queued job is left to it: {m}"
    );
    assert_settled(&app).await;
}
