//! Which type a hole is (paper 3.1.1), by the protrusion rule: grow geodesic fronts from the
//! loop and measure how far they travel before the surface opens out onto the main wall.
//!
//! The rule. Let `r = sqrt(|A| / pi)` be the loop's radius, `A` its vector area, and `P(d)` the
//! length of the iso-line at geodesic distance `d` from the loop. On a wall around a hole the front
//! opens out at once (`P(d) ~ 2 pi (r + d)`); along a protruding tube it keeps the tube's girth
//! until it reaches the wall the tube stands on. The *rejoin distance* `h` is the first `d` with
//! `P(d) >= beta * min(2 pi r, min_{d' < d} P(d'))` (the front has widened by `beta` over its
//! narrowest point, or over the loop's own girth). The hole is type 2 (a stump or attached branch) when `h / r >= tau`, otherwise type 1.
//! On a plane `h / r ~ beta - 1` (0.5 with the default `beta = 1.5`); a tube of length `s` gives
//! `h / r ~ s / r + beta - 1`, so the default `tau = 1` calls a tube a stump once it protrudes
//! by half its radius. The measure is intrinsic (geodesic lengths only), so a cylinder's wall
//! behaves exactly like a plane. For a stump, `h` is also where it is cut off (see `stump.rs`).

use crate::mesh::geodesic::{Fronts, Role, dijkstra};
use crate::mesh::topology::Topology;
use crate::mesh::vec3::{add, cross, dist, norm, scale, sub};
use crate::mesh::{Face, Mesh, Point3};

/// Type 1 (direct filling) or type 2 (stump removal, then filling), paper 3.1.1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HoleKind {
    /// Type 1: small hole with mild curvature around it; triangulate, refine, fair.
    Direct,
    /// Type 2: the loop ends a protruding tube (cut-off artery, branch stub or whole branch);
    /// remove the tube down to where it meets the wall, then fill the larger hole.
    Stump,
}

/// The measured quantity of the protrusion rule for one loop, with its thresholds.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Protrusion {
    /// Loop radius `r = sqrt(|vector area| / pi)`, mm.
    pub radius: f64,
    /// Loop length, mm.
    pub loop_length: f64,
    /// Rejoin distance `h`, mm: geodesic distance from the loop at which the front has widened
    /// by `beta` over its narrowest point.
    pub rejoin_distance: f64,
    /// Narrowest front length `min P(d)`, mm (about the girth of a stump's tube).
    pub narrowest_front: f64,
    /// `h / r`, the measured quantity compared with `tau`.
    pub ratio: f64,
    /// Whether the front widened within the searched distance; if not, `h` is that distance.
    pub rejoined: bool,
    /// For a stump, where it is cut off, mm from the loop: where the front has widened by
    /// `cut_beta` (0 for type 1).
    pub cut_distance: f64,
    /// Thresholds used: widening factor `beta` and stump threshold `tau` on `h / r`.
    pub beta: f64,
    pub tau: f64,
    pub kind: HoleKind,
}

/// Parameters of the rule (defaults `beta = 1.5`, `tau = 1.0`, search to 60 loop radii).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ProtrusionRule {
    pub beta: f64,
    pub tau: f64,
    /// Widening factor at which a stump is cut off (at least `beta`; default 2: past the
    /// junction's fillet, about one stump radius onto the wall).
    pub cut_beta: f64,
    /// How far to follow the front, in loop radii (a whole attached branch can be long).
    pub max_radii: f64,
}

impl Default for ProtrusionRule {
    fn default() -> Self {
        Self {
            beta: 1.5,
            tau: 1.0,
            cut_beta: 2.0,
            max_radii: 60.0,
        }
    }
}

/// Front levels per loop radius: fine enough to see a short stump, cheap enough for any mesh.
const LEVELS_PER_RADIUS: f64 = 16.0;

/// Measures the protrusion of `loop_vertices` (an ordered boundary loop) and classifies it.
/// Also returns the geodesic distance (mm) of every vertex from the loop, finite as far as the
/// fronts were followed (past the rejoin level, and for a stump its cut level).
pub fn classify_loop(
    mesh: &Mesh,
    topo: &Topology,
    loop_vertices: &[usize],
    rule: &ProtrusionRule,
) -> (Protrusion, Vec<f64>) {
    classify_loop_within(mesh, topo, loop_vertices, rule, None)
}

