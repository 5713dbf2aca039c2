//! `focusreg load`: a bounded gRPC load generator against a running server.
//!
//! Closed loop: C clients each send their next request when the last one answered, for each
//! C of `--concurrency`. Open loop (`--rate R,...`): requests are issued on a fixed schedule
//! whatever the answers, and each latency is measured from its *scheduled* send time, so a
//! stalled server cannot hide its stall (no coordinated omission). Every run is bounded by
//! `--requests` and `--duration-s` per level. Reports throughput, latency percentiles, error
//! and overload rates, the service overhead (client latency minus the server's compute
//! stages) and, from /metrics, the server's batch-size histogram over the level (a delta of
//! two scrapes); `--csv` writes one row per level, `--plot` a PNG of it, `--rss-csv` the
//! server's resident memory over time (for soaks).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args as ClapArgs;
use focusreg::cloud::{ReadOptions, read_cloud};
use focusreg::service::proto::registration_service_client::RegistrationServiceClient;
use focusreg::service::proto::{self, register_request};
use focusreg::service::scene_input::pack_xyz_f32;
use tokio::sync::Mutex;
use tonic::transport::Channel;

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// gRPC address of the server.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    server: String,
    /// HTTP address of the same server, for reading batch sizes from /metrics.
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
    pub mean_batch: Option<(f64, f64)>,
    /// Batches per size bucket (`le` bound, count) over the level, for the scene and match queues.
    pub batch_hist: Option<[Vec<(f64, f64)>; 2]>,
}

fn pct(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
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

/// What a /metrics scrape says about batching: per queue (scene, match), the cumulative
/// `focusreg_batch_size` buckets, count and sum.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BatchScrape {
    pub buckets: [Vec<(f64, f64)>; 2],
    pub count: [f64; 2],
    pub sum: [f64; 2],
}

const QUEUES: [&str; 2] = ["scene", "match"];

/// Parses the batch-size histogram out of the Prometheus text format.
pub fn parse_batch_scrape(text: &str) -> BatchScrape {
    let mut out = BatchScrape::default();
    for line in text.lines() {
        let Some((series, value)) = line.rsplit_once(' ') else { continue };
        let Ok(value) = value.trim().parse::<f64>() else { continue };
        for (k, q) in QUEUES.iter().enumerate() {
            let queue = format!("queue=\"{q}\"");
            if series == format!("focusreg_batch_size_count{{{queue}}}") {
                out.count[k] = value;
            } else if series == format!("focusreg_batch_size_sum{{{queue}}}") {
                out.sum[k] = value;
            } else if let Some(labels) = series.strip_prefix("focusreg_batch_size_bucket{")
                && labels.split(',').any(|l| l == queue)
                && let Some(le) = labels.split(',').find_map(|l| l.strip_prefix("le=\""))
            {
                let le = le.trim_end_matches(['}', '"']);
                let le = if le == "+Inf" { f64::INFINITY } else { le.parse().unwrap_or(f64::NAN) };
                out.buckets[k].push((le, value));
            }
        }
    }
    out
}

impl BatchScrape {
    /// Mean batch size per queue between two scrapes.
    fn mean_since(&self, before: &BatchScrape) -> (f64, f64) {
        let mean = |k: usize| {
            let n = self.count[k] - before.count[k];
            if n > 0.0 { (self.sum[k] - before.sum[k]) / n } else { f64::NAN }
        };
        (mean(0), mean(1))
    }

    /// Batches per bucket (not cumulative) between two scrapes, empty buckets left out.
    pub fn histogram_since(&self, before: &BatchScrape) -> [Vec<(f64, f64)>; 2] {
        std::array::from_fn(|k| {
            let old = |le: f64| before.buckets[k].iter().find(|b| b.0 == le).map_or(0.0, |b| b.1);
            let mut prev = 0.0;
            let mut out = Vec::new();
            for &(le, cum) in &self.buckets[k] {
                let cum = cum - old(le);
                if cum - prev > 0.0 {
                    out.push((le, cum - prev));
                }
                prev = cum;
            }
            out
        })
    }
}

/// `le:count` pairs, e.g. `1:3 2:10 8:4` (batches of size 1; 2; 5-8).
fn hist_text(h: &[(f64, f64)]) -> String {
    h.iter().map(|(le, n)| format!("{le}:{n}")).collect::<Vec<_>>().join(" ")
}

async fn scrape(http: &str) -> Option<String> {
    http_get(&format!("{}/metrics", http.trim_end_matches('/'))).await.ok()
}

/// A minimal HTTP/1.1 GET (the metrics endpoint only; no TLS, no redirects).
async fn http_get(url: &str) -> anyhow::Result<String> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let rest = url.strip_prefix("http://").context("only http:// URLs")?;
    let (host, path) = rest.split_once('/').map_or((rest, "/".to_string()), |(h, p)| (h, format!("/{p}")));
    let mut s = tokio::net::TcpStream::connect(host).await?;
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n").as_bytes())
        .await?;
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await?;
    let text = String::from_utf8_lossy(&buf).into_owned();
    let body = text.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or_default();
    // Chunked transfer encoding: the numbers we look for sit inside the chunks unchanged,
    // apart from chunk-size lines, which never start with "focusreg_".
    Ok(body)
}

