//! Learning-free matching inside a proposal: point-pair pose voting restricted to the crop,
//! then clustering of the per-reference poses (Drost's pose clustering), best clusters first.

use nalgebra::{Point3, Vector3};

use super::{Hypothesis, MatchError, Matcher};
use crate::deadline::Deadline;
use crate::features::ppf_vote::{RefVote, VoteModel, VoteParams, VoteScene, partner_index, vote};
use crate::focus::proposal::Proposal;
use crate::geometry::Pose;
use crate::geometry::transform::{rotation_error_deg, translation_error};
use crate::model::PreparedModel;
use crate::scene::SceneData;

/// Point-pair matching of one proposal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PpfMatcher {
    /// Every n-th proposal point within `ref_radius` model radii of the center is a
    /// reference point.
    pub ref_stride: usize,
    pub ref_radius: f64,
    /// Pose clusters: rotation threshold (degrees) and translation threshold (diameters).
    pub cluster_rotation_deg: f64,
    pub cluster_translation: f64,
    /// Hypotheses returned per proposal.
    pub max_hypotheses: usize,
    /// Peaks kept per reference point before the center gate.
    pub peaks_per_ref: usize,
    /// A vote counts only when it puts the model center within this fraction of the model's
    /// smallest extent of the proposal center: the crop also holds neighbouring parts, and
    /// without the gate the best-visible neighbour wins every proposal it touches.
    pub center_gate_extent: f64,
}

impl Default for PpfMatcher {
    fn default() -> Self {
        Self {
            ref_stride: 3,
            ref_radius: 1.0,
            cluster_rotation_deg: 15.0,
            cluster_translation: 0.1,
            max_hypotheses: 3,
            peaks_per_ref: 3,
            center_gate_extent: 0.5,
        }
    }
}

impl PpfMatcher {
    /// The center gate in metres, kept between two voxels and a quarter diameter.
    pub fn center_gate(&self, model: &PreparedModel) -> f64 {
        (self.center_gate_extent * model.min_extent()).clamp(2.0 * model.voxel, 0.25 * model.diameter)
    }
}

impl Matcher for PpfMatcher {
    fn name(&self) -> &'static str {
        "geometric"
    }

    fn match_proposal(
        &self,
        scene: &SceneData,
        proposal: &Proposal,
        model: &PreparedModel,
        deadline: Deadline,
    ) -> Result<Vec<Hypothesis>, MatchError> {
        let points: Vec<Point3<f32>> = proposal.coarse.iter().map(|&i| scene.coarse.points[i]).collect();
        let normals: Vec<Vector3<f32>> = proposal.coarse.iter().map(|&i| scene.coarse.normals[i]).collect();
        let index = partner_index(&points);
        // Reference points near the center are on the instance more often than those at the
        // rim of the crop, which mostly belong to neighbours.
        let c = proposal.center.position.cast::<f32>();
        let inner = (self.ref_radius * model.radius) as f32;
        let refs: Vec<usize> = (0..points.len())
            .filter(|&i| (points[i] - c).norm() <= inner)
            .step_by(self.ref_stride.max(1))
            .collect();
        let votes = vote(
            &VoteScene { points: &points, normals: &normals, index: index.as_ref() },
            &VoteModel {
                table: &model.ppf,
                points: &model.ppf_points.points,
                normals: model.ppf_points.normals.as_deref().unwrap_or_default(),
                diameter: model.diameter as f32,
            },
            &refs,
            &VoteParams { peaks_per_ref: self.peaks_per_ref, ..VoteParams::default() },
            deadline,
        )?;
        let gate = self.center_gate(model);
        let votes: Vec<RefVote> = votes
            .into_iter()
            .filter(|v| (v.pose * model.center - proposal.center.position).norm() < gate)
            .collect();
        Ok(cluster_poses(votes, self.cluster_rotation_deg, self.cluster_translation * model.diameter)
            .into_iter()
            .take(self.max_hypotheses)
            .collect())
    }
}

/// Greedy pose clustering: votes taken by weight join the first cluster whose seed pose is
/// within the thresholds; a cluster's score is its summed votes and its pose the seed's.
pub fn cluster_poses(mut votes: Vec<RefVote>, rot_deg: f64, trans: f64) -> Vec<Hypothesis> {
    votes.sort_by_key(|v| std::cmp::Reverse(v.votes));
    let mut clusters: Vec<(Pose, f64)> = Vec::new();
    for v in votes {
        match clusters
            .iter_mut()
            .find(|(p, _)| translation_error(p, &v.pose) < trans && rotation_error_deg(p, &v.pose) < rot_deg)
        {
            Some(c) => c.1 += v.votes as f64,
            None => clusters.push((v.pose, v.votes as f64)),
        }
    }
    clusters.sort_by(|a, b| b.1.total_cmp(&a.1));
    clusters.into_iter().map(|(pose, score)| Hypothesis { pose, score }).collect()
}
