//! Glue between stored bytes and the domain's `Mesh`: parse with the configured limits,
//! convert units to millimetres, measure, and serialise for download. Synchronous CPU work:
//! callers run it on a blocking thread.

use crate::mesh::Mesh;
use crate::mesh::io::{self, Encoding, Format, Location, ParseError, ParseErrorKind, ReadLimits};
use crate::mesh::report::{MeshReport, measure};

/// Length units a client may upload in; stored meshes are reported in millimetres.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Units {
    #[default]
    Mm,
    Cm,
    M,
}

impl Units {
    pub fn parse(s: &str) -> Option<Units> {
        match s.to_ascii_lowercase().as_str() {
            "mm" => Some(Units::Mm),
            "cm" => Some(Units::Cm),
            "m" => Some(Units::M),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Units::Mm => "mm",
            Units::Cm => "cm",
            Units::M => "m",
        }
    }

    /// Millimetres per unit.
    pub fn to_mm(self) -> f64 {
        match self {
            Units::Mm => 1.0,
            Units::Cm => 10.0,
            Units::M => 1000.0,
        }
    }
}

/// Scales a mesh into millimetres. Overflow to infinity is reported like a non-finite input.
pub fn to_millimetres(mesh: Mesh, units: Units) -> Result<Mesh, ParseError> {
    if units == Units::Mm {
        return Ok(mesh);
    }
    let s = units.to_mm();
    let vertices = mesh
        .vertices()
        .iter()
        .map(|p| [p[0] * s, p[1] * s, p[2] * s])
        .collect();
    Mesh::new(vertices, mesh.faces().to_vec()).map_err(|e| ParseError {
        format: None,
        kind: ParseErrorKind::Mesh(e),
        location: Location::Whole,
    })
}

/// A parsed upload: the mesh in mm, the format it was read as, and its report.
#[derive(Debug, Clone)]
pub struct Parsed {
    pub mesh: Mesh,
    pub format: Format,
    pub report: MeshReport,
}

/// Detects the format (explicit > content type > bytes), parses, converts and measures.
pub fn parse_upload(
    bytes: &[u8],
    format: Option<Format>,
    content_type: Option<&str>,
    units: Units,
    limits: &ReadLimits,
) -> Result<Parsed, ParseError> {
    let (mesh, format) = io::read_any(bytes, format, content_type, limits)?;
    let mesh = to_millimetres(mesh, units)?;
    let report = measure(&mesh);
    Ok(Parsed {
        mesh,
        format,
        report,
    })
}

/// Parses stored bytes of a known format and converts them to mm.
pub fn load_stored(
    bytes: &[u8],
    format: Format,
    units: Units,
    limits: &ReadLimits,
) -> Result<Mesh, ParseError> {
    to_millimetres(io::read(bytes, format, limits)?, units)
}

/// The `format=json` body: `{vertices: [[x, y, z]...], faces: [[i, j, k]...]}`.
#[derive(Debug, serde::Serialize)]
pub struct MeshJson<'a> {
    pub vertices: &'a [[f64; 3]],
    pub faces: &'a [[usize; 3]],
}

/// What a download may be: one of the file formats, or JSON.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutFormat {
    File(Format, Encoding),
    Json,
}

/// Serialises for download; returns the bytes and their Content-Type.
pub fn render(mesh: &Mesh, out: OutFormat) -> (Vec<u8>, &'static str) {
    match out {
        OutFormat::File(format, encoding) => {
            (io::write(mesh, format, encoding), format.content_type())
        }
        OutFormat::Json => {
            let body = MeshJson {
                vertices: mesh.vertices(),
                faces: mesh.faces(),
            };
            // Serialising plain numbers and arrays cannot fail.
            (
                serde_json::to_vec(&body).unwrap_or_default(),
                "application/json",
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn triangle(scale: f64) -> Mesh {
        Mesh::new(
            vec![[0.0, 0.0, 0.0], [scale, 0.0, 0.0], [0.0, scale, 0.0]],
            vec![[0, 1, 2]],
        )
        .unwrap()
    }

    #[test]
    fn units_scale_to_millimetres() {
        let m = to_millimetres(triangle(1.0), Units::Cm).unwrap();
        assert_eq!(m.vertices()[1], [10.0, 0.0, 0.0]);
        let m = to_millimetres(triangle(0.5), Units::M).unwrap();
        assert_eq!(m.vertices()[2], [0.0, 500.0, 0.0]);
        assert_eq!(
            to_millimetres(triangle(2.0), Units::Mm).unwrap(),
            triangle(2.0)
        );
    }

    #[test]
    fn overflow_to_infinity_is_an_error() {
        let e = to_millimetres(triangle(1e306), Units::M).unwrap_err();
        assert_eq!(e.code(), "non_finite_coordinate");
    }

    #[test]
    fn json_render_has_vertices_and_faces() {
        let (bytes, ct) = render(&triangle(1.0), OutFormat::Json);
        assert_eq!(ct, "application/json");
        let v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        assert_eq!(v["faces"], serde_json::json!([[0, 1, 2]]));
        assert_eq!(v["vertices"][1], serde_json::json!([1.0, 0.0, 0.0]));
    }
}
