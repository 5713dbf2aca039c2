//! focusreg: multi-instance point cloud registration by focus-and-match (3DFMNet).
//!
//! The modules follow the data flow of a request:
//!
//! * [`cloud`]: point clouds and meshes, and the file formats they arrive in;
//! * [`geometry`]: the kernels every stage uses (k-d tree, voxel grid, normals, clustering,
//!   rigid transforms, Procrustes, ICP, mesh sampling);
//! * [`dataset`]: the on-disk layout of bench sets (scenes with ground truth and models);
//! * [`synth`]: a bin-picking scene simulator that writes that layout;
//! * [`eval`]: the multi-instance scorer (MR / MP / MF, one-to-one, symmetry-aware).

pub mod cloud;
pub mod dataset;
pub mod geometry;
pub mod synth;
