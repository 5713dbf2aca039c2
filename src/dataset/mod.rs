//! The on-disk layout of a bench set, as written by the simulators and read by the evaluator:
//!
//! ```text
//! SET/manifest.json               list of scenes and generator parameters
//! SET/models/models.json          per object: file, diameter_m, voxel_size, symmetries, ...
//! SET/models/<object>.stl         the CAD model, metres, in the frame GT poses refer to
//! SET/scenes/<scene>/scene.ply    the scene cloud (camera frame, OpenCV convention)
//! SET/scenes/<scene>/gt.json      camera and, unless the copy is blind, the instances
//! ```
//!
//! Unknown fields are kept (`extra`) so that reading and writing a file loses nothing.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

/// Problems with a bench set's files.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: invalid JSON: {source}")]
    Json { path: String, source: serde_json::Error },
    #[error("{0}: no scenes (expected SET/scenes/<scene>/gt.json)")]
    NoScenes(String),
    #[error("scene {scene}: model '{model}' is not in models.json")]
    UnknownModel { scene: String, model: String },
}

/// One entry of `models/models.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ModelInfo {
    /// File name of the mesh inside `models/`.
    pub file: String,
    pub diameter_m: f64,
    pub voxel_size: f64,
    /// Model-frame transforms S (row-major 4x4), identity first: P and P S look the same.
    /// Empty in blind copies.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub symmetries: Vec<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub num_symmetries: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub continuous_axis: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub axis_point: Option<[f64; 3]>,
    #[serde(flatten)]
    pub extra: Map<String, Value>,
}

/// Pinhole camera of a scene: OpenCV frame, `u = fx x / z + cx`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    /// Row-major 3x3 intrinsics.
    #[serde(rename = "K")]
    pub k: [f64; 9],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub convention: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_above_bin_floor_m: Option<f64>,
    /// Bin frame (floor centre, z up) to camera, row-major 4x4.
    #[serde(rename = "T_cam_world", default, skip_serializing_if = "Option::is_none")]
    pub t_cam_world: Option<Vec<f64>>,
    #[serde(flatten)]
    pub extra: Map<String, Value>,
}

impl Camera {
    pub fn fx(&self) -> f64 {
        self.k[0]
    }
    pub fn fy(&self) -> f64 {
        self.k[4]
    }
    pub fn cx(&self) -> f64 {
        self.k[2]
    }
    pub fn cy(&self) -> f64 {
        self.k[5]
    }
}

/// One ground-truth instance of `gt.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct GtInstance {
    pub id: i64,
    /// Model to camera, row-major 4x4.
    pub pose: Vec<f64>,
    #[serde(default)]
    pub visible_points: u64,
    /// Visible pixels / pixels covered when rendered alone (BOP). Missing means fully visible.
    #[serde(default = "one")]
    pub visib_fract: f64,
    #[serde(default)]
    pub px_count_all: u64,
    #[serde(flatten)]
    pub extra: Map<String, Value>,
}

fn one() -> f64 {
    1.0
}

/// `gt.json` of one scene. Blind copies keep only `model`, `units`, `voxel_size`, `camera`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SceneGt {
    /// Path of the model mesh relative to the scene folder.
    pub model: String,
    #[serde(default = "metres")]
    pub units: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub voxel_size: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<Camera>,
    #[serde(default)]
    pub instances: Vec<GtInstance>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<Value>,
    #[serde(flatten)]
    pub extra: Map<String, Value>,
}

fn metres() -> String {
    "m".to_string()
}

impl SceneGt {
    /// The object name: the model file's stem (`../../models/duck.stl` -> `duck`).
    pub fn object_name(&self) -> String {
        let base = self.model.rsplit(['/', '\\']).next().unwrap_or(&self.model);
        base.rsplit_once('.').map_or(base, |(stem, _)| stem).to_string()
    }
}

/// The `scene` block of `gt.json`: what the simulator did (the bench writes every field).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SceneStats {
    pub num_points: u64,
    /// Points on model copies (the sum of the instances' `visible_points`).
    pub num_instance_points: u64,
    pub bin_inner_xyz_m: [f64; 3],
    pub bin_wall_m: f64,
    pub depth_noise_sigma_m: f64,
    pub fov_vertical_deg: f64,
    /// Copies dropped, kept in the bin, and removed because they ended outside.
    pub n_dropped: u64,
    pub n_in_bin: u64,
    pub n_fell_out: u64,
    #[serde(flatten)]
    pub extra: Map<String, Value>,
}

