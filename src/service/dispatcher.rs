//! The one internal API both protocols call: admission control, deadlines, the model registry
//! and the staged registration through the scheduler's queues. The gRPC and HTTP modules only
//! translate requests and responses.

use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::{Semaphore, oneshot, watch};

use super::error::ServiceError;
use super::metrics;
use super::registry::{ModelView, Registry};
use super::scene_input::SceneInput;
use super::scheduler::{Done, SceneOut, SceneWork, Scheduler};
use crate::cloud::Format;
use crate::model::PreparedModel;
use crate::pipeline::scene::SceneData;
use crate::pipeline::{
    FocusJob, FocusMethod, FocusOutput, MatchJob, MatchMethod, MatchOutcome, Method, ReduceJob,
    RegisterOptions, Registration, StageRunner, register_staged,
};

/// What the health endpoints report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Health {
    /// Loading the registry, warming the workers.
    Starting,
    Serving,
    /// Shutting down: finishing requests in flight, accepting no new ones.
    Draining,
}

/// A registration request, whichever protocol it came from.
#[derive(Debug, Clone)]
pub struct RegisterCall {
    pub model_id: String,
    pub scene: SceneInput,
    pub max_instances: Option<usize>,
    pub min_confidence: Option<f64>,
    /// Stages; `None` is `auto`: the best measured combination this server has.
    pub method: Option<Method>,
    /// Absolute deadline; `None` uses the configured default.
    pub deadline: Option<Instant>,
}

/// Its answer.
#[derive(Debug, Clone)]
pub struct RegisterReply {
    pub registration: Registration,
    pub model_id: String,
    pub model_version: u64,
}

/// Request defaults and limits the dispatcher applies.
#[derive(Debug, Clone, Copy)]
pub struct DispatchConfig {
    pub max_concurrent_requests: usize,
    pub default_timeout: Duration,
    pub defaults: RegisterOptions,
    /// Whether the learned focusing network is loaded.
    pub learned: bool,
    /// Whether the learned matching network is loaded.
    pub learned_matching: bool,
}

pub struct Dispatcher {
    registry: Arc<Registry>,
    scheduler: Arc<Scheduler>,
    admission: Arc<Semaphore>,
    inflight: AtomicUsize,
    config: DispatchConfig,
    health: watch::Sender<Health>,
}

impl Dispatcher {
    /// The stages a request runs: a learned stage needs its network, `auto` takes the best
    /// measured stages available.
    fn stages(&self, requested: Option<Method>) -> Result<(FocusMethod, MatchMethod), ServiceError> {
        let missing = |what: &str| {
            ServiceError::Unavailable(format!(
                "learned {what} is not loaded on this server (see its start-up log); use method geometric or auto"
            ))
        };
        match requested.map(Method::stages) {
            Some((f, _)) if f.uses_network() && !self.config.learned => Err(missing("focusing")),
            Some((_, MatchMethod::Learned | MatchMethod::MaskedPairs)) if !self.config.learned_matching => {
                Err(missing("matching"))
            }
            Some(stages) => Ok(stages),
            None => Ok((
                if self.config.learned { crate::pipeline::AUTO_FOCUS } else { FocusMethod::Geometric },
                if self.config.learned_matching {
                    crate::pipeline::AUTO_MATCH
                } else {
                    MatchMethod::Geometric
                },
            )),
        }
    }

    pub fn new(registry: Arc<Registry>, scheduler: Arc<Scheduler>, config: DispatchConfig) -> Self {
        let (health, _) = watch::channel(Health::Starting);
        Self {
            registry,
            scheduler,
            admission: Arc::new(Semaphore::new(config.max_concurrent_requests.max(1))),
            inflight: AtomicUsize::new(0),
            config,
            health,
        }
    }

    pub fn health(&self) -> Health {
        *self.health.borrow()
    }

    pub fn watch_health(&self) -> watch::Receiver<Health> {
        self.health.subscribe()
    }

    pub fn set_health(&self, h: Health) {
        self.health.send_replace(h);
    }

    pub fn registry(&self) -> &Registry {
        &self.registry
    }

    /// The largest scene accepted, in points.
    pub fn max_scene_points(&self) -> usize {
        self.scheduler.config().max_scene_points
    }

    /// Requests currently being served.
    pub fn inflight(&self) -> usize {
        self.inflight.load(Ordering::Relaxed)
    }

