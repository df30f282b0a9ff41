//! Shortest paths along mesh edges (Dijkstra, edge lengths in mm) and the generatrix: the simple
//! cut line of a tube from its bottom loop through a seed vertex A to its top loop (paper 3.2.2).

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use super::{Mesh, Point3, Topology, vec3};

/// How Dijkstra may use a vertex.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Reached and expanded.
    Free,
    /// Reached (gets a distance) but never expanded, so no path passes through it.
    Terminal,
    /// Never reached.
    Blocked,
}

/// Distances (mm along edges) and shortest-path predecessors from a set of sources.
#[derive(Debug, Clone)]
pub struct ShortestPaths {
    /// Per vertex; `f64::INFINITY` where unreachable.
    pub dist: Vec<f64>,
    /// Per vertex; `usize::MAX` for sources and unreachable vertices.
    pub pred: Vec<usize>,
}

impl ShortestPaths {
    /// The vertex path from the nearest source to `target` (source first), or `None` when
    /// `target` was not reached.
    pub fn path_to(&self, target: usize) -> Option<Vec<usize>> {
        if !self.dist.get(target)?.is_finite() {
            return None;
        }
        let mut path = vec![target];
        let mut v = target;
        while self.pred[v] != usize::MAX {
            v = self.pred[v];
            path.push(v);
        }
        path.reverse();
        Some(path)
    }
}

#[derive(PartialEq)]
struct Entry {
    dist: f64,
    vertex: usize,
}
impl Eq for Entry {}
impl Ord for Entry {
    // Min-heap on distance; ties broken by vertex index so results never depend on heap order.
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .dist
            .total_cmp(&self.dist)
            .then_with(|| other.vertex.cmp(&self.vertex))
    }
}
impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// Dijkstra on the edge graph with Euclidean edge lengths. Sources are always expanded, whatever
/// their role; `roles` has one entry per vertex.
pub fn dijkstra(mesh: &Mesh, topo: &Topology, sources: &[usize], roles: &[Role]) -> ShortestPaths {
    dijkstra_within(mesh, topo, sources, roles, f64::INFINITY)
}

/// `dijkstra`, stopping once the nearest unsettled vertex is farther than `limit` (mm): vertices
/// beyond it may keep a tentative (too large) distance or infinity.
pub fn dijkstra_within(
    mesh: &Mesh,
    topo: &Topology,
    sources: &[usize],
    roles: &[Role],
    limit: f64,
) -> ShortestPaths {
    let mut fronts = Fronts::new(mesh, topo, sources, roles);
    fronts.grow_to(limit);
    fronts.into_paths()
}

/// A Dijkstra search grown band by band: `grow_to(limit)` settles every vertex within `limit`
/// (mm), and a later call with a larger limit continues the same search, so the distances are
/// those of one `dijkstra_within` to the last limit. For rules that stop once they have seen
/// enough of the fronts (`holes::classify`).
pub struct Fronts<'a> {
    mesh: &'a Mesh,
    topo: &'a Topology,
    sources: &'a [usize],
    roles: &'a [Role],
    dist: Vec<f64>,
    pred: Vec<usize>,
    done: Vec<bool>,
    heap: BinaryHeap<Entry>,
    settled: Vec<usize>,
    longest_edge: f64,
    /// Per-vertex penalties: an edge (v, w) costs its length times 1 + (pen[v] + pen[w]) / 2.
    penalty: Option<&'a [f64]>,
}

impl<'a> Fronts<'a> {
    /// The search with only the sources queued (nothing settled yet).
    pub fn new(
        mesh: &'a Mesh,
        topo: &'a Topology,
        sources: &'a [usize],
        roles: &'a [Role],
    ) -> Self {
        let n = mesh.n_vertices();
        let mut dist = vec![f64::INFINITY; n];
        let mut heap = BinaryHeap::new();
        for &s in sources {
            if s < n {
                dist[s] = 0.0;
                heap.push(Entry {
                    dist: 0.0,
                    vertex: s,
                });
            }
        }
        Fronts {
            mesh,
            topo,
            sources,
            roles,
            dist,
            pred: vec![usize::MAX; n],
            done: vec![false; n],
            heap,
            settled: Vec::new(),
            longest_edge: 0.0,
            penalty: None,
        }
    }

