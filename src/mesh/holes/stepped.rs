//! Stair-stepped caps: a solid's flat end, cut oblique to the voxel grid of a label image, comes
//! out of surface extraction as terraces whose faces take the grid's few normals, so no region of
//! one face normal finds it. Here the planes are grown on normals averaged over a few rings, then
//! widened to every face within one voxel step of the plane fitted to them; `caps.rs` then asks
//! the same four conditions, the crease seen on the wall's averaged normals. Only cores with
//! rough faces (at least one in twenty strays from its averaged normal by the rule's angle) are
//! widened: on a smooth surface the pass costs the averaging alone.

use super::caps::{self, Cap, CapReport, CapRule, Wall};
use super::classify::ProtrusionRule;
use crate::mesh::topology::Topology;
use crate::mesh::vec3::{add, dot, norm, normalize, scale, sub, triangle_normal};
use crate::mesh::{Mesh, Point3};

/// Twice the area times the unit normal, per face.
pub(super) fn area_vectors(mesh: &Mesh) -> Vec<Point3> {
    let p = mesh.vertices();
    mesh.faces()
        .iter()
        .map(|f| triangle_normal(p[f[0]], p[f[1]], p[f[2]]))
        .collect()
}

/// Unit face normals averaged over `rings` vertex rings, area weighted: each round sums the
/// faces' vectors at their corners, then each face the sums at its corners.
pub(super) fn smoothed_normals(mesh: &Mesh, rings: usize) -> Vec<Point3> {
    let mut n = area_vectors(mesh);
    let mut at_vertex = vec![[0.0; 3]; mesh.n_vertices()];
    for _ in 0..rings {
        at_vertex.fill([0.0; 3]);
        for (f, face) in mesh.faces().iter().enumerate() {
            for &v in face {
                at_vertex[v] = add(at_vertex[v], n[f]);
            }
        }
        for (f, face) in mesh.faces().iter().enumerate() {
            // Rescaled each round so the magnitudes stay near one face's.
            let s = face.iter().fold([0.0; 3], |s, &v| add(s, at_vertex[v]));
            n[f] = scale(s, 1.0 / 18.0);
        }
    }
    n.into_iter().map(normalize).collect()
}

/// The plane of `region`: its area-weighted centroid and the unit sum of its area vectors (the
/// normal of the rim's shadow, which a staircase's terraces and risers average out to).
fn fit_plane(mesh: &Mesh, area: &[Point3], region: &[usize]) -> Option<(Point3, Point3)> {
    let p = mesh.vertices();
    let (mut n, mut c, mut w) = ([0.0; 3], [0.0; 3], 0.0);
    for &f in region {
        let [a, b, d] = mesh.faces()[f].map(|v| p[v]);
        let da = norm(area[f]);
        n = add(n, area[f]);
        c = add(c, scale(add(add(a, b), d), da / 3.0));
        w += da;
    }
    (norm(n) > 0.0 && w > 0.0).then(|| (scale(c, 1.0 / w), normalize(n)))
}

/// No face across a side (a boundary side, or one whose two vertices are one index).
const NONE: u32 = u32::MAX;

/// Face adjacency flattened for the flood fills of the pass: per face, the face across each
/// side (`NONE` where there is none), and whether the face has a side that is not an interior
/// edge of exactly two faces (a region with such a face is never a cap: `caps::measure` refuses
/// a mesh boundary or a degenerate side inside). `None` when an edge has more than two faces
/// or an index does not fit in 32 bits; the pass then walks the topology itself.
fn face_neighbours(topo: &Topology) -> Option<(Vec<[u32; 3]>, Vec<bool>)> {
    let n = topo.faces().len();
    if n >= NONE as usize {
        return None;
    }
    let mut across = vec![[NONE; 3]; n];
    let mut open = vec![false; n];
    for f in 0..n {
        for (k, e) in topo.face_edges(f).into_iter().enumerate() {
            let Some(e) = e else {
                open[f] = true;
                continue;
            };
            match topo.edges()[e].faces[..] {
                [a, b] => across[f][k] = if a == f { b } else { a } as u32,
                [_] => open[f] = true,
                _ => return None,
            }
        }
    }
    Some((across, open))
}

