//! PLY in and out: ASCII, binary little-endian and binary big-endian bodies. The `vertex`
//! element's `x y z` and the `face` element's index list are read, other properties and
//! elements skipped; polygons are fan-triangulated.

use super::scalar::{Cursor, Scalar, Value};
use super::text::{self, Lines, Tokens};
use super::{Format, Location, ParseError, ParseErrorKind, ReadLimits};
use crate::mesh::{Face, Mesh, MeshError, Point3};

fn err(kind: ParseErrorKind, location: Location) -> ParseError {
    ParseError {
        format: Some(Format::Ply),
        kind,
        location,
    }
}

fn syntax_at(line: usize, msg: String) -> ParseError {
    err(ParseErrorKind::Syntax(msg), Location::Line(line))
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Body {
    Ascii,
    Binary { big_endian: bool },
}

#[derive(Debug, Clone, Copy)]
enum PropKind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug)]
struct Property {
    name: Vec<u8>,
    kind: PropKind,
}

#[derive(Debug)]
struct Element {
    name: Vec<u8>,
    count: usize,
    line: usize,
    props: Vec<Property>,
}

impl Element {
    /// Smallest number of body bytes one record can take, to cap reservations by what the file
    /// can actually hold.
    fn min_record_bytes(&self, body: Body) -> usize {
        let per = |t: Scalar| match body {
            Body::Ascii => 2,
            Body::Binary { .. } => t.size(),
        };
        self.props
            .iter()
            .map(|p| match p.kind {
                PropKind::Scalar(t) => per(t),
                PropKind::List { count, .. } => per(count),
            })
            .sum::<usize>()
            .max(1)
    }
}

struct Header {
    body: Body,
    elements: Vec<Element>,
    /// Byte where the body starts and its line (for ASCII).
    body_start: usize,
    body_line: usize,
}

/// True when the bytes start with the `ply` magic line.
pub(super) fn has_magic(bytes: &[u8]) -> bool {
    bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n")
}

fn parse_header(bytes: &[u8], limits: &ReadLimits) -> Result<Header, ParseError> {
    if !has_magic(bytes) {
        return Err(syntax_at(1, "a PLY file starts with the line 'ply'".into()));
    }
    let mut lines = Lines::new(bytes, 0, 1);
    lines.next();
    let mut body = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut last = 1;
    while let Some((ln, line)) = lines.next() {
        last = ln;
        let mut toks = text::tokens(line);
        let Some(word) = toks.next() else { continue };
        match word {
            b"format" => {
                body = Some(match toks.next() {
                    Some(b"ascii") => Body::Ascii,
                    Some(b"binary_little_endian") => Body::Binary { big_endian: false },
                    Some(b"binary_big_endian") => Body::Binary { big_endian: true },
                    other => {
                        return Err(syntax_at(
                            ln,
                            format!(
                                "format '{}' is not ascii, binary_little_endian or binary_big_endian",
                                text::show(other.unwrap_or(b""))
                            ),
                        ));
                    }
                });
            }
            b"comment" | b"obj_info" => {}
            b"element" => {
                let name = toks
                    .next()
                    .ok_or_else(|| syntax_at(ln, "an element needs a name and a count".into()))?;
                let count_tok = toks
                    .next()
                    .ok_or_else(|| syntax_at(ln, "an element needs a count".into()))?;
                let count = text::parse_i64(count_tok)
                    .and_then(|c| usize::try_from(c).ok())
                    .ok_or_else(|| {
                        syntax_at(
                            ln,
                            format!(
                                "element count '{}' is not a non-negative integer",
                                text::show(count_tok)
                            ),
                        )
                    })?;
                if name == b"vertex" && count > limits.max_vertices {
                    return Err(err(
                        ParseErrorKind::TooManyVertices {
                            count,
                            limit: limits.max_vertices,
                        },
                        Location::Line(ln),
                    ));
                }
                if name == b"face" && count > limits.max_faces {
                    return Err(err(
                        ParseErrorKind::TooManyFaces {
                            count,
                            limit: limits.max_faces,
                        },
                        Location::Line(ln),
                    ));
                }
                elements.push(Element {
                    name: name.to_vec(),
                    count,
                    line: ln,
                    props: Vec::new(),
                });
            }
            b"property" => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| syntax_at(ln, "a property comes before any element".into()))?;
                let t = toks.next().unwrap_or(b"");
                let scalar = |tok: Option<&[u8]>| {
                    let tok = tok.unwrap_or(b"");
                    Scalar::from_ply(tok).ok_or_else(|| {
                        syntax_at(ln, format!("'{}' is not a PLY type (char, uchar, short, ushort, int, uint, float, double)", text::show(tok)))
                    })
                };
                let kind = if t == b"list" {
                    let count = scalar(toks.next())?;
                    let item = scalar(toks.next())?;
                    if count.is_float() {
                        return Err(syntax_at(
                            ln,
                            "a list count must have an integer type".into(),
                        ));
                    }
                    PropKind::List { count, item }
                } else {
                    PropKind::Scalar(scalar(Some(t))?)
                };
                let name = toks
                    .next()
                    .ok_or_else(|| syntax_at(ln, "a property needs a name".into()))?;
                el.props.push(Property {
                    name: name.to_vec(),
                    kind,
                });
            }
            b"end_header" => {
                let body =
                    body.ok_or_else(|| syntax_at(ln, "the header has no 'format' line".into()))?;
                return Ok(Header {
                    body,
                    elements,
                    body_start: lines.pos(),
                    body_line: ln + 1,
                });
            }
            other => {
                return Err(syntax_at(
                    ln,
                    format!("unknown header keyword '{}'", text::show(other)),
                ));
            }
        }
    }
    Err(err(
        ParseErrorKind::Truncated("the header has no 'end_header' line".into()),
        Location::Line(last),
    ))
}

