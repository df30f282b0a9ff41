//! The `io` workload: parse and report a 70,000-face synthetic aorta in each format and encoding,
//! milliseconds each (the target: binary STL well under 100 ms).

use super::{BenchError, best_ms};
use crate::mesh::io::{self, Encoding, Format, ReadLimits};
use crate::mesh::report;
use crate::synth::{self, SynthOptions};
use serde_json::{Value, json};

pub fn run() -> Result<Vec<Value>, BenchError> {
    let aorta = synth::generate(&SynthOptions {
        seed: 1,
        ..SynthOptions::default()
    })
    .map_err(|e| BenchError::Failed(e.to_string()))?;
    let mesh = aorta.mesh;
    let (report_ms, _) = best_ms(5, || report::measure(&mesh));
    let mut lines = Vec::new();
    for (format, encoding) in [
        (Format::Stl, Encoding::Binary),
        (Format::Stl, Encoding::Ascii),
        (Format::Obj, Encoding::Ascii),
        (Format::Ply, Encoding::Binary),
        (Format::Ply, Encoding::Ascii),
        (Format::Vtk, Encoding::Ascii),
    ] {
        let (write_ms, bytes) = best_ms(3, || io::write(&mesh, format, encoding));
        let (parse_ms, parsed) = best_ms(5, || io::read(&bytes, format, &ReadLimits::default()));
        let parsed = parsed.map_err(|e| BenchError::Failed(e.to_string()))?;
        lines.push(json!({
            "format": format.name(),
            "encoding": if encoding == Encoding::Ascii { "ascii" } else { "binary" },
            "bytes": bytes.len(),
            "vertices": parsed.n_vertices(),
            "faces": parsed.n_faces(),
            "parse_ms": parse_ms,
            "report_ms": report_ms,
            "parse_and_report_ms": parse_ms + report_ms,
            "write_ms": write_ms,
        }));
    }
    Ok(lines)
}
