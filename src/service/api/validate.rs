//! The one place request options are checked, whichever route carries them: preprocessing (on
//! `POST /v1/meshes/{id}/preprocess` and inside `POST /v1/models`), correspondence, fit,
//! sample coefficients, mode `sd`, names. Every bound keeps one job's time and memory sane;
//! the same numbers are declared in the OpenAPI document through the `*Doc` schemas below
//! and the `minimum`/`maximum` attributes of the DTOs, so the document says what is enforced.
//!
//! Out-of-range preprocessing and correspondence options answer 400 `bad_options` (as they
//! always have); out-of-range fit options, coefficients and sample counts 422.

use serde::Serialize;
use utoipa::ToSchema;

use super::error::ApiError;
use crate::preprocess::PreprocessOptions;
use crate::ssm::fit::FitOptions;
use crate::ssm::train::CorrespondenceOptions;

/// Coefficients and `sd` are standard deviations; beyond 10 a shape is no longer one the model
/// describes (and 1e308 overflows the arithmetic).
pub const MAX_SD: f64 = 10.0;
/// Sampling grid and surface download resolution per direction.
pub const MIN_GRID: usize = 3;
pub const MAX_GRID: usize = 401;
/// Iteration caps of the iterative stages and of the fit.
pub const MAX_STAGE_ITERATIONS: usize = 1_000;
pub const MAX_FIT_ITERATIONS: usize = 1_000;
/// Points sampled per iteration (alignment, fit).
pub const MAX_POINT_SAMPLES: usize = 200_000;
pub const MAX_REFINE_ROUNDS: usize = 20;
/// Loop length for the O(n^3) hole triangulation, and vertices refinement may add per patch.
pub const MAX_DP_VERTICES: usize = 1_000;
pub const MAX_PATCH_VERTICES: usize = 1_000_000;
pub const MAX_SECTIONS: usize = 10_000;
/// B-spline degree and control points per direction (the fit is at most the grid).
pub const MAX_DEGREE: usize = 5;
/// Correspondence caps (the domain's own, `ssm::train::validate`).
pub const MAX_CORRESPONDENCE_ITERATIONS: usize = 100_000;
/// Names of models and meshes, in characters.
pub const MAX_NAME_CHARS: usize = 200;

fn bad(detail: String) -> ApiError {
    ApiError::bad_request("bad_options", detail)
}

fn finite_at_least(what: &str, x: f64, min: f64) -> Result<(), String> {
    if x.is_finite() && x >= min {
        Ok(())
    } else {
        Err(format!("{what} must be finite and at least {min}, not {x}"))
    }
}

fn finite_in(what: &str, x: f64, lo: f64, hi: f64) -> Result<(), String> {
    if x.is_finite() && (lo..=hi).contains(&x) {
        Ok(())
    } else {
        Err(format!("{what} must be within {lo}..={hi}, not {x}"))
    }
}

fn count_in(what: &str, n: usize, lo: usize, hi: usize) -> Result<(), String> {
    if (lo..=hi).contains(&n) {
        Ok(())
    } else {
        Err(format!("{what} must be {lo}..={hi}, not {n}"))
    }
}

fn finite_point(what: &str, p: &[f64; 3]) -> Result<(), String> {
    if p.iter().all(|c| c.is_finite()) {
        Ok(())
    } else {
        Err(format!("{what} must have finite coordinates"))
    }
}

/// Preprocessing options (SPEC 1.2), on every route that carries them. `max_faces` is the
/// server's mesh limit, which also caps the decimation target.
pub fn preprocess(o: &PreprocessOptions, max_faces: usize) -> Result<(), ApiError> {
    preprocess_rules(o, max_faces).map_err(bad)
}

