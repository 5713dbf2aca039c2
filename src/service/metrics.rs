//! Prometheus metrics: names, buckets and the recording helpers every part of the service uses,
//! in one place so that names stay consistent (`focusreg_*`, base units, `_total` counters).
//!
//! | metric | type | labels |
//! |---|---|---|
//! | `focusreg_requests_total` | counter | `rpc`, `code` |
//! | `focusreg_request_duration_seconds` | histogram | `rpc`, `code` |
//! | `focusreg_stage_duration_seconds` | histogram | `stage` (queue, preprocess, focus, match, refine) |
//! | `focusreg_queue_wait_seconds` | histogram | `queue` (scene, match) |
//! | `focusreg_queue_depth` | gauge | `queue` |
//! | `focusreg_dropped_total` | counter | `queue`, `reason` (cancelled, deadline, panic) |
//! | `focusreg_errors_total` | counter | `kind` |
//! | `focusreg_inflight_requests` | gauge | |
//! | `focusreg_models` | gauge | `state` (pending, ready, failed) |
//! | `focusreg_process_resident_memory_bytes` | gauge | |
//! | `focusreg_instances_returned` | histogram | |
//! | `focusreg_learned_fallbacks_total` | counter | `stage` (focus, match) |
//! | `focusreg_process_cpu_seconds` | gauge | |
//! | `focusreg_cpu_cores` | gauge | |
//!
//! Every family is described ([`describe`]), so scrapers and `promtool check metrics` see a
//! `# HELP` and `# TYPE` for each.

use std::sync::OnceLock;
use std::time::Duration;

use metrics::{Unit, counter, describe_counter, describe_gauge, describe_histogram, gauge, histogram};
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};

static HANDLE: OnceLock<PrometheusHandle> = OnceLock::new();

/// Installs the process-wide recorder (once) and returns the handle that renders it.
pub fn install() -> PrometheusHandle {
    HANDLE
        .get_or_init(|| {
            // Seconds: 1 ms .. ~65 s in factors of 1.5; sizes: powers of two.
            let seconds: Vec<f64> = (0..28).map(|k| 1e-3 * 1.5f64.powi(k)).collect();
            let instances: Vec<f64> = [0.0, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0].to_vec();
            let handle = PrometheusBuilder::new()
                .set_buckets_for_metric(Matcher::Suffix("_seconds".into()), &seconds)
                .and_then(|b| {
                    b.set_buckets_for_metric(Matcher::Full("focusreg_instances_returned".into()), &instances)
                })
                .expect("non-empty buckets")
                .install_recorder()
                .expect("the metrics recorder is installed once per process");
            describe();
            handle
        })
        .clone()
}

/// Renders the current values in the Prometheus text format, refreshing the gauges that are
/// sampled rather than updated (memory).
pub fn render() -> String {
    let handle = install();
    sample_process();
    handle.run_upkeep();
    handle.render()
}

/// The sampled process gauges: memory, CPU time, cores (what the load tool's CPU ceiling is
/// computed from).
fn sample_process() {
    if let Some(rss) = resident_memory_bytes() {
        gauge!("focusreg_process_resident_memory_bytes").set(rss as f64);
    }
    if let Some(cpu) = cpu_seconds() {
        // A gauge: the metrics crate's counters are integers, CPU time is not.
        gauge!("focusreg_process_cpu_seconds").set(cpu);
    }
    gauge!("focusreg_cpu_cores").set(std::thread::available_parallelism().map_or(1, |n| n.get()) as f64);
}

/// User + system CPU time of the process from /proc (Linux); `None` elsewhere.
pub fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name (which may hold spaces) in parentheses.
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let (utime, stime): (f64, f64) = (f.get(11)?.parse().ok()?, f.get(12)?.parse().ok()?);
    // USER_HZ is 100 on every Linux configuration this runs on.
    Some((utime + stime) / 100.0)
}

/// Resident set size from /proc (Linux); `None` elsewhere.
pub fn resident_memory_bytes() -> Option<u64> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * 4096)
}

/// The HELP text and unit of every family.
fn describe() {
    describe_counter!(
        "focusreg_requests_total",
        "Requests answered, by route or RPC and outcome (ok or the error kind)."
    );
    describe_histogram!(
        "focusreg_request_duration_seconds",
        Unit::Seconds,
        "Time to answer a request, by route or RPC and outcome."
    );
    describe_histogram!(
        "focusreg_stage_duration_seconds",
        Unit::Seconds,
        "Wall time of a registration's stages (queue, preprocess, focus, match, refine)."
    );
    describe_histogram!(
        "focusreg_queue_wait_seconds",
        Unit::Seconds,
        "Time a job waited for a worker, by lane."
    );
    describe_gauge!("focusreg_queue_depth", "Jobs waiting for a worker, by lane (scene, match).");
    describe_counter!(
        "focusreg_dropped_total",
        "Jobs dropped before or while running: client gone (cancelled), deadline passed, or a panic."
    );
    describe_counter!("focusreg_errors_total", "Failed requests, by error kind.");
    describe_gauge!("focusreg_inflight_requests", "Requests admitted and not yet answered.");
    describe_gauge!("focusreg_models", "Models in the registry, by status (pending, ready, failed).");
    describe_histogram!("focusreg_instances_returned", "Instances returned per registration.");
    describe_gauge!(
        "focusreg_process_resident_memory_bytes",
        Unit::Bytes,
        "Resident set size of the process."
    );
    describe_gauge!(
        "focusreg_process_cpu_seconds",
        Unit::Seconds,
        "User and system CPU time of the process (the load tool divides it by the requests served)."
    );
    describe_gauge!("focusreg_cpu_cores", "Cores available to the process.");
    describe_counter!(
        "focusreg_learned_fallbacks_total",
        "Items where a learned stage could not run and point pairs took over, by stage."
    );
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
    for stage in ["focus", "match"] {
        counter!("focusreg_learned_fallbacks_total", "stage" => stage).absolute(0);
    }
    sample_process();
}

pub fn request(rpc: &str, code: &'static str, elapsed: Duration) {
    counter!("focusreg_requests_total", "rpc" => rpc.to_string(), "code" => code).increment(1);
    histogram!("focusreg_request_duration_seconds", "rpc" => rpc.to_string(), "code" => code)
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

pub fn dropped(queue: &'static str, reason: &'static str) {
    counter!("focusreg_dropped_total", "queue" => queue, "reason" => reason).increment(1);
}
