//! Matching: pair-wise registration of the model to one proposal, producing pose hypotheses.
//!
//! A [`Matcher`] is the learning-free point-pair vote ([`geometric`]), the learned dual-masking
//! network or point-pair voting on its instance mask (`crate::learned::matcher`); the pose
//! stage after it does not care which.

pub mod geometric;

use crate::deadline::{Deadline, Expired};
use crate::focus::proposal::Proposal;
use crate::geometry::Pose;
use crate::model::PreparedModel;
use crate::scene::SceneData;

/// A candidate pose (model -> scene) with the matcher's own score (higher is better).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hypothesis {
    pub pose: Pose,
    pub score: f64,
}

/// Why a matcher produced no hypotheses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MatchError {
    #[error(transparent)]
    Expired(#[from] Expired),
    /// A learned matcher's network could not run; what to do then is the pipeline's policy.
    #[error("matching network: {0}")]
    Network(String),
}

/// A matching stage.
pub trait Matcher: Send + Sync {
    fn name(&self) -> &'static str;
    /// Hypotheses for the instance in `proposal`, best first; gives up once `deadline` has
    /// passed.
    fn match_proposal(
        &self,
        scene: &SceneData,
        proposal: &Proposal,
        model: &PreparedModel,
        deadline: Deadline,
    ) -> Result<Vec<Hypothesis>, MatchError>;
}
