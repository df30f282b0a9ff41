//! The preprocessing chain of SPEC 1.2, stage after stage: repair, hole filling, trimming,
//! smoothing, decimation, alignment, parametrization, regular sampling and B-spline fitting, each
//! timed and counted (the paper's Table 1 as a live table).

use super::{PreprocessError, PreprocessOptions, Stage, StageRecord};
use crate::mesh::align::{self, AlignReport, EndAnchors, Similarity};
use crate::mesh::centerline::CenterlineError;
use crate::mesh::closest::{self, DistanceStats, MeshLocator};
use crate::mesh::decimate::{self, DecimateReport};
use crate::mesh::holes::{self, HoleReport};
use crate::mesh::repair::{self, RepairReport};
use crate::mesh::smooth::{self, SmoothReport};
use crate::mesh::trim::{self, Plane, TrimError, TrimReport};
use crate::mesh::{Mesh, Point3, Topology};
use crate::param::{self, BottomLoop, ParamReport, SeedRule};
use crate::spline::GridOrder;
use crate::spline::fit::{self, FitReport};
use crate::spline::project::{ProjectOptions, Projector};
use crate::spline::surface::BSplineSurface;
use rayon::prelude::*;
use std::time::Instant;

/// The reference a mesh is aligned to: a preprocessed (decimated, aligned) mesh, its end-loop
/// centroids and its generatrix seed point, transferred to the new mesh after alignment.
#[derive(Debug, Clone)]
pub struct Reference {
    pub mesh: Mesh,
    pub anchors: EndAnchors,
    pub seed_point: Point3,
}

/// [`Reference`] as stored between the jobs of a training fanned out over workers (JSON with
/// round-trip exact numbers, so every aligned mesh is the same as in one process).
#[derive(serde::Serialize, serde::Deserialize)]
struct ReferenceFile {
    vertices: Vec<Point3>,
    faces: Vec<crate::mesh::Face>,
    anchors: EndAnchors,
    seed_point: Point3,
}

impl Reference {
    /// What a preprocessed reference mesh gives the others: its aligned mesh, end anchors and
    /// seed point. `None` when the aligned mesh was not kept (`keep_meshes` off).
    pub fn of(pre: &Preprocessed) -> Option<Reference> {
        let mesh = pre
            .meshes
            .iter()
            .find(|(s, _)| *s == Stage::Aligned)
            .map(|(_, m)| m.clone())?;
        Some(Reference {
            mesh,
            anchors: pre.report.anchors,
            seed_point: pre.report.seed_point,
        })
    }

    pub fn to_json(&self) -> Vec<u8> {
        let file = ReferenceFile {
            vertices: self.mesh.vertices().to_vec(),
            faces: self.mesh.faces().to_vec(),
            anchors: self.anchors,
            seed_point: self.seed_point,
        };
        serde_json::to_vec(&file).expect("numbers and arrays always serialise")
    }

    /// Reads [`Reference::to_json`] back, bit for bit; a damaged file is an error.
    pub fn from_json(bytes: &[u8]) -> Result<Reference, String> {
        let file: ReferenceFile =
            serde_json::from_slice(bytes).map_err(|e| format!("reference file: {e}"))?;
        let mesh = Mesh::new(file.vertices, file.faces)
            .map_err(|e| format!("reference file's mesh: {e}"))?;
        Ok(Reference {
            mesh,
            anchors: file.anchors,
            seed_point: file.seed_point,
        })
    }
}

/// Everything the chain measured, stage by stage.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct PreprocessReport {
    pub repair: RepairReport,
    pub holes: HoleReport,
    pub trim: TrimReport,
    pub smooth: SmoothReport,
    pub decimate: DecimateReport,
    /// `None` when there was no reference (the canonical frame was used).
    pub align: Option<AlignReport>,
    /// What took the decimated mesh to the aligned one.
    pub transform: Similarity,
    pub param: ParamReport,
    pub fit: FitReport,
    /// Distances from a dense sample of the fitted surface to the aligned mesh (mm).
    pub surface_to_mesh: DistanceStats,
    /// Distances from the aligned mesh's vertices to the fitted surface (mm).
    pub mesh_to_surface: DistanceStats,
    /// End-loop centroids of the aligned mesh.
    pub anchors: EndAnchors,
    /// Where the generatrix starts its way through the tube (the seed vertex A), aligned frame.
    pub seed_point: Point3,
}

