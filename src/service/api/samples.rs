//! `POST /v1/models/{id}/samples`: shapes of a ready model, mean + sum_m beta_m sqrt(lambda_m)
//! phi_m, for given coefficients or drawn from a seeded standard normal. The model comes from
//! the in-memory cache (no blob read once loaded); sampling and rendering run off the runtime.

use axum::body::Bytes;
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::{ApiError, Problem, blocking};
use super::meshes::{file_response, out_format, parse_id};
use super::models::load_model;
use super::tenant::Tenant;
use crate::mesh::io::Format;
use crate::service::app::AppState;
use crate::service::mesh_files::{self, OutFormat};
use crate::ssm::model::{ModelError, ShapeModel, weld_seam, welded_grid_faces};

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(sample_model))
}

/// Body of `POST /v1/models/{id}/samples`: either `coefficients` (one sample) or `count`
/// (random samples, with `seed`). A field given as `null` is refused like a wrong type: the
/// document's two shapes have no nullable `coefficients` or `count`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampleRequest {
    #[serde(default, deserialize_with = "present")]
    pub coefficients: Option<Vec<f64>>,
    #[serde(default, deserialize_with = "present")]
    pub count: Option<usize>,
    pub seed: Option<u64>,
}

/// A field that, when present, holds a value (`null` is an error, absence is `None`).
fn present<'de, D, T>(d: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Deserialize<'de>,
{
    T::deserialize(d).map(Some)
}

/// `{coefficients}`: one sample at the given coefficients.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)] // the document's shape of `SampleRequest`, never built
struct SampleGiven {
    /// beta in standard deviations, one per mode from the first; missing ones are 0, more
    /// than the model's modes is a 422.
    #[schema(schema_with = super::validate::coefficients_schema)]
    coefficients: Vec<f64>,
}

/// `{count, seed}`: random samples.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)] // the document's shape of `SampleRequest`, never built
struct SampleRandom {
    /// How many samples with beta drawn from a standard normal (1 to the configured maximum,
    /// default 100; more is a 422).
    #[schema(minimum = 1, maximum = 100)]
    count: u32,
    /// Seed of the draws (ChaCha8), 0 to 2^63 - 1; the same seed and count give the same
    /// samples. Default: a fresh seed, reported in the answer.
    seed: Option<u64>,
}

impl utoipa::PartialSchema for SampleRequest {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        utoipa::openapi::schema::OneOfBuilder::new()
            .item(<SampleGiven as utoipa::PartialSchema>::schema())
            .item(<SampleRandom as utoipa::PartialSchema>::schema())
            .description(Some(
                "Either `{coefficients}` (one sample) or `{count, seed}` (random samples); \
                 not both, not neither.",
            ))
            .into()
    }
}

impl ToSchema for SampleRequest {}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct SampleParams {
    /// `json` (default: `{samples: [{coefficients, vertices}], faces}`), or a mesh format
    /// `obj`, `stl`, `ply`, `vtk` for one sample.
    #[param(value_type = Option<crate::service::api::validate::MeshOutFormat>)]
    pub format: Option<String>,
    /// `binary` (default) or `ascii`, for STL and PLY.
    #[param(value_type = Option<crate::service::api::validate::EncodingParam>)]
    pub encoding: Option<String>,
}

/// One sample: its coefficients (standard deviations, one per mode) and landmark positions (mm).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct SampleDto {
    pub coefficients: Vec<f64>,
    /// n_P points [x, y, z] on the model's grid, u slowest.
    pub vertices: Vec<[f64; 3]>,
}

/// The `format=json` answer.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct SamplesDto {
    pub model_id: String,
    /// The seed used for random samples; absent for given coefficients.
    pub seed: Option<u64>,
    pub samples: Vec<SampleDto>,
    /// Triangles of the landmark grid (those of the mean; every sample shares them).
    pub faces: Vec<[usize; 3]>,
}

/// Borrowing twin of `SamplesDto` for serialisation without copies.
#[derive(Serialize)]
struct SamplesOut<'a> {
    model_id: &'a str,
    seed: Option<u64>,
    samples: Vec<SampleOut<'a>>,
    faces: &'a [[usize; 3]],
}

