//! From hypotheses to answers: refinement, verification against the scan and the scene around
//! the pose, calibrated confidence and duplicate suppression.

pub mod ambiguity;
pub mod canonical;
pub mod collision;
pub mod dedup;
pub mod evidence;
pub mod picking;
pub mod refine;
pub mod verify;
