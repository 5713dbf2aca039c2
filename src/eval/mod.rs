//! The multi-instance scorer: mean recall (MR), mean precision (MP) and their harmonic mean
//! (MF) over the scenes of a bench set, one-to-one and symmetry-aware.
//!
//! It reproduces the bench's reference scorer `evaluate.py` exactly, last bits included:
//!
//! * a ground-truth instance is a *target* when `visib_fract >= min_visib`; a prediction on a
//!   less visible one is *ignored* (neither true nor false positive);
//! * a prediction hits an instance when, for some symmetry `S` of the model,
//!   `RRE(R_pred, R_gt S) <= rre_max_deg` and `RTE <= rte_voxels * voxel_size`;
//! * predictions are matched in order of decreasing confidence, each to the unused instance with
//!   the smallest translation error ([`score`]);
//! * per scene `recall = TP / targets` (1 without targets) and
//!   `precision = TP / (predictions - ignored hits)` (without counted predictions: 1 if there are
//!   no targets, else 0); MR and MP average them over scenes, `MF = 2 MR MP / (MR + MP)`;
//! * a scene whose prediction file is missing or malformed is *failed*: scored as if it had no
//!   predictions, and counted ([`PredictionFault`]).
//!
//! To agree bit for bit, the arithmetic follows the Python code operation by operation on the raw
//! numbers ([`arith`]), and JSON is read with correctly rounded numbers (serde_json's
//! `float_roundtrip`) and Python's leniencies for what a field holds ([`predictions`]). Python
//! 3.12 changed how `sum()` adds floats; [`Summation`] selects either. One deliberate
//! difference: a `NaN` / `Infinity` literal, which is not JSON, makes its file faulty here.

pub mod arith;
pub mod centers;
mod error;
pub mod predictions;
pub mod reliability;
pub mod report;
pub mod score;

use std::path::Path;

use serde::Serialize;

pub use arith::Summation;
pub use error::EvalError;
pub use predictions::{Prediction, PredictionFault, PredictionFile, ScoredPrediction};
pub use report::{EvalReport, SceneResult, Summary};
pub use score::{Judged, Match, Outcome, SceneScore, SceneTruth};

use crate::dataset::{BenchSet, ModelInfo, SceneEntry, SceneGt};

/// Thresholds of the protocol (defaults: evaluate.py's).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EvalOptions {
    /// Instances less visible than this are ignored (`--min-visib`, 0.25).
    pub min_visib: f64,
    /// Largest rotation error of a hit in degrees (`--rre`, 15).
    pub rre_max_deg: f64,
    /// Largest translation error of a hit in voxel sizes (`--rte-voxels`, 4).
    pub rte_voxels: f64,
    /// Float summation of the Python version to agree with.
    pub summation: Summation,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self { min_visib: 0.25, rre_max_deg: 15.0, rte_voxels: 4.0, summation: Summation::default() }
    }
}

/// Scores the prediction files `pred_dir/<scene>.json` of every scene of `set`.
pub fn evaluate_set(set: &BenchSet, pred_dir: &Path, opts: &EvalOptions) -> Result<EvalReport, EvalError> {
    if !pred_dir.is_dir() {
        return Err(EvalError::PredDir(pred_dir.display().to_string()));
    }
    evaluate_with(set, opts, |scene| {
        predictions::read_for_scoring(&PredictionFile::path_for(pred_dir, &scene.name))
    })
}

/// Scores every scene of `set` with the predictions `predictions_for` gives (an `Err` makes the
/// scene failed), e.g. predictions held in memory.
pub fn evaluate_with(
    set: &BenchSet,
    opts: &EvalOptions,
    mut predictions_for: impl FnMut(&SceneEntry) -> Result<Vec<ScoredPrediction>, PredictionFault>,
) -> Result<EvalReport, EvalError> {
    let models = ExactModels::read(set)?;
    let mut scenes = Vec::with_capacity(set.scenes.len());
    for entry in &set.scenes {
        let (object, truth) = models.truth(entry, opts)?;
        let (preds, fault) = match predictions_for(entry) {
            Ok(p) => (p, None),
            Err(f) => (Vec::new(), Some(f)),
        };
        scenes.push(SceneResult {
            scene: entry.name.clone(),
            object,
            score: score::score(&truth, &preds, opts),
            failed: fault.is_some(),
            error: fault.map(|f| f.to_string()),
        });
    }
    Ok(EvalReport::new(*opts, scenes))
}

