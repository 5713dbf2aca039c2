//! `focusreg load`: a bounded gRPC load generator against a running server.
//!
//! Closed loop: C clients each send their next request when the last one answered, for each
//! C of `--concurrency`. Open loop (`--rate R,...`): requests are issued on a fixed schedule
//! whatever the answers, and each latency is measured from its *scheduled* send time, so a
//! stalled server cannot hide its stall (no coordinated omission). Every run is bounded by
//! `--requests` and `--duration-s` per level. Reports throughput, latency percentiles (HDR
//! histograms, [`focusreg::stats`]), error and overload rates, the service overhead (client
//! latency minus the server's compute stages) and, from two /metrics scrapes around the level,
//! the server's CPU seconds per request and the throughput that puts as a ceiling on its cores
//! (`cores / CPU-seconds per request`), and how close the level came to it. `--csv` writes one
//! row per level, `--plot` a PNG of it, `--rss-csv` the server's resident memory over time.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args as ClapArgs;
use focusreg::cloud::{ReadOptions, read_cloud};
use focusreg::service::proto::registration_service_client::RegistrationServiceClient;
use focusreg::service::proto::{self, register_request};
use focusreg::service::scene_input::pack_xyz_f32;
use focusreg::stats::Timings;
use tokio::sync::Mutex;
use tonic::transport::Channel;

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// gRPC address of the server.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    server: String,
    /// HTTP address of the same server, for reading its CPU time and memory from /metrics.
    #[arg(long, default_value = "http://127.0.0.1:8080")]
    http: String,
    /// Model id to register against (upload it first).
    #[arg(long)]
    model: String,
    /// Scene files, sent in turn (packed float32 xyz).
    #[arg(long, num_args = 1..)]
    scenes: Vec<PathBuf>,
    /// A bench set (`SET/scenes/<scene>/scene.ply`): its scenes of `--object` are sent.
    #[arg(long, requires = "object")]
    set: Option<PathBuf>,
    /// With `--set`: the object whose scenes (`<object>_*`) are sent.
    #[arg(long)]
    object: Option<String>,
    /// Closed-loop client counts to sweep.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16")]
    concurrency: Vec<usize>,
    /// Open loop instead: requests issued per second, one level per rate.
    #[arg(long, value_delimiter = ',')]
    rate: Vec<f64>,
    /// Requests per level (the bound on work).
    #[arg(long, default_value_t = 40)]
    requests: usize,
    /// Wall-clock bound per level, seconds.
    #[arg(long, default_value_t = 120)]
    duration_s: u64,
    /// Per-request deadline, milliseconds.
    #[arg(long, default_value_t = 30_000)]
    timeout_ms: u64,
    /// Write one CSV row per level here.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Write a PNG of throughput and latency against concurrency (or rate) here.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Sample the server's resident memory from /metrics every `--rss-every-s` into this CSV.
    #[arg(long)]
    rss_csv: Option<PathBuf>,
    #[arg(long, default_value_t = 10.0)]
    rss_every_s: f64,
}

#[derive(Debug, Default, Clone)]
struct Sample {
    latency_ms: f64,
    compute_ms: f64,
    queue_ms: f64,
    ok: bool,
    overloaded: bool,
}

/// One level's results.
#[derive(Debug, Clone)]
pub struct LevelReport {
    pub label: String,
    pub clients: Option<usize>,
    pub rate: Option<f64>,
    pub sent: usize,
    pub ok: usize,
    pub overloaded: usize,
    pub errors: usize,
    pub wall_s: f64,
    pub throughput: f64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub overhead_p50: f64,
    pub queue_p50: f64,
    /// The server's CPU seconds per answered request over the level.
    pub cpu_s_per_request: f64,
    /// Requests per second the server's cores allow at that cost.
    pub cpu_ceiling_rps: f64,
}

