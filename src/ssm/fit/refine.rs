//! The optional non-rigid refinement after the model fit: a smooth displacement of the landmarks
//! that follows the scan where it has data and stays with the model where it has none.

use rayon::prelude::*;

use super::pairs::{Scan, vertex_normals};
use super::{FitError, FitOptions, RefineOptions};
use crate::linalg::sparse::Triplets;
use crate::mesh::Point3;
use crate::mesh::align::Similarity;
use crate::mesh::vec3::{add, dist, dot, normalize, sub};
use crate::ssm::model::ShapeModel;

/// Displacements d_k of the landmarks (model frame, mm) minimizing
/// sum_pairs |x_k + d_k - c_k|^2 + smoothness sum_edges |d_k - d_l|^2 + stay sum |d_k|^2,
/// one sparse SPD solve (three right-hand sides) per round, re-pairing in between. Pairs on a
/// scan boundary, with disagreeing normals or far (the fit's outlier rule) are left out, so the
/// model alone decides there.
pub(super) fn refine(
    scan: &Scan,
    t: &Similarity,
    model: &ShapeModel,
    model_pts: &[Point3],
    sign: f64,
    opts: &FitOptions,
    r: &RefineOptions,
) -> Result<Vec<Point3>, FitError> {
    let [nu, nv] = model.grid;
    let faces = &model.faces;
    let n = model_pts.len();
    let inv = t.inverse();
    let origin = t.apply([0.0; 3]);
    let rot = |v: Point3| normalize(sub(t.apply(v), origin));
    let cos_max = opts.max_normal_angle_deg.to_radians().cos();
    // On a closed tube the seam columns u = 0 and u = 1 are one column of unknowns, so the
    // refined surface closes as the model fit did (its meshes weld the seam in any case).
    let closed = model.is_closed_tube();
    let var = |k: usize| {
        if closed && k >= (nu - 1) * nv {
            k - (nu - 1) * nv
        } else {
            k
        }
    };
    let nvar = if closed { (nu - 1) * nv } else { n };
    let mut edges = Vec::with_capacity(2 * n);
    for i in 0..nu {
        for j in 0..nv {
            let k = i * nv + j;
            if i + 1 < nu {
                edges.push((var(k), var(k + nv)));
            }
            if j + 1 < nv && !(closed && i == nu - 1) {
                edges.push((k, k + 1));
            }
        }
    }
    let mut pts = model_pts.to_vec();
    for _ in 0..r.rounds {
        let normals = vertex_normals(&pts, faces);
        let targets: Vec<Option<(Point3, f64)>> = (0..n)
            .into_par_iter()
            .map(|k| {
                let cp = scan.loc.closest(inv.apply(pts[k]));
                let ok = !scan.on_boundary(&cp)
                    && sign * dot(normals[k], rot(scan.face_normals[cp.face])) >= cos_max;
                ok.then(|| (t.apply(cp.point), cp.distance * t.scale))
            })
            .collect();
        let mut d: Vec<f64> = targets.iter().flatten().map(|x| x.1).collect();
        if d.is_empty() {
            break;
        }
        let mid = d.len() / 2;
        let median = *d.select_nth_unstable_by(mid, f64::total_cmp).1;
        let limit = (opts.outlier_factor * median).max(opts.min_outlier_mm);
        let mut tri = Triplets::with_capacity(nvar, nvar + 4 * edges.len());
        let mut rhs = vec![vec![0.0; nvar]; 3];
        for k in 0..n {
            // The second copy of a closed seam column is the first one's point.
            if var(k) != k {
                continue;
            }
            let mut diag = r.stay;
            if let Some((c, _)) = targets[k].filter(|(c, _)| dist(*c, pts[k]) <= limit) {
                diag += 1.0;
                for a in 0..3 {
                    rhs[a][k] = c[a] - model_pts[k][a];
                }
            }
            tri.add(k, k, diag);
        }
        for &(a, b) in &edges {
            tri.add(a, a, r.smoothness);
            tri.add(b, b, r.smoothness);
            tri.add(a, b, -r.smoothness);
            tri.add(b, a, -r.smoothness);
        }
        let sol = tri
            .factor_spd()
            .and_then(|f| f.solve(&rhs))
            .map_err(|e| FitError::Refine(format!("{e:?}")))?;
        for (k, p) in pts.iter_mut().enumerate() {
            let kv = var(k);
            *p = add(model_pts[kv], [sol[0][kv], sol[1][kv], sol[2][kv]]);
        }
    }
    Ok(pts)
}
