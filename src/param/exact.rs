//! The exact cut (`ParamOptions::exact_cut`): the seed as a point of the surface, not the vertex
//! it snaps to, and the sampling grid's u = 0 line moved, row by row, off the generatrix's
//! vertices onto the seed itself and the loops' points nearest to it (linear in v between them).
//! A shape's landmarks then stay at the same place round the tube however it was meshed (a voxel
//! surface and a mesh of one solid), instead of turning by up to half an edge with the seed's
//! vertex.
//!
//! (A shift onto the meridian through the seed, where the plane through the chord of the axis
//! and the seed crosses the wall, was tried and dropped: on a bent tube that plane leaves the
//! side by an angle that grows with the bend, so it twisted each shape's landmarks by its own
//! curvature, and a synthetic leave-one-out fit got three times worse; BENCHMARKS.md, issue 16.)

use super::{ParamError, SeedRule, seed_vertex};
use crate::mesh::align::EndAnchors;
use crate::mesh::closest::MeshLocator;
use crate::mesh::geodesic::{Ends, Generatrix, GeodesicError, generatrix_guided};
use crate::mesh::{Mesh, Point3, Topology, vec3};

/// Rows of the shift table: the shift at v = k / (ROWS - 1), interpolated between.
const ROWS: usize = 101;
/// Shifts beyond this (in u) mean the seed point is far from its vertex: no shift then.
const MAX_SHIFT: f64 = 0.1;

/// Where the grid's cut lies in the parametrization, in u (fractions of the way round): row `v`
/// samples at u + [`CutShift::at`]`(v)`, wrapped round the tube.
#[derive(Debug, Clone, PartialEq)]
pub struct CutShift {
    /// The shift at v = k / (rows.len() - 1).
    pub rows: Vec<f64>,
    /// The seed's v.
    pub seed_v: f64,
}

/// What the report says of a [`CutShift`]: its value on the bottom loop, at the seed, on the top
/// loop and its largest magnitude (u).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CutShiftSummary {
    pub bottom: f64,
    pub seed: f64,
    pub top: f64,
    pub largest: f64,
}

impl CutShift {
    /// The shift of row `v` (linear between the table's rows).
    pub fn at(&self, v: f64) -> f64 {
        let n = self.rows.len();
        if n == 1 {
            return self.rows[0];
        }
        let x = v.clamp(0.0, 1.0) * (n - 1) as f64;
        let k = (x.floor() as usize).min(n - 2);
        let t = x - k as f64;
        self.rows[k] * (1.0 - t) + self.rows[k + 1] * t
    }

    /// `(u, v)` moved by its row's shift, wrapped round the tube into [0, 1].
    pub fn apply(&self, [u, v]: [f64; 2]) -> [f64; 2] {
        [wrap(u + self.at(v)), v]
    }

    pub fn summary(&self) -> CutShiftSummary {
        CutShiftSummary {
            bottom: self.rows[0],
            seed: self.at(self.seed_v),
            top: self.rows[self.rows.len() - 1],
            largest: self.rows.iter().fold(0.0, |m, x| m.max(x.abs())),
        }
    }
}

fn wrap(u: f64) -> f64 {
    let w = if u < 0.0 {
        u + 1.0
    } else if u > 1.0 {
        u - 1.0
    } else {
        u
    };
    w.clamp(0.0, 1.0)
}

/// The seed as a point of the surface and the tube vertex nearest to it: a vertex rule's vertex;
/// a point rule's nearest surface point; for `mid_side`, where the ray from the middle of the
/// axis towards the side leaves the tube, in the plane halfway between the loops (their
/// centroids as curves, so the meshing of the ends does not move it). `None` when that ray
/// misses (then the vertex rule applies).
pub(super) fn exact_seed(
    mesh: &Mesh,
    topo: &Topology,
    locator: &MeshLocator,
    bottom: &[usize],
    top: &[usize],
    rule: &SeedRule,
) -> Result<Option<(usize, Point3)>, ParamError> {
    let p = mesh.vertices();
    let nearest_vertex = |x: Point3| {
        seed_vertex(mesh, topo, bottom, top, &SeedRule::Point { point: x })
            .expect("the point rule always finds a vertex")
    };
    match *rule {
        SeedRule::Vertex { .. } => {
            let v = seed_vertex(mesh, topo, bottom, top, rule)?;
            Ok(Some((v, p[v])))
        }
        SeedRule::Point { point } => {
            let a = locator.closest(point).point;
            Ok(Some((nearest_vertex(a), a)))
        }
        SeedRule::MidSide { side } => {
            let ends = EndAnchors::from_loops_as_curves(mesh, bottom, top);
            let axis = vec3::sub(ends.top, ends.bottom);
            let len = vec3::norm(axis);
            if !(len > 0.0) {
                return Ok(None);
            }
            let d = vec3::scale(axis, 1.0 / len);
            let side_perp = vec3::sub(side, vec3::scale(d, vec3::dot(side, d)));
            if vec3::norm(side_perp) == 0.0 {
                return Err(ParamError::ZeroDirection);
            }
            let dir = vec3::normalize(side_perp);
            let mid = vec3::scale(vec3::add(ends.bottom, ends.top), 0.5);
            Ok(ray_exit(mesh, mid, dir).map(|a| (nearest_vertex(a), a)))
        }
    }
}

