//! Fairing of a hole patch by a curvature-minimizing solve: the patch's free vertices minimize the
//! squared umbrella Laplacian (or a power of it) over the patch and the fixed ring(s) around it,
//! a discrete thin-plate energy that meets the surroundings with tangent continuity.

use crate::linalg::sparse::{SolveError, Triplets};
use crate::mesh::topology::Topology;
use crate::mesh::vec3::{add, scale};
use crate::mesh::{Face, Point3};

/// What the fairing solve did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FairReport {
    /// Free (moved) vertices.
    pub unknowns: usize,
    /// Vertices whose Laplacian enters the energy (free ones and the fixed rings).
    pub rows: usize,
    /// Relative residual |A x - b| / |b| of the normal equations (0 when nothing was free).
    pub residual: f64,
    /// Energy sum |L x|^2 (mm^2) over the rows before and after.
    pub energy_before: f64,
    pub energy_after: f64,
}

/// Moves the `free` vertices of `vertices` to minimize `sum_{s in rows} |(L^k x)_s|^2` with
/// `k = rings`, where `L` is the uniform (umbrella) Laplacian of the mesh `faces` and `rows` are
/// the free vertices plus every fixed vertex within `k` edges of one. The fixed surface within
/// `2k` rings of the patch enters the energy and is held in place.
///
/// `k = 1` is the thin-plate (bi-Laplacian) fill: the patch's tangent plane continues the
/// surroundings. `k = 2` minimizes the squared bi-Laplacian, which also continues the
/// surrounding curvature (a cylinder's bend carries across a large hole). Uniform weights suit a
/// patch refined to the surrounding density. The normal equations
/// `M_SU^T M_SU x_U = -M_SU^T M_SF x_F` (`M = L^k`) are symmetric positive definite whenever a
/// free vertex is connected to a fixed one, and are solved by sparse Cholesky.
pub fn fair_patch(
    vertices: &mut [Point3],
    faces: &[Face],
    free: &[usize],
    rings: usize,
) -> Result<FairReport, SolveError> {
    let n_free = free.len();
    if n_free == 0 {
        return Ok(FairReport {
            unknowns: 0,
            rows: 0,
            residual: 0.0,
            energy_before: 0.0,
            energy_after: 0.0,
        });
    }
    // Rows reach `rings` rings out and each row of L^k needs the one-rings `k - 1` further:
    // only the faces around those vertices enter, not the whole mesh.
    let order = rings.max(1);
    let near: Vec<Face> =
        crate::mesh::topology::faces_near(vertices.len(), faces, free, rings + order - 1)
            .into_iter()
            .map(|f| faces[f])
            .collect();
    let topo = Topology::from_faces(vertices.len(), &near);
    let mut col = vec![usize::MAX; vertices.len()];
    for (k, &v) in free.iter().enumerate() {
        col[v] = k;
    }
    // Rows: the free vertices and `rings` rings of fixed vertices around them.
    let mut in_rows = vec![false; vertices.len()];
    let mut rows: Vec<usize> = free.to_vec();
    for &v in free {
        in_rows[v] = true;
    }
    let mut frontier = rows.clone();
    for _ in 0..rings {
        let mut next = Vec::new();
        for &v in &frontier {
            for w in topo.neighbors(v) {
                if !in_rows[w] {
                    in_rows[w] = true;
                    next.push(w);
                }
            }
        }
        rows.extend(&next);
        frontier = next;
    }
    // Each row s: (L^k x)_s = sum_U c_u x_u + r_s (fixed part), L x = x - mean of neighbours.
    let mut tri = Triplets::new(n_free);
    let mut entries: Vec<(usize, usize, f64)> = Vec::new();
    let mut b = vec![vec![0.0; n_free]; 3];
    let mut row_terms: Vec<(Vec<(usize, f64)>, Point3)> = Vec::with_capacity(rows.len());
    for &s in &rows {
        let row = laplacian_power_row(&topo, s, order);
        let mut coefs: Vec<(usize, f64)> = Vec::with_capacity(row.len());
        let mut fixed = [0.0; 3];
        for (v, c) in row {
            if col[v] != usize::MAX {
                coefs.push((col[v], c));
            } else {
                fixed = add(fixed, scale(vertices[v], c));
            }
        }
        if coefs.is_empty() {
            continue;
        }
        for &(u, cu) in &coefs {
            for &(v, cv) in &coefs {
                entries.push((u, v, cu * cv));
            }
            for (d, bd) in b.iter_mut().enumerate() {
                bd[u] -= cu * fixed[d];
            }
        }
        row_terms.push((coefs, fixed));
    }
    for &(u, v, x) in &entries {
        tri.add(u, v, x);
    }
    let energy = |vertices: &[Point3]| -> f64 {
        row_terms
            .iter()
            .map(|(coefs, fixed)| {
                let mut l = *fixed;
                for &(u, c) in coefs {
                    l = add(l, scale(vertices[free[u]], c));
                }
                l.iter().map(|x| x * x).sum::<f64>()
            })
            .sum()
    };
    let energy_before = energy(vertices);
    let x = tri.factor_spd()?.solve(&b)?;
    // Residual of the normal equations, from the assembled entries.
    let mut r2 = 0.0;
    let mut b2 = 0.0;
    for d in 0..3 {
        let mut ax = vec![0.0; n_free];
        for &(u, v, a) in &entries {
            ax[u] += a * x[d][v];
        }
        r2 += ax
            .iter()
            .zip(&b[d])
            .map(|(p, q)| (p - q) * (p - q))
            .sum::<f64>();
        b2 += b[d].iter().map(|q| q * q).sum::<f64>();
    }
    for (k, &v) in free.iter().enumerate() {
        vertices[v] = [x[0][k], x[1][k], x[2][k]];
    }
    let energy_after = energy(vertices);
    Ok(FairReport {
        unknowns: n_free,
        rows: row_terms.len(),
        residual: if b2 > 0.0 {
            (r2 / b2).sqrt()
        } else {
            r2.sqrt()
        },
        energy_before,
        energy_after,
    })
}

