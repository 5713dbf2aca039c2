//! The model registry: which CAD models exist, which version of each is served, and their
//! prepared features.
//!
//! An upload is validated, stored as a new *pending* version and returned at once; its
//! features are computed in the background. Only when they are stored does the version become
//! the served one, in one swap, so requests keep using the old version until then. Requests hold
//! an `Arc` of the model they started with, so deleting or replacing a model under them is safe.
//!
//! Concurrency: readers (get, list, every registration) load an immutable [`Snapshot`] that
//! is replaced whole after a change, and never wait. Changes edit a copy under a short lock
//! that is never held across store I/O or feature computation; a version is *reserved* under
//! it, so two uploads of one id cannot both get the same number. Store I/O of one id is
//! serialised by a lock of that id only (an upload, its preparation and a delete of the same id
//! must reach the store in order), so a slow store (a PostgreSQL insert of a large upload)
//! holds up nothing but later writes of that id.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

use arc_swap::ArcSwap;

use super::error::ServiceError;
use super::store::{ModelStore, StoreError, StoredState, VersionMeta, now_rfc3339};
use crate::cloud::{Format, ReadOptions, Shape, Units, read_bytes, shape_to_metres};
use crate::geometry::transform::pose_to_row_major;
use crate::learned::ModelBranch;
use crate::model::store::{ModelFileError, decode, encode};
use crate::model::{FEATURE_VERSION, PrepareParams, PreparedModel};

/// Limits of what the registry accepts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegistryLimits {
    pub max_models: usize,
    pub max_upload_bytes: usize,
    pub max_vertices: usize,
    pub max_faces: usize,
}

impl RegistryLimits {
    /// How uploads are read: at most `max_vertices` points and `max_faces` faces.
    pub fn read_options(&self) -> ReadOptions {
        ReadOptions { max_points: self.max_vertices, max_faces: self.max_faces, ..ReadOptions::default() }
    }
}

/// Decodes a model upload (size limit, format detection, parsing within the vertex and face
/// limits) without storing anything: the upload path up to the store, and a fuzz target.
pub fn decode_upload(
    bytes: &[u8],
    format: Option<Format>,
    limits: &RegistryLimits,
) -> Result<(Shape, Format), ServiceError> {
    if bytes.len() > limits.max_upload_bytes {
        return Err(ServiceError::TooLarge {
            what: "model upload".into(),
            size: bytes.len() as u64,
            limit: limits.max_upload_bytes as u64,
        });
    }
    let shape = read_bytes(bytes, format, &limits.read_options())?;
    let detected = crate::cloud::detect_format(bytes, format)?;
    Ok((shape, detected))
}

/// Smallest and largest part diameter (bounding-box diagonal, metres) the registry accepts:
/// anything outside is a file in other units than declared.
pub const PART_DIAMETER_M: std::ops::RangeInclusive<f64> = 0.001..=5.0;

/// A decoded upload in metres, refused when its size is implausible in its declared units,
/// with the units that would make it plausible.
pub fn to_declared_units(shape: Shape, units: Units) -> Result<Shape, ServiceError> {
    let shape = shape_to_metres(shape, units);
    let points = match &shape {
        Shape::Mesh(m) => &m.vertices,
        Shape::Cloud(c) => &c.points,
    };
    let diameter = crate::scene::extent(points);
    if !PART_DIAMETER_M.contains(&diameter) {
        let number = diameter / units.metres();
        let likely = Units::likely_for_part(number);
        let hint = if likely == units {
            String::new()
        } else {
            format!(
                "; in {likely} it would be {:.3} m: upload it with units={likely}",
                number * likely.metres()
            )
        };
        return Err(ServiceError::InvalidArgument(format!(
            "the model spans {number:.4} {units} ({diameter:.4} m), outside the {} mm - {} m a part may span{hint}",
            PART_DIAMETER_M.start() * 1e3,
            PART_DIAMETER_M.end()
        )));
    }
    Ok(shape)
}

/// The served version of a model.
#[derive(Clone)]
pub struct Served {
    pub meta: VersionMeta,
    pub model: Arc<PreparedModel>,
}

/// A model's status as the API reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum ModelStatus {
    /// Stored, features being computed (or, in a shared store, not loaded here yet).
    Pending,
    Ready,
    /// The newest version could not be prepared; see `error`.
    Failed,
}

impl ModelStatus {
    pub const ALL: [ModelStatus; 3] = [ModelStatus::Pending, ModelStatus::Ready, ModelStatus::Failed];

    pub fn name(self) -> &'static str {
        match self {
            ModelStatus::Pending => "pending",
            ModelStatus::Ready => "ready",
            ModelStatus::Failed => "failed",
        }
    }
}

/// One model id: the served version and the newest one (the same, or a newer pending/failed).
#[derive(Clone)]
struct Record {
    serving: Option<Served>,
    newest: VersionMeta,
    /// Which upload `newest` came from: a preparation whose upload was superseded or deleted
    /// (even by one that reused the version number) finds another token and stores nothing.
    token: u64,
}

/// What readers see: every model, immutable once published.
type Snapshot = BTreeMap<String, Record>;

