//! The worker pool every heavy computation runs on: a bounded queue per lane feeding a fixed
//! set of OS threads, never the async runtime.
//!
//! It is a plain executor, not a batcher: the pipeline's items (a scene's preparation, one
//! focusing round, one proposal's matching) share no arithmetic, so putting several in one
//! call buys nothing on a CPU (BENCHMARKS.md section 5.2 measured at most ~1.2x and explained
//! why). Parallelism comes from running many items at once, one per worker: each worker is a
//! rayon pool of its own single thread, so a job's parallel loops run on the worker itself. A
//! worker that handed its loops to a shared pool sat waiting for their last piece while the
//! other core idled; with its own pool the closed loop reached 99 % of the CPU ceiling instead
//! of 86-88 %, at a sixth less CPU per request (BENCHMARKS 29).
//!
//! Each job is a typed closure whose answer comes back on its own channel, so there is no
//! enum of job kinds to match on. The hygiene every job gets: it is dropped before it starts
//! when its requester has gone (reply channel closed) or its deadline has passed, a panic in
//! it is answered with an internal error and the worker goes on, and its span is the child of
//! the requester's, so one request's log lines stay together across threads. Workers take
//! matching work before scene work: finishing a request already under way frees its memory
//! and its client sooner than starting a new one.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender, unbounded};
use tokio::sync::oneshot;

use super::error::ServiceError;
use super::metrics;
use crate::deadline::Deadline;

/// Queue and worker settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExecutorConfig {
    pub workers: usize,
    /// Items waiting per lane beyond which new work is refused (overload).
    pub max_queue_len: usize,
}

/// Which queue a job waits in (also its metrics label).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lane {
    /// Scene-level work: decoding, preparation, focusing, reduction between rounds.
    Scene,
    /// One proposal's matching.
    Match,
}

impl Lane {
    pub const ALL: [Lane; 2] = [Lane::Scene, Lane::Match];

    pub fn name(self) -> &'static str {
        match self {
            Lane::Scene => "scene",
            Lane::Match => "match",
        }
    }
}

/// A finished job's value and how long it waited in its queue.
pub struct Done<R> {
    pub value: R,
    pub queue_wait: Duration,
}

/// Where a job's answer arrives.
pub type Reply<R> = oneshot::Receiver<Result<Done<R>, ServiceError>>;

type Job = Box<dyn FnOnce() + Send>;

struct Queue {
    tx: Sender<Job>,
    depth: Arc<AtomicUsize>,
}

/// The queues and the workers.
pub struct Executor {
    queues: [Queue; 2],
    config: ExecutorConfig,
    threads: Vec<JoinHandle<()>>,
}

impl Executor {
    pub fn start(config: ExecutorConfig) -> Self {
        let (scene_tx, scene_rx) = unbounded::<Job>();
        let (match_tx, match_rx) = unbounded::<Job>();
        let threads = (0..config.workers.max(1))
            .map(|k| {
                let (s, m) = (scene_rx.clone(), match_rx.clone());
                std::thread::Builder::new()
                    .name(format!("focusreg-worker-{k}"))
                    .spawn(move || {
                        // The worker is a pool of its own, one thread: a job's parallel loops
                        // run in it, so a worker never waits for another thread to finish a
                        // loop's tail; the cores are kept busy by running one job per worker.
                        let serve = || {
                            while let Some(job) = next_job(&m, &s) {
                                job();
                            }
                        };
                        match rayon::ThreadPoolBuilder::new().num_threads(1).use_current_thread().build() {
                            Ok(pool) => pool.install(serve),
                            Err(e) => {
                                tracing::warn!(worker = k, error = %e, "no pool of its own: loops go to the shared pool");
                                serve()
                            }
                        }
                    })
                    .expect("spawn worker thread")
            })
            .collect();
        let queue = |tx| Queue { tx, depth: Arc::new(AtomicUsize::new(0)) };
        Self { queues: [queue(scene_tx), queue(match_tx)], config, threads }
    }

