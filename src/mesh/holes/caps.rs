//! Flat caps (CFD-ready models close the tube's ends and every branch end with a planar disk):
//! found as planar regions of the surface and opened into boundary loops, so that the ends and
//! the branches they close are handled like open ones (stump removal, trimming).
//!
//! The rule. Faces are grown into regions of one plane: a face joins a region across an edge when
//! its unit normal is within `normal_deg` of the region seed's and its corners lie within
//! `plane_tol` mean edge lengths of the seed's plane. A region is a *cap* when
//! 1. it is a disk (one rim loop, Euler characteristic 1, no mesh boundary inside it) of at least
//!    `min_faces` faces whose rim has at least 6 vertices;
//! 2. its rim is a crease: the mean angle, weighted by rim edge length, between the region's
//!    normal and the normals of the wall faces just outside the rim is at least `crease_deg`
//!    (a cap meets its tube at about 90 degrees; a flat spot on a smooth wall has no crease);
//! 3. it is round: `4 pi A / L^2 >= min_roundness` (area A, rim length L; 1 for a circle);
//! 4. the surface leaving the rim is a tube: with the region removed, the rim is a loop that the
//!    protrusion rule of `classify.rs` calls type 2 (its geodesic front keeps the loop's girth
//!    for at least `tau` loop radii). A stair-step terrace of a voxel surface passes 1-3, but the
//!    front from its rim widens at once, so it stays.
//!
//! Every cap is removed (its faces only; vertices keep their indices), leaving one loop each.
//!
//! A second pass (`stepped.rs`, on what the first left) finds the stair-stepped caps of
//! surfaces extracted from label images: the regions are grown on face normals averaged over
//! `step_rings` rings and widened to the faces within `step_tol` of their fitted plane (one voxel
//! step), the crease is measured on the wall's normals averaged the same way, and the area is
//! the region's shadow on its plane; conditions 1-4 are the same.

use super::classify::{self, HoleKind, Protrusion, ProtrusionRule};
use crate::mesh::topology::Topology;
use crate::mesh::vec3::{add, dist, dot, norm, normalize, scale, sub, triangle_normal};
use crate::mesh::{Face, Mesh, Point3};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// Thresholds of the cap rule (see the module comment).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct CapRule {
    /// Open caps at all (default true).
    pub open: bool,
    /// Largest angle between a region face's normal and the seed's, degrees (default 10: the
    /// caps of a deformed model are planar only to a few degrees).
    pub normal_deg: f64,
    /// Largest distance of a region corner from the seed's plane, in mean edge lengths
    /// (default 0.5).
    pub plane_tol: f64,
    /// Fewest faces of a cap (default 4).
    pub min_faces: usize,
    /// Smallest mean rim crease, degrees (default 60; a cap meets its tube at about 90).
    pub crease_deg: f64,
    /// Smallest isoperimetric quotient `4 pi A / L^2` (default 0.5).
    pub min_roundness: f64,
    /// Look for stair-stepped caps too (default true; see the module comment).
    pub stepped: bool,
    /// Rings of faces the stepped pass averages normals over (default 3).
    pub step_rings: usize,
    /// Largest distance of a stepped region's corner from its fitted plane, in mean edge
    /// lengths (default 1: one voxel step).
    pub step_tol: f64,
}

impl Default for CapRule {
    fn default() -> Self {
        Self {
            open: true,
            normal_deg: 10.0,
            plane_tol: 0.5,
            min_faces: 4,
            crease_deg: 60.0,
            min_roundness: 0.5,
            stepped: true,
            step_rings: 3,
            step_tol: 1.0,
        }
    }
}

/// One planar region that passed conditions 1-3, with the measures of the rule.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Cap {
    /// Faces of the region (input face indices).
    pub faces: usize,
    /// Area, mm^2, and equivalent radius `sqrt(A / pi)`, mm.
    pub area: f64,
    pub radius: f64,
    /// Centroid (mm) and unit outward normal of the region.
    pub centroid: Point3,
    pub normal: Point3,
    /// Rim vertices, rim length (mm), mean rim crease (degrees), roundness `4 pi A / L^2`.
    pub rim_vertices: usize,
    pub rim_length: f64,
    pub crease_deg: f64,
    pub roundness: f64,
    /// The protrusion rule measured on the rim with the region removed.
    pub protrusion: Protrusion,
    /// Whether it was opened (condition 4 held).
    pub opened: bool,
    /// Found by the stair-stepped pass.
    #[serde(default)]
    pub stepped: bool,
}

