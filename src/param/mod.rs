//! Parametrization of an open tube onto the unit square: cut along a generatrix, convex-combination
//! embedding, stretch minimization, regular sampling (SPEC 1.2 stages 7-9, paper 3.2.2-3.2.4).

pub mod cut;
pub mod embed;
pub mod exact;
pub mod sample;
pub mod stretch;

#[cfg(test)]
mod fixtures;

pub use cut::{CutDisk, CutError};
pub use embed::{EmbedError, WeightKind};
pub use exact::{CutShift, CutShiftSummary};
pub use sample::{SampleError, grid_params, sample_grid};
pub use stretch::{StretchOptions, StretchReport, StretchStatus};

use crate::mesh::closest::MeshLocator;
use crate::mesh::geodesic::{Ends, Generatrix, GeodesicError, generatrix_with};
use crate::mesh::{Mesh, Point3, Topology, vec3};

/// Which boundary loop is the bottom (v = 0); the other is the top (v = 1).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BottomLoop {
    /// The loop whose centroid is lowest along `axis` (default: lowest z, since the data's +z is
    /// superior and the aortic root is the bottom of an ascending aorta).
    Lowest { axis: [f64; 3] },
    /// The loop containing this vertex (or, when no loop does, nearest to it).
    Containing { vertex: usize },
    /// The loop nearest to this point, mm.
    Nearest { point: Point3 },
}

impl Default for BottomLoop {
    fn default() -> Self {
        Self::Lowest {
            axis: [0.0, 0.0, 1.0],
        }
    }
}

/// Where the generatrix passes: its seed vertex A.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SeedRule {
    /// This vertex of the input mesh.
    Vertex { vertex: usize },
    /// The vertex nearest to this point, mm (a client's pick, or a point transferred from a
    /// reference mesh after alignment).
    Point { point: Point3 },
    /// Halfway up the tube on the side facing `side`: among the vertices within 5% of the tube's
    /// length of the mid-plane (between the two loop centroids), the one whose direction from the
    /// axis is closest to `side` projected perpendicular to the axis. The default side is -y,
    /// posterior in the RAS frame of the test data; pass another for other frames.
    MidSide { side: [f64; 3] },
}

impl Default for SeedRule {
    fn default() -> Self {
        Self::MidSide {
            side: [0.0, -1.0, 0.0],
        }
    }
}

/// Options of stages 7-8 (all defaulted).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct ParamOptions {
    pub bottom: BottomLoop,
    pub seed: SeedRule,
    /// Weights of the initial embedding (eq. 15); stretch minimization starts from them.
    pub weights: WeightKind,
    pub stretch: StretchOptions,
    /// Return a parametrization that has flipped triangles instead of failing with
    /// `ParamError::Flipped` (the report still counts them).
    pub allow_flipped: bool,
    /// Put the sampling grid's cut through the seed point itself, not through the vertex it
    /// snaps to, and along a line the surface defines (off by default: see
    /// `AlignOptions::roll_weight`, with which it is meant to be used). The seed is then a point of
    /// the surface (a `point` rule's nearest point, the `mid_side` rule's ray hit), the
    /// generatrix ends at the loop vertices nearest to it in a straight line
    /// ([`Ends::NearestTo`]), and the grid's u = 0 line is shifted, row by row, to pass through
    /// the seed and the loops' points nearest to it (linear in v between them), see [`exact`].
    /// Without it a shape's landmarks turn round the tube with its meshing: by up to half an edge
    /// with the seed's vertex (2-3 degrees on a 10,000-face aorta), and by more where the paper's
    /// along-edge nearest ends wander. v along the cut is then the arc length of the cut smoothed, not of its
    /// zigzag along the edges ([`cut::cut_open_with`]).
    pub exact_cut: bool,
}

impl Default for ParamOptions {
    fn default() -> Self {
        Self {
            bottom: BottomLoop::default(),
            seed: SeedRule::default(),
            weights: WeightKind::default(),
            stretch: StretchOptions::default(),
            allow_flipped: false,
            exact_cut: false,
        }
    }
}