/// One scene of `manifest.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ManifestScene {
    pub name: String,
    /// Scene folder relative to the set root (`scenes/<name>`).
    pub path: String,
    pub object: String,
    pub num_instances: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub num_dropped: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub num_fell_out: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub num_points: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resolution: Option<[u32; 2]>,
    /// Instances with visib_fract > 0.5.
    #[serde(rename = "num_visib_gt_0.5", default, skip_serializing_if = "Option::is_none")]
    pub num_visib_gt_half: Option<u64>,
    #[serde(flatten)]
    pub extra: Map<String, Value>,
}

/// One object of `manifest.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ManifestObject {
    /// Mesh path relative to the set root (`models/<object>.stl`).
    pub model: String,
    pub n_range: [u64; 2],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bin_inner_xyz_m: Option<[f64; 3]>,
    #[serde(flatten)]
    pub extra: Map<String, Value>,
}

/// `manifest.json`: the scenes of a set and how they were made.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Manifest {
    #[serde(default)]
    pub scenes: Vec<ManifestScene>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub set: Option<String>,
    /// Generator parameters (free-form: each simulator has its own).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generator: Option<Value>,
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub objects: BTreeMap<String, ManifestObject>,
    #[serde(flatten)]
    pub extra: Map<String, Value>,
}

/// A scene folder of a set.
#[derive(Debug, Clone)]
pub struct SceneEntry {
    pub name: String,
    pub dir: PathBuf,
}

impl SceneEntry {
    pub fn cloud_path(&self) -> PathBuf {
        self.dir.join("scene.ply")
    }
    pub fn gt_path(&self) -> PathBuf {
        self.dir.join("gt.json")
    }
    pub fn read_gt(&self) -> Result<SceneGt, DatasetError> {
        read_json(&self.gt_path())
    }
}

/// A bench set on disk: its models and its scenes (sorted by name).
#[derive(Debug, Clone)]
pub struct BenchSet {
    pub root: PathBuf,
    pub models: BTreeMap<String, ModelInfo>,
    pub scenes: Vec<SceneEntry>,
}

impl BenchSet {
    /// Opens `root`; scenes live in `root/scenes/*/gt.json` (or directly in `root/*/gt.json`).
    pub fn open(root: &Path) -> Result<Self, DatasetError> {
        let models_path = root.join("models").join("models.json");
        let models: BTreeMap<String, ModelInfo> = read_json(&models_path)?;
        let scenes_dir = if root.join("scenes").is_dir() { root.join("scenes") } else { root.to_path_buf() };
        let rd = std::fs::read_dir(&scenes_dir)
            .map_err(|e| DatasetError::Io { path: scenes_dir.display().to_string(), source: e })?;
        let mut scenes: Vec<SceneEntry> = rd
            .filter_map(|e| e.ok())
            .filter(|e| e.path().join("gt.json").is_file())
            .map(|e| SceneEntry { name: e.file_name().to_string_lossy().into_owned(), dir: e.path() })
            .collect();
        scenes.sort_by(|a, b| a.name.cmp(&b.name));
        if scenes.is_empty() {
            return Err(DatasetError::NoScenes(root.display().to_string()));
        }
        Ok(Self { root: root.to_path_buf(), models, scenes })
    }

    /// The models.json entry of a scene's model: by file name, else by object name.
    pub fn model_for(&self, scene: &str, gt: &SceneGt) -> Result<(&str, &ModelInfo), DatasetError> {
        let base = gt.model.rsplit(['/', '\\']).next().unwrap_or(&gt.model);
        let stem = gt.object_name();
        self.models
            .iter()
            .find(|(_, m)| m.file == base)
            .or_else(|| self.models.get_key_value(stem.as_str()))
            .map(|(k, m)| (k.as_str(), m))
            .ok_or_else(|| DatasetError::UnknownModel { scene: scene.to_string(), model: gt.model.clone() })
    }

    /// Path of an object's mesh.
    pub fn model_path(&self, info: &ModelInfo) -> PathBuf {
        self.root.join("models").join(&info.file)
    }
}

