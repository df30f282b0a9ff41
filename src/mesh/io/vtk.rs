//! VTK legacy POLYDATA in and out. Reads ASCII and BINARY (big-endian) bodies, POINTS of any
//! numeric type, POLYGONS and TRIANGLE_STRIPS in the classic layout (`n size` then `k i0 i1 ..`)
//! and the 5.1 layout (OFFSETS / CONNECTIVITY); VERTICES, LINES, FIELD and METADATA are
//! skipped, and reading stops at POINT_DATA / CELL_DATA (attributes only follow).

use super::scalar::{Scalar, Value};
use super::text::{self, Lines, Tokens};
use super::{Format, Location, ParseError, ParseErrorKind, ReadLimits};
use crate::mesh::{Face, Mesh, MeshError, Point3};

fn err(kind: ParseErrorKind, location: Location) -> ParseError {
    ParseError {
        format: Some(Format::Vtk),
        kind,
        location,
    }
}

/// True when the bytes start with the legacy magic line.
pub(super) fn has_magic(bytes: &[u8]) -> bool {
    bytes.len() >= 15 && bytes[..15].eq_ignore_ascii_case(b"# vtk DataFile ")
}

/// One token stream serves text and binary: keyword lines are text even in BINARY files, and
/// binary blocks start right after the `\n` of their keyword line.
struct Reader<'a> {
    t: Tokens<'a>,
    binary: bool,
}

/// Which cell section is being read, and what to do with its cells.
#[derive(Clone, Copy, PartialEq)]
enum Cells {
    Skip,
    Polygons,
    Strips,
}

impl<'a> Reader<'a> {
    fn loc(&self) -> Location {
        if self.binary {
            Location::Byte(self.t.pos)
        } else {
            Location::Line(self.t.line)
        }
    }

    fn remaining(&self) -> usize {
        self.t.bytes.len().saturating_sub(self.t.pos)
    }

    fn truncated(&self, what: &str) -> ParseError {
        err(
            ParseErrorKind::Truncated(format!("the file ends before {what}")),
            self.loc(),
        )
    }

    fn syntax(&self, msg: String) -> ParseError {
        err(ParseErrorKind::Syntax(msg), self.loc())
    }

    /// A text token (keyword, count or type name).
    fn word(&mut self, what: &str) -> Result<&'a [u8], ParseError> {
        self.t
            .next_token()
            .map(|(_, w)| w)
            .ok_or_else(|| self.truncated(what))
    }

    /// A non-negative text count.
    fn count(&mut self, what: &str) -> Result<usize, ParseError> {
        let w = self.word(what)?;
        text::parse_i64(w)
            .and_then(|c| usize::try_from(c).ok())
            .ok_or_else(|| {
                self.syntax(format!(
                    "{what} must be a non-negative integer, not '{}'",
                    text::show(w)
                ))
            })
    }

    fn scalar_type(&mut self, what: &str) -> Result<Scalar, ParseError> {
        let w = self.word(what)?;
        Scalar::from_vtk(w).ok_or_else(|| {
            err(
                ParseErrorKind::Unsupported(format!(
                    "data type '{}' for {what}; use float, double or an integer type",
                    text::show(w)
                )),
                self.loc(),
            )
        })
    }

    /// Binary data begins after the keyword line's newline.
    fn begin_data(&mut self) {
        if self.binary {
            self.t.skip_line();
        }
    }

    /// Refuses a block of `n` values that the rest of the file cannot hold, before anything
    /// is reserved for it.
    fn check_room(&self, n: usize, t: Scalar, what: &str) -> Result<(), ParseError> {
        // ASCII values take at least a digit and a separator each (the last one maybe none).
        let (per, slack) = if self.binary { (t.size(), 0) } else { (2, 1) };
        if (n as u128) * (per as u128) > self.remaining() as u128 + slack {
            return Err(err(
                ParseErrorKind::Truncated(format!(
                    "{what} announces {n} values, more than the rest of the file holds"
                )),
                self.loc(),
            ));
        }
        Ok(())
    }

    fn value(&mut self, t: Scalar, what: &str) -> Result<Value, ParseError> {
        if self.binary {
            let at = self.t.pos;
            let b = self
                .t
                .bytes
                .get(at..at + t.size())
                .ok_or_else(|| self.truncated(what))?;
            self.t.pos += t.size();
            Ok(t.decode(b, true))
        } else {
            let (_, tok) = self.t.next_token().ok_or_else(|| self.truncated(what))?;
            let v = if t.is_float() {
                text::parse_f64(tok).map(Value::Float)
            } else {
                text::parse_i64(tok).map(Value::Int)
            };
            v.ok_or_else(|| {
                self.syntax(format!(
                    "'{}' is not a valid {t:?} value in {what}",
                    text::show(tok)
                ))
            })
        }
    }

    /// An integer (count, offset or index) stored as any type; floats that are whole numbers
    /// are accepted because some writers store cells as float.
    fn int(&mut self, t: Scalar, what: &str) -> Result<i64, ParseError> {
        let at = self.loc();
        match self.value(t, what)? {
            Value::Int(i) => Ok(i),
            Value::Float(x) if x.fract() == 0.0 && x.abs() < 9.0e15 => Ok(x as i64),
            Value::Float(x) => Err(err(
                ParseErrorKind::Syntax(format!("{x} in {what} is not an integer")),
                at,
            )),
        }
    }

    /// True when the next text is `word` (without consuming it).
    fn peek_is(&self, word: &[u8]) -> bool {
        let mut probe = self.t.clone();
        probe
            .next_token()
            .is_some_and(|(_, w)| w.eq_ignore_ascii_case(word))
    }
}

