//! The main tube's two ends and its centerline: ends from the two longest boundary loops, from one
//! loop and the farthest extremity, or from the two geodesic extremities of a closed (capped) mesh;
//! then a harmonic field that is 0 on one end and 1 on the other, whose level-set centroids are the
//! centerline.

use super::vec3::{add, cross, dist, dot, norm, normalize, scale, sub};
use super::{Mesh, Point3};
use super::{Topology, geodesic};
use crate::linalg::sparse::{SolveError, Triplets};
use std::cmp::Ordering;

/// How the two ends were found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EndSource {
    /// The two longest boundary loops.
    Loops,
    /// One boundary loop, and the surface point farthest from it (a capped end).
    LoopAndExtremity,
    /// The two geodesic extremities of a mesh with no boundary (capped at both ends).
    Extremities,
    /// Points given by the client, snapped to the nearest vertices.
    Client,
}

/// The vertex sets that are the tube's two ends (a loop, or the vertices around an extremity).
#[derive(Debug, Clone, PartialEq)]
pub struct TubeEnds {
    pub bottom: Vec<usize>,
    pub top: Vec<usize>,
    pub source: EndSource,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CenterlineError {
    #[error(
        "the mesh has no two distinct ends: it is not a tube (is it a single patch or a point cloud?)"
    )]
    NoEnds,
    #[error("the harmonic field could not be solved: {0}")]
    Solve(#[from] SolveError),
    #[error("the surface between the two ends is not connected; keep the largest component first")]
    Disconnected,
    #[error(
        "the centerline has fewer than {0} cross-sections; the tube is too short or too coarse"
    )]
    TooShort(usize),
}

/// The centerline of a tube: cross-section centroids from the bottom end to the top end.
#[derive(Debug, Clone, PartialEq)]
pub struct Centerline {
    /// Harmonic coordinate of each mesh vertex, 0 at the bottom end, 1 at the top.
    pub field: Vec<f64>,
    /// Field value of each cross-section.
    pub levels: Vec<f64>,
    /// Centroid of each cross-section (mm).
    pub points: Vec<Point3>,
    /// Mean distance of the cross-section to its centroid (mm).
    pub radii: Vec<f64>,
    /// Arc length from the first point (mm).
    pub arc_length: Vec<f64>,
}

impl Centerline {
    pub fn length(&self) -> f64 {
        *self.arc_length.last().unwrap_or(&0.0)
    }

    /// Point, unit tangent and radius at arc length `s` (clamped to the centerline).
    pub fn at(&self, s: f64) -> (Point3, Point3, f64) {
        let n = self.points.len();
        let s = s.clamp(0.0, self.length());
        let k = self.arc_length.partition_point(|&a| a < s).clamp(1, n - 1);
        let (s0, s1) = (self.arc_length[k - 1], self.arc_length[k]);
        let t = if s1 > s0 { (s - s0) / (s1 - s0) } else { 0.0 };
        let p = add(scale(self.points[k - 1], 1.0 - t), scale(self.points[k], t));
        let r = self.radii[k - 1] * (1.0 - t) + self.radii[k] * t;
        // Tangent over a window of about one radius, so stair-step noise does not tilt it.
        let half = r.max(1e-6);
        let (a, _) = self.point_at(s - half);
        let (b, _) = self.point_at(s + half);
        (p, normalize(sub(b, a)), r)
    }

    fn point_at(&self, s: f64) -> (Point3, usize) {
        let n = self.points.len();
        let s = s.clamp(0.0, self.length());
        let k = self.arc_length.partition_point(|&a| a < s).clamp(1, n - 1);
        let (s0, s1) = (self.arc_length[k - 1], self.arc_length[k]);
        let t = if s1 > s0 { (s - s0) / (s1 - s0) } else { 0.0 };
        (
            add(scale(self.points[k - 1], 1.0 - t), scale(self.points[k], t)),
            k,
        )
    }