fn preprocess_rules(o: &PreprocessOptions, max_faces: usize) -> Result<(), String> {
    let [nu, nv] = o.grid;
    if !(MIN_GRID..=MAX_GRID).contains(&nu) || !(MIN_GRID..=MAX_GRID).contains(&nv) {
        return Err(format!(
            "grid must be {MIN_GRID}..={MAX_GRID} per direction, not {nu} x {nv}"
        ));
    }
    let f = &o.fit;
    for (d, c) in f.degree.iter().zip(&f.control) {
        count_in("fit.degree", *d, 1, MAX_DEGREE)?;
        if *c <= *d {
            return Err(format!(
                "fit.control must exceed fit.degree per direction, not {:?} for degree {:?}",
                f.control, f.degree
            ));
        }
    }
    let [cu, cv] = f.control;
    if cu > nu || cv > nv {
        return Err(format!(
            "fit.control {cu} x {cv} exceeds the sampling grid {nu} x {nv}: a least-squares fit needs more samples than control points"
        ));
    }
    finite_at_least("fit.smoothing", f.smoothing, 0.0)?;
    finite_at_least("repair.merge_tolerance", o.repair.merge_tolerance, 0.0)?;
    let h = &o.holes;
    count_in(
        "holes.max_dp_vertices",
        h.max_dp_vertices,
        3,
        MAX_DP_VERTICES,
    )?;
    count_in(
        "holes.max_patch_vertices",
        h.max_patch_vertices,
        0,
        MAX_PATCH_VERTICES,
    )?;
    count_in("holes.fair_rings", h.fair_rings, 1, 3)?;
    count_in("holes.caps.step_rings", h.caps.step_rings, 0, 8)?;
    for (what, x) in [
        ("holes.rule.beta", h.rule.beta),
        ("holes.rule.tau", h.rule.tau),
        ("holes.rule.cut_beta", h.rule.cut_beta),
        ("holes.rule.max_radii", h.rule.max_radii),
        ("holes.caps.plane_tol", h.caps.plane_tol),
        ("holes.caps.min_roundness", h.caps.min_roundness),
        ("holes.caps.step_tol", h.caps.step_tol),
    ] {
        finite_at_least(what, x, 0.0)?;
    }
    finite_in("holes.caps.normal_deg", h.caps.normal_deg, 0.0, 180.0)?;
    finite_in("holes.caps.crease_deg", h.caps.crease_deg, 0.0, 180.0)?;
    if let crate::mesh::holes::EndLoops::NearPoints { points } = &h.ends {
        for p in points {
            finite_point("holes.ends.points", p)?;
        }
    }
    let t = &o.trim;
    for x in t.fractions {
        finite_in("trim.fractions", x, 0.0, 1.0)?;
    }
    finite_at_least("trim.margin_mm", t.margin_mm, 0.0)?;
    finite_at_least("trim.min_aspect", t.min_aspect, 0.0)?;
    count_in("trim.sections", t.sections, 2, MAX_SECTIONS)?;
    if let Some(planes) = &t.planes {
        for p in planes {
            finite_point("trim.planes.point", &p.point)?;
            finite_point("trim.planes.normal", &p.normal)?;
        }
    }
    if let Some(ends) = &t.ends {
        for p in ends {
            finite_point("trim.ends", p)?;
        }
    }
    let s = &o.smooth;
    finite_in("smooth.lambda", s.lambda, 0.0, 1.0)?;
    finite_in("smooth.mu", s.mu, -10.0, 0.0)?;
    count_in("smooth.iterations", s.iterations, 0, MAX_STAGE_ITERATIONS)?;
    let d = &o.decimate;
    count_in("decimate.target_faces", d.target_faces, 4, max_faces.max(4))?;
    finite_in(
        "decimate.max_normal_change_deg",
        d.max_normal_change_deg,
        0.0,
        180.0,
    )?;
    finite_in("decimate.min_quality", d.min_quality, 0.0, 1.0)?;
    let a = &o.align;
    count_in(
        "align.max_iterations",
        a.max_iterations,
        1,
        MAX_STAGE_ITERATIONS,
    )?;
    count_in("align.samples", a.samples, 3, MAX_POINT_SAMPLES)?;
    finite_at_least("align.tolerance", a.tolerance, 0.0)?;
    finite_at_least("align.outlier_factor", a.outlier_factor, 0.0)?;
    finite_in("align.anchor_weight", a.anchor_weight, 0.0, 1.0)?;
    finite_in("align.roll_weight", a.roll_weight, 0.0, 1.0)?;
    if a.anchor_weight + a.roll_weight >= 1.0 {
        return Err(format!(
            "align.anchor_weight + align.roll_weight must be under 1 (the surface keeps the rest), not {}",
            a.anchor_weight + a.roll_weight
        ));
    }
    let p = &o.param;
    count_in(
        "param.stretch.max_iterations",
        p.stretch.max_iterations,
        0,
        MAX_STAGE_ITERATIONS,
    )?;
    finite_at_least("param.stretch.tolerance", p.stretch.tolerance, 0.0)?;
    match &p.bottom {
        crate::param::BottomLoop::Lowest { axis } => finite_point("param.bottom.axis", axis)?,
        crate::param::BottomLoop::Nearest { point } => finite_point("param.bottom.point", point)?,
        crate::param::BottomLoop::Containing { .. } => {}
    }
    Ok(())
}

