//! The model in the statismo file layout (version 0.9), written as hdf5-json (the HDF Group's
//! JSON mapping of HDF5), which Scalismo reads and `h5json`'s `jsontoh5` turns into an `.h5`.
//!
//! Layout, as Statismo's `StatisticalModel::Save` and Scalismo's `StatismoIO` write and read it
//! (checked against scalismo `io/statisticalmodel/StatismoIO.scala`, `StatismoDomainIO.scala`,
//! the `scalismo-hdf5-json` reader, and the HDF Group hdf5-json schema):
//! - `/model/mean`: float (3 n_P,), the mean shape, point after point (x0 y0 z0 x1 ...), mm.
//! - `/model/pcaBasis`: float (3 n_P, n_modes), row-major, *orthonormal* columns U (0.9 stores
//!   U; 0.8 stored U sqrt(lambda)).
//! - `/model/pcaVariance`: float (n_modes,), the variance of the shape vector along each column
//!   (mm^2), descending. A statismo sample is `mean + U diag(sqrt(pcaVariance)) alpha`.
//! - `/model/noiseVariance`: float scalar, 0 (a plain PCA model).
//! - `/representer`: group with string attributes `name` (`itkStandardMeshRepresenter`) and
//!   `datasetType` (`POLYGON_MESH`); `points` float (3, n_P) (row 0 all x, ...), the mean shape;
//!   `cells` uint32 (3, n_F) (row 0 every triangle's first vertex, ...).
//! - `/modelinfo`: `build-time` string, `scores` float (n_modes, n_shapes) (column i: the
//!   statismo coefficients alpha of training shape i), `modelBuilder-0/{buildTime, builderName,
//!   parameters, dataInfo}`.
//! - `/version/majorVersion` = 0, `/version/minorVersion` = 9: int32 scalars.
//!
//! Our modes phi_k are orthonormal in the landmark-weighted metric of the PCA (eq. 4), not in
//! the Euclidean one statismo assumes. The export keeps the *distribution* exact: with
//! B = [sqrt(lambda_k) phi_k] (3 n_P x n_modes) and B^T B = V diag(s^2) V^T, the file holds
//! U = B V diag(1/s) and pcaVariance = s^2, so U diag(s^2) U^T = B B^T and our coefficients beta
//! map to statismo's alpha = V^T beta (for uniform weights V is the identity and
//! pcaVariance_k = n_P lambda_k). Modes of zero variance are left out.

use nalgebra::{DMatrix, SymmetricEigen};
use serde_json::{Value, json};

use crate::ssm::model::ShapeModel;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StatismoError {
    #[error("the model has no landmarks or no faces; train or import a complete model")]
    EmptyModel,
    #[error("the model's arrays disagree: {0}")]
    Inconsistent(String),
}

/// Free-text fields of `/modelinfo` (statismo keeps them as strings).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StatismoInfo {
    /// When the model was built (any readable date-time; RFC 3339 by convention).
    pub build_time: String,
    /// Who built it, e.g. `aorta-ssm 0.1.0 (mdl)`.
    pub builder_name: String,
}

/// The statismo arrays of a model (see the module docs), before they are written out.
#[derive(Debug, Clone, PartialEq)]
pub struct StatismoArrays {
    /// 3 n_P, point after point (mm).
    pub mean: Vec<f64>,
    /// 3 n_P rows of n_kept columns, orthonormal columns.
    pub pca_basis: Vec<Vec<f64>>,
    /// n_kept variances (mm^2), descending.
    pub pca_variance: Vec<f64>,
    /// n_modes x n_kept: row m is how our coefficient beta_m contributes to alpha (alpha = V^T beta).
    pub coefficient_map: Vec<Vec<f64>>,
    /// n_kept x n_shapes statismo coefficients of the training shapes.
    pub scores: Vec<Vec<f64>>,
}

