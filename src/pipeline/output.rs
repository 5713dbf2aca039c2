//! The JSON result of a registration, shared by the CLI, the bench predictions, the HTTP API
//! and the evaluator (which reads it, with evaluate.py's rules):
//!
//! ```text
//! {"instances": [{"pose": [16 floats, row-major 4x4, model -> scene],
//!                 "confidence": float,
//!                 "center": [x, y, z], "inlier_ratio": float, ...}, ...],
//!  "timing_ms": {"total": float, ...}}
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value as JsonValue};

use super::{Registration, Timing};
use crate::dataset::{DatasetError, read_json, write_json};
use crate::geometry::transform::{Pose, PoseError, pose_from_row_major, pose_to_row_major};
use crate::pose::canonical::canonical_pose;
use crate::scene::frame::{OutputFrame, PickOrder};

/// One predicted instance.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Prediction {
    /// Model to scene, row-major 4x4.
    pub pose: [f64; 16],
    /// Higher is more certain; the evaluator matches predictions in decreasing order.
    #[serde(default)]
    pub confidence: f64,
    /// Centre of the instance in the scene (metres), e.g. the focus point it was found from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center: Option<[f64; 3]>,
    /// Fraction of the model's correspondences that are inliers of the pose.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inlier_ratio: Option<f64>,
    #[serde(flatten)]
    pub extra: Map<String, JsonValue>,
}

impl Prediction {
    pub fn new(pose: &Pose, confidence: f64) -> Self {
        Self {
            pose: pose_to_row_major(pose),
            confidence,
            center: None,
            inlier_ratio: None,
            extra: Map::new(),
        }
    }

    /// The pose as a rigid transform (fails when the 16 numbers are not one).
    pub fn rigid_pose(&self) -> Result<Pose, PoseError> {
        pose_from_row_major(&self.pose)
    }
}

/// All predictions for one scene.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct PredictionFile {
    pub instances: Vec<Prediction>,
    /// Wall time per stage in milliseconds (`"total"`, ...), for reports.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub timing_ms: BTreeMap<String, f64>,
    #[serde(flatten)]
    pub extra: Map<String, JsonValue>,
}

impl PredictionFile {
    /// Reads a file strictly (serde); the evaluator has its own reader with evaluate.py's
    /// rules (`crate::eval::read_for_scoring`).
    pub fn read(path: &Path) -> Result<Self, DatasetError> {
        read_json(path)
    }

    /// Writes the file (a non-finite number is written as `null`, which the evaluator rejects).
    pub fn write(&self, path: &Path) -> Result<(), DatasetError> {
        write_json(path, self)
    }

    /// The file name of a scene's predictions inside a prediction folder.
    pub fn path_for(pred_dir: &Path, scene: &str) -> std::path::PathBuf {
        pred_dir.join(format!("{scene}.json"))
    }
}

impl Timing {
    /// Stage name -> milliseconds, as written in `timing_ms`.
    pub fn as_map(&self) -> BTreeMap<String, f64> {
        [
            ("queue", self.queue),
            ("preprocess", self.preprocess),
            ("focus", self.focus),
            ("match", self.matching),
            ("refine", self.refine),
            ("total", self.total),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), (v * 1000.0).round() / 1000.0))
        .collect()
    }
}

impl Registration {
    /// Puts the poses and centers (camera frame, metres, as the stages make them) in the
    /// client's frame and units, each pose the canonical one among those its model's
    /// `symmetries` (one list per model of the request) make equivalent, in the order the
    /// client asked for (the stages' is by confidence).
    pub fn place_in(&mut self, frame: &OutputFrame, order: PickOrder, symmetries: &[&[Pose]]) {
        let (up, across) = (frame.up(), nalgebra::Vector3::x());
        // In the client's units: the symmetries (metres) are scaled there too.
        let scaled: Vec<Vec<Pose>> =
            symmetries.iter().map(|m| m.iter().map(|s| frame.scale_transform(s)).collect()).collect();
        for i in &mut self.instances {
            let equivalent = scaled.get(i.model).map(Vec::as_slice).unwrap_or_default();
            i.pose = canonical_pose(&frame.pose_out(&i.pose), equivalent, &up, &across);
            i.center = frame.point_out(&i.center);
        }
        if order == PickOrder::Height {
            self.instances.sort_by(|a, b| frame.height(&b.center).total_cmp(&frame.height(&a.center)));
        }
    }

    /// The result in the prediction-file format the evaluator reads.
    pub fn to_prediction_file(&self) -> PredictionFile {
        PredictionFile {
            instances: self
                .instances
                .iter()
                .map(|i| {
                    let mut p = Prediction::new(&i.pose, i.confidence);
                    p.center = Some([i.center.x, i.center.y, i.center.z]);
                    p.inlier_ratio = Some(i.inlier_ratio);
                    p.extra.insert("visibility".into(), serde_json::json!(i.visibility));
                    p.extra.insert("occlusion".into(), serde_json::json!(i.occlusion));
                    p.extra.insert("evidence".into(), evidence_json(&i.evidence));
                    p
                })
                .collect(),
            timing_ms: self.timing.as_map(),
            extra: Default::default(),
        }
    }
}

/// The verification features of an instance by name (what its confidence was computed from).
fn evidence_json(e: &crate::pose::evidence::Evidence) -> JsonValue {
    let features = crate::pose::evidence::FEATURES.iter().zip(e.features());
    JsonValue::Object(features.map(|(k, v)| (k.to_string(), serde_json::json!(v))).collect())
}
