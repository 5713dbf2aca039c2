//! The one internal API both protocols call: admission control, deadlines, the model registry
//! and the staged registration on the executor. The gRPC and HTTP adapters only translate
//! requests and responses (see [`super::convert`]).
//!
//! Everything a client sends goes through admission (a bounded number of requests in flight,
//! beyond it 429 / RESOURCE_EXHAUSTED at once) and carries a deadline: registrations, scene
//! decoding for the viewer and model uploads alike, so no anonymous or hostile body can take
//! CPU that admitted requests need, and no work outlives the answer it was for.

use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::{OwnedSemaphorePermit, Semaphore, oneshot, watch};

use super::cameras::{AppliedCamera, Camera, CameraParts, CameraSpec, Cameras};
use super::convert::CallOptions;
use super::error::ServiceError;
use super::executor::{Done, Executor, Lane, Reply};
use super::info::ServerInfo;
use super::metrics;
use super::registry::{ModelView, Registry};
use super::scene_input::{DecodedScene, SceneInput};
use crate::cloud::{Format, NonFinite, PointCloud, Units};
use crate::deadline::Deadline;
use crate::model::PreparedModel;
use crate::pipeline::{
    FocusJob, FocusOutput, MatchJob, MatchOutcome, Method, Pipeline, ReduceJob, RegisterOptions,
    Registration, Resolved, StageRunner, register_models_staged, register_staged, resolve,
};
use crate::scene::frame::{OutputFrame, PickOrder, scale_warnings};
use crate::scene::{SceneData, prepare_scene, prepare_scenes};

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
    /// The models to find, at least one ([`MAX_MODELS_PER_REQUEST`] at most, no repeats).
    pub model_ids: Vec<String>,
    pub scene: SceneInput,
    pub options: CallOptions,
    /// Also return the decoded scene (the viewer draws it).
    pub include_scene: bool,
    /// Absolute deadline; `None` uses the configured default.
    pub deadline: Option<Instant>,
    /// The named camera whose record completed the options, if any (echoed in the answer).
    pub camera: Option<AppliedCamera>,
}

/// Its answer.
#[derive(Debug, Clone)]
pub struct RegisterReply {
    pub registration: Registration,
    /// The method that ran (what `auto` resolved to).
    pub method: Method,
    /// The models and the versions that served, in the request's order; each instance's
    /// `model` indexes this list.
    pub models: Vec<(String, u64)>,
    /// Scene points dropped for a NaN / infinite coordinate.
    pub dropped_points: usize,
    /// Scene points outside the region of interest.
    pub outside_roi: usize,
    /// The frame and units of the poses (the request's).
    pub frame: OutputFrame,
    pub sort: PickOrder,
    /// What the client should know about its input (a scene whose size does not fit the
    /// model's, most often a units mistake).
    pub warnings: Vec<String>,
    /// The scene as the poses see it (output frame, units, ROI applied), when asked for.
    pub scene: Option<Arc<PointCloud>>,
    /// The named camera applied, if any.
    pub camera: Option<AppliedCamera>,
}

impl RegisterReply {
    /// The id of the model an instance is of.
    pub fn model_of(&self, i: &crate::pipeline::Instance) -> &str {
        self.models.get(i.model).map_or("", |m| m.0.as_str())
    }
}

/// Request defaults and limits the dispatcher applies.
#[derive(Debug, Clone)]
pub struct DispatchConfig {
    pub max_concurrent_requests: usize,
    pub default_timeout: Duration,
    /// Largest scene accepted, in points.
    pub max_scene_points: usize,
    pub defaults: RegisterOptions,
    /// What this server runs (version, networks, what `auto` resolves to).
    pub info: ServerInfo,
}

/// Most models one registration may name: each is focused and matched on the whole scene, so
/// the work grows with their number; a cell with more part types sends several requests.
pub const MAX_MODELS_PER_REQUEST: usize = 8;

