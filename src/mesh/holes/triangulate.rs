//! Minimum-weight triangulation of one boundary loop by dynamic programming (Liepa 2003, after
//! Barequet & Sharir): weight = (largest dihedral angle, total area), compared lexicographically.
//! Loops longer than a limit are first split by short chords into pieces the O(n^3) DP can take.

use crate::mesh::Point3;
use crate::mesh::vec3::{cross, dot, norm, sub};

/// How a loop was triangulated.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TriangulateReport {
    /// Vertices on the loop.
    pub loop_vertices: usize,
    /// Pieces solved by the DP (1 unless the loop was longer than the DP limit).
    pub pieces: usize,
    /// Largest dihedral angle of the triangulation, radians (0 = flat continuation).
    pub max_dihedral: f64,
    /// Area of the new triangles, mm^2.
    pub area: f64,
}

/// Why a loop could not be triangulated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TriangulateError {
    #[error("a loop needs at least 3 vertices, this one has {0}")]
    TooShort(usize),
    #[error("the loop of {0} vertices has non-finite geometry; repair the mesh first")]
    NonFinite(usize),
}

/// A DP weight: largest dihedral angle (radians), then area (mm^2).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Weight {
    angle: f64,
    area: f64,
}

impl Weight {
    const ZERO: Weight = Weight {
        angle: 0.0,
        area: 0.0,
    };
    const INF: Weight = Weight {
        angle: f64::INFINITY,
        area: f64::INFINITY,
    };
    fn plus(self, o: Weight) -> Weight {
        Weight {
            angle: self.angle.max(o.angle),
            area: self.area + o.area,
        }
    }
    fn less(self, o: Weight) -> bool {
        self.angle < o.angle || (self.angle == o.angle && self.area < o.area)
    }
}

/// Angle between two (unnormalized) normals, radians; a degenerate normal counts as a fold (pi)
/// so that degenerate triangles are used only when nothing else closes the loop.
fn normal_angle(a: Point3, b: Point3) -> f64 {
    let (na, nb) = (norm(a), norm(b));
    if na <= 1e-300 || nb <= 1e-300 {
        return std::f64::consts::PI;
    }
    (dot(a, b) / (na * nb)).clamp(-1.0, 1.0).acos()
}

/// Triangulates the closed polygon `points` (loop order, as `Topology::boundary_loops` gives it:
/// the existing surface lies to the left of `points[i] -> points[i+1]`).
///
/// `outside[i]` is the third vertex of the existing face on edge `i -> i+1`, used for the
/// dihedral angle at the loop; `None` where unknown. Returns triangles of loop indices oriented
/// consistently with the surrounding surface (each loop edge is used in the opposite direction).
/// Loops longer than `max_dp` vertices are split by the shortest chord between vertices at
/// least a third of the loop apart, recursively.
pub fn triangulate_loop(
    points: &[Point3],
    outside: &[Option<Point3>],
    max_dp: usize,
) -> Result<(Vec<[usize; 3]>, TriangulateReport), TriangulateError> {
    let n = points.len();
    if n < 3 {
        return Err(TriangulateError::TooShort(n));
    }
    if !points.iter().flatten().all(|c| c.is_finite()) {
        return Err(TriangulateError::NonFinite(n));
    }
    let max_dp = max_dp.max(3);
    // Each piece: loop indices in order, and the outside vertex of each of its edges
    // (edge k joins piece[k] -> piece[k+1]).
    let mut stack: Vec<(Vec<usize>, Vec<Option<Point3>>)> =
        vec![((0..n).collect(), outside.to_vec())];
    let mut tris = Vec::with_capacity(n);
    let mut pieces = 0;
    let mut max_angle: f64 = 0.0;
    let mut area = 0.0;
    while let Some((idx, out)) = stack.pop() {
        let m = idx.len();
        if m > max_dp {
            let (a, b) = shortest_chord(points, &idx);
            // Piece 1: a..=b, closed by the chord b -> a; piece 2: b..=a (wrapping), chord a -> b.
            let p1: Vec<usize> = (a..=b).map(|k| idx[k]).collect();
            let mut o1: Vec<Option<Point3>> = (a..b).map(|k| out[k]).collect();
            o1.push(None);
            let p2: Vec<usize> = (b..a + m).map(|k| idx[k % m]).collect::<Vec<_>>();
            let mut p2 = p2;
            p2.push(idx[a]);
            let mut o2: Vec<Option<Point3>> = (b..a + m).map(|k| out[k % m]).collect();
            o2.push(None);
            stack.push((p1, o1));
            stack.push((p2, o2));
            continue;
        }
        let pts: Vec<Point3> = idx.iter().map(|&k| points[k]).collect();
        let (local, w) = dp(&pts, &out);
        pieces += 1;
        max_angle = max_angle.max(w.angle);
        area += w.area;
        tris.extend(local.into_iter().map(|t| t.map(|k| idx[k])));
    }
    Ok((
        tris,
        TriangulateReport {
            loop_vertices: n,
            pieces,
            max_dihedral: max_angle,
            area,
        },
    ))
}

