//! The `sample` workload (SPEC 4): one 51 x 51 sample of a 6-shape model in the library
//! (microseconds), and `POST /v1/models/{id}/samples` through the real server on loopback with
//! concurrent keep-alive clients (requests per second), over a raw HTTP/1.1 client on tokio.

use std::time::{Duration, Instant};

use serde_json::{Value, json};
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;

use super::BenchError;
use crate::export::native::export_native;
use crate::mesh::Point3;
use crate::service::{Config, Server};
use crate::ssm::model::ShapeModel;
use crate::ssm::pca::pca;
use crate::synth::{self, SynthOptions, TubeShape};

const GRID: [usize; 2] = [51, 51];
const SHAPES: u64 = 6;
/// Keep-alive connections hammering the server at once.
const CLIENTS: usize = 8;
/// How long each HTTP figure is measured.
const WINDOW: Duration = Duration::from_secs(3);

fn fail(e: impl std::fmt::Display) -> BenchError {
    BenchError::Failed(e.to_string())
}

/// Landmarks of a synthetic tube's true surface on the grid (corresponding across seeds).
fn landmarks(shape: &TubeShape) -> Vec<Point3> {
    let lo = shape.root_cut.u_bounds().1 + 1.0;
    let hi = shape.distal_cut.u_bounds().0 - 1.0;
    let [nu, nv] = GRID;
    let mut out = Vec::with_capacity(nu * nv);
    for i in 0..nu {
        let theta = std::f64::consts::TAU * i as f64 / (nu - 1) as f64;
        for j in 0..nv {
            out.push(shape.point(lo + (hi - lo) * j as f64 / (nv - 1) as f64, theta));
        }
    }
    out
}

