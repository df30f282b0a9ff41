//! Parametrization of an open tube onto the unit square: cut along a generatrix, convex-combination embedding, stretch minimization, regular sampling.