/// The result of preprocessing one mesh.
#[derive(Debug, Clone)]
pub struct Preprocessed {
    pub surface: BSplineSurface,
    /// The regular grid the surface was fitted to, u slowest (`i * nv + j`), mm.
    pub grid: Vec<Point3>,
    pub stages: Vec<StageRecord>,
    /// The intermediate meshes by stage, when `keep_meshes` is set.
    pub meshes: Vec<(Stage, Mesh)>,
    pub report: PreprocessReport,
}

/// Reports progress (stage, fraction 0..1) and returns `false` to cancel.
pub type ProgressFn<'a> = dyn FnMut(Stage, f64) -> bool + 'a;

struct Chain<'a, 'b> {
    stages: Vec<StageRecord>,
    meshes: Vec<(Stage, Mesh)>,
    keep: bool,
    progress: &'a mut ProgressFn<'b>,
    done: usize,
}

impl Chain<'_, '_> {
    /// Adds work done outside `run` to a recorded stage's time.
    fn add_seconds(&mut self, stage: Stage, seconds: f64) {
        if let Some(r) = self.stages.iter_mut().find(|r| r.name == stage.name()) {
            r.seconds += seconds;
        }
    }

    fn run<T>(
        &mut self,
        stage: Stage,
        f: impl FnOnce() -> Result<(Mesh, T), PreprocessError>,
    ) -> Result<(Mesh, T), PreprocessError> {
        self.starting(stage)?;
        let timed = Timed::of(f);
        self.record(stage, timed)
    }

    /// Reports the stage as starting; `Cancelled` when the callback says stop.
    fn starting(&mut self, stage: Stage) -> Result<(), PreprocessError> {
        if !(self.progress)(stage, self.done as f64 / Stage::ALL.len() as f64) {
            return Err(PreprocessError::Cancelled);
        }
        Ok(())
    }

    /// Records a stage that has run, with its seconds (and keeps its mesh when asked).
    fn record<T>(
        &mut self,
        stage: Stage,
        timed: Timed<(Mesh, T)>,
    ) -> Result<(Mesh, T), PreprocessError> {
        let (mesh, extra) = timed.result?;
        self.stages.push(StageRecord {
            name: stage.name().to_string(),
            vertices: mesh.n_vertices(),
            faces: mesh.n_faces(),
            seconds: timed.seconds,
        });
        self.done += 1;
        if self.keep {
            self.meshes.push((stage, mesh.clone()));
        }
        Ok((mesh, extra))
    }

    /// Records a stage run ahead (beside cap opening): reported as starting, then recorded.
    fn replay<T>(
        &mut self,
        stage: Stage,
        timed: Timed<(Mesh, T)>,
    ) -> Result<(Mesh, T), PreprocessError> {
        self.starting(stage)?;
        self.record(stage, timed)
    }
}

/// A stage's result and the seconds it took.
struct Timed<T> {
    result: Result<T, PreprocessError>,
    seconds: f64,
}

impl<T> Timed<T> {
    fn of(f: impl FnOnce() -> Result<T, PreprocessError>) -> Self {
        let t = Instant::now();
        let result = f();
        Timed {
            result,
            seconds: t.elapsed().as_secs_f64(),
        }
    }
}

/// Hole filling and trimming of a mesh whose caps are open, in the order its loops call for,
/// each timed; the second does not run (`None`) when the first failed.
struct FillAndTrim {
    /// Two open ends or more: filled first, then trimmed; else trimmed open, then filled.
    open_ends: bool,
    filled: Option<Timed<(Mesh, HoleReport)>>,
    trimmed: Option<Timed<(Mesh, TrimReport)>>,
}

fn fill_stage(
    m: &Mesh,
    options: &PreprocessOptions,
) -> Result<(Mesh, HoleReport), PreprocessError> {
    holes::fill_holes(m, &options.holes).map_err(PreprocessError::Holes)
}

fn trim_stage(
    m: &Mesh,
    options: &PreprocessOptions,
) -> Result<(Mesh, TrimReport), PreprocessError> {
    trim::trim(m, &options.trim)
        .map(|(t, r, _)| (t, r))
        .map_err(|e| match e {
            // Not a shape this pipeline is for: say so, not which stage noticed.
            TrimError::NotATube { .. } | TrimError::Centerline(CenterlineError::NoEnds) => {
                PreprocessError::NotATube(e.to_string())
            }
            other => PreprocessError::Trim(other),
        })
}

