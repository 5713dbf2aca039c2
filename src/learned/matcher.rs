//! Learned matching: the dual-masking network registers the model to each proposal; its
//! hypotheses then go through the same ICP refinement, verification and duplicate suppression
//! as the geometric matcher's, so confidences mean the same whichever matched.

use std::sync::Arc;

use nalgebra::{Point3, Translation3};

use super::focuser::to_diameters;
use super::match_inputs::{MatchSide, crop_frame};
use super::match_post::{MatchOutputs, MatchResult, Side, postprocess};
use super::match_runtime::{MatchModelFeatures, MatchModelViews, MatchNetwork};
use super::match_views::model_view_sides;
use super::runtime::LearnedError;
use crate::deadline::Deadline;
use crate::focus::proposal::Proposal;
use crate::geometry::Pose;
use crate::geometry::kdtree::KdIndex;
use crate::matching::geometric::PpfMatcher;
use crate::matching::{Hypothesis, MatchError, Matcher};
use crate::model::PreparedModel;
use crate::scene::SceneData;

/// The model side of the matching network for a prepared model (its surface samples).
pub fn match_model_side(model: &PreparedModel, net: &MatchNetwork) -> Option<MatchSide> {
    MatchSide::build(&to_diameters(&model.samples.points, model.diameter), &net.config.inputs)
}

/// Every model side the network matches a proposal against: the whole model, or its views
/// where the network was trained on views (`model_views` in its config).
pub fn match_model_sides(model: &PreparedModel, net: &MatchNetwork) -> Vec<MatchSide> {
    match net.config.model_views {
        0 => match_model_side(model, net).into_iter().collect(),
        n => model_view_sides(model, &net.config.inputs, n).into_iter().flatten().collect(),
    }
}

/// A pose of the network's frames (model diameters -> crop diameters around `center`) in
/// metres: x_cam = d (R x_m / d + t) + c = R x_m + (d t + c).
pub fn to_metres(pose: &Pose, center: &Point3<f64>, diameter: f64) -> Pose {
    let t = pose.translation.vector * diameter + center.coords;
    Pose::from_parts(Translation3::from(t), pose.rotation)
}

/// The network's outputs for one proposal against each model side.
struct NetworkRun {
    /// The crop side the outputs were computed on.
    crop: MatchSide,
    /// One per entry of `features.sides`, in order (fewer where the deadline passed).
    outputs: Vec<MatchOutputs>,
    features: Arc<MatchModelViews>,
}

/// Stops between model sides once `deadline` has passed, with the sides done so far (the
/// caller checks the deadline).
fn run_network(
    net: &MatchNetwork,
    scene: &SceneData,
    proposal: &Proposal,
    model: &PreparedModel,
    deadline: Deadline,
) -> Result<Option<NetworkRun>, LearnedError> {
    let features = net.features_of(model)?;
    let pts: Vec<Point3<f32>> = proposal.fine.iter().map(|&i| scene.fine.points[i]).collect();
    let crop = crop_frame(&pts, &proposal.center.position, model.diameter);
    let Some(side) = MatchSide::build(&crop, &net.config.inputs) else { return Ok(None) };
    let crop_features = net.crop_features(&side)?;
    let outputs = features
        .sides
        .iter()
        .take_while(|_| !deadline.expired())
        .map(|f| net.proposal_outputs(&side, &crop_features, f))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Some(NetworkRun { crop: side, outputs, features }))
}

/// The post-processing of one side's outputs.
fn post(net: &MatchNetwork, crop: &MatchSide, out: &MatchOutputs, model: &MatchModelFeatures) -> MatchResult {
    let cfg = &net.config;
    let model_points: Vec<Point3<f32>> =
        model.points_1.chunks_exact(3).map(|c| Point3::new(c[0], c[1], c[2])).collect();
    postprocess(
        out,
        &Side { points_1: crop.level(1), up_1: &crop.up_1 },
        &Side { points_1: &model_points, up_1: &model.up_1 },
        cfg.inputs.d_model,
        cfg.c_fine,
        &cfg.matching,
    )
}

/// A hybrid of the two matchers: the network's instance mask selects the proposal points
/// that belong to the instance, and point-pair matching runs on those only, so neighbouring
/// parts in the crop cannot win the vote.
pub struct MaskedPairMatcher {
    pub net: Arc<MatchNetwork>,
    pub pairs: PpfMatcher,
    /// Below this many masked coarse points the whole proposal is matched.
    pub min_points: usize,
}

impl MaskedPairMatcher {
    pub fn new(net: Arc<MatchNetwork>) -> Self {
        Self { net, pairs: PpfMatcher::default(), min_points: 20 }
    }

