//! Correspondence optimization and the statistical shape model (SPEC 1.3).
