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

/// Reads a native model file back: the model and its metadata, bit-exactly as written.
pub fn import_native(bytes: &[u8]) -> Result<(ShapeModel, serde_json::Value), NativeError> {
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
    let h_len = u32::from_le_bytes(bytes[12..16].try_into().expect("4 bytes")) as usize;
    let header_bytes = bytes.get(16..16 + h_len).ok_or(NativeError::Truncated)?;
    let header: Header =
        serde_json::from_slice(header_bytes).map_err(|e| NativeError::Header(e.to_string()))?;
    let (np, nm, ns) = (header.n_landmarks, header.n_modes, header.n_shapes);
    let get = |name: &'static str, dtype: &str, shape: &[usize]| -> Result<&[u8], NativeError> {
        let a = header
            .arrays
            .iter()
            .find(|a| a.name == name)
            .ok_or(NativeError::Array(name))?;
        if a.dtype != dtype || a.shape != shape {
            return Err(NativeError::Array(name));
        }
        let len = shape
            .iter()
            .try_fold(8usize, |acc, &d| acc.checked_mul(d))
            .ok_or(NativeError::Array(name))?;
        let end = a.offset.checked_add(len).ok_or(NativeError::Truncated)?;
        bytes.get(a.offset..end).ok_or(NativeError::Truncated)
    };
    let points = |v: Vec<f64>| {
        v.chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect::<Vec<Point3>>()
    };
    let mean = points(read_f8(get("mean", "<f8", &[np, 3])?));
    let modes_flat = read_f8(get("modes", "<f8", &[nm, np, 3])?);
    let modes = if np == 0 {
        vec![Vec::new(); nm]
    } else {
        modes_flat
            .chunks_exact(3 * np)
            .map(|c| points(c.to_vec()))
            .collect()
    };
    let eigenvalues = read_f8(get("eigenvalues", "<f8", &[nm])?);
    let weights = read_f8(get("weights", "<f8", &[np])?);
    let n_faces = header
        .arrays
        .iter()
        .find(|a| a.name == "faces")
        .and_then(|a| a.shape.first().copied())
        .ok_or(NativeError::Array("faces"))?;
    let faces_raw = get("faces", "<u8", &[n_faces, 3])?;
    let mut faces = Vec::with_capacity(n_faces);
    for c in faces_raw.chunks_exact(24) {
        let v = |i: usize| {
            u64::from_le_bytes(c[8 * i..8 * i + 8].try_into().expect("8 bytes")) as usize
        };
        let f = [v(0), v(1), v(2)];
        if f.iter().any(|&x| x >= np) {
            return Err(NativeError::Inconsistent(format!(
                "face {f:?} refers past the {np} landmarks"
            )));
        }
        faces.push(f);
    }
    let scores_flat = read_f8(get("scores", "<f8", &[ns, nm])?);
    let scores = if nm == 0 {
        vec![Vec::new(); ns]
    } else {
        scores_flat.chunks_exact(nm).map(|c| c.to_vec()).collect()
    };
    let [nu, nv] = header.grid;
    if nu.checked_mul(nv) != Some(np) {
        return Err(NativeError::Inconsistent(format!(
            "grid {nu} x {nv} does not hold {np} landmarks"
        )));
    }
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
}
