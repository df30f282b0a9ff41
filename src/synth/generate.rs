//! `generate`: one synthetic raw aorta per seed — wall grid between the uneven cuts, stumps zipped
//! into their footprints, holes punched, noise along the normals — with its ground truth.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::SynthError;
use super::footprint::{Footprint, digitize};
use super::grid::{Chart, WallGrid};
use super::noise::{displace_along_normals, vertex_normals};
use super::options::SynthOptions;
use super::placement::{HoleSpec, place_holes, place_stumps};
use super::shape::TubeShape;
use super::stump::{self, StumpSpec};
use super::truth::{CenterlineSample, HoleTruth, StumpTruth, SynthAorta, SynthReport, SynthTruth};
use crate::mesh::{Face, Mesh, Point3};

/// Layout passes allowed to match the face count; each is cheap (no geometry is built).
const MAX_LAYOUT_PASSES: usize = 8;
/// Stop refining once the face count is this close to the target.
const GOOD_ENOUGH: f64 = 0.01;
/// The promise made to callers.
const TOLERANCE: f64 = 0.05;

/// Builds the synthetic raw aorta of `opts.seed` (see the module docs for what it contains).
///
/// Every random choice comes from one ChaCha8 stream in a fixed order and nothing runs in
/// parallel, so a seed gives the identical mesh on any machine and thread count. Toggling
/// `coronary_stumps` or `n_holes` leaves the tube itself unchanged.
pub fn generate(opts: &SynthOptions) -> Result<SynthAorta, SynthError> {
    opts.validate()?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let shape = TubeShape::sample(&mut rng);
    // Drawn even when switched off, so the draws after them do not shift.
    let mut stumps = place_stumps(&mut rng, &shape);
    let noise_seed: u64 = rng.random();
    let holes = place_holes(&mut rng, &shape, &stumps, opts.n_holes)?;
    if !opts.coronary_stumps {
        stumps.clear();
    }
    let stump_charts: Vec<Chart> = stumps
        .iter()
        .map(|s| Chart::new(&shape, s.u_c, s.theta_c))
        .collect();
    let hole_charts: Vec<Chart> = holes
        .iter()
        .map(|h| Chart::new(&shape, h.u_c, h.theta_c))
        .collect();
    let parts = Parts {
        shape: &shape,
        stumps: &stumps,
        stump_charts: &stump_charts,
        holes: &holes,
        hole_charts: &hole_charts,
    };
    let (layout, layout_iterations) = fit_layout(&parts, opts.target_faces)?;
    let mut built = build(&parts, &layout);

    let normals = vertex_normals(&built.clean_points, &built.clean_faces);
    let mut raw_points: Vec<Point3> = built
        .raw_to_clean
        .iter()
        .map(|&c| built.clean_points[c])
        .collect();
    let raw_normals: Vec<Point3> = built.raw_to_clean.iter().map(|&c| normals[c]).collect();
    let noise_mm = displace_along_normals(
        &mut raw_points,
        &raw_normals,
        opts.noise_mm,
        &mut ChaCha8Rng::seed_from_u64(noise_seed),
    );
    let n_faces = built.raw_faces.len();
    let n_vertices = raw_points.len();
    let mesh = Mesh::new(raw_points, std::mem::take(&mut built.raw_faces)).map_err(|_| {
        SynthError::Layout {
            what: "the assembled mesh did not validate",
        }
    })?;
    let clean =
        Mesh::new(built.clean_points, built.clean_faces).map_err(|_| SynthError::Layout {
            what: "the clean mesh did not validate",
        })?;
    let report = SynthReport {
        spacing_mm: layout.h,
        n_rings: layout.grid.n_s,
        n_around: layout.grid.n_theta,
        layout_iterations,
        target_faces: opts.target_faces,
        n_faces,
        n_vertices,
        face_count_error: n_faces as f64 / opts.target_faces as f64 - 1.0,
    };
    let truth = SynthTruth {
        centerline: centerline_samples(&shape),
        shape,
        clean,
        raw_to_clean: built.raw_to_clean,
        noise_mm,
        end_loops: built.end_loops,
        stumps: built.stumps,
        holes: built.holes,
    };
    Ok(SynthAorta {
        mesh,
        truth,
        report,
    })
}

/// The inputs of a layout that do not depend on the grid spacing.
struct Parts<'a> {
    shape: &'a TubeShape,
    stumps: &'a [StumpSpec],
    stump_charts: &'a [Chart],
    holes: &'a [HoleSpec],
    hole_charts: &'a [Chart],
}

/// The wall grid at one spacing and the footprints on it.
struct Layout {
    h: f64,
    grid: WallGrid,
    stump_fps: Vec<Footprint>,
    hole_fps: Vec<Footprint>,
    /// Raw face count this layout will produce.
    n_faces: usize,
}

