//! `corrupt`: damages a mesh the way a poor scan would — round patches of surface missing, noise
//! along the normals, one end cut off along a wavy, oblique line — deterministically per seed.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::SynthError;
use super::noise::{displace_along_normals, vertex_normals};
use super::options::CorruptOptions;
use crate::mesh::{Face, Mesh, Point3, Topology, vec3};

/// Tries to find a seed face not yet removed before giving up on a patch.
const SEED_TRIES: usize = 200;
/// Passes of pinch removal; each removes faces, so a few always suffice in practice.
const MAX_PINCH_PASSES: usize = 20;

/// Returns a damaged copy of `mesh`: `opts.drop_share` of its area removed in `opts.n_patches`
/// round patches, one end (chosen by the seed) cut along a wavy line, vertices moved by Gaussian
/// noise along their normals; faces left around a pinched vertex are removed too, so a manifold
/// input stays manifold. Vertices no face uses are dropped.
pub fn corrupt(mesh: &Mesh, opts: &CorruptOptions) -> Result<Mesh, SynthError> {
    opts.validate()?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let points = mesh.vertices();
    let faces = mesh.faces();
    let mut keep = vec![true; faces.len()];
    if opts.drop_share > 0.0 {
        drop_patches(mesh, opts, &mut rng, &mut keep);
    }
    if opts.cut_end {
        cut_end(points, faces, opts, &mut rng, &mut keep);
    }
    let noise_seed: u64 = rng.random();
    remove_pinches(points.len(), faces, &mut keep);

    let kept: Vec<Face> = faces
        .iter()
        .zip(&keep)
        .filter(|&(_, &k)| k)
        .map(|(f, _)| *f)
        .collect();
    if kept.is_empty() {
        return Err(SynthError::NothingLeft);
    }
    // Kept vertices stay in their order, so an undamaged mesh keeps its indices.
    let mut used = vec![false; points.len()];
    for f in &kept {
        for &v in f {
            used[v] = true;
        }
    }
    let mut map = vec![usize::MAX; points.len()];
    let mut new_points = Vec::new();
    for (v, &u) in used.iter().enumerate() {
        if u {
            map[v] = new_points.len();
            new_points.push(points[v]);
        }
    }
    let new_faces: Vec<Face> = kept.iter().map(|f| f.map(|v| map[v])).collect();
    let normals = vertex_normals(&new_points, &new_faces);
    displace_along_normals(
        &mut new_points,
        &normals,
        opts.noise_mm,
        &mut ChaCha8Rng::seed_from_u64(noise_seed),
    );
    Mesh::new(new_points, new_faces).map_err(|_| SynthError::NothingLeft)
}

/// A face queued by distance from its patch's seed (min-heap through reversed order).
struct Queued {
    dist: f64,
    face: usize,
}