/// Why a mesh could not be parametrized.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error(
        "the mesh has {loops} boundary loops; parametrization needs an open tube with exactly two \
         (fill holes and trim the ends first)"
    )]
    NotTwoLoops { loops: usize },
    #[error("the mesh has {components} connected components; keep the largest (repair)")]
    Components { components: usize },
    #[error(
        "the mesh has {edges} non-manifold edges and {vertices} non-manifold vertices; repair it"
    )]
    NonManifold { edges: usize, vertices: usize },
    #[error(
        "faces on both sides of edge ({a}, {b}) run it the same way; orient the faces \
         consistently (repair)"
    )]
    NotOriented { a: usize, b: usize },
    #[error(
        "the mesh has Euler characteristic {euler}, not 0: it is not a tube (a handle or a \
         tunnel?)"
    )]
    NotATube { euler: i64 },
    #[error("vertex {vertex} is out of range: the mesh has {n_vertices} vertices")]
    VertexOutOfRange { vertex: usize, n_vertices: usize },
    #[error("bottom-loop axis or seed side must be a non-zero vector")]
    ZeroDirection,
    #[error("generatrix: {0}")]
    Generatrix(#[from] GeodesicError),
    #[error("cut: {0}")]
    Cut(#[from] CutError),
    #[error("embedding: {0}")]
    Embed(#[from] EmbedError),
    #[error(
        "{count} parameter triangles are flipped or degenerate; the mesh has nearly degenerate \
         faces (repair, or set allow_flipped to inspect the result)"
    )]
    Flipped { count: usize },
}

/// A tube cut open and mapped onto the unit square.
#[derive(Debug, Clone)]
pub struct Parametrization {
    /// The cut mesh (a disk), mm: the input's vertices, then copies of the generatrix vertices for
    /// the u = 1 side, then midpoints of split edges (see `cut::CutDisk`).
    pub mesh: Mesh,
    /// (u, v) in [0, 1]^2 per vertex of `mesh`.
    pub uv: Vec<[f64; 2]>,
    /// Per vertex of `mesh`: the input vertex it copies, `None` for an inserted midpoint.
    pub source: Vec<Option<usize>>,
    /// The cut, in input vertex indices: bottom loop (B) to top loop (C) through the seed (A).
    pub generatrix: Generatrix,
    /// The seed point, mm: the seed vertex's position, or with `exact_cut` the point itself.
    pub seed: Point3,
    /// With `exact_cut`: where the grid's cut lies (`None`: on the generatrix).
    pub cut_shift: Option<CutShift>,
    /// The input's bottom loop, starting at B, in the faces' winding (u increasing).
    pub bottom_loop: Vec<usize>,
    /// The input's top loop, starting at C, in the faces' winding (u decreasing).
    pub top_loop: Vec<usize>,
}

impl Parametrization {
    /// The seed vertex A's position, mm: pass it as `SeedRule::Point` to put the cut of another,
    /// aligned shape at the corresponding place.
    pub fn seed_point(&self) -> Point3 {
        self.seed
    }

    /// The parameter mesh itself, flat: vertex k at (u_k, v_k, 0), the cut mesh's faces
    /// (counter-clockwise seen from +z). For inspecting the "parametrization" stage.
    pub fn flat_mesh(&self) -> Mesh {
        let v = self.uv.iter().map(|q| [q[0], q[1], 0.0]).collect();
        Mesh::new(v, self.mesh.faces().to_vec()).expect("uv is finite and faces index it")
    }
}