/// A model as reported by the API.
#[derive(Debug, Clone, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct ModelView {
    pub id: String,
    /// Served version, or the newest when none is served yet.
    pub version: u64,
    pub status: ModelStatus,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    pub diameter_m: Option<f64>,
    pub voxel_size_m: Option<f64>,
    pub num_vertices: u64,
    pub num_faces: u64,
    pub num_samples: Option<u64>,
    pub feature_version: u32,
    pub created: String,
    /// The newest version while it is not the served one (a re-upload in progress or failed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pending_version: Option<u64>,
    pub source_format: String,
    /// Units the file was uploaded in: `m`, `cm`, `mm` or `in` (features and poses work in
    /// metres inside).
    #[schema(value_type = String)]
    pub units: Units,
    /// Model-frame transforms (16 numbers, row-major, metres) under which the part looks the
    /// same, found at upload; poses are returned as the canonical one of each such set.
    pub symmetries: Vec<Vec<f64>>,
}

/// Features to compute for a stored version.
pub struct PrepareTask {
    pub meta: VersionMeta,
    source: Arc<Shape>,
    token: u64,
}

/// The registry over a store.
pub struct Registry {
    store: Arc<dyn ModelStore>,
    snapshot: ArcSwap<Snapshot>,
    /// Held only to edit a copy of the snapshot (and the reservations) and publish it.
    changes: Mutex<BTreeMap<String, u64>>,
    /// Serialises store I/O per id (see the module comment).
    id_locks: Mutex<BTreeMap<String, Arc<Mutex<()>>>>,
    tokens: AtomicU64,
    limits: RegistryLimits,
    params: PrepareParams,
    /// The networks whose model branch is part of every model's precomputed features, set
    /// once at start-up.
    branches: OnceLock<Vec<Arc<dyn ModelBranch>>>,
}

/// Model ids: 1-64 characters of `A-Z a-z 0-9 . _ -`, not starting with `.` or `-`; ids are
/// directory names in the store, so nothing else (no `/`, no `..`) may get through.
pub fn validate_id(id: &str) -> Result<(), ServiceError> {
    validate_id_of("model", id)
}

/// [`validate_id`] for ids of other things (`what`: "camera").
pub fn validate_id_of(what: &str, id: &str) -> Result<(), ServiceError> {
    let ok = !id.is_empty()
        && id.len() <= 64
        && !id.starts_with(['.', '-'])
        && id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'.' || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(ServiceError::InvalidArgument(format!(
            "invalid {what} id {id:?}: use 1-64 characters of A-Z a-z 0-9 . _ - (not starting with . or -)"
        )))
    }
}

pub(crate) fn store_err(e: StoreError) -> ServiceError {
    match e {
        StoreError::Conflict(m) => ServiceError::AlreadyExists(m),
        StoreError::Backend(m) => ServiceError::Unavailable(format!("model store: {m}")),
        e => ServiceError::Internal(format!("model store: {e}")),
    }
}

impl Registry {
    /// Loads what the store holds. Versions whose features are missing (a crash during
    /// preparation) or from an older build are returned as tasks to recompute; corrupt ones
    /// are marked failed with the reason, never fatal.
    pub fn open(
        store: Arc<dyn ModelStore>,
        limits: RegistryLimits,
        params: PrepareParams,
    ) -> Result<(Self, Vec<PrepareTask>), ServiceError> {
        let reg = Self {
            store,
            snapshot: ArcSwap::from_pointee(Snapshot::new()),
            changes: Mutex::new(BTreeMap::new()),
            id_locks: Mutex::new(BTreeMap::new()),
            tokens: AtomicU64::new(1),
            limits,
            params,
            branches: OnceLock::new(),
        };
        let mut tasks = Vec::new();
        let mut snapshot = Snapshot::new();
        for stored in reg.store.list().map_err(store_err)? {
            for (version, why) in &stored.broken {
                tracing::error!(id = %stored.id, version, "unreadable model metadata: {why}");
            }
            let Some(newest) = stored.versions.last().cloned() else { continue };
            let token = reg.next_token();
            let mut record = Record { serving: None, newest: newest.clone(), token };
            if let Some(cur) = stored.current.and_then(|v| stored.versions.iter().find(|m| m.version == v)) {
                match reg.load_served(cur) {
                    Ok(Some(served)) => record.serving = Some(served),
                    Ok(None) => match reg.recompute_task(cur, token) {
                        Ok(task) => tasks.push(task),
                        // The source cannot be prepared again (corrupt): the model is failed.
                        Err(reason) if cur.version == newest.version => {
                            record.newest.state = StoredState::Failed { reason }
                        }
                        Err(_) => {}
                    },
                    Err(reason) => {
                        tracing::error!(id = %cur.id, version = cur.version, "stored model unusable: {reason}");
                        reg.mark_failed_meta(cur, &reason);
                        if cur.version == newest.version {
                            record.newest.state = StoredState::Failed { reason };
                        }
                    }
                }
            }
            if newest.state == StoredState::Pending
                && record.newest.state == StoredState::Pending
                && record.serving.as_ref().is_none_or(|s| s.meta.version != newest.version)
            {
                match reg.recompute_task(&newest, token) {
                    Ok(task) => tasks.push(task),
                    Err(reason) => record.newest.state = StoredState::Failed { reason },
                }
            }
            snapshot.insert(stored.id.clone(), record);
        }
        reg.snapshot.store(Arc::new(snapshot));
        Ok((reg, tasks))
    }

    fn next_token(&self) -> u64 {
        self.tokens.fetch_add(1, Ordering::Relaxed)
    }

