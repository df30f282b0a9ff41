//! NRRD (teem's "nearly raw raster data", what 3D Slicer writes as `.nrrd` / `.seg.nrrd`): the
//! text header up to the blank line, with attached data in raw, gzip or ASCII encoding.
//!
//! Hand-written: the header is a few `field: value` lines, and no maintained Rust crate reads
//! NRRD. Detached data (`data file:`) needs a second file, which an upload cannot carry.

use super::scalar::Scalar;
use super::transform::{Affine, Frame};
use super::{Header, ImageError, ImageKind};

const NAME: &str = "NRRD";
/// A header longer than this is refused (real ones are a few hundred bytes to a few KiB).
const MAX_HEADER_BYTES: usize = 1 << 20;

/// How the voxel bytes after the header are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataEncoding {
    Raw,
    Gzip,
    Ascii,
}

/// Where the voxel data is: its encoding, the byte offset where the (possibly compressed)
/// stream starts, and how many decoded bytes to skip first (-1: raw data at the file's end).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DataSpec {
    pub encoding: DataEncoding,
    pub start: usize,
    pub byte_skip: i64,
}

/// True when `bytes` start with an NRRD magic line.
pub fn sniff(bytes: &[u8]) -> bool {
    bytes.len() >= 8 && &bytes[..7] == b"NRRD000" && (b'1'..=b'9').contains(&bytes[7])
}

fn bad(message: impl Into<String>) -> ImageError {
    ImageError::bad_header(NAME, message)
}

/// `(a,b,c)` -> [a, b, c]; `None` for `none`.
fn parse_vector(s: &str) -> Result<Option<[f64; 3]>, ImageError> {
    let t = s.trim();
    if t.eq_ignore_ascii_case("none") {
        return Ok(None);
    }
    let inner = t
        .strip_prefix('(')
        .and_then(|r| r.strip_suffix(')'))
        .ok_or_else(|| bad(format!("`{t}` is not a vector like (x,y,z)")))?;
    let v: Vec<f64> = inner
        .split(',')
        .map(|x| parse_number(x.trim()))
        .collect::<Result<_, _>>()?;
    <[f64; 3]>::try_from(v)
        .map(Some)
        .map_err(|v| bad(format!("vector `{t}` has {} components, not 3", v.len())))
}

/// A real number; `nan` and `inf` parse (the transform check refuses them later).
fn parse_number(s: &str) -> Result<f64, ImageError> {
    s.parse::<f64>()
        .map_err(|_| bad(format!("`{s}` is not a number")))
}

/// Splits `(a,b,c) none (d,e,f)` into its items (vectors may contain spaces).
fn split_vectors(s: &str) -> Result<Vec<String>, ImageError> {
    let mut items = Vec::new();
    let mut rest = s.trim();
    while !rest.is_empty() {
        if rest.starts_with('(') {
            let end = rest
                .find(')')
                .ok_or_else(|| bad(format!("unclosed vector in `{s}`")))?;
            items.push(
                rest[..=end]
                    .chars()
                    .filter(|c| !c.is_whitespace())
                    .collect(),
            );
            rest = rest[end + 1..].trim_start();
        } else {
            let end = rest.find(char::is_whitespace).unwrap_or(rest.len());
            items.push(rest[..end].to_string());
            rest = rest[end..].trim_start();
        }
    }
    Ok(items)
}

fn frame_name(space: &str) -> String {
    match space.trim().to_ascii_lowercase().as_str() {
        "right-anterior-superior" | "ras" => "RAS".into(),
        "left-anterior-superior" | "las" => "LAS".into(),
        "left-posterior-superior" | "lps" => "LPS".into(),
        "scanner-xyz" => "scanner-xyz".into(),
        "3d-right-handed" => "3D-right-handed".into(),
        "3d-left-handed" => "3D-left-handed".into(),
        other => other.to_string(),
    }
}

fn unit_to_mm(unit: &str) -> Option<f64> {
    match unit.trim().trim_matches('"').to_ascii_lowercase().as_str() {
        "mm" | "millimeter" | "millimeters" | "millimetre" | "millimetres" | "" => Some(1.0),
        "cm" => Some(10.0),
        "m" | "meter" | "meters" | "metre" | "metres" => Some(1000.0),
        "um" | "micron" | "microns" | "µm" => Some(1e-3),
        _ => None,
    }
}

