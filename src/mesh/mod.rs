//! Triangle meshes: the validated `Mesh` type every stage consumes and produces, plus its
//! topology, report, file formats and repair operations.

pub mod align;
pub mod centerline;
pub mod closest;
pub mod decimate;
pub mod geodesic;
pub mod holes;
pub mod image;
pub mod io;
pub mod repair;
pub mod report;
pub mod smooth;
pub mod topology;
pub mod trim;

pub use topology::Topology;

/// A point or vector in 3D, in millimetres unless a caller says otherwise.
pub type Point3 = [f64; 3];

/// A triangle as three vertex indices, counter-clockwise seen from outside where the mesh is
/// oriented.
pub type Face = [usize; 3];

/// Why a vertex and face list is not a mesh.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshError {
    #[error("vertex {index} has a non-finite coordinate (NaN or infinity)")]
    NonFiniteVertex { index: usize },
    #[error("face {face} refers to vertex {vertex}, but the mesh has only {n_vertices} vertices")]
    IndexOutOfRange {
        face: usize,
        vertex: usize,
        n_vertices: usize,
    },
    #[error("the mesh has no faces")]
    NoFaces,
}

/// A triangle mesh whose faces index existing vertices and whose coordinates are finite.
///
/// It may still be non-manifold, have degenerate faces or duplicate vertices: those are facts
/// the report measures and repair removes, not reasons to refuse it.
///
/// Its [`Topology`] is built on first use ([`Mesh::topology`]) and kept: clones, and meshes
/// with the same faces at new positions, share it, so the stages of a chain that read the same
/// connectivity build it once.
#[derive(Clone)]
pub struct Mesh {
    vertices: Vec<Point3>,
    faces: Vec<Face>,
    topology: std::sync::OnceLock<std::sync::Arc<Topology>>,
}

/// Two meshes are equal when their vertices and faces are (the kept topology follows from them).
impl PartialEq for Mesh {
    fn eq(&self, other: &Self) -> bool {
        self.vertices == other.vertices && self.faces == other.faces
    }
}

impl std::fmt::Debug for Mesh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mesh")
            .field("vertices", &self.vertices)
            .field("faces", &self.faces)
            .finish()
    }
}

impl Mesh {
    /// Checks finiteness, index range and that there is at least one face.
    pub fn new(vertices: Vec<Point3>, faces: Vec<Face>) -> Result<Self, MeshError> {
        if let Some(index) = vertices
            .iter()
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            return Err(MeshError::NonFiniteVertex { index });
        }
        if faces.is_empty() {
            return Err(MeshError::NoFaces);
        }
        let n_vertices = vertices.len();
        for (face, f) in faces.iter().enumerate() {
            if let Some(&vertex) = f.iter().find(|&&v| v >= n_vertices) {
                return Err(MeshError::IndexOutOfRange {
                    face,
                    vertex,
                    n_vertices,
                });
            }
        }
        Ok(Self {
            vertices,
            faces,
            topology: std::sync::OnceLock::new(),
        })
    }

    /// The mesh's topology, built on the first call and kept (see the type's comment); the
    /// same as `Topology::build(self)`.
    pub fn topology(&self) -> &Topology {
        self.topology
            .get_or_init(|| std::sync::Arc::new(Topology::build(self)))
    }

    /// Keeps `topology` as this mesh's (what [`Mesh::topology`] returns): a stage that has
    /// built the topology of its output's faces already hands it on. It must be the
    /// topology of these faces and vertex count (checked in debug builds).
    pub(crate) fn with_topology(self, topology: Topology) -> Self {
        debug_assert!(
            topology.n_vertices() == self.n_vertices() && topology.faces() == self.faces(),
            "a topology of other faces"
        );
        let kept = std::sync::OnceLock::new();
        let _ = kept.set(std::sync::Arc::new(topology));
        Self {
            topology: kept,
            ..self
        }
    }

    pub fn vertices(&self) -> &[Point3] {
        &self.vertices
    }

    pub fn faces(&self) -> &[Face] {
        &self.faces
    }

    pub fn n_vertices(&self) -> usize {
        self.vertices.len()
    }

    pub fn n_faces(&self) -> usize {
        self.faces.len()
    }

    pub fn into_parts(self) -> (Vec<Point3>, Vec<Face>) {
        (self.vertices, self.faces)
    }

    /// The same connectivity with every coordinate multiplied by `factor` (unit conversion).
    pub fn scaled(mut self, factor: f64) -> Self {
        for p in &mut self.vertices {
            for c in p.iter_mut() {
                *c *= factor;
            }
        }
        self
    }

    /// The same connectivity at new positions; `vertices.len()` must equal `n_vertices()`.
    pub fn with_vertices(&self, vertices: Vec<Point3>) -> Result<Self, MeshError> {
        assert_eq!(
            vertices.len(),
            self.vertices.len(),
            "with_vertices keeps the vertex count"
        );
        let moved = Self::new(vertices, self.faces.clone())?;
        Ok(Self {
            topology: self.topology.clone(),
            ..moved
        })
    }
}

