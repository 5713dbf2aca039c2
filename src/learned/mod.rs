//! The learned 3DFMNet stages, served with ONNX Runtime.
//!
//! Data flow of learned focusing: the scene (already voxelised and without support planes, as
//! for every focuser) and the model are scaled to model diameters ([`config`]); [`inputs`]
//! builds the KPConv pyramid, neighbour indices and superpoint graph; the graph runs in ONNX
//! Runtime ([`runtime`]): once per CAD model for the model branch, once per scene for the
//! scene branch; [`focuser`] shifts the superpoints by their predicted offsets, keeps the
//! object ones and clusters them into centers.
//!
//! Learned matching works per proposal: [`match_inputs`] builds the crop's inputs in the crop
//! frame, [`match_runtime`] runs the proposal graph against the model branch stored with the
//! model (the whole model, or each of its [`match_views`] for a network trained on views),
//! [`match_post`] masks, matches (Sinkhorn) and solves local-to-global poses, and
//! [`matcher`] hands the hypotheses to the pipeline's refinement and verification.
//!
//! Training is tooling (`train/`, PyTorch): it reads samples written by [`dataset`] and ships
//! ONNX graphs and `config.json` in `models/focus/` and `models/match/`.

pub mod config;
pub mod dataset;
pub mod feature_cache;
pub mod focuser;
pub mod inputs;
pub mod match_inputs;
pub mod match_post;
pub mod match_runtime;
pub mod match_targets;
pub mod match_views;
pub mod matcher;
pub mod npy;
pub mod runtime;
pub mod session_pool;
pub mod targets;

pub use config::FocusNetConfig;
pub use feature_cache::ModelBranch;
pub use focuser::LearnedFocuser;
pub use match_runtime::{MatchModelFeatures, MatchNetwork};
pub use matcher::LearnedMatcher;
pub use runtime::{FocusNetwork, LearnedError, ModelFeatures};