/// `classify_loop` with the vertices flagged in `blocked` taken out of the surface (the fronts
/// never enter them), for a loop that is not yet a boundary: the rim of a cap still in place.
/// The fronts are followed until the rule is decided (at most `rule.max_radii` loop radii); the
/// returned distances are finite only that far.
pub fn classify_loop_within(
    mesh: &Mesh,
    topo: &Topology,
    loop_vertices: &[usize],
    rule: &ProtrusionRule,
    blocked: Option<&[bool]>,
) -> (Protrusion, Vec<f64>) {
    let vertices = mesh.vertices();
    let pts: Vec<Point3> = loop_vertices.iter().map(|&v| vertices[v]).collect();
    let radius = (norm(vector_area(&pts)) / std::f64::consts::PI).sqrt();
    let loop_length: f64 = (0..pts.len())
        .map(|k| dist(pts[k], pts[(k + 1) % pts.len()]))
        .sum();
    // A degenerate (flat, zero-area) loop still has a size: fall back to its length.
    let radius = radius.max(loop_length / (2.0 * std::f64::consts::PI) * 1e-3);
    let step = radius / LEVELS_PER_RADIUS;
    let n_levels = (rule.max_radii * LEVELS_PER_RADIUS).ceil() as usize;
    let roles: Vec<Role> = match blocked {
        Some(b) => b
            .iter()
            .map(|&x| if x { Role::Blocked } else { Role::Free })
            .collect(),
        None => vec![Role::Free; mesh.n_vertices()],
    };
    // Past the last level by two loop radii (more than an edge of the loop), so every face the
    // last level crosses has all its distances.
    let limit = n_levels as f64 * step + 2.0 * radius;
    let mut fronts = Fronts::new(mesh, topo, loop_vertices, &roles);
    let levels = Levels {
        radius,
        step,
        n_levels,
        limit,
    };
    let (h, rejoined, narrowest, cut_widening) =
        follow_fronts(vertices, topo, &mut fronts, &levels, rule);
    let phi: Vec<f64> = (0..mesh.n_vertices())
        .map(|v| {
            if fronts.is_settled(v) {
                fronts.dist()[v]
            } else {
                f64::INFINITY
            }
        })
        .collect();
    let ratio = h / radius;
    let kind = if ratio >= rule.tau {
        HoleKind::Stump
    } else {
        HoleKind::Direct
    };
    // The cut goes a little past the rejoin level, so the fillet where the tube flares into the
    // wall goes with the stump and the seam lies on the wall itself.
    let cut_distance = match kind {
        HoleKind::Stump => cut_widening.unwrap_or(h),
        HoleKind::Direct => 0.0,
    };
    (
        Protrusion {
            radius,
            loop_length,
            rejoin_distance: h,
            narrowest_front: if narrowest.is_finite() {
                narrowest
            } else {
                0.0
            },
            ratio,
            rejoined,
            cut_distance,
            beta: rule.beta,
            tau: rule.tau,
            kind,
        },
        phi,
    )
}

/// The level spacing of one loop's fronts: loop radius, level step (mm), the levels followed at
/// most, and the search limit past the last one (mm).
struct Levels {
    radius: f64,
    step: f64,
    n_levels: usize,
    limit: f64,
}