/// The shortest chord (a, b), a < b, of the piece `idx` whose two sides each keep at least a
/// third of the vertices (so the recursion halves the work), by Euclidean length.
fn shortest_chord(points: &[Point3], idx: &[usize]) -> (usize, usize) {
    let m = idx.len();
    let min_gap = (m / 3).max(2);
    let mut best = (0, m / 2, f64::INFINITY);
    // On very long loops only every `stride`-th vertex is tried as a chord end, so a split costs
    // at most about a million distance evaluations.
    let stride = (m / 1000).max(1);
    for a in (0..m).step_by(stride) {
        for b in ((a + min_gap)..m).step_by(stride) {
            if m - (b - a) < min_gap {
                break;
            }
            let d = norm(sub(points[idx[a]], points[idx[b]]));
            if d < best.2 {
                best = (a, b, d);
            }
        }
    }
    (best.0, best.1)
}

/// The O(n^3) DP over sub-polygons i..=j. Returns triangles in local indices and the weight.
fn dp(p: &[Point3], outside: &[Option<Point3>]) -> (Vec<[usize; 3]>, Weight) {
    let n = p.len();
    if n == 3 {
        let w = tri_weight(p, outside, 0, 1, 2, None, None, true);
        return (vec![[2, 1, 0]], w);
    }
    let at = |i: usize, j: usize| i * n + j;
    let mut w = vec![Weight::INF; n * n];
    let mut apex = vec![usize::MAX; n * n];
    for i in 0..n - 1 {
        w[at(i, i + 1)] = Weight::ZERO;
    }
    for len in 2..n {
        for i in 0..n - len {
            let j = i + len;
            let mut best = Weight::INF;
            let mut best_m = usize::MAX;
            for m in i + 1..j {
                let sub_w = w[at(i, m)].plus(w[at(m, j)]);
                if !sub_w.less(best) && best_m != usize::MAX {
                    continue;
                }
                let left = (m > i + 1).then(|| p[apex[at(i, m)]]);
                let right = (j > m + 1).then(|| p[apex[at(m, j)]]);
                let t = tri_weight(p, outside, i, m, j, left, right, len == n - 1);
                let total = sub_w.plus(t);
                if best_m == usize::MAX || total.less(best) {
                    best = total;
                    best_m = m;
                }
            }
            w[at(i, j)] = best;
            apex[at(i, j)] = best_m;
        }
    }
    let mut tris = Vec::with_capacity(n - 2);
    let mut stack = vec![(0, n - 1)];
    while let Some((i, j)) = stack.pop() {
        if j < i + 2 {
            continue;
        }
        let m = apex[at(i, j)];
        tris.push([j, m, i]);
        stack.push((i, m));
        stack.push((m, j));
    }
    (tris, w[at(0, n - 1)])
}