/// What `parametrize` did, for the surface report.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ParamReport {
    pub seed_vertex: usize,
    /// Generatrix vertices and length along the mesh, mm.
    pub generatrix_vertices: usize,
    pub generatrix_length_mm: f64,
    pub bottom_loop_vertices: usize,
    pub top_loop_vertices: usize,
    /// Cut-mesh vertices and faces.
    pub vertices: usize,
    pub faces: usize,
    /// Edges split so that no interior edge joins two vertices of one side of the square.
    pub split_edges: usize,
    pub weights: WeightKind,
    /// Stretch per iteration, iterations, status, final stretch and flipped count.
    pub stretch: StretchReport,
    /// Flipped or degenerate parameter triangles of the result (0 unless `allow_flipped`).
    pub flipped_triangles: usize,
    /// With `exact_cut`: the grid's shift off the generatrix, and how far the seed point is
    /// from the seed vertex (mm).
    pub cut_shift: Option<CutShiftSummary>,
    pub seed_offset_mm: f64,
    /// With `exact_cut`: the mean distance (mm) of the generatrix's vertices from the generatrix
    /// straightened into a geodesic, as first traced, and as traced again near the geodesic
    /// (before they are moved onto it, `exact::onto_guide`).
    pub cut_to_geodesic_mm: Option<[f64; 2]>,
}

/// Stages 7-8: checks that `mesh` is an oriented two-loop tube, traces the generatrix, cuts the
/// tube open, embeds it in the unit square and minimizes stretch (paper 3.2.2-3.2.3).
///
/// Directions: v runs from the bottom loop (0) to the top loop (1); u runs from the cut (0) around
/// the tube along the bottom loop's winding (faces on its left). With outward-facing faces that is
/// counter-clockwise seen from the top end looking down the axis; repair orients faces outward, so
/// every shape of a training set gets the same sense.
///
/// Cost, for a 10,000-face tube: one sparse LU per stretch iteration (typically 2-5) dominates.
pub fn parametrize(
    mesh: &Mesh,
    opts: &ParamOptions,
) -> Result<(Parametrization, ParamReport), ParamError> {
    parametrize_located(mesh, opts, None)
}

/// [`parametrize`], given a locator of `mesh` (`MeshLocator::new(mesh)`) for the exact cut when
/// the caller has one (the pipeline keeps it for the fit report); built here when `None` and
/// the exact cut needs it. The same result.
pub fn parametrize_located(
    mesh: &Mesh,
    opts: &ParamOptions,
    locator: Option<&MeshLocator>,
) -> Result<(Parametrization, ParamReport), ParamError> {
    let topo = mesh.topology();
    let [bottom, top] = tube_loops(mesh, topo, &opts.bottom)?;
    // The exact cut's nearest points on the tube: the seed's, and the straightened generatrix's.
    let built = (opts.exact_cut && locator.is_none()).then(|| MeshLocator::new(mesh));
    let locator = if opts.exact_cut {
        locator.or(built.as_ref())
    } else {
        None
    };
    let (seed, exact) = if let Some(locator) = locator {
        match exact::exact_seed(mesh, topo, locator, &bottom, &top, &opts.seed)? {
            Some((v, a)) => (v, Some(a)),
            None => (seed_vertex(mesh, topo, &bottom, &top, &opts.seed)?, None),
        }
    } else {
        (seed_vertex(mesh, topo, &bottom, &top, &opts.seed)?, None)
    };
    let ends = match exact {
        Some(a) => Ends::NearestTo(a),
        None => Ends::Geodesic,
    };
    let mut cut_line = generatrix_with(mesh, topo, &bottom, &top, seed, ends)?;
    let mut cut_to_geodesic_mm = None;
    let mut smoothed_cut = None;
    if let (Some(a), Some(locator)) = (exact, &locator) {
        let guided = exact::guided_cut(mesh, topo, locator, &bottom, &top, &cut_line, a)?;
        cut_line = guided.generatrix;
        cut_to_geodesic_mm = Some(guided.to_geodesic_mm);
        smoothed_cut = Some(guided.tube);
    }
    let mesh = smoothed_cut.as_ref().unwrap_or(mesh);
    let disk = cut::cut_open_with(mesh, topo, &bottom, &top, &cut_line, opts.exact_cut)?;
    let disk_topo = disk.mesh.topology();
    let mut rows = embed::WeightRows::build(&disk.mesh, disk_topo, opts.weights)?;
    // One embedder for the first solve and the stretch iterations: one analysis of the pattern.
    let mut embedder = embed::Embedder::default();
    let uv0 = embedder.embed(&rows, &disk.boundary_uv)?;
    let (uv, stretch_report) = stretch::minimize_stretch_with(
        &disk.mesh,
        disk_topo,
        &mut rows,
        &disk.boundary_uv,
        uv0,
        &opts.stretch,
        &mut embedder,
    )?;
    let flipped = stretch_report.flipped_triangles;
    if flipped > 0 && !opts.allow_flipped {
        return Err(ParamError::Flipped { count: flipped });
    }
    let rotate = |lp: &[usize], start: usize| {
        let k = lp.iter().position(|&v| v == start).unwrap_or(0);
        lp[k..].iter().chain(&lp[..k]).copied().collect::<Vec<_>>()
    };
    let bottom_loop = rotate(&bottom, cut_line.bottom());
    let top_loop = rotate(&top, cut_line.top());
    let seed_point = exact.unwrap_or(mesh.vertices()[seed]);
    let cut_shift =
        exact.and_then(|a| exact::cut_shift(mesh, &bottom_loop, &top_loop, &disk.mesh, &uv, a));
    let report = ParamReport {
        seed_vertex: seed,
        generatrix_vertices: cut_line.path.len(),
        generatrix_length_mm: cut_line.length,
        bottom_loop_vertices: bottom.len(),
        top_loop_vertices: top.len(),
        vertices: disk.mesh.n_vertices(),
        faces: disk.mesh.n_faces(),
        split_edges: disk.split_edges,
        weights: opts.weights,
        stretch: stretch_report,
        flipped_triangles: flipped,
        cut_shift: cut_shift.as_ref().map(CutShift::summary),
        seed_offset_mm: vec3::dist(seed_point, mesh.vertices()[seed]),
        cut_to_geodesic_mm,
    };
    let param = Parametrization {
        bottom_loop,
        top_loop,
        mesh: disk.mesh,
        uv,
        source: disk.source,
        generatrix: cut_line,
        seed: seed_point,
        cut_shift,
    };
    Ok((param, report))
}