/// Computes the statismo basis of `model`: an orthonormal U and its variances reproducing the
/// model's covariance B B^T exactly (see the module docs).
pub fn statismo_arrays(model: &ShapeModel) -> Result<StatismoArrays, StatismoError> {
    let np = model.n_landmarks();
    if np == 0 || model.faces.is_empty() {
        return Err(StatismoError::EmptyModel);
    }
    let nm = model.n_modes();
    if model.eigenvalues.len() != nm || model.modes.iter().any(|m| m.len() != np) {
        return Err(StatismoError::Inconsistent(format!(
            "{nm} modes, {} eigenvalues, {np} landmarks",
            model.eigenvalues.len()
        )));
    }
    let mean: Vec<f64> = model.mean.iter().flat_map(|p| p.iter().copied()).collect();
    // B: 3 n_P x n_modes, column k = sqrt(lambda_k) phi_k.
    let b = DMatrix::from_fn(3 * np, nm, |r, k| {
        model.eigenvalues[k].max(0.0).sqrt() * model.modes[k][r / 3][r % 3]
    });
    let gram = b.transpose() * &b;
    let eig = SymmetricEigen::new(gram);
    let mut order: Vec<usize> = (0..nm).collect();
    order.sort_by(|&i, &j| eig.eigenvalues[j].total_cmp(&eig.eigenvalues[i]));
    let top = order
        .first()
        .map(|&i| eig.eigenvalues[i].max(0.0))
        .unwrap_or(0.0);
    let kept: Vec<usize> = order
        .into_iter()
        .filter(|&i| eig.eigenvalues[i] > 1e-12 * top && eig.eigenvalues[i] > 0.0)
        .collect();
    let mut v_cols: Vec<Vec<f64>> = kept
        .iter()
        .map(|&i| eig.eigenvectors.column(i).iter().copied().collect())
        .collect();
    // A fixed sign (largest component positive) makes the export deterministic and, for a
    // Euclidean-orthogonal model, maps each beta_k to alpha_k unchanged.
    for v in &mut v_cols {
        let big = v
            .iter()
            .copied()
            .fold(0.0f64, |a, x| if x.abs() > a.abs() { x } else { a });
        if big < 0.0 {
            v.iter_mut().for_each(|x| *x = -*x);
        }
    }
    let pca_variance: Vec<f64> = kept.iter().map(|&i| eig.eigenvalues[i]).collect();
    let mut pca_basis = vec![vec![0.0; kept.len()]; 3 * np];
    for (c, v) in v_cols.iter().enumerate() {
        let inv_s = 1.0 / pca_variance[c].sqrt();
        for (r, row) in pca_basis.iter_mut().enumerate() {
            let bv: f64 = (0..nm).map(|k| b[(r, k)] * v[k]).sum();
            row[c] = bv * inv_s;
        }
    }
    let coefficient_map: Vec<Vec<f64>> = (0..nm)
        .map(|m| v_cols.iter().map(|v| v[m]).collect())
        .collect();
    let scores: Vec<Vec<f64>> = v_cols
        .iter()
        .map(|v| {
            model
                .scores
                .iter()
                .map(|beta| beta.iter().zip(v).map(|(b, x)| b * x).sum())
                .collect()
        })
        .collect();
    Ok(StatismoArrays {
        mean,
        pca_basis,
        pca_variance,
        coefficient_map,
        scores,
    })
}

