//! HTTP tests of the service: a real server on loopback per test (`TestApp::spawn`), fresh
//! SQLite and blob directory in a temp dir, and jobs run to completion on demand.

mod auth;
mod browser;
mod errors;
mod export;
mod fan_out;
mod fits;
mod fuzz;
mod health;
mod helpers;
mod hostile;
mod images;
mod isolation;
mod jobs;
mod many_processes;
mod meshes;
mod model_fixture;
mod models;
mod openapi;
mod pictures;
mod real_meshes;
mod robustness;
mod runner;
mod s3_store;
mod samples;
mod scale_out;
mod schemathesis;
mod security_helpers;
mod serve_bind;
mod states;
mod statismo_h5;
mod webhooks;
