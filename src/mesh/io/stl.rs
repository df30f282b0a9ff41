//! STL in and out: binary (80-byte header, u32 count, 50 bytes per triangle, little-endian f32)
//! and ASCII (`solid` / `facet normal` / `outer loop` / `vertex` ...). STL stores no shared
//! vertices, so reading welds exactly equal positions.

use super::merge::{Key32, Key64, Welder};
use super::text::{self, Lines};
use super::{Format, Location, ParseError, ParseErrorKind, ReadLimits};
use crate::mesh::{Face, Mesh, MeshError, vec3};

const HEADER: usize = 84;
const RECORD: usize = 50;

fn err(kind: ParseErrorKind, location: Location) -> ParseError {
    ParseError {
        format: Some(Format::Stl),
        kind,
        location,
    }
}

/// True when the size is exactly what the little-endian count at byte 80 announces; this is the
/// only reliable test, since many binary STL headers begin with the word `solid`.
pub(super) fn is_binary_by_size(bytes: &[u8]) -> bool {
    bytes.len() >= HEADER && Some(bytes.len() as u64) == expected_size(count(bytes))
}

fn count(bytes: &[u8]) -> u32 {
    u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]])
}

fn expected_size(n: u32) -> Option<u64> {
    Some(HEADER as u64 + RECORD as u64 * n as u64)
}

/// True when the start reads as an ASCII STL: `solid` then printable text and a `facet` or
/// `endsolid` keyword soon after.
pub(super) fn looks_ascii(bytes: &[u8]) -> bool {
    let start = bytes
        .iter()
        .position(|b| !b.is_ascii_whitespace())
        .unwrap_or(0);
    let rest = &bytes[start..];
    if !rest.starts_with(b"solid") {
        return false;
    }
    let head = &rest[..rest.len().min(1024)];
    // Text, possibly with UTF-8 in the solid's name; binary headers are usually NUL-padded.
    let printable = head
        .iter()
        .all(|&b| b.is_ascii_graphic() || b.is_ascii_whitespace() || b >= 0x80);
    printable
        && (head.windows(5).any(|w| w == b"facet") || head.windows(8).any(|w| w == b"endsolid"))
}

/// Reads binary or ASCII STL, deciding by size arithmetic first, then by the text.
pub(super) fn read(bytes: &[u8], limits: &ReadLimits) -> Result<Mesh, ParseError> {
    if is_binary_by_size(bytes) {
        read_binary(bytes, limits)
    } else if looks_ascii(bytes) {
        read_ascii(bytes, limits)
    } else {
        read_binary(bytes, limits)
    }
}

fn read_binary(bytes: &[u8], limits: &ReadLimits) -> Result<Mesh, ParseError> {
    if bytes.len() < HEADER {
        return Err(err(
            ParseErrorKind::Truncated(format!(
                "a binary STL needs an 80-byte header and a 4-byte triangle count, but the file has {} bytes",
                bytes.len()
            )),
            Location::Byte(bytes.len()),
        ));
    }
    let n = count(bytes);
    let expected = expected_size(n).unwrap_or(u64::MAX);
    if expected != bytes.len() as u64 {
        return Err(err(
            ParseErrorKind::StlCountMismatch {
                header: n as u64,
                expected,
                actual: bytes.len() as u64,
            },
            Location::Whole,
        ));
    }
    let n = n as usize;
    if n > limits.max_faces {
        return Err(err(
            ParseErrorKind::TooManyFaces {
                count: n,
                limit: limits.max_faces,
            },
            Location::Byte(80),
        ));
    }
    // The size check above bounds n by the file length, so this allocation is backed by data.
    let mut welder = Welder::<Key32>::with_capacity(3 * n);
    let mut faces: Vec<Face> = Vec::with_capacity(n);
    for (t, rec) in bytes[HEADER..].chunks_exact(RECORD).enumerate() {
        let mut face = [0usize; 3];
        for (k, corner) in face.iter_mut().enumerate() {
            let off = 12 + 12 * k;
            let mut p = [0.0f32; 3];
            for (c, slot) in p.iter_mut().enumerate() {
                let o = off + 4 * c;
                let x = f32::from_le_bytes([rec[o], rec[o + 1], rec[o + 2], rec[o + 3]]);
                if !x.is_finite() {
                    return Err(err(
                        MeshError::NonFiniteVertex {
                            index: welder.len(),
                        }
                        .into(),
                        Location::Byte(HEADER + RECORD * t + o),
                    ));
                }
                *slot = x;
            }
            *corner = welder.index_f32(p);
        }
        faces.push(face);
        if welder.len() > limits.max_vertices {
            return Err(err(
                ParseErrorKind::TooManyVertices {
                    count: welder.len(),
                    limit: limits.max_vertices,
                },
                Location::Byte(HEADER + RECORD * t),
            ));
        }
    }
    finish(welder, faces, Location::Whole)
}

fn finish<K>(welder: Welder<K>, faces: Vec<Face>, at: Location) -> Result<Mesh, ParseError> {
    Mesh::new(welder.vertices, faces).map_err(|e| err(e.into(), at))
}