    /// The proposal's coarse points on the instance: those whose nearest crop superpoint the
    /// network marks as instance.
    pub fn instance_points(
        &self,
        scene: &SceneData,
        proposal: &Proposal,
        model: &PreparedModel,
        deadline: Deadline,
    ) -> Result<Option<Vec<usize>>, LearnedError> {
        let Some(run) = run_network(&self.net, scene, proposal, model, deadline)? else { return Ok(None) };
        // The crop's instance mask as the model side that matches it best sees it.
        let best = (0..run.outputs.len()).max_by_key(|&k| {
            (
                post(&self.net, &run.crop, &run.outputs[k], &run.features.sides[k]).inliers,
                std::cmp::Reverse(k),
            )
        });
        let Some(out) = best.map(|k| &run.outputs[k]) else { return Ok(None) };
        let nodes = KdIndex::new(run.crop.inputs.nodes());
        let threshold = self.net.config.matching.mask_logit;
        let pts: Vec<Point3<f32>> = proposal.coarse.iter().map(|&i| scene.coarse.points[i]).collect();
        let crop = crop_frame(&pts, &proposal.center.position, model.diameter);
        Ok(Some(
            proposal
                .coarse
                .iter()
                .zip(&crop)
                .filter(|(_, p)| nodes.nearest(p).is_some_and(|n| out.inst_logit[n.index] > threshold))
                .map(|(&i, _)| i)
                .collect(),
        ))
    }
}

impl Matcher for MaskedPairMatcher {
    fn name(&self) -> &'static str {
        "masked point pairs"
    }

    fn match_proposal(
        &self,
        scene: &SceneData,
        proposal: &Proposal,
        model: &PreparedModel,
        deadline: Deadline,
    ) -> Result<Vec<Hypothesis>, MatchError> {
        deadline.check()?;
        let keep = self
            .instance_points(scene, proposal, model, deadline)
            .map_err(|e| MatchError::Network(e.to_string()))?;
        deadline.check()?;
        match keep {
            Some(keep) if keep.len() >= self.min_points => {
                let masked = Proposal { coarse: keep, ..proposal.clone() };
                self.pairs.match_proposal(scene, &masked, model, deadline)
            }
            _ => self.pairs.match_proposal(scene, proposal, model, deadline),
        }
    }
}

/// The matching network: its hypotheses, or an error the pipeline decides about.
pub struct LearnedMatcher {
    pub net: Arc<MatchNetwork>,
}

impl LearnedMatcher {
    pub fn new(net: Arc<MatchNetwork>) -> Self {
        Self { net }
    }

    /// The network's result for one proposal against each model side, in its own frames.
    pub fn try_match_raw(
        &self,
        scene: &SceneData,
        proposal: &Proposal,
        model: &PreparedModel,
        deadline: Deadline,
    ) -> Result<Vec<MatchResult>, LearnedError> {
        let Some(run) = run_network(&self.net, scene, proposal, model, deadline)? else {
            return Ok(Vec::new());
        };
        Ok(run
            .outputs
            .iter()
            .zip(&run.features.sides)
            .map(|(out, f)| post(&self.net, &run.crop, out, f))
            .collect())
    }

    /// Hypotheses in metres (model -> camera), best first: every side's, ranked by its
    /// inliers. All of them go on to refinement and the scan test, which pick the view: cut to
    /// the best three, as one side gives, dev MF with true centers was 74.1 instead of 88.1
    /// (BENCHMARKS.md section 35).
    pub fn try_match(
        &self,
        scene: &SceneData,
        proposal: &Proposal,
        model: &PreparedModel,
        deadline: Deadline,
    ) -> Result<Vec<Hypothesis>, LearnedError> {
        let results = self.try_match_raw(scene, proposal, model, deadline)?;
        let mut out: Vec<Hypothesis> = results
            .iter()
            .flat_map(|r| {
                let n = r.hypotheses.len();
                r.hypotheses.iter().enumerate().map(move |(k, h)| Hypothesis {
                    pose: to_metres(h, &proposal.center.position, model.diameter),
                    // Ranked by the post-processing; the verification scores them afterwards.
                    score: (r.inliers as f64) * (n - k) as f64 / n as f64,
                })
            })
            .collect();
        // Stable: equal scores keep the sides' order.
        out.sort_by(|a, b| b.score.total_cmp(&a.score));
        Ok(out)
    }
}

impl Matcher for LearnedMatcher {
    fn name(&self) -> &'static str {
        "learned"
    }

    fn match_proposal(
        &self,
        scene: &SceneData,
        proposal: &Proposal,
        model: &PreparedModel,
        deadline: Deadline,
    ) -> Result<Vec<Hypothesis>, MatchError> {
        deadline.check()?;
        let hyps = self
            .try_match(scene, proposal, model, deadline)
            .map_err(|e| MatchError::Network(e.to_string()))?;
        // The views left out at the deadline would have changed the answer: none is given.
        deadline.check()?;
        Ok(hyps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn metres_pose_maps_like_the_crop_frame() {
        let (c, d) = (Point3::new(0.1, -0.2, 0.9), 0.04);
        let pose = Pose::from_parts(
            Translation3::new(0.3, 0.1, -0.2),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.3),
        );
        let xm = Point3::new(0.01, 0.02, -0.005);
        let crop = pose * (xm / d);
        let want = crop * d + c.coords;
        assert!((to_metres(&pose, &c, d) * xm - want).norm() < 1e-12);
    }
}
