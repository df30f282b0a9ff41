//! The wall quads a stump or a hole replaces: a disk in a local chart digitized on the grid,
//! cleaned of corner-only contacts, and the ordered boundary loop that the rest keeps.

use std::collections::BTreeMap;

use super::SynthError;
use super::grid::{Chart, WallGrid};
use super::shape::TubeShape;

/// Quads removed from the wall around one centre, and the loop the kept wall leaves.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Footprint {
    /// Removed quads, ascending.
    pub quads: Vec<usize>,
    /// Grid vertices of the hole's boundary, in the winding of the kept faces (counter-clockwise
    /// in the chart's `(x, y)`).
    pub boundary: Vec<usize>,
}

/// Removes every quad whose centre lies within `radius` (mm, chart distance) of the chart
/// centre; at least the quad nearest the centre, so a tiny hole still opens.
///
/// A disk digitized on a near-square lattice is row- and column-convex and hole-free; the only
/// defect a skewed lattice can bring is two removed quads touching at a corner alone, which would
/// make a non-manifold vertex, so such corners are filled by removing one more quad.
///
/// With `smooth`, single-quad bumps of the staircase are also evened out (see
/// [`even_out_notches`]); only for footprints several cells across.
pub(crate) fn digitize(
    grid: &WallGrid,
    shape: &TubeShape,
    chart: &Chart,
    radius: f64,
    smooth: bool,
) -> Result<Footprint, SynthError> {
    let n_theta = grid.n_theta;
    let d_theta = std::f64::consts::TAU / n_theta as f64;
    // Column window: the radius over the smallest possible wall radius, plus two cells.
    let reach_theta = radius / (0.8 * super::shape::BASE_RADIUS_RANGE_MM.0) + 2.0 * d_theta;
    let n_cols = ((reach_theta / d_theta).ceil() as usize).min(n_theta / 2);
    let j_c = (chart.theta_c / d_theta).floor() as isize;
    let mut removed: BTreeMap<(usize, usize), f64> = BTreeMap::new();
    let mut nearest: Option<((usize, usize), f64)> = None;
    for dj in -(n_cols as isize)..=(n_cols as isize) {
        let j = (j_c + dj).rem_euclid(n_theta as isize) as usize;
        let theta = (j as f64 + 0.5) * d_theta;
        let (u0, u1) = (shape.root_u(theta), shape.distal_u(theta));
        let h_s = (u1 - u0) / (grid.n_s - 1) as f64;
        let i_c = (chart.u_c - u0) / h_s;
        // |∂S/∂u| >= 1 - κ r > 0.8, so a chart distance `radius` is at most radius / 0.8 in u.
        let reach_i = radius / (0.8 * h_s) + 2.0;
        let i_lo = (i_c - reach_i).floor().max(0.0) as usize;
        let i_hi = ((i_c + reach_i).ceil() as usize).min(grid.n_s - 2);
        for i in i_lo..=i_hi {
            let (u, t) = grid.param(shape, i as f64 + 0.5, j as f64 + 0.5);
            let [x, y] = chart.to_local(u, t);
            let d = (x * x + y * y).sqrt();
            if d <= radius {
                removed.insert((i, j), d);
            }
            if nearest.is_none_or(|(_, best)| d < best) {
                nearest = Some(((i, j), d));
            }
        }
    }
    if removed.is_empty() {
        let (ij, d) = nearest.ok_or(SynthError::Layout {
            what: "a footprint window held no quad",
        })?;
        removed.insert(ij, d);
    }
    fill_corner_contacts(grid, shape, chart, &mut removed)?;
    if smooth {
        for _ in 0..4 {
            if !even_out_notches(grid, &mut removed) {
                break;
            }
            fill_corner_contacts(grid, shape, chart, &mut removed)?;
        }
    }
    let boundary = boundary_loop(grid, &removed)?;
    let mut quads: Vec<usize> = removed.keys().map(|&(i, j)| grid.quad(i, j)).collect();
    quads.sort_unstable();
    Ok(Footprint { quads, boundary })
}