fn read_ascii(bytes: &[u8], limits: &ReadLimits) -> Result<Mesh, ParseError> {
    let syntax = |line: usize, msg: String| err(ParseErrorKind::Syntax(msg), Location::Line(line));
    // A facet is at least ~60 bytes of text; the hint keeps a short file from reserving much.
    let mut welder = Welder::<Key64>::with_capacity((bytes.len() / 20).min(3 * limits.max_faces));
    let mut faces: Vec<Face> = Vec::new();
    let mut corners: Vec<usize> = Vec::with_capacity(3);
    let mut in_solid = false;
    let mut in_facet = false;
    let mut in_loop = false;
    let mut last_line = 0;
    for (ln, line) in Lines::new(bytes, 0, 1) {
        last_line = ln;
        let mut toks = text::tokens(line);
        let Some(word) = toks.next() else { continue };
        match word {
            b"solid" if !in_solid => in_solid = true,
            b"endsolid" if in_solid && !in_facet => in_solid = false,
            b"facet" if in_solid && !in_facet => in_facet = true,
            b"outer" if in_facet && !in_loop => {
                in_loop = true;
                corners.clear();
            }
            b"vertex" if in_loop => {
                let mut p = [0.0; 3];
                for slot in p.iter_mut() {
                    let tok = toks
                        .next()
                        .ok_or_else(|| syntax(ln, "a vertex line needs three numbers".into()))?;
                    *slot = text::parse_f64(tok).ok_or_else(|| {
                        syntax(ln, format!("'{}' is not a number", text::show(tok)))
                    })?;
                }
                if !p.iter().all(|c| c.is_finite()) {
                    return Err(err(
                        MeshError::NonFiniteVertex {
                            index: welder.len(),
                        }
                        .into(),
                        Location::Line(ln),
                    ));
                }
                corners.push(welder.index(p));
                if welder.len() > limits.max_vertices {
                    return Err(err(
                        ParseErrorKind::TooManyVertices {
                            count: welder.len(),
                            limit: limits.max_vertices,
                        },
                        Location::Line(ln),
                    ));
                }
            }
            b"endloop" if in_loop => {
                in_loop = false;
                if corners.len() < 3 {
                    return Err(syntax(
                        ln,
                        format!(
                            "a facet needs three vertices, this one has {}",
                            corners.len()
                        ),
                    ));
                }
                // Some writers put polygons in a loop; fan them like the other formats do.
                for k in 1..corners.len() - 1 {
                    faces.push([corners[0], corners[k], corners[k + 1]]);
                }
                if faces.len() > limits.max_faces {
                    return Err(err(
                        ParseErrorKind::TooManyFaces {
                            count: faces.len(),
                            limit: limits.max_faces,
                        },
                        Location::Line(ln),
                    ));
                }
            }
            b"endfacet" if in_facet && !in_loop => in_facet = false,
            _ => {
                return Err(syntax(
                    ln,
                    format!(
                        "unexpected '{}' here; an ASCII STL is solid / facet normal / outer loop / vertex x3 / endloop / endfacet / endsolid",
                        text::show(word)
                    ),
                ));
            }
        }
    }
    if in_solid || in_facet || in_loop {
        return Err(err(
            ParseErrorKind::Truncated("the file ends inside a solid; 'endsolid' is missing".into()),
            Location::Line(last_line.max(1)),
        ));
    }
    finish(welder, faces, Location::Whole)
}

/// Binary STL: 80-byte header (not starting with `solid`), count, then per face the unit normal
/// and the three corners as little-endian f32 (the format's precision), attribute 0.
pub(super) fn write_binary(mesh: &Mesh) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER + RECORD * mesh.n_faces());
    let mut header = [b' '; 80];
    let label = b"binary STL written by aorta-ssm";
    header[..label.len()].copy_from_slice(label);
    out.extend_from_slice(&header);
    out.extend_from_slice(&(mesh.n_faces() as u32).to_le_bytes());
    let v = mesh.vertices();
    for f in mesh.faces() {
        let n = vec3::normalize(vec3::triangle_normal(v[f[0]], v[f[1]], v[f[2]]));
        for c in n {
            out.extend_from_slice(&(c as f32).to_le_bytes());
        }
        for &i in f {
            for c in v[i] {
                out.extend_from_slice(&(c as f32).to_le_bytes());
            }
        }
        out.extend_from_slice(&[0, 0]);
    }
    out
}

/// ASCII STL with coordinates in shortest round-trip f64 text (lossless, unlike binary).
pub(super) fn write_ascii(mesh: &Mesh) -> Vec<u8> {
    let mut out = Vec::with_capacity(64 + 200 * mesh.n_faces());
    out.extend_from_slice(b"solid aorta-ssm\n");
    let v = mesh.vertices();
    for f in mesh.faces() {
        let n = vec3::normalize(vec3::triangle_normal(v[f[0]], v[f[1]], v[f[2]]));
        out.extend_from_slice(b"  facet normal");
        for c in n {
            out.push(b' ');
            text::push_f64(&mut out, c);
        }
        out.extend_from_slice(b"\n    outer loop\n");
        for &i in f {
            out.extend_from_slice(b"      vertex");
            for c in v[i] {
                out.push(b' ');
                text::push_f64(&mut out, c);
            }
            out.push(b'\n');
        }
        out.extend_from_slice(b"    endloop\n  endfacet\n");
    }
    out.extend_from_slice(b"endsolid aorta-ssm\n");
    out
}