/// Correspondence options: the domain's rules (`ssm::train::validate`), as 400 `bad_options`.
pub fn correspondence(o: &CorrespondenceOptions) -> Result<(), ApiError> {
    crate::ssm::train::validate(o).map_err(|e| bad(e.to_string()))
}

/// Fit options: the domain's rules (`ssm::fit::validate`) and the caps on work, as 422.
pub fn fit(o: &FitOptions) -> Result<(), ApiError> {
    let refuse = |d: String| ApiError::unprocessable("bad_options", d);
    crate::ssm::fit::validate(o).map_err(|e| refuse(e.to_string()))?;
    count_in("max_iterations", o.max_iterations, 1, MAX_FIT_ITERATIONS).map_err(refuse)?;
    count_in("samples", o.samples, 1, MAX_POINT_SAMPLES).map_err(refuse)?;
    if let Some(r) = &o.refine {
        count_in("refine.rounds", r.rounds, 0, MAX_REFINE_ROUNDS).map_err(refuse)?;
    }
    Ok(())
}

/// Coefficients of a sample, in standard deviations: finite and within +-`MAX_SD` (422).
pub fn coefficients(c: &[f64]) -> Result<(), ApiError> {
    match c.iter().position(|b| !(b.is_finite() && b.abs() <= MAX_SD)) {
        None => Ok(()),
        Some(k) => Err(ApiError::unprocessable(
            "bad_coefficients",
            format!(
                "coefficient {k} is {}; coefficients are standard deviations within -{MAX_SD}..={MAX_SD}",
                c[k]
            ),
        )),
    }
}

/// The `sd` of a mode download: finite and within +-`MAX_SD` (400 `bad_sd`).
pub fn sd(sd: f64) -> Result<(), ApiError> {
    if sd.is_finite() && sd.abs() <= MAX_SD {
        Ok(())
    } else {
        Err(ApiError::bad_request(
            "bad_sd",
            format!("sd must be within -{MAX_SD}..={MAX_SD}, not {sd}"),
        ))
    }
}

/// A model name: 1 to 200 characters, not only whitespace (400 `bad_name`).
pub fn name(name: &str) -> Result<(), ApiError> {
    let n = name.chars().count();
    if name.trim().is_empty() || n > MAX_NAME_CHARS {
        return Err(ApiError::bad_request(
            "bad_name",
            format!("name must be 1 to {MAX_NAME_CHARS} characters"),
        ));
    }
    Ok(())
}

/// The bounded fields of the preprocessing options as the OpenAPI document shows them (the
/// other fields of SPEC 1.2 are accepted too, all defaulted).
#[derive(Serialize, ToSchema)]
pub struct PreprocessOptionsDoc {
    /// Regular sampling grid [nu, nv], each 3..=401 (default 51 x 51).
    #[schema(schema_with = grid_schema)]
    pub grid: Option<[usize; 2]>,
    pub smooth: Option<SmoothDoc>,
    pub align: Option<AlignDoc>,
    pub holes: Option<HolesDoc>,
}

/// Taubin smoothing: how many lambda/mu pairs.
#[derive(Serialize, ToSchema)]
pub struct SmoothDoc {
    #[schema(minimum = 0, maximum = 1000)]
    pub iterations: Option<u32>,
}

/// Alignment: iterations and points per iteration.
#[derive(Serialize, ToSchema)]
pub struct AlignDoc {
    #[schema(minimum = 1, maximum = 1000)]
    pub max_iterations: Option<u32>,
    #[schema(minimum = 3, maximum = 200000)]
    pub samples: Option<u32>,
}

/// Hole filling: work per hole.
#[derive(Serialize, ToSchema)]
pub struct HolesDoc {
    #[schema(minimum = 3, maximum = 1000)]
    pub max_dp_vertices: Option<u32>,
    #[schema(minimum = 0, maximum = 1000000)]
    pub max_patch_vertices: Option<u32>,
}