#[derive(Serialize)]
struct SampleOut<'a> {
    coefficients: &'a [f64],
    vertices: &'a [[f64; 3]],
}

/// What to sample, validated against the model.
enum Plan {
    Given(Vec<f64>),
    Random { count: usize, seed: u64 },
}

/// `count` rows of `n_modes` standard-normal draws from ChaCha8 seeded with `seed`, row after row.
pub fn random_coefficients(n_modes: usize, count: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..count)
        .map(|_| {
            (0..n_modes)
                .map(|_| StandardNormal.sample(&mut rng))
                .collect()
        })
        .collect()
}

/// Draw shapes from a model.
///
/// `{coefficients: [..]}` gives mean + sum_m beta_m sqrt(lambda_m) phi_m (beta in standard
/// deviations; all zero gives the mean exactly); `{count, seed}` draws beta from a standard
/// normal, reproducibly for a given seed.
#[utoipa::path(post, path = "/v1/models/{id}/samples", tag = "models",
    params(("id" = String, Path, description = "Model id"), SampleParams),
    request_body = SampleRequest,
    responses(
        (status = 200, description = "The samples as JSON, or one sample as a mesh file",
            content((SamplesDto = "application/json"), (Vec<u8> = "model/obj"), (Vec<u8> = "model/stl"),
                (Vec<u8> = "application/x-ply"), (Vec<u8> = "application/vnd.vtk"))),
        (status = 400, description = "Bad body, format or encoding", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such model", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The model is not ready", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "More coefficients than modes, more samples than allowed, or several samples in a mesh format", body = Problem, content_type = "application/problem+json")))]
async fn sample_model(
    State(st): State<AppState>,
    tenant: Tenant,
    id: Result<Path<String>, PathRejection>,
    query: Result<Query<SampleParams>, QueryRejection>,
    body: Bytes,
) -> Result<Response, ApiError> {
    let id = parse_id("model", id)?;
    let Query(q) = query?;
    let out = match q.format.as_deref() {
        None => {
            // JSON ignores the encoding, but an unknown one is still a bad request.
            out_format(None, q.encoding.as_deref(), Format::Ply)?;
            OutFormat::Json
        }
        f => out_format(f, q.encoding.as_deref(), Format::Ply)?,
    };
    let req: SampleRequest = serde_json::from_slice(&body)
        .map_err(|e| ApiError::bad_request("bad_request", format!("sample request: {e}")))?;
    // An unknown model is a 404 whatever the body asks for.
    let (_, model) = load_model(&st, &tenant, &id).await?;
    let plan = match (req.coefficients, req.count) {
        (Some(c), None) => {
            if req.seed.is_some() {
                return Err(ApiError::bad_request(
                    "bad_request",
                    "seed goes with count, not with coefficients",
                ));
            }
            super::validate::coefficients(&c)?;
            Plan::Given(c)
        }
        (None, Some(count)) => {
            let max = st.config.max_samples;
            if count == 0 {
                return Err(ApiError::unprocessable(
                    "bad_count",
                    "count must be at least 1",
                ));
            }
            if count > max {
                return Err(ApiError::unprocessable(
                    "too_many_samples",
                    format!("count {count} is more than the {max} samples one request may ask for"),
                ));
            }
            // The document's seed is an int64 (clients in most languages hold no larger).
            if req.seed.is_some_and(|s| s > i64::MAX as u64) {
                return Err(ApiError::bad_request(
                    "bad_seed",
                    format!("seed must be 0 to {}", i64::MAX),
                ));
            }
            Plan::Random {
                count,
                seed: req.seed.unwrap_or_else(|| rand::random::<u64>() >> 1),
            }
        }
        _ => {
            return Err(ApiError::bad_request(
                "bad_request",
                "give either `coefficients` or `count` (with an optional `seed`)",
            ));
        }
    };
    if matches!(out, OutFormat::File(..)) && matches!(plan, Plan::Random { count, .. } if count > 1)
    {
        // Well-formed, but a mesh file holds one shape: 422, as too many coefficients.
        return Err(ApiError::unprocessable(
            "one_sample_per_file",
            "a mesh file holds one sample; use format=json for several",
        ));
    }
    let model_id = id.clone();
    let rendered = blocking(&st.cpu_slots, "sampling", move || {
        render(&model, &model_id, plan, out)
    })
    .await?;
    Ok(match rendered {
        Rendered::Json(body, seed) => {
            let mut resp = (
                [(
                    header::CONTENT_TYPE,
                    HeaderValue::from_static("application/json"),
                )],
                body,
            )
                .into_response();
            if let Some(seed) = seed {
                resp.headers_mut()
                    .insert("x-sample-seed", HeaderValue::from(seed));
            }
            resp
        }
        Rendered::File(body, content_type, seed) => {
            let mut resp = file_response(&format!("{id}-sample"), body, content_type, out);
            if let Some(seed) = seed {
                resp.headers_mut()
                    .insert("x-sample-seed", HeaderValue::from(seed));
            }
            resp
        }
    })
}