/// What cap opening did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CapReport {
    /// Every planar region that passed conditions 1-3, opened or not.
    pub caps: Vec<Cap>,
    pub opened: usize,
    pub faces_removed: usize,
}

impl CapReport {
    /// Records a measured region; an opened cap's faces are marked in `remove`.
    pub(super) fn record(&mut self, cap: Cap, region: &[usize], remove: &mut [bool]) {
        if cap.opened {
            for &f in region {
                remove[f] = true;
            }
            self.opened += 1;
            self.faces_removed += region.len();
        }
        self.caps.push(cap);
    }

    /// Adds a later pass's caps and counts to this report.
    fn absorb(&mut self, later: CapReport) {
        self.caps.extend(later.caps);
        self.opened += later.opened;
        self.faces_removed += later.faces_removed;
    }
}

/// Opens the flat caps of `mesh` (see the module comment for the rule), then the stair-stepped
/// ones. The result has the same vertices (cap interiors become unused) and the faces without
/// the caps'; when nothing is opened it is the input.
pub fn open_caps(mesh: &Mesh, rule: &CapRule, protrusion: &ProtrusionRule) -> (Mesh, CapReport) {
    let (flat, report) = open_flat(mesh, rule, protrusion);
    stepped_after_flat(flat, report, rule, protrusion)
}

/// [`open_caps`], with `beside` run on the mesh as it is when no cap opens, next to the
/// stair-stepped pass (the longest part of cap opening, and one that leaves a core idle for
/// much of its time): `Some` of its result when no cap opened, so the caller goes on from there
/// without waiting. When the first pass opens a cap, `beside` does not run; when only the second
/// does, its result is dropped (`None`; it is not even computed when no other core took it up
/// before the pass ended) and the caller redoes that work on the opened mesh.
/// The mesh and report are [`open_caps`]'s, whatever `beside` does; the seconds are the cap
/// passes' own (not `beside`'s).
pub fn open_caps_beside<T: Send>(
    mesh: &Mesh,
    rule: &CapRule,
    protrusion: &ProtrusionRule,
    beside: impl FnOnce(&Mesh) -> T + Send,
) -> (Mesh, CapReport, Option<T>, f64) {
    let started = Instant::now();
    let (flat, mut report) = open_flat(mesh, rule, protrusion);
    if report.opened > 0 {
        let (out, report) = stepped_after_flat(flat, report, rule, protrusion);
        return (out, report, None, started.elapsed().as_secs_f64());
    }
    if !rule.open || !rule.stepped {
        let seconds = started.elapsed().as_secs_f64();
        let done = beside(&flat);
        return (flat, report, Some(done), seconds);
    }
    // When no core is free, `beside` runs after the pass on the same thread (nobody stole it),
    // and then only if the pass opened no cap: no work is thrown away on a busy pool.
    let opened_any = AtomicBool::new(false);
    let ((out, stepped, seconds), done) = rayon::join(
        || {
            let (out, stepped) = super::stepped::open_stepped(&flat, rule, protrusion);
            opened_any.store(stepped.opened > 0, Ordering::Release);
            (out, stepped, started.elapsed().as_secs_f64())
        },
        || (!opened_any.load(Ordering::Acquire)).then(|| beside(&flat)),
    );
    let done = done.filter(|_| stepped.opened == 0);
    report.absorb(stepped);
    (out, report, done, seconds)
}

/// The stair-stepped pass on the first pass's result, its caps added to the first's report.
fn stepped_after_flat(
    flat: Mesh,
    mut report: CapReport,
    rule: &CapRule,
    protrusion: &ProtrusionRule,
) -> (Mesh, CapReport) {
    if !rule.open || !rule.stepped {
        return (flat, report);
    }
    let (out, stepped) = super::stepped::open_stepped(&flat, rule, protrusion);
    report.absorb(stepped);
    (out, report)
}