/// What the stepped pass reads: the mesh, its normals raw and averaged, and the rule.
struct Pass<'a> {
    mesh: &'a Mesh,
    topo: &'a Topology,
    /// [`face_neighbours`] of `topo`, when it applies.
    adjacency: Option<(Vec<[u32; 3]>, Vec<bool>)>,
    area: Vec<Point3>,
    smooth: Vec<Point3>,
    rough: Vec<bool>,
    tol: f64,
    cos_max: f64,
    rule: &'a CapRule,
    protrusion: &'a ProtrusionRule,
}

impl Pass<'_> {
    /// Grows the core of `seed`: the faces joined to it through faces whose averaged normal is
    /// within the rule's angle of the seed's, not yet in another core; stamps them `id`.
    fn core(&self, seed: usize, id: usize, core_of: &mut [usize]) -> Vec<usize> {
        let n0 = self.smooth[seed];
        let mut core = vec![seed];
        core_of[seed] = id;
        let mut stack = vec![seed];
        while let Some(f) = stack.pop() {
            self.for_each_across(f, |g| {
                if core_of[g] == usize::MAX && dot(self.smooth[g], n0) >= self.cos_max {
                    core_of[g] = id;
                    core.push(g);
                    stack.push(g);
                }
            });
        }
        core
    }

    /// Calls `visit` with the faces across the sides of face `f`, side by side in the
    /// topology's order. Without the flat adjacency, `f` itself comes too (the faces of each
    /// side's edge); every caller has marked `f` already, so both walks visit the same faces.
    #[inline]
    fn for_each_across(&self, f: usize, mut visit: impl FnMut(usize)) {
        match &self.adjacency {
            Some((across, _)) => {
                for g in across[f] {
                    if g != NONE {
                        visit(g as usize);
                    }
                }
            }
            None => {
                for e in self.topo.face_edges(f).into_iter().flatten() {
                    for &g in &self.topo.edges()[e].faces {
                        visit(g);
                    }
                }
            }
        }
    }

    /// Whether face `f` has a side that is no interior edge of two faces (see
    /// [`face_neighbours`]); `false` when the flat adjacency does not apply.
    #[inline]
    fn is_open(&self, f: usize) -> bool {
        self.adjacency.as_ref().is_some_and(|(_, open)| open[f])
    }

    /// Whether a core is widened: big enough, with rough faces.
    fn widens(&self, core: &[usize]) -> bool {
        core.len() >= self.rule.min_faces
            && 20 * core.iter().filter(|&&f| self.rough[f]).count() >= core.len()
    }

    /// Widens a core twice: from the core on the core's plane, then from that region on its
    /// own plane (a core seeded off-centre tilts the first plane a little), never into a face
    /// in `remove`. Every widening stamps its faces in `member` with a fresh number (after
    /// `last_stamp`), so no stamp needs clearing. Returns the region and its stamp.
    ///
    /// The second widening stops, with an empty region, at the first face that has a mesh
    /// boundary (or a degenerate side): `caps::measure` would refuse the region for it anyway,
    /// and on an open tube most rough cores widen along the wall into an open end.
    fn widen(
        &self,
        core: Vec<usize>,
        remove: &[bool],
        member: &mut [usize],
        last_stamp: &mut usize,
    ) -> (Vec<usize>, usize) {
        let (p, faces) = (self.mesh.vertices(), self.mesh.faces());
        let mut stack = Vec::new();
        let mut region = core;
        for round in 0..2 {
            let Some((c, n)) = fit_plane(self.mesh, &self.area, &region) else {
                region.clear();
                break;
            };
            let within = |f: usize| {
                !remove[f]
                    && faces[f]
                        .iter()
                        .all(|&v| dot(sub(p[v], c), n).abs() <= self.tol)
            };
            let last = round == 1;
            *last_stamp += 1;
            let stamp = *last_stamp;
            let mut next: Vec<usize> = region.iter().copied().filter(|&f| within(f)).collect();
            if last && next.iter().any(|&f| self.is_open(f)) {
                region.clear();
                break;
            }
            for &f in &next {
                member[f] = stamp;
            }
            stack.extend_from_slice(&next);
            let mut open = false;
            while let Some(f) = stack.pop() {
                self.for_each_across(f, |g| {
                    if member[g] != stamp && within(g) {
                        member[g] = stamp;
                        open |= last && self.is_open(g);
                        next.push(g);
                        stack.push(g);
                    }
                });
                if open {
                    break;
                }
            }
            if open {
                stack.clear();
                region.clear();
                break;
            }
            region = next;
        }
        (region, *last_stamp)
    }

    /// Widens a core and measures the region against conditions 1-4 (`None`: it failed 1-3).
    fn measure(
        &self,
        core: Vec<usize>,
        remove: &[bool],
        member: &mut [usize],
        last_stamp: &mut usize,
    ) -> (Vec<usize>, Option<Cap>) {
        let (region, stamp) = self.widen(core, remove, member, last_stamp);
        if region.len() < self.rule.min_faces {
            return (region, None);
        }
        let wall = Wall::Averaged {
            area_vectors: &self.area,
            rings: self.rule.step_rings.max(1),
        };
        let cap = caps::measure(
            self.mesh,
            self.topo,
            wall,
            stamp,
            &region,
            member,
            self.rule,
            self.protrusion,
        )
        .map(|cap| Cap {
            stepped: true,
            ..cap
        });
        (region, cap)
    }
}