    /// Registers a scene against a served model.
    #[tracing::instrument(name = "register", skip_all, fields(model = %call.model_id, scene_bytes = call.scene.len_bytes()))]
    pub async fn register(&self, call: RegisterCall) -> Result<RegisterReply, ServiceError> {
        match self.health() {
            Health::Serving => {}
            Health::Starting => return Err(ServiceError::Unavailable("starting up".into())),
            Health::Draining => return Err(ServiceError::Unavailable("shutting down".into())),
        }
        // Fail fast when full: a queue of waiting clients helps nobody on a robot cell.
        let _permit =
            Arc::clone(&self.admission).try_acquire_owned().map_err(|_| ServiceError::Overloaded {
                reason: format!("{} requests in flight", self.config.max_concurrent_requests),
                retry_after: Duration::from_secs(1),
            })?;
        let _inflight = InflightGuard::new(&self.inflight);
        let deadline = call.deadline.unwrap_or_else(|| Instant::now() + self.config.default_timeout);
        if super::faults::panic_requested(&call.model_id) {
            QueuedRunner::new(&self.scheduler, deadline).scene(SceneWork::InjectedPanic, 1).await?;
        }
        let served = self.registry.get_ready(&call.model_id)?;
        let opts = RegisterOptions {
            max_instances: call
                .max_instances
                .filter(|&n| n > 0)
                .unwrap_or(self.config.defaults.max_instances),
            min_confidence: call.min_confidence.unwrap_or(self.config.defaults.min_confidence),
            ..self.config.defaults
        };
        let (focus, matching) = self.stages(call.method)?;
        let opts = RegisterOptions { focus, matching, ..opts };
        if !(0.0..=1.0).contains(&opts.min_confidence) {
            return Err(ServiceError::InvalidArgument(format!(
                "min_confidence must be in [0, 1], got {}",
                opts.min_confidence
            )));
        }
        let runner = QueuedRunner::new(&self.scheduler, deadline);
        let t0 = Instant::now();
        let scene = runner
            .scene(
                SceneWork::Prepare {
                    input: call.scene.clone(),
                    model: Arc::clone(&served.model),
                    remove_planes: opts.remove_planes,
                },
                call.scene.approx_points(),
            )
            .await?;
        let SceneOut::Prepared(scene) = scene else { unreachable!("prepare yields a scene") };
        let prepare_ms = t0.elapsed().as_secs_f64() * 1e3;
        let mut registration = register_staged(&runner, scene, Arc::clone(&served.model), &opts).await?;
        // Stage times are wall times; the waits for a worker go to `queue` instead.
        let w = runner.waits();
        let t = &mut registration.timing;
        t.queue = w.total();
        t.preprocess = (t.preprocess + prepare_ms - w.preprocess).max(0.0);
        t.focus = (t.focus - w.focus).max(0.0);
        // The matching stage's wall time was split between matching and refinement by their
        // work; take the wait out of both in the same proportion.
        let mr = t.matching + t.refine;
        if mr > 0.0 {
            let keep = ((mr - w.matching) / mr).max(0.0);
            t.matching *= keep;
            t.refine *= keep;
        }
        t.total += prepare_ms;
        for (stage, ms) in [
            ("queue", t.queue),
            ("preprocess", t.preprocess),
            ("focus", t.focus),
            ("match", t.matching),
            ("refine", t.refine),
        ] {
            metrics::stage(stage, ms);
        }
        metrics::instances_returned(registration.instances.len());
        tracing::info!(
            instances = registration.instances.len(),
            total_ms = t.total,
            queue_ms = t.queue,
            "registered"
        );
        Ok(RegisterReply { registration, model_id: call.model_id, model_version: served.meta.version })
    }

    /// Stores an upload as a new version and prepares its features in the background.
    #[tracing::instrument(name = "upload", skip_all, fields(model = %id, bytes = bytes.len()))]
    pub async fn upload_model(
        &self,
        id: String,
        bytes: bytes::Bytes,
        format: Option<Format>,
    ) -> Result<ModelView, ServiceError> {
        if self.health() == Health::Draining {
            return Err(ServiceError::Unavailable("shutting down".into()));
        }
        // Storing and preparing run as one blocking task that does not depend on the request:
        // a request dropped while waiting (client gone, deadline) must not leave a stored
        // version pending for ever, never prepared and refusing every later upload of the id.
        let registry = Arc::clone(&self.registry);
        let (tx, rx) = oneshot::channel();
        tokio::task::spawn_blocking(move || match registry.begin_upload(&id, &bytes, format) {
            Ok((view, task)) => {
                publish_model_counts(&registry);
                let _ = tx.send(Ok(view));
                registry.complete(task);
                publish_model_counts(&registry);
            }
            Err(e) => {
                let _ = tx.send(Err(e));
            }
        });
        rx.await.map_err(|_| ServiceError::Internal("the upload task ended without an answer".into()))?
    }

