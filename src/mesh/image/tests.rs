//! Readers against hand-built headers (known fields, both byte orders, gzip), every bad-input
//! error, and the extraction's invariants: closed, manifold, outward, within the voxel cell.

use std::io::Write;

use proptest::prelude::*;

use super::*;
use crate::mesh::Topology;
use crate::mesh::report::measure;

/// A NIfTI-1 header (348 bytes + 4 extender bytes) for a 3-D `dims` image, little-endian.
fn nifti1(dims: [i16; 3], datatype: i16, bitpix: i16, srow: Option<[[f32; 4]; 3]>) -> Vec<u8> {
    let mut h = vec![0u8; 352];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    let dim = [3, dims[0], dims[1], dims[2], 1, 1, 1, 1];
    for (i, d) in dim.iter().enumerate() {
        h[40 + 2 * i..42 + 2 * i].copy_from_slice(&d.to_le_bytes());
    }
    h[70..72].copy_from_slice(&datatype.to_le_bytes());
    h[72..74].copy_from_slice(&bitpix.to_le_bytes());
    let pixdim = [1.0f32, 0.7, 0.7, 1.25, 0.0, 0.0, 0.0, 0.0];
    for (i, p) in pixdim.iter().enumerate() {
        h[76 + 4 * i..80 + 4 * i].copy_from_slice(&p.to_le_bytes());
    }
    h[108..112].copy_from_slice(&352f32.to_le_bytes());
    h[123] = 2; // mm
    if let Some(s) = srow {
        h[254..256].copy_from_slice(&1i16.to_le_bytes());
        for (r, row) in s.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                let at = 280 + 16 * r + 4 * c;
                h[at..at + 4].copy_from_slice(&v.to_le_bytes());
            }
        }
    }
    h[344..348].copy_from_slice(b"n+1\0");
    h
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

/// A 6 x 5 x 4 uint8 image with label 1 in a 2 x 2 x 2 block and label 2 in one voxel.
fn small_volume() -> ([i16; 3], Vec<u8>) {
    let dims = [6i16, 5, 4];
    let mut v = vec![0u8; 6 * 5 * 4];
    for k in 1..3 {
        for j in 1..3 {
            for i in 1..3 {
                v[i + 6 * (j + 5 * k)] = 1;
            }
        }
    }
    v[4 + 6 * (3 + 5 * 2)] = 2;
    (dims, v)
}

const SROW: [[f32; 4]; 3] = [
    [0.0, -0.7, 0.0, 10.0],
    [0.7, 0.0, 0.0, -20.0],
    [0.0, 0.0, 1.25, 30.0],
];

fn limits() -> ImageLimits {
    ImageLimits::default()
}

#[test]
fn nifti1_sform_labels_and_gzip() {
    let (dims, v) = small_volume();
    let mut file = nifti1(dims, 2, 8, Some(SROW));
    file.extend_from_slice(&v);
    for bytes in [file.clone(), gzip(&file)] {
        assert_eq!(detect(&bytes), Some(ImageFormat::Nifti));
        let m = read_mask(&bytes, None, None, &limits()).unwrap();
        assert_eq!(m.header.dims, [6, 5, 4]);
        assert_eq!(m.header.frame.source, "sform");
        assert_eq!(m.header.frame.space, "RAS");
        assert_eq!(m.mask.count(), 9);
        assert_eq!(m.labels.sorted(), vec![1.0, 2.0]);
        let one = read_mask(&bytes, None, Some(1.0), &limits()).unwrap();
        assert_eq!(one.mask.count(), 8);
        let a = m.header.affine;
        assert_eq!(
            a.apply([1.0, 0.0, 0.0]),
            [10.0, -20.0 + 0.7f32 as f64, 30.0]
        );
        let s = a.spacing();
        assert!((s[0] - 0.7).abs() < 1e-6 && (s[2] - 1.25).abs() < 1e-6);
    }
}