/// Weight of the new triangle (j, m, i) with i < m < j: its area and its largest dihedral angle
/// with the neighbours across (i, m), (m, j) and, for the root, (j, i).
///
/// A neighbour across a loop edge is the existing face (`outside`); across an inner edge it is
/// the optimal sub-triangle's apex (`left`, `right`), as in Liepa's DP.
#[allow(clippy::too_many_arguments)]
fn tri_weight(
    p: &[Point3],
    outside: &[Option<Point3>],
    i: usize,
    m: usize,
    j: usize,
    left: Option<Point3>,
    right: Option<Point3>,
    root: bool,
) -> Weight {
    let n = p.len();
    let normal = cross(sub(p[m], p[j]), sub(p[i], p[j]));
    let area = 0.5 * norm(normal);
    let mut angle: f64 = if area <= 1e-300 {
        std::f64::consts::PI
    } else {
        0.0
    };
    // Across (i, m): the neighbour face is (i, m, x) in the surface orientation when it is the
    // existing face (loop edge i -> i+1), or (m, x, i) for the patch sub-triangle: both have
    // normal (m - i) x (x - i) up to the orientation convention below.
    let across = |a: usize, b: usize, x: Point3| cross(sub(p[b], p[a]), sub(x, p[a]));
    // Edge (i, m): existing face winds i -> m; our triangle winds m -> i.
    let n_left = if m == i + 1 {
        outside[i].map(|x| across(i, m, x))
    } else {
        left.map(|x| across(i, m, x))
    };
    let n_right = if j == m + 1 {
        outside[m].map(|x| across(m, j, x))
    } else {
        right.map(|x| across(m, j, x))
    };
    let n_root = if root {
        outside[n - 1].map(|x| across(j, i, x))
    } else {
        None
    };
    for nb in [n_left, n_right, n_root].into_iter().flatten() {
        angle = angle.max(normal_angle(normal, nb));
    }
    Weight { angle, area }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    /// Every loop edge is used once in reverse, every inner edge twice in opposite directions.
    fn check_closes(n: usize, tris: &[[usize; 3]]) {
        assert_eq!(tris.len(), n - 2);
        let mut directed: HashMap<(usize, usize), usize> = HashMap::new();
        for t in tris {
            for k in 0..3 {
                *directed.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
            }
        }
        for i in 0..n {
            let (a, b) = (i, (i + 1) % n);
            assert_eq!(
                directed.get(&(b, a)),
                Some(&1),
                "loop edge {a}->{b} reversed once"
            );
            assert_eq!(directed.get(&(a, b)), None);
        }
        for (&(a, b), &c) in &directed {
            assert_eq!(c, 1);
            let on_loop = (a + 1) % n == b || (b + 1) % n == a;
            if !on_loop {
                assert_eq!(directed.get(&(b, a)), Some(&1), "inner edge {a}-{b} twice");
            }
        }
    }

    fn circle(n: usize, r: f64, wobble: f64) -> Vec<Point3> {
        (0..n)
            .map(|k| {
                let t = k as f64 / n as f64 * std::f64::consts::TAU;
                [r * t.cos(), r * t.sin(), wobble * (3.0 * t).sin()]
            })
            .collect()
    }

    #[test]
    fn planar_loop_is_flat_with_the_polygon_area() {
        // Without outside faces only the patch's own flatness and area are measured.
        let n = 24;
        let p = circle(n, 2.0, 0.0);
        let (tris, rep) = triangulate_loop(&p, &vec![None; n], 200).unwrap();
        check_closes(n, &tris);
        let polygon_area = 0.5 * n as f64 * 4.0 * (std::f64::consts::TAU / n as f64).sin();
        assert!(
            (rep.area - polygon_area).abs() < 1e-9,
            "{} vs {polygon_area}",
            rep.area
        );
        assert!(rep.max_dihedral < 1e-9);
        assert_eq!(rep.pieces, 1);
    }

    #[test]
    fn long_loop_is_split_and_still_closes() {
        let n = 90;
        let p = circle(n, 5.0, 0.3);
        let (tris, rep) = triangulate_loop(&p, &vec![None; n], 20).unwrap();
        check_closes(n, &tris);
        assert!(rep.pieces >= 5, "{rep:?}");
        let (_, whole) = triangulate_loop(&p, &vec![None; n], 200).unwrap();
        assert!(rep.area < whole.area * 1.05, "splitting costs little area");
    }

    #[test]
    fn orientation_follows_the_outside_faces() {
        // Square hole in the z = 0 plane whose surroundings face +z: with the surface on its
        // left, the loop runs clockwise around the hole seen from +z.
        let p = vec![
            [0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 1.0, 0.0],
            [1.0, 0.0, 0.0],
        ];
        // Outside vertex of edge i -> i+1 lies to the left of the direction, outside the square.
        let outside: Vec<Option<Point3>> = vec![
            Some([-1.0, 0.5, 0.0]),
            Some([0.5, 2.0, 0.0]),
            Some([2.0, 0.5, 0.0]),
            Some([0.5, -1.0, 0.0]),
        ];
        let (tris, rep) = triangulate_loop(&p, &outside, 200).unwrap();
        check_closes(4, &tris);
        assert!(
            rep.max_dihedral < 1e-9,
            "patch agrees with the +z surroundings"
        );
        for t in tris {
            let nz = cross(sub(p[t[1]], p[t[0]]), sub(p[t[2]], p[t[0]]))[2];
            assert!(nz > 0.0, "new face normal agrees with the surroundings");
        }
    }

    #[test]
    fn short_loop_is_an_error() {
        assert_eq!(
            triangulate_loop(&[[0.0; 3]; 2], &[None, None], 10),
            Err(TriangulateError::TooShort(2))
        );
    }
}
