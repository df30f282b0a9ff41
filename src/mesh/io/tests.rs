//! Tests of the readers and writers through the public `read` / `write` / `detect` API: exact
//! round trips, every bad-input case with its location, layout variants, and the real meshes.

// The module is already test-only; the attribute marks it for the tidy check, which lets code
// after `#[cfg(test)]` read fixtures from disk.
#[cfg(test)]
use super::*;
use std::path::{Path, PathBuf};

const LIMITS: ReadLimits = ReadLimits {
    max_faces: 5_000_000,
    max_vertices: 5_000_000,
};

/// A closed octahedron-like mesh with coordinates that are awkward in decimal.
fn awkward_mesh() -> Mesh {
    let t = 1.0 / 3.0;
    let v = vec![
        [t, -0.0, 1e-300],
        [-2.5e17, 0.1, 7.0],
        [0.2, 123456.789, -t],
        [5e-324, 1.2345678901234567e30, 2.0f64.sqrt()],
        [-1.0, -2.0, -3.0],
        [1e-7, std::f64::consts::PI, -1e22],
    ];
    let f = vec![
        [0, 1, 2],
        [0, 2, 3],
        [0, 3, 4],
        [0, 4, 1],
        [5, 2, 1],
        [5, 3, 2],
        [5, 4, 3],
        [5, 1, 4],
    ];
    Mesh::new(v, f).unwrap()
}

/// What an STL reader must return for `mesh`: corners welded in face order (STL keeps no
/// indices), with -0.0 read as 0.0.
fn welded(mesh: &Mesh, round: fn(f64) -> f64) -> Mesh {
    let mut verts: Vec<[f64; 3]> = Vec::new();
    let mut faces = Vec::new();
    for f in mesh.faces() {
        let mut out = [0; 3];
        for (k, &i) in f.iter().enumerate() {
            let p = mesh.vertices()[i].map(|c| round(c) + 0.0);
            out[k] = match verts.iter().position(|q| q == &p) {
                Some(j) => j,
                None => {
                    verts.push(p);
                    verts.len() - 1
                }
            };
        }
        faces.push(out);
    }
    Mesh::new(verts, faces).unwrap()
}

fn zero_signs(mesh: &Mesh) -> Mesh {
    let v = mesh.vertices().iter().map(|p| p.map(|c| c + 0.0)).collect();
    Mesh::new(v, mesh.faces().to_vec()).unwrap()
}

fn read_err(bytes: &[u8], format: Format) -> ParseError {
    read_with(bytes, format, &LIMITS)
}

fn read_with(bytes: &[u8], format: Format, limits: &ReadLimits) -> ParseError {
    match read(bytes, format, limits) {
        Ok(m) => panic!(
            "expected an error, got a mesh with {} vertices",
            m.n_vertices()
        ),
        Err(e) => {
            assert_eq!(e.format, Some(format));
            e
        }
    }
}

/// Asserts the error code and location.
fn check_err(bytes: &[u8], format: Format, code: &str, location: Location) {
    let e = read_err(bytes, format);
    assert_eq!((e.code(), e.location), (code, location), "{e}");
}

const ALL_WRITERS: [(Format, Encoding); 6] = [
    (Format::Obj, Encoding::Ascii),
    (Format::Vtk, Encoding::Ascii),
    (Format::Ply, Encoding::Binary),
    (Format::Ply, Encoding::Ascii),
    (Format::Stl, Encoding::Binary),
    (Format::Stl, Encoding::Ascii),
];