/// Where exactly two diagonally opposite quads around a vertex are removed, removes one of the
/// other two (the one nearer the centre), until no such vertex is left.
fn fill_corner_contacts(
    grid: &WallGrid,
    shape: &TubeShape,
    chart: &Chart,
    removed: &mut BTreeMap<(usize, usize), f64>,
) -> Result<(), SynthError> {
    let n_theta = grid.n_theta;
    loop {
        let mut added = None;
        'scan: for &(i, j) in removed.keys() {
            if i == 0 || i + 2 >= grid.n_s {
                return Err(SynthError::Layout {
                    what: "a stump or hole reached an end of the tube",
                });
            }
            // The four vertices of this quad; look at the 2 x 2 quads around each.
            for (vi, vj) in [(i, j), (i, j + 1), (i + 1, j), (i + 1, j + 1)] {
                let q = |di: usize, dj: usize| (vi + di - 1, (vj + n_theta + dj - 1) % n_theta);
                let (q00, q01, q10, q11) = (q(0, 0), q(0, 1), q(1, 0), q(1, 1));
                let r = |k: &(usize, usize)| removed.contains_key(k);
                let pinch = (r(&q00) && r(&q11) && !r(&q01) && !r(&q10))
                    || (r(&q01) && r(&q10) && !r(&q00) && !r(&q11));
                if pinch {
                    let cands = if r(&q00) { [q01, q10] } else { [q00, q11] };
                    let dist = |k: (usize, usize)| {
                        let (u, t) = grid.param(shape, k.0 as f64 + 0.5, k.1 as f64 + 0.5);
                        let [x, y] = chart.to_local(u, t);
                        (x * x + y * y).sqrt()
                    };
                    let (a, b) = (dist(cands[0]), dist(cands[1]));
                    added = Some(if a <= b { (cands[0], a) } else { (cands[1], b) });
                    break 'scan;
                }
            }
        }
        match added {
            Some((k, d)) => {
                removed.insert(k, d);
            }
            None => return Ok(()),
        }
    }
}

/// Keeps again every removed quad with at most one removed edge-neighbour (a one-quad bump out
/// of the disk) and removes every kept quad with three or more (a one-quad notch into it);
/// returns whether anything changed.
///
/// Such a bump puts two boundary edges side by side pointing at the centre, and a stump's base
/// ring vertex that happens to sit on their line can then only be joined by a sliver.
fn even_out_notches(grid: &WallGrid, removed: &mut BTreeMap<(usize, usize), f64>) -> bool {
    let n_theta = grid.n_theta;
    let neighbours = |i: usize, j: usize| {
        [
            (i.wrapping_sub(1), j),
            (i + 1, j),
            (i, (j + 1) % n_theta),
            (i, (j + n_theta - 1) % n_theta),
        ]
    };
    let count = |removed: &BTreeMap<(usize, usize), f64>, i: usize, j: usize| {
        neighbours(i, j)
            .iter()
            .filter(|k| removed.contains_key(k))
            .count()
    };
    let bumps: Vec<(usize, usize)> = removed
        .keys()
        .copied()
        .filter(|&(i, j)| count(removed, i, j) <= 1)
        .collect();
    let mut notches: Vec<(usize, usize)> = removed
        .keys()
        .flat_map(|&(i, j)| neighbours(i, j))
        .filter(|&(i, j)| i + 1 < grid.n_s && !removed.contains_key(&(i, j)))
        .filter(|&(i, j)| count(removed, i, j) >= 3)
        .collect();
    notches.sort_unstable();
    notches.dedup();
    let changed = !bumps.is_empty() || !notches.is_empty();
    for k in bumps {
        removed.remove(&k);
    }
    for k in notches {
        removed.insert(k, 0.0);
    }
    changed
}