/// Reads VTK legacy POLYDATA.
pub(super) fn read(bytes: &[u8], limits: &ReadLimits) -> Result<Mesh, ParseError> {
    let mut lines = Lines::new(bytes, 0, 1);
    let first = lines.next().map(|(_, l)| l).unwrap_or(b"");
    if !has_magic(first) {
        return Err(err(
            ParseErrorKind::Syntax(
                "a VTK legacy file starts with '# vtk DataFile Version x.y'".into(),
            ),
            Location::Line(1),
        ));
    }
    let _title = lines.next();
    let Some((ln, enc)) = lines.next() else {
        return Err(err(
            ParseErrorKind::Truncated("the header ends before the ASCII / BINARY line".into()),
            Location::Line(2),
        ));
    };
    let binary = match enc.trim_ascii() {
        e if e.eq_ignore_ascii_case(b"ASCII") => false,
        e if e.eq_ignore_ascii_case(b"BINARY") => true,
        e => {
            return Err(err(
                ParseErrorKind::Syntax(format!(
                    "line 3 must be ASCII or BINARY, not '{}'",
                    text::show(e)
                )),
                Location::Line(ln),
            ));
        }
    };
    let mut r = Reader {
        t: Tokens::new(bytes, lines.pos(), ln + 1),
        binary,
    };
    let kw = r.word("DATASET")?;
    if !kw.eq_ignore_ascii_case(b"DATASET") {
        return Err(r.syntax(format!(
            "expected 'DATASET POLYDATA', found '{}'",
            text::show(kw)
        )));
    }
    let kind = r.word("the dataset type")?;
    if !kind.eq_ignore_ascii_case(b"POLYDATA") {
        return Err(err(
            ParseErrorKind::Unsupported(format!(
                "DATASET {}; only POLYDATA (a surface) is read; extract the surface first",
                text::show(kind)
            )),
            r.loc(),
        ));
    }
    let mut points: Option<Vec<Point3>> = None;
    let mut faces: Vec<Face> = Vec::new();
    while let Some((_, kw)) = r.t.next_token() {
        let up = kw.to_ascii_uppercase();
        match up.as_slice() {
            b"POINTS" => {
                let n = r.count("the POINTS count")?;
                if n > limits.max_vertices {
                    return Err(err(
                        ParseErrorKind::TooManyVertices {
                            count: n,
                            limit: limits.max_vertices,
                        },
                        r.loc(),
                    ));
                }
                let t = r.scalar_type("POINTS")?;
                r.begin_data();
                r.check_room(3 * n, t, "POINTS")?;
                let mut pts = Vec::with_capacity(n);
                for i in 0..n {
                    let mut p = [0.0; 3];
                    for slot in p.iter_mut() {
                        let at = r.loc();
                        *slot = r.value(t, "POINTS")?.as_f64();
                        if !slot.is_finite() {
                            return Err(err(MeshError::NonFiniteVertex { index: i }.into(), at));
                        }
                    }
                    pts.push(p);
                }
                points = Some(pts);
            }
            b"POLYGONS" | b"TRIANGLE_STRIPS" | b"VERTICES" | b"LINES" => {
                let what = if up == b"POLYGONS" {
                    Cells::Polygons
                } else if up == b"TRIANGLE_STRIPS" {
                    Cells::Strips
                } else {
                    Cells::Skip
                };
                let n_points = match (&points, what) {
                    (Some(p), _) => p.len(),
                    (None, Cells::Skip) => 0,
                    (None, _) => {
                        return Err(r.syntax(format!(
                            "{} comes before POINTS",
                            String::from_utf8_lossy(&up)
                        )));
                    }
                };
                read_cells(&mut r, what, n_points, &mut faces, limits)?;
            }
            b"FIELD" => skip_field(&mut r)?,
            b"METADATA" => skip_metadata(&mut r),
            b"POINT_DATA" | b"CELL_DATA" => break,
            _ => {
                return Err(r.syntax(format!(
                    "unknown section '{}' (expected POINTS, POLYGONS, TRIANGLE_STRIPS, VERTICES, LINES, POINT_DATA or CELL_DATA)",
                    text::show(kw)
                )));
            }
        }
    }
    let points = points.unwrap_or_default();
    Mesh::new(points, faces).map_err(|e| err(e.into(), Location::Whole))
}

