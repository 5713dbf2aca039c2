//! The focusing network in ONNX Runtime: one environment per process, a pool of sessions per
//! graph (one per worker, each with one intra-op thread: on a small CPU, parallelism comes from
//! running several requests at once, not from splitting one).
//!
//! The library is loaded at run time (see [`library_candidates`] for where it is looked for);
//! a missing or too old library is an error here, not a panic.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::session::Session;
use ort::session::SessionInputValue;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::TensorRef;

use std::sync::Arc;

use super::config::FocusNetConfig;
use super::feature_cache::{CachedBranch, FeatureCache};
use super::inputs::NetInputs;
use super::session_pool::Pool;
use crate::model::PreparedModel;

/// What can go wrong loading or running the network.
#[derive(Debug, thiserror::Error)]
pub enum LearnedError {
    #[error("ONNX Runtime library: {0}")]
    Library(String),
    #[error("{path}: {reason}")]
    Weights { path: String, reason: String },
    #[error("inference: {0}")]
    Inference(String),
    #[error("model features were computed by another network ({found}, this server runs {expected})")]
    StaleFeatures { found: String, expected: String },
}

/// Model features from network `found` may only be used by network `expected`: features of
/// another network have the right shapes and silently wrong values.
pub(crate) fn ensure_same_network(found: &str, expected: &str) -> Result<(), LearnedError> {
    if found == expected {
        return Ok(());
    }
    Err(LearnedError::StaleFeatures { found: found.to_string(), expected: expected.to_string() })
}

static ENV: OnceLock<Result<ort::environment::Environment, String>> = OnceLock::new();

/// The library's file name on this platform (`libonnxruntime.so` on Linux).
fn library_name() -> String {
    format!("{}onnxruntime{}", std::env::consts::DLL_PREFIX, std::env::consts::DLL_SUFFIX)
}

/// Where the ONNX Runtime library is looked for, in order: `ORT_DYLIB_PATH`; beside the
/// executable (and in `lib/` there, the layout of an installed tree); `.ort/lib` of the
/// checkout the executable was built in (where `scripts/setup.sh` puts it); and last the bare
/// name, which the system loader resolves through its own path. The same command line then
/// serves the same method however the binary was started, not only under `cargo run`.
pub fn library_candidates() -> Vec<PathBuf> {
    let name = library_name();
    let mut out = Vec::new();
    if let Ok(s) = std::env::var("ORT_DYLIB_PATH")
        && !s.is_empty()
    {
        out.push(PathBuf::from(s));
    }
    if let Some(dir) = std::env::current_exe().ok().and_then(|e| e.parent().map(Path::to_path_buf)) {
        out.push(dir.join(&name));
        out.push(dir.join("lib").join(&name));
    }
    out.push(Path::new(env!("CARGO_MANIFEST_DIR")).join(".ort/lib").join(&name));
    out.push(PathBuf::from(name));
    out
}

/// Where the shipped networks are looked for when no folder is given: `models/` of the
/// working directory, else beside the executable (`models/`, and `../share/focusreg/models`
/// of an installed tree), else `models/` of the checkout the executable was built in. The
/// same rule as the library's, for the same reason.
pub fn default_models_dir() -> PathBuf {
    let mut candidates = vec![PathBuf::from("models")];
    if let Some(dir) = std::env::current_exe().ok().and_then(|e| e.parent().map(Path::to_path_buf)) {
        candidates.push(dir.join("models"));
        candidates.push(dir.join("../share/focusreg/models"));
    }
    candidates.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("models"));
    candidates
        .iter()
        .find(|d| d.join("focus/config.json").is_file())
        .cloned()
        .unwrap_or_else(|| candidates.swap_remove(0))
}

/// The library that will be loaded: the first candidate that exists, else the bare name (the
/// loader's own search, which fails with a clear error when it finds nothing).
pub fn library_path() -> PathBuf {
    let candidates = library_candidates();
    let last = candidates.last().cloned().expect("the bare name is always a candidate");
    candidates.into_iter().find(|p| p.is_file()).unwrap_or(last)
}

/// The ONNX Runtime library in use (loading it if not yet done), or why it cannot be loaded.
pub fn library_status() -> Result<PathBuf, String> {
    environment().map(|_| library_path()).map_err(|e| e.to_string())
}

fn environment() -> Result<&'static ort::environment::Environment, LearnedError> {
    ENV.get_or_init(|| {
        let path = library_path();
        ort::init_from(&path)
            .map_err(|e| {
                let tried: Vec<String> = library_candidates().iter().map(|p| p.display().to_string()).collect();
                format!(
                    "{e} (looked in: {}; set ORT_DYLIB_PATH, or run scripts/setup.sh, which installs it into .ort/lib)",
                    tried.join(", ")
                )
            })?
            .with_name("focusreg")
            .build()
            .map_err(|e| e.to_string())
    })
    .as_ref()
    .map_err(|e| LearnedError::Library(e.clone()))
}

/// The sessions of one graph.
pub(super) type SessionPool = Pool<Session>;

