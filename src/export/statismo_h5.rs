//! The statismo 0.9 layout of `statismo.rs` as a binary HDF5 file (what Statismo and Scalismo
//! open), and a statismo `.h5` read back into a model.
//!
//! Written with `hdf5-pure`, a pure-Rust HDF5 reader and writer: no C library to install or
//! link, and its files open in h5py and the HDF5 library (tests/statismo_h5.rs checks with h5py).
//!
//! Import takes a 0.9 file whose representer is a triangle mesh on a landmark grid: its cells
//! must be the grid triangulation of some `nu x nv` grid (`ShapeModel::faces` of a model of this
//! service; any other triangulation is refused, since fitting, sampling and the FE shell need the
//! grid). The statismo basis is Euclidean-orthonormal, so the imported model has uniform weights:
//! phi_k = sqrt(n_P) U_k and lambda_k = pcaVariance_k / n_P give `mean + U diag(sqrt(var)) alpha`
//! for coefficients beta = alpha, and the training scores are statismo's. Every array's size is
//! checked against the bytes present before it is read.

use hdf5_pure::{AttrValue, File, FileBuilder};

use super::statismo::{StatismoError, StatismoInfo, statismo_arrays};
use crate::mesh::Point3;
use crate::ssm::model::{ShapeModel, grid_faces};

/// The model as a statismo 0.9 HDF5 file (layout in `statismo.rs`).
pub fn export_statismo_h5(
    model: &ShapeModel,
    info: &StatismoInfo,
) -> Result<Vec<u8>, StatismoError> {
    let a = statismo_arrays(model)?;
    let np = model.n_landmarks();
    if let Some(f) = model.faces.iter().find(|f| f.iter().any(|&v| v >= np)) {
        return Err(StatismoError::Inconsistent(format!(
            "face {f:?} refers past the {np} landmarks"
        )));
    }
    let n_kept = a.pca_variance.len();
    let u64s = |n: usize| n as u64;
    let mut b = FileBuilder::new();

    let mut g = b.create_group("model");
    g.create_dataset("mean")
        .with_f64_data(&a.mean)
        .with_shape(&[u64s(3 * np)]);
    let basis: Vec<f64> = a.pca_basis.iter().flatten().copied().collect();
    g.create_dataset("pcaBasis")
        .with_f64_data(&basis)
        .with_shape(&[u64s(3 * np), u64s(n_kept)]);
    g.create_dataset("pcaVariance")
        .with_f64_data(&a.pca_variance)
        .with_shape(&[u64s(n_kept)]);
    g.create_dataset("noiseVariance")
        .with_f64_data(&[0.0])
        .with_shape(&[]);
    b.add_group(g.finish());

    let mut r = b.create_group("representer");
    r.set_attr(
        "name",
        AttrValue::AsciiString("itkStandardMeshRepresenter".into()),
    );
    r.set_attr("datasetType", AttrValue::AsciiString("POLYGON_MESH".into()));
    let points: Vec<f64> = (0..3)
        .flat_map(|d| model.mean.iter().map(move |p| p[d]))
        .collect();
    r.create_dataset("points")
        .with_f64_data(&points)
        .with_shape(&[3, u64s(np)]);
    let cells: Vec<u32> = (0..3)
        .flat_map(|d| model.faces.iter().map(move |f| f[d] as u32))
        .collect();
    r.create_dataset("cells")
        .with_u32_data(&cells)
        .with_shape(&[3, u64s(model.faces.len())]);
    b.add_group(r.finish());

    let mut mi = b.create_group("modelinfo");
    mi.create_dataset("build-time")
        .with_vlen_strings(&[info.build_time.as_str()])
        .with_shape(&[]);
    let scores: Vec<f64> = a.scores.iter().flatten().copied().collect();
    mi.create_dataset("scores")
        .with_f64_data(&scores)
        .with_shape(&[u64s(n_kept), u64s(model.scores.len())]);
    let mut mb = mi.create_group("modelBuilder-0");
    mb.create_dataset("buildTime")
        .with_vlen_strings(&[info.build_time.as_str()])
        .with_shape(&[]);
    mb.create_dataset("builderName")
        .with_vlen_strings(&[info.builder_name.as_str()])
        .with_shape(&[]);
    let params = mb.create_group("parameters");
    mb.add_group(params.finish());
    let data_info = mb.create_group("dataInfo");
    mb.add_group(data_info.finish());
    mi.add_group(mb.finish());
    b.add_group(mi.finish());

    let mut v = b.create_group("version");
    v.create_dataset("majorVersion")
        .with_i32_data(&[0])
        .with_shape(&[]);
    v.create_dataset("minorVersion")
        .with_i32_data(&[9])
        .with_shape(&[]);
    b.add_group(v.finish());

    b.finish()
        .map_err(|e| StatismoError::Inconsistent(format!("writing HDF5: {e}")))
}