    /// The store-I/O lock of one id.
    fn id_lock(&self, id: &str) -> Arc<Mutex<()>> {
        let mut locks = self.id_locks.lock().unwrap_or_else(|p| p.into_inner());
        Arc::clone(locks.entry(id.to_string()).or_default())
    }

    /// Edits a copy of the snapshot and publishes it (short: no I/O in `f`).
    fn publish<T>(&self, f: impl FnOnce(&mut Snapshot, &mut BTreeMap<String, u64>) -> T) -> T {
        let mut reserved = self.changes.lock().unwrap_or_else(|p| p.into_inner());
        let mut next = Snapshot::clone(&self.snapshot.load());
        let out = f(&mut next, &mut reserved);
        self.snapshot.store(Arc::new(next));
        out
    }

    /// Reads and verifies a version's features; `Ok(None)` when they must be recomputed.
    fn load_served(&self, meta: &VersionMeta) -> Result<Option<Served>, String> {
        let Some(bytes) = self.store.load_features(&meta.id, meta.version).map_err(|e| e.to_string())? else {
            return Ok(None);
        };
        match decode(&bytes) {
            Ok(model) => Ok(Some(Served { meta: meta.clone(), model: Arc::new(model) })),
            Err(ModelFileError::FeatureVersion { found, expected }) => {
                tracing::info!(id = %meta.id, found, expected, "features from another build: recomputing");
                Ok(None)
            }
            Err(e) => Err(format!("stored features: {e}")),
        }
    }

    /// The task that prepares a stored version again; when its source is unusable, the version
    /// is marked failed in the store and the reason returned.
    fn recompute_task(&self, meta: &VersionMeta, token: u64) -> Result<PrepareTask, String> {
        match self.store.load_source(meta).map_err(|e| e.to_string()).and_then(|bytes| {
            read_bytes(&bytes, Format::from_extension(&meta.source_format), &self.read_options())
                .map_err(|e| e.to_string())
                // Scaled only: the plausibility check is an upload's, and a version stored
                // before it (or before its bounds changed) must not be lost on recompute.
                .map(|shape| shape_to_metres(shape, meta.units))
        }) {
            Ok(shape) => Ok(PrepareTask { meta: meta.clone(), source: Arc::new(shape), token }),
            Err(reason) => {
                tracing::error!(id = %meta.id, version = meta.version, "stored source unusable: {reason}");
                self.mark_failed_meta(meta, &reason);
                Err(format!("stored source: {reason}"))
            }
        }
    }

    fn mark_failed_meta(&self, meta: &VersionMeta, reason: &str) {
        let mut m = meta.clone();
        m.state = StoredState::Failed { reason: reason.to_string() };
        if let Err(e) = self.store.update_meta(&m) {
            tracing::error!(id = %meta.id, "cannot record failure: {e}");
        }
    }

    fn read_options(&self) -> ReadOptions {
        self.limits.read_options()
    }

    /// Validates an upload, stores it as a new pending version and returns the task that
    /// prepares it. Runs file parsing and store I/O, so call it from a blocking thread.
    pub fn begin_upload(
        &self,
        id: &str,
        bytes: &[u8],
        format: Option<Format>,
        units: Units,
    ) -> Result<(ModelView, PrepareTask), ServiceError> {
        validate_id(id)?;
        let (shape, detected) = decode_upload(bytes, format, &self.limits)?;
        let shape = to_declared_units(shape, units)?;
        let (num_vertices, num_faces) = match &shape {
            Shape::Mesh(m) => (m.vertices.len() as u64, m.faces.len() as u64),
            Shape::Cloud(c) => (c.len() as u64, 0),
        };
        // Reserve the version: short, in memory.
        let version = {
            let snapshot = self.snapshot.load();
            let mut reserved = self.changes.lock().unwrap_or_else(|p| p.into_inner());
            if let Some(v) = reserved.get(id) {
                return Err(ServiceError::AlreadyExists(format!(
                    "model '{id}' version {v} is being stored; retry when it is ready"
                )));
            }
            let version = match snapshot.get(id) {
                Some(r) if r.newest.state == StoredState::Pending => {
                    return Err(ServiceError::AlreadyExists(format!(
                        "model '{id}' version {} is still being prepared; retry when it is ready",
                        r.newest.version
                    )));
                }
                Some(r) => r.newest.version + 1,
                None => {
                    let count =
                        snapshot.len() + reserved.keys().filter(|k| !snapshot.contains_key(*k)).count();
                    if count >= self.limits.max_models {
                        return Err(ServiceError::TooLarge {
                            what: "models in the registry".into(),
                            size: count as u64 + 1,
                            limit: self.limits.max_models as u64,
                        });
                    }
                    1
                }
            };
            reserved.insert(id.to_string(), version);
            version
        };
        let meta = VersionMeta {
            id: id.to_string(),
            version,
            created: now_rfc3339(),
            source_format: detected.extension().to_string(),
            units,
            source_bytes: bytes.len() as u64,
            source_crc32: crc32fast::hash(bytes),
            num_vertices,
            num_faces,
            state: StoredState::Pending,
        };
        let token = self.next_token();
        let lock = self.id_lock(id);
        let _io = lock.lock().unwrap_or_else(|p| p.into_inner());
        let stored = self.store.put_version(&meta, bytes).map_err(store_err);
        let view = self.publish(|snap, reserved| {
            reserved.remove(id);
            stored.map(|_| {
                let serving = snap.get(id).and_then(|r| r.serving.clone());
                snap.insert(id.to_string(), Record { serving, newest: meta.clone(), token });
                view_of(id, snap.get(id).expect("just inserted"))
            })
        })?;
        Ok((view, PrepareTask { meta, source: Arc::new(shape), token }))
    }