/// The model as a statismo 0.9 file in hdf5-json (see the module docs). Deterministic: object
/// ids are numbered, not random, so the same model and info give the same document.
pub fn export_statismo_json(
    model: &ShapeModel,
    info: &StatismoInfo,
) -> Result<Value, StatismoError> {
    let a = statismo_arrays(model)?;
    let np = model.n_landmarks();
    if let Some(f) = model.faces.iter().find(|f| f.iter().any(|&v| v >= np)) {
        return Err(StatismoError::Inconsistent(format!(
            "face {f:?} refers past the {np} landmarks"
        )));
    }
    let points: Vec<Vec<f64>> = (0..3)
        .map(|d| model.mean.iter().map(|p| p[d]).collect())
        .collect();
    let cells: Vec<Vec<usize>> = (0..3)
        .map(|d| model.faces.iter().map(|f| f[d]).collect())
        .collect();
    let n_kept = a.pca_variance.len();
    let mut doc = H5Json::default();
    doc.dataset("/model/mean", f64_type(), simple(&[3 * np]), json!(a.mean));
    doc.dataset(
        "/model/pcaBasis",
        f64_type(),
        simple(&[3 * np, n_kept]),
        json!(a.pca_basis),
    );
    doc.dataset(
        "/model/pcaVariance",
        f64_type(),
        simple(&[n_kept]),
        json!(a.pca_variance),
    );
    doc.dataset("/model/noiseVariance", f64_type(), scalar(), json!(0.0));
    doc.attribute("/representer", "name", "itkStandardMeshRepresenter");
    doc.attribute("/representer", "datasetType", "POLYGON_MESH");
    doc.dataset(
        "/representer/points",
        f64_type(),
        simple(&[3, np]),
        json!(points),
    );
    doc.dataset(
        "/representer/cells",
        json!({"class": "H5T_INTEGER", "base": "H5T_STD_U32LE"}),
        simple(&[3, model.faces.len()]),
        json!(cells),
    );
    doc.dataset(
        "/modelinfo/build-time",
        string_type(),
        scalar(),
        json!(info.build_time),
    );
    doc.dataset(
        "/modelinfo/scores",
        f64_type(),
        simple(&[n_kept, model.scores.len()]),
        json!(a.scores),
    );
    doc.dataset(
        "/modelinfo/modelBuilder-0/buildTime",
        string_type(),
        scalar(),
        json!(info.build_time),
    );
    doc.dataset(
        "/modelinfo/modelBuilder-0/builderName",
        string_type(),
        scalar(),
        json!(info.builder_name),
    );
    doc.group("/modelinfo/modelBuilder-0/parameters");
    doc.group("/modelinfo/modelBuilder-0/dataInfo");
    let int32 = json!({"class": "H5T_INTEGER", "base": "H5T_STD_I32LE"});
    doc.dataset("/version/majorVersion", int32.clone(), scalar(), json!(0));
    doc.dataset("/version/minorVersion", int32, scalar(), json!(9));
    Ok(doc.render())
}

fn f64_type() -> Value {
    json!({"class": "H5T_FLOAT", "base": "H5T_IEEE_F64LE"})
}

fn string_type() -> Value {
    json!({"class": "H5T_STRING", "charSet": "H5T_CSET_ASCII", "strPad": "H5T_STR_NULLTERM",
           "length": "H5T_VARIABLE"})
}

fn simple(dims: &[usize]) -> Value {
    json!({"class": "H5S_SIMPLE", "dims": dims})
}

fn scalar() -> Value {
    json!({"class": "H5S_SCALAR"})
}

/// A tiny hdf5-json writer: groups by path (parents created on demand), datasets, string
/// attributes on groups.
#[derive(Default)]
struct H5Json {
    /// Group paths in creation order, "/" first.
    groups: Vec<(String, Vec<Value>)>,
    /// (path, type, shape, value).
    datasets: Vec<(String, Value, Value, Value)>,
}

impl H5Json {
    fn group(&mut self, path: &str) -> usize {
        if self.groups.is_empty() {
            self.groups.push(("/".to_string(), Vec::new()));
        }
        if let Some(i) = self.groups.iter().position(|(p, _)| p == path) {
            return i;
        }
        let (parent, _) = split(path);
        self.group(&parent);
        self.groups.push((path.to_string(), Vec::new()));
        self.groups.len() - 1
    }

    fn attribute(&mut self, path: &str, name: &str, value: &str) {
        let g = self.group(path);
        self.groups[g].1.push(json!({
            "name": name, "type": string_type(), "shape": scalar(), "value": value
        }));
    }

    fn dataset(&mut self, path: &str, dtype: Value, shape: Value, value: Value) {
        let (parent, _) = split(path);
        self.group(&parent);
        self.datasets.push((path.to_string(), dtype, shape, value));
    }

