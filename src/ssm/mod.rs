//! Correspondence optimization and the statistical shape model (SPEC 1.3).

pub mod description_length;
pub mod jacobian;
pub mod model;
pub mod pca;
pub mod reparam;
pub mod train;
