//! Memory estimates of the job kinds, checked before a job is queued: a training, preprocessing
//! or fit whose working set would pass the per-job budget (`Config::job_memory_bytes`) is
//! refused with 422 and the figures, instead of starving every other job of memory.
//!
//! The estimates are deliberately pessimistic models of the peak working set, in bytes per
//! element of what dominates each stage (a mesh with its topology, BVH and stage copies; the
//! landmark grids, gradients and optimizer history of every shape; the fit's pair Jacobian);
//! their constants are rounded up from the data structures, not measured, so a job inside the
//! budget fits in it with room to spare. They depend only on sizes the request already knows
//! (the stored meshes' reports, the options, the model's arrays).

use crate::preprocess::PreprocessOptions;
use crate::ssm::fit::FitOptions;
use crate::ssm::train::TrainOptions;

/// Fixed cost of any job (buffers, thread stacks, the serialised result).
const BASE: u64 = 16 << 20;
/// Per face of the full-resolution mesh: the mesh (24 B), its topology (edges, adjacency, CSR
/// lists: about 150 B), repair and hole-filling buffers, smoothing copies, decimation quadrics
/// and heap, and the alignment BVH, each alive in turn, some at once.
const PER_FACE: u64 = 600;
/// Per vertex of the full mesh beyond the face share (positions, normals, Laplacians, maps).
const PER_VERTEX: u64 = 200;
/// Stage meshes kept for download (repaired, filled, trimmed, smoothed, decimated, aligned,
/// parametrization), each about 24 B per vertex and 24 B per face.
const KEPT_STAGES: u64 = 7;
/// Per face of the decimated mesh: the embedding's sparse LU and the stretch iterations.
const PER_DECIMATED_FACE: u64 = 2048;
/// Per grid sample: the point, its parameter, basis rows and the least-squares fit.
const PER_GRID_POINT: u64 = 256;
/// Per landmark of each shape during correspondence: positions, gradients, the grid basis and
/// the area weights' normals (about 16 points of 24 B).
const PER_LANDMARK: u64 = 16 * 24;

/// A stored mesh's size, from its report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MeshSize {
    pub vertices: usize,
    pub faces: usize,
}

impl MeshSize {
    pub fn of(mesh: &crate::service::store::meshes::MeshRecord) -> MeshSize {
        MeshSize {
            vertices: mesh.report.vertices,
            faces: mesh.report.faces,
        }
    }
}

fn mul(a: usize, b: u64) -> u64 {
    (a as u64).saturating_mul(b)
}

/// Peak working set of preprocessing one mesh with options `o` (bytes).
pub fn preprocess_bytes(mesh: MeshSize, o: &PreprocessOptions) -> u64 {
    let [nu, nv] = o.grid;
    let kept = if o.keep_meshes {
        KEPT_STAGES.saturating_mul(mul(mesh.vertices, 24).saturating_add(mul(mesh.faces, 24)))
    } else {
        0
    };
    BASE.saturating_add(mul(mesh.faces, PER_FACE))
        .saturating_add(mul(mesh.vertices, PER_VERTEX))
        .saturating_add(kept)
        .saturating_add(mul(
            o.decimate.target_faces.min(mesh.faces),
            PER_DECIMATED_FACE,
        ))
        .saturating_add(mul(nu.saturating_mul(nv), PER_GRID_POINT))
}

/// Peak working set of training from `meshes` (bytes): the largest meshes preprocessed at once
/// (one per worker thread), then correspondence and evaluation over every shape's landmarks.
pub fn train_bytes(meshes: &[MeshSize], o: &TrainOptions, threads: usize) -> u64 {
    let mut per_mesh: Vec<u64> = meshes
        .iter()
        .map(|m| preprocess_bytes(*m, &o.preprocess))
        .collect();
    per_mesh.sort_unstable_by(|a, b| b.cmp(a));
    let preprocess: u64 = per_mesh
        .iter()
        .take(threads.max(1))
        .fold(0u64, |acc, b| acc.saturating_add(*b));
    let n = meshes.len();
    let l = o.correspondence.landmarks;
    let landmarks = l.saturating_mul(l);
    let [nu, nv] = o.preprocess.grid;
    // What every shape keeps after its preprocessing: the fitted surface and its grid samples.
    let surfaces = mul(n, mul(nu.saturating_mul(nv), 3 * 24));
    let correspondence = mul(n, mul(landmarks, PER_LANDMARK))
        // The Gram matrix and its eigenvectors, n_S x n_S, a few copies.
        .saturating_add(mul(n.saturating_mul(n), 4 * 8))
        // The model's modes, up to n_S of n_P points.
        .saturating_add(mul(n, mul(landmarks, 24)));
    BASE.saturating_add(preprocess)
        .saturating_add(surfaces)
        .saturating_add(correspondence)
}