/// Follows the fronts band by band (first two loop radii, then twice as far each time) until
/// the rule is decided: the rejoin level and, past `tau`, the cut level. Returns the rejoin
/// distance `h` (mm; how far the fronts reached when they never widened), whether they
/// widened, the narrowest front before that, and the cut level (`None` when not found).
///
/// The result is the one of a single search to `limit`: a level is read only when no face
/// crossing it can still have a corner outside the band (a face's corners differ in distance by
/// at most the longest edge the search has crossed), and its length sums the same faces in the
/// same (face) order. A hole is usually decided within the first band, a stump a few bands on,
/// instead of a search over the whole mesh for each loop.
fn follow_fronts(
    vertices: &[Point3],
    topo: &Topology,
    fronts: &mut Fronts<'_>,
    levels: &Levels,
    rule: &ProtrusionRule,
) -> (f64, bool, f64, Option<f64>) {
    let Levels {
        radius,
        step,
        n_levels,
        limit,
    } = *levels;
    let faces = topo.faces();
    // Faces whose corners are all settled, in face order when read.
    let mut complete: Vec<usize> = Vec::new();
    let mut listed = vec![false; faces.len()];
    let mut read = 0;
    let mut band = (2.0 * LEVELS_PER_RADIUS) as usize;
    loop {
        let last = band >= n_levels || !(step > 0.0 && step.is_finite());
        let band_limit = if last {
            limit
        } else {
            (band as f64 * step + 2.0 * radius).min(limit)
        };
        fronts.grow_to(band_limit);
        for &v in &fronts.settled()[read..] {
            for &f in topo.vertex_faces(v) {
                if !listed[f] && faces[f].iter().all(|&w| fronts.is_settled(w)) {
                    listed[f] = true;
                    complete.push(f);
                }
            }
        }
        read = fronts.settled().len();
        complete.sort_unstable();
        let trusted = if last {
            n_levels
        } else {
            let reach = band_limit - fronts.longest_edge() * (1.0 + 1e-12) - 1e-9;
            ((reach / step).floor().max(0.0) as usize).min(n_levels)
        };
        let mut perimeter = vec![0.0; trusted + 1];
        for &f in &complete {
            add_front_lengths(&mut perimeter, vertices, &faces[f], fronts.dist(), step);
        }
        match widening_in(&perimeter, step, radius, rule.beta) {
            Widening::Found(h, narrowest) => {
                if h / radius < rule.tau {
                    return (h, true, narrowest, None);
                }
                match widening_in(&perimeter, step, radius, rule.cut_beta.max(rule.beta)) {
                    Widening::Found(cut, _) => return (h, true, narrowest, Some(cut)),
                    Widening::Ended(_) => return (h, true, narrowest, None),
                    Widening::Open(_) if last => return (h, true, narrowest, None),
                    Widening::Open(_) => {}
                }
            }
            Widening::Ended(narrowest) | Widening::Open(narrowest) if last => {
                let reached = perimeter
                    .iter()
                    .rposition(|&p| p > 0.0)
                    .map_or(0.0, |k| k as f64 * step);
                return (reached, false, narrowest, None);
            }
            // How far the fronts reach is read off the whole search.
            Widening::Ended(_) => {
                band = n_levels;
                continue;
            }
            Widening::Open(_) => {}
        }
        band = band.saturating_mul(2);
    }
}

/// Where the widening test stands on the levels read so far.
enum Widening {
    /// Reached at this distance (mm), after this narrowest front (mm).
    Found(f64, f64),
    /// The surface ended (an empty level) before the front widened.
    Ended(f64),
    /// Not reached on these levels.
    Open(f64),
}

/// The first distance (mm, interpolated between levels) at which the front length reaches
/// `beta` times the narrowest front so far (floored by the loop girth `2 pi r`), and that
/// narrowest length; or the surface ending first, or neither within `perimeter`.
fn widening_in(perimeter: &[f64], step: f64, radius: f64, beta: f64) -> Widening {
    let mut narrowest = f64::INFINITY;
    for k in 1..perimeter.len() {
        let p = perimeter[k];
        if p <= 0.0 {
            // The surface ended before the front widened (a tube with nothing beyond).
            return Widening::Ended(narrowest);
        }
        // The widening is measured against the narrowest front, floored by the loop's own
        // girth 2 pi r: a jagged loop (a hole cut through triangles) starts with a long front
        // that shortens as it smooths out, which would otherwise hide the wall's widening.
        let target = beta * narrowest.min(std::f64::consts::TAU * radius);
        if p >= target {
            let prev = perimeter[k - 1];
            let t = if p > prev {
                ((target - prev) / (p - prev)).clamp(0.0, 1.0)
            } else {
                1.0
            };
            return Widening::Found(((k - 1) as f64 + t) * step, narrowest);
        }
        narrowest = narrowest.min(p);
    }
    Widening::Open(narrowest)
}