#[test]
fn every_writer_round_trips_and_is_detected() {
    let m = awkward_mesh();
    for (format, encoding) in ALL_WRITERS {
        let bytes = write(&m, format, encoding);
        assert_eq!(detect(&bytes), Some(format), "{format:?} {encoding:?}");
        let back = read(&bytes, format, &LIMITS).unwrap();
        let expected = match (format, encoding) {
            (Format::Stl, Encoding::Binary) => welded(&m, |c| c as f32 as f64),
            (Format::Stl, Encoding::Ascii) => welded(&m, |c| c),
            _ => zero_signs(&m),
        };
        assert_eq!(back, expected, "{format:?} {encoding:?}");
        let (again, f) = read_any(&bytes, None, None, &LIMITS).unwrap();
        assert_eq!((again, f), (back, format));
    }
}

#[test]
fn empty_and_blank_bodies_are_empty() {
    for format in Format::ALL {
        for body in [&b""[..], b"  \n\r\n\t"] {
            check_err(body, format, "empty", Location::Whole);
        }
    }
    let e = read_any(b"", None, None, &LIMITS).unwrap_err();
    assert_eq!(e.code(), "empty");
    let e = read_any(b"hello there", None, None, &LIMITS).unwrap_err();
    assert_eq!(e.code(), "unknown_format");
}

#[test]
fn no_faces_is_an_error_in_every_format() {
    let m = awkward_mesh();
    check_err(
        b"v 0 0 0\nv 1 0 0\n",
        Format::Obj,
        "no_faces",
        Location::Whole,
    );
    check_err(
        b"solid x\nendsolid x\n",
        Format::Stl,
        "no_faces",
        Location::Whole,
    );
    let mut stl = write(&m, Format::Stl, Encoding::Binary);
    stl.truncate(84);
    stl[80..84].copy_from_slice(&0u32.to_le_bytes());
    check_err(&stl, Format::Stl, "no_faces", Location::Whole);
    check_err(
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n",
        Format::Ply,
        "no_faces",
        Location::Whole,
    );
    check_err(
        b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 1 float\n0 0 0\n",
        Format::Vtk,
        "no_faces",
        Location::Whole,
    );
}