/// The first pass: caps whose faces lie in one plane.
pub(super) fn open_flat(
    mesh: &Mesh,
    rule: &CapRule,
    protrusion: &ProtrusionRule,
) -> (Mesh, CapReport) {
    let mut report = CapReport::default();
    if !rule.open {
        return (mesh.clone(), report);
    }
    let topo = mesh.topology();
    let normals = face_normals(mesh);
    let (regions, region_of) = planar_regions(mesh, topo, &normals, rule);
    let mut remove = vec![false; mesh.n_faces()];
    for (id, region) in regions {
        let Some(cap) = measure(
            mesh,
            topo,
            Wall::Faces(&normals),
            id,
            &region,
            &region_of,
            rule,
            protrusion,
        ) else {
            continue;
        };
        report.record(cap, &region, &mut remove);
    }
    (without(mesh, &remove, &report), report)
}

/// `mesh` without the faces marked in `remove`; the input itself when nothing (or everything)
/// was opened.
pub(super) fn without(mesh: &Mesh, remove: &[bool], report: &CapReport) -> Mesh {
    if report.opened == 0 || report.faces_removed == mesh.n_faces() {
        return mesh.clone();
    }
    let faces: Vec<Face> = mesh
        .faces()
        .iter()
        .zip(remove)
        .filter(|(_, r)| !**r)
        .map(|(f, _)| *f)
        .collect();
    Mesh::new(mesh.vertices().to_vec(), faces).expect("a subset of valid faces")
}

/// Mean edge length, mm.
pub(super) fn mean_edge(mesh: &Mesh, topo: &Topology) -> f64 {
    let p = mesh.vertices();
    let sum: f64 = topo
        .edges()
        .iter()
        .map(|e| dist(p[e.v[0]], p[e.v[1]]))
        .sum();
    sum / topo.edges().len().max(1) as f64
}

/// How the rule sees the wall just outside a region's rim.
#[derive(Debug, Clone, Copy)]
pub(super) enum Wall<'a> {
    /// Each outside face's unit normal (the region's faces lie in one plane).
    Faces(&'a [Point3]),
    /// The summed area vectors of the outside faces within `rings` vertex rings of each one (a
    /// stair-stepped surface, whose single faces take the grid's normals); the region's area is
    /// then its shadow on its plane, not the terraces' and risers' sum.
    Averaged {
        area_vectors: &'a [Point3],
        rings: usize,
    },
}

impl Wall<'_> {
    /// The wall's unit normal at face `f` outside the region stamped `id`.
    fn normal(&self, topo: &Topology, f: usize, id: usize, region_of: &[usize]) -> Point3 {
        match *self {
            Wall::Faces(normals) => normals[f],
            Wall::Averaged {
                area_vectors,
                rings,
            } => {
                let mut seen = std::collections::HashSet::from([f]);
                let mut frontier = vec![f];
                let mut sum = area_vectors[f];
                for _ in 0..rings {
                    let mut next = Vec::new();
                    for &g in &frontier {
                        for &v in &topo.faces()[g] {
                            for &h in topo.vertex_faces(v) {
                                if region_of[h] != id && seen.insert(h) {
                                    sum = add(sum, area_vectors[h]);
                                    next.push(h);
                                }
                            }
                        }
                    }
                    frontier = next;
                }
                normalize(sum)
            }
        }
    }
}

/// Unit normal of every face (zero for a degenerate face).
fn face_normals(mesh: &Mesh) -> Vec<Point3> {
    let p = mesh.vertices();
    mesh.faces()
        .iter()
        .map(|f| normalize(triangle_normal(p[f[0]], p[f[1]], p[f[2]])))
        .collect()
}