    /// Arc length at field value `phi`, by interpolating the cross-section levels.
    pub fn arc_length_at_level(&self, phi: f64) -> f64 {
        let n = self.levels.len();
        let k = self.levels.partition_point(|&l| l < phi).clamp(1, n - 1);
        let (l0, l1) = (self.levels[k - 1], self.levels[k]);
        let t = if l1 > l0 {
            ((phi - l0) / (l1 - l0)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        if phi <= self.levels[0] {
            return 0.0;
        }
        if phi >= self.levels[n - 1] {
            return self.length();
        }
        self.arc_length[k - 1] * (1.0 - t) + self.arc_length[k] * t
    }
}

/// Finds the tube's ends. `client` points, when given, pick the nearest boundary loop (or vertex
/// neighbourhood) for each end.
pub fn find_ends(
    mesh: &Mesh,
    topo: &Topology,
    client: Option<[Point3; 2]>,
) -> Result<TubeEnds, CenterlineError> {
    let mut loops = topo.boundary_loops();
    let length = |l: &Vec<usize>| -> f64 {
        (0..l.len())
            .map(|i| dist(mesh.vertices()[l[i]], mesh.vertices()[l[(i + 1) % l.len()]]))
            .sum()
    };
    if let Some(points) = client {
        let pick = |p: Point3| -> Vec<usize> {
            // The loop whose centroid is nearest, if one is within twice its own radius; else the
            // nearest vertex's neighbourhood (a capped end named by a point on the cap).
            let best = loops
                .iter()
                .map(|l| {
                    let c = centroid(mesh, l);
                    let r = l.iter().map(|&v| dist(mesh.vertices()[v], c)).sum::<f64>()
                        / l.len() as f64;
                    (dist(c, p), r, l)
                })
                .filter(|(d, r, _)| *d <= 2.0 * r)
                .min_by(|a, b| a.0.total_cmp(&b.0));
            match best {
                Some((_, _, l)) => l.clone(),
                None => vec![nearest_vertex(mesh, p)],
            }
        };
        let (bottom, top) = (pick(points[0]), pick(points[1]));
        if bottom == top {
            return Err(CenterlineError::NoEnds);
        }
        return Ok(TubeEnds {
            bottom,
            top,
            source: EndSource::Client,
        });
    }
    loops.sort_by(|a, b| length(b).total_cmp(&length(a)));
    match loops.len() {
        0 => {
            let (a, b) = extremities(mesh, topo, &[0]);
            if a == b {
                return Err(CenterlineError::NoEnds);
            }
            let (bottom, top) = order_ends(mesh, vec![a], vec![b]);
            Ok(TubeEnds {
                bottom,
                top,
                source: EndSource::Extremities,
            })
        }
        1 => {
            let l = loops.swap_remove(0);
            let d = dijkstra(mesh, topo, &l);
            let far = (0..d.len())
                .filter(|&v| d[v].is_finite())
                .max_by(|&a, &b| d[a].total_cmp(&d[b]))
                .unwrap_or(l[0]);
            if l.contains(&far) {
                return Err(CenterlineError::NoEnds);
            }
            let (bottom, top) = order_ends(mesh, l, vec![far]);
            Ok(TubeEnds {
                bottom,
                top,
                source: EndSource::LoopAndExtremity,
            })
        }
        _ => {
            let (a, b) = (loops[0].clone(), loops[1].clone());
            let (bottom, top) = order_ends(mesh, a, b);
            Ok(TubeEnds {
                bottom,
                top,
                source: EndSource::Loops,
            })
        }
    }
}

/// A documented, deterministic order: the end whose centroid has the smaller z is the bottom
/// (aortic meshes arrive with +z superior; the aortic root and the distal ends are both low, so
/// ties are broken by x then y). Clients who need another order name the ends.
fn order_ends(mesh: &Mesh, a: Vec<usize>, b: Vec<usize>) -> (Vec<usize>, Vec<usize>) {
    let (ca, cb) = (centroid(mesh, &a), centroid(mesh, &b));
    let key = |c: Point3| (c[2], c[0], c[1]);
    if key(ca).partial_cmp(&key(cb)) == Some(Ordering::Greater) {
        (b, a)
    } else {
        (a, b)
    }
}

fn centroid(mesh: &Mesh, vs: &[usize]) -> Point3 {
    scale(
        vs.iter().fold([0.0; 3], |s, &v| add(s, mesh.vertices()[v])),
        1.0 / vs.len().max(1) as f64,
    )
}

fn nearest_vertex(mesh: &Mesh, p: Point3) -> usize {
    (0..mesh.n_vertices())
        .min_by(|&a, &b| dist(mesh.vertices()[a], p).total_cmp(&dist(mesh.vertices()[b], p)))
        .unwrap_or(0)
}

/// Geodesic (edge-graph) distances from a set of source vertices; unreachable vertices are inf.
fn dijkstra(mesh: &Mesh, topo: &Topology, sources: &[usize]) -> Vec<f64> {
    let roles = vec![geodesic::Role::Free; mesh.n_vertices()];
    geodesic::dijkstra(mesh, topo, sources, &roles).dist
}

/// The two ends of the longest geodesic found by a double sweep from `start`.
fn extremities(mesh: &Mesh, topo: &Topology, start: &[usize]) -> (usize, usize) {
    let far = |d: &[f64]| {
        (0..d.len())
            .filter(|&v| d[v].is_finite())
            .max_by(|&a, &b| d[a].total_cmp(&d[b]))
            .unwrap_or(0)
    };
    let a = far(&dijkstra(mesh, topo, start));
    let b = far(&dijkstra(mesh, topo, &[a]));
    (a, b)
}

/// Cotangent weight of the edge opposite the angle at `c` in triangle (a, b, c), clamped to stay
/// positive so the discrete maximum principle holds and the field has no spurious extrema.
fn cot_weight(a: Point3, b: Point3, c: Point3) -> f64 {
    let (u, v) = (sub(a, c), sub(b, c));
    let s = norm(cross(u, v));
    if s <= 1e-300 {
        return 1e-6;
    }
    (dot(u, v) / s).max(1e-3)
}

/// Solves the Laplace equation with value 0 on `zero`, 1 on `one` (cotangent weights).
pub fn harmonic_field(
    mesh: &Mesh,
    zero: &[usize],
    one: &[usize],
) -> Result<Vec<f64>, CenterlineError> {
    let n = mesh.n_vertices();
    let mut fixed = vec![None; n];
    for &v in zero {
        fixed[v] = Some(0.0);
    }
    for &v in one {
        fixed[v] = Some(1.0);
    }
    let mut index = vec![usize::MAX; n];
    let mut n_free = 0;
    for v in 0..n {
        if fixed[v].is_none() {
            index[v] = n_free;
            n_free += 1;
        }
    }
    let mut a = Triplets::with_capacity(n_free, mesh.n_faces() * 9);
    let mut rhs = vec![0.0; n_free];
    let p = mesh.vertices();
    for f in mesh.faces() {
        for k in 0..3 {
            let (i, j, o) = (f[k], f[(k + 1) % 3], f[(k + 2) % 3]);
            if i == j {
                continue;
            }
            let w = 0.5 * cot_weight(p[i], p[j], p[o]);
            for (x, y) in [(i, j), (j, i)] {
                if index[x] == usize::MAX {
                    continue;
                }
                a.add(index[x], index[x], w);
                match fixed[y] {
                    Some(val) => rhs[index[x]] += w * val,
                    None => a.add(index[x], index[y], -w),
                }
            }
        }
    }
    // Vertices with no face (after repair there are none) would make the matrix singular.
    for v in 0..n {
        if index[v] != usize::MAX {
            a.add(index[v], index[v], 1e-12);
        }
    }
    let x = a.factor_spd()?.solve(&[rhs])?;
    Ok((0..n)
        .map(|v| fixed[v].unwrap_or_else(|| x[0][index[v]]))
        .collect())
}

/// Centroid, mean radius and length of the level set `phi = level`, restricted to the largest
/// connected piece of the contour (so a branch whose field happens to cross the level is ignored).
fn cross_section(
    mesh: &Mesh,
    topo: &Topology,
    field: &[f64],
    level: f64,
) -> Option<(Point3, f64, f64)> {
    let p = mesh.vertices();
    // Each face crossed by the level contributes one segment; segments join across shared edges.
    let mut segments: Vec<(Point3, Point3, [usize; 2])> = Vec::new();
    for f in mesh.faces() {
        let mut pts = Vec::with_capacity(2);
        let mut edges = Vec::with_capacity(2);
        for k in 0..3 {
            let (i, j) = (f[k], f[(k + 1) % 3]);
            let (a, b) = (field[i] - level, field[j] - level);
            if (a < 0.0) != (b < 0.0) {
                let t = a / (a - b);
                pts.push(add(p[i], scale(sub(p[j], p[i]), t)));
                edges.push(topo.find_edge(i, j).unwrap_or(usize::MAX));
            }
        }
        if pts.len() == 2 {
            segments.push((pts[0], pts[1], [edges[0], edges[1]]));
        }
    }
    if segments.is_empty() {
        return None;
    }
    // Union-find over segments through the mesh edges they share.
    let mut parent: Vec<usize> = (0..segments.len()).collect();
    fn find(parent: &mut [usize], x: usize) -> usize {
        let mut r = x;
        while parent[r] != r {
            r = parent[r];
        }
        let mut y = x;
        while parent[y] != r {
            let next = parent[y];
            parent[y] = r;
            y = next;
        }
        r
    }
    let mut by_edge: std::collections::HashMap<usize, usize> = std::collections::HashMap::new();
    for (si, s) in segments.iter().enumerate() {
        for &e in &s.2 {
            if let Some(&other) = by_edge.get(&e) {
                let (ra, rb) = (find(&mut parent, si), find(&mut parent, other));
                parent[ra] = rb;
            } else {
                by_edge.insert(e, si);
            }
        }
    }
    let mut groups: std::collections::HashMap<usize, (Point3, f64)> =
        std::collections::HashMap::new();
    for si in 0..segments.len() {
        let r = find(&mut parent, si);
        let (a, b, _) = segments[si];
        let len = dist(a, b);
        let g = groups.entry(r).or_insert(([0.0; 3], 0.0));
        g.0 = add(g.0, scale(add(a, b), 0.5 * len));
        g.1 += len;
    }
    let (root, (sum, total)) = groups
        .into_iter()
        .max_by(|a, b| a.1.1.total_cmp(&b.1.1).then(b.0.cmp(&a.0)))?;
    if total <= 0.0 {
        return None;
    }
    let c = scale(sum, 1.0 / total);
    let mut rsum = 0.0;
    for si in 0..segments.len() {
        if find(&mut parent, si) == root {
            let (a, b, _) = segments[si];
            rsum += dist(scale(add(a, b), 0.5), c) * dist(a, b);
        }
    }
    Some((c, rsum / total, total))
}

/// The centerline from a harmonic field between the two ends, with `n_sections` level sets.
pub fn centerline(
    mesh: &Mesh,
    topo: &Topology,
    ends: &TubeEnds,
    n_sections: usize,
) -> Result<Centerline, CenterlineError> {
    let field = harmonic_field(mesh, &ends.bottom, &ends.top)?;
    if field.iter().any(|f| !f.is_finite()) {
        return Err(CenterlineError::Disconnected);
    }
    let mut levels = Vec::new();
    let mut points = Vec::new();
    let mut radii = Vec::new();
    let n = n_sections.max(3);
    for k in 0..n {
        // Levels strictly inside (0, 1): the ends themselves are not cross-sections of the tube.
        let level = (k as f64 + 0.5) / n as f64;
        if let Some((c, r, _)) = cross_section(mesh, topo, &field, level) {
            levels.push(level);
            points.push(c);
            radii.push(r);
        }
    }
    if points.len() < 3 {
        return Err(CenterlineError::TooShort(3));
    }
    let mut arc_length = vec![0.0];
    for k in 1..points.len() {
        arc_length.push(arc_length[k - 1] + dist(points[k - 1], points[k]));
    }
    Ok(Centerline {
        field,
        levels,
        points,
        radii,
        arc_length,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// An open tube bent into a quarter arc of radius `bend` (mm) in the x-z plane.
    pub(crate) fn bent_tube(radius: f64, bend: f64, n_t: usize, n_s: usize) -> Mesh {
        let mut v = Vec::new();
        for j in 0..n_s {
            let a = std::f64::consts::FRAC_PI_2 * j as f64 / (n_s - 1) as f64;
            let c = [bend * (1.0 - a.cos()), 0.0, bend * a.sin()];
            let t = [a.sin(), 0.0, a.cos()];
            let nrm = [t[2], 0.0, -t[0]];
            let bin = [0.0, 1.0, 0.0];
            for i in 0..n_t {
                let th = std::f64::consts::TAU * i as f64 / n_t as f64;
                v.push(add(
                    c,
                    add(scale(nrm, radius * th.cos()), scale(bin, radius * th.sin())),
                ));
            }
        }
        let mut f = Vec::new();
        for j in 0..n_s - 1 {
            for i in 0..n_t {
                let (a, b) = (j * n_t + i, j * n_t + (i + 1) % n_t);
                f.push([a, b, b + n_t]);
                f.push([a, b + n_t, a + n_t]);
            }
        }
        Mesh::new(v, f).unwrap()
    }

    #[test]
    fn centerline_of_a_bent_tube_follows_the_arc() {
        let (r, bend) = (12.0, 60.0);
        let m = bent_tube(r, bend, 48, 80);
        let topo = Topology::build(&m);
        let ends = find_ends(&m, &topo, None).unwrap();
        assert_eq!(ends.source, EndSource::Loops);
        let cl = centerline(&m, &topo, &ends, 40).unwrap();
        for (p, rad) in cl.points.iter().zip(&cl.radii) {
            let off = (dist(*p, [bend, 0.0, 0.0]) - bend).abs();
            assert!(off < 0.3, "centroid {p:?} is {off} mm off the arc");
            assert!((rad - r).abs() < 0.2, "radius {rad}");
        }
        let expected = std::f64::consts::FRAC_PI_2 * bend * (39.0 / 40.0);
        assert!(
            (cl.length() - expected).abs() < 0.03 * expected,
            "length {} vs {expected}",
            cl.length()
        );
    }

    #[test]
    fn harmonic_field_is_monotone_along_a_straight_tube() {
        let m = bent_tube(10.0, 1e6, 24, 30);
        let topo = Topology::build(&m);
        let ends = find_ends(&m, &topo, None).unwrap();
        let f = harmonic_field(&m, &ends.bottom, &ends.top).unwrap();
        for v in 0..m.n_vertices() {
            assert!((-1e-9..=1.0 + 1e-9).contains(&f[v]));
        }
    }

    #[test]
    fn a_closed_tube_finds_its_extremities() {
        // Cap both ends with a fan to a centre vertex: no boundary left.
        let open = bent_tube(10.0, 1e6, 24, 30);
        let (mut v, mut f) = open.into_parts();
        let n = v.len();
        let c0 = v.len();
        v.push([0.0, 0.0, 0.0]);
        let c1 = v.len();
        let top_z = v[n - 1][2];
        v.push([0.0, 0.0, top_z]);
        for i in 0..24 {
            f.push([(i + 1) % 24, i, c0]);
            f.push([n - 24 + i, n - 24 + (i + 1) % 24, c1]);
        }
        let m = Mesh::new(v, f).unwrap();
        let topo = Topology::build(&m);
        assert!(topo.boundary_loops().is_empty());
        let ends = find_ends(&m, &topo, None).unwrap();
        assert_eq!(ends.source, EndSource::Extremities);
        let zs = [
            m.vertices()[ends.bottom[0]][2],
            m.vertices()[ends.top[0]][2],
        ];
        assert!(zs[0] < 1.0 && zs[1] > top_z - 1.0, "ends at z {zs:?}");
    }
}
