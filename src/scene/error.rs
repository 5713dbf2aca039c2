//! What about a scene makes it unusable.

use crate::deadline::Expired;

/// Why a scene could not be prepared.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneError {
    #[error("the scene has no points")]
    EmptyScene,
    #[error("scene point {index} has a NaN or infinite coordinate")]
    NonFinitePoint { index: usize },
    #[error("no scene point lies in front of the camera (z > 0): scenes must be in the camera frame")]
    NothingInFront,
    #[error("the scene has only {got} points at the model's voxel size, at least {min} are needed")]
    TooFewPoints { got: usize, min: usize },
    /// The scene is far larger than any camera sees in metres, compared with the model: almost
    /// always a file in millimetres.
    #[error(
        "the scene spans {extent:.1} m, {ratio:.0} times the model's diameter of {diameter:.3} m: \
         is the scene in millimetres (send it with units=mm)?"
    )]
    ImplausibleScale { extent: f64, diameter: f64, ratio: f64 },
    #[error(transparent)]
    Expired(#[from] Expired),
}
