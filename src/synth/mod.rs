//! Synthetic raw aortas for tests and benchmarks (SPEC 5).