/// Vector area of a closed polygon, mm^2 (its length is the area of a planar polygon).
pub fn vector_area(pts: &[Point3]) -> Point3 {
    let n = pts.len();
    let c = scale(pts.iter().fold([0.0; 3], |a, &p| add(a, p)), 1.0 / n as f64);
    let mut a = [0.0; 3];
    for k in 0..n {
        a = add(a, cross(sub(pts[k], c), sub(pts[(k + 1) % n], c)));
    }
    scale(a, 0.5)
}

/// Length of the iso-line `phi = k * step` for k = 0..=n_levels, mm, with `phi` linear on
/// each face.
pub(crate) fn front_lengths(
    vertices: &[Point3],
    faces: &[Face],
    phi: &[f64],
    step: f64,
    n_levels: usize,
) -> Vec<f64> {
    let mut out = vec![0.0; n_levels + 1];
    for f in faces {
        add_front_lengths(&mut out, vertices, f, phi, step);
    }
    out
}

/// Adds face `f`'s pieces of the iso-lines `phi = k * step`, `k < out.len()`, to `out` (mm); a
/// face with a corner the fronts did not reach adds nothing.
fn add_front_lengths(out: &mut [f64], vertices: &[Point3], f: &Face, phi: &[f64], step: f64) {
    let n_levels = out.len() - 1;
    let d = f.map(|v| phi[v]);
    if !d.iter().all(|x| x.is_finite()) {
        return;
    }
    let lo = d.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = d.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let k0 = (lo / step).floor() as usize + 1;
    let k1 = ((hi / step).floor() as usize + 1).min(n_levels + 1);
    for (k, slot) in out.iter_mut().enumerate().take(k1).skip(k0) {
        let level = k as f64 * step;
        if level <= lo || level > hi {
            continue;
        }
        // Vertices at or above the level count as above, so a level through vertices (or
        // along an edge) is counted once, by the face below it. The level crosses exactly two
        // edges of the face.
        let mut pts = [[0.0; 3]; 2];
        let mut n = 0;
        for e in 0..3 {
            let (a, b) = (e, (e + 1) % 3);
            if (d[a] < level) != (d[b] < level) && n < 2 {
                let t = (level - d[a]) / (d[b] - d[a]);
                let pa = vertices[f[a]];
                pts[n] = add(pa, scale(sub(vertices[f[b]], pa), t));
                n += 1;
            }
        }
        if n == 2 {
            *slot += dist(pts[0], pts[1]);
        }
    }
}

