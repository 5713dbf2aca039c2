//! From hypotheses to answers: refinement, verification against the scan, confidence and
//! duplicate suppression.

pub mod dedup;
pub mod refine;
pub mod verify;
