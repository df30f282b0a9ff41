//! Hole filling with stump and branch removal (SPEC 1.2 stage 2, paper 3.1.1): every boundary
//! loop but the tube's two open ends is a hole; type 1 is filled directly, type 2 (a protruding
//! stump or branch) is cut off at its base first. Result: one manifold tube with two loops.
//!
//! Per hole: classify (`classify.rs`), cut a stump (`stump.rs`), triangulate (`triangulate.rs`),
//! refine to the surrounding edge length (`refine.rs`), fair by a thin-plate solve (`fair.rs`).

pub mod classify;
pub mod ends;
pub mod fair;
pub mod refine;
pub mod stump;
pub mod triangulate;

#[cfg(test)]
pub(crate) mod testmesh;

use std::collections::{HashMap, HashSet};

pub use classify::{HoleKind, Protrusion, ProtrusionRule};
pub use ends::EndLoops;
pub use fair::FairReport;
pub use refine::RefineReport;
pub use triangulate::{TriangulateError, TriangulateReport};

use crate::linalg::sparse::SolveError;
use crate::mesh::topology::Topology;
use crate::mesh::vec3::{dist, dot, norm, triangle_normal};
use crate::mesh::{Face, Mesh, Point3};

/// Options of hole filling; `Default` gives the documented defaults.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct HoleOptions {
    /// Which two loops are the tube's open ends (default: the two longest).
    pub ends: EndLoops,
    /// The type 1 / type 2 rule and its thresholds.
    pub rule: ProtrusionRule,
    /// Loops longer than this are split by chords before the O(n^3) triangulation (default 300).
    pub max_dp_vertices: usize,
    /// Refine patches to the surrounding edge length (default true).
    pub refine: bool,
    /// Fair patches by the thin-plate solve (default true).
    pub fair: bool,
    /// Order k of the fairing energy |L^k x|^2 (default 1, the thin plate: tangent continuity
    /// with the fixed surroundings; 2 also continues curvature but, with umbrella weights,
    /// is less robust on irregular real meshes).
    pub fair_rings: usize,
    /// Cap on the vertices refinement may add to one patch (default 200,000).
    pub max_patch_vertices: usize,
}

impl Default for HoleOptions {
    fn default() -> Self {
        Self {
            ends: EndLoops::Longest,
            rule: ProtrusionRule::default(),
            max_dp_vertices: 300,
            refine: true,
            fair: true,
            fair_rings: 1,
            max_patch_vertices: 200_000,
        }
    }
}

/// What was done to one hole.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HoleFill {
    /// The hole's boundary loop, as vertex indices of the input mesh, in loop order.
    pub loop_vertices: Vec<usize>,
    /// Type 1 (`direct`) or type 2 (`stump`), by the protrusion rule.
    pub kind: HoleKind,
    /// The rule's measured quantity and thresholds for this loop.
    pub protrusion: Protrusion,
    /// Input faces removed with the stump (0 for type 1).
    pub faces_removed: usize,
    pub faces_added: usize,
    pub vertices_added: usize,
    /// Relative residual of the fairing solve (0 when the patch had no free vertex).
    pub fairing_residual: f64,
    /// Details of each loop filled for this hole (one, unless a cut opened several).
    pub patches: Vec<PatchReport>,
    /// New faces whose normal opposes a neighbour's (0 on a clean fill).
    pub flipped_faces: usize,
    /// Largest angle between the normals of two adjacent new faces, degrees (patch smoothness).
    pub max_dihedral_deg: f64,
    /// Largest angle between the normals of a new face and an adjacent old one, degrees (seam).
    pub max_seam_dihedral_deg: f64,
    /// When an earlier stump removal swallowed this hole: that hole's index in `holes`.
    pub absorbed_by: Option<usize>,
}

/// One filled loop: triangulation, refinement and fairing reports.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PatchReport {
    pub loop_length: usize,
    pub triangulation: TriangulateReport,
    pub refinement: Option<RefineReport>,
    pub fairing: Option<FairReport>,
}

/// What hole filling did, with counts before and after.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HoleReport {
    pub vertices_in: usize,
    pub faces_in: usize,
    pub vertices_out: usize,
    pub faces_out: usize,
    /// The two loops kept open (input vertex indices, loop order).
    pub end_loops: [Vec<usize>; 2],
    pub holes: Vec<HoleFill>,
}