/// Opens the stair-stepped caps of `mesh` (see the module comment), after the flat ones.
///
/// Cores are seeded in face order and each widened region measured in turn; a region that
/// passes conditions 1-3 changes what later cores see (its faces seed no core, an opened cap's
/// faces join no region). Until the first such region nothing changes, so the cores are grown
/// first and all of them widened and measured in parallel; from the first region that passed
/// on, the pass goes on one core at a time. The result is the one-at-a-time pass's, whatever
/// the thread count.
pub(super) fn open_stepped(
    mesh: &Mesh,
    rule: &CapRule,
    protrusion: &ProtrusionRule,
) -> (Mesh, CapReport) {
    open_stepped_walking(mesh, rule, protrusion, true)
}

/// [`open_stepped`], on the flat face adjacency when `flat` (and it applies) or on the
/// topology's edges; the two give the same result (a test compares them).
fn open_stepped_walking(
    mesh: &Mesh,
    rule: &CapRule,
    protrusion: &ProtrusionRule,
    flat: bool,
) -> (Mesh, CapReport) {
    use rayon::prelude::*;
    let mut report = CapReport::default();
    let topo = mesh.topology();
    let n_faces = mesh.n_faces();
    let area = area_vectors(mesh);
    let smooth = smoothed_normals(mesh, rule.step_rings);
    let tol = rule.step_tol * caps::mean_edge(mesh, topo);
    let cos_max = rule.normal_deg.to_radians().cos();
    // A face is rough when its own normal strays from the averaged one by more than the rule's
    // angle: a terrace or riser of a staircase. A smooth surface's planes were the first pass's
    // to find, so a core without rough faces is not widened (that keeps the pass cheap there).
    let rough: Vec<bool> = area
        .iter()
        .zip(&smooth)
        .map(|(a, s)| dot(normalize(*a), *s) < cos_max)
        .collect();
    let adjacency = if flat { face_neighbours(topo) } else { None };
    let pass = Pass {
        mesh,
        topo,
        adjacency,
        area,
        smooth,
        rough,
        tol,
        cos_max,
        rule,
        protrusion,
    };
    // Cores partition the faces (one smoothed normal each).
    let mut core_of = vec![usize::MAX; n_faces];
    let mut widened: Vec<(usize, usize, Vec<usize>)> = Vec::new();
    let mut next_id = 0;
    for seed in 0..n_faces {
        if core_of[seed] != usize::MAX || norm(pass.area[seed]) == 0.0 {
            continue;
        }
        let core = pass.core(seed, next_id, &mut core_of);
        if pass.widens(&core) {
            widened.push((seed, next_id, core));
        }
        next_id += 1;
    }
    let no_remove = vec![false; n_faces];
    let passed: Vec<bool> = widened
        .par_iter()
        .map_init(
            || (vec![0usize; n_faces], 0usize),
            |(member, last_stamp), (_, _, core)| {
                pass.measure(core.clone(), &no_remove, member, last_stamp)
                    .1
                    .is_some()
            },
        )
        .collect();
    let Some(first) = passed.iter().position(|&p| p) else {
        return (mesh.clone(), report);
    };
    // One at a time from the first region that passed: the cores after it are grown again.
    let (first_seed, first_id, _) = widened[first];
    for c in &mut core_of {
        if *c != usize::MAX && *c > first_id {
            *c = usize::MAX;
        }
    }
    let mut member = vec![0usize; n_faces];
    let mut last_stamp = 0usize;
    // Faces of a region that passed conditions 1-3 seed no other (their cores would widen to
    // it again); a region that failed may be the wrong widening of a cap seeded elsewhere.
    let mut measured = vec![false; n_faces];
    let mut remove = vec![false; n_faces];
    let mut core = Some(widened.swap_remove(first).2);
    let mut next_id = first_id + 1;
    let mut seed = first_seed;
    loop {
        if let Some(core) = core.take() {
            let (region, cap) = pass.measure(core, &remove, &mut member, &mut last_stamp);
            if let Some(cap) = cap {
                for &f in &region {
                    measured[f] = true;
                }
                report.record(cap, &region, &mut remove);
            }
        }
        seed += 1;
        if seed >= n_faces {
            break;
        }
        if core_of[seed] != usize::MAX || measured[seed] || norm(pass.area[seed]) == 0.0 {
            continue;
        }
        let c = pass.core(seed, next_id, &mut core_of);
        next_id += 1;
        if pass.widens(&c) {
            core = Some(c);
        }
    }
    (caps::without(mesh, &remove, &report), report)
}