#[test]
fn nifti1_big_endian_int16_and_qform() {
    let (dims, v) = small_volume();
    let mut h = nifti1(dims, 4, 16, None);
    // Quarter turn about z by the qform: b = c = 0, d = sin(45 deg); qfac 1; offsets.
    h[252..254].copy_from_slice(&1i16.to_le_bytes());
    h[264..268].copy_from_slice(&(std::f32::consts::FRAC_1_SQRT_2).to_le_bytes());
    h[268..272].copy_from_slice(&5f32.to_le_bytes());
    // Swap every field to big-endian by rewriting from a parsed little-endian copy.
    let mut be = h.clone();
    let swap = |b: &mut [u8], at: usize, n: usize| b[at..at + n].reverse();
    swap(&mut be, 0, 4);
    for i in 0..8 {
        swap(&mut be, 40 + 2 * i, 2);
    }
    swap(&mut be, 70, 2);
    swap(&mut be, 72, 2);
    for i in 0..8 {
        swap(&mut be, 76 + 4 * i, 4);
    }
    swap(&mut be, 108, 4);
    swap(&mut be, 252, 2);
    swap(&mut be, 254, 2);
    for i in 0..6 {
        swap(&mut be, 256 + 4 * i, 4);
    }
    for x in &v {
        be.extend_from_slice(&(*x as i16).to_be_bytes());
    }
    let m = read_mask(&be, Some(ImageFormat::Nifti), None, &limits()).unwrap();
    assert!(m.header.big_endian);
    assert_eq!(m.header.scalar, Scalar::I16);
    assert_eq!(m.header.frame.source, "qform");
    assert_eq!(m.mask.count(), 9);
    // i steps along +y, j along -x.
    let p = m.header.affine.apply([1.0, 1.0, 0.0]);
    assert!(
        (p[0] - (5.0 - 0.7)).abs() < 1e-5 && (p[1] - 0.7).abs() < 1e-5,
        "{p:?}"
    );
}

/// A NIfTI-2 header written field by field at the version-2 offsets.
fn nifti2(dims: [i64; 3], datatype: i16, bitpix: i16) -> Vec<u8> {
    let mut h = vec![0u8; 544];
    h[0..4].copy_from_slice(&540i32.to_le_bytes());
    h[4..12].copy_from_slice(b"n+2\0\r\n\x1a\n");
    h[12..14].copy_from_slice(&datatype.to_le_bytes());
    h[14..16].copy_from_slice(&bitpix.to_le_bytes());
    let dim = [3, dims[0], dims[1], dims[2], 1, 1, 1, 1];
    for (i, d) in dim.iter().enumerate() {
        h[16 + 8 * i..24 + 8 * i].copy_from_slice(&d.to_le_bytes());
    }
    for (i, p) in [1.0f64, 2.0, 3.0, 4.0].iter().enumerate() {
        h[104 + 8 * i..112 + 8 * i].copy_from_slice(&p.to_le_bytes());
    }
    h[168..176].copy_from_slice(&544i64.to_le_bytes());
    h[348..352].copy_from_slice(&2i32.to_le_bytes()); // sform aligned_anat
    let srow = [
        [2.0f64, 0.0, 0.0, -1.0],
        [0.0, 3.0, 0.0, -2.0],
        [0.0, 0.0, 4.0, -3.0],
    ];
    for (r, row) in srow.iter().enumerate() {
        for (c, v) in row.iter().enumerate() {
            let at = 400 + 32 * r + 8 * c;
            h[at..at + 8].copy_from_slice(&v.to_le_bytes());
        }
    }
    h[500..504].copy_from_slice(&2i32.to_le_bytes());
    h
}

#[test]
fn nifti2_float32() {
    let (dims, v) = small_volume();
    let mut file = nifti2(dims.map(|d| d as i64), 16, 32);
    for x in &v {
        file.extend_from_slice(&(*x as f32).to_le_bytes());
    }
    let m = read_mask(&gzip(&file), None, Some(2.0), &limits()).unwrap();
    assert_eq!(m.header.kind, ImageKind::Nifti2);
    assert_eq!(m.header.frame.code.as_deref(), Some("aligned_anat"));
    assert_eq!(m.mask.count(), 1);
    assert_eq!(m.header.affine.apply([1.0, 1.0, 1.0]), [1.0, 1.0, 1.0]);
}

fn nrrd_file(header_extra: &str, encoding: &str, data: &[u8]) -> Vec<u8> {
    let mut f = format!(
        "NRRD0004\n# made by a test\ntype: unsigned char\ndimension: 3\nspace: left-posterior-superior\nsizes: 6 5 4\nspace directions: (0.7,0,0) (0, 0.7, 0) (0,0,1.25)\nspace origin: (-10,-20,30)\nkinds: domain domain domain\n{header_extra}encoding: {encoding}\nSegment0_Name:=aorta\n\n"
    )
    .into_bytes();
    f.extend_from_slice(data);
    f
}

