//! Exact nearest-point-on-mesh queries: a bounding-volume hierarchy over a mesh's triangles
//! (`MeshLocator`) and the distance statistics that fitting and evaluation report.
//!
//! Why a hand-written BVH rather than `kiddo`: kiddo indexes points, and a k-d tree over triangle
//! centroids needs a search radius padded by the largest triangle's size. Preprocessed aortas mix
//! fine walls with a few large triangles (hole fills, flat caps), so that padding would make every
//! query scan many triangles. A BVH over the triangles' boxes prunes with exact box distances
//! whatever the triangle sizes, and is about 150 lines.

use super::vec3::{add, cross, dot, scale, sub};
use super::{Face, Mesh, Point3};
use rayon::prelude::*;

/// The nearest point of a mesh to a query point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosestPoint {
    /// The nearest point on the surface (mm).
    pub point: Point3,
    /// Index of the face it lies on (into the mesh's `faces()`).
    pub face: usize,
    /// Barycentric coordinates of `point` in that face, in the face's vertex order; they are
    /// non-negative and sum to 1.
    pub bary: [f64; 3],
    /// Euclidean distance from the query to `point` (mm).
    pub distance: f64,
}

/// Leaves hold at most this many triangles: small enough to prune well, large enough that the
/// tree stays shallow.
const LEAF_SIZE: usize = 4;

/// One BVH node: a box, and either a leaf range of `order` or two children. The left child is
/// always the next node (depth-first layout); `right` is stored.
#[derive(Debug, Clone, Copy)]
struct Node {
    min: Point3,
    max: Point3,
    /// Leaf: first index into `order`. Inner: index of the right child.
    index: u32,
    /// Leaf: number of triangles (> 0). Inner: 0.
    count: u32,
}

/// Nearest-point queries against a fixed triangle mesh.
///
/// Owns a copy of the mesh's vertices and faces, so it can live beside (or outlive) the mesh.
/// Queries take `&self` and allocate nothing, so one locator serves many rayon threads.
/// Degenerate faces (zero area, even repeated vertices) are handled as segments or points.
#[derive(Debug, Clone)]
pub struct MeshLocator {
    vertices: Vec<Point3>,
    faces: Vec<Face>,
    nodes: Vec<Node>,
    /// Face indices in leaf order.
    order: Vec<u32>,
}

impl MeshLocator {
    /// Builds the hierarchy: O(n log n) in the number of faces (median splits along the longest
    /// axis of the centroids' box).
    pub fn new(mesh: &Mesh) -> Self {
        let vertices = mesh.vertices().to_vec();
        let faces = mesh.faces().to_vec();
        let boxes: Vec<(Point3, Point3)> = faces
            .iter()
            .map(|f| {
                let [a, b, c] = f.map(|i| vertices[i]);
                (
                    std::array::from_fn(|k| a[k].min(b[k]).min(c[k])),
                    std::array::from_fn(|k| a[k].max(b[k]).max(c[k])),
                )
            })
            .collect();
        let centroids: Vec<Point3> = boxes
            .iter()
            .map(|(lo, hi)| std::array::from_fn(|k| 0.5 * (lo[k] + hi[k])))
            .collect();
        let mut order: Vec<u32> = (0..faces.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * faces.len() / LEAF_SIZE + 1);
        build(&mut nodes, &mut order, 0, &boxes, &centroids);
        Self {
            vertices,
            faces,
            nodes,
            order,
        }
    }

    pub fn n_faces(&self) -> usize {
        self.faces.len()
    }

    pub fn vertices(&self) -> &[Point3] {
        &self.vertices
    }

    pub fn faces(&self) -> &[Face] {
        &self.faces
    }

    /// The exact nearest point of the mesh to `p`.
    pub fn closest(&self, p: Point3) -> ClosestPoint {
        self.search(p, f64::INFINITY)
            .expect("a mesh has at least one face, so an unbounded search finds one")
    }

    /// The nearest point if it is within `max_distance` (mm) of `p`, else `None`. Faster than
    /// `closest` when most queries are far (ICP outlier rejection), since whole subtrees beyond
    /// the bound are skipped.
    pub fn closest_within(&self, p: Point3, max_distance: f64) -> Option<ClosestPoint> {
        if max_distance.is_nan() || max_distance < 0.0 {
            return None;
        }
        self.search(p, max_distance * max_distance)
    }