/// Where values come from: a token stream or a binary cursor.
enum Source<'a> {
    Ascii(Tokens<'a>),
    Binary { cur: Cursor<'a>, big_endian: bool },
}

impl Source<'_> {
    fn location(&self) -> Location {
        match self {
            Source::Ascii(t) => Location::Line(t.line),
            Source::Binary { cur, .. } => Location::Byte(cur.pos),
        }
    }

    /// One value of type `t`; `what` names it for the error message.
    fn value(&mut self, t: Scalar, what: &dyn Fn() -> String) -> Result<Value, ParseError> {
        match self {
            Source::Ascii(toks) => {
                let (ln, tok) = toks.next_token().ok_or_else(|| {
                    err(
                        ParseErrorKind::Truncated(format!("the body ends before {}", what())),
                        Location::Line(toks.line),
                    )
                })?;
                let v = if t.is_float() {
                    text::parse_f64(tok).map(Value::Float)
                } else {
                    text::parse_i64(tok).map(Value::Int)
                };
                v.ok_or_else(|| {
                    syntax_at(
                        ln,
                        format!("'{}' is not a valid {t:?} for {}", text::show(tok), what()),
                    )
                })
            }
            Source::Binary { cur, big_endian } => {
                let at = cur.pos;
                cur.scalar(t, *big_endian).ok_or_else(|| {
                    err(
                        ParseErrorKind::Truncated(format!("the body ends before {}", what())),
                        Location::Byte(at),
                    )
                })
            }
        }
    }
}