    /// The search with every edge's length scaled by the mean of its ends' `1 + penalty`
    /// (one entry per vertex, non-negative): distances are then costs, not mm.
    pub fn with_penalty(
        mesh: &'a Mesh,
        topo: &'a Topology,
        sources: &'a [usize],
        roles: &'a [Role],
        penalty: &'a [f64],
    ) -> Self {
        Fronts {
            penalty: Some(penalty),
            ..Fronts::new(mesh, topo, sources, roles)
        }
    }

    /// Settles every vertex whose distance is at most `limit` (mm).
    pub fn grow_to(&mut self, limit: f64) {
        let p = self.mesh.vertices();
        // Peeked, not popped, at the limit: the queue stays whole for the next band.
        while let Some(top) = self.heap.peek() {
            if top.dist > limit {
                break;
            }
            let Entry { dist: d, vertex: v } = self.heap.pop().expect("peeked");
            if self.done[v] || d > self.dist[v] {
                continue;
            }
            self.done[v] = true;
            self.settled.push(v);
            if self.roles[v] != Role::Free && !self.sources.contains(&v) {
                continue;
            }
            for w in self.topo.neighbors(v) {
                if self.roles[w] == Role::Blocked || self.done[w] {
                    continue;
                }
                let len = vec3::dist(p[v], p[w]);
                self.longest_edge = self.longest_edge.max(len);
                let cost = match self.penalty {
                    Some(pen) => len * (1.0 + 0.5 * (pen[v] + pen[w])),
                    None => len,
                };
                let nd = d + cost;
                if nd < self.dist[w] {
                    self.dist[w] = nd;
                    self.pred[w] = v;
                    self.heap.push(Entry {
                        dist: nd,
                        vertex: w,
                    });
                }
            }
        }
    }

    /// Distances so far: exact for settled vertices, tentative or infinite for the others.
    pub fn dist(&self) -> &[f64] {
        &self.dist
    }

    /// Whether `v` is settled (its distance is final).
    pub fn is_settled(&self, v: usize) -> bool {
        self.done[v]
    }

    /// The settled vertices in the order they were settled (by distance).
    pub fn settled(&self) -> &[usize] {
        &self.settled
    }

    /// The longest edge from a settled vertex to an unsettled, unblocked neighbour when it was
    /// expanded, mm: no face with a corner settled below `d` has a reachable corner beyond
    /// `d + longest_edge()`.
    pub fn longest_edge(&self) -> f64 {
        self.longest_edge
    }

    pub fn into_paths(self) -> ShortestPaths {
        ShortestPaths {
            dist: self.dist,
            pred: self.pred,
        }
    }
}

/// Why no generatrix could be traced.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeodesicError {
    #[error("seed vertex {seed} is out of range: the mesh has {n_vertices} vertices")]
    SeedOutOfRange { seed: usize, n_vertices: usize },
    #[error("a boundary loop is empty; pass the two loops of the tube's open ends")]
    EmptyLoop,
    #[error("vertex {vertex} lies on both the bottom and the top loop; the tube is pinched")]
    LoopsShareVertex { vertex: usize },
    #[error(
        "no edge path from seed vertex {seed} to the {end} loop that keeps the cut simple; \
         is the seed on the tube's main component, away from other holes?"
    )]
    Unreachable { seed: usize, end: &'static str },
}

/// A cut line of a tube: a simple vertex path from the bottom loop through the seed to the top
/// loop (the paper's line B-A-C, Figure 12).
#[derive(Debug, Clone, PartialEq)]
pub struct Generatrix {
    /// Vertex indices, `path[0]` on the bottom loop (B), the last on the top loop (C).
    pub path: Vec<usize>,
    /// Position of the seed A in `path`.
    pub seed_index: usize,
    /// Length along the mesh edges, mm.
    pub length: f64,
}

impl Generatrix {
    pub fn bottom(&self) -> usize {
        self.path[0]
    }
    pub fn top(&self) -> usize {
        *self
            .path
            .last()
            .expect("a generatrix has at least one vertex")
    }
    pub fn seed(&self) -> usize {
        self.path[self.seed_index]
    }
}

