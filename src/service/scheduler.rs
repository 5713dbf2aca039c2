//! Work scheduling: two queues (scene-level work: preparing, focusing, reducing; and
//! proposal-level matching), each with a dynamic batcher, feeding one pool of worker threads.
//!
//! Every heavy computation runs on these OS threads, never on the async runtime. A batcher
//! takes what is queued when a worker is free (up to `max_batch_size` items and
//! `max_batch_points` points, optionally waiting `max_batch_wait` for more), so batches grow
//! with load and stay at one item when idle. Work whose requester has gone (its reply channel
//! closed) or whose deadline has passed is dropped before it starts; a panicking job is
//! answered with an internal error and the worker goes on.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender, bounded, unbounded};
use rayon::prelude::*;
use tokio::sync::oneshot;

use super::error::ServiceError;
use super::metrics;
use super::scene_input::SceneInput;
use crate::model::PreparedModel;
use crate::pipeline::scene::{SceneData, prepare_scene};
use crate::pipeline::{FocusJob, FocusOutput, MatchJob, MatchOutcome, Pipeline, ReduceJob};

/// Queue and worker settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SchedulerConfig {
    pub workers: usize,
    pub max_batch_size: usize,
    pub max_batch_points: usize,
    pub max_batch_wait: Duration,
    /// Items waiting per queue beyond which new work is refused (overload).
    pub max_queue_len: usize,
    /// Largest scene accepted, in points.
    pub max_scene_points: usize,
}

/// Scene-level work items.
pub enum SceneWork {
    Prepare {
        input: SceneInput,
        model: Arc<PreparedModel>,
        remove_planes: bool,
    },
    Focus(FocusJob),
    Reduce(ReduceJob),
    /// Panics on the worker: the test-only fault of [`super::faults::PANIC_PREFIX`].
    InjectedPanic,
}

/// Their results.
pub enum SceneOut {
    Prepared(Arc<SceneData>),
    Focused(FocusOutput),
    Reduced(Arc<SceneData>),
}

/// A finished item and how long it waited in its queue.
pub struct Done<R> {
    pub value: R,
    pub queue_wait: Duration,
}

type Reply<R> = oneshot::Sender<Result<Done<R>, ServiceError>>;

struct Entry<T, R> {
    item: T,
    cost: usize,
    deadline: Option<Instant>,
    enqueued: Instant,
    reply: Reply<R>,
    /// The requester's span: the worker's stage span is its child, so one request's log lines
    /// and timings stay together across threads.
    span: tracing::Span,
}

/// One queue: its sender, how many items wait in it, and its name for metrics.
struct Lane<T, R> {
    tx: Sender<Entry<T, R>>,
    depth: Arc<AtomicUsize>,
    name: &'static str,
}

enum Batch {
    Scene(Vec<Entry<SceneWork, SceneOut>>),
    Match(Vec<Entry<MatchJob, MatchOutcome>>),
}

/// The queues and the workers.
pub struct Scheduler {
    scene: Lane<SceneWork, SceneOut>,
    matching: Lane<MatchJob, MatchOutcome>,
    config: SchedulerConfig,
    threads: Vec<JoinHandle<()>>,
}

impl Scheduler {
    /// Starts the batcher and worker threads.
    pub fn start(pipeline: Arc<Pipeline>, config: SchedulerConfig) -> Self {
        let workers = config.workers.max(1);
        // One slot per worker: a batch is formed when a worker can take it, which is what
        // lets batches grow under load.
        let (work_tx, work_rx) = bounded::<Batch>(workers);
        let mut threads = Vec::new();
        let (scene, scene_rx) = lane("scene");
        let (matching, match_rx) = lane("match");
        threads.push(spawn_batcher(scene_rx, work_tx.clone(), config, "scene", Batch::Scene));
        threads.push(spawn_batcher(match_rx, work_tx, config, "match", Batch::Match));
        for k in 0..workers {
            let rx = work_rx.clone();
            let (p, sd, md) = (Arc::clone(&pipeline), Arc::clone(&scene.depth), Arc::clone(&matching.depth));
            threads.push(
                std::thread::Builder::new()
                    .name(format!("focusreg-worker-{k}"))
                    .spawn(move || worker(rx, p, sd, md, config))
                    .expect("spawn worker thread"),
            );
        }
        Self { scene, matching, config, threads }
    }