    /// `closest` for every point, in parallel (rayon); output order matches `points`.
    pub fn closest_many(&self, points: &[Point3]) -> Vec<ClosestPoint> {
        points.par_iter().map(|&p| self.closest(p)).collect()
    }

    /// Branch-and-bound descent: nearer child first, subtrees whose box is no nearer than the
    /// best so far are skipped. `bound2` is the squared distance beyond which nothing counts.
    fn search(&self, p: Point3, bound2: f64) -> Option<ClosestPoint> {
        let mut best2 = bound2;
        let mut best: Option<(usize, Point3, [f64; 3])> = None;
        // Median splits keep the depth near log2(n / LEAF_SIZE), far below 64 for any mesh
        // that fits in memory; each level leaves at most one pending sibling on the stack.
        let mut stack: [(u32, f64); 64] = [(0, 0.0); 64];
        let mut top = 0usize;
        let root_d2 = box_dist2(p, &self.nodes[0]);
        if root_d2 > best2 {
            return None;
        }
        stack[0] = (0, root_d2);
        top += 1;
        while top > 0 {
            top -= 1;
            let (ni, d2) = stack[top];
            if d2 > best2 {
                continue;
            }
            let node = &self.nodes[ni as usize];
            if node.count > 0 {
                let start = node.index as usize;
                for &fi in &self.order[start..start + node.count as usize] {
                    let f = self.faces[fi as usize];
                    let (q, bary) = closest_point_on_triangle(
                        p,
                        self.vertices[f[0]],
                        self.vertices[f[1]],
                        self.vertices[f[2]],
                    );
                    let e = sub(q, p);
                    let qd2 = dot(e, e);
                    if qd2 <= best2 {
                        best2 = qd2;
                        best = Some((fi as usize, q, bary));
                    }
                }
            } else {
                let left = ni + 1;
                let right = node.index;
                let dl = box_dist2(p, &self.nodes[left as usize]);
                let dr = box_dist2(p, &self.nodes[right as usize]);
                let (near, dn, far, df) = if dl <= dr {
                    (left, dl, right, dr)
                } else {
                    (right, dr, left, dl)
                };
                if df <= best2 {
                    stack[top] = (far, df);
                    top += 1;
                }
                if dn <= best2 {
                    stack[top] = (near, dn);
                    top += 1;
                }
            }
        }
        best.map(|(face, point, bary)| ClosestPoint {
            point,
            face,
            bary,
            distance: best2.sqrt(),
        })
    }
}

/// Builds the subtree for `order[..]` (which starts at `offset` in the full order array) and
/// returns its node index.
fn build(
    nodes: &mut Vec<Node>,
    order: &mut [u32],
    offset: usize,
    boxes: &[(Point3, Point3)],
    centroids: &[Point3],
) -> u32 {
    let mut min = [f64::INFINITY; 3];
    let mut max = [f64::NEG_INFINITY; 3];
    let mut cmin = [f64::INFINITY; 3];
    let mut cmax = [f64::NEG_INFINITY; 3];
    for &fi in order.iter() {
        let (lo, hi) = boxes[fi as usize];
        let c = centroids[fi as usize];
        for k in 0..3 {
            min[k] = min[k].min(lo[k]);
            max[k] = max[k].max(hi[k]);
            cmin[k] = cmin[k].min(c[k]);
            cmax[k] = cmax[k].max(c[k]);
        }
    }
    let me = nodes.len() as u32;
    nodes.push(Node {
        min,
        max,
        index: offset as u32,
        count: order.len() as u32,
    });
    if order.len() <= LEAF_SIZE {
        return me;
    }
    let axis = (0..3)
        .max_by(|&a, &b| (cmax[a] - cmin[a]).total_cmp(&(cmax[b] - cmin[b])))
        .unwrap_or(0);
    let mid = order.len() / 2;
    order.select_nth_unstable_by(mid, |&a, &b| {
        centroids[a as usize][axis].total_cmp(&centroids[b as usize][axis])
    });
    let (lo, hi) = order.split_at_mut(mid);
    build(nodes, lo, offset, boxes, centroids);
    let right = build(nodes, hi, offset + mid, boxes, centroids);
    nodes[me as usize].index = right;
    nodes[me as usize].count = 0;
    me
}