/// The farthest point where the ray `origin + t dir` (t > 0) crosses a face of `mesh`: where it
/// leaves the tube (Moller-Trumbore per face; a 10,000-face tube takes well under a millisecond).
fn ray_exit(mesh: &Mesh, origin: Point3, dir: Point3) -> Option<Point3> {
    let p = mesh.vertices();
    let mut best: Option<f64> = None;
    for f in mesh.faces() {
        let (a, b, c) = (p[f[0]], p[f[1]], p[f[2]]);
        let (e1, e2) = (vec3::sub(b, a), vec3::sub(c, a));
        let h = vec3::cross(dir, e2);
        let det = vec3::dot(e1, h);
        if det.abs() < 1e-12 {
            continue;
        }
        let s = vec3::sub(origin, a);
        let bu = vec3::dot(s, h) / det;
        if !(0.0..=1.0).contains(&bu) {
            continue;
        }
        let q = vec3::cross(s, e1);
        let bv = vec3::dot(dir, q) / det;
        if bv < 0.0 || bu + bv > 1.0 {
            continue;
        }
        let t = vec3::dot(e2, q) / det;
        if t > 0.0 && best.is_none_or(|x| t > x) {
            best = Some(t);
        }
    }
    best.map(|t| vec3::add(origin, vec3::scale(dir, t)))
}

/// Where the point of loop `lp` (a vertex cycle, `lp[0]` first) nearest to `x` lies along it:
/// the arc length from `lp[0]` in the loop's order as a fraction of its length, in (-1/2, 1/2].
fn loop_offset(p: &[Point3], lp: &[usize], x: Point3) -> f64 {
    loop_nearest(p, lp, x).1
}

