//! Hole filling with stump and branch removal (SPEC 1.2 stage 2, paper 3.1.1): every boundary
//! loop but the tube's two open ends is a hole; type 1 is filled directly, type 2 (a protruding
//! stump or branch) is cut off at its base first. Result: one manifold tube with two loops.
//!
//! Per hole: classify by the protrusion rule (`classify.rs`, where the rule is documented), cut
//! a stump past the junction's flare (`stump.rs`), then fill (`fill.rs`): triangulate
//! (`triangulate.rs`), refine to the surrounding edge length (`refine.rs`), fair by a
//! thin-plate solve (`fair.rs`). A type-1 patch meets its loop exactly; a stump's cut loop is
//! moved with the fairing, since it is an iso-line across the flare rather than data.

pub mod caps;
pub mod classify;
pub mod ends;
pub mod fair;
mod fill;
pub mod refine;
mod stepped;
pub mod stump;
pub mod triangulate;

#[cfg(test)]
pub(crate) mod testmesh;

use std::collections::HashSet;

pub use caps::{CapReport, CapRule};
pub use classify::{HoleKind, Protrusion, ProtrusionRule};
pub use ends::EndLoops;
pub use fair::FairReport;
pub use refine::RefineReport;
pub use triangulate::{TriangulateError, TriangulateReport};

