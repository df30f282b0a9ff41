//! The mesh report of SPEC 1.1: counts, components, boundary loops, defects, bounding box and
//! area, measured on upload and after each preprocessing stage.
//!
//! Also the small shared measures the repair and smoothing stages need: the exact position key
//! that defines a duplicate vertex, the degenerate-face rule, and the (capped) enclosed volume.

use std::collections::HashMap;

use super::{Mesh, Point3, Topology, vec3};

/// One boundary loop: how many vertices it has and its length (mm).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BoundaryLoopReport {
    pub vertices: usize,
    pub length: f64,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BoundingBox {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

/// What upload measures of a mesh (SPEC 1.1); lengths in the mesh's units (mm after conversion).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MeshReport {
    pub vertices: usize,
    pub faces: usize,
    /// Connected components of faces, where two faces are connected when they share an edge
    /// (so the two wings of a bow-tie count as two components, as trimesh counts them).
    pub components: usize,
    /// Longest first.
    pub boundary_loops: Vec<BoundaryLoopReport>,
    pub non_manifold_edges: usize,
    pub non_manifold_vertices: usize,
    /// Faces with a repeated vertex or (near) zero area, see [`is_degenerate`].
    pub degenerate_faces: usize,
    /// Vertices whose position exactly equals that of an earlier vertex.
    pub duplicate_vertices: usize,
    pub bbox: BoundingBox,
    pub area: f64,
    /// The label image the mesh was extracted from, when it came from one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<super::image::ImageInfo>,
}

/// A face is degenerate when its area is at most this times the square of its longest edge.
///
/// Relative to the face's own size, so the rule does not depend on units: an equilateral
/// triangle has ratio 0.43, a sliver with aspect ratio 10^6 still has about 10^-6, while three
/// collinear points give rounding noise of order 10^-16.
pub const DEGENERATE_AREA_RATIO: f64 = 1e-10;

/// True when face `f` repeats a vertex index or its area is at most
/// [`DEGENERATE_AREA_RATIO`] times its longest edge squared (which also covers three
/// coincident positions: area 0 <= 0).
pub fn is_degenerate(vertices: &[Point3], f: [usize; 3]) -> bool {
    if f[0] == f[1] || f[1] == f[2] || f[0] == f[2] {
        return true;
    }
    let (a, b, c) = (vertices[f[0]], vertices[f[1]], vertices[f[2]]);
    let longest_sq = [vec3::sub(b, a), vec3::sub(c, b), vec3::sub(a, c)]
        .iter()
        .map(|&e| vec3::dot(e, e))
        .fold(0.0, f64::max);
    vec3::triangle_area(a, b, c) <= DEGENERATE_AREA_RATIO * longest_sq
}

/// The exact identity of a position: the bit patterns of its coordinates, with -0.0 read as
/// 0.0 so that the two zeros (equal as numbers) are one position. Coordinates are finite.
pub fn exact_key(p: Point3) -> [u64; 3] {
    // `+ 0.0` turns -0.0 into +0.0 and leaves every other finite value unchanged.
    [
        (p[0] + 0.0).to_bits(),
        (p[1] + 0.0).to_bits(),
        (p[2] + 0.0).to_bits(),
    ]
}

/// For each vertex, the index of the first vertex at exactly the same position (itself when it
/// is the first). Length `vertices.len()`.
pub fn first_at_same_position(vertices: &[Point3]) -> Vec<usize> {
    let mut first: HashMap<[u64; 3], usize> = HashMap::with_capacity(vertices.len());
    vertices
        .iter()
        .enumerate()
        .map(|(i, &p)| *first.entry(exact_key(p)).or_insert(i))
        .collect()
}

/// Length (mm) of a closed polyline through `cycle` (last vertex joined back to the first).
pub fn loop_length(vertices: &[Point3], cycle: &[usize]) -> f64 {
    (0..cycle.len())
        .map(|i| vec3::dist(vertices[cycle[i]], vertices[cycle[(i + 1) % cycle.len()]]))
        .sum()
}