    pub fn config(&self) -> &SchedulerConfig {
        &self.config
    }

    /// Queues scene-level work.
    pub fn submit_scene(
        &self,
        item: SceneWork,
        cost: usize,
        deadline: Option<Instant>,
    ) -> Result<oneshot::Receiver<Result<Done<SceneOut>, ServiceError>>, ServiceError> {
        submit(&self.scene, item, cost, deadline, self.config.max_queue_len)
    }

    /// Queues one proposal's matching.
    pub fn submit_match(
        &self,
        item: MatchJob,
        deadline: Option<Instant>,
    ) -> Result<oneshot::Receiver<Result<Done<MatchOutcome>, ServiceError>>, ServiceError> {
        let cost = item.proposal.coarse.len();
        submit(&self.matching, item, cost, deadline, self.config.max_queue_len)
    }

    /// Items waiting in (scene, match) queues.
    pub fn depths(&self) -> (usize, usize) {
        (self.scene.depth.load(Ordering::Relaxed), self.matching.depth.load(Ordering::Relaxed))
    }

    /// Closes the queues and waits for the threads: queued work is still done (its requesters
    /// may be draining), then everything stops.
    pub fn shutdown(self) {
        let Scheduler { scene, matching, threads, .. } = self;
        drop(scene);
        drop(matching);
        for t in threads {
            let _ = t.join();
        }
    }
}

fn lane<T, R>(name: &'static str) -> (Lane<T, R>, Receiver<Entry<T, R>>) {
    // Unbounded: the length is bounded by `max_queue_len` at submission (fail fast with a
    // clear overload answer instead of blocking an async task on a full channel).
    let (tx, rx) = unbounded();
    (Lane { tx, depth: Arc::new(AtomicUsize::new(0)), name }, rx)
}

fn submit<T, R>(
    lane: &Lane<T, R>,
    item: T,
    cost: usize,
    deadline: Option<Instant>,
    max_len: usize,
) -> Result<oneshot::Receiver<Result<Done<R>, ServiceError>>, ServiceError> {
    if deadline.is_some_and(|d| Instant::now() >= d) {
        return Err(ServiceError::DeadlineExceeded(format!("before entering the {} queue", lane.name)));
    }
    let depth = lane.depth.fetch_add(1, Ordering::AcqRel) + 1;
    if depth > max_len {
        lane.depth.fetch_sub(1, Ordering::AcqRel);
        return Err(ServiceError::Overloaded {
            reason: format!("{} queue full ({max_len} waiting)", lane.name),
            retry_after: Duration::from_secs(1),
        });
    }
    metrics::queue_depth(lane.name, depth);
    let (reply, rx) = oneshot::channel();
    let entry =
        Entry { item, cost, deadline, enqueued: Instant::now(), reply, span: tracing::Span::current() };
    if lane.tx.send(entry).is_err() {
        lane.depth.fetch_sub(1, Ordering::AcqRel);
        return Err(ServiceError::Unavailable("shutting down".into()));
    }
    Ok(rx)
}

