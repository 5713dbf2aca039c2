//! Errors of the registration pipeline: what about a scene or model makes it unusable.

/// Why a registration could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PipelineError {
    #[error("the scene has no points")]
    EmptyScene,
    #[error("scene point {index} has a NaN or infinite coordinate")]
    NonFinitePoint { index: usize },
    #[error("no scene point lies in front of the camera (z > 0): scenes must be in the camera frame")]
    NothingInFront,
    #[error("the scene has only {got} points at the model's voxel size, at least {min} are needed")]
    TooFewPoints { got: usize, min: usize },
}
