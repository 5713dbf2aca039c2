//! Focusing: where in the scene are the instances? Produces instance centers with scores, and
//! crops a proposal around each; matching then works on one proposal at a time.
//!
//! A [`Focuser`] is either the learning-free point-pair vote ([`geometric`]) or the learned
//! 3DFMNet focusing network (`crate::learned`); both produce the same [`Center`]s.

pub mod geometric;
pub mod modes;
pub mod proposal;

use nalgebra::Point3;

use crate::deadline::{Deadline, Expired};
use crate::model::PreparedModel;
use crate::scene::SceneData;

/// A predicted instance center (scene frame, metres) and how strongly it is supported.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Center {
    pub position: Point3<f64>,
    pub score: f64,
}

/// Why a focuser produced no centers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FocusError {
    #[error(transparent)]
    Expired(#[from] Expired),
    /// A learned focuser's network could not run; what to do then is the pipeline's policy.
    #[error("focusing network: {0}")]
    Network(String),
}

/// A focusing stage.
pub trait Focuser: Send + Sync {
    /// Short name for logs and reports.
    fn name(&self) -> &'static str;
    /// Instance centers, best first; gives up once `deadline` has passed.
    fn focus(
        &self,
        scene: &SceneData,
        model: &PreparedModel,
        deadline: Deadline,
    ) -> Result<Vec<Center>, FocusError>;
}