#[test]
fn non_finite_coordinates_are_located() {
    check_err(
        b"v 0 0 0\nv 1 nan 0\nv 0 1 0\nf 1 2 3\n",
        Format::Obj,
        "non_finite_coordinate",
        Location::Line(2),
    );
    check_err(
        b"v 0 0 0\nv 1 0 0\nv 0 1 inf\nf 1 2 3\n",
        Format::Obj,
        "non_finite_coordinate",
        Location::Line(3),
    );
    check_err(
        b"solid s\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 NaN\nvertex 0 1 0\nendloop\nendfacet\nendsolid\n",
        Format::Stl,
        "non_finite_coordinate",
        Location::Line(5),
    );
    let mut stl = write(&awkward_mesh(), Format::Stl, Encoding::Binary);
    // Face 1, corner 2, coordinate y.
    let at = 84 + 50 + 12 + 24 + 4;
    stl[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    check_err(
        &stl,
        Format::Stl,
        "non_finite_coordinate",
        Location::Byte(at),
    );

    let mut ply = write(&awkward_mesh(), Format::Ply, Encoding::Binary);
    let body = ply.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let at = body + 24 * 2 + 16; // vertex 2, z
    ply[at..at + 8].copy_from_slice(&f64::INFINITY.to_le_bytes());
    check_err(
        &ply,
        Format::Ply,
        "non_finite_coordinate",
        Location::Byte(at),
    );
    let ply = String::from_utf8(write(&awkward_mesh(), Format::Ply, Encoding::Ascii)).unwrap();
    let bad = ply.replacen("-1.0 -2.0 -3.0", "-1.0 -inf -3.0", 1);
    let line = 1 + bad.lines().position(|l| l.contains("-inf")).unwrap();
    check_err(
        bad.as_bytes(),
        Format::Ply,
        "non_finite_coordinate",
        Location::Line(line),
    );

    let vtk = String::from_utf8(write(&awkward_mesh(), Format::Vtk, Encoding::Ascii)).unwrap();
    let bad = vtk.replacen("-1.0 -2.0 -3.0", "-1.0 -2.0 NaN", 1);
    let line = 1 + bad.lines().position(|l| l.contains("NaN")).unwrap();
    check_err(
        bad.as_bytes(),
        Format::Vtk,
        "non_finite_coordinate",
        Location::Line(line),
    );
}

#[test]
fn face_indices_out_of_range_are_located() {
    check_err(
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 4\n",
        Format::Obj,
        "index_out_of_range",
        Location::Line(5),
    );
    check_err(
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\n\nf -1 -2 -4\n",
        Format::Obj,
        "index_out_of_range",
        Location::Line(5),
    );
    check_err(
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n",
        Format::Obj,
        "syntax",
        Location::Line(4),
    );
    let ply = String::from_utf8(write(&awkward_mesh(), Format::Ply, Encoding::Ascii)).unwrap();
    let bad = ply.replacen("3 0 2 3", "3 0 2 6", 1);
    let line = 1 + bad.lines().position(|l| l == "3 0 2 6").unwrap();
    check_err(
        bad.as_bytes(),
        Format::Ply,
        "index_out_of_range",
        Location::Line(line),
    );
    let mut ply = write(&awkward_mesh(), Format::Ply, Encoding::Binary);
    let at = ply.len() - 4; // last index of the last face
    ply[at..].copy_from_slice(&(-1i32).to_le_bytes());
    check_err(&ply, Format::Ply, "index_out_of_range", Location::Byte(at));
    let vtk = String::from_utf8(write(&awkward_mesh(), Format::Vtk, Encoding::Ascii)).unwrap();
    let bad = vtk.replacen("3 5 4 3", "3 5 40 3", 1);
    let line = 1 + bad.lines().position(|l| l == "3 5 40 3").unwrap();
    check_err(
        bad.as_bytes(),
        Format::Vtk,
        "index_out_of_range",
        Location::Line(line),
    );
}

#[test]
fn truncated_files_say_so() {
    let m = awkward_mesh();
    // Binary STL: any cut makes the count disagree with the size.
    let stl = write(&m, Format::Stl, Encoding::Binary);
    let e = read_err(&stl[..stl.len() - 7], Format::Stl);
    assert_eq!(
        e.kind,
        ParseErrorKind::StlCountMismatch {
            header: 8,
            expected: 484,
            actual: 477
        }
    );
    assert_eq!(e.location, Location::Whole);
    check_err(&stl[..50], Format::Stl, "truncated", Location::Byte(50));
    // ASCII STL cut between facets, and inside one.
    let stl = write(&m, Format::Stl, Encoding::Ascii);
    let cut = &stl[..stl.len() - 20];
    let e = read_err(cut, Format::Stl);
    assert_eq!(e.code(), "truncated");
    // PLY binary cut inside the faces.
    let ply = write(&m, Format::Ply, Encoding::Binary);
    let cut = ply.len() - 6;
    check_err(
        &ply[..cut],
        Format::Ply,
        "truncated",
        Location::Byte(cut - 2),
    );
    // PLY ASCII cut after the vertices.
    let ply = String::from_utf8(write(&m, Format::Ply, Encoding::Ascii)).unwrap();
    let keep: Vec<&str> = ply.lines().take(16).collect();
    let cut = keep.join("\n") + "\n";
    check_err(cut.as_bytes(), Format::Ply, "truncated", Location::Line(17));
    // PLY header without end_header.
    check_err(
        b"ply\nformat ascii 1.0\nelement vertex 3\n",
        Format::Ply,
        "truncated",
        Location::Line(3),
    );
    // VTK cut inside POLYGONS.
    let vtk = String::from_utf8(write(&m, Format::Vtk, Encoding::Ascii)).unwrap();
    let keep: Vec<&str> = vtk.lines().take(14).collect();
    let cut = keep.join("\n");
    let e = read_err(cut.as_bytes(), Format::Vtk);
    assert_eq!(e.code(), "truncated", "{e}");
    // OBJ cut inside a face line.
    check_err(
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2",
        Format::Obj,
        "syntax",
        Location::Line(4),
    );
}

#[test]
fn too_many_faces_is_refused_before_allocating_for_a_lying_header() {
    let small = ReadLimits {
        max_faces: 7,
        max_vertices: 100,
    };
    let m = awkward_mesh(); // 8 faces
    for (format, encoding) in ALL_WRITERS {
        let e = read_with(&write(&m, format, encoding), format, &small);
        assert_eq!(e.code(), "too_many_faces", "{format:?} {encoding:?}: {e}");
    }
    // Headers that claim billions, in a few hundred bytes: refused without reserving.
    let ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 4000000000\nproperty list uchar int vertex_indices\nend_header\n";
    check_err(ply, Format::Ply, "too_many_faces", Location::Line(7));
    let ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n\x00\x00";
    check_err(ply, Format::Ply, "truncated", Location::Byte(ply.len() - 2));
    let vtk =
        b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 4999999 float\n0 0 0\n";
    assert_eq!(read_err(vtk, Format::Vtk).code(), "truncated");
    let vtk = b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n0 0 0 1 0 0 0 1 0\nPOLYGONS 900000000 4\n3 0 1 2\n";
    assert_eq!(read_err(vtk, Format::Vtk).code(), "too_many_faces");
    let mut stl = vec![0u8; 84];
    stl[80..84].copy_from_slice(&u32::MAX.to_le_bytes());
    assert_eq!(read_err(&stl, Format::Stl).code(), "stl_count_mismatch");
}

#[test]
fn one_long_polygon_is_refused_by_the_face_limit_before_it_is_fanned() {
    // A polygon of k corners fans into k - 2 triangles: the limit applies while the corners
    // are read, not after the fan has been allocated.
    let limits = ReadLimits {
        max_faces: 1_000,
        max_vertices: 5_000_000,
    };
    let corners = 100_000;
    let mut obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf".to_vec();
    for k in 0..corners {
        obj.extend_from_slice(format!(" {}", k % 3 + 1).as_bytes());
    }
    obj.push(b'\n');
    let e = read_with(&obj, Format::Obj, &limits);
    assert_eq!(e.code(), "too_many_faces", "{e}");
    assert!(
        matches!(e.kind, ParseErrorKind::TooManyFaces { count, .. } if count == 1_001),
        "{e}"
    );
    let mut ply = format!(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list int int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n{corners}"
    )
    .into_bytes();
    for k in 0..corners {
        ply.extend_from_slice(format!(" {}", k % 3).as_bytes());
    }
    ply.push(b'\n');
    assert_eq!(
        read_with(&ply, Format::Ply, &limits).code(),
        "too_many_faces"
    );
    let mut vtk = format!(
        "# vtk DataFile Version 3.0\nx\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n0 0 0 1 0 0 0 1 0\nPOLYGONS 1 {}\n{corners}",
        corners + 1
    )
    .into_bytes();
    for k in 0..corners {
        vtk.extend_from_slice(format!(" {}", k % 3).as_bytes());
    }
    vtk.push(b'\n');
    assert_eq!(
        read_with(&vtk, Format::Vtk, &limits).code(),
        "too_many_faces"
    );
}

#[test]
fn a_ply_element_without_properties_costs_nothing_whatever_its_count() {
    // Its records take no bytes; reading used to loop over the header's count.
    let ply = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement junk 9223372036854775807\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
    let start = std::time::Instant::now();
    let m = read(ply.as_bytes(), Format::Ply, &LIMITS).unwrap();
    assert_eq!((m.n_vertices(), m.n_faces()), (3, 1));
    assert!(start.elapsed() < std::time::Duration::from_secs(5));
}

#[test]
fn too_many_vertices_is_refused() {
    let small = ReadLimits {
        max_faces: 100,
        max_vertices: 5,
    };
    for (format, encoding) in ALL_WRITERS {
        let e = read_with(&write(&awkward_mesh(), format, encoding), format, &small);
        assert_eq!(
            e.code(),
            "too_many_vertices",
            "{format:?} {encoding:?}: {e}"
        );
    }
}

#[test]
fn binary_stl_with_a_solid_header_is_read_as_binary() {
    let mut stl = write(&awkward_mesh(), Format::Stl, Encoding::Binary);
    stl[..16].copy_from_slice(b"solid from CAD  ");
    assert_eq!(detect(&stl), Some(Format::Stl));
    assert_eq!(read(&stl, Format::Stl, &LIMITS).unwrap().n_faces(), 8);
}

#[test]
fn obj_variants() {
    let text = b"# comment\r\nmtllib x.mtl\r\no thing\r\nv 0 0 0\r\nv 2 0 0 2\r\nv 1 1 0\r\nv 0 1 0\r\nvt 0 0\r\nvn 0 0 1\r\ng part\r\nusemtl red\r\ns 1\r\nf 1/1/1 2/1/1 3/1/1 4/1/1\r\nf -4//1 -2//1 -1//1\r\nl 1 2\r\n";
    let m = read(text, Format::Obj, &LIMITS).unwrap();
    assert_eq!(m.vertices()[1], [1.0, 0.0, 0.0]);
    assert_eq!(m.faces(), &[[0, 1, 2], [0, 2, 3], [0, 2, 3]]);
    // A forward reference is allowed (the vertex is defined further down).
    let m = read(
        b"f 1 2 3\nv 0 0 0\nv 1 0 0\nv 0 1 0\n",
        Format::Obj,
        &LIMITS,
    )
    .unwrap();
    assert_eq!(m.n_faces(), 1);
    check_err(
        b"v 0 0\nf 1 1 1\n",
        Format::Obj,
        "syntax",
        Location::Line(1),
    );
    check_err(
        b"v 0 0 0\nv 1 x 0\n",
        Format::Obj,
        "syntax",
        Location::Line(2),
    );
    check_err(b"v 0 0 0 0\n", Format::Obj, "syntax", Location::Line(1));
}

/// Why OBJ is not read with tobj (see obj.rs): it renumbers by first use and drops unused
/// vertices. If a tobj release stops doing so, this fails and the choice can be revisited.
#[test]
fn tobj_renumbers_vertices_so_the_file_order_needs_our_reader() {
    let text = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 9 9 9\nf 3 2 1\n";
    let opts = tobj::LoadOptions {
        triangulate: true,
        ..Default::default()
    };
    let (models, _) = tobj::load_obj_buf(&mut std::io::Cursor::new(&text[..]), &opts, |_| {
        Err(tobj::LoadError::OpenFileFailed)
    })
    .unwrap();
    assert_eq!(
        models[0].mesh.positions,
        vec![0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    );
    let ours = read(text, Format::Obj, &LIMITS).unwrap();
    assert_eq!(ours.vertices()[3], [9.0, 9.0, 9.0]);
    assert_eq!(ours.faces(), &[[2, 1, 0]]);
    // A byte order mark does not hide the first line.
    let mut bom = b"\xef\xbb\xbf".to_vec();
    bom.extend_from_slice(text);
    assert_eq!(detect(&bom), Some(Format::Obj));
    assert_eq!(read(&bom, Format::Obj, &LIMITS).unwrap(), ours);
}

#[test]
fn obj_reader_agrees_with_tobj_up_to_its_renumbering() {
    let text = std::str::from_utf8(&write(&awkward_mesh(), Format::Obj, Encoding::Ascii))
        .unwrap()
        .replace("f 1 2 3\nf 1 3 4\n", "f 1 2 3 4\n");
    compare_with_tobj(text.as_bytes());
}

/// tobj numbers vertices by first use; ours keep the file order. Map ours through first use
/// and compare positions and faces exactly.
fn compare_with_tobj(bytes: &[u8]) {
    let ours = read(bytes, Format::Obj, &LIMITS).unwrap();
    let opts = tobj::LoadOptions {
        triangulate: true,
        ignore_points: true,
        ignore_lines: true,
        ..Default::default()
    };
    let (models, _) = tobj::load_obj_buf(&mut std::io::Cursor::new(bytes), &opts, |_| {
        Err(tobj::LoadError::OpenFileFailed)
    })
    .unwrap();
    assert_eq!(models.len(), 1);
    let tm = &models[0].mesh;
    let mut order: Vec<usize> = Vec::new();
    let mut seen = vec![usize::MAX; ours.n_vertices()];
    for f in ours.faces() {
        for &i in f {
            if seen[i] == usize::MAX {
                seen[i] = order.len();
                order.push(i);
            }
        }
    }
    assert_eq!(tm.positions.len(), 3 * order.len());
    for (k, &i) in order.iter().enumerate() {
        let p = ours.vertices()[i];
        let q = &tm.positions[3 * k..3 * k + 3];
        assert_eq!(p, [q[0], q[1], q[2]], "vertex {i}");
    }
    let theirs: Vec<usize> = tm.indices.iter().map(|&i| i as usize).collect();
    let mine: Vec<usize> = ours.faces().iter().flatten().map(|&i| seen[i]).collect();
    assert_eq!(mine, theirs);
}

#[test]
fn stl_ascii_variants() {
    let text = b"solid a\nfacet normal 0 0 1\n outer loop\n  vertex 0 0 0\n  vertex 1 0 0\n  vertex -0 1 0\n  vertex 0.0 1 0\n endloop\nendfacet\nendsolid a\nsolid b\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 1 1 0\nendloop\nendfacet\nendsolid\n";
    let m = read(text, Format::Stl, &LIMITS).unwrap();
    assert_eq!(m.n_vertices(), 4);
    assert_eq!(m.faces(), &[[0, 1, 2], [0, 2, 2], [0, 1, 3]]);
    check_err(
        b"solid a\nfacet normal 0 0 1\nvertex 1 2 3\n",
        Format::Stl,
        "syntax",
        Location::Line(3),
    );
}

#[test]
fn ply_variants() {
    // Big-endian, extra vertex properties, float/uint types, a skipped element with a list,
    // a quad, and the face list not first.
    let mut b = b"ply\r\nformat binary_big_endian 1.0\r\ncomment hi\r\nelement vertex 4\r\nproperty uchar red\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\nproperty double nx\r\nelement face 1\r\nproperty uchar flags\r\nproperty list uchar uint vertex_index\r\nelement misc 2\r\nproperty list int short stuff\r\nend_header\r\n".to_vec();
    let pts = [
        [0.0f32, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [1.0, 1.0, 0.0],
        [0.0, 1.0, 0.5],
    ];
    for p in pts {
        b.push(7);
        for c in p {
            b.extend_from_slice(&c.to_be_bytes());
        }
        b.extend_from_slice(&1.5f64.to_be_bytes());
    }
    b.push(0);
    b.push(4);
    for i in [0u32, 1, 2, 3] {
        b.extend_from_slice(&i.to_be_bytes());
    }
    for _ in 0..2 {
        b.extend_from_slice(&1i32.to_be_bytes());
        b.extend_from_slice(&9i16.to_be_bytes());
    }
    let m = read(&b, Format::Ply, &LIMITS).unwrap();
    assert_eq!(m.vertices()[3], [0.0, 1.0, 0.5]);
    assert_eq!(m.faces(), &[[0, 1, 2], [0, 2, 3]]);
    check_err(
        &b[..b.len() - 1],
        Format::Ply,
        "truncated",
        Location::Byte(b.len() - 2),
    );
    check_err(
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty foo x\n",
        Format::Ply,
        "syntax",
        Location::Line(4),
    );
}

const VTK_HEAD: &str = "# vtk DataFile Version 5.1\nvtk output\n";

#[test]
fn vtk_layouts_strips_and_skipped_sections() {
    let ascii_51 = format!(
        "{VTK_HEAD}ASCII\nDATASET POLYDATA\nFIELD FieldData 1\nTIME 1 1 double\n3.5\nPOINTS 5 float\n0 0 0 1 0 0 1 1 0\n0 1 0 2 2 2\nMETADATA\nINFORMATION 0\n\nVERTICES 2 1\nOFFSETS vtktypeint64\n0 1\nCONNECTIVITY vtktypeint64\n4\nPOLYGONS 2 4\nOFFSETS vtktypeint64\n0 4\nCONNECTIVITY vtktypeint64\n0 1 2 3\nTRIANGLE_STRIPS 2 4\nOFFSETS vtktypeint64\n0 4\nCONNECTIVITY vtktypeint64\n0 1 4 2\nPOINT_DATA 5\nSCALARS s float\nLOOKUP_TABLE default\n1 2 3 4 5\n"
    );
    let m = read(ascii_51.as_bytes(), Format::Vtk, &LIMITS).unwrap();
    assert_eq!(m.faces(), &[[0, 1, 2], [0, 2, 3], [0, 1, 4], [4, 1, 2]]);

    // The same mesh as BINARY, classic layout and 5.1 layout.
    let mut classic =
        b"# vtk DataFile Version 3.0\nt\nBINARY\nDATASET POLYDATA\nPOINTS 5 double\n".to_vec();
    for p in m.vertices() {
        for c in p {
            classic.extend_from_slice(&c.to_be_bytes());
        }
    }
    classic.extend_from_slice(b"\nLINES 1 3\n");
    for i in [2i32, 0, 1] {
        classic.extend_from_slice(&i.to_be_bytes());
    }
    classic.extend_from_slice(b"\nPOLYGONS 1 5\n");
    for i in [4i32, 0, 1, 2, 3] {
        classic.extend_from_slice(&i.to_be_bytes());
    }
    classic.extend_from_slice(b"\nTRIANGLE_STRIPS 1 5\n");
    for i in [4i32, 0, 1, 4, 2] {
        classic.extend_from_slice(&i.to_be_bytes());
    }
    classic.extend_from_slice(b"\nCELL_DATA 4\n");
    assert_eq!(read(&classic, Format::Vtk, &LIMITS).unwrap(), m);
    assert_eq!(detect(&classic), Some(Format::Vtk));

    let mut modern =
        b"# vtk DataFile Version 5.1\nt\nBINARY\nDATASET POLYDATA\nPOINTS 5 float\n".to_vec();
    for p in m.vertices() {
        for c in p {
            modern.extend_from_slice(&(*c as f32).to_be_bytes());
        }
    }
    for (kw, conn) in [
        ("POLYGONS", [0i64, 1, 2, 3]),
        ("TRIANGLE_STRIPS", [0, 1, 4, 2]),
    ] {
        modern.extend_from_slice(format!("\n{kw} 2 4\nOFFSETS vtktypeint64\n").as_bytes());
        for o in [0i64, 4] {
            modern.extend_from_slice(&o.to_be_bytes());
        }
        modern.extend_from_slice(b"\nCONNECTIVITY vtktypeint64\n");
        for i in conn {
            modern.extend_from_slice(&i.to_be_bytes());
        }
    }
    modern.push(b'\n');
    assert_eq!(read(&modern, Format::Vtk, &LIMITS).unwrap(), m);
    let cut = modern.len() - 5;
    let e = read_err(&modern[..cut], Format::Vtk);
    assert_eq!(e.code(), "truncated", "{e}");

    let bad = format!("{VTK_HEAD}ASCII\nDATASET UNSTRUCTURED_GRID\nPOINTS 1 float\n");
    assert_eq!(read_err(bad.as_bytes(), Format::Vtk).code(), "unsupported");
    let bad = format!(
        "{VTK_HEAD}ASCII\nDATASET POLYDATA\nPOINTS 3 float\n0 0 0 1 0 0 0 1 0\nPOLYGONS 1 5\n3 0 1 2\n"
    );
    assert_eq!(read_err(bad.as_bytes(), Format::Vtk).code(), "syntax");
}

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/aorta")
}

/// Reads a test mesh and checks its counts, or prints why it was skipped.
fn check_real(rel: &str, format: Format, vertices: usize, faces: usize) -> Option<Mesh> {
    let path = data_dir().join(rel);
    let Ok(bytes) = std::fs::read(&path) else {
        println!("skipped: {} is not present", path.display());
        return None;
    };
    assert_eq!(detect(&bytes), Some(format), "{rel}");
    let m = read(&bytes, format, &LIMITS).unwrap();
    assert_eq!((m.n_vertices(), m.n_faces()), (vertices, faces), "{rel}");
    Some(m)
}

#[test]
fn real_meshes_parse_with_the_published_counts() {
    check_real("aorta_lib/V2_aorta.stl", Format::Stl, 20000, 39789);
    check_real("med_lib/aorta.stl", Format::Stl, 16273, 32466);
    check_real("vmtk/aorta-surface-open-ends.stl", Format::Stl, 6068, 11887);
    if let Some(m) = check_real("synthaorta/synthaorta_case001.obj", Format::Obj, 3330, 6656) {
        let bytes = std::fs::read(data_dir().join("synthaorta/synthaorta_case001.obj")).unwrap();
        compare_with_tobj(&bytes);
        // Every writer round-trips the real mesh.
        for (format, encoding) in ALL_WRITERS {
            let back = read(&write(&m, format, encoding), format, &LIMITS).unwrap();
            assert_eq!(back.n_faces(), m.n_faces(), "{format:?} {encoding:?}");
            if format != Format::Stl {
                assert_eq!(back, m, "{format:?} {encoding:?}");
            }
        }
    }
}

/// A tube of `n_around` x `n_along` quads split into triangles (radius 12 mm, 1 mm rings).
fn tube(n_around: usize, n_along: usize) -> Mesh {
    let mut v = Vec::new();
    for j in 0..=n_along {
        for i in 0..n_around {
            let a = std::f64::consts::TAU * i as f64 / n_around as f64;
            v.push([12.0 * a.cos(), 12.0 * a.sin(), j as f64]);
        }
    }
    let mut f = Vec::new();
    for j in 0..n_along {
        for i in 0..n_around {
            let (a, b) = (j * n_around + i, j * n_around + (i + 1) % n_around);
            let (c, d) = (a + n_around, b + n_around);
            f.push([a, b, d]);
            f.push([a, d, c]);
        }
    }
    Mesh::new(v, f).unwrap()
}

/// `CARGO_PROFILE_DEV_OPT_LEVEL=3 cargo test --lib mesh::io::tests::speed -- --ignored --nocapture`
/// (or `--release`).
#[test]
#[ignore]
fn speed_of_a_70k_face_binary_stl() {
    let m = tube(180, 195); // 70,200 faces, 35,280 distinct positions
    let runs = 20;
    for (format, encoding) in ALL_WRITERS {
        let bytes = write(&m, format, encoding);
        let t = std::time::Instant::now();
        for _ in 0..runs {
            let r = read(&bytes, format, &LIMITS).unwrap();
            assert_eq!(r.n_faces(), 70_200);
        }
        let ms = t.elapsed().as_secs_f64() * 1e3 / runs as f64;
        println!(
            "{format:?} {encoding:?}, 70200 faces, {} bytes: {ms:.2} ms per read",
            bytes.len()
        );
    }
}