/// Correspondence options (SPEC 1.3), all defaulted.
#[derive(Serialize, ToSchema)]
pub struct CorrespondenceDoc {
    /// `mdl` (default) or `none`.
    #[schema(value_type = Option<String>, pattern = "^(mdl|none)$")]
    pub method: Option<String>,
    #[schema(minimum = 2, maximum = 64)]
    pub reparam_control: Option<u32>,
    #[schema(minimum = 1, maximum = 5)]
    pub reparam_degree: Option<u32>,
    /// Landmarks per direction.
    #[schema(minimum = 3, maximum = 401)]
    pub landmarks: Option<u32>,
    #[schema(exclusive_minimum = 0.0)]
    pub tolerance: Option<f64>,
    #[schema(minimum = 0, maximum = 100000)]
    pub max_iterations: Option<u32>,
    /// Wall-clock budget of the optimization, seconds (`convergence: time_budget` when it ends it).
    #[schema(exclusive_minimum = 0.0)]
    pub time_budget_seconds: Option<f64>,
}

/// Fit options (SPEC 1.4), all defaulted; lengths in mm.
#[derive(Serialize, ToSchema)]
pub struct FitOptionsDoc {
    #[schema(minimum = 0.0)]
    pub regularization: Option<f64>,
    #[schema(exclusive_minimum = 0.0)]
    pub noise_mm: Option<f64>,
    #[schema(minimum = 1, maximum = 1000)]
    pub max_iterations: Option<u32>,
    #[schema(minimum = 0.0)]
    pub tolerance_mm: Option<f64>,
    #[schema(exclusive_minimum = 0.0)]
    pub outlier_factor: Option<f64>,
    #[schema(minimum = 0.0)]
    pub min_outlier_mm: Option<f64>,
    #[schema(exclusive_minimum = 0.0, maximum = 180.0)]
    pub max_normal_angle_deg: Option<f64>,
    #[schema(minimum = 1, maximum = 200000)]
    pub samples: Option<u32>,
    pub allow_scale: Option<bool>,
    #[schema(minimum = 0.0)]
    pub scale_sd: Option<f64>,
    /// The non-rigid refinement after the model fit (default on, with these defaults);
    /// `null` returns the pure model fit.
    pub refine: Option<RefineDoc>,
    /// Pull the fitted end rings onto the scan's ends, where `end_trim` cuts the scan (the
    /// model's ends): `auto` (default) when the scan holds both (two end loops once its flat
    /// caps are opened), `on` or `off`; `true` / `false` mean on / off.
    pub end_to_end: Option<EndToEndDoc>,
    /// The model's training trim (default: the preprocessing's); `null` for a model of
    /// untrimmed shapes, whose ends are the scan's own end loops.
    pub end_trim: Option<EndTrimDoc>,
}

/// `end_to_end`: a mode name, or a boolean (on / off, the form before `auto`).
#[derive(Serialize, ToSchema)]
#[serde(untagged)]
pub enum EndToEndDoc {
    Mode(EndToEndMode),
    Switch(bool),
}

/// When the end-to-end term is on.
#[derive(Serialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum EndToEndMode {
    Auto,
    On,
    Off,
}

/// The smooth non-rigid refinement after the model fit, all defaulted.
#[derive(Serialize, ToSchema)]
pub struct RefineDoc {
    /// Weight of the membrane term over grid edges, relative to a data pair (default 1).
    #[schema(minimum = 0.0)]
    pub smoothness: Option<f64>,
    /// Weight pulling the displacement back to the model where the scan has no data
    /// (default 0.02).
    #[schema(exclusive_minimum = 0.0)]
    pub stay: Option<f64>,
    /// Pair-and-solve rounds (default 3).
    #[schema(minimum = 0, maximum = 20)]
    pub rounds: Option<u32>,
}

/// The trimming that made the model's ends (SPEC 1.2 stage 3); the preprocessing default
/// (fractions 0.05 / 0.95, margin 1 mm) unless given; [0, 1] and margin 0 for a whole-length
/// model.
#[derive(Serialize, ToSchema)]
pub struct EndTrimDoc {
    /// Plane positions as fractions of the scan's centerline length, 0 <= bottom < top <= 1.
    #[schema(min_items = 2, max_items = 2)]
    pub fractions: Option<Vec<f64>>,
    #[schema(minimum = 0.0)]
    pub margin_mm: Option<f64>,
    #[schema(minimum = 3, maximum = 1024)]
    pub sections: Option<u32>,
}

/// A mesh format by its exact lower-case name, as the OpenAPI enums list them (`OBJ` is not
/// one: what the document does not allow, the server refuses).
pub fn mesh_format(name: &str) -> Option<crate::mesh::io::Format> {
    crate::mesh::io::Format::ALL
        .into_iter()
        .find(|f| f.name() == name)
}