#[test]
fn nrrd_raw_gzip_ascii() {
    let (_, v) = small_volume();
    let ascii: String = v.iter().map(|x| format!("{x} ")).collect();
    for f in [
        nrrd_file("", "raw", &v),
        nrrd_file("", "gzip", &gzip(&v)),
        nrrd_file("", "ascii", ascii.as_bytes()),
    ] {
        assert_eq!(detect(&f), Some(ImageFormat::Nrrd));
        let m = read_mask(&f, None, Some(1.0), &limits()).unwrap();
        assert_eq!(m.header.frame.space, "LPS");
        assert_eq!(m.mask.count(), 8);
        assert_eq!(m.header.affine.apply([0.0; 3]), [-10.0, -20.0, 30.0]);
    }
}

#[test]
fn nrrd_layer_axis() {
    // Two layers per voxel (Slicer's overlapping segments): label 3 only in the second.
    let mut data = vec![0u8; 2 * 8];
    data[2 * 5 + 1] = 3;
    let f = format!(
        "NRRD0005\ntype: uint8\ndimension: 4\nspace: RAS\nsizes: 2 2 2 2\nspace directions: none (1,0,0) (0,1,0) (0,0,1)\nkinds: list domain domain domain\nencoding: raw\n\n"
    );
    let mut f = f.into_bytes();
    f.extend_from_slice(&data);
    let m = read_mask(&f, None, Some(3.0), &limits()).unwrap();
    assert_eq!(m.header.components, 2);
    assert_eq!(m.mask.count(), 1);
    assert!(m.mask.get(1, 0, 1));
}

fn code_of(bytes: &[u8], label: Option<f64>, limits: &ImageLimits) -> &'static str {
    surface_from_image(
        bytes,
        None,
        &MaskOptions {
            label,
            smooth_mm: 0.0,
        },
        limits,
    )
    .map(|_| "ok")
    .unwrap_or_else(|e| e.code())
}

#[test]
fn bad_images_have_their_own_codes() {
    let (dims, v) = small_volume();
    let mut good = nifti1(dims, 2, 8, Some(SROW));
    good.extend_from_slice(&v);
    let l = limits();
    assert_eq!(code_of(&good, None, &l), "ok");
    assert_eq!(code_of(&good[..200], None, &l), "image_truncated");
    assert_eq!(code_of(&gzip(&good[..200]), None, &l), "image_truncated");
    assert_eq!(
        code_of(&good[..good.len() - 7], None, &l),
        "image_data_length"
    );
    assert_eq!(
        code_of(&gzip(&good[..good.len() - 7]), None, &l),
        "image_data_length"
    );
    let mut lying = nifti1([6, 5, 40], 2, 8, Some(SROW));
    lying.extend_from_slice(&v);
    assert_eq!(code_of(&lying, None, &l), "image_data_length");
    let mut complex = nifti1(dims, 32, 64, Some(SROW));
    complex.extend_from_slice(&v);
    assert_eq!(code_of(&complex, None, &l), "image_bad_datatype");
    let mut zero = nifti1([6, 0, 4], 2, 8, Some(SROW));
    zero.extend_from_slice(&v);
    assert_eq!(code_of(&zero, None, &l), "image_zero_size");
    let mut nan = SROW;
    nan[1][1] = f32::NAN;
    let mut nan_file = nifti1(dims, 2, 8, Some(nan));
    nan_file.extend_from_slice(&v);
    assert_eq!(code_of(&nan_file, None, &l), "image_bad_transform");
    let mut flat = SROW;
    flat[2] = [0.0, 0.0, 0.0, 30.0];
    let mut flat_file = nifti1(dims, 2, 8, Some(flat));
    flat_file.extend_from_slice(&v);
    assert_eq!(code_of(&flat_file, None, &l), "image_bad_transform");
    assert_eq!(code_of(&good, Some(7.0), &l), "image_empty_label");
    let mut empty = nifti1(dims, 2, 8, Some(SROW));
    empty.extend_from_slice(&vec![0u8; v.len()]);
    assert_eq!(code_of(&empty, None, &l), "image_empty_label");
    // The first deflate byte after the 10-byte gzip header: block type 3 is reserved.
    let mut corrupt = gzip(&good);
    corrupt[10] = 0xff;
    assert_eq!(code_of(&corrupt, None, &l), "image_bad_compression");
    let small = ImageLimits {
        max_voxels: 100,
        max_bytes: 1000,
    };
    assert_eq!(code_of(&good, None, &small), "image_too_large");
    assert_eq!(
        code_of(b"solid x\nendsolid x\n", None, &l),
        "image_unknown_format"
    );
    let nrrd_bad = nrrd_file("", "bzip2", &v);
    assert_eq!(code_of(&nrrd_bad, None, &l), "image_unsupported");
    let mut nn = nrrd_file("", "raw", &v);
    let text =
        String::from_utf8_lossy(&nn[..nn.len() - v.len()]).replace("(0, 0.7, 0)", "(0, nan, 0)");
    nn = text.into_bytes();
    nn.extend_from_slice(&v);
    assert_eq!(code_of(&nn, None, &l), "image_bad_transform");
}

