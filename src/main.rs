//! The `aorta-ssm` binary: the command line over the library (serve, openapi, ...).

fn main() -> anyhow::Result<()> {
    aorta_ssm::cli::run()
}