/// Regions of one plane, seeded in face order (so the result is deterministic): those of at
/// least `min_faces` faces with their ids, and the region id of every face.
fn planar_regions(
    mesh: &Mesh,
    topo: &Topology,
    normals: &[Point3],
    rule: &CapRule,
) -> (Vec<(usize, Vec<usize>)>, Vec<usize>) {
    let p = mesh.vertices();
    let tol = rule.plane_tol * mean_edge(mesh, topo);
    let cos_max = rule.normal_deg.to_radians().cos();
    let mut region_of = vec![usize::MAX; mesh.n_faces()];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    let mut next_id = 0;
    for seed in 0..mesh.n_faces() {
        if region_of[seed] != usize::MAX || norm(normals[seed]) == 0.0 {
            continue;
        }
        let (n0, p0) = (normals[seed], p[mesh.faces()[seed][0]]);
        let id = next_id;
        next_id += 1;
        let mut region = vec![seed];
        region_of[seed] = id;
        stack.push(seed);
        while let Some(f) = stack.pop() {
            for e in topo.face_edges(f).into_iter().flatten() {
                for &g in &topo.edges()[e].faces {
                    if region_of[g] != usize::MAX
                        || dot(normals[g], n0) < cos_max
                        || mesh.faces()[g]
                            .iter()
                            .any(|&v| dot(sub(p[v], p0), n0).abs() > tol)
                    {
                        continue;
                    }
                    region_of[g] = id;
                    region.push(g);
                    stack.push(g);
                }
            }
        }
        if region.len() >= rule.min_faces {
            out.push((id, region));
        }
    }
    (out, region_of)
}

