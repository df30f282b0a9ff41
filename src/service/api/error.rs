//! The one place that maps errors to HTTP: every failure leaves as an RFC 9457
//! `application/problem+json` body with `type`, `title`, `status`, `detail`, a stable `code`,
//! and for parse errors the location (`line` or `byte`).

use axum::extract::rejection::{JsonRejection, PathRejection, QueryRejection};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;

use crate::mesh::image::ImageError;
use crate::mesh::io::{Location, ParseError, ParseErrorKind};
use crate::service::store::StoreError;

/// An RFC 9457 problem document.
#[derive(Debug, Clone, Serialize, ToSchema, PartialEq)]
pub struct Problem {
    /// A URI naming the problem type (`urn:aorta-ssm:problem:<code>`).
    #[serde(rename = "type")]
    pub type_: String,
    pub title: String,
    pub status: u16,
    pub detail: String,
    /// Stable machine-readable code (`not_found`, `truncated`, `too_many_faces`, ...).
    pub code: String,
    /// 1-based line of a text format where parsing failed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub line: Option<usize>,
    /// 0-based byte offset of a binary format where parsing failed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub byte: Option<usize>,
    /// The format the input was read as, when known.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub format: Option<String>,
}

/// Everything a handler can fail with.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error("{what} {id} does not exist")]
    NotFound { what: &'static str, id: String },
    #[error("no route for {0}")]
    NoRoute(String),
    #[error("{detail}")]
    BadRequest { code: &'static str, detail: String },
    #[error("{0}")]
    Parse(#[from] ParseError),
    /// A label image that cannot be read or gives no surface.
    #[error("{0}")]
    Image(#[from] ImageError),
    #[error("the body is larger than the limit of {limit} bytes")]
    PayloadTooLarge { limit: u64 },
    #[error("{detail}")]
    Conflict { code: &'static str, detail: String },
    /// Well-formed but not acceptable (too many coefficients, too many samples).
    #[error("{detail}")]
    Unprocessable { code: &'static str, detail: String },
    /// No key, or one this server does not know (revoked, mistyped): 401 with
    /// `WWW-Authenticate: Bearer`.
    #[error("{0}")]
    Unauthorized(String),
    /// A valid key without the scope the operation needs.
    #[error("{0}")]
    Forbidden(String),
    /// A per-tenant limit is reached: 429 with `Retry-After` (seconds).
    #[error("{detail}")]
    TooManyRequests {
        code: &'static str,
        detail: String,
        retry_after: u64,
    },
    #[error("the request took longer than {seconds} s")]
    Timeout { seconds: u64 },
    #[error("not ready: {0}")]
    Unavailable(String),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("{0}")]
    Internal(String),
}

impl ApiError {
    pub fn not_found(what: &'static str, id: impl Into<String>) -> ApiError {
        ApiError::NotFound {
            what,
            id: id.into(),
        }
    }

    pub fn unprocessable(code: &'static str, detail: impl Into<String>) -> ApiError {
        ApiError::Unprocessable {
            code,
            detail: detail.into(),
        }
    }

    pub fn bad_request(code: &'static str, detail: impl Into<String>) -> ApiError {
        ApiError::BadRequest {
            code,
            detail: detail.into(),
        }
    }

    fn status(&self) -> StatusCode {
        match self {
            ApiError::NotFound { .. } | ApiError::NoRoute(_) => StatusCode::NOT_FOUND,
            ApiError::BadRequest { .. } => StatusCode::BAD_REQUEST,
            ApiError::Parse(e) => match e.kind {
                // The file is well-formed but too big for this server's limits.
                ParseErrorKind::TooManyFaces { .. } | ParseErrorKind::TooManyVertices { .. } => {
                    StatusCode::UNPROCESSABLE_ENTITY
                }
                ParseErrorKind::UnknownFormat => StatusCode::UNSUPPORTED_MEDIA_TYPE,
                ParseErrorKind::Mesh(_) => StatusCode::UNPROCESSABLE_ENTITY,
                _ => StatusCode::BAD_REQUEST,
            },
            ApiError::Image(e) => match e {
                ImageError::TooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
                ImageError::NotAnImage => StatusCode::UNSUPPORTED_MEDIA_TYPE,
                ImageError::Truncated { .. }
                | ImageError::BadHeader { .. }
                | ImageError::DataLength { .. }
                | ImageError::Compression { .. }
                | ImageError::BadOption(_) => StatusCode::BAD_REQUEST,
                _ => StatusCode::UNPROCESSABLE_ENTITY,
            },
            ApiError::PayloadTooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::Conflict { .. } => StatusCode::CONFLICT,
            ApiError::Unprocessable { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::Unauthorized(_) => StatusCode::UNAUTHORIZED,
            ApiError::Forbidden(_) => StatusCode::FORBIDDEN,
            ApiError::TooManyRequests { .. } => StatusCode::TOO_MANY_REQUESTS,
            ApiError::Timeout { .. } => StatusCode::REQUEST_TIMEOUT,
            ApiError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Store(_) | ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    fn code(&self) -> String {
        match self {
            ApiError::NotFound { .. } => "not_found".into(),
            ApiError::NoRoute(_) => "no_route".into(),
            ApiError::BadRequest { code, .. }
            | ApiError::Conflict { code, .. }
            | ApiError::Unprocessable { code, .. }
            | ApiError::TooManyRequests { code, .. } => (*code).to_string(),
            ApiError::Unauthorized(_) => "unauthorized".into(),
            ApiError::Forbidden(_) => "forbidden".into(),
            ApiError::Parse(e) => e.code().to_string(),
            ApiError::Image(e) => e.code().to_string(),
            ApiError::PayloadTooLarge { .. } => "payload_too_large".into(),
            ApiError::Timeout { .. } => "timeout".into(),
            ApiError::Unavailable(_) => "not_ready".into(),
            ApiError::Store(_) => "storage".into(),
            ApiError::Internal(_) => "internal".into(),
        }
    }

    /// The problem document for this error.
    pub fn problem(&self) -> Problem {
        let status = self.status();
        let code = self.code();
        let (line, byte, format) = match self {
            ApiError::Parse(e) => (
                match e.location {
                    Location::Line(n) => Some(n),
                    _ => None,
                },
                match e.location {
                    Location::Byte(n) => Some(n),
                    _ => None,
                },
                e.format.map(|f| f.name().to_string()),
            ),
            _ => (None, None, None),
        };
        let detail = match self {
            // Internal details stay in the log, not in the response.
            ApiError::Store(_) | ApiError::Internal(_) => {
                "an internal error occurred; it has been logged".to_string()
            }
            other => other.to_string(),
        };
        Problem {
            type_: format!("urn:aorta-ssm:problem:{code}"),
            title: status.canonical_reason().unwrap_or("Error").to_string(),
            status: status.as_u16(),
            detail,
            code,
            line,
            byte,
            format,
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let problem = self.problem();
        if problem.status >= 500 {
            tracing::error!(error = %self, "request failed");
        }
        let status =
            StatusCode::from_u16(problem.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
        let body = serde_json::to_vec(&problem).unwrap_or_default();
        let mut response = (
            status,
            [(header::CONTENT_TYPE, "application/problem+json")],
            body,
        )
            .into_response();
        let headers = response.headers_mut();
        match &self {
            ApiError::Unauthorized(_) => {
                headers.insert(
                    header::WWW_AUTHENTICATE,
                    header::HeaderValue::from_static("Bearer realm=\"aorta-ssm\""),
                );
            }
            ApiError::TooManyRequests { retry_after, .. } => {
                headers.insert(header::RETRY_AFTER, header::HeaderValue::from(*retry_after));
            }
            _ => {}
        }
        response
    }
}

/// The message of a task that did not finish: a panic's payload, or that it was cancelled.
pub(crate) fn join_message(e: tokio::task::JoinError) -> String {
    if e.is_panic() {
        let payload = e.into_panic();
        payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic without a message".to_string())
    } else {
        "the task was cancelled".to_string()
    }
}

/// Runs a handler's CPU work (parsing uploads, building, rendering, converting meshes) on a
/// blocking thread at background priority, never on the async runtime, and at most one such
/// task per permit of `slots` (`AppState::cpu_slots`, one per core; the others wait for a
/// permit as futures). The permit goes with the work onto its thread, so a request whose
/// client hangs up still holds it until the work ends: abandoned work cannot push the count
/// past the bound. A panic there is a logged 500, not a dropped connection.
pub(crate) async fn blocking<T: Send + 'static>(
    slots: &std::sync::Arc<tokio::sync::Semaphore>,
    what: &'static str,
    work: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    // The semaphore is never closed, so acquiring fails only if it were.
    let slot = slots
        .clone()
        .acquire_owned()
        .await
        .map_err(|e| ApiError::Internal(format!("{what}: {e}")))?;
    tokio::task::spawn_blocking(move || {
        let _slot = slot;
        crate::service::jobs::background_priority();
        work()
    })
    .await
    .map_err(|e| ApiError::Internal(format!("{what} failed: {}", join_message(e))))?
}

impl From<crate::service::jobs::budget::OverBudget> for ApiError {
    fn from(e: crate::service::jobs::budget::OverBudget) -> ApiError {
        ApiError::unprocessable("over_memory_budget", e.to_string())
    }
}

impl From<QueryRejection> for ApiError {
    fn from(e: QueryRejection) -> ApiError {
        ApiError::bad_request("bad_query", e.body_text())
    }
}

impl From<PathRejection> for ApiError {
    fn from(e: PathRejection) -> ApiError {
        ApiError::bad_request("bad_path", e.body_text())
    }
}

impl From<JsonRejection> for ApiError {
    fn from(e: JsonRejection) -> ApiError {
        ApiError::bad_request("bad_json", e.body_text())
    }
}

impl From<axum::extract::multipart::MultipartError> for ApiError {
    fn from(e: axum::extract::multipart::MultipartError) -> ApiError {
        ApiError::bad_request("bad_multipart", e.body_text())
    }
}

impl From<axum::extract::multipart::MultipartRejection> for ApiError {
    fn from(e: axum::extract::multipart::MultipartRejection) -> ApiError {
        ApiError::bad_request("bad_multipart", e.body_text())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::io::Format;

    #[test]
    fn parse_errors_carry_their_location() {
        let e = ApiError::Parse(ParseError {
            format: Some(Format::Obj),
            kind: ParseErrorKind::Syntax("bad number".into()),
            location: Location::Line(7),
        });
        let p = e.problem();
        assert_eq!((p.status, p.line, p.byte), (400, Some(7), None));
        assert_eq!(p.code, "syntax");
        assert_eq!(p.format.as_deref(), Some("obj"));
        let e = ApiError::Parse(ParseError {
            format: Some(Format::Stl),
            kind: ParseErrorKind::TooManyFaces { count: 9, limit: 3 },
            location: Location::Byte(80),
        });
        assert_eq!(e.problem().status, 422);
        assert_eq!(e.problem().byte, Some(80));
    }

    #[test]
    fn internal_details_are_not_leaked() {
        let p = ApiError::Internal("secret path /x".into()).problem();
        assert_eq!(p.status, 500);
        assert!(!p.detail.contains("secret"));
    }

    /// 12 tasks through 2 slots: never more than 2 run at once, all finish, and a panicking
    /// task is a 500 that frees its slot.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn blocking_runs_at_most_one_task_per_slot() {
        use std::sync::Arc;
        use std::sync::atomic::{AtomicUsize, Ordering};
        let slots = Arc::new(tokio::sync::Semaphore::new(2));
        let (running, most) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
        let tasks: Vec<_> = (0..12)
            .map(|i| {
                let (slots, running, most) = (slots.clone(), running.clone(), most.clone());
                tokio::spawn(async move {
                    blocking(&slots, "a test task", move || {
                        let now = running.fetch_add(1, Ordering::SeqCst) + 1;
                        most.fetch_max(now, Ordering::SeqCst);
                        std::thread::sleep(std::time::Duration::from_millis(20));
                        running.fetch_sub(1, Ordering::SeqCst);
                        if i == 5 {
                            panic!("task 5 fails");
                        }
                        Ok(i)
                    })
                    .await
                })
            })
            .collect();
        let mut done = Vec::new();
        for t in tasks {
            match t.await.unwrap() {
                Ok(i) => done.push(i),
                Err(e) => {
                    assert_eq!(e.problem().status, 500);
                    assert!(matches!(&e, ApiError::Internal(m) if m.contains("task 5 fails")));
                }
            }
        }
        assert_eq!(done.len(), 11);
        assert_eq!(most.load(Ordering::SeqCst), 2);
        assert_eq!(slots.available_permits(), 2);

        // A caller that gives up (a client that hangs up) leaves its work running with the
        // slot: the slot comes back only when the work ends.
        let (started_tx, started_rx) = std::sync::mpsc::channel();
        let (finish_tx, finish_rx) = std::sync::mpsc::channel::<()>();
        let caller = {
            let slots = slots.clone();
            tokio::spawn(async move {
                blocking(&slots, "an abandoned task", move || {
                    started_tx.send(()).unwrap();
                    finish_rx.recv().unwrap();
                    Ok(())
                })
                .await
            })
        };
        tokio::task::spawn_blocking(move || started_rx.recv().unwrap())
            .await
            .unwrap();
        caller.abort();
        assert!(caller.await.unwrap_err().is_cancelled());
        assert_eq!(slots.available_permits(), 1);
        finish_tx.send(()).unwrap();
        for _ in 0..200 {
            if slots.available_permits() == 2 {
                break;
            }
            tokio::time::sleep(std::time::Duration::from_millis(5)).await;
        }
        assert_eq!(slots.available_permits(), 2);
    }
}