    fn render(self) -> Value {
        // Ids must look like UUIDs (the schema's pattern); numbered ones keep output stable.
        let gid = |i: usize| format!("00000000-0000-4000-8000-{:012x}", i);
        let did = |i: usize| format!("00000001-0000-4000-8000-{:012x}", i);
        let mut groups = serde_json::Map::new();
        for (gi, (path, attrs)) in self.groups.iter().enumerate() {
            let mut links = Vec::new();
            for (ci, (child, _)) in self.groups.iter().enumerate() {
                if ci != gi && child != "/" && split(child).0 == *path {
                    links.push(json!({"class": "H5L_TYPE_HARD", "title": split(child).1,
                                      "collection": "groups", "id": gid(ci)}));
                }
            }
            for (di, (dpath, ..)) in self.datasets.iter().enumerate() {
                if split(dpath).0 == *path {
                    links.push(json!({"class": "H5L_TYPE_HARD", "title": split(dpath).1,
                                      "collection": "datasets", "id": did(di)}));
                }
            }
            groups.insert(
                gid(gi),
                json!({"alias": [path], "attributes": attrs, "links": links}),
            );
        }
        let mut datasets = serde_json::Map::new();
        for (di, (path, dtype, shape, value)) in self.datasets.into_iter().enumerate() {
            datasets.insert(
                did(di),
                json!({"alias": [path], "type": dtype, "shape": shape, "value": value}),
            );
        }
        json!({
            "apiVersion": "1.0.0",
            "root": gid(0),
            "groups": groups,
            "datasets": datasets,
        })
    }
}