/// `count` sessions of the graph at `path`, each with `threads` intra-op threads.
pub(super) fn load_sessions(path: &Path, count: usize, threads: usize) -> Result<SessionPool, LearnedError> {
    let env = environment()?;
    let weights = |reason: String| LearnedError::Weights { path: path.display().to_string(), reason };
    let bytes = std::fs::read(path).map_err(|e| weights(e.to_string()))?;
    let mut sessions = Vec::with_capacity(count);
    for _ in 0..count.max(1) {
        let session = Session::builder(env)
            .map_err(|e| weights(e.to_string()))?
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(|e| weights(e.to_string()))?
            .with_intra_threads(threads)
            .map_err(|e| weights(e.to_string()))?
            .with_intra_op_spinning(false)
            .map_err(|e| weights(e.to_string()))?
            .commit_from_memory(&bytes)
            .map_err(|e| weights(e.to_string()))?;
        sessions.push(session);
    }
    Ok(Pool::new(sessions))
}

/// Per-layer model features `[layers, nodes, d_model]`: what the model branch computes once
/// per CAD model, tagged with the network that made them.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelFeatures {
    pub network: String,
    pub shape: [usize; 3],
    pub data: Vec<f32>,
}

/// Raw scene-branch outputs per superpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneOutputs {
    pub objectness: Vec<f32>,
    /// `n x 3`, diameters.
    pub offset: Vec<f32>,
}

/// The shipped focusing network: both graphs, their frozen pre-processing, and the model
/// branch's output for every model it has seen.
pub struct FocusNetwork {
    pub config: FocusNetConfig,
    /// Identifies the weights (content hash), stored with the model features they produce.
    pub id: String,
    model_branch: SessionPool,
    scene_branch: SessionPool,
    features: FeatureCache<ModelFeatures>,
}

/// Names of the branch inputs, in graph order (see train/focusnet.py).
const BRANCH_INPUTS: [&str; 11] = [
    "points_0",
    "points_1",
    "points_2",
    "neighbors_0",
    "neighbors_1",
    "neighbors_2",
    "pool_1",
    "pool_2",
    "knn",
    "dist",
    "angle",
];

/// A borrowed input: the graph reads the inputs' own buffers, nothing is copied per request.
pub(super) fn view<'a, T: ort::value::PrimitiveTensorElementType + Clone + std::fmt::Debug + 'static>(
    shape: &[usize],
    data: &'a [T],
) -> Result<SessionInputValue<'a>, LearnedError> {
    let shape: Vec<i64> = shape.iter().map(|&d| d as i64).collect();
    TensorRef::from_array_view((shape, data))
        .map(SessionInputValue::from)
        .map_err(|e| LearnedError::Inference(e.to_string()))
}

/// Level points as flat `x y z` rows (the one input stored in another layout).
pub(super) fn flat_points(inp: &NetInputs) -> Vec<Vec<f32>> {
    inp.levels.iter().map(|l| l.points.iter().flat_map(|p| [p.x, p.y, p.z]).collect()).collect()
}

pub(super) fn branch_values<'a>(
    inp: &'a NetInputs,
    points: &'a [Vec<f32>],
) -> Result<Vec<(&'static str, SessionInputValue<'a>)>, LearnedError> {
    if inp.levels.len() != 3 {
        return Err(LearnedError::Inference(format!("the graph takes 3 levels, got {}", inp.levels.len())));
    }
    let mut v = Vec::with_capacity(13);
    for (l, level) in inp.levels.iter().enumerate() {
        v.push((BRANCH_INPUTS[l], view(&[level.len(), 3], &points[l])?));
    }
    for (l, level) in inp.levels.iter().enumerate() {
        v.push((BRANCH_INPUTS[3 + l], view(&[level.len(), level.width], &level.neighbors)?));
    }
    for (l, pool) in inp.pools.iter().enumerate() {
        v.push((BRANCH_INPUTS[6 + l], view(&[inp.levels[l + 1].len(), pool.width], &pool.indices)?));
    }
    let g = &inp.graph;
    let n = inp.nodes().len();
    v.push(("knn", view(&[n, g.k], &g.knn)?));
    v.push(("dist", view(&[n, g.k], &g.dist)?));
    v.push(("angle", view(&[n, g.k, g.angle_k], &g.angle)?));
    Ok(v)
}

pub(super) fn extract(
    outputs: &ort::session::SessionOutputs,
    name: &str,
) -> Result<(Vec<usize>, Vec<f32>), LearnedError> {
    let value =
        outputs.get(name).ok_or_else(|| LearnedError::Inference(format!("graph has no output '{name}'")))?;
    let (shape, data) =
        value.try_extract_tensor::<f32>().map_err(|e| LearnedError::Inference(e.to_string()))?;
    Ok((shape.iter().map(|&d| d as usize).collect(), data.to_vec()))
}

/// A shipped network folder: `config.json` and its `N` graphs, with an id that hashes them all
/// (stored with the model features they produce, so stale ones are recognised).
pub(super) struct LoadedGraphs<C, const N: usize> {
    pub config: C,
    pub id: String,
    /// In the order the graphs were named.
    pub graphs: [SessionPool; N],
}