/// `?format=` of a mesh download.
#[derive(ToSchema)]
#[schema(rename_all = "lowercase")]
pub enum MeshOutFormat {
    Obj,
    Stl,
    Ply,
    Vtk,
    Json,
}

/// `?format=` of an upload.
#[derive(ToSchema)]
#[schema(rename_all = "lowercase")]
pub enum MeshInFormat {
    Obj,
    Stl,
    Ply,
    Vtk,
    Nifti,
    Nrrd,
}

/// `?format=` of a fit download: a triangle mesh, or the FE shell (`inp`, `vtk-shell`).
#[derive(ToSchema)]
pub enum FitOutFormat {
    #[schema(rename = "obj")]
    Obj,
    #[schema(rename = "stl")]
    Stl,
    #[schema(rename = "ply")]
    Ply,
    #[schema(rename = "vtk")]
    Vtk,
    #[schema(rename = "json")]
    Json,
    #[schema(rename = "inp")]
    Inp,
    #[schema(rename = "vtk-shell")]
    VtkShell,
}

/// `?format=` of a picture or chart.
#[derive(ToSchema)]
#[schema(rename_all = "lowercase")]
pub enum PictureFormatParam {
    Png,
    Svg,
}

/// `{chart}` of `/v1/models/{id}/charts/{chart}`.
#[derive(ToSchema)]
#[schema(rename_all = "lowercase")]
pub enum ChartParam {
    Variance,
    Dl,
    Generalization,
    Specificity,
    Compactness,
}

/// `?encoding=` for STL and PLY.
#[derive(ToSchema)]
#[schema(rename_all = "lowercase")]
pub enum EncodingParam {
    Binary,
    Ascii,
}

/// `?units=` of an upload.
#[derive(ToSchema)]
#[schema(rename_all = "lowercase")]
pub enum UnitsParam {
    Mm,
    Cm,
    M,
}

/// `?format=` of the scores.
#[derive(ToSchema)]
#[schema(rename_all = "lowercase")]
pub enum ScoresFormat {
    Json,
    Csv,
}

/// `?format=` of a model export.
#[derive(ToSchema)]
#[schema(rename_all = "lowercase")]
pub enum ExportFormat {
    Native,
    Statismo,
    #[schema(rename = "statismo-json")]
    StatismoJson,
}