/// Reads one cell section (`KEYWORD a b` already consumed up to `a`) in either layout, adding
/// triangles for POLYGONS (fanned) and TRIANGLE_STRIPS, discarding the cells otherwise.
fn read_cells(
    r: &mut Reader<'_>,
    what: Cells,
    n_points: usize,
    faces: &mut Vec<Face>,
    limits: &ReadLimits,
) -> Result<(), ParseError> {
    let a = r.count("the cell count")?;
    let b = r.count("the cell size")?;
    if what != Cells::Skip && a > limits.max_faces {
        return Err(err(
            ParseErrorKind::TooManyFaces {
                count: a,
                limit: limits.max_faces,
            },
            r.loc(),
        ));
    }
    let mut poly: Vec<usize> = Vec::with_capacity(8);
    let emit = |r: &Reader<'_>, poly: &[usize], faces: &mut Vec<Face>| -> Result<(), ParseError> {
        match what {
            Cells::Skip => return Ok(()),
            Cells::Polygons => {
                if poly.len() < 3 {
                    return Err(r.syntax(format!(
                        "a polygon has {} points; it needs three",
                        poly.len()
                    )));
                }
                for k in 1..poly.len() - 1 {
                    faces.push([poly[0], poly[k], poly[k + 1]]);
                }
            }
            Cells::Strips => {
                // Strip triangle k is (k, k+1, k+2), with every second one flipped to keep the
                // winding; repeated indices are how strips are stitched, not faces.
                for k in 0..poly.len().saturating_sub(2) {
                    let (i, j, l) = (poly[k], poly[k + 1], poly[k + 2]);
                    if i == j || j == l || i == l {
                        continue;
                    }
                    faces.push(if k % 2 == 0 { [i, j, l] } else { [j, i, l] });
                }
            }
        }
        if faces.len() > limits.max_faces {
            return Err(err(
                ParseErrorKind::TooManyFaces {
                    count: faces.len(),
                    limit: limits.max_faces,
                },
                r.loc(),
            ));
        }
        Ok(())
    };
    let index = |r: &mut Reader<'_>, t: Scalar, face: usize| -> Result<usize, ParseError> {
        let at = r.loc();
        let i = r.int(t, "the cell connectivity")?;
        if what != Cells::Skip && (i < 0 || i as u64 >= n_points as u64) {
            return Err(err(
                MeshError::IndexOutOfRange {
                    face,
                    vertex: usize::try_from(i).unwrap_or(usize::MAX),
                    n_vertices: n_points,
                }
                .into(),
                at,
            ));
        }
        Ok(i as usize)
    };
    let modern = if r.binary {
        let mut probe = r.t.clone();
        probe.skip_line();
        probe.bytes[probe.pos.min(probe.bytes.len())..].starts_with(b"OFFSETS")
    } else {
        r.peek_is(b"OFFSETS")
    };
    if modern {
        // 5.1: `a` offsets (cells + 1) and `b` connectivity entries, each block typed.
        r.word("OFFSETS")?;
        let t = r.scalar_type("OFFSETS")?;
        r.begin_data();
        r.check_room(a, t, "OFFSETS")?;
        let mut offsets: Vec<i64> = Vec::with_capacity(a);
        for _ in 0..a {
            let o = r.int(t, "OFFSETS")?;
            if o < offsets.last().copied().unwrap_or(0)
                || (offsets.is_empty() && o != 0)
                || o as u64 > b as u64
            {
                return Err(r.syntax(format!(
                    "offset {o} breaks the rule: start at 0, never decrease, end at the connectivity size {b}"
                )));
            }
            offsets.push(o);
        }
        if a > 0 && offsets[a - 1] as u64 != b as u64 {
            return Err(r.syntax(format!(
                "the last offset is {}, not the connectivity size {b}",
                offsets[a - 1]
            )));
        }
        let kw = r.word("CONNECTIVITY")?;
        if !kw.eq_ignore_ascii_case(b"CONNECTIVITY") {
            return Err(r.syntax(format!("expected CONNECTIVITY, found '{}'", text::show(kw))));
        }
        let t = r.scalar_type("CONNECTIVITY")?;
        r.begin_data();
        r.check_room(b, t, "CONNECTIVITY")?;
        for w in offsets.windows(2) {
            poly.clear();
            for _ in w[0]..w[1] {
                let i = index(r, t, faces.len())?;
                // Skipped cells are read for their bytes only; nothing of them is kept.
                if what != Cells::Skip {
                    poly.push(i);
                    super::check_fan(faces.len(), poly.len(), limits.max_faces)
                        .map_err(|k| err(k, r.loc()))?;
                }
            }
            emit(r, &poly, faces)?;
        }
    } else {
        // Classic: `a` cells in `b` integers, each cell `k i0 .. i(k-1)`; binary ints are i32.
        r.begin_data();
        r.check_room(b, Scalar::I32, "the cell list")?;
        let mut used = 0u64;
        for _ in 0..a {
            let k = r.int(Scalar::I32, "a cell's point count")?;
            if k < 0 || used + 1 + k as u64 > b as u64 {
                return Err(r.syntax(format!(
                    "a cell of {k} points overruns the announced size {b}"
                )));
            }
            used += 1 + k as u64;
            poly.clear();
            for _ in 0..k {
                let i = index(r, Scalar::I32, faces.len())?;
                // Skipped cells are read for their bytes only; nothing of them is kept.
                if what != Cells::Skip {
                    poly.push(i);
                    super::check_fan(faces.len(), poly.len(), limits.max_faces)
                        .map_err(|k| err(k, r.loc()))?;
                }
            }
            emit(r, &poly, faces)?;
        }
        if used != b as u64 {
            return Err(r.syntax(format!(
                "the cells use {used} integers, but the section announced {b}"
            )));
        }
    }
    Ok(())
}

