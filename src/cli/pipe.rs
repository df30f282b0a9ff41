//! `aorta-ssm objective-pipe` (hidden): the 6-shape problem of `bench --workload optimize` served
//! on stdin/stdout, so that an outside optimizer (`tools/slsqp_compare.py`: SciPy's SLSQP)
//! minimizes the same DL under the same det J constraints as `ssm::optimize`.
//!
//! The problem: `bench::optimize::surfaces(6, ..)` (seeds 1-6, 70,000-face raw meshes, aligned to
//! the first), `CorrespondenceOptions::default()`, reference 0, `lambda_cut` from the identity.
//!
//! Protocol. Numbers are little-endian f64; `n` = `n_params`, `m` = the constraint count.
//! - At start one JSON line: `n_params`, `n_shapes`, `n_free` (per shape), `reference`,
//!   `lambda_cut`, `dl0` (DL at `x0`), `constraints` (`kind`, `count` = m, `per_shape`),
//!   `det_min`, `det_max` (the optimizer's defaults) and `x0` (the identity parameters).
//! - Then requests: one command byte, followed by `n` f64 (x) for every command but `q`:
//!   - `f`: DL(x) (one f64, no barrier), then dDL/dx (n f64);
//!   - `v`: the constraint values (m f64), each `>= 0` where x is feasible;
//!   - `c`: the constraint values (m f64), then their dense Jacobian (m x n f64, row-major);
//!   - `e`: one JSON line: `dl`, per shape the smallest and largest Bernstein coefficient of
//!     det J and the certificate (`ssm::jacobian::DetBernstein::certify`), and the G/S/C
//!     evaluation (`ssm::evaluate::evaluate` with the bench's and training's options);
//!   - `q` (no x), or the end of the input: exit 0.
//! - Constraints (`--constraints`), non-reference shapes in order, each shape's rows in the
//!   order of its generator:
//!   - `bernstein`: every Bernstein coefficient `c` of det J (the set `ssm::optimize` keeps
//!     inside its barrier): `c - det_min` for all shapes, then `det_max - c` for all shapes;
//!   - `bernstein-lower`: the first half only;
//!   - `grid`: `det J(u, v) - det_min` on a `--grid` x `--grid` grid per shape (the paper's
//!     sampled form; it certifies nothing between the points).
//!
//! A malformed request (unknown command byte, x cut short, a non-finite x) or a failed
//! evaluation writes one JSON line `{"error": "..."}` and exits non-zero.
//!
//! `--run-ours` instead runs `ssm::optimize` on the same problem (the bench's options, or
//! `--optimizer JSON`; `--barrier-weight` and `--barrier-band` override the barrier's) and
//! prints one JSON line: the run's figures and the `e` line of its final x.

use std::io::{BufWriter, Read, Write};
use std::time::Instant;

use clap::Args;
use rayon::prelude::*;
use serde_json::{Value, json};

use crate::mesh::Point3;
use crate::spline::BSplineSurface;
use crate::ssm::correspond::CorrespondenceOptions;
use crate::ssm::evaluate::evaluate;
use crate::ssm::jacobian::{DetBernstein, JacobianCheck, SparseRows, sampled_det_and_gradient};
use crate::ssm::objective::Objective;
use crate::ssm::optimize::{NoCallbacks, optimize};
use crate::ssm::reparam::Reparam;
use crate::synth::SynthOptions;

#[derive(Debug, Clone, Args)]
pub struct PipeArgs {
    /// Which constraint set `v` and `c` return.
    #[arg(long, value_enum, default_value_t = ConstraintKind::Bernstein)]
    pub constraints: ConstraintKind,
    /// Grid points per direction of `--constraints grid`.
    #[arg(long, default_value_t = 21)]
    pub grid: usize,
    /// Shapes (the bench uses 6).
    #[arg(long, default_value_t = 6)]
    pub shapes: usize,
    /// Run our optimizer on the problem and print its result instead of serving.
    #[arg(long)]
    pub run_ours: bool,
    /// With `--run-ours`: the barrier weight mu (default: `OptimizeOptions`'s).
    #[arg(long)]
    pub barrier_weight: Option<f64>,
    /// With `--run-ours`: the barrier band (default: `OptimizeOptions`'s).
    #[arg(long)]
    pub barrier_band: Option<f64>,
    /// With `--run-ours`: optimizer options as JSON, e.g. `{"tolerance": 1e-8}` (unnamed
    /// fields keep their defaults; `--barrier-weight` / `--barrier-band` override it).
    #[arg(long)]
    pub optimizer: Option<String>,
}

