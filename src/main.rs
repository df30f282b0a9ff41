//! The `aorta-ssm` binary: the command line over the library (serve, openapi, ...).

/// mimalloc instead of the system allocator: the preprocessing allocates and frees large
/// buffers stage after stage, which glibc's allocator hands back to the kernel and page-faults
/// in again.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> anyhow::Result<()> {
    aorta_ssm::cli::run()
}