/// `?state=` of the job list.
#[derive(ToSchema)]
#[schema(rename_all = "lowercase")]
pub enum JobStateParam {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

/// `?stage=` of a surface download.
#[derive(ToSchema)]
#[schema(rename_all = "lowercase")]
pub enum StageParam {
    Repaired,
    Filled,
    Trimmed,
    Smoothed,
    Decimated,
    Aligned,
    Parametrization,
    Sampled,
    Fitted,
}

/// Two integers within `lo..=hi`.
fn pair_schema(lo: usize, hi: usize) -> utoipa::openapi::schema::Array {
    use utoipa::openapi::schema::{ArrayBuilder, ObjectBuilder, SchemaType, Type};
    ArrayBuilder::new()
        .items(
            ObjectBuilder::new()
                .schema_type(SchemaType::new(Type::Integer))
                .minimum(Some(lo as f64))
                .maximum(Some(hi as f64))
                .build(),
        )
        .min_items(Some(2))
        .max_items(Some(2))
        .build()
}

/// The sampling grid: two integers within 3..=401.
pub fn grid_schema() -> utoipa::openapi::schema::Array {
    pair_schema(MIN_GRID, MAX_GRID)
}

/// Sample coefficients as the document shows them: standard deviations within +-10.
pub fn coefficients_schema() -> utoipa::openapi::schema::Array {
    use utoipa::openapi::schema::{ArrayBuilder, ObjectBuilder, SchemaType, Type};
    ArrayBuilder::new()
        .items(
            ObjectBuilder::new()
                .schema_type(SchemaType::new(Type::Number))
                .format(Some(utoipa::openapi::SchemaFormat::KnownFormat(
                    utoipa::openapi::KnownFormat::Double,
                )))
                .minimum(Some(-MAX_SD))
                .maximum(Some(MAX_SD))
                .build(),
        )
        .build()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_pass_and_each_cap_is_enforced() {
        let max_faces = 5_000_000;
        assert!(preprocess(&PreprocessOptions::default(), max_faces).is_ok());
        let mut o = PreprocessOptions::default();
        o.grid = [100_000, 100_000];
        assert!(preprocess(&o, max_faces).is_err());
        let mut o = PreprocessOptions::default();
        o.smooth.iterations = 1_000_000;
        assert!(preprocess(&o, max_faces).is_err());
        let mut o = PreprocessOptions::default();
        o.align.samples = usize::MAX;
        assert!(preprocess(&o, max_faces).is_err());
        let mut o = PreprocessOptions::default();
        o.decimate.target_faces = max_faces + 1;
        assert!(preprocess(&o, max_faces).is_err());
        assert!(fit(&FitOptions::default()).is_ok());
        let o = FitOptions {
            max_iterations: 1_000_000,
            ..FitOptions::default()
        };
        assert!(fit(&o).is_err());
        let o = FitOptions {
            samples: usize::MAX,
            ..FitOptions::default()
        };
        assert!(fit(&o).is_err());
        assert!(coefficients(&[0.0, -10.0, 10.0]).is_ok());
        assert!(coefficients(&[1e308]).is_err());
        assert!(coefficients(&[f64::NAN]).is_err());
        assert!(sd(-10.0).is_ok() && sd(10.5).is_err() && sd(f64::INFINITY).is_err());
        assert!(name("a").is_ok() && name(" ").is_err());
        assert!(name(&"é".repeat(200)).is_ok() && name(&"é".repeat(201)).is_err());
    }

    #[test]
    fn the_documented_fields_exist_in_the_options() {
        // The doc schemas name fields of the real options; a rename there must show here.
        let p = serde_json::to_value(PreprocessOptions::default()).unwrap();
        for path in [
            "/grid",
            "/smooth/iterations",
            "/align/max_iterations",
            "/align/samples",
            "/holes/max_dp_vertices",
            "/holes/max_patch_vertices",
        ] {
            assert!(p.pointer(path).is_some(), "{path}");
        }
        let c = serde_json::to_value(CorrespondenceOptions::default()).unwrap();
        for f in [
            "method",
            "reparam_control",
            "reparam_degree",
            "landmarks",
            "tolerance",
            "max_iterations",
        ] {
            assert!(c.get(f).is_some(), "{f}");
        }
        let f = serde_json::to_value(FitOptions::default()).unwrap();
        for k in [
            "regularization",
            "noise_mm",
            "max_iterations",
            "tolerance_mm",
            "outlier_factor",
            "min_outlier_mm",
            "max_normal_angle_deg",
            "samples",
            "allow_scale",
            "scale_sd",
            "refine",
            "end_to_end",
            "end_trim",
        ] {
            assert!(f.get(k).is_some(), "{k}");
        }
        for k in ["smoothness", "stay", "rounds"] {
            assert!(f["refine"].get(k).is_some(), "refine.{k}");
        }
    }

    #[test]
    fn end_to_end_takes_the_boolean_and_the_mode_names() {
        use crate::ssm::fit::EndToEnd;
        let read = |v: serde_json::Value| {
            serde_json::from_value::<FitOptions>(serde_json::json!({ "end_to_end": v }))
                .map(|o| o.end_to_end)
        };
        assert_eq!(read(serde_json::json!(true)).unwrap(), EndToEnd::On);
        assert_eq!(read(serde_json::json!(false)).unwrap(), EndToEnd::Off);
        assert_eq!(read(serde_json::json!("auto")).unwrap(), EndToEnd::Auto);
        assert_eq!(read(serde_json::json!("on")).unwrap(), EndToEnd::On);
        assert_eq!(read(serde_json::json!("off")).unwrap(), EndToEnd::Off);
        assert_eq!(read(serde_json::Value::Null).unwrap(), EndToEnd::Auto);
        assert!(read(serde_json::json!("sometimes")).is_err());
        assert!(read(serde_json::json!(1)).is_err());
        // Absent: auto. Written back as a stored fit's options are: on / off as booleans, as
        // clients of the boolean form read them.
        let o: FitOptions = serde_json::from_value(serde_json::json!({})).unwrap();
        assert_eq!(o.end_to_end, EndToEnd::Auto);
        assert_eq!(serde_json::to_value(&o).unwrap()["end_to_end"], "auto");
        for (mode, json) in [(EndToEnd::On, true), (EndToEnd::Off, false)] {
            let o = FitOptions {
                end_to_end: mode,
                ..FitOptions::default()
            };
            assert_eq!(serde_json::to_value(&o).unwrap()["end_to_end"], json);
        }
    }
}