/// The constraint sets the pipe can serve (see the file's docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ConstraintKind {
    Bernstein,
    BernsteinLower,
    Grid,
}

impl ConstraintKind {
    fn name(self) -> &'static str {
        match self {
            ConstraintKind::Bernstein => "bernstein",
            ConstraintKind::BernsteinLower => "bernstein-lower",
            ConstraintKind::Grid => "grid",
        }
    }
}

/// Why a request could not be answered.
#[derive(Debug, thiserror::Error)]
pub enum PipeError {
    #[error("unknown command byte {0:#04x}; send f, v, c, e or q")]
    UnknownCommand(u8),
    #[error("request {command:?} cut short: x needs {expected} bytes ({n} f64), got {got}")]
    Truncated {
        command: char,
        n: usize,
        expected: usize,
        got: usize,
    },
    #[error("x[{index}] is NaN or infinite")]
    NonFinite { index: usize },
    #[error("evaluation failed: {0}")]
    Evaluation(String),
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// What the pipe answers, apart from the protocol (a fake one in the tests).
trait Oracle {
    fn n_params(&self) -> usize;
    /// DL at `x`, its gradient into `grad`.
    fn value_and_gradient(&self, x: &[f64], grad: &mut [f64]) -> Result<f64, PipeError>;
    /// The constraint values, and with `jacobian` their dense row-major Jacobian.
    fn constraints(
        &self,
        x: &[f64],
        values: &mut Vec<f64>,
        jacobian: Option<&mut Vec<f64>>,
    ) -> Result<(), PipeError>;
    fn evaluate(&self, x: &[f64]) -> Result<Value, PipeError>;
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Command {
    Value,
    Constraints,
    Jacobian,
    Evaluate,
    Quit,
}

/// Reads up to `buf.len()` bytes; fewer only at the end of the input.
fn read_full(input: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match input.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(k) => got += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// One request: its command, with x (`n` f64) in `x`; `None` at the end of the input.
fn read_request(
    input: &mut impl Read,
    n: usize,
    x: &mut Vec<f64>,
    bytes: &mut Vec<u8>,
) -> Result<Option<Command>, PipeError> {
    let mut b = [0u8; 1];
    if read_full(input, &mut b)? == 0 {
        return Ok(None);
    }
    let command = match b[0] {
        b'f' => Command::Value,
        b'v' => Command::Constraints,
        b'c' => Command::Jacobian,
        b'e' => Command::Evaluate,
        b'q' => return Ok(Some(Command::Quit)),
        other => return Err(PipeError::UnknownCommand(other)),
    };
    bytes.resize(8 * n, 0);
    let got = read_full(input, bytes)?;
    if got < bytes.len() {
        return Err(PipeError::Truncated {
            command: b[0] as char,
            n,
            expected: bytes.len(),
            got,
        });
    }
    x.clear();
    x.extend(bytes.chunks_exact(8).map(|c| {
        let mut a = [0u8; 8];
        a.copy_from_slice(c);
        f64::from_le_bytes(a)
    }));
    if let Some(index) = x.iter().position(|v| !v.is_finite()) {
        return Err(PipeError::NonFinite { index });
    }
    Ok(Some(command))
}

fn write_f64s(out: &mut impl Write, values: &[f64]) -> std::io::Result<()> {
    // In chunks, so a 64 MB Jacobian needs no second copy.
    let mut buf = Vec::with_capacity(8 * 4096);
    for chunk in values.chunks(4096) {
        buf.clear();
        for v in chunk {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        out.write_all(&buf)?;
    }
    Ok(())
}

/// Answers requests until `q` or the end of the input.
fn serve(
    oracle: &impl Oracle,
    input: &mut impl Read,
    output: &mut impl Write,
) -> Result<(), PipeError> {
    let n = oracle.n_params();
    let (mut x, mut bytes) = (Vec::with_capacity(n), Vec::new());
    let mut grad = vec![0.0; n];
    let (mut values, mut jacobian) = (Vec::new(), Vec::new());
    loop {
        let Some(command) = read_request(input, n, &mut x, &mut bytes)? else {
            return Ok(());
        };
        match command {
            Command::Quit => return Ok(()),
            Command::Value => {
                let f = oracle.value_and_gradient(&x, &mut grad)?;
                write_f64s(output, &[f])?;
                write_f64s(output, &grad)?;
            }
            Command::Constraints => {
                oracle.constraints(&x, &mut values, None)?;
                write_f64s(output, &values)?;
            }
            Command::Jacobian => {
                oracle.constraints(&x, &mut values, Some(&mut jacobian))?;
                write_f64s(output, &values)?;
                write_f64s(output, &jacobian)?;
            }
            Command::Evaluate => {
                let line = oracle.evaluate(&x)?;
                writeln!(output, "{line}")?;
            }
        }
        output.flush()?;
    }
}

/// [`serve`], and on an error one JSON line `{"error": ...}` before returning it.
fn serve_reporting(
    oracle: &impl Oracle,
    input: &mut impl Read,
    output: &mut impl Write,
) -> Result<(), PipeError> {
    let result = serve(oracle, input, output);
    if let Err(e) = &result {
        // The reader may be gone already; the error is returned either way.
        let _ = writeln!(output, "{}", json!({"error": e.to_string()}));
        let _ = output.flush();
    }
    result
}

/// The bench's problem with its constraint set.
struct Problem<'a> {
    surfaces: &'a [BSplineSurface],
    obj: Objective<'a>,
    det: DetBernstein,
    options: CorrespondenceOptions,
    kind: ConstraintKind,
    grid: usize,
}

fn failed(e: impl std::fmt::Display) -> PipeError {
    PipeError::Evaluation(e.to_string())
}

impl<'a> Problem<'a> {
    fn new(
        surfaces: &'a [BSplineSurface],
        kind: ConstraintKind,
        grid: usize,
    ) -> Result<Self, PipeError> {
        let options = CorrespondenceOptions::default();
        let obj = options.objective(surfaces, 0).map_err(failed)?;
        let det = DetBernstein::new(&Reparam::identity(&options.reparam).map_err(failed)?);
        Ok(Self {
            surfaces,
            obj,
            det,
            options,
            kind,
            grid: grid.max(2),
        })
    }

    fn per_shape(&self) -> usize {
        match self.kind {
            ConstraintKind::Bernstein | ConstraintKind::BernsteinLower => self.det.n_constraints(),
            ConstraintKind::Grid => self.grid * self.grid,
        }
    }

    fn n_constraints(&self) -> usize {
        let sides = if self.kind == ConstraintKind::Bernstein {
            2
        } else {
            1
        };
        sides * (self.obj.n_shapes() - 1) * self.per_shape()
    }

    fn header(&self) -> Result<Value, PipeError> {
        let x0 = self.obj.initial_params();
        let dl0 = self.obj.value(&x0).map_err(failed)?.value;
        Ok(json!({
            "n_params": self.obj.n_params(),
            "n_shapes": self.obj.n_shapes(),
            "n_free": self.obj.n_free(),
            "reference": self.obj.reference(),
            "lambda_cut": self.obj.lambda_cut(),
            "dl0": dl0,
            "constraints": {
                "kind": self.kind.name(),
                "count": self.n_constraints(),
                "per_shape": self.per_shape(),
                "grid": (self.kind == ConstraintKind::Grid).then_some(self.grid),
            },
            "det_min": self.options.optimizer.det_min,
            "det_max": self.options.optimizer.det_max,
            "x0": x0,
        }))
    }
}

impl Oracle for Problem<'_> {
    fn n_params(&self) -> usize {
        self.obj.n_params()
    }

    fn value_and_gradient(&self, x: &[f64], grad: &mut [f64]) -> Result<f64, PipeError> {
        Ok(self.obj.value_and_gradient(x, grad).map_err(failed)?.value)
    }

    fn constraints(
        &self,
        x: &[f64],
        values: &mut Vec<f64>,
        jacobian: Option<&mut Vec<f64>>,
    ) -> Result<(), PipeError> {
        let reps = self.obj.reparams(x).map_err(failed)?;
        let shapes = self.obj.free_shapes();
        let want_rows = jacobian.is_some();
        let parts: Vec<(Vec<f64>, SparseRows)> = shapes
            .par_iter()
            .map(|&i| match self.kind {
                ConstraintKind::Grid => sampled_det_and_gradient(&reps[i], self.grid),
                _ if want_rows => self.det.values_and_gradient(&reps[i]),
                _ => (self.det.values(&reps[i]), SparseRows::default()),
            })
            .collect();
        let (lo, hi) = (
            self.options.optimizer.det_min,
            self.options.optimizer.det_max,
        );
        let n = self.obj.n_params();
        values.clear();
        for (c, _) in &parts {
            values.extend(c.iter().map(|c| c - lo));
        }
        if self.kind == ConstraintKind::Bernstein {
            for (c, _) in &parts {
                values.extend(c.iter().map(|c| hi - c));
            }
        }
        if let Some(jac) = jacobian {
            jac.clear();
            jac.resize(values.len() * n, 0.0);
            let sides: &[f64] = if self.kind == ConstraintKind::Bernstein {
                &[1.0, -1.0]
            } else {
                &[1.0]
            };
            let mut row = 0;
            for &sign in sides {
                for (&i, (_, rows)) in shapes.iter().zip(&parts) {
                    let offset = self.obj.block(i).map_or(0, |b| b.start);
                    for k in 0..rows.n_rows() {
                        let dst = &mut jac[row * n..(row + 1) * n];
                        for (col, v) in rows.row(k) {
                            dst[offset + col] = sign * v;
                        }
                        row += 1;
                    }
                }
            }
        }
        Ok(())
    }

    fn evaluate(&self, x: &[f64]) -> Result<Value, PipeError> {
        let dl = self.obj.value(x).map_err(failed)?.value;
        let reps = self.obj.reparams(x).map_err(failed)?;
        let per_shape: Vec<(f64, f64, JacobianCheck)> = reps
            .par_iter()
            .map(|r| {
                let c = self.det.values(r);
                let lo = c.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = c.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                (lo, hi, self.det.certify(r, &self.options.certify))
            })
            .collect();
        let landmarks: Vec<Vec<Point3>> = self
            .obj
            .landmarks(x)
            .map_err(failed)?
            .into_iter()
            .map(|l| l.x)
            .collect();
        let grid = self.options.landmarks;
        let eo = crate::ssm::train::evaluate_options(grid);
        let evaluation = evaluate(self.surfaces, &landmarks, grid, self.options.weighting, &eo)
            .map_err(failed)?;
        Ok(json!({
            "dl": dl,
            "bernstein_min": per_shape.iter().map(|p| p.0).collect::<Vec<_>>(),
            "bernstein_max": per_shape.iter().map(|p| p.1).collect::<Vec<_>>(),
            "certificate": per_shape.iter().map(|p| p.2).collect::<Vec<_>>(),
            "evaluation": evaluation,
        }))
    }
}

pub fn run(args: PipeArgs) -> anyhow::Result<()> {
    let (surfaces, _) =
        crate::bench::optimize::surfaces(args.shapes, SynthOptions::default().target_faces, false)?;
    // On a pool thread, as `optimize_correspondence` runs, so parallel regions start there.
    rayon::scope(|_| {
        let mut problem = Problem::new(&surfaces, args.constraints, args.grid)?;
        if let Some(json) = &args.optimizer {
            problem.options.optimizer =
                serde_json::from_str(json).map_err(|e| anyhow::anyhow!("--optimizer: {e}"))?;
        }
        let o = &mut problem.options.optimizer;
        o.barrier_weight = args.barrier_weight.unwrap_or(o.barrier_weight);
        o.barrier_band = args.barrier_band.unwrap_or(o.barrier_band);
        let stdout = std::io::stdout();
        let mut out = BufWriter::with_capacity(1 << 20, stdout.lock());
        if args.run_ours {
            let line = run_ours(&problem)?;
            writeln!(out, "{line}")?;
            out.flush()?;
            return Ok(());
        }
        writeln!(out, "{}", problem.header()?)?;
        out.flush()?;
        let stdin = std::io::stdin();
        serve_reporting(&problem, &mut stdin.lock(), &mut out)?;
        Ok(())
    })
}

/// `ssm::optimize` from the identity with the bench's options, and `e` of its result.
fn run_ours(problem: &Problem) -> Result<Value, PipeError> {
    let x0 = problem.obj.initial_params();
    let t = Instant::now();
    let (x, report) = optimize(
        &problem.obj,
        &x0,
        &problem.options.optimizer,
        &mut NoCallbacks,
    )
    .map_err(failed)?;
    let seconds = t.elapsed().as_secs_f64();
    Ok(json!({
        "method": "ours (log-barrier interior point, L-BFGS)",
        "profile": if cfg!(debug_assertions) { "debug" } else { "release" },
        "seconds": seconds,
        "status": report.status,
        "options": problem.options.optimizer,
        "iterations": report.iterations,
        "evaluations": report.evaluations,
        "dl_initial": report.dl_history.first(),
        "dl_final": report.dl_history.last(),
        "dl_history": report.dl_history,
        "final": problem.evaluate(&x)?,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// DL = |x|^2, constraints x_k >= 0 (identity Jacobian).
    struct Fake;
    impl Oracle for Fake {
        fn n_params(&self) -> usize {
            2
        }
        fn value_and_gradient(&self, x: &[f64], grad: &mut [f64]) -> Result<f64, PipeError> {
            for (g, v) in grad.iter_mut().zip(x) {
                *g = 2.0 * v;
            }
            Ok(x.iter().map(|v| v * v).sum())
        }
        fn constraints(
            &self,
            x: &[f64],
            values: &mut Vec<f64>,
            jacobian: Option<&mut Vec<f64>>,
        ) -> Result<(), PipeError> {
            *values = x.to_vec();
            if let Some(j) = jacobian {
                *j = vec![1.0, 0.0, 0.0, 1.0];
            }
            Ok(())
        }
        fn evaluate(&self, x: &[f64]) -> Result<Value, PipeError> {
            Ok(json!({"dl": x[0] * x[0] + x[1] * x[1]}))
        }
    }

    fn request(command: u8, x: &[f64]) -> Vec<u8> {
        let mut b = vec![command];
        for v in x {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b
    }

    fn f64s(bytes: &[u8]) -> Vec<f64> {
        bytes
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect()
    }

    /// Serves `input`; returns the result and what was written.
    fn check(input: &[u8]) -> (Result<(), PipeError>, Vec<u8>) {
        let mut out = Vec::new();
        let r = serve_reporting(&Fake, &mut &input[..], &mut out);
        (r, out)
    }

    fn error_line(out: &[u8]) -> Value {
        let text = String::from_utf8_lossy(out);
        serde_json::from_str(text.lines().last().unwrap()).unwrap()
    }

    #[test]
    fn requests_are_answered_in_order() {
        let mut input = request(b'f', &[1.0, 2.0]);
        input.extend(request(b'c', &[3.0, -1.0]));
        input.extend(request(b'v', &[0.5, 0.25]));
        input.push(b'q');
        input.extend(request(b'f', &[9.0, 9.0])); // after q: never read
        let (r, out) = check(&input);
        r.unwrap();
        assert_eq!(
            f64s(&out),
            [5.0, 2.0, 4.0, 3.0, -1.0, 1.0, 0.0, 0.0, 1.0, 0.5, 0.25]
        );
        // The end of the input is a clean quit too; `e` is one JSON line.
        let (r, out) = check(&request(b'e', &[1.0, 1.0]));
        r.unwrap();
        assert_eq!(String::from_utf8(out).unwrap(), "{\"dl\":2.0}\n");
    }

    #[test]
    fn a_short_x_is_an_error_line_not_a_panic() {
        let mut input = request(b'f', &[1.0]);
        input.extend_from_slice(&[0, 0, 0]);
        let (r, out) = check(&input);
        assert!(matches!(
            r,
            Err(PipeError::Truncated {
                command: 'f',
                expected: 16,
                got: 11,
                ..
            })
        ));
        assert!(
            error_line(&out)["error"]
                .as_str()
                .unwrap()
                .contains("cut short")
        );
    }

    #[test]
    fn unknown_commands_and_non_finite_x_are_errors() {
        let (r, out) = check(b"x");
        assert!(matches!(r, Err(PipeError::UnknownCommand(b'x'))));
        assert!(error_line(&out)["error"].is_string());
        let (r, out) = check(&request(b'c', &[1.0, f64::NAN]));
        assert!(matches!(r, Err(PipeError::NonFinite { index: 1 })));
        assert!(error_line(&out)["error"].is_string());
    }
}