async fn one(
    client: &mut RegistrationServiceClient<Channel>,
    model: &str,
    scene: &bytes::Bytes,
    timeout: Duration,
    start: Instant,
) -> Sample {
    let mut req = tonic::Request::new(proto::RegisterRequest {
        model_id: model.to_string(),
        model_ids: Vec::new(),
        scene: Some(register_request::Scene::XyzF32(scene.clone())),
        options: None,
    });
    req.set_timeout(timeout);
    let r = client.register(req).await;
    // From `start`: the scheduled send time in the open loop, the send itself in the closed.
    let latency_ms = start.elapsed().as_secs_f64() * 1e3;
    match r {
        Ok(resp) => {
            let tm = resp.into_inner().timing.unwrap_or_default();
            Sample {
                latency_ms,
                compute_ms: tm.preprocess_ms + tm.focus_ms + tm.match_ms + tm.refine_ms,
                queue_ms: tm.queue_ms,
                ok: true,
                overloaded: false,
            }
        }
        Err(s) => {
            Sample { latency_ms, overloaded: s.code() == tonic::Code::ResourceExhausted, ..Sample::default() }
        }
    }
}

/// What a /metrics scrape says about the server process.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ProcessScrape {
    pub cpu_seconds: f64,
    pub cores: f64,
    pub resident_bytes: f64,
}

/// The process figures of a Prometheus text scrape (parsed with `prometheus-parse`).
pub fn parse_process(text: &str) -> anyhow::Result<ProcessScrape> {
    let scrape = prometheus_parse::Scrape::parse(text.lines().map(|l| Ok(l.to_string())))
        .context("the /metrics text does not parse")?;
    let value = |name: &str| {
        scrape.samples.iter().find(|s| s.metric == name).map(|s| match s.value {
            prometheus_parse::Value::Gauge(v)
            | prometheus_parse::Value::Counter(v)
            | prometheus_parse::Value::Untyped(v) => v,
            _ => f64::NAN,
        })
    };
    Ok(ProcessScrape {
        cpu_seconds: value("focusreg_process_cpu_seconds").unwrap_or(f64::NAN),
        cores: value("focusreg_cpu_cores").unwrap_or(f64::NAN),
        resident_bytes: value("focusreg_process_resident_memory_bytes").unwrap_or(f64::NAN),
    })
}

/// `GET /metrics` of the server (a blocking HTTP client on the blocking pool).
async fn scrape(http: &str) -> Option<ProcessScrape> {
    let url = format!("{}/metrics", http.trim_end_matches('/'));
    let text = tokio::task::spawn_blocking(move || -> anyhow::Result<String> {
        Ok(ureq::get(&url).call()?.body_mut().read_to_string()?)
    })
    .await
    .ok()?
    .inspect_err(|e| eprintln!("warning: scraping /metrics: {e:#}"))
    .ok()?;
    parse_process(&text).inspect_err(|e| eprintln!("warning: {e:#}")).ok()
}

fn report(
    label: String,
    (clients, rate): (Option<usize>, Option<f64>),
    samples: Vec<Sample>,
    wall_s: f64,
    scrapes: Option<(ProcessScrape, ProcessScrape)>,
) -> LevelReport {
    let ok: Vec<&Sample> = samples.iter().filter(|s| s.ok).collect();
    let lat: Timings = ok.iter().map(|s| s.latency_ms).collect();
    // Overhead can be a little below zero (clocks of client and server differ): clamped.
    let over: Timings = ok.iter().map(|s| (s.latency_ms - s.compute_ms - s.queue_ms).max(0.0)).collect();
    let queue: Timings = ok.iter().map(|s| s.queue_ms).collect();
    let cpu_s_per_request = scrapes
        .filter(|_| !ok.is_empty())
        .map_or(f64::NAN, |(b, a)| (a.cpu_seconds - b.cpu_seconds) / ok.len() as f64);
    let cores = scrapes.map_or(f64::NAN, |(_, a)| a.cores);
    LevelReport {
        label,
        clients,
        rate,
        sent: samples.len(),
        ok: ok.len(),
        overloaded: samples.iter().filter(|s| s.overloaded).count(),
        errors: samples.iter().filter(|s| !s.ok && !s.overloaded).count(),
        wall_s,
        throughput: ok.len() as f64 / wall_s,
        p50: lat.quantile_ms(0.5),
        p90: lat.quantile_ms(0.9),
        p99: lat.quantile_ms(0.99),
        overhead_p50: over.quantile_ms(0.5),
        queue_p50: queue.quantile_ms(0.5),
        cpu_s_per_request,
        cpu_ceiling_rps: cores / cpu_s_per_request,
    }
}