/// Runs `first` on `m`, then `second` on its mesh unless it failed, each timed.
#[allow(clippy::type_complexity)]
fn first_then<A, B>(
    m: &Mesh,
    first: impl FnOnce(&Mesh) -> Result<(Mesh, A), PreprocessError>,
    second: impl FnOnce(&Mesh) -> Result<(Mesh, B), PreprocessError>,
) -> (Timed<(Mesh, A)>, Option<Timed<(Mesh, B)>>) {
    let done = Timed::of(|| first(m));
    let next = done
        .result
        .as_ref()
        .ok()
        .map(|(out, _)| Timed::of(|| second(out)));
    (done, next)
}

/// Fills and trims `opened` (see [`FillAndTrim`]).
fn fill_and_trim(opened: &Mesh, options: &PreprocessOptions) -> FillAndTrim {
    // A tube open at both ends has its holes filled first, so the trimming planes never cross
    // a hole; a capped tube (fewer than two loops) is trimmed open first, then filled.
    let open_ends = opened.topology().boundary_loops().len() >= 2;
    let fill = |m: &Mesh| fill_stage(m, options);
    let trim = |m: &Mesh| trim_stage(m, options);
    let (filled, trimmed) = if open_ends {
        let (filled, trimmed) = first_then(opened, fill, trim);
        (Some(filled), trimmed)
    } else {
        let (trimmed, filled) = first_then(opened, trim, fill);
        (filled, Some(trimmed))
    };
    FillAndTrim {
        open_ends,
        filled,
        trimmed,
    }
}

/// Runs the whole chain on a raw mesh (mm). With a `reference`, the mesh is aligned to it and
/// the generatrix seed is transferred from it; without, the canonical frame is used.
pub fn preprocess(
    raw: &Mesh,
    reference: Option<&Reference>,
    options: &PreprocessOptions,
    progress: &mut ProgressFn<'_>,
) -> Result<Preprocessed, PreprocessError> {
    let decimated = preprocess_to_decimated(raw, options, progress)?;
    preprocess_from_decimated(decimated, reference, options, progress)
}

/// A mesh through the stages that do not depend on the reference (repair to decimation), with
/// their records and reports: what [`preprocess_from_decimated`] takes on from. Training runs
/// this half of every mesh side by side, the reference's among them, and only the rest waits
/// for the reference.
pub struct Decimated {
    mesh: Mesh,
    stages: Vec<StageRecord>,
    meshes: Vec<(Stage, Mesh)>,
    done: usize,
    repair: RepairReport,
    holes: HoleReport,
    trim: TrimReport,
    smooth: SmoothReport,
    decimate: DecimateReport,
}

/// The first half of [`preprocess`]: repair, caps and hole filling, trimming, smoothing and
/// decimation of a raw mesh (mm).
pub fn preprocess_to_decimated(
    raw: &Mesh,
    options: &PreprocessOptions,
    progress: &mut ProgressFn<'_>,
) -> Result<Decimated, PreprocessError> {
    let mut chain = Chain {
        stages: Vec::new(),
        meshes: Vec::new(),
        keep: options.keep_meshes,
        progress,
        done: 0,
    };
    // The raw mesh's topology, built afresh (not kept on the caller's mesh), serves the
    // component check and repair.
    let raw_topology = Topology::build(raw);
    refuse_ambiguous_components(raw, &raw_topology)?;
    let (repaired, repair_report) = chain.run(Stage::Repaired, || {
        repair::repair_given(raw, Some(raw_topology), &options.repair)
            .map_err(PreprocessError::Repair)
    })?;

    // Flat caps (of the tube's ends and of branches) are opened first, so they become loops
    // like any open end; the time counts towards hole filling. Filling and trimming run beside
    // the caps' second (stair-stepped) pass on the mesh as it is when no cap opens, which is
    // most meshes: the same work on the same mesh, so the same result, without the wait. When
    // a cap does open, they run again on the opened mesh.
    chain.starting(Stage::Filled)?;
    let (opened, cap_report, ahead, caps_seconds) =
        holes::open_caps_beside(&repaired, &options.holes, |m| fill_and_trim(m, options));
    // Meshes keep their topologies: each whole-mesh stage's input is dropped once the next
    // stage has it (beside the caps, the opened mesh and the filled and trimmed ones are held
    // at once).
    drop(repaired);
    let done = ahead.unwrap_or_else(|| fill_and_trim(&opened, options));
    drop(opened);
    let ran = "a stage is skipped only after a failed one, which returned above";
    // `Filled` was reported as starting before the caps; a mesh trimmed first reports its
    // stages in its own order.
    let (trimmed, mut hole_report, trim_report) = if done.open_ends {
        let (filled, h) = chain.record(Stage::Filled, done.filled.expect(ran))?;
        drop(filled);
        let (trimmed, t) = chain.replay(Stage::Trimmed, done.trimmed.expect(ran))?;
        (trimmed, h, t)
    } else {
        let (cut_open, t) = chain.replay(Stage::Trimmed, done.trimmed.expect(ran))?;
        drop(cut_open);
        let (filled, h) = chain.replay(Stage::Filled, done.filled.expect(ran))?;
        (filled, h, t)
    };
    chain.add_seconds(Stage::Filled, caps_seconds);
    hole_report.caps = cap_report;

    let (smoothed, smooth_report) = chain.run(Stage::Smoothed, || {
        smooth::smooth(&trimmed, &options.smooth).map_err(PreprocessError::Smooth)
    })?;
    drop(trimmed);
    let (decimated, decimate_report) = chain.run(Stage::Decimated, || {
        decimate::decimate(&smoothed, &options.decimate).map_err(PreprocessError::Decimate)
    })?;
    drop(smoothed);
    Ok(Decimated {
        mesh: decimated,
        stages: chain.stages,
        meshes: chain.meshes,
        done: chain.done,
        repair: repair_report,
        holes: hole_report,
        trim: trim_report,
        smooth: smooth_report,
        decimate: decimate_report,
    })
}

