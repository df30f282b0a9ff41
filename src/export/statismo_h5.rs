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
//! for coefficients beta = alpha, and the training scores are statismo's. Every dataset's shape
//! goes through the checked arithmetic of `mesh::io::bounds` before it is read: its element
//! count against the bytes present, and the counts it implies (points, modes, cells, shapes)
//! against the [`ModelLimits`] the native importer uses, so an array that sizes nothing in the
//! file (scores of shape `[0, 10^12]`) cannot ask for memory either.

use hdf5_pure::{AttrValue, File, FileBuilder};

use super::native::ModelLimits;
use super::statismo::{StatismoError, StatismoInfo, statismo_arrays};
use crate::mesh::Point3;
use crate::mesh::io::bounds::{self, BoundsError};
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
    /// A dataset's shape is negative-free but overflows, needs more bytes than the file has,
    /// or implies a count past the [`ModelLimits`].
    #[error("{0}")]
    Bounds(#[from] BoundsError),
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

/// Reads a statismo 0.9 `.h5` into a model (see the module docs), within the default
/// [`ModelLimits`].
pub fn import_statismo_h5(bytes: &[u8]) -> Result<ShapeModel, StatismoImportError> {
    import_statismo_h5_with(bytes, &ModelLimits::default())
}

/// As [`import_statismo_h5`], within `limits`.
pub fn import_statismo_h5_with(
    bytes: &[u8],
    limits: &ModelLimits,
) -> Result<ShapeModel, StatismoImportError> {
    if !hdf5_pure::is_hdf5_bytes(bytes) {
        return Err(StatismoImportError::NotHdf5);
    }
    // A damaged file must give an error, not take the server down: the reader is third-party
    // code fed client bytes.
    std::panic::catch_unwind(|| import_inner(bytes, limits)).unwrap_or_else(|_| {
        Err(StatismoImportError::Damaged(
            "the HDF5 reader gave up on this file".into(),
        ))
    })
}

fn import_inner(bytes: &[u8], limits: &ModelLimits) -> Result<ShapeModel, StatismoImportError> {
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
    // Each dataset: its shape as addressable counts, and its element count backed by the bytes
    // present (8 bytes an element at most, 4 at least for the u32 cells, 1 for an integer of
    // unknown width), before anything is read.
    let shape = |path: &'static str, min_elem_bytes: usize| {
        let ds = file
            .dataset(path)
            .map_err(|_| StatismoImportError::Missing(path))?;
        let raw = ds.shape().map_err(damaged)?;
        let dims = raw
            .iter()
            .map(|&d| bounds::count_u64(path, d))
            .collect::<Result<Vec<usize>, _>>()?;
        let elements = bounds::product(path, &dims)?;
        bounds::backed(path, elements, min_elem_bytes, bytes.len())?;
        Ok::<_, StatismoImportError>((ds, dims))
    };
    let as_u64 = |dims: &[usize]| dims.iter().map(|&d| d as u64).collect::<Vec<u64>>();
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
        [n] if *n > 0 && n % 3 == 0 => *n,
        s => {
            return Err(StatismoImportError::Shape {
                what: "/model/mean",
                shape: as_u64(s),
                expected: "(3 n_points,)".into(),
            });
        }
    };
    let np = bounds::limit("the points of /model/mean", n3 / 3, limits.max_landmarks)?;
    let (basis_ds, basis_shape) = shape("/model/pcaBasis", 8)?;
    let k = match basis_shape.as_slice() {
        [r, k] if *r == n3 => bounds::limit("the modes of /model/pcaBasis", *k, limits.max_modes)?,
        s => {
            return Err(StatismoImportError::Shape {
                what: "/model/pcaBasis",
                shape: as_u64(s),
                expected: format!("({n3}, n_modes)"),
            });
        }
    };
    let (var_ds, var_shape) = shape("/model/pcaVariance", 8)?;
    if var_shape.as_slice() != [k] {
        return Err(StatismoImportError::Shape {
            what: "/model/pcaVariance",
            shape: as_u64(&var_shape),
            expected: format!("({k},)"),
        });
    }
    let (cells_ds, cells_shape) = shape("/representer/cells", 4)?;
    let nf = match cells_shape.as_slice() {
        [3, nf] => bounds::limit("the cells of /representer/cells", *nf, limits.max_faces)?,
        s => {
            return Err(StatismoImportError::Shape {
                what: "/representer/cells",
                shape: as_u64(s),
                expected: "(3, n_cells)".into(),
            });
        }
    };
    // The scores' shape is checked before any other array is read: `[k, n_shapes]` with k = 0
    // holds no bytes, so only the limit bounds its rows.
    let scores_ds = match shape("/modelinfo/scores", 8) {
        Ok((ds, s)) if s.len() == 2 && s[0] == k => {
            let n_shapes =
                bounds::limit("the shapes of /modelinfo/scores", s[1], limits.max_shapes)?;
            Some((ds, n_shapes))
        }
        Ok(_) | Err(StatismoImportError::Missing(_)) => None,
        Err(e) => return Err(e),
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
    let scores = match scores_ds {
        Some((ds, n_shapes)) => {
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
        None => Vec::new(),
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

    /// A statismo 0.9 layout with the given arrays and shapes (data and shape need not agree
    /// with a model, only with each other).
    struct Layout {
        mean: (Vec<f64>, Vec<u64>),
        basis: (Vec<f64>, Vec<u64>),
        var: (Vec<f64>, Vec<u64>),
        cells: (Vec<u32>, Vec<u64>),
        scores: (Vec<f64>, Vec<u64>),
    }

    impl Layout {
        fn of(m: &ShapeModel) -> Layout {
            let a = statismo_arrays(m).unwrap();
            let (np, k, nf) = (
                m.n_landmarks() as u64,
                a.pca_variance.len() as u64,
                m.faces.len(),
            );
            let cells = (0..3)
                .flat_map(|d| m.faces.iter().map(move |f| f[d] as u32))
                .collect();
            Layout {
                mean: (a.mean.clone(), vec![3 * np]),
                basis: (a.pca_basis.concat(), vec![3 * np, k]),
                var: (a.pca_variance.clone(), vec![k]),
                cells: (cells, vec![3, nf as u64]),
                scores: (a.scores.concat(), vec![k, m.scores.len() as u64]),
            }
        }

        fn bytes(&self) -> Vec<u8> {
            let mut b = FileBuilder::new();
            let mut g = b.create_group("model");
            for (name, (data, shape)) in [
                ("mean", &self.mean),
                ("pcaBasis", &self.basis),
                ("pcaVariance", &self.var),
            ] {
                g.create_dataset(name).with_f64_data(data).with_shape(shape);
            }
            b.add_group(g.finish());
            let mut r = b.create_group("representer");
            r.create_dataset("cells")
                .with_u32_data(&self.cells.0)
                .with_shape(&self.cells.1);
            b.add_group(r.finish());
            let mut mi = b.create_group("modelinfo");
            mi.create_dataset("scores")
                .with_f64_data(&self.scores.0)
                .with_shape(&self.scores.1);
            b.add_group(mi.finish());
            let mut v = b.create_group("version");
            v.create_dataset("majorVersion")
                .with_i32_data(&[0])
                .with_shape(&[]);
            v.create_dataset("minorVersion")
                .with_i32_data(&[9])
                .with_shape(&[]);
            b.add_group(v.finish());
            b.finish().unwrap()
        }
    }

    fn refused_by_bounds(bytes: &[u8], limits: &ModelLimits) -> BoundsError {
        match import_statismo_h5_with(bytes, limits) {
            Err(StatismoImportError::Bounds(e)) => e,
            other => panic!("expected a bounds error, got {other:?}"),
        }
    }

    #[test]
    fn every_shape_is_bounded_by_the_bytes_present_and_the_limits() {
        let m = small_model();
        let base = Layout::of(&m);
        assert!(import_statismo_h5(&base.bytes()).is_ok());

        // Scores of shape [0, 10^12] hold no bytes: a model with no modes and a trillion
        // shapes. Only the shape limit stands between it and 10^12 empty rows (24 TB).
        let mut none = Layout::of(&m);
        let n3 = 3 * m.n_landmarks() as u64;
        none.basis = (Vec::new(), vec![n3, 0]);
        none.var = (Vec::new(), vec![0]);
        none.scores = (Vec::new(), vec![0, 1_000_000_000_000]);
        let e = refused_by_bounds(&none.bytes(), &ModelLimits::default());
        assert_eq!(e.code(), "over_limit", "{e}");
        assert!(e.to_string().contains("/modelinfo/scores"), "{e}");
        // Every stored dimension (wherever its value appears as a little-endian u64: the
        // dataspace messages, and whatever else happens to hold it) set to 0, 1, huge and
        // u64::MAX: an error or a model, never a panic or an allocation the bytes do not back.
        let bytes = base.bytes();
        let mut mutated = 0;
        for dim in [n3, m.faces.len() as u64, m.scores.len() as u64] {
            let needle = dim.to_le_bytes();
            for at in (0..bytes.len() - 8).filter(|&i| bytes[i..i + 8] == needle) {
                for v in [0u64, 1, 1 << 40, u64::MAX] {
                    let mut b = bytes.clone();
                    b[at..at + 8].copy_from_slice(&v.to_le_bytes());
                    if let Ok(back) = import_statismo_h5(&b) {
                        assert_eq!(back.mean.len(), back.weights.len());
                    }
                    mutated += 1;
                }
            }
        }
        assert!(
            mutated >= 12,
            "the dimensions were found in the file ({mutated})"
        );

        // Each configured limit, one below what the file holds, refuses it.
        let bytes = base.bytes();
        let d = ModelLimits::default();
        // The modes the file holds: statismo keeps those of non-zero variance.
        let k = statismo_arrays(&m).unwrap().pca_variance.len();
        for (limits, field) in [
            (
                ModelLimits {
                    max_landmarks: m.n_landmarks() - 1,
                    ..d
                },
                "/model/mean",
            ),
            (
                ModelLimits {
                    max_modes: k - 1,
                    ..d
                },
                "/model/pcaBasis",
            ),
            (
                ModelLimits {
                    max_faces: m.faces.len() - 1,
                    ..d
                },
                "/representer/cells",
            ),
            (
                ModelLimits {
                    max_shapes: m.scores.len() - 1,
                    ..d
                },
                "/modelinfo/scores",
            ),
        ] {
            let e = refused_by_bounds(&bytes, &limits);
            assert_eq!(e.code(), "over_limit", "{field}: {e}");
            assert!(e.to_string().contains(field), "{field}: {e}");
        }
        // At exactly the file's counts it imports.
        let exact = ModelLimits {
            max_landmarks: m.n_landmarks(),
            max_modes: k,
            max_faces: m.faces.len(),
            max_shapes: m.scores.len(),
        };
        assert!(import_statismo_h5_with(&bytes, &exact).is_ok());
    }
}