/// The scene files: `--scenes`, and with `--set`/`--object` that set's scenes of the object.
fn scene_paths(args: &Args) -> anyhow::Result<Vec<PathBuf>> {
    let mut paths = args.scenes.clone();
    if let (Some(set), Some(object)) = (&args.set, &args.object) {
        let dir = set.join("scenes");
        let mut found: Vec<PathBuf> = std::fs::read_dir(&dir)
            .with_context(|| format!("reading {}", dir.display()))?
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().starts_with(&format!("{object}_")))
            .map(|e| e.path().join("scene.ply"))
            .filter(|p| p.is_file())
            .collect();
        found.sort();
        anyhow::ensure!(!found.is_empty(), "no scenes of {object} in {}", dir.display());
        paths.extend(found);
    }
    anyhow::ensure!(!paths.is_empty(), "no scenes: give --scenes or --set and --object");
    Ok(paths)
}

/// Resident memory samples (seconds since start, bytes) until `stop`.
async fn sample_rss(
    http: String,
    every: Duration,
    stop: Arc<std::sync::atomic::AtomicBool>,
) -> Vec<(f64, f64)> {
    let t0 = Instant::now();
    let mut out = Vec::new();
    let mut tick = tokio::time::interval(every);
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        tick.tick().await;
        if let Some(p) = scrape(&http).await
            && p.resident_bytes.is_finite()
        {
            out.push((t0.elapsed().as_secs_f64(), p.resident_bytes));
        }
    }
    out
}

