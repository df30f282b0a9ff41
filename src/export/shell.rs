//! The landmark grid as a structured quadrilateral shell mesh for finite-element work: an Abaqus
//! `.inp` deck that runs as exported (S4 elements with outward normals, the element set `WALL`,
//! node sets for the two end rings, the lumen side as the surface `INNER` for pressure loads,
//! a placeholder material and `*SHELL SECTION` at the requested thickness) and legacy VTK
//! (VTK_QUAD cells).
//!
//! Quads are `(i, j), (i+1, j), (i+1, j+1), (i, j+1)` on the u-slowest grid, turned over as a
//! whole when that winding points into a closed tube, so every element normal points out of the
//! vessel. A closed tube (the model says so: `ShapeModel::is_closed_tube`) has one seam: its grid
//! rows u = 0 and u = 1 become one row of nodes, the midpoint of the two, whatever a fit left
//! between them; the elements wrap around.
//!
//! A solver expands a shell into a layer of volume elements, the nodes offset by +-t/2 along the
//! nodal normals. Where the wall curves tighter than t/2 (a kink, a crumpled end ring) the offset
//! layer on the concave side folds over and the expanded element inverts ("nonpositive
//! jacobian"). Every element is checked with the nodal normals the deck carries; one that would
//! invert is thinned to 90 % of the largest thickness it takes, put in its own element set, and
//! listed in a comment block of the deck and in [`InpDeck::thinned`].

use std::fmt::Write;

use crate::mesh::Point3;
use crate::mesh::vec3::{add, cross, dist, dot, normalize, scale, sub};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShellError {
    #[error(
        "the grid {nu} x {nv} does not match the {n} points; pass the model's grid ({nu} x {nv} points, or (nu - 1) x nv for a closed tube's welded mesh)"
    )]
    GridMismatch { nu: usize, nv: usize, n: usize },
    #[error("a shell needs a grid of at least 2 x 2 points")]
    TooSmall,
    #[error("point {0} is not finite")]
    NonFinite(usize),
    #[error("thickness_mm must be a finite number in (0, {max}] mm, not {given}")]
    BadThickness { given: f64, max: f64 },
}

/// Largest wall thickness accepted (mm): far above any aortic wall, low enough to catch a unit
/// mistake (metres given as millimetres are fine; a thickness in micrometres is not).
pub const MAX_THICKNESS_MM: f64 = 50.0;

/// Options of the `.inp` deck.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct ShellOptions {
    /// Wall thickness of `*SHELL SECTION` (mm).
    pub thickness_mm: f64,
    /// Write the outward nodal normals of every element (`*NORMAL`), so the solver offsets the
    /// shell along the same normals the inversion check used.
    pub normals: bool,
}

impl Default for ShellOptions {
    fn default() -> Self {
        Self {
            thickness_mm: 2.0,
            normals: true,
        }
    }
}

impl ShellOptions {
    pub fn validate(&self) -> Result<(), ShellError> {
        let t = self.thickness_mm;
        if !(t.is_finite() && t > 0.0 && t <= MAX_THICKNESS_MM) {
            return Err(ShellError::BadThickness {
                given: t,
                max: MAX_THICKNESS_MM,
            });
        }
        Ok(())
    }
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
    /// The largest distance between the two seam rows before they were made one (mm; 0 for an
    /// open sheet or an already welded grid).
    pub seam_gap_mm: f64,
    /// Unit nodal normals (area-weighted mean of the adjacent quads' normals), out of the tube.
    pub normals: Vec<Point3>,
}