/// Why a statismo `.h5` was not imported.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StatismoImportError {
    #[error("not an HDF5 file")]
    NotHdf5,
    #[error("the HDF5 file cannot be read: {0}")]
    Damaged(String),
    #[error("the statismo file lacks {0}")]
    Missing(&'static str),
    #[error("statismo version {0}.{1} is not supported; export the model as statismo 0.9")]
    Version(i64, i64),
    #[error("{what} has shape {shape:?}; expected {expected}")]
    Shape {
        what: &'static str,
        shape: Vec<u64>,
        expected: String,
    },
    #[error("{what} declares {elements} elements, more than the {bytes} bytes of the file hold")]
    TooLarge {
        what: &'static str,
        elements: u64,
        bytes: usize,
    },
    #[error(
        "the representer's {cells} cells over {points} points are not the triangulation of a landmark grid; only grid models (as this service exports them) can be imported"
    )]
    NotAGrid { cells: usize, points: usize },
    #[error("the arrays are not a usable model: {0}")]
    Unusable(String),
}

/// Whether `bytes` start like an HDF5 file (its signature at offset 0).
pub fn is_hdf5(bytes: &[u8]) -> bool {
    hdf5_pure::is_hdf5_bytes(bytes)
}

/// Reads a statismo 0.9 `.h5` into a model (see the module docs).
pub fn import_statismo_h5(bytes: &[u8]) -> Result<ShapeModel, StatismoImportError> {
    if !hdf5_pure::is_hdf5_bytes(bytes) {
        return Err(StatismoImportError::NotHdf5);
    }
    // A damaged file must give an error, not take the server down: the reader is third-party
    // code fed client bytes.
    std::panic::catch_unwind(|| import_inner(bytes)).unwrap_or_else(|_| {
        Err(StatismoImportError::Damaged(
            "the HDF5 reader gave up on this file".into(),
        ))
    })
}

