//! Correspondence optimization and the statistical shape model (SPEC 1.3).

pub mod correspond;
pub mod description_length;
pub mod evaluate;
pub mod fit;
pub mod jacobian;
pub mod landmarks;
pub mod model;
pub mod objective;
pub mod optimize;
pub mod pca;
pub mod quasi_newton;
pub mod reparam;
pub mod train;