/// Squared distance from `p` to the node's box (0 inside).
fn box_dist2(p: Point3, node: &Node) -> f64 {
    (0..3)
        .map(|k| {
            let d = (node.min[k] - p[k]).max(p[k] - node.max[k]).max(0.0);
            d * d
        })
        .sum()
}

/// The point of triangle (a, b, c) nearest to `p`, with its barycentric coordinates
/// (weights of a, b, c; non-negative, summing to 1).
///
/// Voronoi-region walk over the vertices, edges and face (Ericson, *Real-Time Collision
/// Detection*, 5.1.5). Triangles whose sine of the angle at `a` is below 1e-6 are treated as
/// their three edges, where the region formulas would divide by (almost) zero; the answer then
/// differs from the exact one by at most the sliver's width.
pub fn closest_point_on_triangle(p: Point3, a: Point3, b: Point3, c: Point3) -> (Point3, [f64; 3]) {
    let ab = sub(b, a);
    let ac = sub(c, a);
    let n = cross(ab, ac);
    let (lab, lac) = (dot(ab, ab), dot(ac, ac));
    if dot(n, n) <= 1e-12 * lab * lac {
        return closest_on_edges(p, a, b, c);
    }
    let ap = sub(p, a);
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, [1.0, 0.0, 0.0]);
    }
    let bp = sub(p, b);
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (b, [0.0, 1.0, 0.0]);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (add(a, scale(ab, v)), [1.0 - v, v, 0.0]);
    }
    let cp = sub(p, c);
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (c, [0.0, 0.0, 1.0]);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (add(a, scale(ac, w)), [1.0 - w, 0.0, w]);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (add(b, scale(sub(c, b), w)), [0.0, 1.0 - w, w]);
    }
    let denom = 1.0 / (va + vb + vc);
    let v = vb * denom;
    let w = vc * denom;
    (add(a, add(scale(ab, v), scale(ac, w))), [1.0 - v - w, v, w])
}

