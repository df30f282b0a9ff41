//! HTTP tests of the service: a real server on loopback per test (`TestApp::spawn`), fresh
//! SQLite and blob directory in a temp dir, and jobs run to completion on demand.

mod errors;
mod export;
mod fits;
mod fuzz;
mod health;
mod helpers;
mod jobs;
mod meshes;
mod model_fixture;
mod models;
mod openapi;
mod real_meshes;
mod runner;
mod samples;
mod statismo_h5;