fn report(
    label: String,
    (clients, rate): (Option<usize>, Option<f64>),
    samples: Vec<Sample>,
    wall_s: f64,
    scrapes: Option<(BatchScrape, BatchScrape)>,
) -> LevelReport {
    let ok: Vec<&Sample> = samples.iter().filter(|s| s.ok).collect();
    let mut lat: Vec<f64> = ok.iter().map(|s| s.latency_ms).collect();
    let mut over: Vec<f64> = ok.iter().map(|s| s.latency_ms - s.compute_ms - s.queue_ms).collect();
    let mut queue: Vec<f64> = ok.iter().map(|s| s.queue_ms).collect();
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
        p50: pct(&mut lat, 0.5),
        p90: pct(&mut lat, 0.9),
        p99: pct(&mut lat, 0.99),
        overhead_p50: pct(&mut over, 0.5),
        queue_p50: pct(&mut queue, 0.5),
        mean_batch: scrapes.as_ref().map(|(b, a)| a.mean_since(b)),
        batch_hist: scrapes.as_ref().map(|(b, a)| a.histogram_since(b)),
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
        if let Some(text) = scrape(&http).await
            && let Some(v) =
                text.lines().find_map(|l| l.strip_prefix("focusreg_process_resident_memory_bytes "))
            && let Ok(v) = v.trim().parse::<f64>()
        {
            out.push((t0.elapsed().as_secs_f64(), v));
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
    let before = scrape(&args.http).await.map(|t| parse_batch_scrape(&t));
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
    let after = scrape(&args.http).await.map(|t| parse_batch_scrape(&t));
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
        "mode,clients,rate_rps,sent,ok,overloaded,errors,wall_s,throughput_rps,p50_ms,p90_ms,p99_ms,error_rate,overload_rate,overhead_p50_ms,queue_p50_ms,mean_batch_scene,mean_batch_match,batch_hist_scene,batch_hist_match\n",
    );
    for r in reports {
        let (bs, bm) = r.mean_batch.unwrap_or((f64::NAN, f64::NAN));
        let (hs, hm) = r
            .batch_hist
            .as_ref()
            .map_or((String::new(), String::new()), |h| (hist_text(&h[0]), hist_text(&h[1])));
        let sent = r.sent.max(1) as f64;
        out += &format!(
            "{},{},{},{},{},{},{},{:.3},{:.3},{:.1},{:.1},{:.1},{:.4},{:.4},{:.2},{:.1},{:.2},{:.2},{},{}\n",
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
            bs,
            bm,
            hs,
            hm
        );
    }
    out
}

fn print_row(r: &LevelReport) {
    let (bs, bm) = r.mean_batch.unwrap_or((f64::NAN, f64::NAN));
    println!(
        "{:>12}: {:>4} sent, {:>4} ok, {:>3} overloaded, {:>3} errors | {:6.2} req/s | p50 {:7.0} p90 {:7.0} p99 {:7.0} ms | overhead p50 {:5.2} ms | queue p50 {:6.0} ms | mean batch scene {:.2} match {:.2}",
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
        bs,
        bm
    );
    if let Some(h) = &r.batch_hist {
        println!(
            "{:>12}  batch sizes (le:count) scene [{}] match [{}]",
            "",
            hist_text(&h[0]),
            hist_text(&h[1])
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SCRAPE: &str = "# TYPE focusreg_batch_size histogram
focusreg_batch_size_bucket{queue=\"match\",le=\"1\"} 2
focusreg_batch_size_bucket{queue=\"match\",le=\"2\"} 5
focusreg_batch_size_bucket{queue=\"match\",le=\"4\"} 5
focusreg_batch_size_bucket{queue=\"match\",le=\"+Inf\"} 9
focusreg_batch_size_sum{queue=\"match\"} 40
focusreg_batch_size_count{queue=\"match\"} 9
focusreg_batch_size_bucket{queue=\"scene\",le=\"1\"} 3
focusreg_batch_size_bucket{queue=\"scene\",le=\"+Inf\"} 3
focusreg_batch_size_sum{queue=\"scene\"} 3
focusreg_batch_size_count{queue=\"scene\"} 3
";

    #[test]
    fn batch_histogram_is_the_difference_of_two_scrapes() {
        let before = parse_batch_scrape(SCRAPE);
        assert_eq!(before.count, [3.0, 9.0]);
        assert_eq!(before.buckets[1].len(), 4);
        let after = parse_batch_scrape(
            &SCRAPE
                .replace("le=\"1\"} 2", "le=\"1\"} 3")
                .replace("le=\"2\"} 5", "le=\"2\"} 6")
                .replace("le=\"4\"} 5", "le=\"4\"} 6")
                .replace("le=\"+Inf\"} 9", "le=\"+Inf\"} 12")
                .replace("sum{queue=\"match\"} 40", "sum{queue=\"match\"} 60")
                .replace("count{queue=\"match\"} 9", "count{queue=\"match\"} 12"),
        );
        // Cumulative deltas 1, 1, 1, 3: one batch of size 1 and two above 4.
        let h = after.histogram_since(&before);
        assert_eq!(h[1], vec![(1.0, 1.0), (f64::INFINITY, 2.0)]);
        assert!(h[0].is_empty());
        let (scene, matching) = after.mean_since(&before);
        assert!(scene.is_nan());
        assert!((matching - 20.0 / 3.0).abs() < 1e-12);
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