/// A gzip bomb: a header within the limits followed by a gigabyte of zeros compresses to about
/// a few megabytes; only the voxels the header promised are ever decompressed.
#[test]
fn gzip_bomb_reads_only_what_the_header_promises() {
    let (dims, v) = small_volume();
    let mut file = nifti1(dims, 2, 8, Some(SROW));
    file.extend_from_slice(&v);
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(&file).unwrap();
    let zeros = vec![0u8; 1 << 20];
    for _ in 0..256 {
        e.write_all(&zeros).unwrap();
    }
    let bomb = e.finish().unwrap();
    assert!(bomb.len() < 8 << 20, "{}", bomb.len());
    let t = std::time::Instant::now();
    let m = read_mask(&bomb, None, None, &limits()).unwrap();
    assert_eq!(m.mask.count(), 9);
    assert!(t.elapsed().as_secs_f64() < 1.0);
    // One that claims a huge volume stops at the header.
    let huge = gzip(&nifti1([2000, 2000, 2000], 2, 8, Some(SROW)));
    assert_eq!(code_of(&huge, None, &limits()), "image_too_large");
}

// ---- extraction ----

fn mask_from(dims: [usize; 3], inside: impl Fn(usize, usize, usize) -> bool) -> Mask {
    let mut m = Mask::new(dims);
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                if inside(i, j, k) {
                    m.set(i, j, k);
                }
            }
        }
    }
    m
}

fn signed_volume(mesh: &Mesh) -> f64 {
    let v = mesh.vertices();
    mesh.faces()
        .iter()
        .map(|f| {
            let (a, b, c) = (v[f[0]], v[f[1]], v[f[2]]);
            crate::mesh::vec3::dot(a, crate::mesh::vec3::cross(b, c)) / 6.0
        })
        .sum()
}

/// Closed, manifold, every edge used once in each direction, positive volume.
fn check_closed_outward(mesh: &Mesh) {
    let r = measure(mesh);
    assert_eq!(r.boundary_loops.len(), 0, "open: {r:?}");
    assert_eq!(r.non_manifold_edges, 0, "{r:?}");
    assert_eq!(r.non_manifold_vertices, 0, "{r:?}");
    assert_eq!(r.components, 1);
    let mut directed = std::collections::HashSet::new();
    for f in mesh.faces() {
        for q in 0..3 {
            assert!(
                directed.insert((f[q], f[(q + 1) % 3])),
                "edge used twice the same way"
            );
        }
    }
    assert!(signed_volume(mesh) > 0.0);
    let _ = Topology::build(mesh);
}

#[test]
fn one_voxel_is_a_closed_box() {
    let m = mask_from([3, 3, 3], |i, j, k| (i, j, k) == (1, 1, 1));
    let ex = extract(&m, &Affine::diagonal([1.0; 3], [0.0; 3])).unwrap();
    assert_eq!(ex.mesh.n_faces(), 12);
    assert_eq!(ex.mesh.n_vertices(), 8);
    assert_eq!(ex.kept_voxels, 1);
    check_closed_outward(&ex.mesh);
}

#[test]
fn a_left_handed_transform_keeps_normals_outward() {
    let m = mask_from([5, 5, 5], |i, j, k| {
        (1..4).contains(&i) && (1..4).contains(&j) && k == 2
    });
    let lps = Affine::from_columns(
        [[-0.7, 0.0, 0.0], [0.0, -0.7, 0.0], [0.0, 0.0, 1.25]],
        [5.0, 6.0, 7.0],
    );
    let mirrored = Affine::from_columns(
        [[0.7, 0.0, 0.0], [0.0, 0.7, 0.0], [0.0, 0.0, -1.25]],
        [5.0, 6.0, 7.0],
    );
    for a in [lps, mirrored] {
        check_closed_outward(&extract(&m, &a).unwrap().mesh);
    }
}