/// What [`open_stepped`] found, for probes and tests: every cap measured.
#[cfg(test)]
pub(super) fn stepped_caps(mesh: &Mesh, rule: &CapRule) -> Vec<caps::Cap> {
    open_stepped(mesh, rule, &ProtrusionRule::default()).1.caps
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::image::{Affine, Mask, extract};

    /// The surface of a voxelized solid cylinder (radius `r`, length `len`, flat ends) whose
    /// axis `axis` is oblique to a grid of `spacing` mm, as a label image's extraction gives it.
    fn voxel_tube(r: f64, len: f64, axis: Point3, spacing: [f64; 3]) -> Mesh {
        let a = normalize(axis);
        let half = 0.5 * len + r + 2.0;
        let dims = spacing.map(|s| (2.0 * half / s).ceil() as usize + 2);
        let mut mask = Mask::new(dims);
        let centre = [0.0; 3];
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let q = [
                        (i as f64 - 0.5 * dims[0] as f64) * spacing[0],
                        (j as f64 - 0.5 * dims[1] as f64) * spacing[1],
                        (k as f64 - 0.5 * dims[2] as f64) * spacing[2],
                    ];
                    let d = sub(q, centre);
                    let t = dot(d, a);
                    let radial = norm(sub(d, scale(a, t)));
                    if t.abs() <= 0.5 * len && radial <= r {
                        mask.set(i, j, k);
                    }
                }
            }
        }
        extract(&mask, &Affine::diagonal(spacing, [0.0; 3]))
            .unwrap()
            .mesh
    }

    #[test]
    fn both_stair_stepped_caps_of_a_voxelized_tube_are_opened() {
        let m = voxel_tube(10.0, 60.0, [0.35, -0.25, 1.0], [0.7, 0.7, 1.25]);
        assert!(Topology::build(&m).boundary_loops().is_empty());
        let (flat, _) = caps::open_flat(&m, &CapRule::default(), &ProtrusionRule::default());
        assert_eq!(flat.n_faces(), m.n_faces(), "no flat cap on a staircase");
        let (opened, report) =
            super::super::caps::open_caps(&m, &CapRule::default(), &ProtrusionRule::default());
        assert_eq!(report.opened, 2, "{report:#?}");
        let loops = Topology::build(&opened).boundary_loops();
        assert_eq!(loops.len(), 2);
        let axis = normalize([0.35, -0.25, 1.0]);
        let ends: Vec<&caps::Cap> = report.caps.iter().filter(|c| c.opened).collect();
        for cap in &ends {
            assert!(cap.stepped);
            assert!((cap.radius - 10.0).abs() < 1.0, "{cap:?}");
            assert!(dot(cap.normal, axis).abs() > 0.99, "{cap:?}");
        }
        // The two ends lie a tube's length apart, within a voxel step.
        let apart = dot(sub(ends[0].centroid, ends[1].centroid), axis).abs();
        assert!((apart - 60.0).abs() < 1.25, "{apart}");
    }

    /// `open_caps_beside` gives `open_caps`'s mesh and report, and `beside`'s result exactly
    /// when no cap opened: on a tube with stair-stepped caps, one with a flat cap and an open
    /// one, with one thread (where `beside` waits for the pass and is skipped once a cap opens)
    /// and with two.
    #[test]
    fn caps_opened_beside_other_work_are_the_caps_opened_alone() {
        use std::sync::atomic::{AtomicUsize, Ordering};
        let stepped = voxel_tube(10.0, 60.0, [0.35, -0.25, 1.0], [0.7, 0.7, 1.25]);
        let (flat_capped, _) = crate::mesh::holes::testmesh::cylinder_with_capped_side_tube();
        let open = crate::mesh::centerline::tests::bent_tube(12.0, 60.0, 48, 80);
        let (rule, protrusion) = (CapRule::default(), ProtrusionRule::default());
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            for (name, m, opens) in [
                ("stepped", &stepped, true),
                ("flat", &flat_capped, true),
                ("open", &open, false),
            ] {
                let (alone, alone_report) = caps::open_caps(m, &rule, &protrusion);
                let calls = AtomicUsize::new(0);
                let (beside, report, done, seconds) = pool.install(|| {
                    caps::open_caps_beside(m, &rule, &protrusion, |seen: &Mesh| {
                        calls.fetch_add(1, Ordering::Relaxed);
                        (seen.vertices().to_vec(), seen.faces().to_vec())
                    })
                });
                assert_eq!(report, alone_report, "{name}, {threads} thread(s)");
                assert_eq!(report.opened > 0, opens, "{name}");
                assert_eq!(beside.vertices(), alone.vertices(), "{name}");
                assert_eq!(beside.faces(), alone.faces(), "{name}");
                assert!(seconds >= 0.0);
                match done {
                    Some((v, f)) => {
                        assert!(!opens, "{name}: a result beside opened caps");
                        assert_eq!((&v[..], &f[..]), (alone.vertices(), alone.faces()));
                    }
                    None => assert!(opens, "{name}: no result though no cap opened"),
                }
                let called = calls.load(Ordering::Relaxed);
                if name == "flat" || (opens && threads == 1) {
                    assert_eq!(called, 0, "{name}: work done that was thrown away");
                }
                if !opens {
                    assert_eq!(called, 1, "{name}");
                }
            }
        }
    }

    #[test]
    fn a_terrace_on_a_voxel_wall_is_not_opened() {
        // A wide voxelized tube, capped far away: its wall has long terraces where it runs
        // nearly along a grid plane. Only the two real caps open.
        let m = voxel_tube(16.0, 40.0, [0.0, 0.2, 1.0], [0.7, 0.7, 1.25]);
        let (_, report) = caps::open_caps(&m, &CapRule::default(), &ProtrusionRule::default());
        assert!(report.opened <= 2, "{report:#?}");
        let axis = normalize([0.0, 0.2, 1.0]);
        for cap in report.caps.iter().filter(|c| c.opened) {
            assert!(
                dot(cap.normal, axis).abs() > 0.99,
                "a wall patch opened: {cap:?}"
            );
        }
    }

    #[test]
    fn a_flat_voxel_terrace_is_not_a_stepped_cap() {
        // A slab's top face with a raised square of three voxels: planar, creased, round, but
        // the front from its rim widens at once. (The slab's own broad faces may pass as caps
        // of a stubby prism; trimming refuses such a blob.)
        let spacing = [1.0, 1.0, 1.0];
        let mut mask = Mask::new([44, 44, 12]);
        for k in 1..6 {
            for j in 1..43 {
                for i in 1..43 {
                    mask.set(i, j, k);
                }
            }
        }
        for k in 6..9 {
            for j in 17..28 {
                for i in 17..28 {
                    mask.set(i, j, k);
                }
            }
        }
        let m = extract(&mask, &Affine::diagonal(spacing, [0.0; 3]))
            .unwrap()
            .mesh;
        let caps = stepped_caps(&m, &CapRule::default());
        assert!(
            caps.iter().all(|c| !c.opened || c.radius > 15.0),
            "{caps:#?}"
        );
    }

    /// The flat adjacency (with the early stop at open faces) and the walk over the topology's
    /// edges give the same caps and mesh: on closed voxel tubes (caps opened), on one with a
    /// cap cut open (boundaries, a stepped cap left), and on the bench's raw synthetic aorta
    /// (holes, ragged ends, nearly every core rough).
    #[test]
    fn the_flat_adjacency_gives_the_topology_walks_result() {
        let closed = voxel_tube(10.0, 60.0, [0.35, -0.25, 1.0], [0.7, 0.7, 1.25]);
        let axis = normalize([0.35, -0.25, 1.0]);
        let p = closed.vertices();
        let kept: Vec<crate::mesh::Face> = closed
            .faces()
            .iter()
            .copied()
            .filter(|f| f.iter().all(|&v| dot(p[v], axis) < 29.0))
            .collect();
        let half_open = Mesh::new(closed.vertices().to_vec(), kept).unwrap();
        let raw = crate::synth::generate(&crate::synth::SynthOptions {
            seed: 1,
            ..Default::default()
        })
        .unwrap()
        .mesh;
        let (raw, _) = crate::mesh::repair::repair(&raw, &Default::default()).unwrap();
        let rule = CapRule::default();
        let protrusion = ProtrusionRule::default();
        for (name, m) in [("closed", closed), ("half open", half_open), ("raw", raw)] {
            let (flat, _) = caps::open_flat(&m, &rule, &protrusion);
            let a = open_stepped_walking(&flat, &rule, &protrusion, true);
            let b = open_stepped_walking(&flat, &rule, &protrusion, false);
            assert_eq!(a.1, b.1, "{name}");
            assert_eq!(a.0, b.0, "{name}");
            if name == "closed" {
                assert_eq!(a.1.opened, 2, "{name}");
            }
        }
    }

    #[test]
    fn smoothed_normals_of_a_plane_are_its_normal() {
        let m = voxel_tube(10.0, 60.0, [0.35, -0.25, 1.0], [0.7, 0.7, 1.25]);
        let n = smoothed_normals(&m, 0);
        let raw = area_vectors(&m);
        for (a, b) in n.iter().zip(&raw) {
            assert!((dot(*a, normalize(*b)) - 1.0).abs() < 1e-12);
        }
    }
}