/// The second half of [`preprocess`], from [`preprocess_to_decimated`]'s result: alignment
/// (to `reference` if given), parametrization, sampling, the B-spline fit and its report.
/// `options` are the first half's (the trimming planes and kept meshes carry over from it).
pub fn preprocess_from_decimated(
    from: Decimated,
    reference: Option<&Reference>,
    options: &PreprocessOptions,
    progress: &mut ProgressFn<'_>,
) -> Result<Preprocessed, PreprocessError> {
    let Decimated {
        mesh: decimated,
        stages,
        meshes,
        done,
        repair: repair_report,
        holes: hole_report,
        trim: trim_report,
        smooth: smooth_report,
        decimate: decimate_report,
    } = from;
    let mut chain = Chain {
        stages,
        meshes,
        keep: options.keep_meshes,
        progress,
        done,
    };
    let [bottom_plane, top_plane] = trim_report.planes;
    let (bottom_loop, top_loop) = end_loops(&decimated, &bottom_plane, &top_plane)?;
    // With the roll fixed by the shape (`align.roll_weight` > 0), the loops' centroids as curves
    // and the canonical frame on the bend, whatever the meshing.
    let by_shape = options.align.roll_weight > 0.0;
    let own_anchors = if by_shape {
        EndAnchors::from_loops_as_curves(&decimated, &bottom_loop, &top_loop)
    } else {
        EndAnchors::from_loops(&decimated, &bottom_loop, &top_loop)
    };
    let (aligned, (transform, align_report)) = chain.run(Stage::Aligned, || {
        let (t, report) = match reference {
            Some(r) => {
                let (t, rep) = align::align(
                    &decimated,
                    &r.mesh,
                    Some((own_anchors, r.anchors)),
                    &options.align,
                )
                .map_err(PreprocessError::Align)?;
                (t, Some(rep))
            }
            None if by_shape => (
                align::canonical_frame_by_bend(&decimated, Some(own_anchors)),
                None,
            ),
            None => (align::canonical_frame(&decimated, Some(own_anchors)), None),
        };
        Ok((t.apply_mesh(&decimated), (t, report)))
    })?;
    let anchors = EndAnchors {
        bottom: transform.apply(own_anchors.bottom),
        top: transform.apply(own_anchors.top),
    };

    let mut param_options = options.param.clone();
    param_options.bottom = BottomLoop::Nearest {
        point: anchors.bottom,
    };
    if let Some(r) = reference {
        if matches!(options.param.seed, SeedRule::MidSide { .. }) {
            param_options.seed = SeedRule::Point {
                point: r.seed_point,
            };
        }
    }
    // The aligned mesh's locator: the exact cut's, kept for the fit report's distances.
    let mut kept_locator: Option<MeshLocator> = None;
    let (_, (parametrization, param_report)) = chain.run(Stage::Parametrization, || {
        let locator = kept_locator.insert(MeshLocator::new(&aligned));
        let (p, rep) = param::parametrize_located(&aligned, &param_options, Some(locator))
            .map_err(PreprocessError::Param)?;
        Ok((p.mesh.clone(), (p, rep)))
    })?;
    // The seed as a point of the surface (`exact_cut`) or its vertex: what the next shape's
    // seed is transferred from.
    let seed_point = parametrization.seed_point();

    let [nu, nv] = options.grid;
    let (_, grid) = chain.run(Stage::Sampled, || {
        // `param` samples with v slowest; the spline floor and everything above it number grids
        // with u slowest (`i * nv + j`), so the landmark numbering is one convention.
        let v_slowest =
            param::sample_grid(&parametrization, nu, nv).map_err(PreprocessError::Sample)?;
        let grid: Vec<Point3> = (0..nu * nv)
            .map(|k| v_slowest[GridOrder::VSlowest.index(k / nv, k % nv, nu, nv)])
            .collect();
        let mesh = crate::spline::surface::grid_mesh_from_points(grid.clone(), nu, nv)
            .map_err(|e| PreprocessError::Internal(e.to_string()))?;
        Ok((mesh, grid))
    })?;
    let (_, (surface, fit_report)) = chain.run(Stage::Fitted, || {
        let (surface, rep) =
            fit::fit_uniform_grid(&grid, [nu, nv], GridOrder::USlowest, &options.fit)
                .map_err(PreprocessError::Fit)?;
        let mesh = surface
            .grid_mesh(nu, nv)
            .map_err(|e| PreprocessError::Internal(e.to_string()))?;
        Ok((mesh, (surface, rep)))
    })?;

    let locator = kept_locator.unwrap_or_else(|| MeshLocator::new(&aligned));
    let dense = surface.sample_grid(4 * nu, 4 * nv);
    let surface_to_mesh = closest::distance_stats(&dense, &locator);
    let projector =
        Projector::new(&surface, ProjectOptions::default()).map_err(PreprocessError::Fit)?;
    // The patches' projection: the same distances within 1e-13 mm, in about half the time.
    let mesh_to_surface = closest::stats_of(
        aligned
            .vertices()
            .par_iter()
            .map(|&p| projector.project_quick(p).distance)
            .collect(),
    );

    (chain.progress)(Stage::Fitted, 1.0);
    Ok(Preprocessed {
        surface,
        grid,
        stages: chain.stages,
        meshes: chain.meshes,
        report: PreprocessReport {
            repair: repair_report,
            holes: hole_report,
            trim: trim_report,
            smooth: smooth_report,
            decimate: decimate_report,
            align: align_report,
            transform,
            param: param_report,
            fit: fit_report,
            surface_to_mesh,
            mesh_to_surface,
            anchors,
            seed_point,
        },
    })
}