/// Why holes could not be filled.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HoleError {
    #[error(
        "the mesh is not manifold ({edges} edges with more than two faces, {vertices} bow-tie \
         vertices); repair it first"
    )]
    NonManifold { edges: usize, vertices: usize },
    #[error("the mesh has {components} connected components; keep the largest (repair) first")]
    NotOneComponent { components: usize },
    #[error(
        "the mesh has {found} boundary loop(s) but a tube has two open ends: a closed or capped \
         surface needs its ends trimmed open first"
    )]
    TooFewLoops { found: usize },
    #[error("both end points are nearest to the same loop; give one point near each tube end")]
    EndsCoincide,
    #[error("hole {hole}: triangulation failed: {source}")]
    Triangulation {
        hole: usize,
        source: TriangulateError,
    },
    #[error("hole {hole}: fairing failed: {source}")]
    Fairing { hole: usize, source: SolveError },
    #[error(
        "hole {hole} is a protruding tube, but its front did not reach the main wall within \
         {searched_mm:.1} mm; is it one of the tube's ends? name the ends explicitly"
    )]
    BranchBaseNotFound { hole: usize, searched_mm: f64 },
    #[error("hole {hole}: {source}")]
    Cut {
        hole: usize,
        source: stump::CutError,
    },
    #[error(
        "after filling the surface has {loops} loops, {components} components and {non_manifold} \
         non-manifold elements, not one clean tube; please report this mesh"
    )]
    NotClean {
        loops: usize,
        components: usize,
        non_manifold: usize,
    },
}