/// The set's models, with the scenes' ground truth read on demand.
struct ExactModels {
    set: BenchSet,
}

impl ExactModels {
    fn read(set: &BenchSet) -> Result<Self, EvalError> {
        Ok(Self { set: set.clone() })
    }

    /// The object name and the prepared ground truth of a scene.
    fn truth(&self, entry: &SceneEntry, opts: &EvalOptions) -> Result<(String, SceneTruth), EvalError> {
        let path = entry.gt_path();
        let raw: serde_json::Value = crate::dataset::read_json(&path)?;
        if raw.get("instances").is_none() {
            return Err(EvalError::NoInstances(path.display().to_string()));
        }
        let gt: SceneGt = serde_json::from_value(raw).map_err(|e| crate::dataset::DatasetError::Json {
            path: path.display().to_string(),
            source: e,
        })?;
        let (name, model): (&str, &ModelInfo) = self.set.model_for(&entry.name, &gt)?;
        Ok((gt.object_name(), SceneTruth::new(&entry.name, &gt, name, model, opts)?))
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;

    fn write(path: &Path, text: &str) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, text).unwrap();
    }

    const POSE: &str = "[1,0,0,0, 0,1,0,0, 0,0,1,0.5, 0,0,0,1]";

    /// Scenes a..e with one visible instance each; predictions: a exact, b missing, c not JSON,
    /// d a pose of 15 numbers, e a list instead of an object.
    #[test]
    fn bad_prediction_files_fail_their_scene_only() {
        let dir = tempfile::tempdir().unwrap();
        let (root, pred) = (dir.path().join("set"), dir.path().join("pred"));
        write(
            &root.join("models/models.json"),
            r#"{"m": {"file": "m.stl", "diameter_m": 0.04, "voxel_size": 0.001}}"#,
        );
        for s in ["a", "b", "c", "d", "e"] {
            let gt =
                format!(r#"{{"model": "../../models/m.stl", "instances": [{{"id": 0, "pose": {POSE}}}]}}"#);
            write(&root.join(format!("scenes/{s}/gt.json")), &gt);
        }
        write(&pred.join("a.json"), &format!(r#"{{"instances": [{{"pose": {POSE}, "confidence": 1}}]}}"#));
        write(&pred.join("c.json"), "not json");
        write(&pred.join("d.json"), r#"{"instances": [{"pose": [1,0,0,0, 0,1,0,0, 0,0,1,0.5, 0,0,0]}]}"#);
        write(&pred.join("e.json"), "[]");
        let set = BenchSet::open(&root).unwrap();
        let rep = evaluate_set(&set, &pred, &EvalOptions::default()).unwrap();
        let failed: Vec<bool> = rep.scenes.iter().map(|r| r.failed).collect();
        assert_eq!(failed, [false, true, true, true, true]);
        for r in &rep.scenes[1..] {
            assert_eq!(
                (r.score.predictions, r.score.recall, r.score.precision),
                (0, 0.0, 0.0),
                "{}",
                r.scene
            );
            assert!(r.error.is_some());
        }
        assert_eq!((rep.overall.mr, rep.overall.mp, rep.overall.failed), (0.2, 0.2, 4));
        assert!(rep.scenes[3].error.as_deref().unwrap().contains("15 numbers"));
        assert!(matches!(
            evaluate_set(&set, &dir.path().join("none"), &EvalOptions::default()),
            Err(EvalError::PredDir(_))
        ));
    }
}
