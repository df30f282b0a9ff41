//! The preprocessing pipeline of SPEC 1.2: raw mesh to aligned, parametrized, fitted B-spline surface.
