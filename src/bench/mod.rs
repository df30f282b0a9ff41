//! `aorta-ssm bench`: workloads that print one JSON object per line (SPEC 4).