/// The point of loop `lp` nearest to `x`, and [`loop_offset`]'s fraction for it.
fn loop_nearest(p: &[Point3], lp: &[usize], x: Point3) -> (Point3, f64) {
    let n = lp.len();
    let mut total = 0.0;
    let mut best = (f64::INFINITY, 0.0);
    let mut point = p[lp[0]];
    for k in 0..n {
        let (a, b) = (p[lp[k]], p[lp[(k + 1) % n]]);
        let e = vec3::sub(b, a);
        let l = vec3::norm(e);
        let t = if l > 0.0 {
            (vec3::dot(vec3::sub(x, a), e) / (l * l)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = vec3::add(a, vec3::scale(e, t));
        let d = vec3::dist(q, x);
        if d < best.0 {
            best = (d, total + t * l);
            point = q;
        }
        total += l;
    }
    if !(total > 0.0) {
        return (point, 0.0);
    }
    let f = best.1 / total;
    (point, if f > 0.5 { f - 1.0 } else { f })
}

/// How strongly the exact cut's edge path keeps to the straightened generatrix: a vertex one
/// mean edge off it makes its edges cost `1 + GUIDE_WEIGHT` times their length.
const GUIDE_WEIGHT: f64 = 4.0;

/// The exact cut's generatrix ([`guided_cut`]) and the tube it cuts.
pub(super) struct GuidedCut {
    pub generatrix: Generatrix,
    /// The tube with the generatrix's inner vertices moved onto the geodesic ([`onto_guide`]).
    pub tube: Mesh,
    /// The mean distance (mm) of the generatrix's vertices from the geodesic: as `first` was
    /// traced, and as traced again near it (before the move).
    pub to_geodesic_mm: [f64; 2],
}

/// The edge path `first` (traced through the seed vertex nearest to `a`, ends nearest to `a`)
/// straightened into a geodesic ([`straightened`]), traced again near it (vertex penalties
/// `GUIDE_WEIGHT (d / mean edge)^2`) and its vertices moved onto it, so that the cut neither
/// wanders nor zigzags with the meshing.
pub(super) fn guided_cut(
    tube: &Mesh,
    topo: &Topology,
    locator: &MeshLocator,
    bottom: &[usize],
    top: &[usize],
    first: &Generatrix,
    a: Point3,
) -> Result<GuidedCut, GeodesicError> {
    let guide = straightened(tube, locator, bottom, top, first, a);
    let h = crate::mesh::trim::mean_edge_length(tube);
    let penalty = guide_penalty(tube, &guide, h, GUIDE_WEIGHT);
    let generatrix = generatrix_guided(
        tube,
        topo,
        bottom,
        top,
        first.seed(),
        Ends::NearestTo(a),
        Some(&penalty),
    )?;
    let to_geodesic_mm = [
        path_distance(tube, &first.path, &guide),
        path_distance(tube, &generatrix.path, &guide),
    ];
    let moved = onto_guide(tube, topo, &generatrix.path, &guide);
    Ok(GuidedCut {
        tube: tube.with_vertices(moved).expect("moved along the surface"),
        generatrix,
        to_geodesic_mm,
    })
}

/// The mean distance of the vertices of `path` from the polyline `guide`, mm.
fn path_distance(tube: &Mesh, path: &[usize], guide: &[Point3]) -> f64 {
    let p = tube.vertices();
    let total: f64 = path.iter().map(|&v| polyline_distance(guide, p[v])).sum();
    total / path.len().max(1) as f64
}

/// Points per mm that the straightened generatrix ends with (about 0.5 mm apart).
const GUIDE_DENSITY: f64 = 2.0;
/// Relaxation sweeps per resolution level, at most; a level stops earlier once no point moves
/// by more than `GUIDE_TOLERANCE` (mm).
const GUIDE_SWEEPS: usize = 400;
const GUIDE_TOLERANCE: f64 = 1e-5;

/// The generatrix straightened into a geodesic of the surface, off the edges: from the bottom
/// loop's point nearest to the seed point `a`, through `a`, to the top loop's nearest point.
///
/// The edge path of `generatrix` wanders: many edge paths are nearly as short as the shortest,
/// so on two meshings of one surface the paths lie up to a few edges apart between their ends
/// (2-8 degrees round a 15 mm aorta in the image-vs-mesh cohort of issue 16), and the landmarks
/// turn with them. A geodesic depends on the surface alone. Each half (loop point to `a`) is
/// relaxed by curve shortening on the surface, every point moved to the surface point nearest to
/// the midpoint of its neighbours (Jacobi sweeps, ends fixed), from 5 points up, the point count
/// doubled per level until about `GUIDE_DENSITY` points per mm. On a smooth tube this converges
/// to the locally shortest curve through the ends, with its points evenly spaced. (Written here:
/// exact polyhedral geodesics, e.g. MMP or path flipping, are in no crate of ours, and the
/// landmarks need the curve only to well under an edge.)
fn straightened(
    tube: &Mesh,
    locator: &MeshLocator,
    bottom: &[usize],
    top: &[usize],
    generatrix: &Generatrix,
    a: Point3,
) -> Vec<Point3> {
    let p = tube.vertices();
    let path: Vec<Point3> = generatrix.path.iter().map(|&v| p[v]).collect();
    let k = generatrix.seed_index;
    let b = loop_nearest(p, bottom, a).0;
    let c = loop_nearest(p, top, a).0;
    // Bottom half from the loop point to a, then a to the top loop point.
    let mut lower: Vec<Point3> = vec![b];
    lower.extend_from_slice(&path[1..k.max(1).min(path.len())]);
    lower.push(a);
    let mut upper: Vec<Point3> = vec![a];
    if k + 1 < path.len() {
        upper.extend_from_slice(&path[k + 1..path.len() - 1]);
    }
    upper.push(c);
    let mut out = relax(locator, &lower);
    out.pop();
    out.extend(relax(locator, &upper));
    out
}

/// One half of [`straightened`]: `pts` from end to end (ends kept).
fn relax(locator: &MeshLocator, pts: &[Point3]) -> Vec<Point3> {
    let length: f64 = pts.windows(2).map(|w| vec3::dist(w[0], w[1])).sum();
    if pts.len() < 2 || !(length > 0.0) {
        return pts.to_vec();
    }
    let target = ((length * GUIDE_DENSITY).ceil() as usize).max(2);
    let mut n = 5;
    let mut x = resample(pts, n);
    loop {
        for _ in 0..GUIDE_SWEEPS {
            let next: Vec<Point3> = (0..n)
                .map(|i| {
                    if i == 0 || i == n - 1 {
                        x[i]
                    } else {
                        locator
                            .closest(vec3::scale(vec3::add(x[i - 1], x[i + 1]), 0.5))
                            .point
                    }
                })
                .collect();
            let moved = x
                .iter()
                .zip(&next)
                .fold(0.0f64, |m, (a, b)| m.max(vec3::dist(*a, *b)));
            x = next;
            if moved < GUIDE_TOLERANCE {
                break;
            }
        }
        if n >= target {
            return x;
        }
        n = 2 * n - 1;
        x = resample(&x, n);
    }
}

/// `n` points evenly spaced by arc length along the polyline `pts` (its ends included).
fn resample(pts: &[Point3], n: usize) -> Vec<Point3> {
    let cum: Vec<f64> = std::iter::once(0.0)
        .chain(pts.windows(2).scan(0.0, |s, w| {
            *s += vec3::dist(w[0], w[1]);
            Some(*s)
        }))
        .collect();
    let total = *cum.last().expect("at least one point");
    let mut seg = 0;
    (0..n)
        .map(|i| {
            let s = total * i as f64 / (n - 1) as f64;
            while seg + 2 < cum.len() && cum[seg + 1] < s {
                seg += 1;
            }
            let span = cum[seg + 1] - cum[seg];
            let t = if span > 0.0 {
                ((s - cum[seg]) / span).clamp(0.0, 1.0)
            } else {
                0.0
            };
            vec3::add(pts[seg], vec3::scale(vec3::sub(pts[seg + 1], pts[seg]), t))
        })
        .collect()
}

/// How far each vertex lies from the polyline `guide`, in units of `scale`, squared and
/// times `weight`: the penalties ([`crate::mesh::geodesic::generatrix_guided`]) that keep the
/// generatrix's edge path near the guide.
fn guide_penalty(tube: &Mesh, guide: &[Point3], scale: f64, weight: f64) -> Vec<f64> {
    tube.vertices()
        .iter()
        .map(|&x| {
            let d = polyline_distance(guide, x);
            weight * (d / scale).powi(2)
        })
        .collect()
}

/// The generatrix's vertices moved onto the straightened generatrix `guide` (each to its
/// nearest point of it), but for its two loop vertices: the tube then has a smooth cut. Even kept
/// near the geodesic, an edge path zigzags by up to half an edge round it, and the embedding
/// reads the zigzag as the edge of the square: next to the cut the parameters crowd by 2-6
/// degrees round the tube, by as much as the meshing zigzags (issue 16's voxel surfaces against
/// meshes). A move that would turn one of the vertex's faces by more than `MAX_TURN` (against
/// its normal before) is halved, up to four times, or not made. Returns every vertex's position,
/// moved or not.
fn onto_guide(tube: &Mesh, topo: &Topology, path: &[usize], guide: &[Point3]) -> Vec<Point3> {
    let mut p = tube.vertices().to_vec();
    let faces = tube.faces();
    let normal = |p: &[Point3], f: usize| {
        let f = faces[f];
        vec3::normalize(vec3::triangle_normal(p[f[0]], p[f[1]], p[f[2]]))
    };
    let inner = path.len().saturating_sub(2);
    for &v in path.iter().skip(1).take(inner) {
        let x = p[v];
        let target = polyline_nearest(guide, x);
        let before: Vec<Point3> = topo
            .vertex_faces(v)
            .iter()
            .map(|&f| normal(&p, f))
            .collect();
        let mut step = vec3::sub(target, x);
        for _ in 0..5 {
            p[v] = vec3::add(x, step);
            let ok = topo
                .vertex_faces(v)
                .iter()
                .zip(&before)
                .all(|(&f, n0)| vec3::dot(normal(&p, f), *n0) >= MAX_TURN.cos());
            if ok {
                break;
            }
            step = vec3::scale(step, 0.5);
            p[v] = x;
        }
    }
    p
}

/// Largest turn of a face's normal that [`onto_guide`] allows, radians (60 degrees).
const MAX_TURN: f64 = std::f64::consts::FRAC_PI_3;

/// The point of the polyline `pts` nearest to `x`.
fn polyline_nearest(pts: &[Point3], x: Point3) -> Point3 {
    if pts.len() == 1 {
        return pts[0];
    }
    pts.windows(2)
        .map(|w| closest_point_on_segment(x, w[0], w[1]))
        .min_by(|a, b| vec3::dist(*a, x).total_cmp(&vec3::dist(*b, x)))
        .expect("two points at least")
}

/// The point of segment `a b` nearest to `x`.
fn closest_point_on_segment(x: Point3, a: Point3, b: Point3) -> Point3 {
    let e = vec3::sub(b, a);
    let l2 = vec3::dot(e, e);
    if !(l2 > 0.0) {
        return a;
    }
    let t = (vec3::dot(vec3::sub(x, a), e) / l2).clamp(0.0, 1.0);
    vec3::add(a, vec3::scale(e, t))
}

/// Distance from `x` to the polyline `pts`.
fn polyline_distance(pts: &[Point3], x: Point3) -> f64 {
    if pts.len() == 1 {
        return vec3::dist(pts[0], x);
    }
    pts.windows(2)
        .map(|w| vec3::dist(closest_point_on_segment(x, w[0], w[1]), x))
        .fold(f64::INFINITY, f64::min)
}

/// The shift putting the grid's cut through the seed point `a` and the loops' points nearest to
/// it, linear in v between them. `bottom` starts at B and runs with u increasing, `top` starts at C and runs with u
/// decreasing (as `Parametrization` keeps them); `disk` and `uv` are the cut mesh and its
/// parameters. `None` when the seed cannot be placed in the parametrization or a shift would be
/// larger than `MAX_SHIFT`.
pub(super) fn cut_shift(
    tube: &Mesh,
    bottom: &[usize],
    top: &[usize],
    disk: &Mesh,
    uv: &[[f64; 2]],
    a: Point3,
) -> Option<CutShift> {
    let p = tube.vertices();
    if disk.n_faces() == 0 || bottom.is_empty() || top.is_empty() {
        return None;
    }
    // The seed's parameters: barycentric in the cut-mesh face nearest to it.
    let c = MeshLocator::new(disk).closest(a);
    let f = disk.faces()[c.face];
    let seed_uv = [0, 1].map(|k| (0..3).map(|i| c.bary[i] * uv[f[i]][k]).sum::<f64>());
    let seed_u = if seed_uv[0] > 0.5 {
        seed_uv[0] - 1.0
    } else {
        seed_uv[0]
    };
    let seed_v = seed_uv[1];
    let b = loop_offset(p, bottom, a);
    let t = -loop_offset(p, top, a);
    let linear: Vec<f64> = (0..ROWS)
        .map(|k| {
            let v = k as f64 / (ROWS - 1) as f64;
            if seed_v > 0.0 && v <= seed_v {
                b + (seed_u - b) * v / seed_v
            } else if seed_v < 1.0 {
                seed_u + (t - seed_u) * ((v - seed_v) / (1.0 - seed_v)).clamp(0.0, 1.0)
            } else {
                t
            }
        })
        .collect();
    if linear.iter().any(|x| x.abs() > MAX_SHIFT) {
        return None;
    }
    Some(CutShift {
        rows: linear,
        seed_v,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shift_interpolates_its_rows_and_wraps_round_the_tube() {
        let s = CutShift {
            rows: vec![0.02, -0.01, 0.04],
            seed_v: 0.5,
        };
        assert!((s.at(0.0) - 0.02).abs() < 1e-15);
        assert!((s.at(0.25) - 0.005).abs() < 1e-15);
        assert!((s.at(1.0) - 0.04).abs() < 1e-15);
        assert_eq!(s.apply([0.99, 1.0]), [0.99 + 0.04 - 1.0, 1.0]);
        let [u, _] = s.apply([0.0, 0.5]);
        assert!((u - 0.99).abs() < 1e-12);
        let sum = s.summary();
        assert_eq!((sum.bottom, sum.top, sum.largest), (0.02, 0.04, 0.04));
    }

    #[test]
    fn loop_offsets_are_signed_arc_length_fractions() {
        // A square loop of side 1 (length 4): the point nearest to x lies 0.5 along the first
        // edge (+1/8), or 0.5 back along the last (-1/8).
        let p = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
        ];
        let lp = [0, 1, 2, 3];
        assert!((loop_offset(&p, &lp, [0.5, -1.0, 0.0]) - 0.125).abs() < 1e-15);
        assert!((loop_offset(&p, &lp, [-1.0, 0.5, 0.0]) + 0.125).abs() < 1e-15);
    }
}
