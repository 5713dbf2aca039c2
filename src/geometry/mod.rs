//! Geometry kernels shared by every stage of the pipeline.
//!
//! Each kernel is tested against a brute-force version or a known answer on random data;
//! `focusreg bench-kernels` times them on 100k and 1M points.

pub mod ball_query;
pub mod dbscan;
pub mod grid_index;
pub mod icp;
pub mod kdtree;
pub mod near_symmetry;
pub mod normals;
pub mod procrustes;
pub mod sampling;
pub mod symmetry;
pub mod transform;
pub mod voxel;

pub use kdtree::{KdIndex, Neighbor};
pub use transform::{Pose, PoseError};
