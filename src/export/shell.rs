//! The landmark grid as a structured quadrilateral shell mesh for finite-element work: Abaqus
//! `.inp` (S4 elements, node sets for the two end rings) and legacy VTK (VTK_QUAD cells).
//!
//! Quads are `(i, j), (i+1, j), (i+1, j+1), (i, j+1)` on the u-slowest grid, the winding of the
//! model's triangles, so every element faces the same way. When the seam columns u = 0 and u = 1
//! coincide (a closed tube) they are merged and the elements wrap around.

use std::fmt::Write;

use crate::mesh::Point3;
use crate::mesh::vec3::dist;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShellError {
    #[error("the grid {nu} x {nv} does not match the {n} points; pass the model's grid")]
    GridMismatch { nu: usize, nv: usize, n: usize },
    #[error("a shell needs a grid of at least 2 x 2 points")]
    TooSmall,
    #[error("point {0} is not finite")]
    NonFinite(usize),
}

/// A structured quad shell: 0-based node coordinates (mm), quads, and the two end rings.
#[derive(Debug, Clone, PartialEq)]
pub struct QuadShell {
    pub nodes: Vec<Point3>,
    pub quads: Vec<[usize; 4]>,
    /// Node indices of the first (v = 0) and last (v = 1) ring.
    pub ends: [Vec<usize>; 2],
    /// Whether the seam was merged (closed tube).
    pub closed: bool,
}

