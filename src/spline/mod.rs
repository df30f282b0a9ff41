//! Tensor-product B-splines: clamped knot vectors, basis functions and derivatives, surface evaluation and least-squares fitting.