pub fn run() -> Result<Vec<Value>, BenchError> {
    let shapes = (1..=SHAPES)
        .map(|seed| {
            synth::generate(&SynthOptions {
                target_faces: 10_000,
                ..SynthOptions::with_seed(seed)
            })
            .map(|a| landmarks(&a.truth.shape))
            .map_err(fail)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let model = ShapeModel::from_pca(&pca(&shapes, None).map_err(fail)?, GRID).map_err(fail)?;
    let beta: Vec<f64> = (0..model.n_modes()).map(|k| 1.5 - 0.6 * k as f64).collect();

    // Library: many single samples; the best and the median of batches.
    let mut per_call_us = Vec::new();
    for _ in 0..50 {
        let t = Instant::now();
        for _ in 0..20 {
            std::hint::black_box(model.sample(std::hint::black_box(&beta)).map_err(fail)?);
        }
        per_call_us.push(t.elapsed().as_secs_f64() * 1e6 / 20.0);
    }
    per_call_us.sort_by(f64::total_cmp);
    let library = json!({
        "part": "library",
        "grid": GRID,
        "n_modes": model.n_modes(),
        "sample_us_best": per_call_us[0],
        "sample_us_median": per_call_us[per_call_us.len() / 2],
    });

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(fail)?;
    let http = runtime.block_on(http_figures(&model, &beta))?;
    let mut lines = vec![library];
    lines.extend(http);
    Ok(lines)
}

/// Starts the server on a loopback port in a scratch directory, imports the model, and
/// measures requests per second for JSON and binary PLY answers.
async fn http_figures(model: &ShapeModel, beta: &[f64]) -> Result<Vec<Value>, BenchError> {
    let dir = std::env::temp_dir().join(format!(
        "aorta-ssm-bench-sample-{}-{}",
        std::process::id(),
        uuid::Uuid::new_v4().simple()
    ));
    let mut config = Config::new(&dir);
    config.bind = "127.0.0.1:0".parse().expect("loopback address");
    config.workers = 0;
    let server = Server::start(config).await.map_err(fail)?;
    let addr = server.addr;
    let result = async {
        let file = export_native(model, &Value::Null);
        let mut conn = Conn::open(addr).await?;
        let (status, body) = conn
            .request(
                "POST",
                "/v1/models/import?name=bench",
                "application/octet-stream",
                &file,
            )
            .await?;
        if status != 201 {
            return Err(fail(format!(
                "import answered {status}: {}",
                String::from_utf8_lossy(&body)
            )));
        }
        let m: Value = serde_json::from_slice(&body).map_err(fail)?;
        let id = m["id"]
            .as_str()
            .ok_or_else(|| fail("import gave no id"))?
            .to_string();
        let body = serde_json::to_vec(&json!({ "coefficients": beta })).map_err(fail)?;
        let mut out = Vec::new();
        for format in ["json", "ply"] {
            let path = format!("/v1/models/{id}/samples?format={format}");
            // Warm-up: the first request loads the model into the cache.
            let (status, bytes) = conn
                .request("POST", &path, "application/json", &body)
                .await?;
            if status != 200 {
                return Err(fail(format!("samples answered {status}")));
            }
            let (requests, seconds, latencies) = hammer(addr, &path, &body).await?;
            out.push(json!({
                "part": "http",
                "format": format,
                "clients": CLIENTS,
                "requests": requests,
                "window_seconds": seconds,
                "requests_per_second": requests as f64 / seconds,
                "response_bytes": bytes.len(),
                "latency_ms_p50": latencies.0,
                "latency_ms_p99": latencies.1,
            }));
        }
        Ok(out)
    }
    .await;
    server.shutdown().await;
    let _ = std::fs::remove_dir_all(&dir);
    result
}

/// `CLIENTS` keep-alive connections sending `path` back to back for `WINDOW`; returns the
/// requests answered 200, the seconds, and the (p50, p99) latency in ms.
async fn hammer(
    addr: std::net::SocketAddr,
    path: &str,
    body: &[u8],
) -> Result<(usize, f64, (f64, f64)), BenchError> {
    let start = Instant::now();
    let tasks: Vec<_> = (0..CLIENTS)
        .map(|_| {
            let path = path.to_string();
            let body = body.to_vec();
            tokio::spawn(async move {
                let mut conn = Conn::open(addr).await?;
                let mut latencies = Vec::new();
                while start.elapsed() < WINDOW {
                    let t = Instant::now();
                    let (status, _) = conn
                        .request("POST", &path, "application/json", &body)
                        .await?;
                    if status != 200 {
                        return Err(fail(format!("samples answered {status}")));
                    }
                    latencies.push(t.elapsed().as_secs_f64() * 1e3);
                }
                Ok::<_, BenchError>(latencies)
            })
        })
        .collect();
    let mut all = Vec::new();
    for t in tasks {
        all.extend(t.await.map_err(fail)??);
    }
    let seconds = start.elapsed().as_secs_f64();
    all.sort_by(f64::total_cmp);
    let pct = |q: f64| {
        all.get(((all.len() as f64 - 1.0) * q) as usize)
            .copied()
            .unwrap_or(0.0)
    };
    Ok((all.len(), seconds, (pct(0.5), pct(0.99))))
}

/// A minimal HTTP/1.1 keep-alive client: enough for this server's answers, which always carry
/// `Content-Length`.
struct Conn {
    stream: BufReader<TcpStream>,
}

impl Conn {
    async fn open(addr: std::net::SocketAddr) -> Result<Conn, BenchError> {
        let stream = TcpStream::connect(addr).await.map_err(fail)?;
        stream.set_nodelay(true).map_err(fail)?;
        Ok(Conn {
            stream: BufReader::new(stream),
        })
    }

    async fn request(
        &mut self,
        method: &str,
        path: &str,
        content_type: &str,
        body: &[u8],
    ) -> Result<(u16, Vec<u8>), BenchError> {
        let head = format!(
            "{method} {path} HTTP/1.1\r\nhost: bench\r\ncontent-type: {content_type}\r\n\
             content-length: {}\r\n\r\n",
            body.len()
        );
        let s = self.stream.get_mut();
        s.write_all(head.as_bytes()).await.map_err(fail)?;
        s.write_all(body).await.map_err(fail)?;
        let mut line = String::new();
        self.stream.read_line(&mut line).await.map_err(fail)?;
        let status: u16 = line
            .split_whitespace()
            .nth(1)
            .and_then(|c| c.parse().ok())
            .ok_or_else(|| fail(format!("bad status line {line:?}")))?;
        let mut length = None;
        loop {
            line.clear();
            self.stream.read_line(&mut line).await.map_err(fail)?;
            let l = line.trim_end();
            if l.is_empty() {
                break;
            }
            if let Some((k, v)) = l.split_once(':')
                && k.eq_ignore_ascii_case("content-length")
            {
                length = v.trim().parse::<usize>().ok();
            }
        }
        let length = length.ok_or_else(|| fail("an answer without content-length"))?;
        let mut out = vec![0u8; length];
        self.stream.read_exact(&mut out).await.map_err(fail)?;
        Ok((status, out))
    }
}