/// Traces the generatrix through `seed`, from the bottom loop to the top loop (paper 3.2.2).
///
/// How the path is kept simple and touches each loop only at its end:
/// - Both loops' vertices are Dijkstra *terminals*: they get distances but paths never pass through
///   them, so the only loop vertex on each half is its end (B on the bottom, C on the top).
/// - The first half A -> (one loop) is a shortest path, so it has no repeated vertex and no chord
///   (an edge between two of its non-consecutive vertices would be a shorter path).
/// - The second half A -> (other loop) is traced with the first half's vertices (but A) blocked,
///   and also all their neighbours (but A). So the halves share only A and no mesh edge joins them
///   away from A: after cutting, no triangle has all three corners on one side of the cut. If that
///   stricter search finds no path (a very coarse mesh), only the first half's vertices are blocked.
/// - Both orders (bottom first, top first) are traced and the shorter whole path is kept.
///
/// A seed on one of the loops is allowed: that half is then the seed alone.
pub fn generatrix(
    mesh: &Mesh,
    topo: &Topology,
    bottom_loop: &[usize],
    top_loop: &[usize],
    seed: usize,
) -> Result<Generatrix, GeodesicError> {
    generatrix_with(mesh, topo, bottom_loop, top_loop, seed, Ends::Geodesic)
}

/// Which vertex of each loop the generatrix ends at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Ends {
    /// The loop vertex nearest to the seed along the mesh edges (the paper's B and C).
    Geodesic,
    /// The loop vertex nearest to this point in a straight line (among those the search
    /// reaches). Along-edge distances err by a few per cent with the edges' directions, and the
    /// distance from the seed to a loop is nearly flat around its minimum, so the paper's ends
    /// move by several degrees round the tube with the meshing of one surface; straight-line
    /// distances depend on the surface alone.
    NearestTo(Point3),
}

/// [`generatrix`] with the choice of its two ends.
pub fn generatrix_with(
    mesh: &Mesh,
    topo: &Topology,
    bottom_loop: &[usize],
    top_loop: &[usize],
    seed: usize,
    ends: Ends,
) -> Result<Generatrix, GeodesicError> {
    generatrix_guided(mesh, topo, bottom_loop, top_loop, seed, ends, None)
}

/// [`generatrix_with`] on edges whose lengths are scaled by per-vertex penalties, one per vertex
/// (see [`Fronts::with_penalty`]; `None`: plain lengths): a path kept near a curve given off the
/// edges (the exact cut's geodesic, `param::exact`). The whole path's length is still in mm.
pub fn generatrix_guided(
    mesh: &Mesh,
    topo: &Topology,
    bottom_loop: &[usize],
    top_loop: &[usize],
    seed: usize,
    ends: Ends,
    penalty: Option<&[f64]>,
) -> Result<Generatrix, GeodesicError> {
    let n = mesh.n_vertices();
    if let Some(pen) = penalty {
        assert_eq!(pen.len(), n, "one penalty per vertex");
    }
    if seed >= n {
        return Err(GeodesicError::SeedOutOfRange {
            seed,
            n_vertices: n,
        });
    }
    if bottom_loop.is_empty() || top_loop.is_empty() {
        return Err(GeodesicError::EmptyLoop);
    }
    let mut on_bottom = vec![false; n];
    let mut on_top = vec![false; n];
    for &v in bottom_loop {
        on_bottom[v] = true;
    }
    for &v in top_loop {
        if on_bottom[v] {
            return Err(GeodesicError::LoopsShareVertex { vertex: v });
        }
        on_top[v] = true;
    }
    let names = ["bottom", "top"];
    // Both orders start from the same unconstrained search: loops terminal, nothing blocked.
    let terminal_roles: Vec<Role> = (0..n)
        .map(|v| {
            if on_bottom[v] || on_top[v] {
                Role::Terminal
            } else {
                Role::Free
            }
        })
        .collect();
    let sources = [seed];
    let search = |roles: &[Role]| {
        let mut fronts = match penalty {
            Some(pen) => Fronts::with_penalty(mesh, topo, &sources, roles, pen),
            None => Fronts::new(mesh, topo, &sources, roles),
        };
        fronts.grow_to(f64::INFINITY);
        fronts.into_paths()
    };
    let free = search(&terminal_roles);
    let first_bottom = trace_pair(
        mesh,
        topo,
        &search,
        ends,
        &free,
        &terminal_roles,
        &on_bottom,
        &on_top,
        seed,
        bottom_loop,
        top_loop,
        names,
    );
    let first_top = trace_pair(
        mesh,
        topo,
        &search,
        ends,
        &free,
        &terminal_roles,
        &on_top,
        &on_bottom,
        seed,
        top_loop,
        bottom_loop,
        [names[1], names[0]],
    );
    // first_bottom gives (half to bottom, half to top); first_top gives (half to top, half to bottom).
    let candidates = [first_bottom, first_top.map(|(t, b)| (b, t))];
    let mut best: Option<Generatrix> = None;
    let mut first_err = None;
    for c in candidates {
        match c {
            Ok((to_bottom, to_top)) => {
                let mut path: Vec<usize> = to_bottom.iter().rev().copied().collect();
                let seed_index = path.len() - 1;
                path.extend_from_slice(&to_top[1..]);
                let length = path_length(mesh, &path);
                if best.as_ref().is_none_or(|b| length < b.length) {
                    best = Some(Generatrix {
                        path,
                        seed_index,
                        length,
                    });
                }
            }
            Err(e) => first_err = first_err.or(Some(e)),
        }
    }
    best.ok_or_else(|| first_err.expect("one of the two orders failed"))
}