/// Checks the tube preconditions and returns [bottom, top] loops in the faces' winding.
fn tube_loops(
    mesh: &Mesh,
    topo: &Topology,
    rule: &BottomLoop,
) -> Result<[Vec<usize>; 2], ParamError> {
    let (edges, vertices) = (
        topo.non_manifold_edges().len(),
        topo.non_manifold_vertices().len(),
    );
    if edges > 0 || vertices > 0 {
        return Err(ParamError::NonManifold { edges, vertices });
    }
    let components = topo.n_face_components();
    if components != 1 {
        return Err(ParamError::Components { components });
    }
    for e in topo.edges().iter().filter(|e| e.faces.len() == 2) {
        let runs = |f: usize| {
            let f = mesh.faces()[f];
            (0..3).any(|k| f[k] == e.v[0] && f[(k + 1) % 3] == e.v[1])
        };
        if runs(e.faces[0]) == runs(e.faces[1]) {
            return Err(ParamError::NotOriented {
                a: e.v[0],
                b: e.v[1],
            });
        }
    }
    let used = (0..mesh.n_vertices())
        .filter(|&v| !topo.vertex_faces(v).is_empty())
        .count() as i64;
    let euler = used - topo.edges().len() as i64 + mesh.n_faces() as i64;
    let mut loops = topo.boundary_loops();
    if loops.len() != 2 {
        return Err(ParamError::NotTwoLoops { loops: loops.len() });
    }
    if euler != 0 {
        return Err(ParamError::NotATube { euler });
    }
    let p = mesh.vertices();
    let centroid = |lp: &[usize]| {
        let s = lp.iter().fold([0.0; 3], |a, &v| vec3::add(a, p[v]));
        vec3::scale(s, 1.0 / lp.len() as f64)
    };
    let first_is_bottom = match *rule {
        BottomLoop::Lowest { axis } => {
            if vec3::norm(axis) == 0.0 {
                return Err(ParamError::ZeroDirection);
            }
            vec3::dot(centroid(&loops[0]), axis) <= vec3::dot(centroid(&loops[1]), axis)
        }
        BottomLoop::Containing { vertex } => {
            if vertex >= mesh.n_vertices() {
                return Err(ParamError::VertexOutOfRange {
                    vertex,
                    n_vertices: mesh.n_vertices(),
                });
            }
            if loops[0].contains(&vertex) || loops[1].contains(&vertex) {
                loops[0].contains(&vertex)
            } else {
                loop_distance(p, &loops[0], p[vertex]) <= loop_distance(p, &loops[1], p[vertex])
            }
        }
        BottomLoop::Nearest { point } => {
            loop_distance(p, &loops[0], point) <= loop_distance(p, &loops[1], point)
        }
    };
    let second = loops.pop().unwrap();
    let first = loops.pop().unwrap();
    Ok(if first_is_bottom {
        [first, second]
    } else {
        [second, first]
    })
}