pub struct Dispatcher {
    registry: Arc<Registry>,
    cameras: Arc<Cameras>,
    pipeline: Arc<Pipeline>,
    executor: Arc<Executor>,
    admission: Arc<Semaphore>,
    inflight: AtomicUsize,
    config: DispatchConfig,
    health: watch::Sender<Health>,
}

/// A request holding an admission permit: counted in flight until dropped.
struct Admitted<'a> {
    _permit: OwnedSemaphorePermit,
    inflight: &'a AtomicUsize,
}

impl Drop for Admitted<'_> {
    fn drop(&mut self) {
        metrics::inflight(self.inflight.fetch_sub(1, Ordering::AcqRel) - 1);
    }
}

impl Dispatcher {
    pub fn new(
        registry: Arc<Registry>,
        pipeline: Arc<Pipeline>,
        executor: Arc<Executor>,
        config: DispatchConfig,
    ) -> Self {
        let (health, _) = watch::channel(Health::Starting);
        Self {
            cameras: Arc::new(Cameras::new(registry.store())),
            registry,
            pipeline,
            executor,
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

    /// What this server runs.
    pub fn info(&self) -> &ServerInfo {
        &self.config.info
    }

    /// The largest scene accepted, in points.
    pub fn max_scene_points(&self) -> usize {
        self.config.max_scene_points
    }

    /// Requests currently being served.
    pub fn inflight(&self) -> usize {
        self.inflight.load(Ordering::Relaxed)
    }

    /// The deadline of a request: its own, or the configured default from now.
    pub fn deadline(&self, requested: Option<Instant>) -> Deadline {
        Deadline::at(requested.unwrap_or_else(|| Instant::now() + self.config.default_timeout))
    }

    /// What a request for `requested` runs here. Only the product's methods are served;
    /// the research configurations are `focusreg bench`'s.
    pub fn resolve(&self, requested: Method) -> Result<Resolved, ServiceError> {
        if !requested.is_product() {
            return Err(ServiceError::InvalidArgument(format!(
                "method {requested} is a research configuration (focusreg bench --method {requested}); the service runs {}",
                crate::pipeline::method::names(&Method::PRODUCT)
            )));
        }
        resolve(requested, self.config.info.loaded()).map_err(|e| ServiceError::Unavailable(e.to_string()))
    }

    /// Admission: a permit while serving, refused at once when full (a queue of waiting
    /// clients helps nobody on a robot cell) or not serving.
    fn admit(&self) -> Result<Admitted<'_>, ServiceError> {
        match self.health() {
            Health::Serving => {}
            Health::Starting => return Err(ServiceError::Unavailable("starting up".into())),
            Health::Draining => return Err(ServiceError::Unavailable("shutting down".into())),
        }
        let permit =
            Arc::clone(&self.admission).try_acquire_owned().map_err(|_| ServiceError::Overloaded {
                reason: format!("{} requests in flight", self.config.max_concurrent_requests),
                retry_after: Duration::from_secs(1),
            })?;
        metrics::inflight(self.inflight.fetch_add(1, Ordering::AcqRel) + 1);
        Ok(Admitted { _permit: permit, inflight: &self.inflight })
    }

    /// Registers a scene against one or several served models.
    #[tracing::instrument(name = "register", skip_all, fields(models = %call.model_ids.join(","), scene_bytes = call.scene.len_bytes()))]
    pub async fn register(&self, call: RegisterCall) -> Result<RegisterReply, ServiceError> {
        let _admitted = self.admit()?;
        let deadline = self.deadline(call.deadline);
        let runner = QueuedRunner::new(self, deadline);
        let primary = call.model_ids.first().cloned().unwrap_or_default();
        if super::faults::panic_requested(&primary) {
            runner
                .run(Lane::Scene, || -> Result<(), ServiceError> {
                    panic!("injected worker fault (FOCUSREG_TEST_FAULTS)")
                })
                .await?;
        }
        if super::faults::ort_panic_requested(&primary) {
            crate::learned::session_pool::arm_injected_panic();
        }
        let served = self.served_models(&call.model_ids)?;
        let asked = call.options;
        let resolved = self.resolve(asked.method)?;
        let defaults = &self.config.defaults;
        let opts = RegisterOptions {
            max_instances: asked.max_instances.filter(|&n| n > 0).unwrap_or(defaults.max_instances),
            min_confidence: asked.min_confidence.unwrap_or(defaults.min_confidence),
            focus: resolved.stages.focus,
            matching: resolved.stages.matching,
            deadline,
            ..*defaults
        };
        if !(0.0..=1.0).contains(&opts.min_confidence) {
            return Err(ServiceError::InvalidArgument(format!(
                "min_confidence must be in [0, 1], got {}",
                opts.min_confidence
            )));
        }
        let t0 = Instant::now();
        let (max_points, non_finite, remove_planes, frame) =
            (self.config.max_scene_points, asked.non_finite, opts.remove_planes, asked.frame);
        let models: Vec<(String, Arc<PreparedModel>)> =
            call.model_ids.iter().cloned().zip(served.iter().map(|s| Arc::clone(&s.model))).collect();
        let (input, include_scene) = (call.scene, call.include_scene);
        let (scenes, framed, warnings) = runner
            .run(Lane::Scene, move || {
                let decoded = input.decode(max_points, non_finite)?;
                let framed = frame.scene_in(decoded.cloud);
                if framed.cloud.is_empty() {
                    return Err(ServiceError::InvalidArgument(format!(
                        "no scene point lies inside the roi ({} outside)",
                        framed.outside_roi
                    )));
                }
                let warnings = model_scale_warnings(&framed.cloud, &models, frame.units);
                let prepared: Vec<&PreparedModel> = models.iter().map(|(_, m)| &**m).collect();
                let scenes =
                    prepare_scenes(&framed.cloud, decoded.acquisition, &prepared, remove_planes, deadline)
                        .map_err(|e| {
                            // A scene too small to prepare is most often one in other units: say so.
                            match ServiceError::from(crate::pipeline::PipelineError::from(e)) {
                                ServiceError::InvalidArgument(m) if !warnings.is_empty() => {
                                    ServiceError::InvalidArgument(format!("{m} ({})", warnings.join("; ")))
                                }
                                other => other,
                            }
                        })?;
                let cloud = include_scene.then(|| Arc::new(frame.cloud_out(&framed.cloud)));
                Ok((scenes, (decoded.dropped_points, framed.outside_roi, cloud), warnings))
            })
            .await?;
        let (dropped_points, outside_roi, cloud) = framed;
        let prepare_ms = t0.elapsed().as_secs_f64() * 1e3;
        let jobs = scenes.into_iter().zip(served.iter().map(|s| Arc::clone(&s.model))).collect();
        let mut registration = register_models_staged(&runner, jobs, &opts).await?;
        runner.account(&mut registration, prepare_ms);
        let symmetries: Vec<&[crate::geometry::Pose]> =
            served.iter().map(|s| &s.model.symmetries[..]).collect();
        registration.place_in(&frame, asked.sort, &symmetries);
        metrics::instances_returned(registration.instances.len());
        tracing::info!(
            instances = registration.instances.len(),
            method = %resolved.method,
            total_ms = registration.timing.total,
            queue_ms = registration.timing.queue,
            "registered"
        );
        Ok(RegisterReply {
            registration,
            method: resolved.method,
            models: call.model_ids.into_iter().zip(served.iter().map(|s| s.meta.version)).collect(),
            dropped_points,
            outside_roi,
            frame,
            sort: asked.sort,
            warnings,
            scene: cloud,
            camera: call.camera,
        })
    }

    /// The served versions of a request's models, refused when there are none, too many or
    /// repeats, or when one is unknown or not ready (named in the error).
    fn served_models(&self, ids: &[String]) -> Result<Vec<crate::service::registry::Served>, ServiceError> {
        if ids.is_empty() {
            return Err(ServiceError::InvalidArgument("no model: name at least one model id".into()));
        }
        if ids.len() > MAX_MODELS_PER_REQUEST {
            return Err(ServiceError::InvalidArgument(format!(
                "{} models named; one request registers at most {MAX_MODELS_PER_REQUEST}",
                ids.len()
            )));
        }
        if let Some((i, id)) = ids.iter().enumerate().find(|(i, id)| ids[..*i].contains(id)) {
            return Err(ServiceError::InvalidArgument(format!("model '{id}' is named twice (at {i})")));
        }
        ids.iter().map(|id| self.registry.get_ready(id)).collect()
    }

    /// Decodes a scene as a registration would (same limits, same non-finite policy), on the
    /// executor and within a deadline: what the viewer draws.
    pub async fn decode_scene(
        &self,
        input: SceneInput,
        non_finite: NonFinite,
        deadline: Option<Instant>,
    ) -> Result<DecodedScene, ServiceError> {
        let _admitted = self.admit()?;
        let runner = QueuedRunner::new(self, self.deadline(deadline));
        let max_points = self.config.max_scene_points;
        runner.run(Lane::Scene, move || input.decode(max_points, non_finite)).await
    }

    /// Stores an upload as a new version and prepares its features in the background.
    #[tracing::instrument(name = "upload", skip_all, fields(model = %id, bytes = bytes.len()))]
    pub async fn upload_model(
        &self,
        id: String,
        bytes: bytes::Bytes,
        format: Option<Format>,
        units: Units,
        deadline: Option<Instant>,
    ) -> Result<ModelView, ServiceError> {
        let admitted = self.admit()?;
        let deadline = self.deadline(deadline);
        // Decoding and storing run as one blocking task that does not depend on the request:
        // a request dropped while waiting (client gone, deadline) must not leave a stored
        // version pending for ever, never prepared and refusing every later upload of the id.
        // The preparation after it runs whatever happens to the request.
        let registry = Arc::clone(&self.registry);
        let (tx, rx) = oneshot::channel();
        tokio::task::spawn_blocking(move || {
            if deadline.expired() {
                let _ = tx.send(Err(ServiceError::DeadlineExceeded("before the upload was decoded".into())));
                return;
            }
            match registry.begin_upload(&id, &bytes, format, units) {
                Ok((view, task)) => {
                    publish_model_counts(&registry);
                    let _ = tx.send(Ok(view));
                    registry.complete(task);
                    publish_model_counts(&registry);
                }
                Err(e) => {
                    let _ = tx.send(Err(e));
                }
            }
        });
        let answer = tokio::time::timeout_at(deadline.instant().expect("a request deadline").into(), rx)
            .await
            .map_err(|_| ServiceError::DeadlineExceeded("while storing the upload".into()))?
            .map_err(|_| ServiceError::Internal("the upload task ended without an answer".into()))?;
        drop(admitted);
        answer
    }

    pub fn list_models(&self) -> Vec<ModelView> {
        self.registry.list()
    }

    pub fn get_model(&self, id: &str) -> Result<ModelView, ServiceError> {
        self.registry.get(id)
    }

    /// The served model's surface samples (model frame, metres): what the viewer places at
    /// each pose.
    pub fn model_points(&self, id: &str) -> Result<Arc<PreparedModel>, ServiceError> {
        self.registry.get_ready(id).map(|s| s.model)
    }

    #[tracing::instrument(name = "delete", skip_all, fields(model = %id))]
    pub async fn delete_model(&self, id: String) -> Result<(), ServiceError> {
        if self.health() == Health::Draining {
            return Err(ServiceError::Unavailable("shutting down".into()));
        }
        let registry = Arc::clone(&self.registry);
        tokio::task::spawn_blocking(move || {
            let r = registry.delete(&id);
            publish_model_counts(&registry);
            r
        })
        .await
        .map_err(|e| ServiceError::Internal(format!("delete task: {e}")))?
    }

    /// Stores (replacing) a named camera.
    #[tracing::instrument(name = "put_camera", skip_all, fields(camera = %id))]
    pub async fn put_camera(&self, id: String, spec: CameraSpec) -> Result<Camera, ServiceError> {
        let _admitted = self.admit()?;
        self.on_cameras(move |c| c.put(&id, spec)).await
    }

    pub async fn get_camera(&self, id: String) -> Result<Camera, ServiceError> {
        self.on_cameras(move |c| c.get(&id)).await
    }

    pub async fn list_cameras(&self) -> Result<Vec<Camera>, ServiceError> {
        self.on_cameras(|c| c.list()).await
    }

    #[tracing::instrument(name = "delete_camera", skip_all, fields(camera = %id))]
    pub async fn delete_camera(&self, id: String) -> Result<(), ServiceError> {
        let _admitted = self.admit()?;
        self.on_cameras(move |c| c.delete(&id)).await
    }

    /// A request's camera parts completed by the named camera `camera` (none: as they are),
    /// and which record was applied.
    pub async fn with_camera(
        &self,
        camera: &str,
        parts: CameraParts,
    ) -> Result<(CameraParts, Option<AppliedCamera>), ServiceError> {
        if camera.is_empty() {
            return Ok((parts, None));
        }
        let stored = self.get_camera(camera.to_string()).await?;
        let parts = parts.with_camera(camera, &stored.spec)?;
        Ok((parts, Some(AppliedCamera { id: stored.id, updated: stored.updated })))
    }

    /// Runs a camera store call on a blocking thread (files, the PostgreSQL client).
    async fn on_cameras<T: Send + 'static>(
        &self,
        f: impl FnOnce(&Cameras) -> Result<T, ServiceError> + Send + 'static,
    ) -> Result<T, ServiceError> {
        let cameras = Arc::clone(&self.cameras);
        tokio::task::spawn_blocking(move || f(&cameras))
            .await
            .map_err(|e| ServiceError::Internal(format!("camera task: {e}")))?
    }