#[test]
fn voxels_touching_along_an_edge_stay_apart() {
    let m = mask_from([4, 4, 3], |i, j, k| {
        k == 1 && ((i, j) == (1, 1) || (i, j) == (2, 2))
    });
    let ex = extract(&m, &Affine::diagonal([1.0; 3], [0.0; 3])).unwrap();
    assert_eq!(ex.components, 2);
    assert_eq!(ex.mesh.n_faces(), 12);
    check_closed_outward(&ex.mesh);
}

#[test]
fn a_pinch_joined_at_both_ends_is_filled() {
    // Two inside voxels diagonal across a z edge, with full layers above and below: the
    // surface would meet itself along that edge.
    let m = mask_from([4, 4, 5], |i, j, k| {
        let inside_block = (1..3).contains(&i) && (1..3).contains(&j);
        match k {
            1 | 3 => inside_block,
            2 => (i, j) == (1, 1) || (i, j) == (2, 2),
            _ => false,
        }
    });
    let ex = extract(&m, &Affine::diagonal([1.0; 3], [0.0; 3])).unwrap();
    check_closed_outward(&ex.mesh);
}

#[test]
fn sphere_surface_lies_within_the_voxel_cell() {
    let (c, r) = ([10.0, 10.0, 8.0], 6.3);
    let spacing = [0.7, 0.7, 1.25];
    let dims = [29, 29, 14];
    let m = mask_from(dims, |i, j, k| {
        let p = [
            i as f64 * spacing[0],
            j as f64 * spacing[1],
            k as f64 * spacing[2],
        ];
        crate::mesh::vec3::dist(p, c) <= r
    });
    let ex = extract(&m, &Affine::diagonal(spacing, [0.0; 3])).unwrap();
    check_closed_outward(&ex.mesh);
    let half_diag = 0.5 * (spacing.iter().map(|s| s * s).sum::<f64>()).sqrt();
    for p in ex.mesh.vertices() {
        let d = (crate::mesh::vec3::dist(*p, c) - r).abs();
        assert!(d <= half_diag + 1e-9, "vertex {p:?} is {d} from the sphere");
    }
    // The enclosed voxel count is exactly the mask's.
    assert_eq!(ex.kept_voxels, m.count());
}

#[test]
fn smoothing_removes_a_speck_and_keeps_the_ball() {
    let m = mask_from([20, 20, 20], |i, j, k| {
        let d2 = (i as f64 - 9.5).powi(2) + (j as f64 - 9.5).powi(2) + (k as f64 - 9.5).powi(2);
        d2 <= 36.0 || (i, j, k) == (1, 1, 1)
    });
    let s = mask::smooth(&m, [1.0; 3], 1.0).unwrap();
    assert!(!s.get(1, 1, 1));
    assert!(s.get(9, 9, 9));
    let ratio = s.count() as f64 / m.count() as f64;
    assert!((0.85..1.1).contains(&ratio), "{ratio}");
    assert!(mask::smooth(&m, [1.0; 3], 100.0).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]
    /// Any mask gives a closed, manifold, outward surface (or none when empty).
    #[test]
    fn any_mask_gives_a_closed_manifold(bits in proptest::collection::vec(any::<bool>(), 64)) {
        let m = mask_from([4, 4, 4], |i, j, k| bits[i + 4 * (j + 4 * k)]);
        match extract(&m, &Affine::diagonal([0.7, 0.8, 1.25], [1.0, 2.0, 3.0])) {
            None => prop_assert_eq!(m.count(), 0),
            Some(ex) => check_closed_outward(&ex.mesh),
        }
    }

    /// Readers never panic on damaged bytes.
    #[test]
    fn damaged_headers_never_panic(cut in 0usize..600, flip in 0usize..600, byte in any::<u8>()) {
        let (dims, v) = small_volume();
        let mut good = nifti1(dims, 2, 8, Some(SROW));
        good.extend_from_slice(&v);
        let mut bad = good.clone();
        if flip < bad.len() { bad[flip] = byte; }
        bad.truncate(cut.max(1));
        let _ = code_of(&bad, None, &limits());
        let _ = code_of(&gzip(&bad), None, &limits());
        let mut n = nrrd_file("", "raw", &v);
        if flip < n.len() { n[flip] = byte; }
        n.truncate(cut.max(1));
        let _ = code_of(&n, None, &limits());
    }
}