fn layout(parts: &Parts, h: f64) -> Result<Layout, SynthError> {
    let grid = WallGrid::for_spacing(parts.shape, h);
    let stump_fps = parts
        .stumps
        .iter()
        .zip(parts.stump_charts)
        .map(|(s, c)| digitize(&grid, parts.shape, c, s.footprint_radius(h), true))
        .collect::<Result<Vec<_>, _>>()?;
    let hole_fps = parts
        .holes
        .iter()
        .zip(parts.hole_charts)
        .map(|(hole, c)| digitize(&grid, parts.shape, c, hole.radius_mm, false))
        .collect::<Result<Vec<_>, _>>()?;
    // Footprints sharing even one vertex would pinch it: insist they are apart.
    let mut owner = vec![usize::MAX; grid.n_vertices()];
    for (k, fp) in stump_fps.iter().chain(&hole_fps).enumerate() {
        for &q in &fp.quads {
            let (i, j) = grid.quad_ij(q);
            for v in grid.quad_corners(i, j) {
                if owner[v] != usize::MAX && owner[v] != k {
                    return Err(SynthError::Layout {
                        what: "two footprints touch",
                    });
                }
                owner[v] = k;
            }
        }
    }
    let removed: usize = stump_fps
        .iter()
        .chain(&hole_fps)
        .map(|fp| fp.quads.len())
        .sum();
    let stump_faces: usize = parts
        .stumps
        .iter()
        .zip(&stump_fps)
        .map(|(s, fp)| s.n_faces(h, fp.boundary.len()))
        .sum();
    Ok(Layout {
        h,
        grid,
        stump_fps,
        hole_fps,
        n_faces: 2 * grid.n_quads() - 2 * removed + stump_faces,
    })
}

/// Finds the grid spacing whose raw face count is nearest `target` (secant steps on
/// `faces ∝ h⁻²`); returns the layout and the passes used.
fn fit_layout(parts: &Parts, target: usize) -> Result<(Layout, usize), SynthError> {
    let shape = parts.shape;
    let length = shape.distal_cut.offset_mm - shape.root_cut.offset_mm;
    let area = std::f64::consts::TAU * shape.radius_mid_mm * 1.05 * length;
    let mut h = (2.0 * area / target as f64).sqrt();
    let mut best: Option<Layout> = None;
    let mut passes = 0;
    for _ in 0..MAX_LAYOUT_PASSES {
        passes += 1;
        let l = layout(parts, h)?;
        let ratio = l.n_faces as f64 / target as f64;
        h *= ratio.sqrt();
        let better = best
            .as_ref()
            .is_none_or(|b| (ratio - 1.0).abs() < (b.n_faces as f64 / target as f64 - 1.0).abs());
        if better {
            best = Some(l);
        }
        if (ratio - 1.0).abs() < GOOD_ENOUGH {
            break;
        }
    }
    let best = best.expect("at least one pass ran");
    if (best.n_faces as f64 / target as f64 - 1.0).abs() > TOLERANCE {
        return Err(SynthError::Layout {
            what: "no grid spacing met the face count within 5 %",
        });
    }
    Ok((best, passes))
}

/// The assembled case before noise.
struct Built {
    clean_points: Vec<Point3>,
    clean_faces: Vec<Face>,
    raw_faces: Vec<Face>,
    raw_to_clean: Vec<usize>,
    end_loops: [Vec<usize>; 2],
    stumps: Vec<StumpTruth>,
    holes: Vec<HoleTruth>,
}

/// Which part of the case a wall quad belongs to.
#[derive(Clone, Copy, PartialEq)]
enum Owner {
    Wall,
    Stump,
    Hole,
}