fn spawn_batcher<T: Send + 'static, R: Send + 'static>(
    rx: Receiver<Entry<T, R>>,
    work: Sender<Batch>,
    cfg: SchedulerConfig,
    name: &'static str,
    wrap: fn(Vec<Entry<T, R>>) -> Batch,
) -> JoinHandle<()> {
    std::thread::Builder::new()
        .name(format!("focusreg-batcher-{name}"))
        .spawn(move || {
            while let Ok(first) = rx.recv() {
                let mut cost = first.cost;
                let mut batch = vec![first];
                let until = Instant::now() + cfg.max_batch_wait;
                while batch.len() < cfg.max_batch_size.max(1) && cost < cfg.max_batch_points {
                    let next = if cfg.max_batch_wait.is_zero() {
                        rx.try_recv().ok()
                    } else {
                        // Timeout or disconnection: send what there is.
                        rx.recv_deadline(until).ok()
                    };
                    let Some(e) = next else { break };
                    cost += e.cost;
                    batch.push(e);
                }
                metrics::batch(name, batch.len(), cost);
                if work.send(wrap(batch)).is_err() {
                    break;
                }
            }
        })
        .expect("spawn batcher thread")
}

fn worker(
    rx: Receiver<Batch>,
    pipeline: Arc<Pipeline>,
    scene_depth: Arc<AtomicUsize>,
    match_depth: Arc<AtomicUsize>,
    cfg: SchedulerConfig,
) {
    // A batch's items run in parallel on the compute pool, one item per task: coarse-grained
    // parallelism across items beats the fine-grained parallelism inside a single item, which
    // is what batching buys on CPU.
    while let Ok(batch) = rx.recv() {
        match batch {
            Batch::Scene(items) => items
                .into_par_iter()
                .for_each(|e| run(e, &scene_depth, "scene", |w| scene_work(&pipeline, w, &cfg))),
            Batch::Match(items) => items
                .into_par_iter()
                .for_each(|e| run(e, &match_depth, "match", |j| Ok(pipeline.match_job(&j)))),
        }
    }
}

fn scene_work(pipeline: &Pipeline, w: SceneWork, cfg: &SchedulerConfig) -> Result<SceneOut, ServiceError> {
    Ok(match w {
        SceneWork::Prepare { input, model, remove_planes } => {
            let scan = input.decode(cfg.max_scene_points)?;
            SceneOut::Prepared(Arc::new(prepare_scene(&scan, &model, remove_planes)?))
        }
        SceneWork::Focus(job) => SceneOut::Focused(pipeline.focus_job(&job)),
        SceneWork::Reduce(job) => SceneOut::Reduced(Arc::new(Pipeline::reduce_job(&job))),
        SceneWork::InjectedPanic => panic!("injected worker fault (FOCUSREG_TEST_FAULTS)"),
    })
}

/// Runs one entry unless its requester has gone or its deadline passed.
fn run<T, R>(
    e: Entry<T, R>,
    depth: &AtomicUsize,
    name: &'static str,
    f: impl FnOnce(T) -> Result<R, ServiceError>,
) {
    let left = depth.fetch_sub(1, Ordering::AcqRel).saturating_sub(1);
    metrics::queue_depth(name, left);
    let wait = e.enqueued.elapsed();
    metrics::queue_wait(name, wait);
    if e.reply.is_closed() {
        metrics::dropped(name, "cancelled");
        return;
    }
    if e.deadline.is_some_and(|d| Instant::now() >= d) {
        metrics::dropped(name, "deadline");
        let _ = e.reply.send(Err(ServiceError::DeadlineExceeded(format!("waiting in the {name} queue"))));
        return;
    }
    let span =
        tracing::debug_span!(parent: &e.span, "stage", queue = name, wait_ms = wait.as_secs_f64() * 1e3);
    let _entered = span.enter();
    let out = match catch_unwind(AssertUnwindSafe(|| f(e.item))) {
        Ok(r) => r.map(|value| Done { value, queue_wait: wait }),
        Err(panic) => {
            let msg = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            tracing::error!(queue = name, "worker job panicked: {msg}");
            metrics::dropped(name, "panic");
            Err(ServiceError::Internal(format!("a worker failed on this request: {msg}")))
        }
    };
    let _ = e.reply.send(out);
}
