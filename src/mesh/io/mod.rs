//! Mesh file formats in and out: OBJ, STL (binary and ASCII), PLY (ASCII and binary
//! little-endian) and VTK legacy POLYDATA, with format detection from a name, a Content-Type or
//! the bytes themselves.
//!
//! The public items below are the contract the service codes against; each format lives in its
//! own private module, sharing the allocation-free text helpers and the binary scalar cursor.
//! `bounds` is the checked size arithmetic every decoder (here and beyond) runs a header's
//! counts through before it allocates.

pub mod bounds;
mod detect;
mod merge;
mod obj;
mod ply;
mod scalar;
mod stl;
mod text;
mod vtk;

#[cfg(test)]
mod tests;

use super::{Mesh, MeshError};

/// A mesh file format. Encoding variants (ASCII or binary) are chosen when writing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    Obj,
    Stl,
    Ply,
    Vtk,
}

/// ASCII or binary, for the formats that have both (STL, PLY). OBJ and VTK are written as ASCII.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Encoding {
    #[default]
    Binary,
    Ascii,
}

impl Format {
    pub const ALL: [Format; 4] = [Format::Obj, Format::Stl, Format::Ply, Format::Vtk];

    /// `obj`, `stl`, `ply`, `vtk` (case-insensitive).
    pub fn from_name(name: &str) -> Option<Format> {
        match name.to_ascii_lowercase().as_str() {
            "obj" => Some(Format::Obj),
            "stl" => Some(Format::Stl),
            "ply" => Some(Format::Ply),
            "vtk" => Some(Format::Vtk),
            _ => None,
        }
    }

    /// The lower-case name used in URLs and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Format::Obj => "obj",
            Format::Stl => "stl",
            Format::Ply => "ply",
            Format::Vtk => "vtk",
        }
    }

    /// `model/stl`, `model/obj`, `application/x-ply`, `application/vnd.vtk` and common aliases
    /// (`application/sla`, `text/plain` is not one); parameters after `;` are ignored.
    pub fn from_content_type(content_type: &str) -> Option<Format> {
        let essence = content_type.split(';').next()?.trim().to_ascii_lowercase();
        match essence.as_str() {
            "model/stl"
            | "model/x.stl-binary"
            | "model/x.stl-ascii"
            | "application/sla"
            | "application/vnd.ms-pki.stl" => Some(Format::Stl),
            "model/obj" | "text/x-obj" | "application/x-tgif" => Some(Format::Obj),
            "application/x-ply" | "model/x-ply" | "text/x-ply" => Some(Format::Ply),
            "application/vnd.vtk" | "application/x-vtk" => Some(Format::Vtk),
            _ => None,
        }
    }

    /// The Content-Type this service sends for the format.
    pub fn content_type(self) -> &'static str {
        match self {
            Format::Obj => "model/obj",
            Format::Stl => "model/stl",
            Format::Ply => "application/x-ply",
            Format::Vtk => "application/vnd.vtk",
        }
    }
}

/// Limits a reader enforces before allocating for what a header claims.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReadLimits {
    pub max_faces: usize,
    pub max_vertices: usize,
}

impl Default for ReadLimits {
    fn default() -> Self {
        Self {
            max_faces: 5_000_000,
            max_vertices: 5_000_000,
        }
    }
}

/// Refuses a polygon that would fan into more triangles than `max_faces` allows once added to
/// the `n_faces` read so far (a polygon of `poly_len` vertices gives `poly_len - 2`). Readers
/// call it after every polygon vertex, so one long face line cannot grow the index buffer or
/// the face list past the limit before the count is checked.
pub(super) fn check_fan(
    n_faces: usize,
    poly_len: usize,
    max_faces: usize,
) -> Result<(), ParseErrorKind> {
    let count = n_faces.saturating_add(poly_len.saturating_sub(2));
    if count > max_faces {
        return Err(ParseErrorKind::TooManyFaces {
            count,
            limit: max_faces,
        });
    }
    Ok(())
}

/// Where in the input a problem is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Location {
    /// 1-based line of a text format.
    Line(usize),
    /// 0-based byte offset of a binary format.
    Byte(usize),
    /// The problem is the file as a whole (empty, or a count that disagrees with the size).
    Whole,
}

/// What is wrong with the input, in a form that says how to fix it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParseErrorKind {
    #[error("the body is empty")]
    Empty,
    #[error("the format could not be recognised from the bytes; pass ?format=obj|stl|ply|vtk")]
    UnknownFormat,
    #[error("the file ends early: {0}")]
    Truncated(String),
    #[error("malformed content: {0}")]
    Syntax(String),
    #[error("unsupported: {0}")]
    Unsupported(String),
    #[error(
        "binary STL header says {header} triangles, which needs {expected} bytes, but the file has {actual}"
    )]
    StlCountMismatch {
        header: u64,
        expected: u64,
        actual: u64,
    },
    #[error("{count} faces is more than the limit of {limit}")]
    TooManyFaces { count: usize, limit: usize },
    #[error("{count} vertices is more than the limit of {limit}")]
    TooManyVertices { count: usize, limit: usize },
    #[error(transparent)]
    Mesh(#[from] MeshError),
}