enum Rendered {
    Json(Vec<u8>, Option<u64>),
    File(Vec<u8>, &'static str, Option<u64>),
}

/// The CPU part of a sample request: coefficients, shapes, and their bytes.
fn render(model: &ShapeModel, id: &str, plan: Plan, out: OutFormat) -> Result<Rendered, ApiError> {
    let (betas, seed) = match plan {
        Plan::Given(c) => (vec![c], None),
        Plan::Random { count, seed } => (
            random_coefficients(model.n_modes(), count, seed),
            Some(seed),
        ),
    };
    let shapes = betas
        .iter()
        .map(|b| model.sample(b))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| match e {
            ModelError::TooManyCoefficients { .. } => {
                ApiError::unprocessable("too_many_coefficients", e.to_string())
            }
            other => ApiError::unprocessable("bad_coefficients", other.to_string()),
        })?;
    match out {
        OutFormat::Json => {
            // Coefficients are reported one per mode, the missing ones as the zeros they are.
            let full: Vec<Vec<f64>> = betas
                .iter()
                .map(|b| {
                    let mut f = b.clone();
                    f.resize(model.n_modes(), 0.0);
                    f
                })
                .collect();
            // A closed tube's samples have one seam, as the mean's mesh does.
            let closed = model.is_closed_tube();
            let [nu, nv] = model.grid;
            let welded: Vec<Vec<[f64; 3]>> = if closed {
                shapes.iter().map(|v| weld_seam(v, model.grid)).collect()
            } else {
                shapes.clone()
            };
            let faces = if closed {
                welded_grid_faces(nu, nv)
            } else {
                model.faces.clone()
            };
            let body = SamplesOut {
                model_id: id,
                seed,
                samples: full
                    .iter()
                    .zip(&welded)
                    .map(|(c, v)| SampleOut {
                        coefficients: c,
                        vertices: v,
                    })
                    .collect(),
                faces: &faces,
            };
            let bytes = serde_json::to_vec(&body)
                .map_err(|e| ApiError::Internal(format!("serialising samples: {e}")))?;
            Ok(Rendered::Json(bytes, seed))
        }
        OutFormat::File(..) => {
            let points = shapes.into_iter().next().unwrap_or_default();
            let mesh = model
                .mesh(points)
                .map_err(|e| ApiError::Internal(format!("meshing a sample of {id}: {e}")))?;
            let (bytes, content_type) = mesh_files::render(&mesh, out);
            Ok(Rendered::File(bytes, content_type, seed))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_coefficients_are_reproducible_per_seed_and_roughly_standard() {
        let a = random_coefficients(3, 400, 7);
        assert_eq!(a, random_coefficients(3, 400, 7));
        assert_ne!(a, random_coefficients(3, 400, 8));
        let all: Vec<f64> = a.into_iter().flatten().collect();
        let mean = all.iter().sum::<f64>() / all.len() as f64;
        let var = all.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / all.len() as f64;
        assert!(
            mean.abs() < 0.15 && (var - 1.0).abs() < 0.15,
            "{mean} {var}"
        );
    }
}
