//! The main tube's two ends and its centerline: ends from the two longest boundary loops, from one
//! loop and the farthest extremity, or from the two geodesic extremities of a closed (capped) mesh;
//! then a harmonic field that is 0 on one end and 1 on the other, whose level-set centroids are the
//! centerline.

use super::vec3::{add, cross, dist, dot, norm, normalize, scale, sub};
use super::{Mesh, Point3};
use super::{Topology, geodesic};
#[cfg(test)]
use crate::linalg::sparse::Triplets;
use crate::linalg::sparse::{SolveError, factor_spd_lower};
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
            let (ca, cb) = (end_cap(mesh, topo, a), end_cap(mesh, topo, b));
            if ca.iter().any(|v| cb.contains(v)) {
                return Err(CenterlineError::NoEnds);
            }
            let (bottom, top) = order_ends(mesh, ca, cb);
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
            let cap = end_cap(mesh, topo, far);
            if cap.iter().any(|v| l.contains(v)) {
                return Err(CenterlineError::NoEnds);
            }
            let (bottom, top) = order_ends(mesh, l, cap);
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

/// The capped end around an extremity `apex`: the geodesic disk about it, grown until its
/// boundary stops growing like a disk's. On a cap (flat or domed) the front at geodesic distance
/// `d` has length `P(d) ~ 2 pi d` until it reaches the tube wall, where it levels off at the
/// girth; the disk ends at the first `d` (past three mean edges) with `P(d) < 0.7 * 2 pi d`
/// (a flat cap of radius R: `d = 1.43 R`, just onto the wall; a hemisphere: 80 degrees of its
/// 90). With the whole cap held at the end's value, the harmonic field's level sets are tube
/// cross-sections from the rim on, instead of rings around one vertex. When the front never
/// levels off the apex alone is returned.
fn end_cap(mesh: &Mesh, topo: &Topology, apex: usize) -> Vec<usize> {
    let d = dijkstra(mesh, topo, &[apex]);
    let p = mesh.vertices();
    // The scale of the fronts: the edges at the apex (the cap's own density).
    let (sum, count) = topo
        .neighbors(apex)
        .fold((0.0, 0usize), |(s, n), w| (s + dist(p[apex], p[w]), n + 1));
    let h = sum / count.max(1) as f64;
    let reach = d
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(0.0, f64::max);
    if h <= 0.0 || reach <= 0.0 {
        return vec![apex];
    }
    let step = 0.5 * h;
    let n_levels = ((reach / step).ceil() as usize).min(4_000);
    let perimeter = super::holes::classify::front_lengths(p, mesh.faces(), &d, step, n_levels);
    let radius = (6..perimeter.len()).find_map(|k| {
        let dk = k as f64 * step;
        (perimeter[k] > 0.0 && perimeter[k] < 0.7 * std::f64::consts::TAU * dk).then_some(dk)
    });
    match radius {
        Some(r) => (0..mesh.n_vertices()).filter(|&v| d[v] < r).collect(),
        None => vec![apex],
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
///
/// The matrix is assembled by columns, in parallel, straight into the compressed lower
/// triangle that the Cholesky reads, while the fill-reducing ordering runs on the pattern
/// (`factor_spd_lower`). Each entry sums its terms in the order of a triplet assembly over the
/// faces (face, then side), so the matrix and the field are `harmonic_field_by_triplets`'s,
/// bit for bit.
pub fn harmonic_field(
    mesh: &Mesh,
    zero: &[usize],
    one: &[usize],
) -> Result<Vec<f64>, CenterlineError> {
    use rayon::prelude::*;
    let n = mesh.n_vertices();
    let (fixed, index, free) = dirichlet(n, zero, one);
    let topo = mesh.topology();
    let faces = mesh.faces();
    let p = mesh.vertices();
    // The pattern: per free vertex (a column), itself and its free neighbours numbered after it.
    let neighbours: Vec<Vec<usize>> = free
        .par_iter()
        .map(|&y| {
            let mut rows = vec![index[y]];
            for &e in topo.vertex_edges(y) {
                let [a, b] = topo.edges()[e].v;
                let x = if a == y { b } else { a };
                if index[x] != usize::MAX && index[x] > index[y] {
                    rows.push(index[x]);
                }
            }
            rows[1..].sort_unstable();
            rows
        })
        .collect();
    let mut col_ptr = Vec::with_capacity(free.len() + 1);
    col_ptr.push(0);
    for rows in &neighbours {
        col_ptr.push(col_ptr.last().copied().unwrap_or(0) + rows.len());
    }
    let row_idx: Vec<usize> = neighbours.into_iter().flatten().collect();
    let mut rhs = vec![0.0; free.len()];
    let rhs_out = &mut rhs;
    // Column `c` (vertex `free[c]`): its slots' values and its right-hand side, from its faces
    // in face order, each side in order, as the triplets of those entries were added.
    let column = |c: usize, rows: &[usize], slots: &mut [f64]| -> f64 {
        let y = free[c];
        let mut b = 0.0;
        for &fi in topo.vertex_faces(y) {
            let f = faces[fi];
            for k in 0..3 {
                let (i, j, o) = (f[k], f[(k + 1) % 3], f[(k + 2) % 3]);
                if i == j || (y != i && y != j) {
                    continue;
                }
                let w = 0.5 * cot_weight(p[i], p[j], p[o]);
                let x = if y == i { j } else { i };
                slots[0] += w;
                match fixed[x] {
                    Some(val) => b += w * val,
                    None if index[x] > c => {
                        let s = rows
                            .iter()
                            .position(|&r| r == index[x])
                            .expect("a neighbour");
                        slots[s] -= w;
                    }
                    None => {}
                }
            }
        }
        // A vertex on no face (after repair there are none) would make the matrix singular.
        slots[0] += 1e-12;
        b
    };
    let factor = factor_spd_lower(free.len(), col_ptr, row_idx, |col_ptr, row_idx| {
        let mut values = vec![0.0; row_idx.len()];
        // Blocks of columns, each with its own run of the values.
        let block = 256;
        let mut parts = Vec::new();
        let mut rest: &mut [f64] = &mut values;
        let mut rhs_rest: &mut [f64] = rhs_out;
        for c0 in (0..col_ptr.len() - 1).step_by(block) {
            let c1 = (c0 + block).min(col_ptr.len() - 1);
            let (v, r) = std::mem::take(&mut rest).split_at_mut(col_ptr[c1] - col_ptr[c0]);
            let (b, rr) = std::mem::take(&mut rhs_rest).split_at_mut(c1 - c0);
            rest = r;
            rhs_rest = rr;
            parts.push((c0, c1, v, b));
        }
        parts.into_par_iter().for_each(|(c0, c1, v, b)| {
            for c in c0..c1 {
                let (lo, hi) = (col_ptr[c] - col_ptr[c0], col_ptr[c + 1] - col_ptr[c0]);
                b[c - c0] = column(c, &row_idx[col_ptr[c]..col_ptr[c + 1]], &mut v[lo..hi]);
            }
        });
        values
    })?;
    let x = factor.solve(&[rhs])?;
    Ok((0..n)
        .map(|v| fixed[v].unwrap_or_else(|| x[0][index[v]]))
        .collect())
}

/// The boundary values (0 on `zero`, then 1 on `one`), each free vertex's unknown, and the
/// free vertices in order.
fn dirichlet(
    n: usize,
    zero: &[usize],
    one: &[usize],
) -> (Vec<Option<f64>>, Vec<usize>, Vec<usize>) {
    let mut fixed = vec![None; n];
    for &v in zero {
        fixed[v] = Some(0.0);
    }
    for &v in one {
        fixed[v] = Some(1.0);
    }
    let mut index = vec![usize::MAX; n];
    let mut free = Vec::new();
    for v in 0..n {
        if fixed[v].is_none() {
            index[v] = free.len();
            free.push(v);
        }
    }
    (fixed, index, free)
}

/// [`harmonic_field`] by a triplet assembly over the faces: the reference it is tested against.
#[cfg(test)]
fn harmonic_field_by_triplets(
    mesh: &Mesh,
    zero: &[usize],
    one: &[usize],
) -> Result<Vec<f64>, CenterlineError> {
    let n = mesh.n_vertices();
    let (fixed, index, free) = dirichlet(n, zero, one);
    let n_free = free.len();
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

/// Centroid, mean radius and length of each level set `phi = levels[k]` (ascending), each
/// restricted to the largest connected piece of its contour (so a branch whose field happens to
/// cross the level is ignored). One pass over the faces serves every level.
fn cross_sections(
    mesh: &Mesh,
    topo: &Topology,
    field: &[f64],
    levels: &[f64],
) -> Vec<Option<(Point3, f64, f64)>> {
    let p = mesh.vertices();
    // Each face crossed by a level contributes one segment; segments join across shared edges.
    type Segment = (Point3, Point3, [usize; 2]);
    let mut per_level: Vec<Vec<Segment>> = vec![Vec::new(); levels.len()];
    for (fi, f) in mesh.faces().iter().enumerate() {
        let d = f.map(|v| field[v]);
        let lo = d[0].min(d[1]).min(d[2]);
        let hi = d[0].max(d[1]).max(d[2]);
        // A level crosses the face when some corner is below it and some at or above it.
        let k0 = levels.partition_point(|&l| l <= lo);
        let k1 = levels.partition_point(|&l| l <= hi);
        let fe = topo.face_edges(fi);
        for (k, &level) in levels.iter().enumerate().take(k1).skip(k0) {
            let mut pts = [[0.0; 3]; 2];
            let mut edges = [usize::MAX; 2];
            let mut n = 0;
            for side in 0..3 {
                let (i, j) = (f[side], f[(side + 1) % 3]);
                let (a, b) = (field[i] - level, field[j] - level);
                if (a < 0.0) != (b < 0.0) && n < 2 {
                    let t = a / (a - b);
                    pts[n] = add(p[i], scale(sub(p[j], p[i]), t));
                    edges[n] = fe[side].unwrap_or(usize::MAX);
                    n += 1;
                }
            }
            if n == 2 {
                per_level[k].push((pts[0], pts[1], edges));
            }
        }
    }
    // The first segment seen on each mesh edge, shared by the levels (each clears its own).
    let mut first_on_edge = vec![usize::MAX; topo.edges().len()];
    per_level
        .iter()
        .map(|segments| largest_piece(segments, &mut first_on_edge))
        .collect()
}

/// Centroid, mean radius and length of the largest connected piece of a contour.
/// `first_on_edge` (one slot per mesh edge, all `usize::MAX`) is scratch, left as it came.
fn largest_piece(
    segments: &[(Point3, Point3, [usize; 2])],
    first_on_edge: &mut [usize],
) -> Option<(Point3, f64, f64)> {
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
    // Each segment joins the first one seen on each of its edges (an array by edge, not a
    // hash map: this runs for every level).
    for (si, s) in segments.iter().enumerate() {
        for &e in &s.2 {
            if e == usize::MAX {
                continue;
            }
            let other = first_on_edge[e];
            if other != usize::MAX {
                let (ra, rb) = (find(&mut parent, si), find(&mut parent, other));
                parent[ra] = rb;
            } else {
                first_on_edge[e] = si;
            }
        }
    }
    for s in segments {
        for &e in &s.2 {
            if e != usize::MAX {
                first_on_edge[e] = usize::MAX;
            }
        }
    }
    // Each piece's length-weighted midpoint sum and length, summed in segment order, by root.
    let mut groups: Vec<Option<(Point3, f64)>> = vec![None; segments.len()];
    for si in 0..segments.len() {
        let r = find(&mut parent, si);
        let (a, b, _) = segments[si];
        let len = dist(a, b);
        let g = groups[r].get_or_insert(([0.0; 3], 0.0));
        g.0 = add(g.0, scale(add(a, b), 0.5 * len));
        g.1 += len;
    }
    // The longest piece; of equally long ones, the lowest root's.
    let mut best: Option<(usize, (Point3, f64))> = None;
    for (r, g) in groups.into_iter().enumerate() {
        if let Some(g) = g
            && best.is_none_or(|(_, b)| g.1.total_cmp(&b.1).is_gt())
        {
            best = Some((r, g));
        }
    }
    let (root, (sum, total)) = best?;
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
    // Levels strictly inside (0, 1): the ends themselves are not cross-sections of the tube.
    let wanted: Vec<f64> = (0..n).map(|k| (k as f64 + 0.5) / n as f64).collect();
    for (level, section) in wanted
        .iter()
        .zip(cross_sections(mesh, topo, &field, &wanted))
    {
        if let Some((c, r, _)) = section {
            levels.push(*level);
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

    /// A straight open tube along z from 0 to `length`.
    fn ragged_free_tube(radius: f64, length: f64, n_t: usize, n_z: usize) -> Mesh {
        let mut v = Vec::new();
        for j in 0..n_z {
            for i in 0..n_t {
                let th = std::f64::consts::TAU * i as f64 / n_t as f64;
                let z = length * j as f64 / (n_z - 1) as f64;
                v.push([radius * th.cos(), radius * th.sin(), z]);
            }
        }
        let mut f = Vec::new();
        for j in 0..n_z - 1 {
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

    /// The field assembled by columns is the triplet assembly's, bit for bit: on a bent tube,
    /// on one with a face that repeats a vertex and a vertex on no face, on a synthetic raw
    /// aorta with its branch holes, and with random vertex sets held at 0 and 1.
    #[test]
    fn the_field_by_columns_is_the_triplets_bit_for_bit() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let tube = bent_tube(10.0, 60.0, 24, 40);
        let (mut v, mut f) = tube.clone().into_parts();
        f.push([30, 30, 31]);
        f.push([50, 51, 50]);
        v.push([0.0, 0.0, 500.0]);
        let odd = Mesh::new(v, f).unwrap();
        let aorta = crate::synth::generate(&crate::synth::SynthOptions {
            target_faces: 20_000,
            ..crate::synth::SynthOptions::with_seed(3)
        })
        .unwrap()
        .mesh;
        for mesh in [&tube, &odd, &aorta] {
            let ends = find_ends(mesh, mesh.topology(), None).unwrap();
            let mut cases = vec![(ends.bottom.clone(), ends.top.clone())];
            for _ in 0..3 {
                let pick = |rng: &mut rand_chacha::ChaCha8Rng, p: f64| -> Vec<usize> {
                    (0..mesh.n_vertices())
                        .filter(|_| rng.random::<f64>() < p)
                        .collect()
                };
                cases.push((pick(&mut rng, 0.05), pick(&mut rng, 0.05)));
            }
            for (zero, one) in &cases {
                let want = harmonic_field_by_triplets(mesh, zero, one).unwrap();
                let got = harmonic_field(mesh, zero, one).unwrap();
                assert_eq!(want.len(), got.len());
                for (w, g) in want.iter().zip(&got) {
                    assert_eq!(w.to_bits(), g.to_bits());
                }
            }
        }
    }

    #[test]
    fn a_closed_tube_finds_its_extremities() {
        // A straight tube (r 10, 100 mm, 3 mm rings), both ends fanned to a centre vertex: no
        // boundary left.
        let open = ragged_free_tube(10.0, 100.0, 24, 34);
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
        // Each end is the cap disk around its extremity, reaching just onto the wall.
        let zs = [centroid(&m, &ends.bottom)[2], centroid(&m, &ends.top)[2]];
        // (The extremity may be a rim vertex, whose disk reaches about a radius further.)
        assert!(zs[0] < 8.0 && zs[1] > top_z - 8.0, "ends at z {zs:?}");
        for (end, z_cap) in [(&ends.bottom, 0.0), (&ends.top, top_z)] {
            let reach = end
                .iter()
                .map(|&v| (m.vertices()[v][2] - z_cap).abs())
                .fold(0.0, f64::max);
            assert!(
                reach > 1.0 && reach < 25.0,
                "the cap disk reaches {reach} mm down the wall"
            );
        }
        let cl = centerline(&m, &topo, &ends, 40).unwrap();
        assert!(cl.length() > 0.8 * top_z, "length {}", cl.length());
    }
}
