//! Test tubes with known geometry: a cylinder, a bent tube and a tube with sinus-like bulges, as
//! oriented two-loop meshes (faces counter-clockwise seen from outside).

use crate::mesh::{Mesh, Point3};
use std::f64::consts::{PI, TAU};

/// A tube of `n_z` rings of `n_theta` vertices, vertex (i, j) at `at(theta_i, t_j)` with
/// theta_i = 2 pi i / n_theta and t_j = j / (n_z - 1); index `j * n_theta + i`.
pub fn tube(n_theta: usize, n_z: usize, at: impl Fn(f64, f64) -> Point3) -> Mesh {
    let mut v = Vec::with_capacity(n_theta * n_z);
    for j in 0..n_z {
        for i in 0..n_theta {
            v.push(at(
                TAU * i as f64 / n_theta as f64,
                j as f64 / (n_z - 1) as f64,
            ));
        }
    }
    let id = |i: usize, j: usize| j * n_theta + i % n_theta;
    let mut f = Vec::with_capacity(2 * n_theta * (n_z - 1));
    for j in 0..n_z - 1 {
        for i in 0..n_theta {
            // Alternate the diagonal so the mesh has no preferred shear direction.
            if (i + j) % 2 == 0 {
                f.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                f.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            } else {
                f.push([id(i, j), id(i + 1, j), id(i, j + 1)]);
                f.push([id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
    }
    Mesh::new(v, f).unwrap()
}

/// Open cylinder of radius `r` and length `len` along +z from z = 0, mm.
pub fn cylinder(r: f64, len: f64, n_theta: usize, n_z: usize) -> Mesh {
    tube(n_theta, n_z, |th, t| [r * th.cos(), r * th.sin(), len * t])
}

/// A tube of radius `r` around a quarter circle of radius `bend` in the xz-plane, from the origin
/// (heading +z) to (bend, 0, bend) (heading +x).
pub fn bent_tube(r: f64, bend: f64, n_theta: usize, n_z: usize) -> Mesh {
    tube(n_theta, n_z, |th, t| {
        let phi = 0.5 * PI * t;
        let c = [bend * (1.0 - phi.cos()), 0.0, bend * phi.sin()];
        let n = [phi.cos(), 0.0, -phi.sin()];
        [
            c[0] + r * th.cos() * n[0],
            r * th.sin(),
            c[2] + r * th.cos() * n[2],
        ]
    })
}

/// A straight tube whose radius swells by up to 60% in three lobes around the middle, like the
/// sinuses of Valsalva.
pub fn bulged_tube(r: f64, len: f64, n_theta: usize, n_z: usize) -> Mesh {
    tube(n_theta, n_z, |th, t| {
        let swell = (-((t - 0.4) / 0.15).powi(2)).exp() * 0.6 * (0.5 + 0.5 * (3.0 * th).cos());
        let rr = r * (1.0 + swell);
        [rr * th.cos(), rr * th.sin(), len * t]
    })
}
