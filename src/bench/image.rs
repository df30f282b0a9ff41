//! The `image` workload (issue 16) and the synthetic label volumes it and the tests use: a
//! synthetic aorta (`synth`'s analytic wall, flat ends) voxelized on an oblique CT-like grid,
//! then one 512 x 512 x 400 uint8 mask, gzip NIfTI-1, read and turned into a surface; seconds
//! and peak memory.

use std::io::Write;
use std::time::Instant;

use serde_json::{Value, json};

use super::{BenchError, peak_rss_mib};
use crate::mesh::image::{self, Affine, ImageLimits, MaskOptions};
use crate::mesh::{Face, Mesh, Point3, vec3};
use crate::synth::{self, SynthOptions, TubeShape};

/// A synthetic aorta as a solid: `synth`'s wall `S(u, θ)` between two flat ends (planes
/// normal to the centerline at `u0` and `u1`), moved by `offset` into scanner-like coordinates
/// (RAS, mm).
#[derive(Debug, Clone)]
pub struct SynthSolid {
    pub shape: TubeShape,
    pub u0: f64,
    pub u1: f64,
    pub offset: Point3,
}

impl SynthSolid {
    /// The wall of synthetic case `seed` (no stumps, holes or noise: the solid they cover),
    /// ends inside both ragged cuts.
    pub fn new(seed: u64, offset: Point3) -> Result<SynthSolid, String> {
        let case = synth::generate(&SynthOptions {
            seed,
            target_faces: 10_000,
            noise_mm: 0.0,
            n_holes: 0,
            coronary_stumps: false,
        })
        .map_err(|e| e.to_string())?;
        let shape = case.truth.shape;
        let u0 = shape.root_cut.u_bounds().1;
        let u1 = shape.distal_cut.u_bounds().0;
        Ok(SynthSolid {
            shape,
            u0,
            u1,
            offset,
        })
    }

    /// The closed surface of the solid, wall and both caps, outward: rings every `h` mm.
    pub fn surface(&self, h: f64) -> Mesh {
        let n_u = ((self.u1 - self.u0) / h).ceil() as usize + 1;
        let n_t = 256;
        let mut v: Vec<Point3> = Vec::with_capacity(n_u * n_t + 2);
        for i in 0..n_u {
            let u = self.u0 + (self.u1 - self.u0) * i as f64 / (n_u - 1) as f64;
            for j in 0..n_t {
                let t = std::f64::consts::TAU * j as f64 / n_t as f64;
                v.push(vec3::add(self.shape.point(u, t), self.offset));
            }
        }
        let at = |i: usize, j: usize| i * n_t + j % n_t;
        let mut f: Vec<Face> = Vec::new();
        for i in 0..n_u - 1 {
            for j in 0..n_t {
                let (a, b, c, d) = (at(i, j), at(i, j + 1), at(i + 1, j + 1), at(i + 1, j));
                f.push([a, b, c]);
                f.push([a, c, d]);
            }
        }
        let root = v.len();
        v.push(vec3::add(self.shape.centerline(self.u0), self.offset));
        let top = v.len();
        v.push(vec3::add(self.shape.centerline(self.u1), self.offset));
        for j in 0..n_t {
            f.push([root, at(0, j + 1), at(0, j)]);
            f.push([top, at(n_u - 1, j), at(n_u - 1, j + 1)]);
        }
        Mesh::new(v, f).expect("finite synthetic surface")
    }

    /// Whether world point `p` is inside; `u` is the centerline parameter to start the
    /// closest-point search from, updated (neighbouring voxels reuse it).
    pub fn inside(&self, p: Point3, u: &mut f64) -> bool {
        let q = vec3::sub(p, self.offset);
        let kappa = self.shape.curvature;
        // Newton on f(u) = (q - c(u)) . T(u), f'(u) = -1 + kappa (q - c(u)) . N(u).
        for _ in 0..4 {
            let c = self.shape.centerline(*u);
            let [t, n, _] = self.shape.frame(*u);
            let d = vec3::sub(q, c);
            let fu = vec3::dot(d, t);
            let dfu = -1.0 + kappa * vec3::dot(d, n);
            let step = fu / dfu;
            *u = (*u - step).clamp(self.u0 - 30.0, self.u1 + 30.0);
            if step.abs() < 1e-6 {
                break;
            }
        }
        if *u < self.u0 || *u > self.u1 {
            return false;
        }
        let [_, n, b] = self.shape.frame(*u);
        let d = vec3::sub(q, self.shape.centerline(*u));
        let theta = vec3::dot(d, b).atan2(vec3::dot(d, n));
        vec3::norm(d) <= self.shape.radius(*u, theta)
    }

