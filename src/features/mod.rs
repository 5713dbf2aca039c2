//! Descriptors computed on oriented point clouds and precomputed per CAD model.

pub mod ppf;
pub mod ppf_vote;