    /// Runs one small registration of a built-in part through both lanes and every stage
    /// `auto` runs (the focusing network included), so that the first real request does not
    /// pay for cold caches and a broken build fails at start. Kept small (a one-part scene at
    /// a coarse camera), so the server is ready within seconds.
    pub async fn warm_up(&self) -> Result<(), ServiceError> {
        let t0 = Instant::now();
        let (model, points) = tokio::task::spawn_blocking(|| -> Result<_, ServiceError> {
            let mesh = crate::synth::shapes::builtin("nut").expect("built-in part");
            let model = PreparedModel::prepare(&mesh, &crate::model::PrepareParams::default())
                .map_err(|e| ServiceError::Internal(format!("warm-up model: {e}")))?;
            Ok((Arc::new(model), crate::synth::scene::warm_up_scene(&mesh)))
        })
        .await
        .map_err(|e| ServiceError::Internal(format!("warm-up: {e}")))??;
        let deadline = Deadline::after(Duration::from_secs(120));
        let runner = QueuedRunner::new(self, deadline);
        let resolved = resolve(Method::Auto, self.config.info.loaded()).expect("auto resolves");
        let opts = RegisterOptions {
            focus: resolved.stages.focus,
            matching: resolved.stages.matching,
            deadline,
            ..self.config.defaults
        };
        let m = Arc::clone(&model);
        let scene = runner
            .run(Lane::Scene, move || {
                let cloud = crate::cloud::PointCloud::new(points);
                prepare_scene(&cloud, &m, true, deadline)
                    .map(Arc::new)
                    .map_err(|e| ServiceError::Internal(e.to_string()))
            })
            .await?;
        let r = register_staged(&runner, scene, model, &opts).await?;
        tracing::info!(
            instances = r.instances.len(),
            method = %resolved.method,
            ms = t0.elapsed().as_secs_f64() * 1e3,
            "warm-up registration done"
        );
        Ok(())
    }
}