/// `FIELD name n` then n arrays `name components tuples type` with their values.
fn skip_field(r: &mut Reader<'_>) -> Result<(), ParseError> {
    r.word("the field name")?;
    let n = r.count("the FIELD array count")?;
    for _ in 0..n {
        r.word("a field array name")?;
        let c = r.count("the component count")?;
        let tuples = r.count("the tuple count")?;
        let t = r.scalar_type("a field array")?;
        let total = c.saturating_mul(tuples);
        r.begin_data();
        r.check_room(total, t, "a field array")?;
        if r.binary {
            r.t.pos += total * t.size();
        } else {
            for _ in 0..total {
                r.value(t, "a field array")?;
            }
        }
    }
    Ok(())
}

/// METADATA runs to the next blank line and is text even in BINARY files.
fn skip_metadata(r: &mut Reader<'_>) {
    r.t.skip_line();
    while r.t.pos < r.t.bytes.len() {
        let rest = &r.t.bytes[r.t.pos..];
        let end = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
        let blank = rest[..end].trim_ascii().is_empty();
        r.t.skip_line();
        if blank {
            break;
        }
    }
}

/// VTK legacy ASCII, classic layout (readable by every VTK version), double points.
pub(super) fn write(mesh: &Mesh) -> Vec<u8> {
    use std::io::Write;
    let mut out = Vec::with_capacity(120 + 60 * mesh.n_vertices() + 24 * mesh.n_faces());
    let _ = write!(
        out,
        "# vtk DataFile Version 3.0\nwritten by aorta-ssm\nASCII\nDATASET POLYDATA\nPOINTS {} double\n",
        mesh.n_vertices()
    );
    for p in mesh.vertices() {
        for (k, &c) in p.iter().enumerate() {
            if k > 0 {
                out.push(b' ');
            }
            text::push_f64(&mut out, c);
        }
        out.push(b'\n');
    }
    let _ = writeln!(out, "POLYGONS {} {}", mesh.n_faces(), 4 * mesh.n_faces());
    for f in mesh.faces() {
        let _ = writeln!(out, "3 {} {} {}", f[0], f[1], f[2]);
    }
    out
}