#[cfg(test)]
mod probe {
    use super::*;

    /// `cargo test --lib stepped::probe -- --ignored --nocapture`: the candidates on one of the
    /// image solids of issue 16.
    #[test]
    #[ignore]
    fn probe_voxel_caps() {
        let m = tests_voxel();
        let rule = CapRule::default();
        let t = std::time::Instant::now();
        let _ = caps::open_flat(&m, &rule, &ProtrusionRule::default());
        eprintln!("flat pass {:.3}s", t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        let _ = smoothed_normals(&m, 3);
        eprintln!("smoothing {:.3}s", t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        let (_, report) = caps::open_caps(&m, &rule, &ProtrusionRule::default());
        eprintln!(
            "{} faces, {:.3}s, opened {}",
            m.n_faces(),
            t.elapsed().as_secs_f64(),
            report.opened
        );
        for c in &report.caps {
            eprintln!(
                "  stepped {} faces {} r {:.2} crease {:.1} round {:.2} ratio {:.2} opened {} n {:?} c {:?}",
                c.stepped,
                c.faces,
                c.radius,
                c.crease_deg,
                c.roundness,
                c.protrusion.ratio,
                c.opened,
                c.normal,
                c.centroid
            );
        }
    }

    fn tests_voxel() -> Mesh {
        use crate::mesh::image::{Affine, Mask, extract};
        let (r, len, a, spacing) = (11.0, 70.0, normalize([0.3, -0.2, 1.0]), [0.7, 0.7, 1.25]);
        let half = 0.5 * len + r + 2.0;
        let dims = spacing.map(|s: f64| (2.0 * half / s).ceil() as usize + 2);
        let mut mask = Mask::new(dims);
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let q = [
                        (i as f64 - 0.5 * dims[0] as f64) * spacing[0],
                        (j as f64 - 0.5 * dims[1] as f64) * spacing[1],
                        (k as f64 - 0.5 * dims[2] as f64) * spacing[2],
                    ];
                    let t = dot(q, a);
                    if t.abs() <= 0.5 * len && norm(sub(q, scale(a, t))) <= r {
                        mask.set(i, j, k);
                    }
                }
            }
        }
        extract(&mask, &Affine::diagonal(spacing, [0.0; 3]))
            .unwrap()
            .mesh
    }
}