fn loop_distance(p: &[Point3], lp: &[usize], x: Point3) -> f64 {
    lp.iter()
        .map(|&v| vec3::dist(p[v], x))
        .fold(f64::INFINITY, f64::min)
}

/// Resolves the seed rule to a vertex of the tube (one that has faces).
fn seed_vertex(
    mesh: &Mesh,
    topo: &Topology,
    bottom: &[usize],
    top: &[usize],
    rule: &SeedRule,
) -> Result<usize, ParamError> {
    let p = mesh.vertices();
    let n = mesh.n_vertices();
    let on_tube = |v: usize| !topo.vertex_faces(v).is_empty();
    match *rule {
        SeedRule::Vertex { vertex } => {
            if vertex >= n || !on_tube(vertex) {
                return Err(ParamError::VertexOutOfRange {
                    vertex,
                    n_vertices: n,
                });
            }
            Ok(vertex)
        }
        SeedRule::Point { point } => Ok((0..n)
            .filter(|&v| on_tube(v))
            .min_by(|&a, &b| vec3::dist(p[a], point).total_cmp(&vec3::dist(p[b], point)))
            .expect("a mesh has faces")),
        SeedRule::MidSide { side } => {
            let centroid = |lp: &[usize]| {
                let s = lp.iter().fold([0.0; 3], |a, &v| vec3::add(a, p[v]));
                vec3::scale(s, 1.0 / lp.len() as f64)
            };
            let (cb, ct) = (centroid(bottom), centroid(top));
            let axis = vec3::sub(ct, cb);
            let len = vec3::norm(axis);
            let side_perp = if len > 0.0 {
                let d = vec3::scale(axis, 1.0 / len);
                vec3::sub(side, vec3::scale(d, vec3::dot(side, d)))
            } else {
                side
            };
            if vec3::norm(side_perp) == 0.0 {
                return Err(ParamError::ZeroDirection);
            }
            let side_perp = vec3::normalize(side_perp);
            let mid = vec3::scale(vec3::add(cb, ct), 0.5);
            // Axial offset from the mid-plane (mm) and alignment with the side direction.
            let axial = |v: usize| {
                if len > 0.0 {
                    vec3::dot(vec3::sub(p[v], mid), axis) / len
                } else {
                    0.0
                }
            };
            let score = |v: usize| {
                let r = vec3::sub(p[v], mid);
                let r_perp = if len > 0.0 {
                    vec3::sub(r, vec3::scale(axis, vec3::dot(r, axis) / (len * len)))
                } else {
                    r
                };
                vec3::dot(vec3::normalize(r_perp), side_perp)
            };
            let band = 0.05 * len;
            let in_band: Vec<usize> = (0..n)
                .filter(|&v| on_tube(v) && axial(v).abs() <= band)
                .collect();
            let candidates = if in_band.is_empty() {
                // A coarse mesh: fall back to the vertex nearest to the mid-plane's side point.
                (0..n).filter(|&v| on_tube(v)).collect()
            } else {
                in_band
            };
            Ok(candidates
                .into_iter()
                .max_by(|&a, &b| {
                    score(a)
                        .total_cmp(&score(b))
                        .then_with(|| axial(b).abs().total_cmp(&axial(a).abs()))
                })
                .expect("a mesh has faces"))
        }
    }
}

#[cfg(test)]
mod tests;
