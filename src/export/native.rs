//! The native model file: a small JSON header followed by raw little-endian arrays, so it
//! round-trips bit-exactly and loads with numpy alone (`np.frombuffer` at the listed offsets).
//!
//! Layout (all integers little-endian):
//! - bytes 0..8: magic `AORTASSM`
//! - bytes 8..12: u32 format version (1)
//! - bytes 12..16: u32 header length H in bytes
//! - bytes 16..16+H: UTF-8 JSON header `{"grid": [nu, nv], "n_landmarks", "n_modes", "n_shapes",
//!   "metadata": {...}, "arrays": [{"name", "dtype", "shape", "offset"}]}` (offset from file start)
//! - then each array, starting on an 8-byte boundary, C order:
//!   `mean` `<f8` (n_P, 3) mm; `modes` `<f8` (n_modes, n_P, 3); `eigenvalues` `<f8` (n_modes,)
//!   mm^2; `weights` `<f8` (n_P,); `faces` `<u8` (n_F, 3); `scores` `<f8` (n_S, n_modes).
//!
//! numpy: `h = json.loads(b[16:16+int.from_bytes(b[12:16], 'little')])`, then for each array
//! `np.frombuffer(b, dtype=a['dtype'], count=prod(a['shape']), offset=a['offset']).reshape(a['shape'])`.

use crate::mesh::Point3;
use crate::mesh::io::bounds::{self, BoundsError};
use crate::ssm::model::ShapeModel;