    pub fn list_models(&self) -> Vec<ModelView> {
        self.registry.list()
    }

    pub fn get_model(&self, id: &str) -> Result<ModelView, ServiceError> {
        self.registry.get(id)
    }

    #[tracing::instrument(name = "delete", skip_all, fields(model = %id))]
    pub async fn delete_model(&self, id: String) -> Result<(), ServiceError> {
        let registry = Arc::clone(&self.registry);
        tokio::task::spawn_blocking(move || {
            let r = registry.delete(&id);
            publish_model_counts(&registry);
            r
        })
        .await
        .map_err(|e| ServiceError::Internal(format!("delete task: {e}")))?
    }

    /// Runs one registration of a built-in part through every queue and worker, so that the
    /// first real request does not pay for cold caches, and a broken build fails at start.
    pub async fn warm_up(&self) -> Result<(), ServiceError> {
        let (model, points) = tokio::task::spawn_blocking(|| {
            let mesh = crate::synth::shapes::builtin("nut").expect("built-in part");
            let scene = crate::synth::scene::quick_scene(&mesh, 4, 1);
            let model = PreparedModel::prepare(&mesh, &crate::model::PrepareParams::default());
            (model, scene.scan.points)
        })
        .await
        .map_err(|e| ServiceError::Internal(format!("warm-up: {e}")))?;
        let model = Arc::new(model.map_err(|e| ServiceError::Internal(format!("warm-up model: {e}")))?);
        let runner = QueuedRunner::new(&self.scheduler, Instant::now() + Duration::from_secs(120));
        // Within the configured scene limit however small it is: the warm-up must not stop a
        // server whose clients send small scenes.
        let step = points.len().div_ceil(self.scheduler.config().max_scene_points.max(1)).max(1);
        let points: Vec<_> = points.into_iter().step_by(step).collect();
        let input = SceneInput::XyzF32(super::scene_input::pack_xyz_f32(&points).into());
        let n = input.approx_points();
        let SceneOut::Prepared(scene) = runner
            .scene(SceneWork::Prepare { input, model: Arc::clone(&model), remove_planes: true }, n)
            .await?
        else {
            unreachable!("prepare yields a scene")
        };
        let r = register_staged(&runner, scene, model, &self.config.defaults).await?;
        tracing::info!(instances = r.instances.len(), ms = r.timing.total, "warm-up registration done");
        Ok(())
    }
}

/// Updates the model-count gauges.
pub fn publish_model_counts(registry: &Registry) {
    for (state, n) in registry.counts() {
        metrics::models(state, n);
    }
}

struct InflightGuard<'a>(&'a AtomicUsize);

impl<'a> InflightGuard<'a> {
    fn new(c: &'a AtomicUsize) -> Self {
        metrics::inflight(c.fetch_add(1, Ordering::AcqRel) + 1);
        Self(c)
    }
}

impl Drop for InflightGuard<'_> {
    fn drop(&mut self) {
        metrics::inflight(self.0.fetch_sub(1, Ordering::AcqRel) - 1);
    }
}

/// Time a request's work waited for a worker, per stage (ms). For the fanned-out matching
/// stage it is the wait until the first of its jobs started: proposals waiting behind other
/// proposals of the same request are that request's own work, not queueing.
#[derive(Debug, Clone, Copy, Default)]
struct QueueWaits {
    preprocess: f64,
    focus: f64,
    matching: f64,
}

impl QueueWaits {
    fn total(&self) -> f64 {
        self.preprocess + self.focus + self.matching
    }
}

/// Runs the pipeline's work items through the scheduler's queues, within one deadline, and
/// records how long they waited.
struct QueuedRunner<'a> {
    scheduler: &'a Scheduler,
    deadline: Instant,
    waits: Mutex<QueueWaits>,
}