/// The boundary loops lying on the two trimming planes (decimation keeps boundary vertices).
fn end_loops(
    mesh: &Mesh,
    bottom: &Plane,
    top: &Plane,
) -> Result<(Vec<usize>, Vec<usize>), PreprocessError> {
    let loops = mesh.topology().boundary_loops();
    if loops.len() != 2 {
        return Err(PreprocessError::NotATube(format!(
            "{} boundary loops after decimation, not two",
            loops.len()
        )));
    }
    let off = |l: &[usize], p: &Plane| -> f64 {
        l.iter()
            .map(|&v| {
                crate::mesh::vec3::dot(
                    crate::mesh::vec3::sub(mesh.vertices()[v], p.point),
                    p.normal,
                )
                .abs()
            })
            .fold(0.0, f64::max)
    };
    let (a, b) = (&loops[0], &loops[1]);
    if off(a, bottom) + off(b, top) <= off(b, bottom) + off(a, top) {
        Ok((a.clone(), b.clone()))
    } else {
        Ok((b.clone(), a.clone()))
    }
}

/// Repair keeps the largest component; when the two largest are of about equal area (within
/// 20 %) there is no telling which one is the aorta, so the choice is left to the caller rather
/// than made silently.
fn refuse_ambiguous_components(raw: &Mesh, topology: &Topology) -> Result<(), PreprocessError> {
    let (label, count) = topology.face_components();
    if count < 2 {
        return Ok(());
    }
    let mut area = vec![0.0; count];
    for (f, &l) in raw.faces().iter().zip(&label) {
        let [a, b, c] = f.map(|v| raw.vertices()[v]);
        area[l] += crate::mesh::vec3::triangle_area(a, b, c);
    }
    area.sort_by(|a, b| b.total_cmp(a));
    if area[1] >= 0.8 * area[0] {
        return Err(PreprocessError::NotATube(format!(
            "{count} components, the two largest of about equal area ({:.0} and {:.0} mm^2); \
             upload one aorta per mesh",
            area[0], area[1]
        )));
    }
    Ok(())
}
