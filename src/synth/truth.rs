//! What a synthetic case knows about itself, for tests: the analytic shape, centerline samples,
//! the clean mesh, and which boundary loop is which end, stump or hole.

use super::shape::TubeShape;
use crate::mesh::{Mesh, Point3};

/// One centerline sample.
#[derive(Debug, Clone, PartialEq)]
pub struct CenterlineSample {
    /// Arc length from the nominal root, mm.
    pub u_mm: f64,
    pub point: Point3,
    /// Unit tangent, pointing distally.
    pub tangent: Point3,
    /// Base radius (without sinus bulge), mm.
    pub base_radius_mm: f64,
    /// Largest wall radius around this section (the sinus lobes included), mm.
    pub max_radius_mm: f64,
}

/// A coronary stump as built.
#[derive(Debug, Clone, PartialEq)]
pub struct StumpTruth {
    /// Sinus it sits on: 0 left coronary, 1 right coronary.
    pub sinus: usize,
    /// Centre of its footprint on the wall, mm.
    pub base_center: Point3,
    /// Unit axis, pointing away from the wall.
    pub axis: Point3,
    pub radius_mm: f64,
    pub length_mm: f64,
    /// Radius of the wall disk the stump and its flare replace, mm.
    pub footprint_radius_mm: f64,
    /// Open end's boundary loop (indices into the raw mesh, in its faces' winding).
    pub end_loop: Vec<usize>,
}

/// A hole as punched.
#[derive(Debug, Clone, PartialEq)]
pub struct HoleTruth {
    /// Centre on the clean wall, mm.
    pub center: Point3,
    /// Radius of the disk whose quads were removed, mm.
    pub radius_mm: f64,
    /// Boundary loop (indices into the raw mesh, in its faces' winding).
    pub boundary: Vec<usize>,
}

/// Everything a test needs to judge a pipeline stage against the generator.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthTruth {
    /// The analytic wall (centerline, radius, sinus lobes, end cuts) the mesh samples.
    pub shape: TubeShape,
    /// Centerline every 0.5 mm over the whole tube, root first.
    pub centerline: Vec<CenterlineSample>,
    /// The case before noise and holes: same stumps and ends, noise-free positions.
    pub clean: Mesh,
    /// For each raw vertex its index in `clean` (raw vertices are a subset: hole interiors go).
    pub raw_to_clean: Vec<usize>,
    /// Normal displacement applied to each raw vertex, mm.
    pub noise_mm: Vec<f64>,
    /// Boundary loops of the two ends (raw indices, in their faces' winding): root, then distal.
    pub end_loops: [Vec<usize>; 2],
    pub stumps: Vec<StumpTruth>,
    pub holes: Vec<HoleTruth>,
}

/// How the generator met its targets.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthReport {
    /// Grid spacing chosen for the wall, mm.
    pub spacing_mm: f64,
    /// Wall grid rings (root to distal) and vertices per ring.
    pub n_rings: usize,
    pub n_around: usize,
    /// Layout passes spent matching the face count.
    pub layout_iterations: usize,
    pub target_faces: usize,
    pub n_faces: usize,
    pub n_vertices: usize,
    /// `n_faces / target_faces - 1`.
    pub face_count_error: f64,
}

/// A synthetic raw aorta and its ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthAorta {
    /// The raw mesh: noise, holes, stumps, uneven ends.
    pub mesh: Mesh,
    pub truth: SynthTruth,
    pub report: SynthReport,
}