/// Nearest point over the three edges of a (degenerate) triangle.
fn closest_on_edges(p: Point3, a: Point3, b: Point3, c: Point3) -> (Point3, [f64; 3]) {
    let mut best = (a, [1.0, 0.0, 0.0], f64::INFINITY);
    for (i, j, x, y) in [(0, 1, a, b), (1, 2, b, c), (2, 0, c, a)] {
        let xy = sub(y, x);
        let len2 = dot(xy, xy);
        let t = if len2 > 0.0 {
            (dot(sub(p, x), xy) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = add(x, scale(xy, t));
        let e = sub(q, p);
        let d2 = dot(e, e);
        if d2 < best.2 {
            let mut bary = [0.0; 3];
            bary[i] = 1.0 - t;
            bary[j] += t;
            best = (q, bary, d2);
        }
    }
    (best.0, best.1)
}

/// Summary of point-to-surface distances (mm), as fitting and evaluation report them.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DistanceStats {
    /// Number of points measured.
    pub n_points: usize,
    /// Root mean square distance.
    pub rms: f64,
    /// 95th percentile (linear interpolation between order statistics, as NumPy's default).
    pub p95: f64,
    pub max: f64,
    pub mean: f64,
    /// Fraction of points (0..=1) whose distance is at most 1 mm.
    pub within_1mm: f64,
}

/// Distances from each point of `from` to the surface behind `to`, summarized. Computed in
/// parallel. For an empty `from` every figure is 0 and `n_points` is 0.
pub fn distance_stats(from: &[Point3], to: &MeshLocator) -> DistanceStats {
    let distances: Vec<f64> = from.par_iter().map(|&p| to.closest(p).distance).collect();
    stats_of(distances)
}

/// Summary of a list of non-negative distances (mm); consumes it to sort in place.
pub fn stats_of(mut distances: Vec<f64>) -> DistanceStats {
    let n = distances.len();
    if n == 0 {
        return DistanceStats {
            n_points: 0,
            rms: 0.0,
            p95: 0.0,
            max: 0.0,
            mean: 0.0,
            within_1mm: 0.0,
        };
    }
    distances.sort_unstable_by(f64::total_cmp);
    let sum: f64 = distances.iter().sum();
    let sum2: f64 = distances.iter().map(|d| d * d).sum();
    let within = distances.partition_point(|&d| d <= 1.0);
    let rank = 0.95 * (n - 1) as f64;
    let lo = rank.floor() as usize;
    let hi = (lo + 1).min(n - 1);
    let p95 = distances[lo] + (rank - lo as f64) * (distances[hi] - distances[lo]);
    DistanceStats {
        n_points: n,
        rms: (sum2 / n as f64).sqrt(),
        p95,
        max: distances[n - 1],
        mean: sum / n as f64,
        within_1mm: within as f64 / n as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::vec3::dist;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_point(rng: &mut ChaCha8Rng, half: f64) -> Point3 {
        std::array::from_fn(|_| rng.random_range(-half..half))
    }

    /// A soup of random triangles of very unequal sizes, some degenerate on purpose.
    fn random_mesh(rng: &mut ChaCha8Rng, n_faces: usize) -> Mesh {
        let mut vertices = Vec::new();
        let mut faces = Vec::new();
        for i in 0..n_faces {
            let c = random_point(rng, 10.0);
            let size = if i % 17 == 0 { 6.0 } else { 0.4 };
            let v0 = vertices.len();
            for _ in 0..3 {
                vertices.push(add(c, random_point(rng, size)));
            }
            match i % 23 {
                // Collinear, and a triangle that repeats a vertex index.
                0 => {
                    vertices[v0 + 2] = add(
                        vertices[v0],
                        scale(sub(vertices[v0 + 1], vertices[v0]), 0.3),
                    )
                }
                1 => {
                    faces.push([v0, v0, v0 + 1]);
                    continue;
                }
                _ => {}
            }
            faces.push([v0, v0 + 1, v0 + 2]);
        }
        Mesh::new(vertices, faces).unwrap()
    }

    fn brute_force(mesh: &Mesh, p: Point3) -> (usize, f64) {
        let v = mesh.vertices();
        mesh.faces()
            .iter()
            .enumerate()
            .map(|(fi, f)| {
                let (q, _) = closest_point_on_triangle(p, v[f[0]], v[f[1]], v[f[2]]);
                (fi, dist(p, q))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap()
    }

    #[test]
    fn locator_agrees_with_brute_force_on_random_meshes() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for n_faces in [1, 3, 5, 40, 700] {
            let mesh = random_mesh(&mut rng, n_faces);
            let locator = MeshLocator::new(&mesh);
            for _ in 0..300 {
                let p = random_point(&mut rng, 14.0);
                let got = locator.closest(p);
                let (_, want) = brute_force(&mesh, p);
                assert!(
                    (got.distance - want).abs() <= 1e-12 * (1.0 + want),
                    "n_faces {n_faces}: locator {} vs brute force {want}",
                    got.distance
                );
                // The reported face, barycentrics and point agree with each other.
                let f = mesh.faces()[got.face];
                let v = mesh.vertices();
                let rebuilt: Point3 =
                    std::array::from_fn(|k| (0..3).map(|i| got.bary[i] * v[f[i]][k]).sum::<f64>());
                assert!(dist(rebuilt, got.point) < 1e-9);
                assert!((dist(p, got.point) - got.distance).abs() < 1e-12);
                assert!(got.bary.iter().all(|&w| w >= -1e-12));
                assert!((got.bary.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn closest_within_respects_the_bound() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mesh = random_mesh(&mut rng, 200);
        let locator = MeshLocator::new(&mesh);
        for _ in 0..300 {
            let p = random_point(&mut rng, 20.0);
            let exact = locator.closest(p);
            let bound = rng.random_range(0.0..4.0);
            match locator.closest_within(p, bound) {
                Some(c) => assert!(c.distance <= bound && c.distance == exact.distance),
                None => assert!(exact.distance > bound),
            }
        }
        assert!(locator.closest_within([0.0; 3], f64::NAN).is_none());
    }

    #[test]
    fn closest_many_matches_single_queries() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mesh = random_mesh(&mut rng, 300);
        let locator = MeshLocator::new(&mesh);
        let points: Vec<Point3> = (0..500).map(|_| random_point(&mut rng, 12.0)).collect();
        let many = locator.closest_many(&points);
        for (p, c) in points.iter().zip(&many) {
            assert_eq!(locator.closest(*p), *c);
        }
    }

    #[test]
    fn locator_is_shareable_across_threads() {
        fn assert_send_sync<T: Send + Sync>() {}
        assert_send_sync::<MeshLocator>();
    }

    #[test]
    fn point_triangle_known_answers() {
        let (a, b, c) = ([0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]);
        let check = |p: Point3, want: Point3, bary: [f64; 3]| {
            let (q, w) = closest_point_on_triangle(p, a, b, c);
            assert!(dist(q, want) < 1e-14, "{p:?}: got {q:?}, want {want:?}");
            for k in 0..3 {
                assert!(
                    (w[k] - bary[k]).abs() < 1e-14,
                    "{p:?}: bary {w:?} vs {bary:?}"
                );
            }
        };
        check([0.5, 0.5, 3.0], [0.5, 0.5, 0.0], [0.5, 0.25, 0.25]); // above the face
        check([-1.0, -1.0, 1.0], a, [1.0, 0.0, 0.0]); // vertex regions
        check([3.0, -0.5, 0.0], b, [0.0, 1.0, 0.0]);
        check([-0.1, 5.0, -2.0], c, [0.0, 0.0, 1.0]);
        check([1.0, -3.0, 0.0], [1.0, 0.0, 0.0], [0.5, 0.5, 0.0]); // edge regions
        check([-3.0, 1.5, 1.0], [0.0, 1.5, 0.0], [0.25, 0.0, 0.75]);
        check([2.0, 2.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.5, 0.5]);
        // A zero-area triangle behaves as its longest segment.
        let (q, w) = closest_point_on_triangle([1.0, 1.0, 0.0], a, b, [1.0, 0.0, 0.0]);
        assert!(dist(q, [1.0, 0.0, 0.0]) < 1e-14);
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-14);
        let (q, _) = closest_point_on_triangle([1.0, 1.0, 1.0], a, a, a);
        assert_eq!(q, a);
    }

    #[test]
    fn point_triangle_is_no_farther_than_any_sample_of_the_triangle() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..200 {
            let [a, b, c] = std::array::from_fn(|_| random_point(&mut rng, 3.0));
            let p = random_point(&mut rng, 5.0);
            let (q, _) = closest_point_on_triangle(p, a, b, c);
            let d = dist(p, q);
            let steps = 40;
            for i in 0..=steps {
                for j in 0..=steps - i {
                    let (u, v) = (i as f64 / steps as f64, j as f64 / steps as f64);
                    let s = add(a, add(scale(sub(b, a), u), scale(sub(c, a), v)));
                    assert!(d <= dist(p, s) + 1e-12);
                }
            }
        }
    }

    #[test]
    fn stats_known_answer() {
        // 0, 0.1, ..., 1.9: 11 of 20 within 1 mm; p95 at rank 18.05.
        let d: Vec<f64> = (0..20).rev().map(|i| i as f64 * 0.1).collect();
        let s = stats_of(d);
        assert_eq!(s.n_points, 20);
        assert!((s.mean - 0.95).abs() < 1e-12);
        assert!((s.max - 1.9).abs() < 1e-12);
        assert!((s.p95 - 1.805).abs() < 1e-12);
        assert!((s.within_1mm - 11.0 / 20.0).abs() < 1e-12);
        let rms = ((0..20).map(|i| (i as f64 * 0.1).powi(2)).sum::<f64>() / 20.0).sqrt();
        assert!((s.rms - rms).abs() < 1e-12);
        assert_eq!(stats_of(vec![]).n_points, 0);
    }

    #[test]
    fn distance_stats_of_points_on_a_plane_offset() {
        // Points 0.5 mm above a unit square made of two triangles.
        let mesh = Mesh::new(
            vec![[0.0; 3], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
            vec![[0, 1, 2], [0, 2, 3]],
        )
        .unwrap();
        let locator = MeshLocator::new(&mesh);
        let pts: Vec<Point3> = (0..100)
            .map(|i| [(i % 10) as f64 / 10.0, (i / 10) as f64 / 10.0, 0.5])
            .collect();
        let s = distance_stats(&pts, &locator);
        assert!((s.rms - 0.5).abs() < 1e-12 && (s.max - 0.5).abs() < 1e-12);
        assert_eq!(s.within_1mm, 1.0);
    }
}
