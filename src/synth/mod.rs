//! `focusreg synth`: a bin-picking scene simulator in pure Rust, so that CI makes its test scenes
//! without Python or a physics engine, in exactly the layout of the bench sets (see
//! [`crate::dataset`]).
//!
//! Pipeline per scene: size the bin and the camera from the object ([`bin`]), drop copies onto
//! the pile ([`placement`]), render depth and labels ([`render`]), add noise and back-project
//! ([`scene`]), write `scene.ply` + `gt.json` ([`writer`]). Per set it also writes the model STL,
//! `models.json` (with symmetries from [`crate::geometry::symmetry`]) and `manifest.json`.
//!
//! Differences from the pybullet bench generator: piles are built by dropping onto a height
//! field, not by simulating physics (no bouncing out, so `n_fell_out` is 0; bodies rest where
//! they first touch and are not shaken into stable poses); the principal point is the image
//! centre (W/2, H/2) because this renderer samples exactly at integer pixel positions.
//!
//! With `labels`, each scene also gets `labels.bin`: one little-endian `i16` per point of
//! `scene.ply`, in the same order, holding the instance id of gt.json `instances[].id`, or -1 for
//! the bin and distractors. Training data only: a benchmark must not ship it.

pub mod bin;
pub mod placement;
pub mod render;
pub mod scene;
pub mod shapes;
pub mod writer;

use std::path::Path;

use crate::cloud::{Mesh, ReadOptions, read_mesh};
use crate::geometry::symmetry::SymmetryParams;
pub use placement::PlacementParams;
pub use scene::SensorParams;
pub use writer::{SetSummary, SynthError, write_set};

/// How to make a set of scenes of one object.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthConfig {
    /// Object name: `models/<object>.stl`, scenes `<object>_<kkk>`.
    pub object: String,
    /// Provenance written to models.json (`builtin:bracket`, a file path, ...).
    pub source: String,
    /// `set` of manifest.json.
    pub set_name: String,
    pub scenes: usize,
    /// Copies per scene, drawn uniformly in this inclusive range per scene.
    pub n_range: (usize, usize),
    /// Seed of scene 0; scene k uses `seed + k`.
    pub seed: u64,
    pub res: (u32, u32),
    pub fov_vertical_deg: f64,
    /// Share of the image the outer bin rim spans (sets the camera height).
    pub fill: f64,
    /// Gaussian depth noise, metres.
    pub noise_sigma: f64,
    /// Random box / cylinder distractors per scene.
    pub clutter: usize,
    /// Other parts mixed into the bin (not in the ground truth): `(name, mesh)`.
    pub distractors: Vec<(String, Mesh)>,
    /// Distractor copies per scene, drawn uniformly in this inclusive range, each a uniformly
    /// drawn part of `distractors`.
    pub n_distractors: (usize, usize),
    /// Sensor artefacts beyond the Gaussian noise.
    pub sensor: scene::SensorParams,
    /// Bin wall and floor thickness, metres.
    pub wall: f64,
    /// Also write `labels.bin` per scene.
    pub labels: bool,
    pub placement: PlacementParams,
    pub symmetry: SymmetryParams,
}

impl Default for SynthConfig {
    /// The bench generator's settings: 640 x 480, 40-degree vertical FOV, rim at 64 % of the
    /// image, 0.3 mm noise, 8 mm walls, 8-20 copies, 5 scenes.
    fn default() -> Self {
        Self {
            object: "bracket".into(),
            source: "builtin:bracket".into(),
            set_name: "synth".into(),
            scenes: 5,
            n_range: (8, 20),
            seed: 0,
            res: (640, 480),
            fov_vertical_deg: 40.0,
            fill: 0.64,
            noise_sigma: 0.0003,
            clutter: 0,
            distractors: Vec::new(),
            n_distractors: (0, 0),
            sensor: scene::SensorParams::default(),
            wall: bin::WALL_M,
            labels: false,
            placement: PlacementParams::default(),
            symmetry: SymmetryParams::default(),
        }
    }
}

impl SynthConfig {
    /// Rejects settings that cannot give a scene.
    pub fn validate(&self) -> Result<(), String> {
        let name_ok = !self.object.is_empty()
            && self.object.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
            && !self.object.starts_with('.');
        if !name_ok {
            return Err(format!("object name '{}': use letters, digits, '_', '-', '.'", self.object));
        }
        let (lo, hi) = self.n_range;
        if lo > hi {
            return Err(format!("instance range {lo}..={hi}: need min <= max"));
        }
        let (dlo, dhi) = self.n_distractors;
        if dlo > dhi || (dhi > 0 && self.distractors.is_empty()) {
            return Err(format!("distractor range {dlo}..={dhi}: need min <= max and a distractor part"));
        }
        if hi == 0 && dhi == 0 && self.clutter == 0 {
            return Err(
                "a scene needs copies of the object or distractors (an empty bin has distractors)".into()
            );
        }
        let s = &self.sensor;
        let sensor_ok = (0.0..0.01).contains(&s.quantization)
            && (0.0..=1.0).contains(&s.flying_pixels)
            && (0.0..90.0).contains(&s.grazing_deg);
        if !sensor_ok {
            return Err(format!(
                "sensor {s:?}: quantization 0..10 mm, flying pixels 0..1, grazing 0..90 degrees"
            ));
        }
        if self.scenes == 0 || self.scenes > 100_000 {
            return Err(format!("scenes = {}: need 1..=100000", self.scenes));
        }
        if self.res.0 == 0 || self.res.1 == 0 || self.res.0 > 16384 || self.res.1 > 16384 {
            return Err(format!("resolution {}x{}: each side 1..=16384", self.res.0, self.res.1));
        }
        if !(self.fov_vertical_deg > 0.0 && self.fov_vertical_deg < 170.0) {
            return Err(format!("fov {}: need 0 < fov < 170 degrees", self.fov_vertical_deg));
        }
        if !(self.fill > 0.0 && self.fill <= 1.0) {
            return Err(format!("fill {}: need 0 < fill <= 1", self.fill));
        }
        if !(self.noise_sigma >= 0.0 && self.noise_sigma < 0.1) {
            return Err(format!("noise {}: need 0 <= sigma < 0.1 m", self.noise_sigma));
        }
        if !(self.wall > 0.0 && self.wall < 1.0) {
            return Err(format!("wall {}: need 0 < wall < 1 m", self.wall));
        }
        Ok(())
    }
}

/// Loads the model a `--mesh` argument names: `builtin:NAME` (see [`shapes::BUILTIN_NAMES`]) or
/// a mesh file in metres (STL, OBJ, PLY with faces). Returns the mesh and a default object name.
pub fn load_model(spec: &str) -> Result<(Mesh, String), SynthError> {
    if let Some(name) = spec.strip_prefix("builtin:") {
        let mesh = shapes::builtin(name).ok_or_else(|| {
            SynthError::Invalid(format!(
                "unknown built-in '{name}' (have: {})",
                shapes::BUILTIN_NAMES.join(", ")
            ))
        })?;
        return Ok((mesh, name.to_string()));
    }
    let path = Path::new(spec);
    let mesh = read_mesh(path, &ReadOptions::default())?;
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "model".into());
    Ok((mesh, stem))
}
