//! The HTTP service: API handlers, durable jobs and storage. The only floor that does I/O.
//!
//! `api` (axum handlers, DTOs, errors -> HTTP) reads and enqueues through `store` and `jobs`;
//! `jobs` runs job kinds that call the domain; `store` holds rows (sqlx) and blobs
//! (object_store). `app` wires them into a running `Server`. `auth` holds keys, scopes and
//! the webhook destination rules; `webhooks` sends the signed job callbacks.

pub mod api;
pub mod app;
pub mod auth;
pub mod config;
pub mod jobs;
pub mod mesh_files;
pub mod metrics;
pub mod model_cache;
pub mod store;
pub mod webhooks;

pub use app::{AppState, Server};
pub use config::Config;