/// Fills every hole of a repaired, single-component, manifold tube; the two end loops stay open.
///
/// Holes are classified on the input mesh (type 2 first, so a stump cut swallows nearby small
/// holes instead of filling them twice), then cut and filled one at a time. The output has the
/// input's vertices first (unused ones dropped) and is checked to be one manifold surface with
/// exactly two boundary loops.
pub fn fill_holes(mesh: &Mesh, opts: &HoleOptions) -> Result<(Mesh, HoleReport), HoleError> {
    let topo = Topology::build(mesh);
    let (nm_e, nm_v) = (
        topo.non_manifold_edges().len(),
        topo.non_manifold_vertices().len(),
    );
    if nm_e + nm_v > 0 {
        return Err(HoleError::NonManifold {
            edges: nm_e,
            vertices: nm_v,
        });
    }
    let components = topo.face_components().1;
    if components != 1 {
        return Err(HoleError::NotOneComponent { components });
    }
    let loops = topo.boundary_loops();
    if loops.len() < 2 {
        return Err(HoleError::TooFewLoops { found: loops.len() });
    }
    let [e0, e1] = ends::select_ends(mesh.vertices(), &loops, &opts.ends)?;
    let mut protected = vec![false; mesh.n_vertices()];
    for &v in loops[e0].iter().chain(&loops[e1]) {
        protected[v] = true;
    }
    let mut holes: Vec<HoleFill> = Vec::new();
    for (li, l) in loops.iter().enumerate() {
        if li == e0 || li == e1 {
            continue;
        }
        let (p, _) = classify::classify_loop(mesh, &topo, l, &opts.rule);
        holes.push(HoleFill {
            loop_vertices: l.clone(),
            kind: p.kind,
            protrusion: p,
            faces_removed: 0,
            faces_added: 0,
            vertices_added: 0,
            fairing_residual: 0.0,
            patches: Vec::new(),
            flipped_faces: 0,
            max_dihedral_deg: 0.0,
            max_seam_dihedral_deg: 0.0,
            absorbed_by: None,
        });
    }
    let mut order: Vec<usize> = (0..holes.len()).collect();
    order.sort_by_key(|&h| (holes[h].kind != HoleKind::Stump, h));

    let mut verts: Vec<Point3> = mesh.vertices().to_vec();
    let mut faces: Vec<Face> = mesh.faces().to_vec();
    // Which hole last removed or filled around a vertex, to report absorbed holes.
    let mut touched_by: Vec<Option<usize>> = vec![None; verts.len()];
    for h in order {
        let topo = Topology::from_faces(verts.len(), &faces);
        let current = topo.boundary_loops();
        let Some(li) = find_loop(&current, &holes[h].loop_vertices) else {
            holes[h].absorbed_by = holes[h].loop_vertices.iter().find_map(|&v| touched_by[v]);
            continue;
        };
        let mut to_fill: Vec<Vec<usize>> = Vec::new();
        if holes[h].kind == HoleKind::Stump {
            let p = &holes[h].protrusion;
            if !p.rejoined {
                return Err(HoleError::BranchBaseNotFound {
                    hole: h,
                    searched_mm: p.rejoin_distance,
                });
            }
            let work = Mesh::new(verts.clone(), faces.clone())
                .expect("the working faces index the working vertices");
            let phi = classify::geodesic_distance(&work, &topo, &current[li]);
            let remove = stump::stump_faces(
                &topo,
                &phi,
                p.cut_distance,
                &current[li],
                &pad(&protected, verts.len()),
            )
            .map_err(|source| HoleError::Cut { hole: h, source })?;
            let mut affected: HashSet<usize> = HashSet::new();
            for (fi, f) in faces.iter().enumerate() {
                if remove[fi] {
                    for &v in f {
                        affected.insert(v);
                        touched_by[v] = Some(h);
                    }
                }
            }
            let n_before = faces.len();
            let mut k = 0;
            faces.retain(|_| {
                k += 1;
                !remove[k - 1]
            });
            holes[h].faces_removed = n_before - faces.len();
            let topo = Topology::from_faces(verts.len(), &faces);
            for l in topo.boundary_loops() {
                let is_end = l.iter().all(|&v| protected.get(v) == Some(&true));
                if !is_end && l.iter().any(|v| affected.contains(v)) {
                    to_fill.push(l);
                }
            }
        } else {
            to_fill.push(current[li].clone());
        }
        for l in to_fill {
            let topo = Topology::from_faces(verts.len(), &faces);
            let before_v = verts.len();
            let before_f = faces.len();
            let patch = fill_loop(&mut verts, &mut faces, &topo, &l, opts, h)?;
            touched_by.resize(verts.len(), Some(h));
            for &v in &l {
                touched_by[v] = Some(h);
            }
            holes[h].faces_added += faces.len() - before_f;
            holes[h].vertices_added += verts.len() - before_v;
            let (flipped, inner, seam) = patch_quality(&verts, &faces, before_f);
            holes[h].flipped_faces += flipped;
            holes[h].max_dihedral_deg = holes[h].max_dihedral_deg.max(inner);
            holes[h].max_seam_dihedral_deg = holes[h].max_seam_dihedral_deg.max(seam);
            if let Some(fr) = &patch.fairing {
                holes[h].fairing_residual = holes[h].fairing_residual.max(fr.residual);
            }
            holes[h].patches.push(patch);
        }
    }
    let out = compact(&verts, &faces);
    let t = Topology::build(&out);
    let n_loops = t.boundary_loops().len();
    let comps = t.face_components().1;
    let nm = t.non_manifold_edges().len() + t.non_manifold_vertices().len();
    if n_loops != 2 || comps != 1 || nm != 0 {
        return Err(HoleError::NotClean {
            loops: n_loops,
            components: comps,
            non_manifold: nm,
        });
    }
    let report = HoleReport {
        vertices_in: mesh.n_vertices(),
        faces_in: mesh.n_faces(),
        vertices_out: out.n_vertices(),
        faces_out: out.n_faces(),
        end_loops: [loops[e0].clone(), loops[e1].clone()],
        holes,
    };
    Ok((out, report))
}

fn pad(flags: &[bool], n: usize) -> Vec<bool> {
    let mut v = flags.to_vec();
    v.resize(n, false);
    v
}

/// The current loop holding any of `vertices` (a hole's original loop may have grown).
fn find_loop(loops: &[Vec<usize>], vertices: &[usize]) -> Option<usize> {
    let set: HashSet<usize> = vertices.iter().copied().collect();
    loops.iter().position(|l| l.iter().any(|v| set.contains(v)))
}