    /// Makes these networks' model branches part of the features computed from now on (set
    /// once, at start-up, before any preparation runs).
    pub fn set_branches(&self, branches: Vec<Arc<dyn ModelBranch>>) {
        let _ = self.branches.set(branches);
    }

    fn branches(&self) -> &[Arc<dyn ModelBranch>] {
        self.branches.get().map_or(&[], Vec::as_slice)
    }

    /// Whether `task` is still the newest upload of its id.
    fn is_current(&self, task_id: &str, token: u64) -> bool {
        self.snapshot.load().get(task_id).is_some_and(|r| r.token == token)
    }

    /// Computes a task's features (CPU heavy: call from a blocking thread), stores them and
    /// swaps the version in; on failure the version is marked failed and the served one stays.
    pub fn complete(&self, task: PrepareTask) {
        let PrepareTask { mut meta, source, token } = task;
        let delay = super::faults::prepare_delay();
        if !delay.is_zero() {
            tracing::warn!(id = %meta.id, ?delay, "test fault: delaying the preparation");
            std::thread::sleep(delay);
        }
        // A panic while preparing (a bug on some input) fails this version, not the process,
        // and never leaves it pending for ever.
        let prepared = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| match &*source {
            Shape::Mesh(m) => PreparedModel::prepare(m, &self.params)
                .map(|p| p.find_symmetries(m))
                .map_err(|e| e.to_string()),
            Shape::Cloud(c) => PreparedModel::prepare_cloud(c, &self.params).map_err(|e| e.to_string()),
        }))
        .unwrap_or_else(|_| Err("internal error: model preparation panicked".into()));
        if let Ok(model) = &prepared {
            for b in self.branches() {
                // Not fatal: the network computes the branch at the first request otherwise.
                if let Err(e) = b.prepare(model) {
                    tracing::warn!(id = %meta.id, network = b.network_id(), error = %e, "model branch failed");
                }
            }
        }
        let lock = self.id_lock(&meta.id);
        let _io = lock.lock().unwrap_or_else(|p| p.into_inner());
        // Deleted, or superseded while preparing: nothing to store or swap in.
        if !self.is_current(&meta.id, token) {
            return;
        }
        let result = prepared.and_then(|model| {
            self.store.put_features(&meta.id, meta.version, &encode(&model)).map_err(|e| e.to_string())?;
            self.store_branches(&meta, &model);
            meta.state = StoredState::Ready;
            self.store
                .update_meta(&meta)
                .and_then(|_| self.store.set_current(&meta.id, meta.version))
                .map_err(|e| format!("storing: {e}"))?;
            Ok(model)
        });
        let old = self.publish(|snap, _| {
            let record = snap.get_mut(&meta.id).filter(|r| r.token == token)?;
            match result {
                Ok(model) => {
                    let old = record.serving.replace(Served { meta: meta.clone(), model: Arc::new(model) });
                    record.newest = meta.clone();
                    // (A shared store's watcher may have loaded this very version already.)
                    old.filter(|o| o.meta.version != meta.version)
                }
                Err(reason) => {
                    tracing::warn!(id = %meta.id, version = meta.version, "model preparation failed: {reason}");
                    self.mark_failed_meta(&meta, &reason);
                    meta.state = StoredState::Failed { reason };
                    record.newest = meta.clone();
                    None
                }
            }
        });
        if let Some(old) = old {
            for b in self.branches() {
                b.forget(&old.model);
            }
            if let Err(e) = self.store.remove_version(&old.meta.id, old.meta.version) {
                tracing::warn!(id = %old.meta.id, version = old.meta.version, "old version not removed: {e}");
            }
        }
    }

    /// Stores the networks' features of a version beside it (best effort: what is missing is
    /// computed again at the next start).
    fn store_branches(&self, meta: &VersionMeta, model: &PreparedModel) {
        for b in self.branches() {
            if let Some(bytes) = b.export(model)
                && let Err(e) = self.store.put_extra(&meta.id, meta.version, b.network_id(), &bytes)
            {
                tracing::warn!(id = %meta.id, network = b.network_id(), "network features not stored: {e}");
            }
        }
    }

    /// Gives every served model the networks' features: read back from the store where they
    /// were stored, computed (and stored) where not. Run once at start-up, in the background,
    /// after [`Self::set_branches`].
    pub fn restore_branches(&self) {
        let snapshot = self.snapshot.load_full();
        for served in snapshot.values().filter_map(|r| r.serving.as_ref()) {
            let meta = &served.meta;
            for b in self.branches() {
                let stored = self.store.load_extra(&meta.id, meta.version, b.network_id());
                match stored.map(|s| s.map(|bytes| b.import(&served.model, &bytes))) {
                    Ok(Some(Ok(()))) => continue,
                    Ok(Some(Err(e))) => {
                        tracing::warn!(id = %meta.id, error = %e, "stored network features unusable")
                    }
                    Ok(None) => {}
                    Err(e) => tracing::warn!(id = %meta.id, "reading network features: {e}"),
                }
                match b.prepare(&served.model) {
                    Ok(()) => {
                        let lock = self.id_lock(&meta.id);
                        let _io = lock.lock().unwrap_or_else(|p| p.into_inner());
                        if self.snapshot.load().get(&meta.id).is_some() {
                            self.store_branches(meta, &served.model);
                        }
                    }
                    Err(e) => {
                        tracing::warn!(id = %meta.id, network = b.network_id(), error = %e, "model branch failed")
                    }
                }
            }
        }
    }

    /// The served model of `id`.
    /// The store the registry keeps its models in (named cameras live there too).
    pub fn store(&self) -> Arc<dyn ModelStore> {
        Arc::clone(&self.store)
    }

    pub fn get_ready(&self, id: &str) -> Result<Served, ServiceError> {
        validate_id(id)?;
        let snapshot = self.snapshot.load();
        let r = snapshot.get(id).ok_or_else(|| ServiceError::model_not_found(id))?;
        r.serving
            .clone()
            .ok_or_else(|| ServiceError::NotReady { id: id.to_string(), state: status_of(r).name().into() })
    }

    pub fn get(&self, id: &str) -> Result<ModelView, ServiceError> {
        validate_id(id)?;
        self.snapshot.load().get(id).map(|r| view_of(id, r)).ok_or_else(|| ServiceError::model_not_found(id))
    }

    pub fn list(&self) -> Vec<ModelView> {
        self.snapshot.load().iter().map(|(id, r)| view_of(id, r)).collect()
    }

    /// Removes a model; requests already running keep their copy. Store I/O, so call it from
    /// a blocking thread.
    pub fn delete(&self, id: &str) -> Result<(), ServiceError> {
        validate_id(id)?;
        let lock = self.id_lock(id);
        let _io = lock.lock().unwrap_or_else(|p| p.into_inner());
        let removed = self.publish(|snap, _| snap.remove(id));
        let Some(removed) = removed else { return Err(ServiceError::model_not_found(id)) };
        if let Some(served) = &removed.serving {
            for b in self.branches() {
                b.forget(&served.model);
            }
        }
        self.store.delete_model(id).map_err(store_err)
    }

    /// Follows what other replicas did to a shared store: versions served there are loaded
    /// here (their stored features, never computed again), newer pending or failed versions
    /// are shown, and models deleted there are dropped. Blocking (store reads, outside any
    /// lock); returns whether anything changed.
    pub fn sync(&self) -> Result<bool, ServiceError> {
        let known: BTreeMap<String, (Option<u64>, u64)> = self
            .snapshot
            .load()
            .iter()
            .map(|(id, r)| (id.clone(), (r.serving.as_ref().map(|s| s.meta.version), r.newest.version)))
            .collect();
        let stored = self.store.list().map_err(store_err)?;
        // Load new served versions (features can be megabytes), and their networks' features.
        let mut loaded: BTreeMap<String, Served> = BTreeMap::new();
        for s in &stored {
            let Some(cur) = s.current.and_then(|v| s.versions.iter().find(|m| m.version == v)) else {
                continue;
            };
            if known.get(&s.id).is_some_and(|(serving, _)| *serving == Some(cur.version)) {
                continue;
            }
            match self.load_served(cur) {
                Ok(Some(served)) => {
                    for b in self.branches() {
                        if let Ok(Some(bytes)) = self.store.load_extra(&cur.id, cur.version, b.network_id()) {
                            let _ = b.import(&served.model, &bytes);
                        }
                    }
                    loaded.insert(s.id.clone(), served);
                }
                Ok(None) => {
                    tracing::warn!(id = %cur.id, version = cur.version, "served elsewhere but its features are not usable here")
                }
                Err(reason) => {
                    tracing::error!(id = %cur.id, version = cur.version, "stored model unusable: {reason}")
                }
            }
        }
        let changed = self.publish(|records, _| {
            let mut changed = false;
            for s in &stored {
                let Some(newest) = s.versions.last() else { continue };
                let served = loaded.remove(&s.id);
                match records.get_mut(&s.id) {
                    // Deleted and uploaded again elsewhere: versions started again from 1.
                    Some(r) if newest.version < r.newest.version => {
                        *r = Record { serving: served, newest: newest.clone(), token: self.next_token() };
                        changed = true;
                    }
                    Some(r) => {
                        if let Some(served) = served
                            && r.serving.as_ref().is_none_or(|cur| cur.meta.version < served.meta.version)
                        {
                            r.serving = Some(served);
                            changed = true;
                        }
                        if newest.version >= r.newest.version && *newest != r.newest {
                            r.newest = newest.clone();
                            changed = true;
                        }
                    }
                    None => {
                        let token = self.next_token();
                        records
                            .insert(s.id.clone(), Record { serving: served, newest: newest.clone(), token });
                        changed = true;
                    }
                }
            }
            // Deleted elsewhere: gone from the listing, and untouched here since it was taken.
            let listed: BTreeSet<&str> = stored.iter().map(|s| s.id.as_str()).collect();
            for (id, (_, newest)) in &known {
                if !listed.contains(id.as_str())
                    && records.get(id).is_some_and(|r| r.newest.version == *newest)
                {
                    records.remove(id);
                    changed = true;
                }
            }
            changed
        });
        Ok(changed)
    }

    pub fn limits(&self) -> &RegistryLimits {
        &self.limits
    }

    /// Model counts by status (for metrics).
    pub fn counts(&self) -> BTreeMap<ModelStatus, usize> {
        let mut out: BTreeMap<ModelStatus, usize> = ModelStatus::ALL.iter().map(|s| (*s, 0)).collect();
        for r in self.snapshot.load().values() {
            *out.entry(status_of(r)).or_default() += 1;
        }
        out
    }
}

