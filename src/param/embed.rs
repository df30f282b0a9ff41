//! Convex-combination embedding of a disk with a pinned border: each interior vertex is a convex
//! combination of its neighbours (mean-value or uniform weights), solved by sparse LU (eqs. 15-18).

use crate::linalg::sparse::{Pattern, SolveError};
use crate::mesh::{Mesh, Topology, vec3};

/// Which convex-combination weights (paper 3.2.3, "Parameterization distortion minimization").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WeightKind {
    /// Floater's mean-value coordinates: positive for any triangle shapes, shape-aware.
    #[default]
    MeanValue,
    /// Tutte's uniform weights 1 / valence: ignores the geometry.
    Uniform,
}

/// Why an embedding could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EmbedError {
    #[error(
        "vertex {vertex} has a zero-length edge or zero angle, so its mean-value weights are \
         undefined; merge duplicate vertices and drop degenerate faces (repair)"
    )]
    DegenerateAt { vertex: usize },
    #[error("interior vertex {vertex} has no neighbours; drop isolated vertices")]
    Isolated { vertex: usize },
    #[error("boundary_uv has {got} entries, the mesh has {expected} vertices")]
    Length { got: usize, expected: usize },
    #[error("the embedding system could not be solved: {0}")]
    Solve(#[from] SolveError),
}

/// Per-vertex rows of convex-combination weights `w_jk` (eq. 15), normalized so each row sums
/// to 1. Stored compressed: row `j` is `nbr[start[j]..start[j + 1]]` with weights `w[..]`.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightRows {
    start: Vec<usize>,
    nbr: Vec<usize>,
    w: Vec<f64>,
}

impl WeightRows {
    /// Weights of `kind` for every vertex of `mesh` over its one-ring.
    pub fn build(mesh: &Mesh, topo: &Topology, kind: WeightKind) -> Result<Self, EmbedError> {
        let n = mesh.n_vertices();
        let p = mesh.vertices();
        let mut start = Vec::with_capacity(n + 1);
        let mut nbr = Vec::new();
        let mut w = Vec::new();
        start.push(0);
        for j in 0..n {
            let row0 = nbr.len();
            nbr.extend(topo.neighbors(j));
            w.resize(nbr.len(), 0.0);
            match kind {
                WeightKind::Uniform => w[row0..].fill(1.0),
                WeightKind::MeanValue => {
                    // Each face corner at j with angle theta adds tan(theta / 2) / |p_j - p_k|
                    // to both edges j-k of that corner (Floater 2003).
                    for &f in topo.vertex_faces(j) {
                        let face = mesh.faces()[f];
                        let c = face.iter().position(|&x| x == j).unwrap();
                        let (a, b) = (face[(c + 1) % 3], face[(c + 2) % 3]);
                        let (ea, eb) = (vec3::sub(p[a], p[j]), vec3::sub(p[b], p[j]));
                        let (la, lb) = (vec3::norm(ea), vec3::norm(eb));
                        // tan(theta / 2) = sin / (1 + cos) = |ea x eb| / (|ea||eb| + ea . eb)
                        let denom = la * lb + vec3::dot(ea, eb);
                        let t = vec3::norm(vec3::cross(ea, eb)) / denom;
                        if !(la > 0.0 && lb > 0.0 && denom > 0.0 && t.is_finite()) {
                            return Err(EmbedError::DegenerateAt { vertex: j });
                        }
                        for (k, l) in [(a, la), (b, lb)] {
                            let slot = row0 + nbr[row0..].iter().position(|&x| x == k).unwrap();
                            w[slot] += t / l;
                        }
                    }
                }
            }
            start.push(nbr.len());
        }
        let mut rows = Self { start, nbr, w };
        rows.normalize();
        Ok(rows)
    }

    fn normalize(&mut self) {
        for j in 0..self.start.len() - 1 {
            let r = self.start[j]..self.start[j + 1];
            let s: f64 = self.w[r.clone()].iter().sum();
            if s > 0.0 {
                self.w[r].iter_mut().for_each(|x| *x /= s);
            }
        }
    }

    /// Row `j`: neighbours and their weights.
    pub fn row(&self, j: usize) -> (&[usize], &[f64]) {
        let r = self.start[j]..self.start[j + 1];
        (&self.nbr[r.clone()], &self.w[r])
    }

    pub fn n_vertices(&self) -> usize {
        self.start.len() - 1
    }

