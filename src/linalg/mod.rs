//! Linear algebra shared by the geometry stages: sparse symmetric and general solves.
pub mod sparse;