impl PartialEq for Queued {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Queued {}
impl PartialOrd for Queued {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Queued {
    fn cmp(&self, other: &Self) -> Ordering {
        // Ties broken by face index so the order never depends on the heap's internals.
        other
            .dist
            .total_cmp(&self.dist)
            .then_with(|| other.face.cmp(&self.face))
    }
}

/// Grows `n_patches` patches, each from an area-weighted random seed face outwards by distance
/// to the seed (so patches come out round on any mesh), until each holds its share of the area.
fn drop_patches(mesh: &Mesh, opts: &CorruptOptions, rng: &mut ChaCha8Rng, keep: &mut [bool]) {
    let (points, faces) = (mesh.vertices(), mesh.faces());
    let topo = Topology::build(mesh);
    let area: Vec<f64> = faces
        .iter()
        .map(|f| vec3::triangle_area(points[f[0]], points[f[1]], points[f[2]]))
        .collect();
    let centroid = |f: &Face| {
        vec3::scale(
            vec3::add(vec3::add(points[f[0]], points[f[1]]), points[f[2]]),
            1.0 / 3.0,
        )
    };
    let mut cumulative = Vec::with_capacity(area.len());
    let mut total = 0.0;
    for a in &area {
        total += a;
        cumulative.push(total);
    }
    let per_patch = opts.drop_share * total / opts.n_patches as f64;
    let mut queued = vec![false; faces.len()];
    for _ in 0..opts.n_patches {
        let seed = (0..SEED_TRIES).find_map(|_| {
            let x = rng.random_range(0.0..total);
            let f = cumulative.partition_point(|&c| c < x).min(faces.len() - 1);
            keep[f].then_some(f)
        });
        let Some(seed) = seed else { break };
        let origin = centroid(&faces[seed]);
        let mut heap = BinaryHeap::new();
        let mut touched = vec![seed];
        queued[seed] = true;
        heap.push(Queued {
            dist: 0.0,
            face: seed,
        });
        let mut taken = 0.0;
        while let Some(Queued { face, .. }) = heap.pop() {
            if taken >= per_patch {
                break;
            }
            if !keep[face] {
                continue;
            }
            keep[face] = false;
            taken += area[face];
            let f = faces[face];
            for k in 0..3 {
                let Some(e) = topo.find_edge(f[k], f[(k + 1) % 3]) else {
                    continue;
                };
                for &g in &topo.edges()[e].faces {
                    if !queued[g] && keep[g] {
                        queued[g] = true;
                        touched.push(g);
                        heap.push(Queued {
                            dist: vec3::dist(centroid(&faces[g]), origin),
                            face: g,
                        });
                    }
                }
            }
        }
        for g in touched {
            queued[g] = false;
        }
    }
}

/// Removes the faces beyond a wavy, oblique cut near one end of the mesh's longest axis.
fn cut_end(
    points: &[Point3],
    faces: &[Face],
    opts: &CorruptOptions,
    rng: &mut ChaCha8Rng,
    keep: &mut [bool],
) {
    let n = points.len() as f64;
    let mean = vec3::scale(
        points.iter().fold([0.0; 3], |acc, &p| vec3::add(acc, p)),
        1.0 / n,
    );
    let mut cov = nalgebra::Matrix3::<f64>::zeros();
    for &p in points {
        let d = nalgebra::Vector3::from(vec3::sub(p, mean));
        cov += d * d.transpose();
    }
    let eig = nalgebra::SymmetricEigen::new(cov / n);
    let imax = eig.eigenvalues.imax();
    let col = eig.eigenvectors.column(imax);
    let mut axis: Point3 = [col[0], col[1], col[2]];
    // Eigenvector signs are arbitrary; fix one, then let the seed choose the end.
    let ref_sign = if axis[0].abs() >= axis[1].abs().max(axis[2].abs()) {
        axis[0]
    } else if axis[1].abs() >= axis[2].abs() {
        axis[1]
    } else {
        axis[2]
    };
    if ref_sign < 0.0 {
        axis = vec3::scale(axis, -1.0);
    }
    if rng.random::<bool>() {
        axis = vec3::scale(axis, -1.0);
    }
    let helper = if axis[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let e1 = vec3::normalize(vec3::cross(axis, helper));
    let e2 = vec3::cross(axis, e1);
    let t_max = points
        .iter()
        .map(|&p| vec3::dot(vec3::sub(p, mean), axis))
        .fold(f64::MIN, f64::max);
    let alpha: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let beta: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    for (f, k) in faces.iter().zip(keep.iter_mut()) {
        let c = vec3::scale(
            vec3::add(vec3::add(points[f[0]], points[f[1]]), points[f[2]]),
            1.0 / 3.0,
        );
        let d = vec3::sub(c, mean);
        let phi = vec3::dot(d, e2).atan2(vec3::dot(d, e1));
        let cut = t_max
            - opts.cut_depth_mm
            - opts.cut_wave_mm * (0.6 * (phi - alpha).cos() + 0.4 * (2.0 * phi + beta).sin());
        if vec3::dot(d, axis) > cut {
            *k = false;
        }
    }
}

/// Removes every kept face around a vertex whose kept faces no longer form one fan, until none
/// is left.
fn remove_pinches(n_vertices: usize, faces: &[Face], keep: &mut [bool]) {
    for _ in 0..MAX_PINCH_PASSES {
        let index: Vec<usize> = (0..faces.len()).filter(|&f| keep[f]).collect();
        let kept: Vec<Face> = index.iter().map(|&f| faces[f]).collect();
        let topo = Topology::from_faces(n_vertices, &kept);
        let bad = topo.non_manifold_vertices();
        if bad.is_empty() {
            return;
        }
        for v in bad {
            for &local in topo.vertex_faces(v) {
                keep[index[local]] = false;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{SynthOptions, generate};

    fn case() -> Mesh {
        generate(&SynthOptions {
            target_faces: 20_000,
            noise_mm: 0.0,
            n_holes: 0,
            ..SynthOptions::with_seed(21)
        })
        .unwrap()
        .mesh
    }

    fn area(m: &Mesh) -> f64 {
        let p = m.vertices();
        m.faces()
            .iter()
            .map(|f| vec3::triangle_area(p[f[0]], p[f[1]], p[f[2]]))
            .sum()
    }

    #[test]
    fn drops_about_the_asked_share_in_patches_and_stays_manifold() {
        let mesh = case();
        let opts = CorruptOptions {
            seed: 3,
            drop_share: 0.2,
            n_patches: 5,
            noise_mm: 0.0,
            cut_end: false,
            ..CorruptOptions::default()
        };
        let out = corrupt(&mesh, &opts).unwrap();
        let share = 1.0 - area(&out) / area(&mesh);
        assert!((0.19..0.23).contains(&share), "dropped {share}");
        let t = Topology::build(&out);
        assert!(t.non_manifold_vertices().is_empty());
        assert!(t.non_manifold_edges().is_empty());
        let before = Topology::build(&mesh).boundary_loops().len();
        let after = t.boundary_loops().len();
        assert!(
            after > before,
            "patches open new loops ({before} -> {after})"
        );
        assert!(
            after <= before + 5 + 3,
            "about one loop per patch, got {after}"
        );
        assert_eq!(corrupt(&mesh, &opts).unwrap(), out, "seeded");
        assert_ne!(
            corrupt(&mesh, &CorruptOptions { seed: 4, ..opts }).unwrap(),
            out
        );
    }

    #[test]
    fn end_cut_shortens_one_end_along_a_non_planar_line() {
        let mesh = case();
        let opts = CorruptOptions {
            seed: 9,
            drop_share: 0.0,
            noise_mm: 0.0,
            cut_depth_mm: 8.0,
            cut_wave_mm: 3.0,
            ..CorruptOptions::default()
        };
        let out = corrupt(&mesh, &opts).unwrap();
        let lost = 1.0 - area(&out) / area(&mesh);
        // 8 mm of an ~80 mm tube, give or take the wave and the oblique ends.
        assert!((0.04..0.2).contains(&lost), "lost {lost}");
        let t = Topology::build(&out);
        assert!(t.non_manifold_vertices().is_empty());
        // The longest loop of the result is the new cut: its points spread along the axis.
        let loops = t.boundary_loops();
        let p = out.vertices();
        let len = |l: &Vec<usize>| -> f64 {
            (0..l.len())
                .map(|i| vec3::dist(p[l[i]], p[l[(i + 1) % l.len()]]))
                .sum()
        };
        assert_eq!(loops.len(), Topology::build(&mesh).boundary_loops().len());
        let longest = loops
            .iter()
            .max_by(|a, b| len(a).total_cmp(&len(b)))
            .unwrap();
        assert!(len(longest) > 60.0);
    }

    #[test]
    fn noise_moves_every_vertex_and_bad_options_are_refused() {
        let mesh = case();
        let opts = CorruptOptions {
            drop_share: 0.0,
            cut_end: false,
            noise_mm: 0.2,
            ..CorruptOptions::default()
        };
        let out = corrupt(&mesh, &opts).unwrap();
        assert_eq!(out.faces(), mesh.faces());
        let moved = out
            .vertices()
            .iter()
            .zip(mesh.vertices())
            .filter(|(a, b)| vec3::dist(**a, **b) > 0.0)
            .count();
        assert_eq!(moved, mesh.n_vertices());
        for bad in [
            CorruptOptions {
                drop_share: 0.95,
                ..opts.clone()
            },
            CorruptOptions {
                drop_share: 0.1,
                n_patches: 0,
                ..opts.clone()
            },
            CorruptOptions {
                noise_mm: -1.0,
                ..opts.clone()
            },
            CorruptOptions {
                cut_end: true,
                cut_depth_mm: 0.0,
                ..opts.clone()
            },
        ] {
            assert!(corrupt(&mesh, &bad).is_err(), "{bad:?}");
        }
    }
}