fn status_of(r: &Record) -> ModelStatus {
    match (&r.serving, &r.newest.state) {
        (Some(_), _) => ModelStatus::Ready,
        // Ready in a shared store, its features not loaded here yet: not servable here.
        (None, StoredState::Ready | StoredState::Pending) => ModelStatus::Pending,
        (None, StoredState::Failed { .. }) => ModelStatus::Failed,
    }
}

fn view_of(id: &str, r: &Record) -> ModelView {
    let shown = r.serving.as_ref().map_or(&r.newest, |s| &s.meta);
    let model = r.serving.as_ref().map(|s| &s.model);
    ModelView {
        id: id.to_string(),
        version: shown.version,
        status: status_of(r),
        error: match &r.newest.state {
            StoredState::Failed { reason } => Some(reason.clone()),
            _ => None,
        },
        diameter_m: model.map(|m| m.diameter),
        voxel_size_m: model.map(|m| m.voxel),
        num_vertices: shown.num_vertices,
        num_faces: shown.num_faces,
        num_samples: model.map(|m| m.samples.len() as u64),
        feature_version: FEATURE_VERSION,
        created: shown.created.clone(),
        pending_version: (r.newest.version != shown.version).then_some(r.newest.version),
        source_format: shown.source_format.clone(),
        units: shown.units,
        symmetries: model
            .map(|m| m.symmetries.iter().map(|s| pose_to_row_major(s).to_vec()).collect())
            .unwrap_or_default(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::{StlEncoding, write};
    use crate::service::store::FsStore;
    use crate::synth::shapes::builtin;

    fn limits() -> RegistryLimits {
        RegistryLimits { max_models: 3, max_upload_bytes: 1 << 20, max_vertices: 100_000, max_faces: 100_000 }
    }

    fn stl(name: &str) -> Vec<u8> {
        let mut out = Vec::new();
        write::stl(&mut out, &builtin(name).unwrap(), StlEncoding::Binary).unwrap();
        out
    }

    #[test]
    fn upload_prepare_swap_reload_delete() {
        let dir = tempfile::tempdir().unwrap();
        let open = || {
            Registry::open(Arc::new(FsStore::open(dir.path()).unwrap()), limits(), PrepareParams::default())
        };
        let (reg, tasks) = open().unwrap();
        assert!(tasks.is_empty());
        let (view, task) = reg.begin_upload("nut", &stl("nut"), None, Units::M).unwrap();
        assert_eq!((view.version, view.status.name(), view.source_format.as_str()), (1, "pending", "stl"));
        assert!(matches!(reg.get_ready("nut"), Err(ServiceError::NotReady { .. })));
        // A second upload while the first is pending conflicts.
        assert!(matches!(
            reg.begin_upload("nut", &stl("nut"), None, Units::M),
            Err(ServiceError::AlreadyExists(_))
        ));
        reg.complete(task);
        let v1 = reg.get_ready("nut").unwrap();
        assert_eq!(v1.meta.version, 1);
        // Re-upload: version 2 pending while version 1 keeps serving.
        let (view, task) = reg.begin_upload("nut", &stl("tee"), None, Units::M).unwrap();
        assert_eq!((view.version, view.pending_version, view.status.name()), (1, Some(2), "ready"));
        assert_eq!(reg.get_ready("nut").unwrap().meta.version, 1);
        reg.complete(task);
        assert_eq!(reg.get_ready("nut").unwrap().meta.version, 2);
        drop(reg);
        // Restart: the registry comes back with version 2 served, nothing to recompute.
        let (reg, tasks) = open().unwrap();
        assert!(tasks.is_empty());
        let served = reg.get_ready("nut").unwrap();
        assert_eq!(served.meta.version, 2);
        assert_eq!(served.model.num_faces, builtin("tee").unwrap().faces.len());
        reg.delete("nut").unwrap();
        assert!(matches!(reg.get("nut"), Err(ServiceError::NotFound { .. })));
        let (reg, _) = open().unwrap();
        assert!(reg.list().is_empty());
    }

    #[test]
    fn bad_uploads_are_rejected_and_store_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let (reg, _) =
            Registry::open(Arc::new(FsStore::open(dir.path()).unwrap()), limits(), PrepareParams::default())
                .unwrap();
        for bad in ["", "../x", "a/b", ".hidden", &"x".repeat(65)] {
            assert!(
                matches!(
                    reg.begin_upload(bad, &stl("nut"), None, Units::M),
                    Err(ServiceError::InvalidArgument(_))
                ),
                "{bad:?}"
            );
        }
        assert!(matches!(
            reg.begin_upload("junk", b"not a mesh at all \x00\x01", None, Units::M),
            Err(ServiceError::InvalidArgument(_))
        ));
        let huge = vec![0u8; (1 << 20) + 1];
        assert!(matches!(reg.begin_upload("big", &huge, None, Units::M), Err(ServiceError::TooLarge { .. })));
        for id in ["a", "b", "c"] {
            let (_, t) = reg.begin_upload(id, &stl("box"), None, Units::M).unwrap();
            reg.complete(t);
        }
        assert!(matches!(
            reg.begin_upload("d", &stl("box"), None, Units::M),
            Err(ServiceError::TooLarge { .. })
        ));
        assert_eq!(reg.list().len(), 3);
    }

    /// A store on a disk that fills up (writes of sources or of features fail with ENOSPC), or
    /// a slow database (every write of a source or features takes `delay`).
    struct FullDisk {
        inner: FsStore,
        sources_fail: std::sync::atomic::AtomicBool,
        features_fail: std::sync::atomic::AtomicBool,
        delay: std::time::Duration,
    }

    fn enospc(what: &str) -> StoreError {
        StoreError::Io { path: what.into(), source: std::io::Error::from_raw_os_error(28) }
    }

    impl ModelStore for FullDisk {
        fn list(&self) -> Result<Vec<crate::service::store::StoredModel>, StoreError> {
            self.inner.list()
        }
        fn put_version(&self, meta: &VersionMeta, source: &[u8]) -> Result<(), StoreError> {
            std::thread::sleep(self.delay);
            if self.sources_fail.load(std::sync::atomic::Ordering::Relaxed) {
                return Err(enospc("source"));
            }
            self.inner.put_version(meta, source)
        }
        fn update_meta(&self, meta: &VersionMeta) -> Result<(), StoreError> {
            self.inner.update_meta(meta)
        }
        fn put_features(&self, id: &str, version: u64, features: &[u8]) -> Result<(), StoreError> {
            std::thread::sleep(self.delay);
            if self.features_fail.load(std::sync::atomic::Ordering::Relaxed) {
                return Err(enospc("features"));
            }
            self.inner.put_features(id, version, features)
        }
        fn load_features(&self, id: &str, version: u64) -> Result<Option<Vec<u8>>, StoreError> {
            self.inner.load_features(id, version)
        }
        fn load_source(&self, meta: &VersionMeta) -> Result<Vec<u8>, StoreError> {
            self.inner.load_source(meta)
        }
        fn put_extra(&self, id: &str, version: u64, name: &str, bytes: &[u8]) -> Result<(), StoreError> {
            self.inner.put_extra(id, version, name, bytes)
        }
        fn load_extra(&self, id: &str, version: u64, name: &str) -> Result<Option<Vec<u8>>, StoreError> {
            self.inner.load_extra(id, version, name)
        }
        fn set_current(&self, id: &str, version: u64) -> Result<(), StoreError> {
            self.inner.set_current(id, version)
        }
        fn put_camera(&self, id: &str, record: &[u8]) -> Result<(), StoreError> {
            self.inner.put_camera(id, record)
        }
        fn load_camera(&self, id: &str) -> Result<Option<Vec<u8>>, StoreError> {
            self.inner.load_camera(id)
        }
        fn list_cameras(&self) -> Result<Vec<(String, Vec<u8>)>, StoreError> {
            self.inner.list_cameras()
        }
        fn delete_camera(&self, id: &str) -> Result<bool, StoreError> {
            self.inner.delete_camera(id)
        }
        fn remove_version(&self, id: &str, version: u64) -> Result<(), StoreError> {
            self.inner.remove_version(id, version)
        }
        fn delete_model(&self, id: &str) -> Result<(), StoreError> {
            self.inner.delete_model(id)
        }
    }

    #[test]
    fn a_full_disk_fails_the_upload_cleanly_and_keeps_the_served_version() {
        use std::sync::atomic::Ordering::Relaxed;
        let dir = tempfile::tempdir().unwrap();
        let store = Arc::new(FullDisk {
            inner: FsStore::open(dir.path()).unwrap(),
            sources_fail: false.into(),
            features_fail: false.into(),
            delay: std::time::Duration::ZERO,
        });
        let (reg, _) = Registry::open(store.clone(), limits(), PrepareParams::default()).unwrap();
        let (_, t) = reg.begin_upload("nut", &stl("nut"), None, Units::M).unwrap();
        reg.complete(t);
        // The source of a new version does not fit: the upload fails, nothing changes.
        store.sources_fail.store(true, Relaxed);
        match reg.begin_upload("nut", &stl("tee"), None, Units::M) {
            Err(ServiceError::Internal(m)) => assert!(m.contains("No space left"), "{m}"),
            other => panic!("{:?}", other.map(|(v, _)| v)),
        }
        assert!(matches!(
            reg.begin_upload("new", &stl("box"), None, Units::M),
            Err(ServiceError::Internal(_))
        ));
        assert!(matches!(reg.get("new"), Err(ServiceError::NotFound { .. })));
        assert_eq!(reg.get("nut").unwrap().pending_version, None);
        // The source fits but the features do not: that version fails, version 1 still serves.
        store.sources_fail.store(false, Relaxed);
        store.features_fail.store(true, Relaxed);
        let (_, t) = reg.begin_upload("nut", &stl("tee"), None, Units::M).unwrap();
        reg.complete(t);
        let v = reg.get("nut").unwrap();
        assert_eq!((v.status.name(), v.version, v.pending_version), ("ready", 1, Some(2)));
        assert!(v.error.unwrap().contains("No space left"));
        assert_eq!(reg.get_ready("nut").unwrap().meta.version, 1);
        // Space again: the next upload goes through.
        store.features_fail.store(false, Relaxed);
        let (_, t) = reg.begin_upload("nut", &stl("tee"), None, Units::M).unwrap();
        reg.complete(t);
        assert_eq!(reg.get_ready("nut").unwrap().meta.version, 3);
    }

    #[test]
    fn interrupted_preparation_resumes_and_corruption_fails_cleanly() {
        let dir = tempfile::tempdir().unwrap();
        let store = || Arc::new(FsStore::open(dir.path()).unwrap());
        let (reg, _) = Registry::open(store(), limits(), PrepareParams::default()).unwrap();
        let (_, task) = reg.begin_upload("p", &stl("nut"), None, Units::M).unwrap();
        drop(task); // the process died before preparing
        let (_, t2) = reg.begin_upload("q", &stl("box"), None, Units::M).unwrap();
        reg.complete(t2);
        drop(reg);
        // Corrupt q's features: one flipped byte.
        let f = dir.path().join("models/q/1/features");
        let mut bytes = std::fs::read(&f).unwrap();
        let n = bytes.len();
        bytes[n - 10] ^= 1;
        std::fs::write(&f, bytes).unwrap();
        let (reg, tasks) = Registry::open(store(), limits(), PrepareParams::default()).unwrap();
        assert_eq!(tasks.len(), 1, "p is prepared again");
        let q = reg.get("q").unwrap();
        assert_eq!(q.status, ModelStatus::Failed);
        assert!(q.error.unwrap().contains("checksum"));
        for t in tasks {
            reg.complete(t);
        }
        assert_eq!(reg.get("p").unwrap().status, ModelStatus::Ready);
    }

    #[test]
    fn a_millimetre_upload_is_refused_as_metres_and_resumes_in_its_units() {
        let dir = tempfile::tempdir().unwrap();
        let store = || Arc::new(FsStore::open(dir.path()).unwrap());
        let (reg, _) = Registry::open(store(), limits(), PrepareParams::default()).unwrap();
        let mut mesh = builtin("nut").unwrap();
        let metres = crate::scene::extent(&mesh.vertices);
        for v in &mut mesh.vertices {
            v.coords *= 1000.0;
        }
        let mut mm = Vec::new();
        write::stl(&mut mm, &mesh, StlEncoding::Binary).unwrap();
        match reg.begin_upload("nut", &mm, None, Units::M) {
            Err(ServiceError::InvalidArgument(m)) => assert!(m.contains("units=mm"), "{m}"),
            other => panic!("a 1000 times too large part was not refused: {:?}", other.map(|r| r.0)),
        }
        let (view, task) = reg.begin_upload("nut", &mm, None, Units::Mm).unwrap();
        assert_eq!(view.units, Units::Mm);
        drop(task); // the process died before preparing: the next start prepares it again
        drop(reg);
        let (reg, tasks) = Registry::open(store(), limits(), PrepareParams::default()).unwrap();
        assert_eq!(tasks.len(), 1);
        for t in tasks {
            reg.complete(t);
        }
        let v = reg.get("nut").unwrap();
        assert_eq!((v.status, v.units), (ModelStatus::Ready, Units::Mm));
        // Prepared in metres from the stored millimetre file.
        let served = reg.get_ready("nut").unwrap();
        assert!((crate::scene::extent(&served.model.samples.points) - metres).abs() < 0.05 * metres);
    }

    #[test]
    fn reads_do_not_wait_for_a_slow_store() {
        use std::time::{Duration, Instant};
        let dir = tempfile::tempdir().unwrap();
        let delay = Duration::from_secs(2);
        let store = Arc::new(FullDisk {
            inner: FsStore::open(dir.path()).unwrap(),
            sources_fail: false.into(),
            features_fail: false.into(),
            delay,
        });
        let (reg, _) = Registry::open(store, limits(), PrepareParams::default()).unwrap();
        let (_, t) = reg.begin_upload("nut", &stl("nut"), None, Units::M).unwrap();
        reg.complete(t);
        let reg = Arc::new(reg);
        // A re-upload of the nut and a first upload of another model, both writing for 2 s.
        let writers: Vec<_> = [("nut", "tee"), ("box", "box")]
            .into_iter()
            .map(|(id, part)| {
                let r = Arc::clone(&reg);
                std::thread::spawn(move || {
                    let (_, t) = r.begin_upload(id, &stl(part), None, Units::M).unwrap();
                    r.complete(t);
                })
            })
            .collect();
        std::thread::sleep(Duration::from_millis(300));
        let mut worst = Duration::ZERO;
        let until = Instant::now() + Duration::from_millis(1500);
        while Instant::now() < until {
            let t0 = Instant::now();
            assert_eq!(reg.get_ready("nut").unwrap().meta.version, 1, "version 1 serves meanwhile");
            let _ = reg.get("nut").unwrap();
            let _ = reg.list();
            worst = worst.max(t0.elapsed());
            std::thread::sleep(Duration::from_millis(20));
        }
        // Reads take microseconds; a read queued behind a write would take seconds.
        assert!(worst < Duration::from_millis(200), "a read took {worst:?} while the store wrote");
        for w in writers {
            w.join().unwrap();
        }
        assert_eq!(reg.get_ready("nut").unwrap().meta.version, 2);
        assert_eq!(reg.get("box").unwrap().status, ModelStatus::Ready);
    }
}