/// Small vector helpers on `[f64; 3]`, so geometry code reads like the formulas.
pub mod vec3 {
    use super::Point3;

    pub fn sub(a: Point3, b: Point3) -> Point3 {
        [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
    }
    pub fn add(a: Point3, b: Point3) -> Point3 {
        [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
    }
    pub fn scale(a: Point3, s: f64) -> Point3 {
        [a[0] * s, a[1] * s, a[2] * s]
    }
    pub fn dot(a: Point3, b: Point3) -> f64 {
        a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    }
    pub fn cross(a: Point3, b: Point3) -> Point3 {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    }
    pub fn norm(a: Point3) -> f64 {
        dot(a, a).sqrt()
    }
    pub fn dist(a: Point3, b: Point3) -> f64 {
        norm(sub(a, b))
    }
    /// `a / |a|`, or `a` unchanged when it is the zero vector.
    pub fn normalize(a: Point3) -> Point3 {
        let n = norm(a);
        if n > 0.0 { scale(a, 1.0 / n) } else { a }
    }
    /// Twice the signed area vector of triangle (a, b, c).
    pub fn triangle_normal(a: Point3, b: Point3, c: Point3) -> Point3 {
        cross(sub(b, a), sub(c, a))
    }
    pub fn triangle_area(a: Point3, b: Point3, c: Point3) -> f64 {
        0.5 * norm(triangle_normal(a, b, c))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn new_rejects_what_is_not_a_mesh() {
        let tri = vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        assert_eq!(Mesh::new(tri.clone(), vec![]), Err(MeshError::NoFaces));
        assert_eq!(
            Mesh::new(tri.clone(), vec![[0, 1, 3]]),
            Err(MeshError::IndexOutOfRange {
                face: 0,
                vertex: 3,
                n_vertices: 3
            })
        );
        let mut bad = tri.clone();
        bad[1][2] = f64::NAN;
        assert_eq!(
            Mesh::new(bad, vec![[0, 1, 2]]),
            Err(MeshError::NonFiniteVertex { index: 1 })
        );
        assert!(Mesh::new(tri, vec![[0, 1, 2]]).is_ok());
    }

    /// Every field of two topologies.
    fn same_topology(a: &Topology, b: &Topology) {
        assert_eq!(a.n_vertices(), b.n_vertices());
        assert_eq!(a.faces(), b.faces());
        assert_eq!(a.edges(), b.edges());
        for f in 0..a.faces().len() {
            assert_eq!(a.face_edges(f), b.face_edges(f));
        }
        for v in 0..a.n_vertices() {
            assert_eq!(a.vertex_faces(v), b.vertex_faces(v));
            assert_eq!(a.vertex_edges(v), b.vertex_edges(v));
        }
    }

    /// The kept topology is a fresh build's; clones and moved copies share it, and repair
    /// hands its own build on only when it is the output's.
    #[test]
    fn a_kept_topology_is_a_fresh_build() {
        let raw = crate::synth::generate(&crate::synth::SynthOptions {
            seed: 1,
            ..Default::default()
        })
        .unwrap()
        .mesh;
        same_topology(raw.topology(), &Topology::build(&raw));
        let copy = raw.clone();
        assert!(std::ptr::eq(copy.topology(), raw.topology()));
        let moved = raw
            .with_vertices(
                raw.vertices()
                    .iter()
                    .map(|p| vec3::scale(*p, 2.0))
                    .collect(),
            )
            .unwrap();
        assert!(std::ptr::eq(moved.topology(), raw.topology()));
        assert_eq!(copy, raw);
        for given in [None, Some(Topology::build(&raw))] {
            let (out, _) =
                crate::mesh::repair::repair_given(&raw, given, &Default::default()).unwrap();
            same_topology(out.topology(), &Topology::build(&out));
            let (plain, _) = crate::mesh::repair::repair(&raw, &Default::default()).unwrap();
            assert_eq!(out, plain);
        }
        // A mesh repair changes (a duplicated face) gets a topology of its own output.
        let (v, mut f) = raw.clone().into_parts();
        f.push(f[0]);
        let dup = Mesh::new(v, f).unwrap();
        let (out, r) = crate::mesh::repair::repair_given(
            &dup,
            Some(Topology::build(&dup)),
            &Default::default(),
        )
        .unwrap();
        assert_eq!(r.duplicate_faces, 1);
        same_topology(out.topology(), &Topology::build(&out));
    }
}
