//! aorta-ssm: statistical shape models of the aorta from CT triangle meshes.
//!
//! Floors, each importing only from those below it (see ARCHITECTURE.md):
//! `mesh`, `linalg` -> `spline` -> `param` -> `preprocess` -> `ssm` -> `export` -> `service` -> `cli`.
//! Everything below `service` is the pure domain core: no async, no HTTP, no SQL, no files.

pub mod bench;
pub mod cli;
pub mod export;
pub mod linalg;
pub mod mesh;
pub mod param;
pub mod preprocess;
pub mod render;
pub mod service;
pub mod spline;
pub mod ssm;
pub mod synth;