/// The scale warnings of a scene for each model (prefixed with the model's id when there are
/// several).
fn model_scale_warnings(
    cloud: &PointCloud,
    models: &[(String, Arc<PreparedModel>)],
    units: Units,
) -> Vec<String> {
    let mut all = Vec::new();
    for (id, m) in models {
        for w in scale_warnings(cloud, m.diameter, units) {
            all.push(if models.len() > 1 { format!("model '{id}': {w}") } else { w });
        }
    }
    all
}

/// Updates the model-count gauges.
pub fn publish_model_counts(registry: &Registry) {
    for (state, n) in registry.counts() {
        metrics::models(state.name(), n);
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

/// Runs the pipeline's work items on the executor, within one deadline, and records how long
/// they waited.
struct QueuedRunner<'a> {
    dispatcher: &'a Dispatcher,
    deadline: Deadline,
    waits: Mutex<QueueWaits>,
}

impl QueuedRunner<'_> {
    fn new(dispatcher: &Dispatcher, deadline: Deadline) -> QueuedRunner<'_> {
        QueuedRunner { dispatcher, deadline, waits: Mutex::new(QueueWaits::default()) }
    }

    /// The answer of a queued job, or DEADLINE_EXCEEDED when the deadline comes first.
    async fn wait<R>(&self, rx: Reply<R>) -> Result<Done<R>, ServiceError> {
        let until = self.deadline.instant().expect("a request deadline");
        tokio::time::timeout_at(until.into(), rx)
            .await
            .map_err(|_| ServiceError::DeadlineExceeded("while registering".into()))?
            .map_err(|_| ServiceError::Unavailable("the worker pool stopped".into()))?
    }

    /// Runs `work` on a worker of `lane`; its queue wait counts as preprocessing.
    async fn run<R: Send + 'static>(
        &self,
        lane: Lane,
        work: impl FnOnce() -> Result<R, ServiceError> + Send + 'static,
    ) -> Result<R, ServiceError> {
        let done = self.wait(self.dispatcher.executor.submit(lane, self.deadline, work)?).await?;
        self.waits.lock().expect("queue wait lock").preprocess += done.queue_wait.as_secs_f64() * 1e3;
        Ok(done.value)
    }

    /// Stage times are wall times; the waits for a worker go to `queue` instead. Records the
    /// stage metrics.
    fn account(&self, registration: &mut Registration, prepare_ms: f64) {
        let w = *self.waits.lock().expect("queue wait lock");
        let t = &mut registration.timing;
        t.queue = w.preprocess + w.focus + w.matching;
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
    }
}