/// A failed read: the format tried, what is wrong, and where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}{}: {kind}", format_text(.format), location_text(.location))]
pub struct ParseError {
    pub format: Option<Format>,
    pub kind: ParseErrorKind,
    pub location: Location,
}

/// `STL ` (upper-case name and a space), or nothing when the format is unknown.
fn format_text(format: &Option<Format>) -> String {
    format
        .map(|f| format!("{} ", f.name().to_ascii_uppercase()))
        .unwrap_or_default()
}

fn location_text(location: &Location) -> String {
    match location {
        Location::Line(n) => format!("line {n}"),
        Location::Byte(n) => format!("byte {n}"),
        Location::Whole => "file".to_string(),
    }
}

impl ParseError {
    /// A stable machine-readable code for the problem (`empty`, `truncated`, `syntax`, ...).
    pub fn code(&self) -> &'static str {
        match &self.kind {
            ParseErrorKind::Empty => "empty",
            ParseErrorKind::UnknownFormat => "unknown_format",
            ParseErrorKind::Truncated(_) => "truncated",
            ParseErrorKind::Syntax(_) => "syntax",
            ParseErrorKind::Unsupported(_) => "unsupported",
            ParseErrorKind::StlCountMismatch { .. } => "stl_count_mismatch",
            ParseErrorKind::TooManyFaces { .. } => "too_many_faces",
            ParseErrorKind::TooManyVertices { .. } => "too_many_vertices",
            ParseErrorKind::Mesh(MeshError::NoFaces) => "no_faces",
            ParseErrorKind::Mesh(MeshError::NonFiniteVertex { .. }) => "non_finite_coordinate",
            ParseErrorKind::Mesh(MeshError::IndexOutOfRange { .. }) => "index_out_of_range",
        }
    }
}

/// Recognises the format from the first bytes (magic words, keywords, STL size arithmetic).
pub fn detect(bytes: &[u8]) -> Option<Format> {
    detect::detect(bytes)
}

/// Parses `bytes` as `format`. STL vertices are merged where positions are exactly equal, so the
/// vertex count is the number of distinct positions.
///
/// Errors name the 1-based line (text) or 0-based byte offset (binary) of the problem; limits
/// are checked before anything is reserved for what a header announces, and reservations are
/// capped by what the remaining bytes can hold.
pub fn read(bytes: &[u8], format: Format, limits: &ReadLimits) -> Result<Mesh, ParseError> {
    if bytes.iter().all(|b| b.is_ascii_whitespace()) {
        return Err(ParseError {
            format: Some(format),
            kind: ParseErrorKind::Empty,
            location: Location::Whole,
        });
    }
    match format {
        Format::Obj => obj::read(bytes, limits),
        Format::Stl => stl::read(bytes, limits),
        Format::Ply => ply::read(bytes, limits),
        Format::Vtk => vtk::read(bytes, limits),
    }
}

/// Detects the format (explicit > content type > bytes) and parses.
pub fn read_any(
    bytes: &[u8],
    format: Option<Format>,
    content_type: Option<&str>,
    limits: &ReadLimits,
) -> Result<(Mesh, Format), ParseError> {
    if bytes.is_empty() {
        return Err(ParseError {
            format,
            kind: ParseErrorKind::Empty,
            location: Location::Whole,
        });
    }
    let format = format
        .or_else(|| content_type.and_then(Format::from_content_type))
        .or_else(|| detect(bytes))
        .ok_or(ParseError {
            format: None,
            kind: ParseErrorKind::UnknownFormat,
            location: Location::Whole,
        })?;
    read(bytes, format, limits).map(|m| (m, format))
}

/// Serialises a mesh; `encoding` applies to STL and PLY.
///
/// OBJ, VTK and the ASCII encodings write coordinates as the shortest text that parses back to
/// the same `f64`, so they round-trip exactly; binary PLY stores doubles (exact); binary STL
/// stores f32, the format's only precision.
pub fn write(mesh: &Mesh, format: Format, encoding: Encoding) -> Vec<u8> {
    match (format, encoding) {
        (Format::Obj, _) => obj::write(mesh),
        (Format::Vtk, _) => vtk::write(mesh),
        (Format::Stl, Encoding::Binary) => stl::write_binary(mesh),
        (Format::Stl, Encoding::Ascii) => stl::write_ascii(mesh),
        (Format::Ply, Encoding::Binary) => ply::write_binary(mesh),
        (Format::Ply, Encoding::Ascii) => ply::write_ascii(mesh),
    }
}
