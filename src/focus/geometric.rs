//! Learning-free focusing: every scene reference point votes, through the model's pair-feature
//! table, for the pose its neighbourhood supports; each pose implies where the model's center
//! is, and the dense spots of those implied centers are the instances.
//!
//! Centers are what focusing needs and they are robust where poses are not: all poses of a
//! symmetric part put its center at the same place.

use nalgebra::Point3;

use super::modes::find_modes;
use super::{Center, FocusError, Focuser};
use crate::deadline::Deadline;
use crate::features::ppf_vote::{VoteModel, VoteParams, VoteScene, vote};
use crate::model::PreparedModel;
use crate::scene::SceneData;

/// Point-pair center voting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PpfFocuser {
    /// Every n-th coarse scene point is a reference point.
    pub ref_stride: usize,
    /// Mean-shift bandwidth as a fraction of the model's smallest extent.
    pub bandwidth_extent: f64,
    /// Modes lighter than this fraction of the heaviest are dropped.
    pub min_relative_score: f64,
    /// Modes with fewer supporting references are dropped.
    pub min_votes: usize,
    /// At most this many centers.
    pub max_centers: usize,
    /// Pose-voting settings (alpha resolution, peaks per reference).
    pub vote: VoteParams,
}

impl Default for PpfFocuser {
    fn default() -> Self {
        Self {
            ref_stride: 3,
            bandwidth_extent: 0.25,
            min_relative_score: 0.05,
            min_votes: 3,
            max_centers: 64,
            vote: VoteParams::default(),
        }
    }
}

impl PpfFocuser {
    /// Bandwidth in metres: a quarter of the smallest extent (two parts' centers are rarely
    /// closer than half of it), kept between two voxels and a fifth of the diameter.
    pub fn bandwidth(&self, model: &PreparedModel) -> f64 {
        (self.bandwidth_extent * model.min_extent()).clamp(2.0 * model.voxel, 0.2 * model.diameter)
    }
}

impl Focuser for PpfFocuser {
    fn name(&self) -> &'static str {
        "geometric"
    }

    fn focus(
        &self,
        scene: &SceneData,
        model: &PreparedModel,
        deadline: Deadline,
    ) -> Result<Vec<Center>, FocusError> {
        let s = &scene.coarse;
        if s.is_empty() {
            return Ok(Vec::new());
        }
        let refs: Vec<usize> = (0..s.len()).step_by(self.ref_stride.max(1)).collect();
        let model_normals = model.ppf_points.normals.as_deref().unwrap_or_default();
        let votes = vote(
            &VoteScene { points: &s.points, normals: &s.normals, index: Some(&s.index) },
            &VoteModel {
                table: &model.ppf,
                points: &model.ppf_points.points,
                normals: model_normals,
                diameter: model.diameter as f32,
            },
            &refs,
            &self.vote,
            deadline,
        )?;
        let centers: Vec<Point3<f32>> = votes.iter().map(|v| (v.pose * model.center).cast::<f32>()).collect();
        let weights: Vec<f64> = votes.iter().map(|v| v.votes as f64).collect();
        let modes = find_modes(&centers, &weights, self.bandwidth(model) as f32, 20);
        let top = modes.first().map_or(0.0, |m| m.weight);
        Ok(modes
            .into_iter()
            .filter(|m| m.count >= self.min_votes && m.weight >= self.min_relative_score * top)
            .take(self.max_centers)
            .map(|m| Center { position: m.position, score: m.weight })
            .collect())
    }
}