/// Triangulates, refines and fairs one boundary loop of (`verts`, `faces`), appending the
/// patch. `topo` is the topology of the faces before the patch.
fn fill_loop(
    verts: &mut Vec<Point3>,
    faces: &mut Vec<Face>,
    topo: &Topology,
    loop_vertices: &[usize],
    opts: &HoleOptions,
    hole: usize,
) -> Result<PatchReport, HoleError> {
    let n = loop_vertices.len();
    let pts: Vec<Point3> = loop_vertices.iter().map(|&v| verts[v]).collect();
    let outside: Vec<Option<Point3>> = (0..n)
        .map(|k| {
            let (a, b) = (loop_vertices[k], loop_vertices[(k + 1) % n]);
            let e = topo.find_edge(a, b)?;
            let f = topo.faces()[*topo.edges()[e].faces.first()?];
            f.iter().find(|&&w| w != a && w != b).map(|&w| verts[w])
        })
        .collect();
    let (local, tri_report) = triangulate::triangulate_loop(&pts, &outside, opts.max_dp_vertices)
        .map_err(|source| HoleError::Triangulation { hole, source })?;
    let mut patch: Vec<Face> = local
        .into_iter()
        .map(|t| t.map(|k| loop_vertices[k]))
        .collect();
    let on_loop: HashSet<usize> = loop_vertices.iter().copied().collect();
    let mut mesh_edges = HashSet::new();
    let mut sigma: HashMap<usize, f64> = HashMap::new();
    for &v in loop_vertices {
        let mut sum = 0.0;
        let mut count = 0;
        for w in topo.neighbors(v) {
            sum += dist(verts[v], verts[w]);
            count += 1;
            if on_loop.contains(&w) {
                mesh_edges.insert((v.min(w), v.max(w)));
            }
        }
        sigma.insert(v, if count > 0 { sum / count as f64 } else { 1.0 });
    }
    let first_new = verts.len();
    let refinement = opts.refine.then(|| {
        refine::refine_patch(
            verts,
            &mut patch,
            &mut sigma,
            &mesh_edges,
            opts.max_patch_vertices,
        )
    });
    let first_patch = faces.len();
    faces.extend(patch);
    let free: Vec<usize> = (first_new..verts.len()).collect();
    let mut fairing = None;
    if opts.fair && !free.is_empty() {
        // Refinement flipped edges on the flat initial patch; once faired, the patch is curved
        // and some of those choices make slivers across the curvature. Relaxing on the faired
        // positions and fairing again removes them (one round is enough in practice).
        for round in 0..2 {
            let rep = fair::fair_patch(verts, faces, &free, opts.fair_rings)
                .map_err(|source| HoleError::Fairing { hole, source })?;
            fairing = Some(rep);
            if round == 0 && refine::relax(verts, &mut faces[first_patch..], &mesh_edges) == 0 {
                break;
            }
        }
    }
    Ok(PatchReport {
        loop_length: n,
        triangulation: tri_report,
        refinement,
        fairing,
    })
}

/// Quality of the new faces (index >= `first_new`): how many have a normal pointing against a
/// neighbour's across an edge, and the largest angle (degrees) between the normals of two new
/// faces (patch smoothness) and of a new face and an old one (the seam).
fn patch_quality(verts: &[Point3], faces: &[Face], first_new: usize) -> (usize, f64, f64) {
    let topo = Topology::from_faces(verts.len(), faces);
    let normal = |f: &Face| triangle_normal(verts[f[0]], verts[f[1]], verts[f[2]]);
    let mut flipped = 0;
    let (mut inner, mut seam): (f64, f64) = (0.0, 0.0);
    for fi in first_new..faces.len() {
        let f = faces[fi];
        let n = normal(&f);
        let mut bad = false;
        for k in 0..3 {
            let Some(e) = topo.find_edge(f[k], f[(k + 1) % 3]) else {
                continue;
            };
            for &g in topo.edges()[e].faces.iter().filter(|&&g| g != fi) {
                let ng = normal(&faces[g]);
                let c = dot(n, ng) / (norm(n) * norm(ng));
                bad |= c < 0.0;
                if c.is_finite() {
                    let a = c.clamp(-1.0, 1.0).acos().to_degrees();
                    if g >= first_new {
                        inner = inner.max(a);
                    } else {
                        seam = seam.max(a);
                    }
                }
            }
        }
        flipped += usize::from(bad);
    }
    (flipped, inner, seam)
}

/// Drops unused vertices, keeping the order of the rest.
fn compact(verts: &[Point3], faces: &[Face]) -> Mesh {
    let mut used = vec![false; verts.len()];
    for f in faces {
        for &v in f {
            used[v] = true;
        }
    }
    let mut map = vec![usize::MAX; verts.len()];
    let mut out_v = Vec::with_capacity(verts.len());
    for (v, &u) in used.iter().enumerate() {
        if u {
            map[v] = out_v.len();
            out_v.push(verts[v]);
        }
    }
    let out_f: Vec<Face> = faces.iter().map(|f| f.map(|v| map[v])).collect();
    Mesh::new(out_v, out_f).expect("compacting a valid mesh keeps it valid")
}

#[cfg(test)]
mod tests;