    /// World bounding box of the solid (of a coarse surface, grown by 2 mm).
    pub fn bounds(&self) -> (Point3, Point3) {
        let s = self.surface(2.0);
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in s.vertices() {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a] - 2.0);
                hi[a] = hi[a].max(p[a] + 2.0);
            }
        }
        (lo, hi)
    }
}

/// Rotation by `angles` (radians) about x, then y, then z.
pub fn rotation(angles: [f64; 3]) -> [[f64; 3]; 3] {
    let (sx, cx) = angles[0].sin_cos();
    let (sy, cy) = angles[1].sin_cos();
    let (sz, cz) = angles[2].sin_cos();
    let rx = [[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]];
    let ry = [[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]];
    let rz = [[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]];
    let mul = |a: [[f64; 3]; 3], b: [[f64; 3]; 3]| {
        let mut m = [[0.0; 3]; 3];
        for r in 0..3 {
            for c in 0..3 {
                m[r][c] = (0..3).map(|k| a[r][k] * b[k][c]).sum();
            }
        }
        m
    };
    mul(rz, mul(ry, rx))
}

/// A voxel grid: dimensions and voxel-to-world transform.
#[derive(Debug, Clone, Copy)]
pub struct Grid {
    pub dims: [usize; 3],
    pub affine: Affine,
}

impl Grid {
    /// The grid with axes `rotation` x `spacing` that covers the world box `(lo, hi)`.
    pub fn covering(lo: Point3, hi: Point3, spacing: [f64; 3], rotation: [[f64; 3]; 3]) -> Grid {
        // Index coordinates of the box corners relative to the world origin: R^T p / s.
        let mut imin = [f64::INFINITY; 3];
        let mut imax = [f64::NEG_INFINITY; 3];
        for corner in 0..8 {
            let p = [0, 1, 2].map(|a| if corner >> a & 1 == 1 { hi[a] } else { lo[a] });
            for c in 0..3 {
                let x = (0..3).map(|r| rotation[r][c] * p[r]).sum::<f64>() / spacing[c];
                imin[c] = imin[c].min(x);
                imax[c] = imax[c].max(x);
            }
        }
        let start = imin.map(f64::floor);
        let dims = [0, 1, 2].map(|c| (imax[c].ceil() - start[c]) as usize + 1);
        let columns = [0, 1, 2].map(|c| [0, 1, 2].map(|r| rotation[r][c] * spacing[c]));
        let origin = [0, 1, 2].map(|r| (0..3).map(|c| columns[c][r] * start[c]).sum::<f64>());
        Grid {
            dims,
            affine: Affine::from_columns(columns, origin),
        }
    }
}

/// `label` where voxel centres fall inside `solid`, 0 elsewhere; first axis fastest.
pub fn voxelize(solid: &SynthSolid, grid: &Grid, label: u8) -> Vec<u8> {
    let [nx, ny, nz] = grid.dims;
    let mut out = vec![0u8; nx * ny * nz];
    voxelize_rows(
        solid,
        grid,
        |j, k, row| {
            out[nx * (j + ny * k)..nx * (j + ny * k + 1)].copy_from_slice(row);
        },
        label,
    );
    out
}

/// Streams the voxelization row by row (`(j, k, row)`), so a large image needs no volume.
pub fn voxelize_rows(
    solid: &SynthSolid,
    grid: &Grid,
    mut sink: impl FnMut(usize, usize, &[u8]),
    label: u8,
) {
    let [nx, ny, nz] = grid.dims;
    let (lo, hi) = solid.bounds();
    let mut row = vec![0u8; nx];
    // Start the centerline search from the nearest of a few samples.
    let start_u = |p: Point3| {
        let q = vec3::sub(p, solid.offset);
        (0..=64)
            .map(|s| solid.u0 + (solid.u1 - solid.u0) * s as f64 / 64.0)
            .min_by(|a, b| {
                vec3::dist(q, solid.shape.centerline(*a))
                    .total_cmp(&vec3::dist(q, solid.shape.centerline(*b)))
            })
            .unwrap_or(solid.u0)
    };
    for k in 0..nz {
        for j in 0..ny {
            row.fill(0);
            let mut u = None;
            for (i, cell) in row.iter_mut().enumerate() {
                let p = grid.affine.apply([i as f64, j as f64, k as f64]);
                if (0..3).any(|a| p[a] < lo[a] || p[a] > hi[a]) {
                    continue;
                }
                let u = u.get_or_insert_with(|| start_u(p));
                if solid.inside(p, u) {
                    *cell = label;
                }
            }
            sink(j, k, &row);
        }
    }
}

