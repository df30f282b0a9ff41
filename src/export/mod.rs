//! Model and mesh files for use outside the service: the native model file, the statismo layout
//! (binary HDF5, and hdf5-json), the landmark grid as an FE shell (.inp / VTK quads). Floor above
//! `ssm`, no I/O.

pub mod native;
pub mod shell;
pub mod statismo;
pub mod statismo_h5;