/// Signed volume (mm^3) enclosed by the faces, each closed boundary loop capped by a fan to its
/// centroid: sum over triangles of det(a, b, c) / 6 (divergence theorem).
///
/// The caps make the value independent of the origin for open meshes, and for a coherently
/// wound mesh its sign says whether the normals point out (positive) or in. The loops must
/// follow the winding as [`Topology::boundary_loops`] returns them. For a closed mesh this is
/// the ordinary enclosed volume.
pub fn capped_volume(mesh: &Mesh, loops: &[Vec<usize>]) -> f64 {
    capped_volume_of(mesh.vertices(), mesh.faces(), loops)
}

/// [`capped_volume`] on bare vertex and face slices (indices in range, at least one face).
pub fn capped_volume_of(v: &[Point3], faces: &[[usize; 3]], loops: &[Vec<usize>]) -> f64 {
    // Shift to a point near the mesh so the determinants do not cancel large offsets
    // (scanner coordinates sit hundreds of mm from the origin).
    let o = v[faces[0][0]];
    let det = |a: Point3, b: Point3, c: Point3| {
        let (a, b, c) = (vec3::sub(a, o), vec3::sub(b, o), vec3::sub(c, o));
        vec3::dot(a, vec3::cross(b, c))
    };
    let mut six_v: f64 = faces.iter().map(|f| det(v[f[0]], v[f[1]], v[f[2]])).sum();
    for cycle in loops {
        let n = cycle.len() as f64;
        let c = cycle
            .iter()
            .fold([0.0; 3], |s, &i| vec3::add(s, vec3::scale(v[i], 1.0 / n)));
        for i in 0..cycle.len() {
            let (a, b) = (v[cycle[i]], v[cycle[(i + 1) % cycle.len()]]);
            // The face lies left of a -> b, so the cap uses the edge the other way round.
            six_v += det(b, a, c);
        }
    }
    six_v / 6.0
}

/// Measures the report of a mesh (SPEC 1.1): one topology build plus linear passes. Measured
/// in release (thread CPU time, on a shared 2-core machine under load): about 10 ms for the
/// 40,000-face V2 aorta and for a 70,000-face tube, of which the topology build is 4 ms.
pub fn measure(mesh: &Mesh) -> MeshReport {
    let topo = Topology::build(mesh);
    measure_with(mesh, &topo)
}