fn import_inner(bytes: &[u8]) -> Result<ShapeModel, StatismoImportError> {
    let damaged = |e: hdf5_pure::Error| StatismoImportError::Damaged(e.to_string());
    let file = File::from_bytes(bytes.to_vec()).map_err(damaged)?;
    // A file cut short: the superblock says where it ends.
    let eof = file.superblock().eof_address;
    if eof > bytes.len() as u64 {
        return Err(StatismoImportError::Damaged(format!(
            "the file is cut short: {} bytes of the {eof} its superblock gives",
            bytes.len()
        )));
    }
    // Each dataset: its shape, checked against the bytes present (8 bytes an element at most,
    // 4 at least for the u32 cells), before anything is read.
    let shape = |path: &'static str, min_elem_bytes: u64| {
        let ds = file
            .dataset(path)
            .map_err(|_| StatismoImportError::Missing(path))?;
        let shape = ds.shape().map_err(damaged)?;
        let elements = shape
            .iter()
            .try_fold(1u64, |a, &d| a.checked_mul(d))
            .unwrap_or(u64::MAX);
        if elements.saturating_mul(min_elem_bytes) > bytes.len() as u64 {
            return Err(StatismoImportError::TooLarge {
                what: path,
                elements,
                bytes: bytes.len(),
            });
        }
        Ok((ds, shape))
    };
    let int = |path: &'static str| -> Result<i64, StatismoImportError> {
        let (ds, _) = shape(path, 1)?;
        ds.read_i64()
            .map_err(damaged)?
            .first()
            .copied()
            .ok_or(StatismoImportError::Missing(path))
    };
    let (major, minor) = (int("/version/majorVersion")?, int("/version/minorVersion")?);
    if (major, minor) != (0, 9) {
        return Err(StatismoImportError::Version(major, minor));
    }
    let (mean_ds, mean_shape) = shape("/model/mean", 8)?;
    let n3 = match mean_shape.as_slice() {
        [n] if *n > 0 && n % 3 == 0 => *n as usize,
        s => {
            return Err(StatismoImportError::Shape {
                what: "/model/mean",
                shape: s.to_vec(),
                expected: "(3 n_points,)".into(),
            });
        }
    };
    let np = n3 / 3;
    let (basis_ds, basis_shape) = shape("/model/pcaBasis", 8)?;
    let k = match basis_shape.as_slice() {
        [r, k] if *r as usize == n3 => *k as usize,
        s => {
            return Err(StatismoImportError::Shape {
                what: "/model/pcaBasis",
                shape: s.to_vec(),
                expected: format!("({n3}, n_modes)"),
            });
        }
    };
    let (var_ds, var_shape) = shape("/model/pcaVariance", 8)?;
    if var_shape.as_slice() != [k as u64] {
        return Err(StatismoImportError::Shape {
            what: "/model/pcaVariance",
            shape: var_shape,
            expected: format!("({k},)"),
        });
    }
    let (cells_ds, cells_shape) = shape("/representer/cells", 4)?;
    let nf = match cells_shape.as_slice() {
        [3, nf] => *nf as usize,
        s => {
            return Err(StatismoImportError::Shape {
                what: "/representer/cells",
                shape: s.to_vec(),
                expected: "(3, n_cells)".into(),
            });
        }
    };
    let mean = mean_ds.read_f64().map_err(damaged)?;
    let basis = basis_ds.read_f64().map_err(damaged)?;
    let var = var_ds.read_f64().map_err(damaged)?;
    let cells = cells_ds.read_u64().map_err(damaged)?;
    if mean.len() != n3 || basis.len() != n3 * k || var.len() != k || cells.len() != 3 * nf {
        return Err(StatismoImportError::Damaged(
            "a dataset holds fewer values than its shape says".into(),
        ));
    }
    if let Some(bad) = mean
        .iter()
        .chain(&basis)
        .chain(&var)
        .find(|x| !x.is_finite())
    {
        return Err(StatismoImportError::Unusable(format!(
            "a non-finite value ({bad})"
        )));
    }
    if var.iter().any(|v| *v < 0.0) {
        return Err(StatismoImportError::Unusable(
            "a negative pcaVariance".into(),
        ));
    }
    let faces: Vec<[usize; 3]> = (0..nf)
        .map(|f| [0, 1, 2].map(|d| cells[d * nf + f] as usize))
        .collect();
    let grid = find_grid(np, &faces).ok_or(StatismoImportError::NotAGrid {
        cells: nf,
        points: np,
    })?;
    let scores = match shape("/modelinfo/scores", 8) {
        Ok((ds, s)) if s.len() == 2 && s[0] as usize == k => {
            let n_shapes = s[1] as usize;
            let v = ds.read_f64().map_err(damaged)?;
            if v.len() != k * n_shapes || v.iter().any(|x| !x.is_finite()) {
                return Err(StatismoImportError::Unusable(
                    "/modelinfo/scores is damaged or not finite".into(),
                ));
            }
            (0..n_shapes)
                .map(|i| (0..k).map(|c| v[c * n_shapes + i]).collect())
                .collect()
        }
        Ok(_) | Err(StatismoImportError::Missing(_)) => Vec::new(),
        Err(e) => return Err(e),
    };
    let root = (np as f64).sqrt();
    let pt = |v: &[f64], l: usize| -> Point3 { [v[3 * l], v[3 * l + 1], v[3 * l + 2]] };
    let modes: Vec<Vec<Point3>> = (0..k)
        .map(|c| {
            (0..np)
                .map(|l| [0, 1, 2].map(|d| root * basis[(3 * l + d) * k + c]))
                .collect()
        })
        .collect();
    Ok(ShapeModel {
        grid,
        mean: (0..np).map(|l| pt(&mean, l)).collect(),
        modes,
        eigenvalues: var.iter().map(|v| v / np as f64).collect(),
        weights: vec![1.0; np],
        faces,
        scores,
    })
}

