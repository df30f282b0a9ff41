//! Which two boundary loops are the tube's open ends (kept open by hole filling): the two
//! longest by default, or the loops nearest two points the client names.

use super::HoleError;
use crate::mesh::Point3;
use crate::mesh::vec3::dist;

/// How the two end loops are chosen.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", tag = "by")]
pub enum EndLoops {
    /// The two longest loops (by length in mm).
    Longest,
    /// For each point (mm), the loop with a vertex nearest to it.
    NearPoints { points: [Point3; 2] },
}

/// Indices into `loops` of the two ends (`loops.len() >= 2`).
pub fn select_ends(
    vertices: &[Point3],
    loops: &[Vec<usize>],
    how: &EndLoops,
) -> Result<[usize; 2], HoleError> {
    match how {
        EndLoops::Longest => {
            let length = |l: &Vec<usize>| -> f64 {
                (0..l.len())
                    .map(|k| dist(vertices[l[k]], vertices[l[(k + 1) % l.len()]]))
                    .sum()
            };
            let mut idx: Vec<usize> = (0..loops.len()).collect();
            // Longest first; ties by index so the choice is deterministic.
            idx.sort_by(|&a, &b| {
                length(&loops[b])
                    .total_cmp(&length(&loops[a]))
                    .then(a.cmp(&b))
            });
            Ok([idx[0], idx[1]])
        }
        EndLoops::NearPoints { points } => {
            let nearest = |p: Point3| -> usize {
                (0..loops.len())
                    .min_by(|&a, &b| {
                        let da = loops[a]
                            .iter()
                            .map(|&v| dist(vertices[v], p))
                            .fold(f64::INFINITY, f64::min);
                        let db = loops[b]
                            .iter()
                            .map(|&v| dist(vertices[v], p))
                            .fold(f64::INFINITY, f64::min);
                        da.total_cmp(&db)
                    })
                    .unwrap()
            };
            let (a, b) = (nearest(points[0]), nearest(points[1]));
            if a == b {
                return Err(HoleError::EndsCoincide);
            }
            Ok([a, b])
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::holes::testmesh;
    use crate::mesh::topology::Topology;

    #[test]
    fn longest_and_named_ends() {
        let (m, hole) = testmesh::cylinder_with_side_hole(10.0, 40.0, 3.0);
        let loops = Topology::build(&m).boundary_loops();
        assert_eq!(loops.len(), 3);
        let [a, b] = select_ends(m.vertices(), &loops, &EndLoops::Longest).unwrap();
        assert!(!loops[a].contains(&hole[0]) && !loops[b].contains(&hole[0]));
        // Naming the hole and the bottom end keeps those two instead.
        let how = EndLoops::NearPoints {
            points: [[10.0, 0.0, 20.0], [0.0, 0.0, 0.0]],
        };
        let [a, b] = select_ends(m.vertices(), &loops, &how).unwrap();
        assert!(loops[a].contains(&hole[0]));
        assert!(loops[b].iter().all(|&v| m.vertices()[v][2] == 0.0));
        let same = EndLoops::NearPoints {
            points: [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]],
        };
        assert_eq!(
            select_ends(m.vertices(), &loops, &same),
            Err(HoleError::EndsCoincide)
        );
    }
}
