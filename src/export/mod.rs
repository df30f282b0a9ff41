//! Model and mesh files for use outside the service: the native model file, the landmark grid
//! as an FE shell (.inp / VTK quads). Floor above `ssm`: imports `ssm` and `mesh`, no I/O.

pub mod native;
pub mod shell;