impl QueuedRunner<'_> {
    fn new(scheduler: &Scheduler, deadline: Instant) -> QueuedRunner<'_> {
        QueuedRunner { scheduler, deadline, waits: Mutex::new(QueueWaits::default()) }
    }

    async fn wait<R>(
        &self,
        rx: oneshot::Receiver<Result<Done<R>, ServiceError>>,
    ) -> Result<Done<R>, ServiceError> {
        tokio::time::timeout_at(self.deadline.into(), rx)
            .await
            .map_err(|_| ServiceError::DeadlineExceeded("while registering".into()))?
            .map_err(|_| ServiceError::Unavailable("the worker pool stopped".into()))?
    }

    async fn scene(&self, work: SceneWork, cost: usize) -> Result<SceneOut, ServiceError> {
        let focus = matches!(work, SceneWork::Focus(_));
        let rx = self.scheduler.submit_scene(work, cost, Some(self.deadline))?;
        let done = self.wait(rx).await?;
        let ms = done.queue_wait.as_secs_f64() * 1e3;
        let mut w = self.waits.lock().expect("queue wait lock");
        if focus {
            w.focus += ms
        } else {
            w.preprocess += ms
        }
        Ok(done.value)
    }

    fn waits(&self) -> QueueWaits {
        *self.waits.lock().expect("queue wait lock")
    }
}

impl StageRunner for QueuedRunner<'_> {
    type Error = ServiceError;

    async fn focus(&self, job: FocusJob) -> Result<FocusOutput, ServiceError> {
        let cost = job.scene.coarse.len();
        match self.scene(SceneWork::Focus(job), cost).await? {
            SceneOut::Focused(out) => Ok(out),
            _ => unreachable!("focus yields centers"),
        }
    }

    async fn reduce(&self, job: ReduceJob) -> Result<Arc<SceneData>, ServiceError> {
        let cost = job.full.fine.len();
        match self.scene(SceneWork::Reduce(job), cost).await? {
            SceneOut::Reduced(s) => Ok(s),
            _ => unreachable!("reduce yields a scene"),
        }
    }

    async fn match_proposals(&self, jobs: Vec<MatchJob>) -> Result<Vec<MatchOutcome>, ServiceError> {
        // Fan out: every proposal is its own item, so they spread over the workers and batch
        // with other requests' proposals.
        let receivers: Vec<_> = jobs
            .into_iter()
            .map(|j| self.scheduler.submit_match(j, Some(self.deadline)))
            .collect::<Result<_, _>>()?;
        let mut out = Vec::with_capacity(receivers.len());
        let mut first_start = f64::INFINITY;
        for rx in receivers {
            let done = self.wait(rx).await?;
            first_start = first_start.min(done.queue_wait.as_secs_f64() * 1e3);
            out.push(done.value);
        }
        if first_start.is_finite() {
            self.waits.lock().expect("queue wait lock").matching += first_start;
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use futures::FutureExt;

    use super::*;
    use crate::cloud::{StlEncoding, write};
    use crate::model::PrepareParams;
    use crate::service::registry::RegistryLimits;
    use crate::service::scheduler::SchedulerConfig;
    use crate::service::store::FsStore;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_upload_whose_request_is_dropped_is_still_prepared() {
        let dir = tempfile::tempdir().unwrap();
        let limits = RegistryLimits {
            max_models: 10,
            max_upload_bytes: 1 << 20,
            max_vertices: 100_000,
            max_faces: 100_000,
        };
        let store = Arc::new(FsStore::open(dir.path()).unwrap());
        let (registry, _) = Registry::open(store, limits, PrepareParams::default()).unwrap();
        let scheduler = Arc::new(Scheduler::start(
            Arc::new(crate::pipeline::Pipeline::geometric()),
            SchedulerConfig {
                workers: 1,
                max_batch_size: 1,
                max_batch_points: 1 << 20,
                max_batch_wait: Duration::ZERO,
                max_queue_len: 8,
                max_scene_points: 1 << 20,
            },
        ));
        let config = DispatchConfig {
            max_concurrent_requests: 4,
            default_timeout: Duration::from_secs(30),
            defaults: RegisterOptions::default(),
            learned: false,
            learned_matching: false,
        };
        let dispatcher = Dispatcher::new(Arc::new(registry), scheduler, config);
        let mut stl = Vec::new();
        write::stl(&mut stl, &crate::synth::shapes::builtin("nut").unwrap(), StlEncoding::Binary).unwrap();
        // Polled once (the work starts), then dropped: the client went away.
        assert!(dispatcher.upload_model("nut".into(), stl.into(), None).now_or_never().is_none());
        let t0 = Instant::now();
        loop {
            match dispatcher.get_model("nut").map(|v| v.status) {
                Ok(s) if s == "ready" => break,
                Ok(s) if s == "pending" => {}
                Err(ServiceError::NotFound(_)) => {} // not stored yet
                other => panic!("{other:?}"),
            }
            assert!(t0.elapsed() < Duration::from_secs(60), "the dropped upload stayed pending");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}