use crate::linalg::sparse::SolveError;
use crate::mesh::topology::Topology;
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
    /// Which flat caps are opened before filling (`caps.rs`; the pipeline runs `open_caps`).
    pub caps: CapRule,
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
            caps: CapRule::default(),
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
    /// Faces removed with the stump (0 for type 1); an earlier, overlapping cut's patch counts too.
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
    /// Flat caps found and opened before filling (by `open_caps`; empty when it did not run).
    #[serde(default)]
    pub caps: CapReport,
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
    #[error(
        "hole {hole}: its loop of {vertices} vertices passes {} vertex(es) twice (a pinch where \
         two holes touch); repair the mesh (split bow-tie vertices) first",
        vertices - distinct
    )]
    PinchedLoop {
        hole: usize,
        vertices: usize,
        distinct: usize,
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

/// Opens the flat caps of `mesh` by `opts.caps` (see `caps.rs`), measuring each opened rim with
/// `opts.rule`: run it before `fill_holes` on a closed or capped mesh.
pub fn open_caps(mesh: &Mesh, opts: &HoleOptions) -> (Mesh, CapReport) {
    caps::open_caps(mesh, &opts.caps, &opts.rule)
}

/// [`open_caps`] with `beside` run next to it on the mesh as it is when no cap opens; `Some` of
/// its result when none did, and the cap passes' seconds (see [`caps::open_caps_beside`]).
pub fn open_caps_beside<T: Send>(
    mesh: &Mesh,
    opts: &HoleOptions,
    beside: impl FnOnce(&Mesh) -> T + Send,
) -> (Mesh, CapReport, Option<T>, f64) {
    caps::open_caps_beside(mesh, &opts.caps, &opts.rule, beside)
}

/// Fills every hole of a repaired, single-component, manifold tube; the two end loops stay open.
///
/// Holes are classified on the input mesh (type 2 first, so a stump cut swallows nearby small
/// holes instead of filling them twice), then cut and filled one at a time. The output has the
/// input's vertices first (unused ones dropped) and is checked to be one manifold surface with
/// exactly two boundary loops.
pub fn fill_holes(mesh: &Mesh, opts: &HoleOptions) -> Result<(Mesh, HoleReport), HoleError> {
    let topo = mesh.topology();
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
    let components = topo.n_face_components();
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
    // The loops are classified on the input, independently of each other: in parallel, in loop
    // order (the result does not depend on the thread count).
    let hole_loops: Vec<&Vec<usize>> = loops
        .iter()
        .enumerate()
        .filter(|(li, _)| *li != e0 && *li != e1)
        .map(|(_, l)| l)
        .collect();
    let protrusions: Vec<Protrusion> = {
        use rayon::prelude::*;
        hole_loops
            .par_iter()
            .map(|l| classify::classify_loop(mesh, topo, l, &opts.rule).0)
            .collect()
    };
    let mut holes: Vec<HoleFill> = Vec::new();
    for (l, p) in hole_loops.into_iter().zip(protrusions) {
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
    // Whether a cut or fill has changed the working faces (until then the input's topology is
    // theirs).
    let mut changed = false;
    for h in order {
        // A type-1 hole that no earlier cut or fill has touched is still its input loop (a fill
        // adds faces only inside its own loop): no whole-mesh topology is needed to find it.
        let untouched = holes[h].kind != HoleKind::Stump
            && holes[h]
                .loop_vertices
                .iter()
                .all(|&v| touched_by[v].is_none());
        let mut to_fill: Vec<Vec<usize>> = Vec::new();
        if untouched {
            to_fill.push(holes[h].loop_vertices.clone());
        } else {
            let rebuilt;
            let topo = if changed {
                rebuilt = Topology::from_faces(verts.len(), &faces);
                &rebuilt
            } else {
                topo
            };
            let current = topo.boundary_loops();
            let Some(li) = find_loop(&current, &holes[h].loop_vertices) else {
                holes[h].absorbed_by = holes[h].loop_vertices.iter().find_map(|&v| touched_by[v]);
                continue;
            };
            if holes[h].kind == HoleKind::Stump {
                let p = &holes[h].protrusion;
                if !p.rejoined {
                    return Err(HoleError::BranchBaseNotFound {
                        hole: h,
                        searched_mm: p.rejoin_distance,
                    });
                }
                // Until a cut or fill changes them, the working faces are the input's.
                let copy;
                let work = if changed {
                    copy = Mesh::new(verts.clone(), faces.clone())
                        .expect("the working faces index the working vertices");
                    &copy
                } else {
                    mesh
                };
                let remove =
                    stump_cut_faces(work, topo, &current[li], p, &pad(&protected, verts.len()))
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
                changed = true;
                holes[h].faces_removed = n_before - faces.len();
                for l in crate::mesh::topology::boundary_loops_of(verts.len(), &faces) {
                    let is_end = l.iter().all(|&v| protected.get(v) == Some(&true));
                    if !is_end && l.iter().any(|v| affected.contains(v)) {
                        to_fill.push(l);
                    }
                }
            } else {
                to_fill.push(current[li].clone());
            }
        }
        for l in to_fill {
            // `fill_loop` reads only the loop's one-rings: the faces around it are enough.
            let near: Vec<Face> = crate::mesh::topology::faces_near(verts.len(), &faces, &l, 0)
                .into_iter()
                .map(|f| faces[f])
                .collect();
            let topo = Topology::from_faces(verts.len(), &near);
            let before_v = verts.len();
            let before_f = faces.len();
            // A stump's cut loop is an iso-line across the junction's flare, not data worth
            // keeping exactly: it moves with the fairing (the surface beyond stays fixed), which
            // smooths the seam and lifts folds where the cut notches the flare.
            let release: Vec<usize> = if holes[h].kind == HoleKind::Stump {
                l.iter()
                    .copied()
                    .filter(|&v| !protected.get(v).copied().unwrap_or(false))
                    .collect()
            } else {
                Vec::new()
            };
            let patch = fill::fill_loop(&mut verts, &mut faces, &topo, &l, &release, opts, h)?;
            changed = true;
            touched_by.resize(verts.len(), Some(h));
            for &v in &l {
                touched_by[v] = Some(h);
            }
            holes[h].faces_added += faces.len() - before_f;
            holes[h].vertices_added += verts.len() - before_v;
            let q = fill::quality(&verts, &faces, before_f);
            holes[h].flipped_faces += q.flipped.len();
            holes[h].max_dihedral_deg = holes[h].max_dihedral_deg.max(q.inner_deg);
            holes[h].max_seam_dihedral_deg = holes[h].max_seam_dihedral_deg.max(q.seam_deg);
            if let Some(fr) = &patch.fairing {
                holes[h].fairing_residual = holes[h].fairing_residual.max(fr.residual);
            }
            holes[h].patches.push(patch);
        }
    }
    let out = fill::compact(&verts, &faces);
    let t = out.topology();
    let n_loops = t.boundary_loops().len();
    let comps = t.n_face_components();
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
        caps: CapReport::default(),
    };
    Ok((out, report))
}

/// The faces (a flag per face of `mesh`) that removing a type-2 stump takes off: those whose
/// geodesic distance from its loop `loop_vertices` is below the protrusion's `cut_distance`,
/// never touching a `protected` vertex (the tube's ends). `fill_holes` cuts stumps with it; the
/// fit's coverage uses it to tell a scan's branch stubs from its wall.
pub fn stump_cut_faces(
    mesh: &Mesh,
    topo: &Topology,
    loop_vertices: &[usize],
    protrusion: &Protrusion,
    protected: &[bool],
) -> Result<Vec<bool>, stump::CutError> {
    // Only faces whose mean distance is below the cut are removed, so no corner of one is
    // farther than three cuts: the fronts stop there.
    let limit = 3.0 * protrusion.cut_distance + 1e-9;
    let roles = vec![crate::mesh::geodesic::Role::Free; mesh.n_vertices()];
    let mut phi =
        crate::mesh::geodesic::dijkstra_within(mesh, topo, loop_vertices, &roles, limit).dist;
    for d in &mut phi {
        if *d > limit {
            *d = f64::INFINITY;
        }
    }
    stump::stump_faces(
        topo,
        &phi,
        protrusion.cut_distance,
        loop_vertices,
        protected,
    )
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

#[cfg(test)]
mod tests;