    /// Stretch reweighting: `w_jk <- w_jk / sigma(u_k)`, then each row renormalized.
    ///
    /// Eq. (21) as printed divides the whole row j by sigma(u_j), which the normalization of
    /// eq. (15) cancels (the iteration would do nothing); Yoshizawa, Belyaev and Seidel divide by
    /// the neighbour's stretch, so that neighbours in stretched regions pull less.
    pub fn reweight(&mut self, sigma: &[f64]) {
        for (w, &k) in self.w.iter_mut().zip(&self.nbr) {
            *w /= sigma[k];
        }
        self.normalize();
    }
}

/// The interior system of eqs. (16)-(18): `A x = rhs` over the free vertices.
struct System {
    /// Free (interior) vertices, in system order.
    interior: Vec<usize>,
    /// (row, col, value) of A.
    entries: Vec<(usize, usize, f64)>,
    /// Right-hand sides for u and v.
    rhs: [Vec<f64>; 2],
}

fn system(rows: &WeightRows, boundary_uv: &[Option<[f64; 2]>]) -> Result<System, EmbedError> {
    let n = rows.n_vertices();
    if boundary_uv.len() != n {
        return Err(EmbedError::Length {
            got: boundary_uv.len(),
            expected: n,
        });
    }
    let mut index = vec![usize::MAX; n];
    let mut interior = Vec::new();
    for (j, b) in boundary_uv.iter().enumerate() {
        if b.is_none() {
            index[j] = interior.len();
            interior.push(j);
        }
    }
    let ne = interior.len();
    let mut entries = Vec::with_capacity(ne * 7);
    let mut rhs = [vec![0.0; ne], vec![0.0; ne]];
    for (r, &j) in interior.iter().enumerate() {
        let (nbr, w) = rows.row(j);
        if nbr.is_empty() {
            return Err(EmbedError::Isolated { vertex: j });
        }
        entries.push((r, r, 1.0));
        for (&k, &wk) in nbr.iter().zip(w) {
            match boundary_uv[k] {
                Some(uv) => {
                    rhs[0][r] += wk * uv[0];
                    rhs[1][r] += wk * uv[1];
                }
                None => entries.push((r, index[k], -wk)),
            }
        }
    }
    Ok(System {
        interior,
        entries,
        rhs,
    })
}

/// Border values from `boundary_uv`, interior ones from the solution columns `x`.
fn assemble(boundary_uv: &[Option<[f64; 2]>], interior: &[usize], x: [&[f64]; 2]) -> Vec<[f64; 2]> {
    let mut out: Vec<[f64; 2]> = boundary_uv.iter().map(|b| b.unwrap_or([0.0; 2])).collect();
    for (r, &j) in interior.iter().enumerate() {
        out[j] = [x[0][r], x[1][r]];
    }
    out
}

/// Solves eqs. (16)-(18) by sparse LU: interior (u, v) from the pinned border `boundary_uv` (one
/// entry per vertex, `Some` on the border). Returns (u, v) per vertex, border values copied.
pub fn embed(
    rows: &WeightRows,
    boundary_uv: &[Option<[f64; 2]>],
) -> Result<Vec<[f64; 2]>, EmbedError> {
    Embedder::default().embed(rows, boundary_uv)
}

/// `embed` for a sequence of weight rows on one mesh and border (the stretch iterations): the
/// system's sparsity pattern and its symbolic LU are kept from one solve to the next while the
/// rows' neighbours and the border stay the same, so each solve is only the numeric part.
#[derive(Default)]
pub struct Embedder {
    /// The pattern of the last system, with its (row, col) list to recognise it.
    pattern: Option<(Vec<(usize, usize)>, Pattern)>,
}