    pub fn config(&self) -> &ExecutorConfig {
        &self.config
    }

    /// Queues `work` on `lane`. Refused at once (not queued) when the deadline has passed or
    /// the lane holds `max_queue_len` items.
    pub fn submit<R: Send + 'static>(
        &self,
        lane: Lane,
        deadline: Deadline,
        work: impl FnOnce() -> Result<R, ServiceError> + Send + 'static,
    ) -> Result<Reply<R>, ServiceError> {
        let name = lane.name();
        if deadline.expired() {
            return Err(ServiceError::DeadlineExceeded(format!("before entering the {name} queue")));
        }
        let q = &self.queues[lane as usize];
        let depth = q.depth.fetch_add(1, Ordering::AcqRel) + 1;
        if depth > self.config.max_queue_len {
            q.depth.fetch_sub(1, Ordering::AcqRel);
            return Err(ServiceError::Overloaded {
                reason: format!("{name} queue full ({} waiting)", self.config.max_queue_len),
                retry_after: Duration::from_secs(1),
            });
        }
        metrics::queue_depth(name, depth);
        let (reply, rx) = oneshot::channel();
        let (enqueued, span, counter) = (Instant::now(), tracing::Span::current(), Arc::clone(&q.depth));
        let job: Job = Box::new(move || {
            let left = counter.fetch_sub(1, Ordering::AcqRel).saturating_sub(1);
            metrics::queue_depth(name, left);
            let wait = enqueued.elapsed();
            metrics::queue_wait(name, wait);
            if reply.is_closed() {
                metrics::dropped(name, "cancelled");
                return;
            }
            if deadline.expired() {
                metrics::dropped(name, "deadline");
                let _ =
                    reply.send(Err(ServiceError::DeadlineExceeded(format!("waiting in the {name} queue"))));
                return;
            }
            let span = tracing::debug_span!(parent: &span, "stage", queue = name, wait_ms = wait.as_secs_f64() * 1e3);
            let _entered = span.enter();
            let out = match catch_unwind(AssertUnwindSafe(work)) {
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
            if matches!(out, Err(ServiceError::DeadlineExceeded(_))) {
                metrics::dropped(name, "deadline");
            }
            let _ = reply.send(out);
        });
        if q.tx.send(job).is_err() {
            q.depth.fetch_sub(1, Ordering::AcqRel);
            return Err(ServiceError::Unavailable("shutting down".into()));
        }
        Ok(rx)
    }

    /// Items waiting per lane (scene, match).
    pub fn depths(&self) -> (usize, usize) {
        let d = |l: Lane| self.queues[l as usize].depth.load(Ordering::Relaxed);
        (d(Lane::Scene), d(Lane::Match))
    }

    /// Closes the queues and waits for the workers: queued work is still done (its requesters
    /// may be draining), then everything stops.
    pub fn shutdown(self) {
        let Executor { queues, threads, .. } = self;
        drop(queues);
        for t in threads {
            let _ = t.join();
        }
    }
}

