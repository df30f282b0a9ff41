//! Test surfaces with known answers for hole filling: a plane, an open cylinder and a sphere with
//! holes punched, and a cylinder with a side tube (a stump) stitched onto a side hole.

use crate::mesh::topology::Topology;
use crate::mesh::vec3::{add, dist, normalize, scale};
use crate::mesh::{Face, Mesh, Point3};

/// Drops faces whose centroid satisfies `inside`, then unused vertices.
pub fn punch(vertices: &[Point3], faces: &[Face], inside: impl Fn(Point3) -> bool) -> Mesh {
    let kept: Vec<Face> = faces
        .iter()
        .copied()
        .filter(|f| {
            let c = scale(
                add(add(vertices[f[0]], vertices[f[1]]), vertices[f[2]]),
                1.0 / 3.0,
            );
            !inside(c)
        })
        .collect();
    compact(vertices, &kept)
}

pub fn compact(vertices: &[Point3], faces: &[Face]) -> Mesh {
    let mut map = vec![usize::MAX; vertices.len()];
    let mut out_v = Vec::new();
    let mut out_f = Vec::with_capacity(faces.len());
    for f in faces {
        out_f.push(f.map(|v| {
            if map[v] == usize::MAX {
                map[v] = out_v.len();
                out_v.push(vertices[v]);
            }
            map[v]
        }));
    }
    Mesh::new(out_v, out_f).unwrap()
}

