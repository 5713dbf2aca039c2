//! `focusreg load`: a bounded gRPC load generator against a running server.
//!
//! Closed loop: C clients each send their next request when the last one answered, for each
//! C of `--concurrency`. Open loop (`--rate R`): requests start at a constant rate whatever the
//! answers, which is what exposes honest tail latency. Every run is bounded by `--requests` and
//! `--duration-s`. Reports throughput, latency percentiles, error and overload rates, the
//! service overhead (client latency minus the server's compute stages) and, from /metrics, the
//! server's batch sizes; `--csv` writes one row per level.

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
    #[arg(long, required = true, num_args = 1..)]
    scenes: Vec<PathBuf>,
    /// Closed-loop client counts to sweep.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8")]
    concurrency: Vec<usize>,
    /// Open loop instead: requests started per second.
    #[arg(long)]
    rate: Option<f64>,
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
) -> Sample {
    let mut req = tonic::Request::new(proto::RegisterRequest {
        model_id: model.to_string(),
        scene: Some(register_request::Scene::XyzF32(scene.clone())),
        options: None,
    });
    req.set_timeout(timeout);
    let t = Instant::now();
    let r = client.register(req).await;
    let latency_ms = t.elapsed().as_secs_f64() * 1e3;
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

/// Sums of `focusreg_batch_size` per queue from a /metrics scrape: (count, sum) per queue.
async fn batch_stats(http: &str) -> Option<[(f64, f64); 2]> {
    let url = format!("{}/metrics", http.trim_end_matches('/'));
    let text = http_get(&url).await.ok()?;
    let mut out = [(0.0, 0.0); 2];
    for line in text.lines() {
        for (k, q) in ["scene", "match"].iter().enumerate() {
            let tag = format!("{{queue=\"{q}\"}}");
            if let Some(v) = line.strip_prefix(&format!("focusreg_batch_size_count{tag} ")) {
                out[k].0 = v.trim().parse().ok()?;
            }
            if let Some(v) = line.strip_prefix(&format!("focusreg_batch_size_sum{tag} ")) {
                out[k].1 = v.trim().parse().ok()?;
            }
        }
    }
    Some(out)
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

fn report(label: String, samples: Vec<Sample>, wall_s: f64, batches: Option<(f64, f64)>) -> LevelReport {
    let ok: Vec<&Sample> = samples.iter().filter(|s| s.ok).collect();
    let mut lat: Vec<f64> = ok.iter().map(|s| s.latency_ms).collect();
    let mut over: Vec<f64> = ok.iter().map(|s| s.latency_ms - s.compute_ms - s.queue_ms).collect();
    let mut queue: Vec<f64> = ok.iter().map(|s| s.queue_ms).collect();
    LevelReport {
        label,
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
        mean_batch: batches,
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let scenes: Vec<bytes::Bytes> = args
        .scenes
        .iter()
        .map(|p| {
            read_cloud(p, &ReadOptions::default())
                .map(|c| bytes::Bytes::from(pack_xyz_f32(&c.points)))
                .with_context(|| format!("reading {}", p.display()))
        })
        .collect::<anyhow::Result<_>>()?;
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let reports = rt.block_on(async {
        let channel = Channel::from_shared(args.server.clone())?.connect().await.context("connecting")?;
        let client = RegistrationServiceClient::new(channel);
        let timeout = Duration::from_millis(args.timeout_ms);
        let bound = Duration::from_secs(args.duration_s);
        let scenes = Arc::new(scenes);
        let mut reports = Vec::new();
        let levels: Vec<(String, Option<usize>)> = match args.rate {
            Some(r) => vec![(format!("rate {r}/s"), None)],
            None => args.concurrency.iter().map(|&c| (format!("{c} clients"), Some(c))).collect(),
        };
        for (label, clients) in levels {
            let before = batch_stats(&args.http).await;
            let t0 = Instant::now();
            let samples = Arc::new(Mutex::new(Vec::new()));
            let next = Arc::new(std::sync::atomic::AtomicUsize::new(0));
            let mut tasks = Vec::new();
            match clients {
                Some(c) => {
                    for _ in 0..c {
                        let (mut cl, sc, sm, nx, model) = (
                            client.clone(),
                            Arc::clone(&scenes),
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
                                let s = one(&mut cl, &model, &sc[k % sc.len()], timeout).await;
                                sm.lock().await.push(s);
                            }
                        }));
                    }
                }
                None => {
                    let period = Duration::from_secs_f64(1.0 / args.rate.unwrap_or(1.0).max(1e-3));
                    let mut tick = tokio::time::interval(period);
                    for k in 0..args.requests {
                        tick.tick().await;
                        if t0.elapsed() > bound {
                            break;
                        }
                        let (mut cl, sc, sm, model) =
                            (client.clone(), Arc::clone(&scenes), Arc::clone(&samples), args.model.clone());
                        tasks.push(tokio::spawn(async move {
                            let s = one(&mut cl, &model, &sc[k % sc.len()], timeout).await;
                            sm.lock().await.push(s);
                        }));
                    }
                }
            }
            for t in tasks {
                let _ = t.await;
            }
            let wall = t0.elapsed().as_secs_f64();
            let after = batch_stats(&args.http).await;
            let batches = match (before, after) {
                (Some(b), Some(a)) => {
                    let mean = |k: usize| {
                        let n = a[k].0 - b[k].0;
                        if n > 0.0 { (a[k].1 - b[k].1) / n } else { f64::NAN }
                    };
                    Some((mean(0), mean(1)))
                }
                _ => None,
            };
            let samples = std::mem::take(&mut *samples.lock().await);
            let r = report(label, samples, wall, batches);
            print_row(&r);
            reports.push(r);
        }
        anyhow::Ok(reports)
    })?;
    if let Some(p) = &args.csv {
        let mut out = String::from(
            "level,sent,ok,overloaded,errors,wall_s,throughput_rps,p50_ms,p90_ms,p99_ms,overhead_p50_ms,queue_p50_ms,mean_batch_scene,mean_batch_match\n",
        );
        for r in &reports {
            let (bs, bm) = r.mean_batch.unwrap_or((f64::NAN, f64::NAN));
            out += &format!(
                "{},{},{},{},{},{:.3},{:.3},{:.1},{:.1},{:.1},{:.2},{:.1},{:.2},{:.2}\n",
                r.label,
                r.sent,
                r.ok,
                r.overloaded,
                r.errors,
                r.wall_s,
                r.throughput,
                r.p50,
                r.p90,
                r.p99,
                r.overhead_p50,
                r.queue_p50,
                bs,
                bm
            );
        }
        std::fs::write(p, out).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

fn print_row(r: &LevelReport) {
    let (bs, bm) = r.mean_batch.unwrap_or((f64::NAN, f64::NAN));
    println!(
        "{:>12}: {:>3} sent, {:>3} ok, {:>2} overloaded, {:>2} errors | {:6.2} req/s | p50 {:7.0} p90 {:7.0} p99 {:7.0} ms | overhead p50 {:5.2} ms | queue p50 {:6.0} ms | mean batch scene {:.2} match {:.2}",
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
}
