//! focusreg: multi-instance point cloud registration by focus-and-match (3DFMNet).
//!
//! The modules follow the data flow of a request:
//!
//! * [`cloud`]: point clouds and meshes, and the file formats they arrive in;
//! * [`geometry`]: the kernels every stage uses (k-d tree, voxel grid, normals, clustering,
//!   rigid transforms, Procrustes, ICP, mesh sampling);
//! * [`features`]: descriptors (point pair features and their model table, pose voting);
//! * [`model`]: a CAD model prepared once for registration, and its stored form;
//! * [`focus`]: where are the instances (centers), and the proposal crop around each;
//! * [`matching`]: pair-wise registration of the model to one proposal;
//! * [`pose`]: refinement, verification against the scan, confidence, de-duplication;
//! * [`pipeline`]: the stages wired together, with per-stage timing;
//! * [`dataset`]: the on-disk layout of bench sets (scenes with ground truth and models);
//! * [`synth`]: a bin-picking scene simulator that writes that layout;
//! * [`eval`]: the multi-instance scorer (MR / MP / MF, one-to-one, symmetry-aware).

pub mod cloud;
pub mod dataset;
pub mod deadline;
pub mod eval;
pub mod features;
pub mod focus;
pub mod geometry;
pub mod learned;
pub mod matching;
pub mod memory;
pub mod model;
pub mod pipeline;
pub mod pose;
pub mod scene;
pub mod service;
pub mod stats;
pub mod synth;
