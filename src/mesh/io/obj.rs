//! Wavefront OBJ in and out: `v` positions and `f` faces (with `v/vt/vn` forms and negative
//! relative indices); polygons are fan-triangulated, everything else (normals, texture
//! coordinates, groups, materials, lines, points) is ignored.
//!
//! Parsed by hand rather than with `tobj`, which SPEC names: tobj renumbers vertices by first
//! use within each `o`/`g` object and drops unused ones, so the file's vertex order (which
//! carries correspondence between meshes) and exact round trips would be lost; it also gives no
//! line numbers and allocates a `String` per line. The tests check that both readers agree up
//! to that renumbering on the SynthAorta files.

use super::bounds;
use super::text::{self, Lines};
use super::{Format, Location, ParseError, ParseErrorKind, ReadLimits};
use crate::mesh::{Face, Mesh, MeshError, Point3};

fn at(kind: ParseErrorKind, location: Location) -> ParseError {
    ParseError {
        format: Some(Format::Obj),
        kind,
        location,
    }
}

fn err(kind: ParseErrorKind, line: usize) -> ParseError {
    at(kind, Location::Line(line))
}

fn syntax(line: usize, msg: String) -> ParseError {
    err(ParseErrorKind::Syntax(msg), line)
}

/// True for a line whose first word is `word` (followed by whitespace or the end).
fn starts_with_word(line: &[u8], word: &[u8]) -> bool {
    let line = line.trim_ascii_start();
    line.starts_with(word) && line.get(word.len()).is_none_or(|b| b.is_ascii_whitespace())
}

/// True when the first meaningful line of a text starts with an OBJ keyword.
pub(super) fn looks_like(bytes: &[u8]) -> bool {
    let bytes = strip_bom(bytes);
    let head = &bytes[..bytes.len().min(4096)];
    if head.contains(&0) {
        return false;
    }
    for (_, line) in Lines::new(head, 0, 1) {
        let Some(word) = text::tokens(line).next() else {
            continue;
        };
        if word.starts_with(b"#") {
            continue;
        }
        return matches!(
            word,
            b"v" | b"vt" | b"vn" | b"vp" | b"f" | b"o" | b"g" | b"s" | b"mtllib" | b"usemtl"
        );
    }
    false
}

/// Windows editors sometimes prefix a UTF-8 byte order mark; it is not part of line 1's text.
fn strip_bom(bytes: &[u8]) -> &[u8] {
    bytes.strip_prefix(b"\xef\xbb\xbf").unwrap_or(bytes)
}