/// Reads and parses a JSON file with errors that name the file.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, DatasetError> {
    let bytes =
        std::fs::read(path).map_err(|e| DatasetError::Io { path: path.display().to_string(), source: e })?;
    serde_json::from_slice(&bytes)
        .map_err(|e| DatasetError::Json { path: path.display().to_string(), source: e })
}

/// Writes pretty JSON (one-space indent like the Python tools) through a temp file and rename.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), DatasetError> {
    let io = |e| DatasetError::Io { path: path.display().to_string(), source: e };
    let mut buf = Vec::new();
    let fmt = serde_json::ser::PrettyFormatter::with_indent(b" ");
    let mut ser = serde_json::Serializer::with_formatter(&mut buf, fmt);
    value
        .serialize(&mut ser)
        .map_err(|e| DatasetError::Json { path: path.display().to_string(), source: e })?;
    buf.push(b'\n');
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, &buf).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gt_round_trip_keeps_unknown_fields() {
        let text = r#"{"model": "../../models/duck.stl", "units": "m", "voxel_size": 0.0024,
            "camera": {"width": 640, "height": 480, "K": [600,0,320,0,600,239,0,0,1], "convention": "OpenCV",
                       "height_above_bin_floor_m": 0.5, "T_cam_world": [1,0,0,0,0,-1,0,0,0,0,-1,0.5,0,0,0,1],
                       "lens": "x"},
            "instances": [{"id": 0, "pose": [1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1], "visible_points": 10,
                           "visib_fract": 0.5, "px_count_all": 20, "note": 3}],
            "seed": 1600, "scene": {"num_points": 5}, "future": [1,2]}"#;
        let gt: SceneGt = serde_json::from_str(text).unwrap();
        assert_eq!(gt.object_name(), "duck");
        assert_eq!(gt.camera.as_ref().unwrap().cy(), 239.0);
        assert_eq!(gt.instances[0].extra["note"], 3);
        let back: SceneGt = serde_json::from_str(&serde_json::to_string(&gt).unwrap()).unwrap();
        assert_eq!(gt, back);
        assert_eq!(back.extra["future"], serde_json::json!([1, 2]));
    }

    #[test]
    fn manifest_and_scene_stats_round_trip() {
        let text = r#"{"scenes": [{"name": "duck_000", "path": "scenes/duck_000", "object": "duck",
            "num_instances": 9, "num_dropped": 9, "num_fell_out": 0, "seed": 1600, "num_points": 123107,
            "resolution": [640, 480], "num_visib_gt_0.5": 8, "same_poses_as": "x"}],
            "set": "dev", "generator": {"res": [640, 480]},
            "objects": {"duck": {"model": "models/duck.stl", "n_range": [5, 14],
                                 "bin_inner_xyz_m": [0.244, 0.183, 0.115], "vhacd": true}},
            "note": 1}"#;
        let m: Manifest = serde_json::from_str(text).unwrap();
        assert_eq!(m.scenes[0].num_visib_gt_half, Some(8));
        assert_eq!(m.scenes[0].extra["same_poses_as"], "x");
        assert_eq!(m.objects["duck"].extra["vhacd"], true);
        let back: Manifest = serde_json::from_str(&serde_json::to_string(&m).unwrap()).unwrap();
        assert_eq!(m, back);
        assert_eq!(back.extra["note"], 1);
        let stats = r#"{"num_points": 123107, "num_instance_points": 55427, "bin_inner_xyz_m": [0.244, 0.183, 0.115],
            "bin_wall_m": 0.008, "depth_noise_sigma_m": 0.0003, "fov_vertical_deg": 40.0, "n_dropped": 9,
            "n_in_bin": 9, "n_fell_out": 0, "clutter": 2}"#;
        let s: SceneStats = serde_json::from_str(stats).unwrap();
        assert_eq!(s.extra["clutter"], 2);
        assert_eq!(serde_json::from_value::<SceneStats>(serde_json::to_value(&s).unwrap()).unwrap(), s);
    }

    #[test]
    fn blind_gt_parses() {
        let gt: SceneGt = serde_json::from_str(r#"{"model": "m.stl", "voxel_size": 0.001}"#).unwrap();
        assert!(gt.instances.is_empty());
        assert_eq!(gt.units, "m");
    }

    #[test]
    fn missing_visib_fract_means_visible() {
        let i: GtInstance = serde_json::from_str(r#"{"id": 1, "pose": []}"#).unwrap();
        assert_eq!(i.visib_fract, 1.0);
    }
}