fn build(parts: &Parts, layout: &Layout) -> Built {
    let (shape, grid, h) = (parts.shape, &layout.grid, layout.h);
    let mut points: Vec<Point3> = Vec::with_capacity(grid.n_vertices() + 2048);
    for i in 0..grid.n_s {
        for j in 0..grid.n_theta {
            let (u, t) = grid.param(shape, i as f64, j as f64);
            points.push(shape.point(u, t));
        }
    }
    let mut owner = vec![Owner::Wall; grid.n_quads()];
    for fp in &layout.stump_fps {
        for &q in &fp.quads {
            owner[q] = Owner::Stump;
        }
    }
    for fp in &layout.hole_fps {
        for &q in &fp.quads {
            owner[q] = Owner::Hole;
        }
    }
    let mut faces: Vec<Face> = Vec::with_capacity(layout.n_faces + 4096);
    let mut in_hole: Vec<bool> = Vec::with_capacity(layout.n_faces + 4096);
    for (q, &o) in owner.iter().enumerate() {
        if o == Owner::Stump {
            continue;
        }
        let (i, j) = grid.quad_ij(q);
        for f in grid.quad_triangles(i, j, &points) {
            faces.push(f);
            in_hole.push(o == Owner::Hole);
        }
    }
    let mut stump_loops = Vec::with_capacity(parts.stumps.len());
    let mut stump_axes = Vec::with_capacity(parts.stumps.len());
    for ((spec, chart), fp) in parts
        .stumps
        .iter()
        .zip(parts.stump_charts)
        .zip(&layout.stump_fps)
    {
        let before = faces.len();
        let b = stump::build(spec, shape, chart, h, &fp.boundary, &mut points, &mut faces);
        in_hole.resize(in_hole.len() + faces.len() - before, false);
        stump_loops.push(b.end_loop);
        stump_axes.push(b.axis);
    }

    // Clean mesh: drop the vertices inside stump footprints; raw: also the hole faces.
    let (build_to_clean, clean_points) = compact(&points, faces.iter());
    let clean_faces: Vec<Face> = faces.iter().map(|f| f.map(|v| build_to_clean[v])).collect();
    let raw_clean_faces: Vec<Face> = clean_faces
        .iter()
        .zip(&in_hole)
        .filter(|&(_, &hole)| !hole)
        .map(|(f, _)| *f)
        .collect();
    let (clean_to_raw, _) = compact(&clean_points, raw_clean_faces.iter());
    let raw_faces: Vec<Face> = raw_clean_faces
        .iter()
        .map(|f| f.map(|v| clean_to_raw[v]))
        .collect();
    let mut raw_to_clean = vec![0; raw_faces.iter().flatten().max().map_or(0, |&m| m + 1)];
    for (c, &r) in clean_to_raw.iter().enumerate() {
        if r != usize::MAX {
            raw_to_clean[r] = c;
        }
    }
    let to_raw = |v: usize| clean_to_raw[build_to_clean[v]];
    let root: Vec<usize> = (0..grid.n_theta)
        .map(|j| to_raw(grid.vertex(0, j)))
        .collect();
    let distal: Vec<usize> = (0..grid.n_theta)
        .rev()
        .map(|j| to_raw(grid.vertex(grid.n_s - 1, j)))
        .collect();
    let stumps = parts
        .stumps
        .iter()
        .zip(parts.stump_charts)
        .zip(stump_loops.into_iter().zip(stump_axes))
        .map(|((spec, chart), (end_loop, axis))| StumpTruth {
            sinus: spec.sinus,
            base_center: chart.center,
            axis,
            radius_mm: spec.radius_mm,
            length_mm: spec.length_mm,
            footprint_radius_mm: spec.footprint_radius(h),
            end_loop: end_loop.into_iter().map(to_raw).collect(),
        })
        .collect();
    let holes = parts
        .holes
        .iter()
        .zip(parts.hole_charts)
        .zip(&layout.hole_fps)
        .map(|((spec, chart), fp)| HoleTruth {
            center: chart.center,
            radius_mm: spec.radius_mm,
            boundary: fp.boundary.iter().map(|&v| to_raw(v)).collect(),
        })
        .collect();
    Built {
        clean_points,
        clean_faces,
        raw_faces,
        raw_to_clean,
        end_loops: [root, distal],
        stumps,
        holes,
    }
}

/// Keeps the points some face uses, in their order: the old-to-new map (`usize::MAX` for dropped
/// points) and the kept points.
fn compact<'a>(
    points: &[Point3],
    faces: impl Iterator<Item = &'a Face>,
) -> (Vec<usize>, Vec<Point3>) {
    let mut used = vec![false; points.len()];
    for f in faces {
        for &v in f {
            used[v] = true;
        }
    }
    let mut map = vec![usize::MAX; points.len()];
    let mut kept = Vec::with_capacity(points.len());
    for (v, &u) in used.iter().enumerate() {
        if u {
            map[v] = kept.len();
            kept.push(points[v]);
        }
    }
    (map, kept)
}

/// Centerline every 0.5 mm from below the lowest root point to past the highest distal point.
fn centerline_samples(shape: &TubeShape) -> Vec<CenterlineSample> {
    let (u_lo, u_hi) = (shape.root_cut.u_bounds().0, shape.distal_cut.u_bounds().1);
    let n = ((u_hi - u_lo) / 0.5).ceil() as usize + 1;
    (0..n)
        .map(|k| {
            let u = u_lo + 0.5 * k as f64;
            let max_radius_mm = (0..180)
                .map(|a| shape.radius(u, std::f64::consts::TAU * a as f64 / 180.0))
                .fold(0.0, f64::max);
            CenterlineSample {
                u_mm: u,
                point: shape.centerline(u),
                tangent: shape.frame(u)[0],
                base_radius_mm: shape.base_radius(u),
                max_radius_mm,
            }
        })
        .collect()
}