/// Reads an OBJ. Vertex order is the file's; faces keep their winding.
pub(super) fn read(bytes: &[u8], limits: &ReadLimits) -> Result<Mesh, ParseError> {
    let bytes = strip_bom(bytes);
    // A cheap first pass counts `v` and `f` lines: the limits are enforced before anything is
    // reserved, and positive indices may refer to vertices defined later in the file (as
    // other readers allow) yet still be range-checked on the line that uses them.
    let (mut n_v, mut n_f) = (0usize, 0usize);
    for (_, line) in Lines::new(bytes, 0, 1) {
        if starts_with_word(line, b"v") {
            n_v += 1;
        } else if starts_with_word(line, b"f") {
            n_f += 1;
        }
    }
    if n_v > limits.max_vertices {
        return Err(at(
            ParseErrorKind::TooManyVertices {
                count: n_v,
                limit: limits.max_vertices,
            },
            Location::Whole,
        ));
    }
    if n_f > limits.max_faces {
        return Err(at(
            ParseErrorKind::TooManyFaces {
                count: n_f,
                limit: limits.max_faces,
            },
            Location::Whole,
        ));
    }
    // The counts are of lines that merely start with `v` or `f`; a valid one takes at least
    // eight bytes (`v 0 0 0\n`, `f 1 2 3\n`), so reservations are also held to the input.
    let mut vertices: Vec<Point3> = Vec::with_capacity(bounds::capacity(n_v, 8, bytes.len()));
    let mut faces: Vec<Face> = Vec::with_capacity(bounds::capacity(n_f, 8, bytes.len()));
    let mut poly: Vec<usize> = Vec::with_capacity(8);
    for (ln, line) in Lines::new(bytes, 0, 1) {
        let mut toks = text::tokens(line);
        match toks.next() {
            Some(b"v") => {
                let mut p = [0.0; 3];
                for slot in p.iter_mut() {
                    let tok = toks
                        .next()
                        .ok_or_else(|| syntax(ln, "a 'v' line needs three coordinates".into()))?;
                    *slot = text::parse_f64(tok).ok_or_else(|| {
                        syntax(ln, format!("'{}' is not a number", text::show(tok)))
                    })?;
                }
                // A fourth number is the homogeneous weight; three more would be a colour.
                if let (Some(w), None) = (toks.next(), toks.next()) {
                    let w = text::parse_f64(w).ok_or_else(|| {
                        syntax(ln, format!("weight '{}' is not a number", text::show(w)))
                    })?;
                    if w == 0.0 {
                        return Err(syntax(ln, "the vertex weight w is 0".into()));
                    }
                    p = [p[0] / w, p[1] / w, p[2] / w];
                }
                if !p.iter().all(|c| c.is_finite()) {
                    return Err(err(
                        MeshError::NonFiniteVertex {
                            index: vertices.len(),
                        }
                        .into(),
                        ln,
                    ));
                }
                vertices.push(p);
            }
            Some(b"f") => {
                poly.clear();
                for tok in toks {
                    let head = tok.split(|&b| b == b'/').next().unwrap_or(tok);
                    let k = text::parse_i64(head).ok_or_else(|| {
                        syntax(ln, format!("'{}' is not a vertex index", text::show(tok)))
                    })?;
                    // Negative indices count back from the last vertex defined so far.
                    let index = if k > 0 {
                        (k - 1) as u64
                    } else if k < 0 {
                        let back = k.unsigned_abs();
                        if back > vertices.len() as u64 {
                            u64::MAX
                        } else {
                            vertices.len() as u64 - back
                        }
                    } else {
                        return Err(syntax(ln, "OBJ indices start at 1; 0 is not valid".into()));
                    };
                    if index >= n_v as u64 {
                        return Err(err(
                            MeshError::IndexOutOfRange {
                                face: faces.len(),
                                vertex: usize::try_from(index).unwrap_or(usize::MAX),
                                n_vertices: n_v,
                            }
                            .into(),
                            ln,
                        ));
                    }
                    poly.push(index as usize);
                    super::check_fan(faces.len(), poly.len(), limits.max_faces)
                        .map_err(|k| err(k, ln))?;
                }
                if poly.len() < 3 {
                    return Err(syntax(
                        ln,
                        format!(
                            "a face needs at least three vertices, this one has {}",
                            poly.len()
                        ),
                    ));
                }
                for k in 1..poly.len() - 1 {
                    faces.push([poly[0], poly[k], poly[k + 1]]);
                }
                if faces.len() > limits.max_faces {
                    return Err(err(
                        ParseErrorKind::TooManyFaces {
                            count: faces.len(),
                            limit: limits.max_faces,
                        },
                        ln,
                    ));
                }
            }
            _ => {}
        }
    }
    Mesh::new(vertices, faces).map_err(|e| at(e.into(), Location::Whole))
}

/// OBJ text: `v x y z` in shortest round-trip f64 text, then `f a b c` (1-based).
pub(super) fn write(mesh: &Mesh) -> Vec<u8> {
    use std::io::Write;
    let mut out = Vec::with_capacity(40 + 60 * mesh.n_vertices() + 24 * mesh.n_faces());
    let _ = writeln!(
        out,
        "# aorta-ssm: {} vertices, {} faces",
        mesh.n_vertices(),
        mesh.n_faces()
    );
    for p in mesh.vertices() {
        out.push(b'v');
        for &c in p {
            out.push(b' ');
            text::push_f64(&mut out, c);
        }
        out.push(b'\n');
    }
    for f in mesh.faces() {
        let _ = writeln!(out, "f {} {} {}", f[0] + 1, f[1] + 1, f[2] + 1);
    }
    out
}