/// Per scan face, what the fit's split of the scan holds at once beside the scan's own
/// structures (`ssm::fit::split`: the opened, filled and trimmed copies, about 48 B a face each,
/// and the topologies and hole-filling buffers of preprocessing's stages, about 300 B).
const FIT_SPLIT_PER_FACE: u64 = 450;

/// Peak working set of fitting a model of `n_landmarks` and `n_modes` to a scan (bytes): the
/// scan with its BVH and topology while preprocessing's stages split it, the model's basis, and
/// the pair Jacobian of pose and modes.
pub fn fit_bytes(scan: MeshSize, n_landmarks: usize, n_modes: usize, o: &FitOptions) -> u64 {
    let unknowns = n_modes.saturating_add(7) as u64;
    let pairs = n_landmarks.saturating_add(o.samples.min(scan.vertices));
    let refine = if o.refine.is_some() {
        // The refinement's sparse SPD system on the landmark grid (3 unknowns per landmark).
        mul(n_landmarks, 3 * 50 * 8)
    } else {
        0
    };
    BASE.saturating_add(mul(scan.faces, 400 + FIT_SPLIT_PER_FACE))
        .saturating_add(mul(scan.vertices, 100))
        .saturating_add(mul(n_landmarks, 24).saturating_mul(n_modes as u64 + 2))
        .saturating_add(mul(pairs, 3 * 8).saturating_mul(unknowns))
        .saturating_add(refine)
}

/// Why a job was refused before it was queued.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "{what} needs an estimated {} MiB, more than the per-job memory budget of {} MiB \
     (AORTA_SSM_JOB_MEMORY_BYTES); use fewer or smaller meshes, a smaller grid or fewer samples",
    .estimate.div_ceil(1 << 20), .budget >> 20
)]
pub struct OverBudget {
    pub what: &'static str,
    pub estimate: u64,
    pub budget: u64,
}

/// `Ok` when `estimate` fits in `budget` (0 switches the check off).
pub fn check(what: &'static str, estimate: u64, budget: u64) -> Result<(), OverBudget> {
    if budget > 0 && estimate > budget {
        return Err(OverBudget {
            what,
            estimate,
            budget,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimates_grow_with_the_work_and_saturate_instead_of_wrapping() {
        let small = MeshSize {
            vertices: 35_000,
            faces: 70_000,
        };
        let big = MeshSize {
            vertices: 2_500_000,
            faces: 5_000_000,
        };
        let o = PreprocessOptions::default();
        let a = preprocess_bytes(small, &o);
        // The paper's raw size preprocesses in well under a gigabyte, a 5M-face scan needs more.
        assert!(a > BASE && a < 1 << 30, "{a}");
        assert!(preprocess_bytes(big, &o) > 10 * a);
        let t = TrainOptions::default();
        let few = train_bytes(&[small; 3], &t, 2);
        let many = train_bytes(&[small; 200], &t, 2);
        assert!(many > few);
        let huge = MeshSize {
            vertices: usize::MAX,
            faces: usize::MAX,
        };
        assert_eq!(preprocess_bytes(huge, &o), u64::MAX);
        let f = FitOptions::default();
        assert!(fit_bytes(small, 51 * 51, 10, &f) < 1 << 30);
        assert!(check("x", 10, 0).is_ok());
        assert!(check("x", 10, 10).is_ok());
        let e = check("this training", 3 << 20, 1 << 20).unwrap_err();
        assert!(e.to_string().contains("3 MiB"), "{e}");
    }
}