/// The boundary of the removed quads as one cycle in the kept faces' winding.
fn boundary_loop(
    grid: &WallGrid,
    removed: &BTreeMap<(usize, usize), f64>,
) -> Result<Vec<usize>, SynthError> {
    let n_theta = grid.n_theta;
    let is_removed = |i: usize, j: usize| removed.contains_key(&(i, j % n_theta));
    // next[a] = b for each kept-side directed boundary edge a -> b (reverse of the removed quad's
    // own winding).
    let mut next: BTreeMap<usize, usize> = BTreeMap::new();
    let mut n_edges = 0;
    for &(i, j) in removed.keys() {
        let [a, b, c, d] = grid.quad_corners(i, j);
        let jm = (j + n_theta - 1) % n_theta;
        let sides = [
            (a, b, is_removed(i - 1, j)),
            (b, c, is_removed(i, j + 1)),
            (c, d, is_removed(i + 1, j)),
            (d, a, is_removed(i, jm)),
        ];
        for (from, to, neighbour_removed) in sides {
            if !neighbour_removed {
                if next.insert(to, from).is_some() {
                    return Err(SynthError::Layout {
                        what: "a footprint boundary passes a vertex twice",
                    });
                }
                n_edges += 1;
            }
        }
    }
    let start = *next.keys().min().ok_or(SynthError::Layout {
        what: "a footprint has no boundary",
    })?;
    let mut cycle = vec![start];
    let mut cur = next[&start];
    while cur != start {
        cycle.push(cur);
        cur = *next.get(&cur).ok_or(SynthError::Layout {
            what: "a footprint boundary is not closed",
        })?;
        if cycle.len() > n_edges {
            break;
        }
    }
    if cycle.len() != n_edges {
        return Err(SynthError::Layout {
            what: "a footprint split into several pieces",
        });
    }
    Ok(cycle)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::vec3;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn check(seed: u64, h: f64, u_c: f64, theta_c: f64, radius: f64) -> Footprint {
        let shape = TubeShape::sample(&mut ChaCha8Rng::seed_from_u64(seed));
        let grid = WallGrid::for_spacing(&shape, h);
        let chart = Chart::new(&shape, u_c, theta_c);
        let fp = digitize(&grid, &shape, &chart, radius, radius > 3.0 * h).unwrap();
        // Every removed quad centre within the radius, unless added for a corner or as the
        // single nearest quad; the boundary turns once counter-clockwise around the centre.
        let local = |v: usize| {
            let (i, j) = (v / grid.n_theta, v % grid.n_theta);
            let (u, t) = grid.param(&shape, i as f64, j as f64);
            chart.to_local(u, t)
        };
        let mut turn = 0.0;
        let n = fp.boundary.len();
        for k in 0..n {
            let (a, b) = (local(fp.boundary[k]), local(fp.boundary[(k + 1) % n]));
            turn += super::super::grid::wrap_angle(b[1].atan2(b[0]) - a[1].atan2(a[0]));
        }
        assert!(
            (turn - std::f64::consts::TAU).abs() < 1e-9,
            "boundary winds once counter-clockwise, got {turn}"
        );
        // Boundary vertices lie within a cell of the circle.
        for &v in &fp.boundary {
            let [x, y] = local(v);
            let r = (x * x + y * y).sqrt();
            assert!((r - radius).abs() < 1.5 * h + 0.5, "r {r} vs {radius}");
        }
        let (i, j) = grid.quad_ij(fp.quads[0]);
        let (u, t) = grid.param(&shape, i as f64 + 0.5, j as f64 + 0.5);
        assert!(vec3::dist(shape.point(u, t), chart.center) < radius + 2.0 * h);
        fp
    }

    #[test]
    fn disks_become_single_loops() {
        let fp = check(1, 0.5, 30.0, 1.0, 2.0);
        // About π r² / h² quads.
        let n = fp.quads.len() as f64;
        let expect = std::f64::consts::PI * 4.0 / 0.25;
        assert!((n - expect).abs() < 0.3 * expect, "{n} vs {expect}");
        check(2, 0.45, 12.0, 0.02, 4.5); // across the θ = 0 seam
        check(3, 0.45, 12.0, 6.27, 4.5);
        check(4, 1.5, 40.0, 3.0, 1.0);
        for seed in 0..30 {
            check(
                seed,
                0.3 + 0.05 * seed as f64,
                20.0 + seed as f64,
                0.2 * seed as f64,
                1.2,
            );
        }
    }

    #[test]
    fn tiny_disk_still_removes_a_quad() {
        let fp = check(5, 1.0, 40.0, 2.0, 0.1);
        assert_eq!(fp.quads.len(), 1);
        assert_eq!(fp.boundary.len(), 4);
    }
}