/// Loads `dir/config.json` (checked by `validate`) and `dir/{graphs}` with `sessions` sessions
/// per graph; the id is `name-<crc32>`.
pub(super) fn load_graphs<C: serde::de::DeserializeOwned, const N: usize>(
    dir: &Path,
    name: &str,
    graphs: [&str; N],
    validate: impl FnOnce(&C) -> Result<(), String>,
    sessions: usize,
    threads: usize,
) -> Result<LoadedGraphs<C, N>, LearnedError> {
    let cfg_path = dir.join("config.json");
    let weights =
        |path: &Path, reason: String| LearnedError::Weights { path: path.display().to_string(), reason };
    let text = std::fs::read(&cfg_path).map_err(|e| weights(&cfg_path, e.to_string()))?;
    let config: C = serde_json::from_slice(&text).map_err(|e| weights(&cfg_path, e.to_string()))?;
    validate(&config).map_err(|e| weights(&cfg_path, e))?;
    let paths = graphs.map(|g| dir.join(g));
    let mut hash = crc32fast::Hasher::new();
    for p in std::iter::once(&cfg_path).chain(&paths) {
        hash.update(&std::fs::read(p).map_err(|e| weights(p, e.to_string()))?);
    }
    let mut pools = Vec::with_capacity(N);
    for p in &paths {
        pools.push(load_sessions(p, sessions, threads)?);
    }
    Ok(LoadedGraphs {
        config,
        id: format!("{name}-{:08x}", hash.finalize()),
        graphs: pools.try_into().unwrap_or_else(|_| unreachable!("one pool per graph")),
    })
}

impl FocusNetwork {
    /// Loads `dir/{config.json, model_branch.onnx, scene_branch.onnx}` with `sessions` sessions
    /// per graph.
    pub fn load(dir: &Path, sessions: usize, threads: usize) -> Result<Self, LearnedError> {
        let g = load_graphs(
            dir,
            "focusnet",
            ["model_branch.onnx", "scene_branch.onnx"],
            FocusNetConfig::validate,
            sessions,
            threads,
        )?;
        let features = FeatureCache::new(&g.id);
        let [model_branch, scene_branch] = g.graphs;
        Ok(Self { config: g.config, id: g.id, model_branch, scene_branch, features })
    }

    /// The model branch's features of `model`: cached, or computed now (its surface samples
    /// at the model's voxel size, in diameters).
    pub fn features_of(&self, model: &PreparedModel) -> Result<Arc<ModelFeatures>, LearnedError> {
        self.features.get_or_compute(model, || {
            let inputs = super::focuser::model_inputs(model, &self.config)
                .ok_or_else(|| LearnedError::Inference("the model has no surface samples".into()))?;
            self.model_features(&inputs)
        })
    }

    /// Runs the model branch.
    pub fn model_features(&self, inp: &NetInputs) -> Result<ModelFeatures, LearnedError> {
        let points = flat_points(inp);
        let values = branch_values(inp, &points)?;
        let (shape, data) = self.model_branch.with(|s| {
            let out = s.run(values).map_err(|e| LearnedError::Inference(e.to_string()))?;
            extract(&out, "model_layers")
        })?;
        let shape: [usize; 3] = shape
            .try_into()
            .map_err(|s: Vec<usize>| LearnedError::Inference(format!("model_layers has shape {s:?}")))?;
        Ok(ModelFeatures { network: self.id.clone(), shape, data })
    }

    /// Runs the scene branch against stored model features.
    pub fn scene_outputs(
        &self,
        inp: &NetInputs,
        model: &ModelFeatures,
    ) -> Result<SceneOutputs, LearnedError> {
        ensure_same_network(&model.network, &self.id)?;
        let n = inp.nodes().len();
        let g = &inp.graph;
        let geodesic = g
            .geodesic
            .as_deref()
            .ok_or_else(|| LearnedError::Inference("scene inputs need geodesic distances".into()))?;
        let points = flat_points(inp);
        let mut values = branch_values(inp, &points)?;
        values.push(("geodesic", view(&[n, g.k], geodesic)?));
        values.push(("model_layers", view(&model.shape, &model.data)?));
        let (objectness, offset) = self.scene_branch.with(|s| {
            let out = s.run(values).map_err(|e| LearnedError::Inference(e.to_string()))?;
            Ok::<_, LearnedError>((extract(&out, "objectness")?.1, extract(&out, "offset")?.1))
        })?;
        if objectness.len() != n || offset.len() != 3 * n {
            return Err(LearnedError::Inference(format!(
                "outputs for {} / {} nodes, expected {n}",
                objectness.len(),
                offset.len() / 3
            )));
        }
        Ok(SceneOutputs { objectness, offset })
    }
}

impl CachedBranch for FocusNetwork {
    type Features = ModelFeatures;

    fn id(&self) -> &str {
        &self.id
    }

    fn cache(&self) -> &FeatureCache<ModelFeatures> {
        &self.features
    }

    fn features_of(&self, model: &PreparedModel) -> Result<Arc<ModelFeatures>, LearnedError> {
        FocusNetwork::features_of(self, model)
    }
}
