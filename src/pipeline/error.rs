//! Errors of the registration pipeline: the scene's, and a deadline passed between or inside
//! the stages.

use crate::deadline::Expired;
use crate::scene::SceneError;

/// Why a registration could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Scene(SceneError),
    #[error("the request's deadline passed during registration")]
    Expired,
}

impl From<SceneError> for PipelineError {
    fn from(e: SceneError) -> Self {
        match e {
            SceneError::Expired(_) => PipelineError::Expired,
            e => PipelineError::Scene(e),
        }
    }
}

impl From<Expired> for PipelineError {
    fn from(_: Expired) -> Self {
        PipelineError::Expired
    }
}
