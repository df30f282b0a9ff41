//! A small Prometheus registry: request counts by route and status, request latency and job
//! seconds as histograms. Hand-rolled (a few maps behind a mutex) because the service needs
//! four families and the text format, not a metrics framework; gauges that live in the database
//! (jobs by state, queue depth) are read at scrape time by the `/metrics` handler.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::Mutex;

/// Upper bounds of the latency buckets (seconds).
const REQUEST_BUCKETS: [f64; 11] = [
    0.001, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 5.0, 30.0,
];
/// Upper bounds of the job duration buckets (seconds).
const JOB_BUCKETS: [f64; 9] = [0.01, 0.1, 0.5, 1.0, 5.0, 10.0, 60.0, 300.0, 1800.0];

#[derive(Debug, Clone)]
struct Histogram {
    bounds: &'static [f64],
    /// Non-cumulative counts per bucket; the last slot is +Inf.
    counts: Vec<u64>,
    sum: f64,
    count: u64,
}

impl Histogram {
    fn new(bounds: &'static [f64]) -> Self {
        Self {
            bounds,
            counts: vec![0; bounds.len() + 1],
            sum: 0.0,
            count: 0,
        }
    }

    fn observe(&mut self, v: f64) {
        let i = self
            .bounds
            .iter()
            .position(|&b| v <= b)
            .unwrap_or(self.bounds.len());
        self.counts[i] += 1;
        self.sum += v;
        self.count += 1;
    }

    fn render(&self, out: &mut String, name: &str, labels: &str) {
        let mut cumulative = 0;
        for (i, c) in self.counts.iter().enumerate() {
            cumulative += c;
            let le = match self.bounds.get(i) {
                Some(b) => b.to_string(),
                None => "+Inf".to_string(),
            };
            let _ = writeln!(out, "{name}_bucket{{{labels},le=\"{le}\"}} {cumulative}");
        }
        let _ = writeln!(out, "{name}_sum{{{labels}}} {}", self.sum);
        let _ = writeln!(out, "{name}_count{{{labels}}} {}", self.count);
    }
}

#[derive(Debug, Default)]
struct Inner {
    /// (method, route, status) -> count.
    requests: BTreeMap<(String, String, u16), u64>,
    /// route -> latency histogram.
    latency: BTreeMap<String, Histogram>,
    /// (kind, outcome) -> duration histogram.
    jobs: BTreeMap<(String, String), Histogram>,
}

/// The process's metrics; shared behind an `Arc`.
#[derive(Debug, Default)]
pub struct Metrics {
    inner: Mutex<Inner>,
}

/// Escapes a label value for the text format.
fn esc(s: &str) -> String {
    s.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// What the database says about every process sharing it (read at scrape time).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ClusterGauges {
    /// Queued jobs by kind.
    pub queued_by_kind: Vec<(String, i64)>,
    /// Ended jobs by kind and state: how many, and their seconds from first start to end.
    pub ended: Vec<crate::service::store::jobs::EndedJobs>,
    /// Worker processes registered and not stopped, with a heartbeat in the last 10 s.
    pub live_workers: i64,
}

impl ClusterGauges {
    /// The text exposition of these gauges (appended to `Metrics::render`).
    pub fn render(&self) -> String {
        let mut out = String::new();
        out.push_str(
            "# HELP aorta_ssm_queue_depth_by_kind Jobs waiting to be claimed, by kind, \
             across every process.\n",
        );
        out.push_str("# TYPE aorta_ssm_queue_depth_by_kind gauge\n");
        for (kind, n) in &self.queued_by_kind {
            let _ = writeln!(
                out,
                "aorta_ssm_queue_depth_by_kind{{kind=\"{}\"}} {n}",
                esc(kind)
            );
        }
        out.push_str(
            "# HELP aorta_ssm_jobs_ended_total Ended jobs by kind and state, across every \
             process (from the database).\n",
        );
        out.push_str("# TYPE aorta_ssm_jobs_ended_total counter\n");
        for e in &self.ended {
            let _ = writeln!(
                out,
                "aorta_ssm_jobs_ended_total{{kind=\"{}\",state=\"{}\"}} {}",
                esc(&e.kind),
                esc(&e.state),
                e.count
            );
        }
        out.push_str(
            "# HELP aorta_ssm_job_seconds_total Seconds from first start to end of ended \
             jobs, by kind and state, across every process (from the database).\n",
        );
        out.push_str("# TYPE aorta_ssm_job_seconds_total counter\n");
        for e in &self.ended {
            let _ = writeln!(
                out,
                "aorta_ssm_job_seconds_total{{kind=\"{}\",state=\"{}\"}} {:.3}",
                esc(&e.kind),
                esc(&e.state),
                e.seconds
            );
        }
        out.push_str(
            "# HELP aorta_ssm_worker_processes Worker processes with a heartbeat in the last \
             10 s.\n",
        );
        out.push_str("# TYPE aorta_ssm_worker_processes gauge\n");
        let _ = writeln!(out, "aorta_ssm_worker_processes {}", self.live_workers);
        out
    }
}

