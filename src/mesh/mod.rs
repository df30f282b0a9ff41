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
#[derive(Debug, Clone, PartialEq)]
pub struct Mesh {
    vertices: Vec<Point3>,
    faces: Vec<Face>,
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
        Ok(Self { vertices, faces })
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
        Self::new(vertices, self.faces.clone())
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
}