/// Parses the header; returns it with where the data starts.
pub fn parse(bytes: &[u8]) -> Result<(Header, DataSpec), ImageError> {
    if !sniff(bytes) {
        return Err(ImageError::NotAnImage);
    }
    // The header ends at the first empty line.
    let window = &bytes[..bytes.len().min(MAX_HEADER_BYTES)];
    let mut end = None;
    let mut pos = 0;
    let mut lines = Vec::new();
    while pos < window.len() {
        let nl = match window[pos..].iter().position(|&b| b == b'\n') {
            Some(n) => pos + n,
            None => break,
        };
        let line = &window[pos..nl];
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        pos = nl + 1;
        if line.is_empty() {
            end = Some(pos);
            break;
        }
        lines.push(String::from_utf8_lossy(line).into_owned());
    }
    let start = match end {
        Some(e) => e,
        None if bytes.len() > MAX_HEADER_BYTES => {
            return Err(bad(format!(
                "no blank line ends the header within {MAX_HEADER_BYTES} bytes"
            )));
        }
        None => {
            if lines.iter().any(|l| {
                let k = l
                    .split(':')
                    .next()
                    .unwrap_or("")
                    .trim()
                    .to_ascii_lowercase();
                k == "data file" || k == "datafile"
            }) {
                return Err(ImageError::unsupported(
                    NAME,
                    "the header names a detached data file; upload an .nrrd with attached data",
                ));
            }
            return Err(ImageError::Truncated {
                format: NAME,
                needed: bytes.len() as u64 + 1,
                got: bytes.len() as u64,
            });
        }
    };

    let mut fields = std::collections::HashMap::new();
    for line in lines.iter().skip(1) {
        if line.starts_with('#') {
            continue;
        }
        let Some(colon) = line.find(':') else {
            return Err(bad(format!("line `{line}` is not `field: value`")));
        };
        if line[colon + 1..].starts_with('=') {
            continue; // a `key:=value` pair (Slicer's segment names, colours)
        }
        let (k, v) = (&line[..colon], &line[colon + 1..]);
        fields.insert(k.trim().to_ascii_lowercase(), v.trim().to_string());
    }
    let get = |k: &str| fields.get(k).map(String::as_str);
    let require = |k: &str| get(k).ok_or_else(|| bad(format!("the `{k}` field is missing")));

    if get("data file").or(get("datafile")).is_some() {
        return Err(ImageError::unsupported(
            NAME,
            "the header names a detached data file; upload an .nrrd with attached data",
        ));
    }
    let type_name = require("type")?;
    let scalar = Scalar::from_nrrd(type_name).ok_or_else(|| ImageError::BadDatatype {
        format: NAME,
        datatype: type_name.to_string(),
    })?;
    let dimension: usize = require("dimension")?
        .parse()
        .map_err(|_| bad("`dimension` is not a whole number"))?;
    if !(1..=16).contains(&dimension) {
        return Err(bad(format!("dimension {dimension} is out of range")));
    }
    let sizes: Vec<u64> = require("sizes")?
        .split_whitespace()
        .map(|s| {
            s.parse::<u64>()
                .map_err(|_| bad(format!("size `{s}` is not a whole number")))
        })
        .collect::<Result<_, _>>()?;
    if sizes.len() != dimension {
        return Err(bad(format!(
            "{} sizes for dimension {dimension}",
            sizes.len()
        )));
    }
    if sizes.contains(&0) {
        return Err(ImageError::ZeroSized { dims: sizes });
    }
    let encoding = match require("encoding")?.to_ascii_lowercase().as_str() {
        "raw" => DataEncoding::Raw,
        "gzip" | "gz" => DataEncoding::Gzip,
        "ascii" | "text" | "txt" => DataEncoding::Ascii,
        other => {
            return Err(ImageError::unsupported(
                NAME,
                format!("encoding `{other}`; save as raw or gzip"),
            ));
        }
    };
    let big_endian = match get("endian").map(str::to_ascii_lowercase).as_deref() {
        None | Some("little") => false,
        Some("big") => true,
        Some(e) => return Err(bad(format!("endian `{e}` is neither little nor big"))),
    };

    // Which axes are spatial: `none` in space directions, else a non-spatial kind.
    let directions: Option<Vec<Option<[f64; 3]>>> = match get("space directions") {
        Some(s) => {
            let items = split_vectors(s)?;
            if items.len() != dimension {
                return Err(bad(format!(
                    "{} space directions for dimension {dimension}",
                    items.len()
                )));
            }
            Some(
                items
                    .iter()
                    .map(|i| parse_vector(i))
                    .collect::<Result<_, _>>()?,
            )
        }
        None => None,
    };
    let kinds: Option<Vec<String>> = get("kinds").map(|k| {
        k.split_whitespace()
            .map(|s| s.to_ascii_lowercase())
            .collect()
    });
    let spatial: Vec<bool> = (0..dimension)
        .map(|a| match (&directions, &kinds) {
            (Some(d), _) => d[a].is_some(),
            (None, Some(k)) => matches!(
                k.get(a).map(String::as_str),
                Some("domain" | "space" | "???" | "none") | None
            ),
            (None, None) => true,
        })
        .collect();
    let spatial_axes: Vec<usize> = (0..dimension).filter(|&a| spatial[a]).collect();
    if spatial_axes.len() != 3 {
        return Err(ImageError::unsupported(
            NAME,
            format!("{} spatial axes; a label volume has 3", spatial_axes.len()),
        ));
    }
    // A non-spatial axis (Slicer's segmentation layers) is allowed when it is the fastest one
    // (or has a single sample anywhere); each voxel then has that many values.
    let mut components = 1u64;
    for a in (0..dimension).filter(|&a| !spatial[a]) {
        if sizes[a] == 1 {
            continue;
        }
        if a != 0 {
            return Err(ImageError::unsupported(
                NAME,
                format!(
                    "axis {a} is non-spatial with {} samples; only the first axis may list layers",
                    sizes[a]
                ),
            ));
        }
        components = sizes[a];
    }
    let dims = [0, 1, 2].map(|i| sizes[spatial_axes[i]]);

    let to_mm = match get("space units") {
        Some(u) => {
            let factors: Vec<Option<f64>> = u.split_whitespace().map(unit_to_mm).collect();
            let first = factors.first().copied().flatten();
            if factors.iter().any(|f| f.is_none() || *f != first) {
                return Err(ImageError::unsupported(
                    NAME,
                    format!("space units `{u}`; use mm, cm or m for every axis"),
                ));
            }
            first.unwrap_or(1.0)
        }
        None => 1.0,
    };
    let (affine, frame) = match &directions {
        Some(d) => {
            let space = match (get("space"), get("space dimension")) {
                (Some(s), _) => frame_name(s),
                (None, Some("3")) => "unknown".to_string(),
                (None, Some(n)) => {
                    return Err(ImageError::unsupported(
                        NAME,
                        format!("space dimension {n}; a label volume has 3"),
                    ));
                }
                (None, None) => {
                    return Err(bad("space directions without `space` or `space dimension`"));
                }
            };
            let columns = [0, 1, 2].map(|i| d[spatial_axes[i]].unwrap_or([0.0; 3]));
            let origin = match get("space origin") {
                Some(o) => parse_vector(o)?.ok_or_else(|| bad("space origin is `none`"))?,
                None => [0.0; 3],
            };
            (
                Affine::from_columns(columns, origin),
                Frame {
                    space,
                    source: "space directions".into(),
                    code: None,
                },
            )
        }
        None => {
            let spacings: Vec<f64> = match get("spacings") {
                Some(s) => s
                    .split_whitespace()
                    .map(parse_number)
                    .collect::<Result<_, _>>()?,
                None => vec![1.0; dimension],
            };
            if spacings.len() != dimension {
                return Err(bad(format!(
                    "{} spacings for dimension {dimension}",
                    spacings.len()
                )));
            }
            let sp = [0, 1, 2].map(|i| spacings[spatial_axes[i]]);
            (
                Affine::diagonal(sp, [0.0; 3]),
                Frame {
                    space: "unknown".into(),
                    source: if get("spacings").is_some() {
                        "spacings".into()
                    } else {
                        "none".into()
                    },
                    code: None,
                },
            )
        }
    };
    let affine = affine.scaled(to_mm);
    affine.validate()?;

    let parse_int = |k: &str| -> Result<i64, ImageError> {
        match get(k) {
            None => Ok(0),
            Some(v) => v
                .parse::<i64>()
                .map_err(|_| bad(format!("`{k}` `{v}` is not a whole number"))),
        }
    };
    let line_skip = parse_int("line skip")?;
    let byte_skip = parse_int("byte skip")?;
    if line_skip < 0 || byte_skip < -1 || (byte_skip == -1 && encoding != DataEncoding::Raw) {
        return Err(bad(format!(
            "line skip {line_skip} / byte skip {byte_skip} are not usable here"
        )));
    }
    let mut data_start = start;
    for _ in 0..line_skip {
        match bytes[data_start..].iter().position(|&b| b == b'\n') {
            Some(n) => data_start += n + 1,
            None => {
                return Err(ImageError::DataLength {
                    expected: 1,
                    got: 0,
                });
            }
        }
    }
    Ok((
        Header {
            kind: ImageKind::Nrrd,
            compressed: encoding == DataEncoding::Gzip,
            dims: dims.map(|d| d as usize),
            components: components as usize,
            scalar,
            big_endian,
            affine,
            frame,
            scaling: None,
        },
        DataSpec {
            encoding,
            start: data_start,
            byte_skip,
        },
    ))
}