impl Embedder {
    /// As `embed`, reusing the previous call's analysis when the pattern is unchanged.
    pub fn embed(
        &mut self,
        rows: &WeightRows,
        boundary_uv: &[Option<[f64; 2]>],
    ) -> Result<Vec<[f64; 2]>, EmbedError> {
        let sys = system(rows, boundary_uv)?;
        let ne = sys.interior.len();
        if ne == 0 {
            return Ok(assemble(boundary_uv, &[], [&[], &[]]));
        }
        let same = self.pattern.as_ref().is_some_and(|(pairs, _)| {
            pairs.len() == sys.entries.len()
                && pairs
                    .iter()
                    .zip(&sys.entries)
                    .all(|(&(r, c), &(r2, c2, _))| r == r2 && c == c2)
        });
        if !same {
            let pairs: Vec<(usize, usize)> = sys.entries.iter().map(|&(r, c, _)| (r, c)).collect();
            let pattern = Pattern::new(ne, &pairs)?;
            self.pattern = Some((pairs, pattern));
        }
        let (_, pattern) = self.pattern.as_mut().expect("set above");
        let values: Vec<f64> = sys.entries.iter().map(|&(_, _, v)| v).collect();
        let x = pattern
            .factor_lu(&values)?
            .solve(&[sys.rhs[0].clone(), sys.rhs[1].clone()])?;
        Ok(assemble(boundary_uv, &sys.interior, [&x[0], &x[1]]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flat square grid (k x k vertices on [0, 1]^2, jittered interior) with its border pinned to
    /// the true positions.
    fn flat_grid(k: usize, jitter: f64) -> (Mesh, Vec<Option<[f64; 2]>>) {
        let mut v = Vec::new();
        let mut b = Vec::new();
        for j in 0..k {
            for i in 0..k {
                let border = i == 0 || j == 0 || i == k - 1 || j == k - 1;
                let d = if border {
                    0.0
                } else {
                    jitter * (((i * 7 + j * 13) % 5) as f64 - 2.0) / (k as f64 * 10.0)
                };
                let (x, y) = (i as f64 / (k - 1) as f64 + d, j as f64 / (k - 1) as f64 - d);
                v.push([x, y, 0.0]);
                b.push(border.then_some([x, y]));
            }
        }
        let mut f = Vec::new();
        for j in 0..k - 1 {
            for i in 0..k - 1 {
                let a = j * k + i;
                f.push([a, a + 1, a + k + 1]);
                f.push([a, a + k + 1, a + k]);
            }
        }
        (Mesh::new(v, f).unwrap(), b)
    }

    #[test]
    fn mean_value_weights_reproduce_a_planar_mesh() {
        // Mean-value coordinates have linear precision: a planar mesh is its own embedding.
        let (m, b) = flat_grid(9, 1.0);
        let topo = Topology::build(&m);
        let rows = WeightRows::build(&m, &topo, WeightKind::MeanValue).unwrap();
        let uv = embed(&rows, &b).unwrap();
        for (p, q) in m.vertices().iter().zip(&uv) {
            assert!((p[0] - q[0]).abs() < 1e-10 && (p[1] - q[1]).abs() < 1e-10);
        }
    }

    #[test]
    fn uniform_weights_average_the_neighbours() {
        let (m, b) = flat_grid(7, 1.0);
        let topo = Topology::build(&m);
        let rows = WeightRows::build(&m, &topo, WeightKind::Uniform).unwrap();
        let uv = embed(&rows, &b).unwrap();
        for j in 0..m.n_vertices() {
            let (nbr, w) = rows.row(j);
            assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            if b[j].is_none() {
                for (c, &x) in uv[j].iter().enumerate() {
                    let avg: f64 = nbr.iter().map(|&k| uv[k][c]).sum::<f64>() / nbr.len() as f64;
                    assert!((x - avg).abs() < 1e-10);
                }
            }
        }
        // The jittered interior is not reproduced by uniform weights.
        let moved = m
            .vertices()
            .iter()
            .zip(&uv)
            .any(|(p, q)| (p[0] - q[0]).abs() > 1e-3);
        assert!(moved);
    }

    #[test]
    fn reweighting_by_neighbour_stretch_changes_the_rows() {
        let (m, _) = flat_grid(4, 0.0);
        let topo = Topology::build(&m);
        let mut rows = WeightRows::build(&m, &topo, WeightKind::Uniform).unwrap();
        let before = rows.clone();
        rows.reweight(&vec![1.0; m.n_vertices()]);
        for (a, b) in rows.w.iter().zip(&before.w) {
            assert!((a - b).abs() < 1e-15, "unit stretch leaves the weights");
        }
        let sigma: Vec<f64> = (0..m.n_vertices()).map(|k| 1.0 + k as f64).collect();
        rows.reweight(&sigma);
        let (nbr, w) = rows.row(5);
        let (kmin, kmax) = (nbr.iter().min().unwrap(), nbr.iter().max().unwrap());
        let wmin = w[nbr.iter().position(|x| x == kmin).unwrap()];
        let wmax = w[nbr.iter().position(|x| x == kmax).unwrap()];
        assert!(wmin > wmax, "the more stretched neighbour pulls less");
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn wrong_length_and_degenerate_input_are_errors() {
        let (m, b) = flat_grid(4, 0.0);
        let topo = Topology::build(&m);
        let rows = WeightRows::build(&m, &topo, WeightKind::MeanValue).unwrap();
        assert!(matches!(
            embed(&rows, &b[1..]),
            Err(EmbedError::Length { .. })
        ));
        let mut v = m.vertices().to_vec();
        v[5] = v[6];
        let bad = Mesh::new(v, m.faces().to_vec()).unwrap();
        assert!(matches!(
            WeightRows::build(&bad, &topo, WeightKind::MeanValue),
            Err(EmbedError::DegenerateAt { .. })
        ));
    }
}
