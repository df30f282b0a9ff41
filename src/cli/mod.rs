//! The command line: one subcommand per entry point into the library. `main.rs` only calls
//! `cli::run`. Add a command by adding a variant to `Command` and a file beside `serve.rs`.

pub mod audit;
pub mod bench;
pub mod fit;
pub mod keys;
pub mod mesh;
pub mod pipe;
pub mod sample;
pub mod serve;
pub mod store_args;
pub mod synth;
pub mod train;
pub mod webhook_args;
pub mod worker;

use clap::{Parser, Subcommand};

/// aorta-ssm: statistical shape models of the aorta from CT triangle meshes.
#[derive(Debug, Parser)]
#[command(name = "aorta-ssm", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the HTTP service and its job workers.
    Serve(serve::ServeArgs),
    /// Write a synthetic raw aorta (tube, sinuses, coronary stumps, holes, noise, ragged ends).
    Synth(synth::SynthArgs),
    /// Train a shape model from mesh files or folders into a native model file.
    Train(train::TrainArgs),
    /// Run benchmark workloads; one JSON object per line.
    Bench(bench::BenchArgs),
    /// Fit a model file to a raw scan; write the fitted surface (and the report).
    Fit(fit::FitArgs),
    /// Sample shapes from a model file (given or seeded random coefficients).
    Sample(sample::SampleArgs),
    /// Extract a mesh from a segmentation label image (NIfTI, NRRD): `mesh --from-image`.
    Mesh(mesh::MeshArgs),
    /// Run job workers only (no HTTP), sharing the queue with `serve`.
    Worker(worker::WorkerArgs),
    /// Manage API keys (create, list, revoke) and tenants' webhook secrets.
    Keys(keys::KeysArgs),
    /// Print the audit log (one JSON object per line, newest first).
    Audit(audit::AuditArgs),
    /// Print the OpenAPI 3.1 document (regenerate the committed copy with
    /// `cargo run -- openapi > openapi/openapi.json`).
    Openapi,
    /// Serve the `bench --workload optimize` problem (DL, gradient, det J constraints) on
    /// stdin/stdout for an outside optimizer (tools/slsqp_compare.py); protocol in `cli/pipe.rs`.
    #[command(hide = true)]
    ObjectivePipe(pipe::PipeArgs),
}

/// Parses the process arguments and runs the command.
pub fn run() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Serve(args) => serve::run(args),
        Command::Synth(args) => synth::run(args),
        Command::Train(args) => train::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Worker(args) => worker::run(args),
        Command::Fit(args) => fit::run(args),
        Command::Sample(args) => sample::run(args),
        Command::Mesh(args) => mesh::run(args),
        Command::ObjectivePipe(args) => pipe::run(args),
        Command::Keys(args) => keys::run(args),
        Command::Audit(args) => audit::run(args),
        Command::Openapi => {
            let doc = crate::service::api::openapi();
            println!("{}", doc.to_pretty_json()?);
            Ok(())
        }
    }
}