pub const MAGIC: &[u8; 8] = b"AORTASSM";
pub const VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NativeError {
    #[error("not a native model file (no AORTASSM magic); export it again with format=native")]
    BadMagic,
    #[error("native model format version {0} is not supported (this build reads version 1)")]
    Version(u32),
    #[error("the file is truncated or an array lies outside it; the upload was cut short")]
    Truncated,
    #[error("the header is not valid: {0}")]
    Header(String),
    #[error("array `{0}` is missing or has the wrong dtype or shape")]
    Array(&'static str),
    #[error("the arrays are not a consistent model: {0}")]
    Inconsistent(String),
    #[error("the header announces more than this server reads: {0}")]
    Bounds(#[from] BoundsError),
}

#[derive(serde::Serialize, serde::Deserialize)]
struct Header {
    grid: [usize; 2],
    n_landmarks: usize,
    n_modes: usize,
    n_shapes: usize,
    metadata: serde_json::Value,
    arrays: Vec<ArrayEntry>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct ArrayEntry {
    name: String,
    dtype: String,
    shape: Vec<usize>,
    offset: usize,
}

/// Writes `model` and free-form training `metadata` (any JSON) as a native model file.
pub fn export_native(model: &ShapeModel, metadata: &serde_json::Value) -> Vec<u8> {
    let np = model.n_landmarks();
    let nm = model.n_modes();
    let ns = model.scores.len();
    let flat = |pts: &[Point3]| {
        pts.iter()
            .flat_map(|p| p.iter().copied())
            .collect::<Vec<f64>>()
    };
    let arrays: Vec<(&str, &str, Vec<usize>, Vec<u8>)> = vec![
        ("mean", "<f8", vec![np, 3], f8(&flat(&model.mean))),
        (
            "modes",
            "<f8",
            vec![nm, np, 3],
            f8(&model.modes.iter().flat_map(|m| flat(m)).collect::<Vec<_>>()),
        ),
        ("eigenvalues", "<f8", vec![nm], f8(&model.eigenvalues)),
        ("weights", "<f8", vec![np], f8(&model.weights)),
        (
            "faces",
            "<u8",
            vec![model.faces.len(), 3],
            u8s(model.faces.iter().flat_map(|f| f.iter().map(|&v| v as u64))),
        ),
        (
            "scores",
            "<f8",
            vec![ns, nm],
            f8(&model.scores.iter().flatten().copied().collect::<Vec<_>>()),
        ),
    ];
    // The header's length depends on the offsets it lists; offsets are computed for a header
    // padded to a fixed size, so one pass suffices: pad the header with spaces up to 8-byte blocks.
    let entries = |base: usize| {
        let mut off = base;
        arrays
            .iter()
            .map(|(name, dtype, shape, bytes)| {
                let e = ArrayEntry {
                    name: name.to_string(),
                    dtype: dtype.to_string(),
                    shape: shape.clone(),
                    offset: off,
                };
                off += bytes.len().div_ceil(8) * 8;
                e
            })
            .collect::<Vec<_>>()
    };
    let header_of = |base: usize| Header {
        grid: model.grid,
        n_landmarks: np,
        n_modes: nm,
        n_shapes: ns,
        metadata: metadata.clone(),
        arrays: entries(base),
    };
    // Offsets have at most ~20 digits each, so reserving 256 extra bytes always fits.
    let probe = serde_json::to_vec(&header_of(0)).expect("header serializes");
    let h_len = (probe.len() + 256).div_ceil(8) * 8;
    let mut header = serde_json::to_vec(&header_of(16 + h_len)).expect("header serializes");
    header.resize(h_len, b' ');
    let mut out =
        Vec::with_capacity(16 + h_len + arrays.iter().map(|a| a.3.len() + 8).sum::<usize>());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&(h_len as u32).to_le_bytes());
    out.extend_from_slice(&header);
    for (_, _, _, bytes) in &arrays {
        out.extend_from_slice(bytes);
        out.resize(out.len().div_ceil(8) * 8, 0);
    }
    out
}

/// The largest model an import accepts. A header announcing more is refused before anything
/// is allocated for it: counts that size nothing in the file (a scores array of shape
/// `[10^12, 0]` holds no bytes) are bounded only by these.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModelLimits {
    pub max_landmarks: usize,
    pub max_modes: usize,
    pub max_shapes: usize,
    pub max_faces: usize,
}

impl Default for ModelLimits {
    /// The largest landmark grid training makes (401 x 401), its triangles, and far more modes
    /// and shapes than any training set of this service.
    fn default() -> Self {
        Self {
            max_landmarks: 401 * 401,
            max_modes: 10_000,
            max_shapes: 10_000,
            max_faces: 2 * 401 * 401,
        }
    }
}

/// Reads a native model file back: the model and its metadata, bit-exactly as written, within
/// the default [`ModelLimits`].
pub fn import_native(bytes: &[u8]) -> Result<(ShapeModel, serde_json::Value), NativeError> {
    import_native_with(bytes, &ModelLimits::default())
}

/// As [`import_native`], within `limits`. Every count of the header is checked against the
/// limits and every array against the bytes present before anything is allocated, so memory
/// use stays a small multiple of the file's size.
pub fn import_native_with(
    bytes: &[u8],
    limits: &ModelLimits,
) -> Result<(ShapeModel, serde_json::Value), NativeError> {
    if bytes.len() < 16 {
        return Err(NativeError::Truncated);
    }
    if &bytes[0..8] != MAGIC {
        return Err(NativeError::BadMagic);
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if version != VERSION {
        return Err(NativeError::Version(version));
    }
    let h_len = bounds::count_u64(
        "the header length",
        u32::from_le_bytes(bytes[12..16].try_into().expect("4 bytes")).into(),
    )?;
    let header_bytes = &bytes
        [bounds::span("the header", 16, h_len, bytes.len()).map_err(|_| NativeError::Truncated)?];
    let header: Header =
        serde_json::from_slice(header_bytes).map_err(|e| NativeError::Header(e.to_string()))?;
    let np = bounds::limit("n_landmarks", header.n_landmarks, limits.max_landmarks)?;
    let nm = bounds::limit("n_modes", header.n_modes, limits.max_modes)?;
    let ns = bounds::limit("n_shapes", header.n_shapes, limits.max_shapes)?;
    let [nu, nv] = header.grid;
    if nu.checked_mul(nv) != Some(np) {
        return Err(NativeError::Inconsistent(format!(
            "grid {nu} x {nv} does not hold {np} landmarks"
        )));
    }
    if np == 0 {
        return Err(NativeError::Inconsistent(
            "the model has no landmarks".into(),
        ));
    }
    let get = |name: &'static str, dtype: &str, shape: &[usize]| -> Result<&[u8], NativeError> {
        let a = header
            .arrays
            .iter()
            .find(|a| a.name == name)
            .ok_or(NativeError::Array(name))?;
        if a.dtype != dtype || a.shape != shape {
            return Err(NativeError::Array(name));
        }
        let what = format!("array `{name}`");
        let len = bounds::bytes(&what, bounds::product(&what, shape)?, 8)?;
        let range =
            bounds::span(&what, a.offset, len, bytes.len()).map_err(|_| NativeError::Truncated)?;
        Ok(&bytes[range])
    };
    let points = |v: Vec<f64>| {
        v.chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect::<Vec<Point3>>()
    };
    let mean = points(read_f8(get("mean", "<f8", &[np, 3])?));
    let modes_flat = read_f8(get("modes", "<f8", &[nm, np, 3])?);
    // np > 0, so the chunks are exactly the nm modes the array's bytes hold.
    let modes = modes_flat
        .chunks_exact(3 * np)
        .map(|c| points(c.to_vec()))
        .collect();
    let eigenvalues = read_f8(get("eigenvalues", "<f8", &[nm])?);
    let weights = read_f8(get("weights", "<f8", &[np])?);
    let n_faces = header
        .arrays
        .iter()
        .find(|a| a.name == "faces")
        .and_then(|a| a.shape.first().copied())
        .ok_or(NativeError::Array("faces"))?;
    let n_faces = bounds::limit("the faces count", n_faces, limits.max_faces)?;
    let faces_raw = get("faces", "<u8", &[n_faces, 3])?;
    let mut faces = Vec::with_capacity(n_faces);
    for c in faces_raw.chunks_exact(24) {
        let v = |i: usize| u64::from_le_bytes(c[8 * i..8 * i + 8].try_into().expect("8 bytes"));
        let f = [v(0), v(1), v(2)];
        if f.iter().any(|&x| x >= np as u64) {
            return Err(NativeError::Inconsistent(format!(
                "face {f:?} refers past the {np} landmarks"
            )));
        }
        faces.push(f.map(|x| x as usize));
    }
    let scores_flat = read_f8(get("scores", "<f8", &[ns, nm])?);
    let scores = if nm == 0 {
        // No bytes back these rows; `ns` is bounded by the limit checked above.
        vec![Vec::new(); ns]
    } else {
        scores_flat.chunks_exact(nm).map(|c| c.to_vec()).collect()
    };
    let model = ShapeModel {
        grid: header.grid,
        mean,
        modes,
        eigenvalues,
        weights,
        faces,
        scores,
    };
    Ok((model, header.metadata))
}

fn f8(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn u8s(v: impl Iterator<Item = u64>) -> Vec<u8> {
    v.flat_map(|x| x.to_le_bytes()).collect()
}

fn read_f8(b: &[u8]) -> Vec<f64> {
    b.chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::ssm::pca::pca;

    /// A small model from PCA of bent, scaled grids (4 x 5 landmarks, 3 modes).
    pub(crate) fn small_model() -> ShapeModel {
        let shapes: Vec<Vec<Point3>> = (0..4)
            .map(|s| {
                let s = s as f64;
                (0..4)
                    .flat_map(|i| {
                        (0..5).map(move |j| {
                            let th = std::f64::consts::TAU * i as f64 / 3.0;
                            let r = 10.0 + s * 0.7 + 0.1 * (j as f64) * s.sin();
                            [
                                r * th.cos() + 0.01 * s * (j * j) as f64,
                                r * th.sin(),
                                7.0 * j as f64 + 0.3 * s,
                            ]
                        })
                    })
                    .collect()
            })
            .collect();
        ShapeModel::from_pca(&pca(&shapes, None).unwrap(), [4, 5]).unwrap()
    }

    #[test]
    fn export_and_import_round_trip_bit_exactly() {
        let m = small_model();
        let meta = serde_json::json!({"n_shapes": 4, "method": "mdl", "note": "test"});
        let bytes = export_native(&m, &meta);
        let (back, meta2) = import_native(&bytes).unwrap();
        assert_eq!(back, m);
        assert_eq!(meta2, meta);
        // Arrays start on 8-byte boundaries as the layout promises.
        let h_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        let h: serde_json::Value = serde_json::from_slice(&bytes[16..16 + h_len]).unwrap();
        for a in h["arrays"].as_array().unwrap() {
            assert_eq!(a["offset"].as_u64().unwrap() % 8, 0);
        }
    }

    #[test]
    fn damaged_files_are_refused() {
        let m = small_model();
        let bytes = export_native(&m, &serde_json::Value::Null);
        assert_eq!(
            import_native(b"NOTAMODELxxxxxxxx"),
            Err(NativeError::BadMagic)
        );
        assert_eq!(
            import_native(&bytes[..bytes.len() - 9]),
            Err(NativeError::Truncated)
        );
        let mut v2 = bytes.clone();
        v2[8] = 2;
        assert_eq!(import_native(&v2), Err(NativeError::Version(2)));
    }

    /// A native file with `header` (re-serialized, offsets as given) and `body` after it.
    fn with_header(header: &serde_json::Value, body: &[u8]) -> Vec<u8> {
        let h = serde_json::to_vec(header).unwrap();
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&(h.len() as u32).to_le_bytes());
        out.extend_from_slice(&h);
        out.extend_from_slice(body);
        out
    }

    #[test]
    fn r12_zero_mode_header_with_a_trillion_shapes_is_refused_before_allocating() {
        // The 720-byte file: no modes, 10^12 shapes, scores of shape [10^12, 0] (no
        // bytes), one landmark. Before the fix `vec![Vec::new(); n_shapes]` aborted the process.
        let arrays = serde_json::json!([
            {"name": "mean", "dtype": "<f8", "shape": [1, 3], "offset": 0},
            {"name": "modes", "dtype": "<f8", "shape": [0, 1, 3], "offset": 0},
            {"name": "eigenvalues", "dtype": "<f8", "shape": [0], "offset": 0},
            {"name": "weights", "dtype": "<f8", "shape": [1], "offset": 0},
            {"name": "faces", "dtype": "<u8", "shape": [0, 3], "offset": 0},
            {"name": "scores", "dtype": "<f8", "shape": [1_000_000_000_000u64, 0], "offset": 0},
        ]);
        let header = serde_json::json!({
            "grid": [1, 1], "n_landmarks": 1, "n_modes": 0, "n_shapes": 1_000_000_000_000u64,
            "metadata": {}, "arrays": arrays,
        });
        let file = with_header(&header, &[0u8; 256]);
        let err = import_native(&file).unwrap_err();
        assert!(
            matches!(&err, NativeError::Bounds(BoundsError::OverLimit { .. })),
            "{err:?}"
        );
        assert!(err.to_string().contains("n_shapes"), "{err}");
    }

    #[test]
    fn every_announced_count_is_bounded_by_limits_or_bytes() {
        let m = small_model();
        let good = export_native(&m, &serde_json::Value::Null);
        let h_len = u32::from_le_bytes(good[12..16].try_into().unwrap()) as usize;
        let header: serde_json::Value = serde_json::from_slice(&good[16..16 + h_len]).unwrap();
        let body = &good[16 + h_len..];
        let huge = serde_json::json!(u64::MAX / 2);
        let mut cases = Vec::new();
        for field in ["n_landmarks", "n_modes", "n_shapes"] {
            for v in [
                serde_json::json!(0),
                serde_json::json!(1),
                huge.clone(),
                serde_json::json!(-1),
            ] {
                let mut h = header.clone();
                h[field] = v;
                cases.push(h);
            }
        }
        for k in 0..6 {
            for dims in [
                vec![],
                vec![0],
                vec![1],
                vec![u64::MAX / 2, 3],
                vec![1 << 40, 0, 3],
            ] {
                let mut h = header.clone();
                h["arrays"][k]["shape"] = serde_json::json!(dims);
                cases.push(h);
            }
            for off in [
                serde_json::json!(u64::MAX),
                serde_json::json!(-8),
                serde_json::json!(good.len()),
            ] {
                let mut h = header.clone();
                h["arrays"][k]["offset"] = off;
                cases.push(h);
            }
        }
        for h in cases {
            // Offsets in the good header count from the file start; the rebuilt file has a
            // shorter header, so most cases also read misplaced arrays: still no panic, no abort.
            let _ = import_native(&with_header(&h, body));
        }
        let tight = ModelLimits {
            max_landmarks: 19,
            ..ModelLimits::default()
        };
        assert!(matches!(
            import_native_with(&good, &tight),
            Err(NativeError::Bounds(BoundsError::OverLimit { .. }))
        ));
    }
}