/// A NIfTI-1 header for a uint8 volume with `affine` as sform and qform codes 1 (scanner).
/// For the benchmark; the tests write their files with nibabel and pynrrd instead.
pub fn nifti1_header(grid: &Grid) -> Vec<u8> {
    let mut h = vec![0u8; 352];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    let d = grid.dims;
    let dim = [3i16, d[0] as i16, d[1] as i16, d[2] as i16, 1, 1, 1, 1];
    for (i, v) in dim.iter().enumerate() {
        h[40 + 2 * i..42 + 2 * i].copy_from_slice(&v.to_le_bytes());
    }
    h[70..72].copy_from_slice(&2i16.to_le_bytes());
    h[72..74].copy_from_slice(&8i16.to_le_bytes());
    let s = grid.affine.spacing();
    for (i, p) in [1.0, s[0], s[1], s[2]].iter().enumerate() {
        h[76 + 4 * i..80 + 4 * i].copy_from_slice(&(*p as f32).to_le_bytes());
    }
    h[108..112].copy_from_slice(&352f32.to_le_bytes());
    h[112..116].copy_from_slice(&1f32.to_le_bytes());
    h[123] = 2;
    h[254..256].copy_from_slice(&1i16.to_le_bytes());
    for (r, row) in grid.affine.0.iter().enumerate() {
        for (c, v) in row.iter().enumerate() {
            let at = 280 + 16 * r + 4 * c;
            h[at..at + 4].copy_from_slice(&(*v as f32).to_le_bytes());
        }
    }
    h[344..348].copy_from_slice(b"n+1\0");
    h
}

pub fn run() -> Result<Vec<Value>, BenchError> {
    let failed = |e: String| BenchError::Failed(e);
    let solid = SynthSolid::new(1, [-30.0, 150.0, -600.0]).map_err(failed)?;
    // A CT-sized grid: 512 x 512 x 400 at 0.7 x 0.7 x 1.25 mm, slightly oblique, the aorta in it.
    let spacing = [0.7, 0.7, 1.25];
    let rot = rotation([0.05, -0.04, 0.1]);
    let (lo, hi) = solid.bounds();
    let centre = [0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a]));
    let dims = [512usize, 512, 400];
    let columns = [0, 1, 2].map(|c| [0, 1, 2].map(|r| rot[r][c] * spacing[c]));
    let half = [0, 1, 2].map(|r| {
        (0..3)
            .map(|c| columns[c][r] * dims[c] as f64 / 2.0)
            .sum::<f64>()
    });
    let origin = [0, 1, 2].map(|r| centre[r] - half[r]);
    let grid = Grid {
        dims,
        affine: Affine::from_columns(columns, origin),
    };
    let t = Instant::now();
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    gz.write_all(&nifti1_header(&grid))
        .map_err(|e| failed(e.to_string()))?;
    let mut io_err = None;
    voxelize_rows(
        &solid,
        &grid,
        |_, _, row| {
            if let Err(e) = gz.write_all(row) {
                io_err = Some(e.to_string());
            }
        },
        1,
    );
    if let Some(e) = io_err {
        return Err(failed(e));
    }
    let file = gz.finish().map_err(|e| failed(e.to_string()))?;
    let make_seconds = t.elapsed().as_secs_f64();
    // Peak memory of the extraction alone: reset the high-water mark (Linux) once the file
    // is built.
    let reset = std::fs::write("/proc/self/clear_refs", "5").is_ok();
    let before = peak_rss_mib();
    let limits = ImageLimits::default();
    let t = Instant::now();
    let s = image::surface_from_image(&file, None, &MaskOptions::default(), &limits)
        .map_err(|e| failed(e.to_string()))?;
    let seconds = t.elapsed().as_secs_f64();
    let peak = peak_rss_mib();
    Ok(vec![json!({
        "seconds": seconds,
        "input": {
            "dimensions": dims,
            "spacing_mm": spacing,
            "voxels": dims.iter().product::<usize>(),
            "file_bytes": file.len(),
            "format": "nifti-1 gzip uint8",
            "mask_voxels": s.info.voxels,
            "make_seconds": make_seconds,
        },
        "vertices": s.mesh.n_vertices(),
        "faces": s.mesh.n_faces(),
        "peak_rss_mib": peak,
        "rss_before_mib": before,
        "peak_reset": reset,
    })])
}