/// Shortest edge-path distance (mm) from any of `sources` to every vertex (the shared
/// Dijkstra); infinity where unreachable. Edge paths overestimate true geodesics by a few percent
/// on irregular meshes, which shifts `h` and the `r`-relative thresholds alike.
pub fn geodesic_distance(mesh: &Mesh, topo: &Topology, sources: &[usize]) -> Vec<f64> {
    let roles = vec![Role::Free; mesh.n_vertices()];
    dijkstra(mesh, topo, sources, &roles).dist
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::holes::testmesh;

    #[test]
    fn plane_hole_is_direct_and_matches_the_formula() {
        let (m, _) = testmesh::plane_with_hole(40, 1.0, 5.0);
        let topo = Topology::build(&m);
        let loops = topo.boundary_loops();
        let hole = loops.iter().min_by_key(|l| l.len()).unwrap();
        let (p, phi) = classify_loop(&m, &topo, hole, &ProtrusionRule::default());
        assert_eq!(p.kind, HoleKind::Direct, "{p:?}");
        assert!(p.rejoined);
        assert!((p.radius - 5.0).abs() < 0.6, "{p:?}");
        // On a plane h / r is about beta - 1, plus the front's start and edge-path excess.
        assert!(p.ratio > 0.3 && p.ratio < 0.8, "{p:?}");
        assert!(hole.iter().all(|&v| phi[v] == 0.0));
    }

    #[test]
    fn side_tube_is_a_stump_and_plain_side_hole_is_not() {
        let r_branch = 3.0;
        let length = 8.0;
        let (m, info) = testmesh::cylinder_with_side_tube(10.0, 60.0, r_branch, length);
        let topo = Topology::build(&m);
        let stump = &info.stump_loop;
        let (p, _) = classify_loop(&m, &topo, stump, &ProtrusionRule::default());
        assert_eq!(p.kind, HoleKind::Stump, "{p:?}");
        assert!(p.rejoined);
        // It rejoins after about the tube's length (from the wall) plus (beta - 1) r.
        assert!(
            p.rejoin_distance > length && p.rejoin_distance < length + 3.0 * r_branch,
            "{p:?}"
        );
        assert!(
            (p.narrowest_front - std::f64::consts::TAU * r_branch).abs() < 2.0,
            "{p:?}"
        );

        let (m, hole) = testmesh::cylinder_with_side_hole(10.0, 60.0, 3.0);
        let topo = Topology::build(&m);
        let (p, _) = classify_loop(&m, &topo, &hole, &ProtrusionRule::default());
        assert_eq!(p.kind, HoleKind::Direct, "{p:?}");
    }

    /// The rule read band by band gives, bit for bit, what one search over every level gives.
    #[test]
    fn fronts_followed_in_bands_give_the_whole_search_result() {
        let rule = ProtrusionRule::default();
        let (tube, info) = testmesh::cylinder_with_side_tube(10.0, 60.0, 3.0, 8.0);
        let (plane, _) = testmesh::plane_with_hole(40, 1.0, 5.0);
        let plane_loops = Topology::build(&plane).boundary_loops();
        let hole = plane_loops.iter().min_by_key(|l| l.len()).unwrap().clone();
        for (mesh, l, kind) in [
            (&tube, info.stump_loop.clone(), HoleKind::Stump),
            (&plane, hole, HoleKind::Direct),
        ] {
            let topo = Topology::build(mesh);
            let (p, _) = classify_loop(mesh, &topo, &l, &rule);
            assert_eq!(p.kind, kind, "{p:?}");
            let step = p.radius / LEVELS_PER_RADIUS;
            let n_levels = (rule.max_radii * LEVELS_PER_RADIUS).ceil() as usize;
            let limit = n_levels as f64 * step + 2.0 * p.radius;
            let roles = vec![Role::Free; mesh.n_vertices()];
            let mut phi =
                crate::mesh::geodesic::dijkstra_within(mesh, &topo, &l, &roles, limit).dist;
            for d in &mut phi {
                if *d > limit {
                    *d = f64::INFINITY;
                }
            }
            let perimeter = front_lengths(mesh.vertices(), topo.faces(), &phi, step, n_levels);
            let Widening::Found(h, narrowest) = widening_in(&perimeter, step, p.radius, rule.beta)
            else {
                panic!("the front widens on both meshes");
            };
            assert_eq!(p.rejoin_distance.to_bits(), h.to_bits(), "{p:?}");
            assert_eq!(p.narrowest_front.to_bits(), narrowest.to_bits(), "{p:?}");
            if kind == HoleKind::Stump {
                // Past the first band of two radii: the bands were really followed.
                assert!(p.cut_distance > 2.0 * p.radius, "{p:?}");
                let Widening::Found(cut, _) =
                    widening_in(&perimeter, step, p.radius, rule.cut_beta)
                else {
                    panic!("the stump's front widens onto the wall");
                };
                assert_eq!(p.cut_distance.to_bits(), cut.to_bits(), "{p:?}");
            }
        }
    }

    #[test]
    fn front_length_of_a_linear_field_is_the_strip_width() {
        // phi = x + 10 on a 20 x 20 mm grid: every iso-line is a straight segment 19 mm long.
        let (m, _) = testmesh::plane_with_hole(20, 1.0, 0.0);
        let phi: Vec<f64> = m.vertices().iter().map(|p| p[0] + 10.0).collect();
        let lengths = front_lengths(m.vertices(), m.faces(), &phi, 0.7, 25);
        for (k, &l) in lengths.iter().enumerate() {
            let level = k as f64 * 0.7;
            // Levels through grid vertices (x = -6.5 at level 3.5) count too.
            if level > 0.5 && level < 19.5 {
                assert!((l - 19.0).abs() < 1e-9, "level {level}: {l}");
            }
        }
        assert_eq!(lengths[0], 0.0);
    }
}