/// Measures region `id` against the rule; `None` when it fails conditions 1-3. Cheap tests
/// first (size, crease, roundness, one rim loop), the geodesic fronts last.
#[allow(clippy::too_many_arguments)]
pub(super) fn measure(
    mesh: &Mesh,
    topo: &Topology,
    wall: Wall<'_>,
    id: usize,
    region: &[usize],
    region_of: &[usize],
    rule: &CapRule,
    protrusion: &ProtrusionRule,
) -> Option<Cap> {
    let p = mesh.vertices();
    let faces = mesh.faces();
    let mut area = 0.0;
    let mut normal_sum = [0.0; 3];
    let mut centroid_sum = [0.0; 3];
    for &f in region {
        let [a, b, c] = faces[f].map(|v| p[v]);
        let n = triangle_normal(a, b, c);
        let da = 0.5 * norm(n);
        area += da;
        normal_sum = add(normal_sum, n);
        centroid_sum = add(centroid_sum, scale(add(add(a, b), c), da / 3.0));
    }
    let normal = normalize(normal_sum);
    let centroid = scale(centroid_sum, 1.0 / area.max(1e-300));
    // Rim edges (directed as in the region's faces), each with the face outside it.
    let mut rim_next: std::collections::HashMap<usize, usize> = std::collections::HashMap::new();
    let mut outside: Vec<(usize, f64)> = Vec::new();
    let mut rim_length = 0.0;
    let mut inner_edges = 0usize;
    for &f in region {
        let fv = faces[f];
        for (k, e) in topo.face_edges(f).into_iter().enumerate() {
            let e = e?;
            let fs = &topo.edges()[e].faces;
            if fs.len() != 2 {
                // A mesh boundary (or a non-manifold edge) inside: not a closed cap.
                return None;
            }
            let other = if fs[0] == f { fs[1] } else { fs[0] };
            if region_of[other] == id {
                inner_edges += 1;
                continue;
            }
            let (a, b) = (fv[k], fv[(k + 1) % 3]);
            if rim_next.insert(a, b).is_some() {
                return None; // two rim edges leave one vertex: a pinched rim
            }
            let len = dist(p[a], p[b]);
            rim_length += len;
            outside.push((other, len));
        }
    }
    if let Wall::Averaged { .. } = wall {
        area = 0.5 * norm(normal_sum);
    }
    let roundness = 4.0 * std::f64::consts::PI * area / (rim_length * rim_length).max(1e-300);
    if roundness < rule.min_roundness || rim_next.len() < 6 {
        return None;
    }
    // The crease across the rim, after the cheap tests (an averaged wall costs a few rings per
    // rim edge).
    let crease: f64 = outside
        .iter()
        .map(|&(other, len)| {
            len * dot(wall.normal(topo, other, id, region_of), normal)
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees()
        })
        .sum();
    let crease_deg = crease / rim_length.max(1e-300);
    if crease_deg < rule.crease_deg {
        return None;
    }
    // Condition 1: the rim edges form one loop and the region is a disk (V - E + F = 1).
    let start = *rim_next.keys().min()?;
    let mut rim = vec![start];
    let mut v = rim_next[&start];
    while v != start {
        if rim.len() > rim_next.len() {
            return None;
        }
        rim.push(v);
        v = *rim_next.get(&v)?;
    }
    if rim.len() != rim_next.len() {
        return None;
    }
    let mut used: Vec<usize> = region.iter().flat_map(|&f| faces[f]).collect();
    used.sort_unstable();
    used.dedup();
    let n_edges = inner_edges / 2 + rim.len();
    if used.len() as i64 - n_edges as i64 + region.len() as i64 != 1 {
        return None;
    }
    // Condition 4: the fronts from the rim, with the cap's interior taken out. A short search
    // (just past `tau` radii) settles most candidates; a cap gets the full measurement.
    let mut blocked = vec![false; mesh.n_vertices()];
    for &v in &used {
        blocked[v] = true;
    }
    for &v in &rim {
        blocked[v] = false;
    }
    let short = ProtrusionRule {
        max_radii: protrusion.tau + 1.0,
        ..*protrusion
    };
    let (mut pr, _) = classify::classify_loop_within(mesh, topo, &rim, &short, Some(&blocked));
    if pr.kind == HoleKind::Stump {
        pr = classify::classify_loop_within(mesh, topo, &rim, protrusion, Some(&blocked)).0;
    }
    Some(Cap {
        faces: region.len(),
        area,
        radius: (area / std::f64::consts::PI).sqrt(),
        centroid,
        normal,
        rim_vertices: rim.len(),
        rim_length,
        crease_deg,
        roundness,
        opened: pr.kind == HoleKind::Stump,
        protrusion: pr,
        stepped: false,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A closed tube along z (radius `r`, length `len`) with flat caps fanned to a centre vertex;
    /// with `bump`, a flat-topped shallow dome spot on the wall (a plateau, not a cap).
    fn capped_tube(r: f64, len: f64, n: usize, k: usize) -> Mesh {
        let mut v = Vec::new();
        for i in 0..=k {
            for j in 0..n {
                let a = std::f64::consts::TAU * j as f64 / n as f64;
                v.push([r * a.cos(), r * a.sin(), len * i as f64 / k as f64]);
            }
        }
        let id = |i: usize, j: usize| i * n + j % n;
        let mut f = Vec::new();
        for i in 0..k {
            for j in 0..n {
                f.push([id(i, j), id(i, j + 1), id(i + 1, j + 1)]);
                f.push([id(i, j), id(i + 1, j + 1), id(i + 1, j)]);
            }
        }
        // Caps: an inner ring at half radius, then a centre, so each cap has 3n faces.
        for (ring, z, outward) in [(0, 0.0, -1.0), (k, len, 1.0)] {
            let base = v.len();
            for j in 0..n {
                let a = std::f64::consts::TAU * j as f64 / n as f64;
                v.push([0.5 * r * a.cos(), 0.5 * r * a.sin(), z]);
            }
            let c = v.len();
            v.push([0.0, 0.0, z]);
            for j in 0..n {
                let (o0, o1) = (id(ring, j), id(ring, j + 1));
                let (i0, i1) = (base + j, base + (j + 1) % n);
                let tris = [[o0, i1, o1], [o0, i0, i1], [i0, c, i1]];
                for t in tris {
                    f.push(if outward > 0.0 { t } else { [t[0], t[2], t[1]] });
                }
            }
        }
        Mesh::new(v, f).unwrap()
    }

    #[test]
    fn both_caps_of_a_closed_tube_are_opened() {
        let m = capped_tube(10.0, 80.0, 48, 40);
        assert!(Topology::build(&m).boundary_loops().is_empty());
        let (opened, report) = open_caps(&m, &CapRule::default(), &ProtrusionRule::default());
        assert_eq!(report.opened, 2, "{report:#?}");
        assert_eq!(report.faces_removed, 2 * 3 * 48);
        for cap in &report.caps {
            assert!((cap.crease_deg - 90.0).abs() < 1.0, "{cap:?}");
            assert!(cap.roundness > 0.95, "{cap:?}");
            assert!((cap.normal[2].abs() - 1.0).abs() < 1e-12, "{cap:?}");
        }
        let loops = Topology::build(&opened).boundary_loops();
        assert_eq!(loops.len(), 2);
        assert!(loops.iter().all(|l| l.len() == 48));
    }

    #[test]
    fn a_capped_side_branch_is_opened_into_a_stump_loop() {
        let (capped, _) = crate::mesh::holes::testmesh::cylinder_with_capped_side_tube();
        assert_eq!(Topology::build(&capped).boundary_loops().len(), 2);
        let (opened, report) = open_caps(&capped, &CapRule::default(), &ProtrusionRule::default());
        assert_eq!(report.opened, 1, "{report:#?}");
        assert_eq!(report.caps[0].protrusion.kind, HoleKind::Stump);
        assert!((report.caps[0].radius - 3.0).abs() < 0.3, "{report:#?}");
        assert_eq!(Topology::build(&opened).boundary_loops().len(), 3);
        // With the rule switched off nothing changes.
        let off = CapRule {
            open: false,
            ..CapRule::default()
        };
        let (same, r) = open_caps(&capped, &off, &ProtrusionRule::default());
        assert_eq!((same.n_faces(), r.opened), (capped.n_faces(), 0));
    }

    #[test]
    fn a_smooth_open_tube_has_no_caps() {
        let m = crate::mesh::centerline::tests::bent_tube(12.0, 60.0, 48, 80);
        let (out, report) = open_caps(&m, &CapRule::default(), &ProtrusionRule::default());
        assert_eq!(report.opened, 0, "{report:#?}");
        assert_eq!(out.n_faces(), m.n_faces());
    }

    #[test]
    fn a_flat_terrace_on_a_wall_is_not_a_cap() {
        // A plane with a square plateau raised by a vertical step: planar, creased and round
        // enough, but the front from its rim widens at once (the rim is not a tube's end).
        let n = 40;
        let mut v = Vec::new();
        for j in 0..=n {
            for i in 0..=n {
                let (x, y) = (i as f64 - 20.0, j as f64 - 20.0);
                let z = if x.abs() <= 5.0 && y.abs() <= 5.0 {
                    3.0
                } else {
                    0.0
                };
                v.push([x, y, z]);
            }
        }
        let id = |i: usize, j: usize| j * (n + 1) + i;
        let mut f = Vec::new();
        for j in 0..n {
            for i in 0..n {
                f.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                f.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        let m = Mesh::new(v, f).unwrap();
        let (_, report) = open_caps(&m, &CapRule::default(), &ProtrusionRule::default());
        assert_eq!(report.opened, 0, "{report:#?}");
    }
}

#[cfg(test)]
mod probe {
    use super::*;
    #[test]
    #[ignore]
    fn probe_real() {
        let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/aorta");
        for (name, fmt) in [
            ("med_lib/aorta.stl", crate::mesh::io::Format::Stl),
            ("aorta_lib/V2_aorta.stl", crate::mesh::io::Format::Stl),
            (
                "synthaorta/synthaorta_case002.obj",
                crate::mesh::io::Format::Obj,
            ),
        ] {
            let bytes = std::fs::read(dir.join(name)).unwrap();
            let m = crate::mesh::io::read(&bytes, fmt, &Default::default()).unwrap();
            let (m, _) = crate::mesh::repair::repair(&m, &Default::default()).unwrap();
            let topo = Topology::build(&m);
            let rule = CapRule::default();
            let normals = face_normals(&m);
            let (regions, region_of) = planar_regions(&m, &topo, &normals, &rule);
            eprintln!("{name}: {} regions", regions.len());
            let t = std::time::Instant::now();
            let mut n = 0;
            for (id, r) in &regions {
                if let Some(c) = measure(
                    &m,
                    &topo,
                    Wall::Faces(&normals),
                    *id,
                    r,
                    &region_of,
                    &rule,
                    &ProtrusionRule::default(),
                ) {
                    n += 1;
                    eprintln!(
                        "  faces {} r {:.2} crease {:.1} round {:.2} ratio {:.2} rejoined {} opened {} n {:?} c {:?}",
                        c.faces,
                        c.radius,
                        c.crease_deg,
                        c.roundness,
                        c.protrusion.ratio,
                        c.protrusion.rejoined,
                        c.opened,
                        c.normal,
                        c.centroid
                    );
                }
            }
            eprintln!("  {n} candidates in {:.2}s", t.elapsed().as_secs_f64());
        }
    }
}
