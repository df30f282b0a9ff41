//! The optional non-rigid refinement after the model fit: a smooth displacement of the landmarks
//! that follows the scan where it has data and stays with the model where it has none.

use rayon::prelude::*;

use super::pairs::{Scan, Surface};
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
    let mut edges = Vec::with_capacity(2 * n + nv);
    for i in 0..nu {
        for j in 0..nv {
            let k = i * nv + j;
            if i + 1 < nu {
                edges.push((k, k + nv));
            }
            if j + 1 < nv {
                edges.push((k, k + 1));
            }
        }
    }
    // The seam columns u = 0 and u = 1 carry the same points: tie them like neighbours.
    for j in 0..nv {
        edges.push((j, (nu - 1) * nv + j));
    }
    let mut pts = model_pts.to_vec();
    for _ in 0..r.rounds {
        let surface = Surface::new(pts.clone(), faces, nv, sign);
        let targets: Vec<Option<(Point3, f64)>> = (0..n)
            .into_par_iter()
            .map(|k| {
                let cp = scan.loc.closest(inv.apply(pts[k]));
                let ok = !scan.on_boundary(&cp)
                    && dot(surface.vertex_normals[k], rot(scan.face_normals[cp.face])) >= cos_max;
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
        let mut tri = Triplets::with_capacity(n, n + 4 * edges.len());
        let mut rhs = vec![vec![0.0; n]; 3];
        for k in 0..n {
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
            *p = add(model_pts[k], [sol[0][k], sol[1][k], sol[2][k]]);
        }
    }
    Ok(pts)
}