/// The next job, matching work first; `None` once both queues are closed and empty.
fn next_job(matching: &Receiver<Job>, scene: &Receiver<Job>) -> Option<Job> {
    if let Ok(j) = matching.try_recv() {
        return Some(j);
    }
    crossbeam_channel::select! {
        recv(matching) -> j => j.ok().or_else(|| scene.recv().ok()),
        recv(scene) -> j => j.ok().or_else(|| matching.recv().ok()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn exec(workers: usize, max_queue_len: usize) -> Executor {
        Executor::start(ExecutorConfig { workers, max_queue_len })
    }

    /// Occupies a worker until the returned sender sends (or is dropped).
    async fn occupy(ex: &Executor) -> (std::sync::mpsc::Sender<()>, Reply<()>) {
        let (hold_tx, hold_rx) = std::sync::mpsc::channel::<()>();
        let blocker = ex
            .submit(Lane::Scene, Deadline::NONE, move || {
                let _ = hold_rx.recv();
                Ok(())
            })
            .unwrap();
        tokio::time::sleep(Duration::from_millis(50)).await;
        (hold_tx, blocker)
    }

    /// A job's parallel loop runs on the worker that took the job, not on a shared pool.
    #[tokio::test]
    async fn a_jobs_parallel_loops_run_on_its_worker() {
        use rayon::prelude::*;
        let ex = exec(2, 8);
        let reply = ex
            .submit(Lane::Match, Deadline::NONE, || {
                let me = std::thread::current().id();
                let on: std::collections::HashSet<_> =
                    (0..10_000).into_par_iter().map(|_| std::thread::current().id()).collect();
                Ok((on.len(), on.contains(&me), rayon::current_num_threads()))
            })
            .unwrap();
        let (threads, on_worker, pool) = reply.await.unwrap().unwrap().value;
        assert_eq!((threads, on_worker, pool), (1, true, 1));
        ex.shutdown();
    }

    #[tokio::test]
    async fn typed_answers_panics_deadlines_and_overload() {
        let ex = exec(1, 2);
        let r = ex.submit(Lane::Scene, Deadline::NONE, || Ok(41 + 1)).unwrap().await.unwrap().unwrap();
        assert_eq!(r.value, 42);
        let s = ex.submit(Lane::Match, Deadline::NONE, || Ok("text")).unwrap().await.unwrap().unwrap();
        assert_eq!(s.value, "text");
        // A panic is an internal error; the worker keeps serving.
        let p = ex.submit(Lane::Scene, Deadline::NONE, || -> Result<(), _> { panic!("bug") }).unwrap();
        assert!(matches!(p.await.unwrap(), Err(ServiceError::Internal(m)) if m.contains("bug")));
        assert_eq!(
            ex.submit(Lane::Scene, Deadline::NONE, || Ok(1)).unwrap().await.unwrap().unwrap().value,
            1
        );
        // A passed deadline is refused before queueing.
        let past = Deadline::at(Instant::now() - Duration::from_millis(1));
        assert!(matches!(ex.submit(Lane::Scene, past, || Ok(())), Err(ServiceError::DeadlineExceeded(_))));
        // Block the one worker, fill the lane, and the next is refused as overload.
        let (hold_tx, blocker) = occupy(&ex).await;
        let queued: Vec<_> =
            (0..2).map(|_| ex.submit(Lane::Scene, Deadline::NONE, || Ok(())).unwrap()).collect();
        assert!(matches!(
            ex.submit(Lane::Scene, Deadline::NONE, || Ok(())),
            Err(ServiceError::Overloaded { .. })
        ));
        // A deadline that passes while queued is answered DEADLINE_EXCEEDED, not run.
        drop(queued);
        let soon = ex.submit(Lane::Match, Deadline::after(Duration::from_millis(20)), || Ok(())).unwrap();
        tokio::time::sleep(Duration::from_millis(60)).await;
        hold_tx.send(()).unwrap();
        blocker.await.unwrap().unwrap();
        assert!(matches!(soon.await.unwrap(), Err(ServiceError::DeadlineExceeded(_))));
        ex.shutdown();
    }

    #[tokio::test]
    async fn matching_work_goes_first() {
        let ex = exec(1, 64);
        let order = Arc::new(std::sync::Mutex::new(Vec::new()));
        let (hold_tx, blocker) = occupy(&ex).await;
        let mut replies = Vec::new();
        for (lane, tag) in
            [(Lane::Scene, "s1"), (Lane::Match, "m1"), (Lane::Scene, "s2"), (Lane::Match, "m2")]
        {
            let o = Arc::clone(&order);
            replies.push(
                ex.submit(lane, Deadline::NONE, move || {
                    o.lock().unwrap().push(tag);
                    Ok(())
                })
                .unwrap(),
            );
        }
        hold_tx.send(()).unwrap();
        blocker.await.unwrap().unwrap();
        for r in replies {
            r.await.unwrap().unwrap();
        }
        assert_eq!(*order.lock().unwrap(), ["m1", "m2", "s1", "s2"]);
    }
}
