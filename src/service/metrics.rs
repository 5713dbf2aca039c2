//! Prometheus metrics: names, buckets and the recording helpers every part of the service uses,
//! in one place so that names stay consistent (`focusreg_*`, base units, `_total` counters).
//!
//! | metric | type | labels |
//! |---|---|---|
//! | `focusreg_requests_total` | counter | `rpc`, `code` |
//! | `focusreg_request_duration_seconds` | histogram | `rpc`, `code` |
//! | `focusreg_stage_duration_seconds` | histogram | `stage` (queue, preprocess, focus, match, refine) |
//! | `focusreg_queue_wait_seconds` | histogram | `queue` (scene, match) |
//! | `focusreg_batch_size` | histogram | `queue` |
//! | `focusreg_batch_points` | histogram | `queue` |
//! | `focusreg_queue_depth` | gauge | `queue` |
//! | `focusreg_dropped_total` | counter | `queue`, `reason` (cancelled, deadline, panic) |
//! | `focusreg_errors_total` | counter | `kind` |
//! | `focusreg_inflight_requests` | gauge | |
//! | `focusreg_models` | gauge | `state` (pending, ready, failed) |
//! | `focusreg_process_resident_memory_bytes` | gauge | |
//! | `focusreg_instances_returned` | histogram | |

use std::sync::OnceLock;
use std::time::Duration;

use metrics::{counter, gauge, histogram};
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};

static HANDLE: OnceLock<PrometheusHandle> = OnceLock::new();

/// Installs the process-wide recorder (once) and returns the handle that renders it.
pub fn install() -> PrometheusHandle {
    HANDLE
        .get_or_init(|| {
            // Seconds: 1 ms .. ~65 s in factors of 1.5; sizes: powers of two.
            let seconds: Vec<f64> = (0..28).map(|k| 1e-3 * 1.5f64.powi(k)).collect();
            let sizes: Vec<f64> = (0..11).map(|k| 2f64.powi(k)).collect();
            let points: Vec<f64> = (8..24).map(|k| 2f64.powi(k)).collect();
            let instances: Vec<f64> = [0.0, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0].to_vec();
            PrometheusBuilder::new()
                .set_buckets_for_metric(Matcher::Suffix("_seconds".into()), &seconds)
                .and_then(|b| b.set_buckets_for_metric(Matcher::Full("focusreg_batch_size".into()), &sizes))
                .and_then(|b| {
                    b.set_buckets_for_metric(Matcher::Full("focusreg_batch_points".into()), &points)
                })
                .and_then(|b| {
                    b.set_buckets_for_metric(Matcher::Full("focusreg_instances_returned".into()), &instances)
                })
                .expect("non-empty buckets")
                .install_recorder()
                .expect("the metrics recorder is installed once per process")
        })
        .clone()
}

/// Renders the current values in the Prometheus text format, refreshing the gauges that are
/// sampled rather than updated (memory).
pub fn render() -> String {
    let handle = install();
    if let Some(rss) = resident_memory_bytes() {
        gauge!("focusreg_process_resident_memory_bytes").set(rss as f64);
    }
    handle.run_upkeep();
    handle.render()
}

/// Resident set size from /proc (Linux); `None` elsewhere.
pub fn resident_memory_bytes() -> Option<u64> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * 4096)
}

/// Pre-registers every series at zero so dashboards and scrapes see them before traffic.
pub fn register_all() {
    for q in ["scene", "match"] {
        gauge!("focusreg_queue_depth", "queue" => q).set(0.0);
        for r in ["cancelled", "deadline", "panic"] {
            counter!("focusreg_dropped_total", "queue" => q, "reason" => r).absolute(0);
        }
    }
    gauge!("focusreg_inflight_requests").set(0.0);
    for s in ["pending", "ready", "failed"] {
        gauge!("focusreg_models", "state" => s).set(0.0);
    }
}

pub fn request(rpc: &'static str, code: &'static str, elapsed: Duration) {
    counter!("focusreg_requests_total", "rpc" => rpc, "code" => code).increment(1);
    histogram!("focusreg_request_duration_seconds", "rpc" => rpc, "code" => code)
        .record(elapsed.as_secs_f64());
}

pub fn error(kind: &'static str) {
    counter!("focusreg_errors_total", "kind" => kind).increment(1);
}

pub fn stage(stage: &'static str, ms: f64) {
    histogram!("focusreg_stage_duration_seconds", "stage" => stage).record(ms / 1e3);
}

pub fn instances_returned(n: usize) {
    histogram!("focusreg_instances_returned").record(n as f64);
}

pub fn inflight(n: usize) {
    gauge!("focusreg_inflight_requests").set(n as f64);
}

pub fn models(state: &'static str, n: usize) {
    gauge!("focusreg_models", "state" => state).set(n as f64);
}

pub fn queue_depth(queue: &'static str, depth: usize) {
    gauge!("focusreg_queue_depth", "queue" => queue).set(depth as f64);
}

pub fn queue_wait(queue: &'static str, wait: Duration) {
    histogram!("focusreg_queue_wait_seconds", "queue" => queue).record(wait.as_secs_f64());
}

pub fn batch(queue: &'static str, size: usize, points: usize) {
    histogram!("focusreg_batch_size", "queue" => queue).record(size as f64);
    histogram!("focusreg_batch_points", "queue" => queue).record(points as f64);
}

pub fn dropped(queue: &'static str, reason: &'static str) {
    counter!("focusreg_dropped_total", "queue" => queue, "reason" => reason).increment(1);
}
