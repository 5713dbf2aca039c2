//! Errors of the evaluation layer. A bad prediction file is not one of them: it makes its scene
//! *failed* (see [`super::PredictionFault`]). These stop the whole evaluation.

use crate::dataset::DatasetError;

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The set itself (models.json unreadable, no scenes, a gt.json that does not parse, a
    /// model missing from models.json) or a file that cannot be written.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{0} has no \"instances\" (a blind copy? the evaluator needs the ground truth)")]
    NoInstances(String),
    #[error("prediction folder {0} does not exist or is not a folder")]
    PredDir(String),
    #[error("scene {scene}: ground-truth instance {id} has a pose of {len} numbers, not 16")]
    GtPose { scene: String, id: i64, len: usize },
    #[error("model {model}: symmetry {index} has {len} numbers, not 16")]
    Symmetry { model: String, index: usize, len: usize },
}