/// Row `s` of `L^k` for the umbrella Laplacian `L` (x minus the mean of its neighbours), as
/// (vertex, coefficient) pairs sorted by vertex. An isolated vertex has the zero row.
fn laplacian_power_row(topo: &Topology, s: usize, k: usize) -> Vec<(usize, f64)> {
    let mut cur: Vec<(usize, f64)> = vec![(s, 1.0)];
    for _ in 0..k {
        let mut next: std::collections::BTreeMap<usize, f64> = std::collections::BTreeMap::new();
        for &(v, c) in &cur {
            let nbrs: Vec<usize> = topo.neighbors(v).collect();
            if nbrs.is_empty() {
                continue;
            }
            *next.entry(v).or_default() += c;
            let w = c / nbrs.len() as f64;
            for nb in nbrs {
                *next.entry(nb).or_default() -= w;
            }
        }
        cur = next.into_iter().collect();
    }
    cur
}

/// Uniform Laplacian of one vertex (x_v minus the mean of its neighbours), mm.
#[cfg(test)]
fn umbrella(topo: &Topology, vertices: &[Point3], v: usize) -> Point3 {
    let nbrs: Vec<usize> = topo.neighbors(v).collect();
    let mut mean = [0.0; 3];
    for &w in &nbrs {
        mean = add(mean, scale(vertices[w], 1.0 / nbrs.len() as f64));
    }
    crate::mesh::vec3::sub(vertices[v], mean)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A regular grid in the plane; the inner vertices are lifted, then faired.
    fn grid(n: usize) -> (Vec<Point3>, Vec<Face>) {
        let mut v = Vec::new();
        for j in 0..n {
            for i in 0..n {
                v.push([i as f64, j as f64, 0.0]);
            }
        }
        let mut f = Vec::new();
        for j in 0..n - 1 {
            for i in 0..n - 1 {
                let a = j * n + i;
                f.push([a, a + 1, a + n + 1]);
                f.push([a, a + n + 1, a + n]);
            }
        }
        (v, f)
    }

    #[test]
    fn planar_surroundings_give_a_planar_patch() {
        let n = 12;
        let (mut v, f) = grid(n);
        let free: Vec<usize> = (0..n * n)
            .filter(|&k| {
                let (i, j) = (k % n, k / n);
                (4..8).contains(&i) && (4..8).contains(&j)
            })
            .collect();
        for &k in &free {
            v[k][2] = 3.0 + (k as f64).sin();
        }
        let rep = fair_patch(&mut v, &f, &free, 1).unwrap();
        assert_eq!(rep.unknowns, 16);
        assert!(rep.residual < 1e-10, "{rep:?}");
        assert!(rep.energy_after < rep.energy_before);
        assert!(
            rep.energy_after < 1e-20,
            "a plane has zero Laplacian: {rep:?}"
        );
        for &k in &free {
            assert!(v[k][2].abs() < 1e-9);
            // Tangential positions return to the regular grid too.
            assert!((v[k][0] - (k % n) as f64).abs() < 1e-9);
        }
    }

    #[test]
    fn optimum_is_stationary() {
        // Perturbing any free coordinate of the solution cannot lower the energy (first-order
        // check of the normal equations, by finite differences).
        let n = 10;
        let (mut v, f) = grid(n);
        for (k, p) in v.iter_mut().enumerate() {
            let (x, y) = ((k % n) as f64, (k / n) as f64);
            p[2] = 0.05 * (x * x - y * y) + 0.01 * x * y * y; // a curved, fixed surround
        }
        let free: Vec<usize> = (0..n * n)
            .filter(|&k| (3..7).contains(&(k % n)) && (3..7).contains(&(k / n)))
            .collect();
        fair_patch(&mut v, &f, &free, 1).unwrap();
        let topo = Topology::from_faces(v.len(), &f);
        let mut rows: Vec<usize> = free.clone();
        for &u in &free {
            rows.extend(topo.neighbors(u).filter(|w| !free.contains(w)));
        }
        rows.sort_unstable();
        rows.dedup();
        let e = |v: &[Point3]| -> f64 {
            rows.iter()
                .map(|&s| {
                    let l = umbrella(&topo, v, s);
                    l.iter().map(|x| x * x).sum::<f64>()
                })
                .sum()
        };
        let e0 = e(&v);
        let h = 1e-4;
        for &u in &free {
            for d in 0..3 {
                let mut vp = v.clone();
                vp[u][d] += h;
                let mut vm = v.clone();
                vm[u][d] -= h;
                let grad = (e(&vp) - e(&vm)) / (2.0 * h);
                assert!(grad.abs() < 1e-8, "dE/dx[{u}][{d}] = {grad}");
                assert!(e(&vp) >= e0 - 1e-15);
            }
        }
    }
}