/// Builds the shell of `points` on a `grid` (u slowest, u around, v along).
pub fn quad_shell(points: &[Point3], grid: [usize; 2]) -> Result<QuadShell, ShellError> {
    let [nu, nv] = grid;
    if nu < 2 || nv < 2 {
        return Err(ShellError::TooSmall);
    }
    if nu * nv != points.len() {
        return Err(ShellError::GridMismatch {
            nu,
            nv,
            n: points.len(),
        });
    }
    if let Some(i) = points.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
        return Err(ShellError::NonFinite(i));
    }
    let closed = seam_closed(points, grid);
    let ncol = if closed { nu - 1 } else { nu };
    let nodes = points[..ncol * nv].to_vec();
    let id = |i: usize, j: usize| (i % ncol) * nv + j;
    let mut quads = Vec::with_capacity((nu - 1) * (nv - 1));
    for i in 0..nu - 1 {
        for j in 0..nv - 1 {
            quads.push([id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    let ends = [
        (0..ncol).map(|i| id(i, 0)).collect(),
        (0..ncol).map(|i| id(i, nv - 1)).collect(),
    ];
    Ok(QuadShell {
        nodes,
        quads,
        ends,
        closed,
    })
}

/// Whether the seam columns u = 0 and u = 1 of a `grid` of points coincide (to 1e-9 of the
/// extent): a closed tube, whose shell wraps around.
pub fn seam_closed(points: &[Point3], grid: [usize; 2]) -> bool {
    let [nu, nv] = grid;
    if nu <= 3 || nv == 0 || points.len() != nu * nv {
        return false;
    }
    let extent = points
        .iter()
        .map(|p| dist(*p, points[0]))
        .fold(0.0, f64::max);
    let tol = 1e-9 * extent.max(1.0);
    (0..nv).all(|j| dist(points[j], points[(nu - 1) * nv + j]) <= tol)
}

/// Abaqus input: `*NODE`, `*ELEMENT, TYPE=S4, ELSET=WALL`, `*NSET` END_PROXIMAL / END_DISTAL
/// (1-based ids, 16 per line as Abaqus allows).
pub fn to_inp(shell: &QuadShell, title: &str) -> String {
    let mut s = String::new();
    let title: String = title.chars().filter(|c| !c.is_control()).collect();
    let _ = writeln!(
        s,
        "*HEADING\n{title}\n** units: mm; S4 shell of the landmark grid, written by aorta-ssm"
    );
    s.push_str("*NODE\n");
    for (k, p) in shell.nodes.iter().enumerate() {
        let _ = writeln!(s, "{}, {:.9e}, {:.9e}, {:.9e}", k + 1, p[0], p[1], p[2]);
    }
    s.push_str("*ELEMENT, TYPE=S4, ELSET=WALL\n");
    for (e, q) in shell.quads.iter().enumerate() {
        let _ = writeln!(
            s,
            "{}, {}, {}, {}, {}",
            e + 1,
            q[0] + 1,
            q[1] + 1,
            q[2] + 1,
            q[3] + 1
        );
    }
    for (name, ring) in ["END_PROXIMAL", "END_DISTAL"].iter().zip(&shell.ends) {
        let _ = writeln!(s, "*NSET, NSET={name}");
        for chunk in ring.chunks(16) {
            let line: Vec<String> = chunk.iter().map(|v| (v + 1).to_string()).collect();
            let _ = writeln!(s, "{}", line.join(", "));
        }
    }
    s
}

/// Legacy ASCII VTK unstructured grid with VTK_QUAD (type 9) cells.
pub fn to_vtk(shell: &QuadShell, title: &str) -> String {
    let mut s = String::new();
    let title: String = title
        .chars()
        .filter(|c| !c.is_control())
        .take(255)
        .collect();
    let _ = writeln!(
        s,
        "# vtk DataFile Version 3.0\n{title}\nASCII\nDATASET UNSTRUCTURED_GRID"
    );
    let _ = writeln!(s, "POINTS {} double", shell.nodes.len());
    for p in &shell.nodes {
        let _ = writeln!(s, "{:.9e} {:.9e} {:.9e}", p[0], p[1], p[2]);
    }
    let _ = writeln!(s, "CELLS {} {}", shell.quads.len(), 5 * shell.quads.len());
    for q in &shell.quads {
        let _ = writeln!(s, "4 {} {} {} {}", q[0], q[1], q[2], q[3]);
    }
    let _ = writeln!(s, "CELL_TYPES {}", shell.quads.len());
    for _ in &shell.quads {
        s.push_str("9\n");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    /// A closed tube grid: nu columns around with the seam duplicated, nv rings.
    fn tube(nu: usize, nv: usize) -> Vec<Point3> {
        (0..nu)
            .flat_map(|i| {
                let th = std::f64::consts::TAU * i as f64 / (nu - 1) as f64;
                (0..nv).map(move |j| [10.0 * th.cos(), 10.0 * th.sin(), 3.0 * j as f64])
            })
            .collect()
    }

    /// Parses the .inp back: node count, elements, node sets.
    fn parse(inp: &str) -> (usize, Vec<[usize; 4]>, HashMap<String, Vec<usize>>) {
        let mut section = String::new();
        let (mut nodes, mut elems, mut sets) =
            (0, Vec::new(), HashMap::<String, Vec<usize>>::new());
        for line in inp.lines() {
            if let Some(kw) = line.strip_prefix('*') {
                section = kw.to_string();
                continue;
            }
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            if section == "NODE" {
                assert_eq!(f.len(), 4);
                nodes += 1;
            } else if section.starts_with("ELEMENT, TYPE=S4") {
                let v: Vec<usize> = f.iter().map(|x| x.parse().unwrap()).collect();
                elems.push([v[1], v[2], v[3], v[4]]);
            } else if let Some(name) = section.strip_prefix("NSET, NSET=") {
                sets.entry(name.to_string())
                    .or_default()
                    .extend(f.iter().map(|x| x.parse::<usize>().unwrap()));
            }
        }
        (nodes, elems, sets)
    }

    #[test]
    fn inp_has_the_expected_counts_distinct_nodes_and_consistent_orientation() {
        let (nu, nv) = (13, 6);
        let shell = quad_shell(&tube(nu, nv), [nu, nv]).unwrap();
        assert!(shell.closed);
        let (nodes, elems, sets) = parse(&to_inp(&shell, "test"));
        assert_eq!(nodes, (nu - 1) * nv);
        assert_eq!(elems.len(), (nu - 1) * (nv - 1));
        let mut directed: HashMap<(usize, usize), usize> = HashMap::new();
        for e in &elems {
            let mut d = e.to_vec();
            d.sort();
            d.dedup();
            assert_eq!(d.len(), 4, "element {e:?} repeats a node");
            assert!(e.iter().all(|&v| v >= 1 && v <= nodes));
            for k in 0..4 {
                *directed.entry((e[k], e[(k + 1) % 4])).or_default() += 1;
            }
        }
        // Consistent orientation: no directed edge twice, every interior edge once each way.
        assert!(directed.values().all(|&c| c == 1));
        let interior = directed
            .keys()
            .filter(|(a, b)| directed.contains_key(&(*b, *a)))
            .count();
        assert_eq!(interior, 2 * ((nu - 1) * (nv - 2) + (nu - 1) * (nv - 1)));
        assert_eq!(sets["END_PROXIMAL"].len(), nu - 1);
        assert_eq!(sets["END_DISTAL"].len(), nu - 1);
        // Outward normals for this winding (theta grows with u, z with v): (i+1)-(i) x (j+1)-(j).
        let p = |v: usize| shell.nodes[v - 1];
        let e = elems[0];
        let n = crate::mesh::vec3::cross(
            crate::mesh::vec3::sub(p(e[1]), p(e[0])),
            crate::mesh::vec3::sub(p(e[3]), p(e[0])),
        );
        assert!(crate::mesh::vec3::dot(n, p(e[0])) > 0.0);
    }

    #[test]
    fn vtk_lists_every_quad_and_bad_grids_are_refused() {
        let shell = quad_shell(&tube(5, 3), [5, 3]).unwrap();
        let vtk = to_vtk(&shell, "t");
        assert!(
            vtk.contains("POINTS 12 double")
                && vtk.contains("CELLS 8 40")
                && vtk.contains("CELL_TYPES 8")
        );
        assert!(matches!(
            quad_shell(&tube(5, 3), [4, 3]),
            Err(ShellError::GridMismatch { .. })
        ));
        assert_eq!(
            quad_shell(&tube(5, 3)[..3], [1, 3]),
            Err(ShellError::TooSmall)
        );
        // A seam opened a little is an open sheet (`ssm::fit` keeps a closed model's seam
        // closed through its refinement).
        let mut cracked = tube(7, 3);
        cracked[0][0] += 0.01;
        assert!(!seam_closed(&cracked, [7, 3]));
        assert!(!quad_shell(&cracked, [7, 3]).unwrap().closed);
        let open: Vec<Point3> = (0..6).map(|k| [k as f64, (k % 3) as f64, 0.0]).collect();
        let s = quad_shell(&open, [2, 3]).unwrap();
        assert!(!s.closed && s.nodes.len() == 6 && s.quads.len() == 2);
    }
}
