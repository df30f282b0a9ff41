//! Filling one boundary loop: triangulate, refine to the surrounding density, fair (twice, with
//! a relaxation between), split what still folds; and the quality measures of the new faces.

use std::collections::{HashMap, HashSet};

use super::{HoleError, HoleOptions, PatchReport, fair, refine, triangulate};
use crate::mesh::topology::Topology;
use crate::mesh::vec3::{dist, dot, norm, triangle_normal};
use crate::mesh::{Face, Mesh, Point3};

/// Triangulates, refines and fairs one boundary loop of (`verts`, `faces`), appending the
/// patch. `topo` is the topology of the faces before the patch; `release` are loop vertices the
/// fairing may move too.
pub(super) fn fill_loop(
    verts: &mut Vec<Point3>,
    faces: &mut Vec<Face>,
    topo: &Topology,
    loop_vertices: &[usize],
    release: &[usize],
    opts: &HoleOptions,
    hole: usize,
) -> Result<PatchReport, HoleError> {
    let n = loop_vertices.len();
    let distinct: HashSet<usize> = loop_vertices.iter().copied().collect();
    if distinct.len() != n {
        return Err(HoleError::PinchedLoop {
            hole,
            vertices: n,
            distinct: distinct.len(),
        });
    }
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
    let mut free: Vec<usize> = (first_new..verts.len()).collect();
    if !free.is_empty() {
        free.extend_from_slice(release);
    }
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
    if opts.fair {
        // A triangle spanned by three fixed loop vertices cannot move, and on a strongly curved
        // loop it may fold against its neighbour. Splitting it gives the fairing a free vertex
        // to lift the fold with.
        for _ in 0..4 {
            let bad = quality(verts, faces, first_patch).flipped;
            if bad.is_empty() {
                break;
            }
            for fi in bad {
                let [a, b, c] = faces[fi];
                let m = verts.len();
                verts.push(crate::mesh::vec3::scale(
                    crate::mesh::vec3::add(crate::mesh::vec3::add(verts[a], verts[b]), verts[c]),
                    1.0 / 3.0,
                ));
                faces[fi] = [a, b, m];
                faces.push([b, c, m]);
                faces.push([c, a, m]);
                free.push(m);
            }
            refine::relax(verts, &mut faces[first_patch..], &mesh_edges);
            let rep = fair::fair_patch(verts, faces, &free, opts.fair_rings)
                .map_err(|source| HoleError::Fairing { hole, source })?;
            fairing = Some(rep);
        }
    }
    Ok(PatchReport {
        loop_length: n,
        triangulation: tri_report,
        refinement,
        fairing,
    })
}

/// Quality of the new faces (index >= `first_new`).
pub(super) struct Quality {
    /// New faces whose normal points against a neighbour's across an edge.
    pub flipped: Vec<usize>,
    /// Largest angle between the normals of two adjacent new faces, degrees (smoothness).
    pub inner_deg: f64,
    /// Largest angle between the normals of a new face and an adjacent old one (the seam).
    pub seam_deg: f64,
}

pub(super) fn quality(verts: &[Point3], faces: &[Face], first_new: usize) -> Quality {
    // Only the new faces and those around their corners matter (local indices, `global` maps
    // them back).
    let corners: Vec<usize> = faces[first_new..].iter().flatten().copied().collect();
    let global = crate::mesh::topology::faces_near(verts.len(), faces, &corners, 0);
    let local: Vec<Face> = global.iter().map(|&f| faces[f]).collect();
    let topo = Topology::from_faces(verts.len(), &local);
    let normal = |f: &Face| triangle_normal(verts[f[0]], verts[f[1]], verts[f[2]]);
    let mut q = Quality {
        flipped: Vec::new(),
        inner_deg: 0.0,
        seam_deg: 0.0,
    };
    for (li, &fi) in global.iter().enumerate() {
        if fi < first_new {
            continue;
        }
        let f = faces[fi];
        let n = normal(&f);
        let mut bad = false;
        for k in 0..3 {
            let Some(e) = topo.find_edge(f[k], f[(k + 1) % 3]) else {
                continue;
            };
            for g in topo.edges()[e]
                .faces
                .iter()
                .filter(|&&g| g != li)
                .map(|&g| global[g])
            {
                let ng = normal(&faces[g]);
                let c = dot(n, ng) / (norm(n) * norm(ng));
                bad |= c < 0.0;
                if c.is_finite() {
                    let a = c.clamp(-1.0, 1.0).acos().to_degrees();
                    if g >= first_new {
                        q.inner_deg = q.inner_deg.max(a);
                    } else {
                        q.seam_deg = q.seam_deg.max(a);
                    }
                }
            }
        }
        if bad {
            q.flipped.push(fi);
        }
    }
    q
}

/// Drops unused vertices, keeping the order of the rest.
pub(super) fn compact(verts: &[Point3], faces: &[Face]) -> Mesh {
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