/// ("/a/b", "c") for "/a/b/c"; ("/", "a") for "/a".
fn split(path: &str) -> (String, String) {
    match path.rfind('/') {
        Some(0) => ("/".to_string(), path[1..].to_string()),
        Some(i) => (path[..i].to_string(), path[i + 1..].to_string()),
        None => ("/".to_string(), path.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::native::tests::small_model;
    use crate::ssm::pca::pca;

    /// Resolves an HDF5 path in an hdf5-json document by following the links from the root;
    /// returns the dataset or group object.
    fn resolve<'a>(doc: &'a Value, path: &str) -> &'a Value {
        let mut id = doc["root"].as_str().unwrap().to_string();
        let mut node = &doc["groups"][&id];
        for part in path.split('/').filter(|p| !p.is_empty()) {
            let link = node["links"]
                .as_array()
                .unwrap()
                .iter()
                .find(|l| l["title"] == part)
                .unwrap_or_else(|| panic!("no link {part} in {path}"));
            id = link["id"].as_str().unwrap().to_string();
            node = &doc[link["collection"].as_str().unwrap()][&id];
            assert!(node.is_object(), "dangling link {part}");
        }
        node
    }

    fn dims(d: &Value) -> Vec<usize> {
        d["shape"]["dims"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_u64().unwrap() as usize)
            .collect()
    }

    fn floats(v: &Value) -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    }

    fn matrix(v: &Value) -> Vec<Vec<f64>> {
        v.as_array().unwrap().iter().map(floats).collect()
    }

    fn info() -> StatismoInfo {
        StatismoInfo {
            build_time: "2024-01-01T00:00:00Z".into(),
            builder_name: "test".into(),
        }
    }

    /// Parses the document back, checks shapes and orthonormality, and that the mean plus the
    /// basis reproduces every training shape from its stored scores.
    fn check(model: &ShapeModel) {
        let doc: Value =
            serde_json::from_str(&export_statismo_json(model, &info()).unwrap().to_string())
                .unwrap();
        let np = model.n_landmarks();
        let mean = resolve(&doc, "/model/mean");
        assert_eq!(dims(mean), vec![3 * np]);
        let mean = floats(&mean["value"]);
        let basis_ds = resolve(&doc, "/model/pcaBasis");
        let k = dims(basis_ds)[1];
        assert_eq!(dims(basis_ds), vec![3 * np, k]);
        assert!(k >= 1 && k <= model.n_modes());
        let basis = matrix(&basis_ds["value"]);
        assert_eq!(basis.len(), 3 * np);
        let var = floats(&resolve(&doc, "/model/pcaVariance")["value"]);
        assert_eq!(var.len(), k);
        assert!(var.windows(2).all(|w| w[0] >= w[1]) && var[k - 1] > 0.0);
        for a in 0..k {
            for b in 0..k {
                let dot: f64 = basis.iter().map(|r| r[a] * r[b]).sum();
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((dot - want).abs() < 1e-9, "U^T U [{a},{b}] = {dot}");
            }
        }
        for (p, m) in model.mean.iter().zip(mean.chunks(3)) {
            // serde_json's default float parser may differ from the written value by one ulp.
            assert!(
                p.iter()
                    .zip(m)
                    .all(|(a, b)| (a - b).abs() <= 1e-12 * a.abs().max(1.0))
            );
        }
        let scores = matrix(&resolve(&doc, "/modelinfo/scores")["value"]);
        assert_eq!(scores.len(), k);
        for (i, beta) in model.scores.iter().enumerate() {
            let want = model.sample(beta).unwrap();
            for (l, p) in want.iter().enumerate() {
                for (d, want_d) in p.iter().enumerate() {
                    let r = 3 * l + d;
                    let got = mean[r]
                        + (0..k)
                            .map(|c| basis[r][c] * var[c].sqrt() * scores[c][i])
                            .sum::<f64>();
                    assert!((got - want_d).abs() < 1e-9, "shape {i} landmark {l}");
                }
            }
        }
        // Total variance is kept: trace(U diag(var) U^T) = sum_k lambda_k |phi_k|^2.
        let total: f64 = (0..model.n_modes())
            .map(|m| {
                model.eigenvalues[m]
                    * model.modes[m]
                        .iter()
                        .map(|p| p.iter().map(|x| x * x).sum::<f64>())
                        .sum::<f64>()
            })
            .sum();
        assert!((var.iter().sum::<f64>() - total).abs() < 1e-9 * total.max(1.0));
        let points = resolve(&doc, "/representer/points");
        assert_eq!(dims(points), vec![3, np]);
        let cells = resolve(&doc, "/representer/cells");
        assert_eq!(dims(cells), vec![3, model.faces.len()]);
        assert_eq!(
            cells["value"][1][0].as_u64().unwrap() as usize,
            model.faces[0][1]
        );
        let rep = resolve(&doc, "/representer");
        let attr = |name: &str| {
            rep["attributes"]
                .as_array()
                .unwrap()
                .iter()
                .find(|a| a["name"] == name)
                .unwrap()["value"]
                .clone()
        };
        assert_eq!(attr("datasetType"), "POLYGON_MESH");
        assert_eq!(attr("name"), "itkStandardMeshRepresenter");
        assert_eq!(resolve(&doc, "/version/majorVersion")["value"], 0);
        assert_eq!(resolve(&doc, "/version/minorVersion")["value"], 9);
        assert_eq!(
            resolve(&doc, "/modelinfo/build-time")["value"],
            "2024-01-01T00:00:00Z"
        );
    }

    #[test]
    fn the_file_parses_back_with_an_orthonormal_basis_that_reproduces_the_model() {
        let m = small_model();
        check(&m);
        // Deterministic: the same model gives the same document.
        assert_eq!(
            export_statismo_json(&m, &info()).unwrap(),
            export_statismo_json(&m, &info()).unwrap()
        );
    }

    #[test]
    fn an_area_weighted_model_keeps_its_distribution() {
        let base = small_model();
        let shapes: Vec<Vec<crate::mesh::Point3>> = base
            .scores
            .iter()
            .map(|b| base.sample(b).unwrap())
            .collect();
        let weights: Vec<f64> = (0..base.n_landmarks())
            .map(|l| 0.5 + (l % 4) as f64 * 0.4)
            .collect();
        let weighted =
            ShapeModel::from_pca(&pca(&shapes, Some(&weights)).unwrap(), base.grid).unwrap();
        check(&weighted);
    }

    #[test]
    fn a_uniform_model_maps_each_mode_to_itself() {
        let m = small_model();
        let a = statismo_arrays(&m).unwrap();
        let np = m.n_landmarks() as f64;
        for (k, v) in a.pca_variance.iter().enumerate() {
            assert!((v - np * m.eigenvalues[k]).abs() < 1e-9 * v.max(1.0));
            assert!((a.coefficient_map[k][k] - 1.0).abs() < 1e-9);
        }
        let empty = ShapeModel {
            faces: Vec::new(),
            ..m
        };
        assert_eq!(statismo_arrays(&empty), Err(StatismoError::EmptyModel));
    }
}