/// One level: closed loop with `clients`, or open loop at `rate`.
async fn level(
    args: &Args,
    client: &RegistrationServiceClient<Channel>,
    scenes: &Arc<Vec<bytes::Bytes>>,
    (clients, rate): (Option<usize>, Option<f64>),
) -> LevelReport {
    let timeout = Duration::from_millis(args.timeout_ms);
    let bound = Duration::from_secs(args.duration_s);
    let label = match (clients, rate) {
        (Some(c), _) => format!("{c} clients"),
        (None, r) => format!("rate {}/s", r.unwrap_or_default()),
    };
    let before = scrape(&args.http).await;
    let t0 = Instant::now();
    let samples = Arc::new(Mutex::new(Vec::new()));
    let mut tasks = Vec::new();
    match (clients, rate) {
        (Some(c), _) => {
            let next = Arc::new(std::sync::atomic::AtomicUsize::new(0));
            for _ in 0..c {
                let (mut cl, sc, sm, nx, model) = (
                    client.clone(),
                    Arc::clone(scenes),
                    Arc::clone(&samples),
                    Arc::clone(&next),
                    args.model.clone(),
                );
                let n = args.requests;
                tasks.push(tokio::spawn(async move {
                    loop {
                        let k = nx.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if k >= n || t0.elapsed() > bound {
                            break;
                        }
                        let s = one(&mut cl, &model, &sc[k % sc.len()], timeout, Instant::now()).await;
                        sm.lock().await.push(s);
                    }
                }));
            }
        }
        (None, r) => {
            let period = Duration::from_secs_f64(1.0 / r.unwrap_or(1.0).max(1e-3));
            for k in 0..args.requests {
                // The k-th request is due at t0 + k * period, whether or not earlier ones
                // have been answered; its latency counts from then.
                let due = t0 + period * k as u32;
                if due - t0 > bound {
                    break;
                }
                tokio::time::sleep_until(due.into()).await;
                let (mut cl, sc, sm, model) =
                    (client.clone(), Arc::clone(scenes), Arc::clone(&samples), args.model.clone());
                tasks.push(tokio::spawn(async move {
                    let s = one(&mut cl, &model, &sc[k % sc.len()], timeout, due).await;
                    sm.lock().await.push(s);
                }));
            }
        }
    }
    for t in tasks {
        let _ = t.await;
    }
    let wall = t0.elapsed().as_secs_f64();
    let after = scrape(&args.http).await;
    let samples = std::mem::take(&mut *samples.lock().await);
    report(label, (clients, rate), samples, wall, before.zip(after))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let scenes: Vec<bytes::Bytes> = scene_paths(&args)?
        .iter()
        .map(|p| {
            read_cloud(p, &ReadOptions::default())
                .map(|c| bytes::Bytes::from(pack_xyz_f32(&c.points)))
                .with_context(|| format!("reading {}", p.display()))
        })
        .collect::<anyhow::Result<_>>()?;
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let (reports, rss) = rt.block_on(async {
        let channel = Channel::from_shared(args.server.clone())?.connect().await.context("connecting")?;
        let client = RegistrationServiceClient::new(channel)
            .max_decoding_message_size(256 << 20)
            .max_encoding_message_size(256 << 20);
        let scenes = Arc::new(scenes);
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let rss_task = args.rss_csv.is_some().then(|| {
            let every = Duration::from_secs_f64(args.rss_every_s.max(0.1));
            tokio::spawn(sample_rss(args.http.clone(), every, Arc::clone(&stop)))
        });
        let levels: Vec<(Option<usize>, Option<f64>)> = if args.rate.is_empty() {
            args.concurrency.iter().map(|&c| (Some(c), None)).collect()
        } else {
            args.rate.iter().map(|&r| (None, Some(r))).collect()
        };
        let mut reports = Vec::new();
        for l in levels {
            let r = level(&args, &client, &scenes, l).await;
            print_row(&r);
            reports.push(r);
        }
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let rss = match rss_task {
            Some(t) => t.await.unwrap_or_default(),
            None => Vec::new(),
        };
        anyhow::Ok((reports, rss))
    })?;
    if let Some(p) = &args.csv {
        std::fs::write(p, csv(&reports)).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(p) = &args.plot {
        let csv_path = std::env::temp_dir().join(format!("focusreg-load-{}.csv", std::process::id()));
        let path = match &args.csv {
            Some(c) => c.clone(),
            None => {
                std::fs::write(&csv_path, csv(&reports))?;
                csv_path.clone()
            }
        };
        let series = super::load_plot::read_series(&path)?;
        let _ = std::fs::remove_file(&csv_path);
        super::load_plot::plot(&[series], p)?;
    }
    if let Some(p) = &args.rss_csv {
        let mut out = String::from("t_s,rss_bytes\n");
        for (t, v) in &rss {
            out += &format!("{t:.1},{v:.0}\n");
        }
        std::fs::write(p, out).with_context(|| format!("writing {}", p.display()))?;
        if let Some(g) = rss_growth(&rss) {
            println!("resident memory: {} samples, growth after warm-up {:+.1}%", rss.len(), g * 100.0);
        }
    }
    let lost: usize = reports.iter().map(|r| r.sent - r.ok).sum();
    println!("lost requests (sent, not answered OK): {lost}");
    Ok(())
}

/// Growth of resident memory from the end of warm-up (the first fifth of the samples) to the
/// end: last-fifth median over first-after-warm-up-fifth median, minus one.
pub fn rss_growth(samples: &[(f64, f64)]) -> Option<f64> {
    if samples.len() < 10 {
        return None;
    }
    let n = samples.len() / 5;
    let median = |s: &[(f64, f64)]| {
        let mut v: Vec<f64> = s.iter().map(|x| x.1).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let base = median(&samples[n..2 * n]);
    Some(median(&samples[samples.len() - n..]) / base - 1.0)
}

/// The CSV the plot and BENCHMARKS.md read.
fn csv(reports: &[LevelReport]) -> String {
    let mut out = String::from(
        "mode,clients,rate_rps,sent,ok,overloaded,errors,wall_s,throughput_rps,p50_ms,p90_ms,p99_ms,error_rate,overload_rate,overhead_p50_ms,queue_p50_ms,cpu_s_per_request,cpu_ceiling_rps,ceiling_share\n",
    );
    for r in reports {
        let sent = r.sent.max(1) as f64;
        out += &format!(
            "{},{},{},{},{},{},{},{:.3},{:.3},{:.1},{:.1},{:.1},{:.4},{:.4},{:.2},{:.1},{:.4},{:.3},{:.3}\n",
            if r.clients.is_some() { "closed" } else { "open" },
            r.clients.map(|c| c.to_string()).unwrap_or_default(),
            r.rate.map(|c| c.to_string()).unwrap_or_default(),
            r.sent,
            r.ok,
            r.overloaded,
            r.errors,
            r.wall_s,
            r.throughput,
            r.p50,
            r.p90,
            r.p99,
            r.errors as f64 / sent,
            r.overloaded as f64 / sent,
            r.overhead_p50,
            r.queue_p50,
            r.cpu_s_per_request,
            r.cpu_ceiling_rps,
            r.throughput / r.cpu_ceiling_rps,
        );
    }
    out
}

fn print_row(r: &LevelReport) {
    println!(
        "{:>12}: {:>4} sent, {:>4} ok, {:>3} overloaded, {:>3} errors | {:6.2} req/s | p50 {:7.0} p90 {:7.0} p99 {:7.0} ms | overhead p50 {:5.2} ms | queue p50 {:6.0} ms | {:.3} CPU-s/request, ceiling {:.2} req/s, {:.0}% of it",
        r.label,
        r.sent,
        r.ok,
        r.overloaded,
        r.errors,
        r.throughput,
        r.p50,
        r.p90,
        r.p99,
        r.overhead_p50,
        r.queue_p50,
        r.cpu_s_per_request,
        r.cpu_ceiling_rps,
        100.0 * r.throughput / r.cpu_ceiling_rps
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_process_figures_are_read_from_a_scrape() {
        let text = "# HELP focusreg_process_cpu_seconds User and system CPU time.
# TYPE focusreg_process_cpu_seconds gauge
focusreg_process_cpu_seconds 12.5
# HELP focusreg_cpu_cores Cores available to the process.
# TYPE focusreg_cpu_cores gauge
focusreg_cpu_cores 2
# TYPE focusreg_requests_total counter
focusreg_requests_total{rpc=\"Register\",code=\"ok\"} 7
focusreg_process_resident_memory_bytes 123456789
";
        let p = parse_process(text).unwrap();
        assert_eq!((p.cpu_seconds, p.cores, p.resident_bytes), (12.5, 2.0, 123456789.0));
        // The ceiling: 2 cores at 0.5 CPU-s per request allow 4 requests per second.
        let before = ProcessScrape { cpu_seconds: 10.0, ..p };
        let samples = vec![Sample { latency_ms: 100.0, ok: true, ..Sample::default() }; 5];
        let r = report("x".into(), (Some(1), None), samples, 2.0, Some((before, p)));
        assert_eq!(r.cpu_s_per_request, 0.5);
        assert_eq!(r.cpu_ceiling_rps, 4.0);
        assert!((r.p50 - 100.0).abs() < 0.1);
    }

    #[test]
    fn rss_growth_compares_after_warm_up_with_the_end() {
        let flat: Vec<(f64, f64)> =
            (0..50).map(|k| (k as f64, if k < 10 { 50.0 + k as f64 } else { 100.0 })).collect();
        assert_eq!(rss_growth(&flat), Some(0.0));
        let leak: Vec<(f64, f64)> = (0..50).map(|k| (k as f64, 100.0 + k as f64)).collect();
        let g = rss_growth(&leak).unwrap();
        assert!((g - (145.0 / 115.0 - 1.0)).abs() < 1e-12, "{g}");
        assert_eq!(rss_growth(&leak[..5]), None);
    }
}
