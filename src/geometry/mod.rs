//! Geometry kernels shared by every stage of the pipeline.
//!
//! Each kernel is tested against a brute-force version on random data; `focusreg
//! bench-kernels` times them on 100k and 1M points.

pub mod kdtree;
pub mod sampling;
pub mod symmetry;
pub mod transform;

pub use kdtree::{KdIndex, Neighbor};
pub use transform::{Pose, PoseError};