/// [`measure`] with a topology the caller already built for this mesh.
pub fn measure_with(mesh: &Mesh, topo: &Topology) -> MeshReport {
    let v = mesh.vertices();
    let mut boundary_loops: Vec<BoundaryLoopReport> = topo
        .boundary_loops()
        .iter()
        .map(|cycle| BoundaryLoopReport {
            vertices: cycle.len(),
            length: loop_length(v, cycle),
        })
        .collect();
    boundary_loops.sort_by(|a, b| {
        b.length
            .total_cmp(&a.length)
            .then(b.vertices.cmp(&a.vertices))
    });

    let degenerate_faces = mesh
        .faces()
        .iter()
        .filter(|&&f| is_degenerate(v, f))
        .count();
    let duplicate_vertices = first_at_same_position(v)
        .iter()
        .enumerate()
        .filter(|&(i, &first)| first != i)
        .count();

    let mut min = [f64::INFINITY; 3];
    let mut max = [f64::NEG_INFINITY; 3];
    for p in v {
        for k in 0..3 {
            min[k] = min[k].min(p[k]);
            max[k] = max[k].max(p[k]);
        }
    }
    let area = mesh
        .faces()
        .iter()
        .map(|f| vec3::triangle_area(v[f[0]], v[f[1]], v[f[2]]))
        .sum();

    MeshReport {
        vertices: mesh.n_vertices(),
        faces: mesh.n_faces(),
        components: topo.n_face_components(),
        boundary_loops,
        non_manifold_edges: topo.non_manifold_edges().len(),
        non_manifold_vertices: topo.non_manifold_vertices().len(),
        degenerate_faces,
        duplicate_vertices,
        bbox: BoundingBox { min, max },
        area,
        image: None,
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// A unit-free axis-aligned cube of side `s` with outward counter-clockwise faces.
    pub(crate) fn cube(s: f64) -> Mesh {
        let v = (0..8)
            .map(|i| {
                [
                    s * (i & 1) as f64,
                    s * ((i >> 1) & 1) as f64,
                    s * ((i >> 2) & 1) as f64,
                ]
            })
            .collect();
        let quads = [
            [0, 2, 3, 1], // z = 0, normal -z
            [4, 5, 7, 6], // z = s, normal +z
            [0, 1, 5, 4], // y = 0, normal -y
            [2, 6, 7, 3], // y = s, normal +y
            [0, 4, 6, 2], // x = 0, normal -x
            [1, 3, 7, 5], // x = s, normal +x
        ];
        let faces = quads
            .iter()
            .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
            .collect();
        Mesh::new(v, faces).unwrap()
    }

    /// An open frustum along z: `n` vertices per ring, `rings` rings from radius `r0` at z = 0
    /// to `r1` at z = `h`, faces wound so normals point away from the axis.
    pub(crate) fn frustum(n: usize, rings: usize, r0: f64, r1: f64, h: f64) -> Mesh {
        let mut v = Vec::new();
        for j in 0..rings {
            let t = j as f64 / (rings - 1) as f64;
            let r = r0 + (r1 - r0) * t;
            for i in 0..n {
                let a = 2.0 * PI * i as f64 / n as f64;
                v.push([r * a.cos(), r * a.sin(), h * t]);
            }
        }
        let mut f = Vec::new();
        for j in 0..rings - 1 {
            for i in 0..n {
                let (a, b) = (j * n + i, j * n + (i + 1) % n);
                let (c, d) = (a + n, b + n);
                f.push([a, b, d]);
                f.push([a, d, c]);
            }
        }
        Mesh::new(v, f).unwrap()
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * b.abs().max(1.0)
    }

    #[test]
    fn cube_is_closed_and_clean() {
        let r = measure(&cube(2.0));
        assert_eq!((r.vertices, r.faces, r.components), (8, 12, 1));
        assert!(r.boundary_loops.is_empty());
        assert_eq!((r.non_manifold_edges, r.non_manifold_vertices), (0, 0));
        assert_eq!((r.degenerate_faces, r.duplicate_vertices), (0, 0));
        assert_eq!(r.bbox.min, [0.0; 3]);
        assert_eq!(r.bbox.max, [2.0; 3]);
        assert!(close(r.area, 24.0, 1e-12));
        assert!(close(capped_volume(&cube(2.0), &[]), 8.0, 1e-12));
    }

    #[test]
    fn frustum_loops_have_polygon_perimeters_longest_first() {
        let n = 24;
        let m = frustum(n, 5, 1.0, 2.0, 3.0);
        let r = measure(&m);
        assert_eq!(r.components, 1);
        assert_eq!(r.boundary_loops.len(), 2);
        let perimeter = |radius: f64| 2.0 * n as f64 * radius * (PI / n as f64).sin();
        assert_eq!(r.boundary_loops[0].vertices, n);
        assert!(close(r.boundary_loops[0].length, perimeter(2.0), 1e-12));
        assert!(close(r.boundary_loops[1].length, perimeter(1.0), 1e-12));
        assert_eq!((r.non_manifold_edges, r.non_manifold_vertices), (0, 0));
        // Capped volume of the polygonal frustum: h/3 (A0 + A1 + sqrt(A0 A1)), A = n/2 r^2 sin(2pi/n).
        let area = |radius: f64| 0.5 * n as f64 * radius * radius * (2.0 * PI / n as f64).sin();
        let (a0, a1) = (area(1.0), area(2.0));
        let want = 3.0 / 3.0 * (a0 + a1 + (a0 * a1).sqrt());
        let topo = Topology::build(&m);
        // Rings are similar polygons at the same angles, so the sides are planar trapezoids and
        // the prism-frustum formula is exact.
        assert!(close(
            capped_volume(&m, &topo.boundary_loops()),
            want,
            1e-10
        ));
    }

    #[test]
    fn capped_volume_is_origin_free_and_flips_sign_with_winding() {
        let m = frustum(16, 4, 1.0, 1.0, 2.0);
        let loops = Topology::build(&m).boundary_loops();
        let v0 = capped_volume(&m, &loops);
        assert!(v0 > 0.0);
        let shifted: Vec<_> = m
            .vertices()
            .iter()
            .map(|p| vec3::add(*p, [300.0, -200.0, 150.0]))
            .collect();
        let moved = m.with_vertices(shifted).unwrap();
        assert!(close(capped_volume(&moved, &loops), v0, 1e-9));
        let flipped_faces = m.faces().iter().map(|f| [f[0], f[2], f[1]]).collect();
        let flipped = Mesh::new(m.vertices().to_vec(), flipped_faces).unwrap();
        let floops = Topology::build(&flipped).boundary_loops();
        assert!(close(capped_volume(&flipped, &floops), -v0, 1e-12));
    }

    #[test]
    fn duplicates_and_degenerates_are_counted() {
        // Two triangles that touch at positions but share no index, one face with a repeated
        // index, one collinear face and one face on three coincident positions.
        let v = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 0.0, 0.0],  // duplicate of 1
            [-0.0, 1.0, 0.0], // duplicate of 2 (-0.0 == 0.0)
            [1.0, 1.0, 0.0],
            [2.0, 0.0, 0.0],
            [3.0, 0.0, 0.0],
            [5.0, 5.0, 5.0],
            [5.0, 5.0, 5.0], // duplicate of 8
            [5.0, 5.0, 5.0], // duplicate of 8
        ];
        let faces = vec![[0, 1, 2], [3, 5, 4], [0, 0, 1], [1, 6, 7], [8, 9, 10]];
        let r = measure(&Mesh::new(v, faces).unwrap());
        assert_eq!(r.duplicate_vertices, 4);
        assert_eq!(r.degenerate_faces, 3);
        assert_eq!(r.bbox.min, [0.0, 0.0, 0.0]);
        assert_eq!(r.bbox.max, [5.0, 5.0, 5.0]);
        assert!(close(r.area, 1.0, 1e-12));
    }

    #[test]
    fn thin_but_real_sliver_is_not_degenerate() {
        let v = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 1e-6, 0.0]];
        assert!(!is_degenerate(&v, [0, 1, 2]));
        let v = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.3, 0.0, 0.0]];
        assert!(is_degenerate(&v, [0, 1, 2]));
    }

    #[test]
    fn fin_edge_and_bow_tie_are_non_manifold() {
        // Three faces on edge (0, 1).
        let fin = Mesh::new(
            vec![
                [0.0; 3],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, -1.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            vec![[0, 1, 2], [1, 0, 3], [0, 1, 4]],
        )
        .unwrap();
        let r = measure(&fin);
        assert_eq!(r.non_manifold_edges, 1);
        assert_eq!(r.non_manifold_vertices, 2);
        assert_eq!(r.components, 1);

        // Two triangles meeting at vertex 0 only.
        let bow = Mesh::new(
            vec![
                [0.0; 3],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [-1.0, 0.0, 0.0],
                [-1.0, -1.0, 0.0],
            ],
            vec![[0, 1, 2], [0, 3, 4]],
        )
        .unwrap();
        let r = measure(&bow);
        assert_eq!((r.non_manifold_edges, r.non_manifold_vertices), (0, 1));
        assert_eq!(r.components, 2);
        assert_eq!(r.boundary_loops.len(), 2);
        assert!(r.boundary_loops.iter().all(|l| l.vertices == 3));
    }

    #[test]
    fn report_serializes_with_the_api_field_names() {
        let json = serde_json::to_value(measure(&cube(1.0))).unwrap();
        for key in [
            "vertices",
            "faces",
            "components",
            "boundary_loops",
            "non_manifold_edges",
            "non_manifold_vertices",
            "degenerate_faces",
            "duplicate_vertices",
            "bbox",
            "area",
        ] {
            assert!(json.get(key).is_some(), "missing {key}");
        }
    }
}
#[cfg(test)]
mod timing {
    /// Guards the speed the upload path relies on: a 70,000-face tube measured in well under a
    /// second even in the test profile (about 25 ms at opt-level 1; release is faster).
    #[test]
    fn large_tube_is_measured_quickly_and_correctly() {
        let m = super::tests::frustum(350, 101, 10.0, 12.0, 100.0);
        let t = std::time::Instant::now();
        let r = super::measure(&m);
        let seconds = t.elapsed().as_secs_f64();
        eprintln!("measure on {} faces: {:.1} ms", r.faces, seconds * 1e3);
        assert_eq!((r.vertices, r.faces, r.components), (35_350, 70_000, 1));
        assert_eq!(r.boundary_loops.len(), 2);
        assert!(r.boundary_loops.iter().all(|l| l.vertices == 350));
        assert_eq!((r.non_manifold_edges, r.non_manifold_vertices), (0, 0));
        assert!(seconds < 1.0, "measure took {seconds} s");
    }
}