/// Builds the shell of `points` on a `grid` (u slowest, u around, v along). `closed` says the
/// grid is a closed tube (the model's `is_closed_tube`): its seam rows are then made one. The
/// points are the whole grid (`nu nv`), or for a closed tube also its welded mesh's
/// `(nu - 1) nv` vertices.
pub fn quad_shell(
    points: &[Point3],
    grid: [usize; 2],
    closed: bool,
) -> Result<QuadShell, ShellError> {
    let [nu, nv] = grid;
    if nu < 2 || nv < 2 || (closed && nu < 4) {
        return Err(ShellError::TooSmall);
    }
    let welded = closed && points.len() == (nu - 1) * nv;
    if points.len() != nu * nv && !welded {
        return Err(ShellError::GridMismatch {
            nu,
            nv,
            n: points.len(),
        });
    }
    if let Some(i) = points.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
        return Err(ShellError::NonFinite(i));
    }
    let ncol = if closed { nu - 1 } else { nu };
    let mut nodes = points[..ncol * nv].to_vec();
    let mut seam_gap_mm = 0.0f64;
    if closed && !welded {
        for j in 0..nv {
            let q = points[(nu - 1) * nv + j];
            seam_gap_mm = seam_gap_mm.max(dist(nodes[j], q));
            nodes[j] = scale(add(nodes[j], q), 0.5);
        }
    }
    let id = |i: usize, j: usize| (i % ncol) * nv + j;
    let mut quads = Vec::with_capacity((nu - 1) * (nv - 1));
    for i in 0..nu - 1 {
        for j in 0..nv - 1 {
            quads.push([id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    // Outward: the quads' vector areas point away from their ring's centre on the whole.
    if closed {
        let centre = |j: usize| {
            let s = (0..ncol).fold([0.0; 3], |a, i| add(a, nodes[id(i, j)]));
            scale(s, 1.0 / ncol as f64)
        };
        let centres: Vec<Point3> = (0..nv).map(centre).collect();
        let mut outward = 0.0;
        for (k, q) in quads.iter().enumerate() {
            let j = k % (nv - 1);
            let c = scale(add(centres[j], centres[j + 1]), 0.5);
            let mid = scale(q.iter().fold([0.0; 3], |a, &v| add(a, nodes[v])), 0.25);
            outward += dot(quad_area(&nodes, q), sub(mid, c));
        }
        if outward < 0.0 {
            for q in &mut quads {
                q.swap(1, 3);
            }
        }
    }
    let normals = nodal_normals(&nodes, &quads);
    let ends = [
        (0..ncol).map(|i| id(i, 0)).collect(),
        (0..ncol).map(|i| id(i, nv - 1)).collect(),
    ];
    Ok(QuadShell {
        nodes,
        quads,
        ends,
        closed,
        seam_gap_mm,
        normals,
    })
}

/// The vector area of a quad, (c - a) x (d - b) / 2: along its normal by the winding.
fn quad_area(nodes: &[Point3], q: &[usize; 4]) -> Point3 {
    scale(
        cross(sub(nodes[q[2]], nodes[q[0]]), sub(nodes[q[3]], nodes[q[1]])),
        0.5,
    )
}

/// Unit normals at the nodes: the sum of the adjacent quads' vector areas, normalized.
fn nodal_normals(nodes: &[Point3], quads: &[[usize; 4]]) -> Vec<Point3> {
    let mut n = vec![[0.0; 3]; nodes.len()];
    for q in quads {
        let a = quad_area(nodes, q);
        for &v in q {
            n[v] = add(n[v], a);
        }
    }
    n.into_iter().map(normalize).collect()
}

/// Whether quad `q`, offset by +-t/2 along `normals`, stays a valid volume element: at every
/// corner of both offset faces the corner's two edges span a positive area along the corner's
/// normal (the corner Jacobian divided by t, so the test is meaningful as t -> 0).
fn expands_validly(shell: &QuadShell, q: &[usize; 4], t: f64) -> bool {
    for side in [-0.5, 0.5] {
        let p: Vec<Point3> = q
            .iter()
            .map(|&v| add(shell.nodes[v], scale(shell.normals[v], side * t)))
            .collect();
        for k in 0..4 {
            let e1 = sub(p[(k + 1) % 4], p[k]);
            let e2 = sub(p[(k + 3) % 4], p[k]);
            if dot(cross(e1, e2), shell.normals[q[k]]) <= 0.0 {
                return false;
            }
        }
    }
    true
}

/// An element thinned below the requested thickness.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ThinnedElement {
    /// 1-based element id of the deck.
    pub element: usize,
    /// The thickness it was given (mm).
    pub thickness_mm: f64,
}

/// Per-element thickness for a requested `t`: the elements that would invert at `t`, each with
/// 90 % of the largest thickness that keeps it valid (bisection; rounded down to 1 um). An
/// element that is invalid even as a flat sheet keeps the smallest thickness tried and is listed
/// all the same.
pub fn thinned_elements(shell: &QuadShell, t: f64) -> Vec<ThinnedElement> {
    let mut out = Vec::new();
    for (e, q) in shell.quads.iter().enumerate() {
        if expands_validly(shell, q, t) {
            continue;
        }
        let (mut lo, mut hi) = (0.0, t);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if expands_validly(shell, q, mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let given = ((0.9 * lo) * 1000.0).floor() / 1000.0;
        out.push(ThinnedElement {
            element: e + 1,
            thickness_mm: given.max(1e-3),
        });
    }
    out
}

/// An `.inp` deck and what was done to it.
#[derive(Debug, Clone, PartialEq)]
pub struct InpDeck {
    pub text: String,
    /// Elements thinned below `thickness_mm` so that they do not invert.
    pub thinned: Vec<ThinnedElement>,
}

/// Writes 1-based ids, 16 per line as Abaqus allows.
fn id_lines(s: &mut String, ids: impl Iterator<Item = usize>) {
    let ids: Vec<String> = ids.map(|v| v.to_string()).collect();
    for chunk in ids.chunks(16) {
        let _ = writeln!(s, "{}", chunk.join(", "));
    }
}

/// The Abaqus deck (see the module docs): `*NODE`, `*ELEMENT, TYPE=S4, ELSET=WALL`, `*NSET`
/// END_PROXIMAL / END_DISTAL, `*SURFACE` INNER (SNEG, the lumen) and OUTER (SPOS), optional
/// `*NORMAL`, a placeholder `*MATERIAL` WALL_MATERIAL (E = 1 MPa, nu = 0.45) and
/// `*SHELL SECTION`s; units mm, N, MPa. No step: the analysis is the user's (a commented
/// example closes the deck).
pub fn to_inp(shell: &QuadShell, title: &str, opts: &ShellOptions) -> Result<InpDeck, ShellError> {
    opts.validate()?;
    let t = opts.thickness_mm;
    let thinned = thinned_elements(shell, t);
    let mut s = String::new();
    let title: String = title.chars().filter(|c| !c.is_control()).collect();
    let _ = writeln!(
        s,
        "*HEADING\n{title}\n** S4 shell of the landmark grid, written by aorta-ssm. Units: mm, N, MPa."
    );
    if shell.closed {
        let _ = writeln!(
            s,
            "** Closed tube: grid rows u = 0 and u = 1 are one row of nodes (largest gap merged: {:.6} mm).",
            shell.seam_gap_mm
        );
    } else {
        s.push_str(
            "** Open sheet: the grid's seam rows are not one (the model is not a closed tube).\n",
        );
    }
    s.push_str(
        "** Element normals point out of the vessel; surface INNER (SNEG) is the lumen side.\n",
    );
    let _ = writeln!(s, "** Wall thickness {t} mm (ELSET WALL).");
    if !thinned.is_empty() {
        let _ = writeln!(
            s,
            "** THINNED: {} elements would invert at {t} mm (the wall there curves tighter than half the\n\
             ** thickness); each has 90 % of the largest thickness it takes (element: mm):",
            thinned.len()
        );
        for chunk in thinned.chunks(8) {
            let line: Vec<String> = chunk
                .iter()
                .map(|e| format!("{}: {}", e.element, e.thickness_mm))
                .collect();
            let _ = writeln!(s, "**   {}", line.join(", "));
        }
    }
    s.push_str("*NODE, NSET=ALL_NODES\n");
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
        id_lines(&mut s, ring.iter().map(|v| v + 1));
    }
    // Thinned elements grouped by thickness, one section each; the rest in WALL_FULL.
    let mut groups: Vec<(f64, Vec<usize>)> = Vec::new();
    for e in &thinned {
        match groups.iter_mut().find(|(g, _)| *g == e.thickness_mm) {
            Some((_, ids)) => ids.push(e.element),
            None => groups.push((e.thickness_mm, vec![e.element])),
        }
    }
    let full_set = if thinned.is_empty() {
        "WALL"
    } else {
        s.push_str("*ELSET, ELSET=WALL_FULL\n");
        let mut is_thin = vec![false; shell.quads.len()];
        thinned.iter().for_each(|e| is_thin[e.element - 1] = true);
        id_lines(&mut s, (1..=shell.quads.len()).filter(|&e| !is_thin[e - 1]));
        for (k, (_, ids)) in groups.iter().enumerate() {
            let _ = writeln!(s, "*ELSET, ELSET=WALL_THIN_{}", k + 1);
            id_lines(&mut s, ids.iter().copied());
        }
        "WALL_FULL"
    };
    s.push_str("*SURFACE, NAME=INNER, TYPE=ELEMENT\nWALL, SNEG\n");
    s.push_str("*SURFACE, NAME=OUTER, TYPE=ELEMENT\nWALL, SPOS\n");
    if opts.normals {
        s.push_str("*NORMAL\n");
        for (e, q) in shell.quads.iter().enumerate() {
            for &v in q {
                let n = shell.normals[v];
                let _ = writeln!(
                    s,
                    "{}, {}, {:.9e}, {:.9e}, {:.9e}",
                    e + 1,
                    v + 1,
                    n[0],
                    n[1],
                    n[2]
                );
            }
        }
    }
    s.push_str(
        "** Placeholder linear-elastic wall: replace for your analysis.\n\
         *MATERIAL, NAME=WALL_MATERIAL\n*ELASTIC\n1.0, 0.45\n",
    );
    let _ = writeln!(
        s,
        "*SHELL SECTION, ELSET={full_set}, MATERIAL=WALL_MATERIAL\n{t}"
    );
    for (k, (tk, _)) in groups.iter().enumerate() {
        let _ = writeln!(
            s,
            "*SHELL SECTION, ELSET=WALL_THIN_{}, MATERIAL=WALL_MATERIAL\n{tk}",
            k + 1
        );
    }
    s.push_str(
        "** Example analysis (uncomment): both ends held, 0.016 MPa (120 mmHg) in the lumen.\n\
         ** *STEP\n** *STATIC\n** *BOUNDARY\n** END_PROXIMAL, 1, 6\n** END_DISTAL, 1, 6\n\
         ** *DSLOAD\n** INNER, P, 0.016\n** *NODE FILE\n** U\n** *EL FILE\n** S\n** *END STEP\n",
    );
    Ok(InpDeck { text: s, thinned })
}

/// Legacy ASCII VTK unstructured grid with VTK_QUAD (type 9) cells and the outward nodal
/// normals as point data.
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
    let _ = writeln!(
        s,
        "POINT_DATA {}\nNORMALS normals double",
        shell.nodes.len()
    );
    for n in &shell.normals {
        let _ = writeln!(s, "{:.9e} {:.9e} {:.9e}", n[0], n[1], n[2]);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    /// A closed tube grid: nu columns around with the seam duplicated, nv rings; `reverse`
    /// runs u the other way round (normals inward before the shell turns them).
    fn tube(nu: usize, nv: usize, reverse: bool) -> Vec<Point3> {
        (0..nu)
            .flat_map(|i| {
                let s = if reverse { -1.0 } else { 1.0 };
                let th = s * std::f64::consts::TAU * i as f64 / (nu - 1) as f64;
                (0..nv).map(move |j| [10.0 * th.cos(), 10.0 * th.sin(), 3.0 * j as f64])
            })
            .collect()
    }

    /// Parses the .inp back: node count, elements, node and element sets.
    fn parse(inp: &str) -> (usize, Vec<[usize; 4]>, HashMap<String, Vec<usize>>) {
        let mut section = String::new();
        let (mut nodes, mut elems, mut sets) =
            (0, Vec::new(), HashMap::<String, Vec<usize>>::new());
        for line in inp.lines() {
            if line.starts_with("**") {
                continue;
            }
            if let Some(kw) = line.strip_prefix('*') {
                section = kw.to_string();
                continue;
            }
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            if section.starts_with("NODE,") {
                assert_eq!(f.len(), 4);
                nodes += 1;
            } else if section.starts_with("ELEMENT, TYPE=S4") {
                let v: Vec<usize> = f.iter().map(|x| x.parse().unwrap()).collect();
                elems.push([v[1], v[2], v[3], v[4]]);
            } else if let Some(name) = section
                .strip_prefix("NSET, NSET=")
                .or(section.strip_prefix("ELSET, ELSET="))
            {
                sets.entry(name.to_string())
                    .or_default()
                    .extend(f.iter().map(|x| x.parse::<usize>().unwrap()));
            }
        }
        (nodes, elems, sets)
    }

    #[test]
    fn inp_has_the_expected_counts_distinct_nodes_and_outward_orientation() {
        let (nu, nv) = (13, 6);
        for reverse in [false, true] {
            let shell = quad_shell(&tube(nu, nv, reverse), [nu, nv], true).unwrap();
            assert!(shell.closed);
            let deck = to_inp(&shell, "test", &ShellOptions::default()).unwrap();
            assert!(deck.thinned.is_empty());
            let inp = deck.text;
            assert!(inp.contains("*SHELL SECTION, ELSET=WALL, MATERIAL=WALL_MATERIAL\n2\n"));
            assert!(inp.contains("*SURFACE, NAME=INNER, TYPE=ELEMENT\nWALL, SNEG\n"));
            assert_eq!(inp.matches("\n*NORMAL\n").count(), 1);
            let (nodes, elems, sets) = parse(&inp);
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
            // Outward normals whichever way u runs.
            let p = |v: usize| shell.nodes[v - 1];
            for e in &elems {
                let n = cross(sub(p(e[1]), p(e[0])), sub(p(e[3]), p(e[0])));
                let r = [p(e[0])[0], p(e[0])[1], 0.0];
                assert!(dot(n, r) > 0.0, "reverse {reverse}");
            }
            assert!(
                shell
                    .normals
                    .iter()
                    .zip(&shell.nodes)
                    .all(|(n, x)| dot(*n, [x[0], x[1], 0.0]) > 9.9)
            );
        }
    }

    #[test]
    fn the_seam_is_one_row_whatever_the_gap_and_welded_meshes_are_accepted() {
        let (nu, nv) = (9, 4);
        let mut cracked = tube(nu, nv, false);
        for p in &mut cracked[(nu - 1) * nv..] {
            p[1] += 0.7;
        }
        let s = quad_shell(&cracked, [nu, nv], true).unwrap();
        assert_eq!(s.nodes.len(), (nu - 1) * nv);
        assert!((s.seam_gap_mm - 0.7).abs() < 1e-12);
        assert!((s.nodes[0][1] - 0.35).abs() < 1e-12);
        let welded = quad_shell(&s.nodes, [nu, nv], true).unwrap();
        assert_eq!(welded.nodes, s.nodes);
        assert_eq!(welded.quads, s.quads);
        // The same points as an open sheet keep both rows.
        let open = quad_shell(&cracked, [nu, nv], false).unwrap();
        assert!(!open.closed && open.nodes.len() == nu * nv);
        assert!(matches!(
            quad_shell(&s.nodes, [nu, nv], false),
            Err(ShellError::GridMismatch { .. })
        ));
    }

    #[test]
    fn elements_that_would_invert_are_thinned_and_listed() {
        // A tube of radius 10 pinched to 0.8 mm at ring 2: there the wall curves tighter than
        // half of 2 mm, and the inner offset layer crosses the axis.
        let (nu, nv) = (25, 5);
        let mut pts = tube(nu, nv, false);
        for i in 0..nu {
            let k = i * nv + 2;
            pts[k] = [0.08 * pts[k][0], 0.08 * pts[k][1], pts[k][2]];
        }
        let shell = quad_shell(&pts, [nu, nv], true).unwrap();
        let deck = to_inp(&shell, "crease", &ShellOptions::default()).unwrap();
        // Every element on the pinched ring, and nothing two rings away from it.
        let ids: Vec<usize> = deck.thinned.iter().map(|e| e.element).collect();
        for (e, q) in shell.quads.iter().enumerate() {
            let rings: Vec<usize> = q.iter().map(|v| v % nv).collect();
            if rings.contains(&2) {
                assert!(ids.contains(&(e + 1)), "element {} on the pinch", e + 1);
            }
            if rings.iter().all(|&j| j == 0) || rings.iter().all(|&j| j >= 4) {
                assert!(!ids.contains(&(e + 1)));
            }
        }
        assert!(deck.thinned.iter().all(|e| e.thickness_mm < 2.0));
        for e in &deck.thinned {
            let q = &shell.quads[e.element - 1];
            assert!(expands_validly(&shell, q, e.thickness_mm));
            assert!(!expands_validly(&shell, q, 2.0));
        }
        assert!(deck.text.contains("** THINNED: "));
        assert!(deck.text.contains("*ELSET, ELSET=WALL_THIN_1\n"));
        assert!(
            deck.text
                .contains("*SHELL SECTION, ELSET=WALL_FULL, MATERIAL=WALL_MATERIAL\n2\n")
        );
        // A shell thinner than the pinch's radius needs no thinning.
        let thin = ShellOptions {
            thickness_mm: 0.5,
            normals: false,
        };
        let deck = to_inp(&shell, "pinch", &thin).unwrap();
        assert!(deck.thinned.is_empty(), "{:?}", deck.thinned);
        assert!(!deck.text.contains("*NORMAL"));
    }

    #[test]
    fn vtk_lists_every_quad_and_bad_grids_and_thicknesses_are_refused() {
        let shell = quad_shell(&tube(5, 3, false), [5, 3], true).unwrap();
        let vtk = to_vtk(&shell, "t");
        assert!(
            vtk.contains("POINTS 12 double")
                && vtk.contains("CELLS 8 40")
                && vtk.contains("CELL_TYPES 8")
                && vtk.contains("POINT_DATA 12\nNORMALS normals double")
        );
        assert!(matches!(
            quad_shell(&tube(5, 3, false), [4, 3], true),
            Err(ShellError::GridMismatch { .. })
        ));
        assert_eq!(
            quad_shell(&tube(5, 3, false)[..3], [1, 3], false),
            Err(ShellError::TooSmall)
        );
        for t in [0.0, -1.0, f64::NAN, f64::INFINITY, 51.0] {
            let o = ShellOptions {
                thickness_mm: t,
                normals: true,
            };
            assert!(matches!(
                to_inp(&shell, "t", &o),
                Err(ShellError::BadThickness { .. })
            ));
        }
        let open: Vec<Point3> = (0..6).map(|k| [k as f64, (k % 3) as f64, 0.0]).collect();
        let s = quad_shell(&open, [2, 3], false).unwrap();
        assert!(!s.closed && s.nodes.len() == 6 && s.quads.len() == 2);
    }
}
