//! The `aorta-ssm` binary: the command line over the library (serve, synth, bench, ...).

fn main() {
    println!("aorta-ssm: commands arrive with the service skeleton");
}
