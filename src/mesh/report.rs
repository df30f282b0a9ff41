//! The mesh report of SPEC 1.1: counts, components, boundary loops, defects, bounding box and
//! area, measured on upload and after each preprocessing stage.
//!
//! CONTRACT (skeleton): the struct's field names are the API's; the report work fills `measure`.

use super::Mesh;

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
    pub components: usize,
    /// Longest first.
    pub boundary_loops: Vec<BoundaryLoopReport>,
    pub non_manifold_edges: usize,
    pub non_manifold_vertices: usize,
    /// Faces with a repeated vertex or (near) zero area.
    pub degenerate_faces: usize,
    /// Vertices whose position exactly equals that of an earlier vertex.
    pub duplicate_vertices: usize,
    pub bbox: BoundingBox,
    pub area: f64,
}

/// Measures the report of a mesh.
pub fn measure(mesh: &Mesh) -> MeshReport {
    let _ = mesh;
    unimplemented!("filled by the report work")
}
