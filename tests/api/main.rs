//! HTTP tests of the service: a real server on loopback per test (`TestApp::spawn`), fresh
//! SQLite and blob directory in a temp dir, and jobs run to completion on demand.

mod errors;
mod fuzz;
mod health;
mod helpers;
mod jobs;
mod meshes;
mod models;
mod openapi;
mod real_meshes;
mod runner;