impl StageRunner for QueuedRunner<'_> {
    type Error = ServiceError;

    async fn focus(&self, job: FocusJob) -> Result<FocusOutput, ServiceError> {
        let pipeline = Arc::clone(&self.dispatcher.pipeline);
        let done = self
            .wait(
                self.dispatcher
                    .executor
                    .submit(Lane::Scene, self.deadline, move || Ok(pipeline.focus_job(&job)?))?,
            )
            .await?;
        self.waits.lock().expect("queue wait lock").focus += done.queue_wait.as_secs_f64() * 1e3;
        Ok(done.value)
    }

    async fn reduce(&self, job: ReduceJob) -> Result<Arc<SceneData>, ServiceError> {
        self.run(Lane::Scene, move || Ok(Arc::new(Pipeline::reduce_job(&job)))).await
    }

    async fn match_proposals(&self, jobs: Vec<MatchJob>) -> Result<Vec<MatchOutcome>, ServiceError> {
        // Fan out: every proposal is its own item, so they spread over the workers beside
        // other requests' proposals.
        let receivers: Vec<_> = jobs
            .into_iter()
            .map(|j| {
                let pipeline = Arc::clone(&self.dispatcher.pipeline);
                self.dispatcher
                    .executor
                    .submit(Lane::Match, self.deadline, move || Ok(pipeline.match_job(&j)?))
            })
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
    use crate::service::executor::ExecutorConfig;
    use crate::service::registry::{ModelStatus, RegistryLimits};
    use crate::service::store::FsStore;

    fn dispatcher(dir: &std::path::Path) -> Dispatcher {
        let limits = RegistryLimits {
            max_models: 10,
            max_upload_bytes: 1 << 20,
            max_vertices: 100_000,
            max_faces: 100_000,
        };
        let store = Arc::new(FsStore::open(dir).unwrap());
        let (registry, _) = Registry::open(store, limits, PrepareParams::default()).unwrap();
        let executor = Arc::new(Executor::start(ExecutorConfig { workers: 1, max_queue_len: 8 }));
        let config = DispatchConfig {
            max_concurrent_requests: 4,
            default_timeout: Duration::from_secs(30),
            max_scene_points: 1 << 20,
            defaults: RegisterOptions::default(),
            info: ServerInfo::new(Vec::new(), "not loaded".into()),
        };
        let d = Dispatcher::new(Arc::new(registry), Arc::new(Pipeline::geometric()), executor, config);
        d.set_health(Health::Serving);
        d
    }

    fn nut_stl() -> Vec<u8> {
        let mut stl = Vec::new();
        write::stl(&mut stl, &crate::synth::shapes::builtin("nut").unwrap(), StlEncoding::Binary).unwrap();
        stl
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_upload_whose_request_is_dropped_is_still_prepared() {
        let dir = tempfile::tempdir().unwrap();
        let dispatcher = dispatcher(dir.path());
        // Polled once (the work starts), then dropped: the client went away.
        assert!(
            dispatcher
                .upload_model("nut".into(), nut_stl().into(), None, Units::M, None)
                .now_or_never()
                .is_none()
        );
        let t0 = Instant::now();
        loop {
            match dispatcher.get_model("nut").map(|v| v.status) {
                Ok(ModelStatus::Ready) => break,
                Ok(ModelStatus::Pending) => {}
                Err(ServiceError::NotFound { .. }) => {} // not stored yet
                other => panic!("{other:?}"),
            }
            assert!(t0.elapsed() < Duration::from_secs(60), "the dropped upload stayed pending");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn decoding_goes_through_admission_and_the_deadline() {
        let dir = tempfile::tempdir().unwrap();
        let d = dispatcher(dir.path());
        let scene = SceneInput::File(bytes::Bytes::from_static(b"0 0 1\n0 1 1\n1 0 1\n"));
        let ok = d.decode_scene(scene.clone(), NonFinite::Drop, None).await.unwrap();
        assert_eq!(ok.cloud.len(), 3);
        let past = Some(Instant::now() - Duration::from_millis(1));
        assert!(matches!(
            d.decode_scene(scene.clone(), NonFinite::Drop, past).await,
            Err(ServiceError::DeadlineExceeded(_))
        ));
        assert!(matches!(
            d.upload_model("nut".into(), nut_stl().into(), None, Units::M, past).await,
            Err(ServiceError::DeadlineExceeded(_))
        ));
        // Every admission permit taken: decoding and uploads are refused like registrations.
        let held: Vec<_> = (0..4).map(|_| d.admit().unwrap()).collect();
        assert!(matches!(
            d.decode_scene(scene, NonFinite::Drop, None).await,
            Err(ServiceError::Overloaded { .. })
        ));
        assert!(matches!(
            d.upload_model("nut".into(), nut_stl().into(), None, Units::M, None).await,
            Err(ServiceError::Overloaded { .. })
        ));
        drop(held);
        assert_eq!(d.inflight(), 0);
    }
}