/// Length of a vertex path along its edges, mm.
pub fn path_length(mesh: &Mesh, path: &[usize]) -> f64 {
    let p = mesh.vertices();
    path.windows(2).map(|w| vec3::dist(p[w[0]], p[w[1]])).sum()
}

/// Traces seed -> first loop (shortest), then seed -> second loop avoiding the first half.
/// Each half is returned seed first; `names` name the loops for errors.
#[allow(clippy::too_many_arguments)]
fn trace_pair(
    mesh: &Mesh,
    topo: &Topology,
    search: &dyn Fn(&[Role]) -> ShortestPaths,
    ends: Ends,
    free: &ShortestPaths,
    terminal_roles: &[Role],
    on_first: &[bool],
    on_second: &[bool],
    seed: usize,
    first_loop: &[usize],
    second_loop: &[usize],
    names: [&'static str; 2],
) -> Result<(Vec<usize>, Vec<usize>), GeodesicError> {
    let first = if on_first[seed] {
        vec![seed]
    } else {
        let end = loop_end(mesh, ends, free, first_loop).ok_or(GeodesicError::Unreachable {
            seed,
            end: names[0],
        })?;
        free.path_to(end).expect("nearest end is reachable")
    };
    if on_second[seed] {
        return Ok((first, vec![seed]));
    }
    // Loose: the first half (but the seed) and the first loop are blocked. Strict: also every
    // neighbour of the first half but the seed, so no edge joins the halves away from the seed.
    let mut loose = terminal_roles.to_vec();
    for &v in first[1..].iter().chain(first_loop) {
        loose[v] = Role::Blocked;
    }
    let mut strict = loose.clone();
    for &v in &first[1..] {
        for w in topo.neighbors(v) {
            if w != seed && !on_second[w] {
                strict[w] = Role::Blocked;
            }
        }
    }
    for roles in [&strict, &loose] {
        let sp = search(roles);
        if let Some(end) = loop_end(mesh, ends, &sp, second_loop) {
            return Ok((first, sp.path_to(end).expect("nearest end is reachable")));
        }
    }
    Err(GeodesicError::Unreachable {
        seed,
        end: names[1],
    })
}

/// The loop vertex with the smallest finite distance (first in loop order on ties).
/// The vertex of loop `lp` that the search `sp` reached where the generatrix should end.
fn loop_end(mesh: &Mesh, ends: Ends, sp: &ShortestPaths, lp: &[usize]) -> Option<usize> {
    let reached = lp.iter().copied().filter(|&v| sp.dist[v].is_finite());
    match ends {
        Ends::Geodesic => reached.min_by(|&a, &b| sp.dist[a].total_cmp(&sp.dist[b])),
        Ends::NearestTo(x) => {
            let p = mesh.vertices();
            reached.min_by(|&a, &b| vec3::dist(p[a], x).total_cmp(&vec3::dist(p[b], x)))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fronts_grown_in_bands_match_one_search() {
        let (m, _) = crate::mesh::holes::testmesh::plane_with_hole(30, 1.0, 4.0);
        let topo = Topology::build(&m);
        let roles = vec![Role::Free; m.n_vertices()];
        let sources = [0usize, 7];
        let limit = 12.0;
        let mut once = Fronts::new(&m, &topo, &sources, &roles);
        once.grow_to(limit);
        let mut bands = Fronts::new(&m, &topo, &sources, &roles);
        for band in [0.5, 3.0, 3.0, 7.5, limit] {
            bands.grow_to(band);
            assert!(bands.settled().iter().all(|&v| bands.dist()[v] <= band));
        }
        assert_eq!(bands.settled(), once.settled());
        for v in 0..m.n_vertices() {
            assert_eq!(bands.is_settled(v), once.dist()[v] <= limit, "vertex {v}");
            assert_eq!(bands.dist()[v].to_bits(), once.dist()[v].to_bits());
        }
        assert!(bands.settled().len() > 20 && bands.settled().len() < m.n_vertices());
        assert_eq!(
            bands.longest_edge().to_bits(),
            once.longest_edge().to_bits()
        );
        assert!(bands.longest_edge() >= 1.0 && bands.longest_edge() < 1.5);
    }

    /// Open cylinder, radius `r`, `n_theta` vertices per ring, `n_z` rings over z in [0, len],
    /// faces counter-clockwise seen from outside. Vertex (i, j) is `j * n_theta + i`.
    fn cylinder(r: f64, len: f64, n_theta: usize, n_z: usize) -> Mesh {
        let mut v = Vec::new();
        for j in 0..n_z {
            for i in 0..n_theta {
                let t = std::f64::consts::TAU * i as f64 / n_theta as f64;
                v.push([r * t.cos(), r * t.sin(), len * j as f64 / (n_z - 1) as f64]);
            }
        }
        let id = |i: usize, j: usize| j * n_theta + i % n_theta;
        let mut f = Vec::new();
        for j in 0..n_z - 1 {
            for i in 0..n_theta {
                f.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                f.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        Mesh::new(v, f).unwrap()
    }

    fn loops(mesh: &Mesh, topo: &Topology) -> (Vec<usize>, Vec<usize>) {
        let l = topo.boundary_loops();
        assert_eq!(l.len(), 2);
        let z = |lp: &Vec<usize>| mesh.vertices()[lp[0]][2];
        if z(&l[0]) < z(&l[1]) {
            (l[0].clone(), l[1].clone())
        } else {
            (l[1].clone(), l[0].clone())
        }
    }

    /// Checks every promise of `generatrix`: ends, loops touched only at the ends, simple, edges
    /// exist, no chord between non-consecutive vertices, seed on the path.
    fn check(mesh: &Mesh, seed: usize) -> Generatrix {
        let topo = Topology::build(mesh);
        let (bottom, top) = loops(mesh, &topo);
        let g = generatrix(mesh, &topo, &bottom, &top, seed).unwrap();
        let p = &g.path;
        assert!(bottom.contains(&p[0]));
        assert!(top.contains(p.last().unwrap()));
        assert_eq!(g.seed(), seed);
        for &v in &p[1..p.len() - 1] {
            assert!(!bottom.contains(&v) && !top.contains(&v));
        }
        let mut sorted = p.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), p.len(), "the path repeats a vertex");
        for w in p.windows(2) {
            assert!(topo.find_edge(w[0], w[1]).is_some());
        }
        for i in 0..p.len() {
            for j in i + 2..p.len() {
                assert!(
                    topo.find_edge(p[i], p[j]).is_none(),
                    "chord between path positions {i} and {j}"
                );
            }
        }
        assert!((g.length - path_length(mesh, p)).abs() < 1e-12);
        g
    }

    #[test]
    fn dijkstra_on_a_ring_gives_arc_distances() {
        let m = cylinder(1.0, 1.0, 12, 2);
        let topo = Topology::build(&m);
        let sp = dijkstra(&m, &topo, &[0], &vec![Role::Free; m.n_vertices()]);
        let chord = 2.0 * (std::f64::consts::PI / 12.0).sin();
        assert!((sp.dist[6] - 6.0 * chord).abs() < 1e-12);
        assert_eq!(sp.path_to(3).unwrap(), vec![0, 1, 2, 3]);
    }

    #[test]
    fn terminal_vertices_are_not_passed_through() {
        let m = cylinder(1.0, 1.0, 12, 2);
        let topo = Topology::build(&m);
        let mut roles = vec![Role::Free; m.n_vertices()];
        roles[1] = Role::Terminal;
        roles[13] = Role::Blocked;
        let sp = dijkstra(&m, &topo, &[0], &roles);
        assert!(sp.dist[1].is_finite());
        assert!(sp.dist[13].is_infinite());
        // 2 must be reached the long way round or through ring 1, never through 1.
        assert_ne!(sp.pred[2], 1);
    }

    #[test]
    fn straight_cylinder_generatrix_is_a_straight_line() {
        let m = cylinder(10.0, 40.0, 40, 21);
        // Seed at angle index 7, ring 10: the cut should stay on that meridian.
        let g = check(&m, 10 * 40 + 7);
        assert_eq!(g.path.len(), 21);
        assert!(g.path.iter().all(|&v| v % 40 == 7));
        assert!((g.length - 40.0).abs() < 1e-9);
    }

    #[test]
    fn seed_near_an_end_and_on_a_loop_still_gives_a_simple_path() {
        let m = cylinder(10.0, 40.0, 40, 21);
        check(&m, 40 + 3);
        check(&m, 19 * 40 + 30);
        let g = check(&m, 5);
        assert_eq!(g.seed_index, 0);
    }

    #[test]
    fn penalties_steer_the_generatrix_and_zero_penalties_change_nothing() {
        // On a 40 x 21 cylinder the plain generatrix from a mid-height seed runs straight down
        // and up its column. Penalizing every vertex but those of the column two steps round
        // makes the path leave the seed for that column and follow it to both loops.
        let m = cylinder(10.0, 40.0, 40, 21);
        let topo = Topology::build(&m);
        let (b, t) = loops(&m, &topo);
        let seed = 10 * 40;
        let plain = generatrix(&m, &topo, &b, &t, seed).unwrap();
        let zero = vec![0.0; m.n_vertices()];
        let same = generatrix_guided(&m, &topo, &b, &t, seed, Ends::Geodesic, Some(&zero)).unwrap();
        assert_eq!(same, plain);
        let column = |v: usize| v % 40;
        assert!(
            plain.path.iter().all(|&v| column(v) == 0),
            "{:?}",
            plain.path
        );
        let pen: Vec<f64> = (0..m.n_vertices())
            .map(|v| if column(v) == 2 { 0.0 } else { 50.0 })
            .collect();
        let g = generatrix_guided(&m, &topo, &b, &t, seed, Ends::Geodesic, Some(&pen)).unwrap();
        // Off it: the seed, its neighbour on the way over, and the second half's two steps
        // round the first half's neighbours (which the simple-cut rule blocks).
        let off = g.path.iter().filter(|&&v| column(v) != 2).count();
        assert!(
            off <= 4,
            "{off} vertices off the cheap column: {:?}",
            g.path
        );
        assert_eq!(column(g.bottom()), 2);
        assert_eq!(column(g.top()), 2);
        // Its length is still in mm, along the edges it takes.
        assert!((g.length - path_length(&m, &g.path)).abs() < 1e-12);
    }

    #[test]
    fn bad_seed_is_an_error() {
        let m = cylinder(1.0, 1.0, 8, 3);
        let topo = Topology::build(&m);
        let (b, t) = loops(&m, &topo);
        assert_eq!(
            generatrix(&m, &topo, &b, &t, 1000),
            Err(GeodesicError::SeedOutOfRange {
                seed: 1000,
                n_vertices: 24
            })
        );
        assert_eq!(
            generatrix(&m, &topo, &[], &t, 9),
            Err(GeodesicError::EmptyLoop)
        );
    }
}