/// An n x n grid (spacing mm) in z = 0 centred at the origin, faces facing +z, with the faces
/// within `hole_radius` of the centre removed. Returns the mesh and its loops.
pub fn plane_with_hole(n: usize, spacing: f64, hole_radius: f64) -> (Mesh, Vec<Vec<usize>>) {
    let half = (n - 1) as f64 * spacing / 2.0;
    let mut v = Vec::new();
    for j in 0..n {
        for i in 0..n {
            v.push([i as f64 * spacing - half, j as f64 * spacing - half, 0.0]);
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
    let m = if hole_radius > 0.0 {
        punch(&v, &f, |c| c[0].hypot(c[1]) < hole_radius)
    } else {
        Mesh::new(v, f).unwrap()
    };
    let loops = Topology::build(&m).boundary_loops();
    (m, loops)
}

/// Open cylinder of radius `r` along z from 0 to `length`, about 1 mm edges, outward faces.
pub fn cylinder(r: f64, length: f64) -> (Vec<Point3>, Vec<Face>) {
    let n_around = ((std::f64::consts::TAU * r).round() as usize).max(8);
    let n_along = (length.round() as usize).max(1);
    let mut v = Vec::new();
    for j in 0..=n_along {
        let z = length * j as f64 / n_along as f64;
        // Stagger alternate rings so the triangles are near equilateral.
        let shift = if j % 2 == 0 { 0.0 } else { 0.5 };
        for i in 0..n_around {
            let t = (i as f64 + shift) / n_around as f64 * std::f64::consts::TAU;
            v.push([r * t.cos(), r * t.sin(), z]);
        }
    }
    let mut f = Vec::new();
    for j in 0..n_along {
        for i in 0..n_around {
            let a = j * n_around + i;
            let b = j * n_around + (i + 1) % n_around;
            let c = (j + 1) * n_around + i;
            let d = (j + 1) * n_around + (i + 1) % n_around;
            if j % 2 == 0 {
                f.push([a, b, c]);
                f.push([b, d, c]);
            } else {
                f.push([a, d, c]);
                f.push([a, b, d]);
            }
        }
    }
    (v, f)
}

/// Cylinder (radius r, length mm) with the faces within `hole_radius` of (r, 0, length / 2)
/// removed; returns the mesh and the hole's loop.
pub fn cylinder_with_side_hole(r: f64, length: f64, hole_radius: f64) -> (Mesh, Vec<usize>) {
    let (v, f) = cylinder(r, length);
    let centre = [r, 0.0, length / 2.0];
    let m = punch(&v, &f, |c| dist(c, centre) < hole_radius);
    let loops = Topology::build(&m).boundary_loops();
    let hole = loops.into_iter().min_by_key(|l| l.len()).unwrap();
    (m, hole)
}

/// What `cylinder_with_side_tube` built.
pub struct SideTube {
    /// The open end of the side tube, as a boundary loop.
    pub stump_loop: Vec<usize>,
}

/// Cylinder (radius r, along z) with a side tube of radius `r_branch` along +x at mid-height,
/// protruding `length` mm beyond the wall and open at its end. The tube is stitched onto the
/// punched footprint, so the surface is one manifold with three loops.
pub fn cylinder_with_side_tube(
    r: f64,
    length_main: f64,
    r_branch: f64,
    length: f64,
) -> (Mesh, SideTube) {
    let (v, f) = cylinder(r, length_main);
    let z0 = length_main / 2.0;
    let m = punch(&v, &f, |c| c[0] > 0.0 && c[1].hypot(c[2] - z0) < r_branch);
    let topo = Topology::build(&m);
    let hole = topo
        .boundary_loops()
        .into_iter()
        .min_by_key(|l| l.len())
        .unwrap();
    let (mut v, mut f) = m.into_parts();
    let n_rings = (length.round() as usize).max(2);
    let mut prev = hole.clone();
    for k in 1..=n_rings {
        let x = r + length * k as f64 / n_rings as f64;
        let ring: Vec<usize> = hole
            .iter()
            .map(|&h| {
                let p = v[h];
                let dir = normalize([0.0, p[1], p[2] - z0]);
                v.push([x, r_branch * dir[1], z0 + r_branch * dir[2]]);
                v.len() - 1
            })
            .collect();
        let n = ring.len();
        for i in 0..n {
            let (l0, l1, r0, r1) = (prev[i], prev[(i + 1) % n], ring[i], ring[(i + 1) % n]);
            // The kept surface winds l0 -> l1; the tube uses that edge reversed.
            f.push([l1, l0, r0]);
            f.push([l1, r0, r1]);
        }
        prev = ring;
    }
    let m = Mesh::new(v, f).unwrap();
    let topo = Topology::build(&m);
    let stump_loop = topo
        .boundary_loops()
        .into_iter()
        .find(|l| l.contains(&prev[0]))
        .unwrap();
    (m, SideTube { stump_loop })
}

/// Icosphere of radius `r` (outward faces), `levels` subdivisions of the icosahedron.
pub fn sphere(r: f64, levels: usize) -> (Vec<Point3>, Vec<Face>) {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v: Vec<Point3> = [
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ]
    .iter()
    .map(|&p| normalize(p))
    .collect();
    let mut f: Vec<Face> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..levels {
        let mut mid = std::collections::HashMap::new();
        let mut nf = Vec::with_capacity(f.len() * 4);
        for face in &f {
            let mut m = [0usize; 3];
            for k in 0..3 {
                let (a, b) = (face[k], face[(k + 1) % 3]);
                m[k] = *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                    v.push(normalize(add(v[a], v[b])));
                    v.len() - 1
                });
            }
            nf.push([face[0], m[0], m[2]]);
            nf.push([face[1], m[1], m[0]]);
            nf.push([face[2], m[2], m[1]]);
            nf.push(m);
        }
        f = nf;
    }
    (v.into_iter().map(|p| scale(p, r)).collect(), f)
}

/// [`cylinder_with_side_tube`] (radius 10 mm, z 0..60, a 3 mm branch 8 mm long at z = 30) with
/// the branch's end closed by a flat fan cap about its loop's centroid: the mesh and the cap's
/// face count.
pub fn cylinder_with_capped_side_tube() -> (Mesh, usize) {
    let (m, info) = cylinder_with_side_tube(10.0, 60.0, 3.0, 8.0);
    let (mut v, mut f) = m.into_parts();
    let l = &info.stump_loop;
    let c = scale(
        l.iter().fold([0.0; 3], |s, &k| add(s, v[k])),
        1.0 / l.len() as f64,
    );
    v.push(c);
    let ci = v.len() - 1;
    for k in 0..l.len() {
        f.push([l[(k + 1) % l.len()], l[k], ci]);
    }
    (Mesh::new(v, f).unwrap(), l.len())
}