impl Metrics {
    pub fn new() -> Self {
        Self::default()
    }

    /// Records one answered request. `route` is the matched route template, never the raw
    /// path, so ids do not explode the label set.
    pub fn observe_request(&self, method: &str, route: &str, status: u16, seconds: f64) {
        if let Ok(mut m) = self.inner.lock() {
            *m.requests
                .entry((method.to_string(), route.to_string(), status))
                .or_default() += 1;
            m.latency
                .entry(route.to_string())
                .or_insert_with(|| Histogram::new(&REQUEST_BUCKETS))
                .observe(seconds);
        }
    }

    /// Records one finished job run.
    pub fn observe_job(&self, kind: &str, outcome: &str, seconds: f64) {
        if let Ok(mut m) = self.inner.lock() {
            m.jobs
                .entry((kind.to_string(), outcome.to_string()))
                .or_insert_with(|| Histogram::new(&JOB_BUCKETS))
                .observe(seconds);
        }
    }

    /// The text exposition, with the database gauges passed in by the caller.
    pub fn render(&self, jobs_by_state: &[(&str, i64)], queue_depth: i64) -> String {
        let mut out = String::new();
        let Ok(m) = self.inner.lock() else {
            return out;
        };
        out.push_str("# HELP aorta_ssm_http_requests_total HTTP requests answered.\n");
        out.push_str("# TYPE aorta_ssm_http_requests_total counter\n");
        for ((method, route, status), n) in &m.requests {
            let _ = writeln!(
                out,
                "aorta_ssm_http_requests_total{{method=\"{}\",route=\"{}\",status=\"{status}\"}} {n}",
                esc(method),
                esc(route)
            );
        }
        out.push_str("# HELP aorta_ssm_http_request_duration_seconds Request latency.\n");
        out.push_str("# TYPE aorta_ssm_http_request_duration_seconds histogram\n");
        for (route, h) in &m.latency {
            h.render(
                &mut out,
                "aorta_ssm_http_request_duration_seconds",
                &format!("route=\"{}\"", esc(route)),
            );
        }
        out.push_str("# HELP aorta_ssm_job_duration_seconds Seconds per job run.\n");
        out.push_str("# TYPE aorta_ssm_job_duration_seconds histogram\n");
        for ((kind, outcome), h) in &m.jobs {
            h.render(
                &mut out,
                "aorta_ssm_job_duration_seconds",
                &format!("kind=\"{}\",outcome=\"{}\"", esc(kind), esc(outcome)),
            );
        }
        out.push_str("# HELP aorta_ssm_jobs Jobs by state.\n");
        out.push_str("# TYPE aorta_ssm_jobs gauge\n");
        for (state, n) in jobs_by_state {
            let _ = writeln!(out, "aorta_ssm_jobs{{state=\"{}\"}} {n}", esc(state));
        }
        out.push_str("# HELP aorta_ssm_queue_depth Jobs waiting to be claimed.\n");
        out.push_str("# TYPE aorta_ssm_queue_depth gauge\n");
        let _ = writeln!(out, "aorta_ssm_queue_depth {queue_depth}");
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_buckets_are_cumulative() {
        let m = Metrics::new();
        m.observe_request("GET", "/health", 200, 0.0005);
        m.observe_request("GET", "/health", 200, 0.2);
        m.observe_request("GET", "/health", 503, 100.0);
        let text = m.render(&[("queued", 2)], 2);
        assert!(text.contains(
            "aorta_ssm_http_requests_total{method=\"GET\",route=\"/health\",status=\"200\"} 2"
        ));
        assert!(text.contains("route=\"/health\",le=\"0.001\"} 1"));
        assert!(text.contains("route=\"/health\",le=\"0.25\"} 2"));
        assert!(text.contains("route=\"/health\",le=\"+Inf\"} 3"));
        assert!(
            text.contains("aorta_ssm_http_request_duration_seconds_count{route=\"/health\"} 3")
        );
        assert!(text.contains("aorta_ssm_jobs{state=\"queued\"} 2"));
        assert!(text.contains("aorta_ssm_queue_depth 2"));
    }

    #[test]
    fn label_values_are_escaped() {
        assert_eq!(esc("a\"b\\c"), "a\\\"b\\\\c");
    }
}