/// Reads a PLY with any of the three bodies.
pub(super) fn read(bytes: &[u8], limits: &ReadLimits) -> Result<Mesh, ParseError> {
    let header = parse_header(bytes, limits)?;
    let mut src = match header.body {
        Body::Ascii => Source::Ascii(Tokens::new(bytes, header.body_start, header.body_line)),
        Body::Binary { big_endian } => Source::Binary {
            cur: Cursor::new(bytes, header.body_start),
            big_endian,
        },
    };
    let Some(n_vertices) = header
        .elements
        .iter()
        .find(|e| e.name == b"vertex")
        .map(|e| e.count)
    else {
        return Err(err(
            ParseErrorKind::Syntax("the header declares no 'vertex' element".into()),
            Location::Line(1),
        ));
    };
    let remaining = bytes.len() - header.body_start;
    let mut vertices: Vec<Point3> = Vec::new();
    let mut faces: Vec<Face> = Vec::new();
    let mut poly: Vec<usize> = Vec::with_capacity(8);
    for el in &header.elements {
        let cap = el.count.min(remaining / el.min_record_bytes(header.body));
        let is_vertex = el.name == b"vertex";
        let is_face = el.name == b"face";
        let xyz: [Option<usize>; 3] = if is_vertex {
            let find = |n: &[u8]| {
                el.props
                    .iter()
                    .position(|p| p.name == n && matches!(p.kind, PropKind::Scalar(_)))
            };
            let xyz = [find(b"x"), find(b"y"), find(b"z")];
            if xyz.iter().any(|i| i.is_none()) {
                return Err(syntax_at(
                    el.line,
                    "the vertex element needs scalar properties x, y and z".into(),
                ));
            }
            vertices.reserve_exact(cap);
            xyz
        } else {
            [None; 3]
        };
        let list_prop = if is_face {
            let lists = |named: bool| {
                el.props.iter().position(|p| {
                    matches!(p.kind, PropKind::List { .. })
                        && (!named || p.name == b"vertex_indices" || p.name == b"vertex_index")
                })
            };
            let i = lists(true).or_else(|| lists(false)).ok_or_else(|| {
                syntax_at(
                    el.line,
                    "the face element needs a list property vertex_indices".into(),
                )
            })?;
            faces.reserve(cap);
            Some(i)
        } else {
            None
        };
        if el.props.is_empty() {
            // Records without properties take no bytes: there is nothing to read, and looping
            // over a header's count of them would only burn time.
            continue;
        }
        for r in 0..el.count {
            let mut p = [0.0f64; 3];
            let mut p_at = src.location();
            for (k, prop) in el.props.iter().enumerate() {
                let what = || {
                    format!(
                        "property '{}' of {} {r}",
                        String::from_utf8_lossy(&prop.name),
                        String::from_utf8_lossy(&el.name)
                    )
                };
                match prop.kind {
                    PropKind::Scalar(t) => {
                        let at = src.location();
                        let v = src.value(t, &what)?;
                        if let Some(c) = xyz.iter().position(|&i| i == Some(k)) {
                            let x = v.as_f64();
                            if !x.is_finite() && p.iter().all(|c| c.is_finite()) {
                                p_at = at;
                            }
                            p[c] = x;
                        }
                    }
                    PropKind::List { count, item } => {
                        let n = match src.value(count, &what)? {
                            Value::Int(n) if n >= 0 => n as u64,
                            _ => {
                                return Err(err(
                                    ParseErrorKind::Syntax(format!(
                                        "negative list length in {}",
                                        what()
                                    )),
                                    src.location(),
                                ));
                            }
                        };
                        let keep = list_prop == Some(k);
                        if keep {
                            poly.clear();
                        }
                        let min_bytes = match header.body {
                            Body::Ascii => 2,
                            Body::Binary { .. } => item.size() as u64,
                        };
                        if n.saturating_mul(min_bytes) > remaining as u64 {
                            return Err(err(
                                ParseErrorKind::Truncated(format!(
                                    "{} says {n} items, more than the file holds",
                                    what()
                                )),
                                src.location(),
                            ));
                        }
                        for _ in 0..n {
                            let at = src.location();
                            let v = src.value(item, &what)?;
                            if keep {
                                let index = match v {
                                    Value::Int(i) => i,
                                    Value::Float(_) => {
                                        return Err(err(
                                            ParseErrorKind::Syntax(
                                                "vertex indices must have an integer type".into(),
                                            ),
                                            at,
                                        ));
                                    }
                                };
                                if index < 0 || index as u64 >= n_vertices as u64 {
                                    return Err(err(
                                        MeshError::IndexOutOfRange {
                                            face: faces.len(),
                                            vertex: usize::try_from(index).unwrap_or(usize::MAX),
                                            n_vertices,
                                        }
                                        .into(),
                                        at,
                                    ));
                                }
                                poly.push(index as usize);
                                super::check_fan(faces.len(), poly.len(), limits.max_faces)
                                    .map_err(|k| err(k, at))?;
                            }
                        }
                        if keep {
                            if poly.len() < 3 {
                                return Err(err(
                                    ParseErrorKind::Syntax(format!(
                                        "face {r} has {} vertices; a face needs three",
                                        poly.len()
                                    )),
                                    src.location(),
                                ));
                            }
                            for j in 1..poly.len() - 1 {
                                faces.push([poly[0], poly[j], poly[j + 1]]);
                            }
                            if faces.len() > limits.max_faces {
                                return Err(err(
                                    ParseErrorKind::TooManyFaces {
                                        count: faces.len(),
                                        limit: limits.max_faces,
                                    },
                                    src.location(),
                                ));
                            }
                        }
                    }
                }
            }
            if is_vertex {
                if !p.iter().all(|c| c.is_finite()) {
                    return Err(err(MeshError::NonFiniteVertex { index: r }.into(), p_at));
                }
                vertices.push(p);
            }
        }
    }
    Mesh::new(vertices, faces).map_err(|e| err(e.into(), Location::Whole))
}

fn header(mesh: &Mesh, format: &str) -> Vec<u8> {
    format!(
        "ply\nformat {format} 1.0\ncomment written by aorta-ssm\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.n_vertices(),
        mesh.n_faces()
    )
    .into_bytes()
}

/// Binary little-endian PLY with double coordinates and int indices.
pub(super) fn write_binary(mesh: &Mesh) -> Vec<u8> {
    let mut out = header(mesh, "binary_little_endian");
    out.reserve(24 * mesh.n_vertices() + 13 * mesh.n_faces());
    for p in mesh.vertices() {
        for c in p {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
    for f in mesh.faces() {
        out.push(3);
        for &i in f {
            // A mesh past 2^31 vertices is far beyond the read limits; saturating keeps this
            // total rather than wrapping.
            out.extend_from_slice(&i32::try_from(i).unwrap_or(i32::MAX).to_le_bytes());
        }
    }
    out
}

/// ASCII PLY with shortest round-trip f64 text.
pub(super) fn write_ascii(mesh: &Mesh) -> Vec<u8> {
    use std::io::Write;
    let mut out = header(mesh, "ascii");
    for p in mesh.vertices() {
        for (k, &c) in p.iter().enumerate() {
            if k > 0 {
                out.push(b' ');
            }
            text::push_f64(&mut out, c);
        }
        out.push(b'\n');
    }
    for f in mesh.faces() {
        let _ = writeln!(out, "3 {} {} {}", f[0], f[1], f[2]);
    }
    out
}