/// The `[nu, nv]` whose grid triangulation the faces are, if any.
fn find_grid(np: usize, faces: &[[usize; 3]]) -> Option<[usize; 2]> {
    (2..=np / 2)
        .filter(|nu| np % nu == 0 && np / nu >= 2)
        .map(|nu| [nu, np / nu])
        .find(|&[nu, nv]| faces.len() == 2 * (nu - 1) * (nv - 1) && grid_faces(nu, nv) == faces)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::native::tests::small_model;

    fn info() -> StatismoInfo {
        StatismoInfo {
            build_time: "2024-01-01T00:00:00Z".into(),
            builder_name: "test".into(),
        }
    }

    #[test]
    fn an_exported_file_imports_back_to_the_same_distribution() {
        let m = small_model();
        let bytes = export_statismo_h5(&m, &info()).unwrap();
        assert!(hdf5_pure::is_hdf5_bytes(&bytes));
        let back = import_statismo_h5(&bytes).unwrap();
        assert_eq!(back.grid, m.grid);
        assert_eq!(back.faces, m.faces);
        assert_eq!(back.mean, m.mean);
        assert_eq!(back.scores.len(), m.scores.len());
        // Each training shape from its statismo scores is the native model's shape.
        for (a, b) in m.scores.iter().zip(&back.scores) {
            let want = m.sample(a).unwrap();
            let got = back.sample(b).unwrap();
            for (p, q) in want.iter().zip(&got) {
                assert!(crate::mesh::vec3::dist(*p, *q) < 1e-9);
            }
        }
        // Exporting the import again gives the same arrays.
        let again = import_statismo_h5(&export_statismo_h5(&back, &info()).unwrap()).unwrap();
        assert_eq!(again.grid, back.grid);
        for (a, b) in again.eigenvalues.iter().zip(&back.eigenvalues) {
            assert!((a - b).abs() < 1e-9 * b.max(1.0));
        }
    }

    #[test]
    fn damaged_or_foreign_files_are_refused_without_a_panic() {
        let m = small_model();
        let bytes = export_statismo_h5(&m, &info()).unwrap();
        assert_eq!(
            import_statismo_h5(b"not hdf5 at all"),
            Err(StatismoImportError::NotHdf5)
        );
        // Truncations and flipped bytes anywhere: an error, never a panic or a huge allocation.
        for cut in [8, 64, 200, bytes.len() / 2, bytes.len() * 3 / 4] {
            assert!(import_statismo_h5(&bytes[..cut]).is_err(), "cut {cut}");
        }
        let mut state = 7u64;
        for _ in 0..200 {
            let mut b = bytes.clone();
            for _ in 0..4 {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                let at = (state >> 33) as usize % b.len();
                b[at] ^= (state >> 13) as u8 | 1;
            }
            let _ = import_statismo_h5(&b);
        }
        // A model whose cells are no grid is refused.
        let mut odd = m.clone();
        odd.faces.swap(0, 1);
        let bytes = export_statismo_h5(&odd, &info()).unwrap();
        assert!(matches!(
            import_statismo_h5(&bytes),
            Err(StatismoImportError::NotAGrid { .. })
        ));
    }
}
