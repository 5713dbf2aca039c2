//! The matching network in ONNX Runtime: the model branch (the encoder of the CAD model or of
//! each of its views, once per upload, stored with the model as [`MatchModelViews`]), the crop
//! branch (the crop's encoder, once per proposal) and the proposal branch (per proposal and
//! model side: self- and two-way cross-attention, both mask heads and the features of coarse
//! and point matching), then [`super::match_post`] in Rust.

use std::path::Path;

use ort::session::{Session, SessionInputValue};
use serde::{Deserialize, Serialize};

use std::sync::Arc;

use super::config::FocusNetConfig;
use super::feature_cache::{CachedBranch, FeatureCache};
use super::inputs::NetInputs;
use super::match_inputs::MatchSide;
use super::match_post::{MatchOutputs, MatchPostParams};
use super::match_views::model_center;
use super::runtime::{
    LearnedError, SessionPool, branch_values, ensure_same_network, extract, flat_points, load_graphs, view,
};
use crate::model::PreparedModel;

/// `models/match/config.json`: the input pre-processing (the focusing network's settings
/// format) and the post-processing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MatchNetConfig {
    #[serde(flatten)]
    pub inputs: FocusNetConfig,
    pub matching: MatchPostParams,
    /// Width of the point-matching features (the superpoint features are `inputs.d_model`).
    pub c_fine: usize,
    /// The model side is this many views of the model ([`super::match_views`]), each matched
    /// against every proposal; 0: the whole model, one side (networks trained before views).
    #[serde(default)]
    pub model_views: usize,
}

/// What the model branch computes once per CAD model, with the model-side inputs the
/// proposal branch and the post-processing read (so nothing is rebuilt per proposal).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MatchModelFeatures {
    pub network: String,
    /// `m2 x d_model` encoder features of the model's superpoints.
    pub nodes: Vec<f32>,
    /// `m1 x c_fine` level-1 features.
    pub fine: Vec<f32>,
    /// Level-1 and level-2 points (diameters, CAD frame), flat `x y z`.
    pub points_1: Vec<f32>,
    pub points_2: Vec<f32>,
    pub knn: Vec<i64>,
    pub dist: Vec<f32>,
    pub angle: Vec<f32>,
    pub geodesic: Vec<f32>,
    pub k: usize,
    pub angle_k: usize,
    pub up_1: Vec<i64>,
}

impl MatchModelFeatures {
    pub fn num_nodes(&self) -> usize {
        self.points_2.len() / 3
    }

    pub fn num_fine(&self) -> usize {
        self.points_1.len() / 3
    }
}

/// The crop branch's output for one proposal.
#[derive(Debug, Clone, PartialEq)]
pub struct CropFeatures {
    /// `n2 x d_model` projected superpoint features (with the center embedding).
    pub nodes: Vec<f32>,
    /// `n1 x c_fine` level-1 features.
    pub fine: Vec<f32>,
}

/// The model branch's output for every side of one model: one entry for the whole model, or
/// one per view that shows enough of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MatchModelViews {
    pub sides: Vec<MatchModelFeatures>,
}

/// The shipped matching network: its three graphs, their settings, and the model branch's output
/// for every model it has seen.
pub struct MatchNetwork {
    pub config: MatchNetConfig,
    /// Content hash of the weights, stored with the model features they produce.
    pub id: String,
    model_branch: SessionPool,
    crop_branch: SessionPool,
    proposal_branch: SessionPool,
    features: FeatureCache<MatchModelViews>,
}

/// An output: shape and values.
type Tensor = (Vec<usize>, Vec<f32>);

fn run_named(
    s: &mut Session,
    mut values: Vec<(&'static str, SessionInputValue<'_>)>,
    outputs: &[&str],
) -> Result<Vec<Tensor>, LearnedError> {
    // The exporter drops inputs a graph does not read; feed only those it declares.
    values.retain(|(name, _)| s.inputs().iter().any(|i| i.name() == *name));
    let out = s.run(values).map_err(|e| LearnedError::Inference(e.to_string()))?;
    outputs.iter().map(|name| extract(&out, name)).collect()
}

impl MatchNetwork {
    /// Loads `dir/{config.json, match_model_branch.onnx, match_crop_branch.onnx,
    /// match_proposal_branch.onnx}`.
    pub fn load(dir: &Path, sessions: usize, threads: usize) -> Result<Self, LearnedError> {
        let g = load_graphs(
            dir,
            "matchnet",
            ["match_model_branch.onnx", "match_crop_branch.onnx", "match_proposal_branch.onnx"],
            |c: &MatchNetConfig| c.inputs.validate(),
            sessions,
            threads,
        )?;
        let features = FeatureCache::new(&g.id);
        let [model_branch, crop_branch, proposal_branch] = g.graphs;
        Ok(Self { config: g.config, id: g.id, model_branch, crop_branch, proposal_branch, features })
    }

    /// Runs the crop branch (the crop's encoder) once per proposal: what the proposal branch
    /// reads of the crop against every model side.
    pub fn crop_features(&self, crop: &MatchSide) -> Result<CropFeatures, LearnedError> {
        let inp = &crop.inputs;
        let points = flat_points(inp);
        let values = branch_values(inp, &points)?;
        let (nodes, fine) = self.encode(&self.crop_branch, ["crop_nodes", "crop_fine"], values, inp)?;
        Ok(CropFeatures { nodes, fine })
    }

    /// Runs an encoder graph, whose outputs `names` are its superpoint and level-1 features,
    /// and checks their sizes against the side's inputs `inp`.
    fn encode(
        &self,
        graph: &SessionPool,
        names: [&str; 2],
        values: Vec<(&'static str, SessionInputValue<'_>)>,
        inp: &NetInputs,
    ) -> Result<(Vec<f32>, Vec<f32>), LearnedError> {
        let mut out = graph.with(|s| run_named(s, values, &names))?;
        let (fine, nodes) = (out.pop().expect("two outputs").1, out.pop().expect("two outputs").1);
        let (n1, n2) = (inp.levels[1].len(), inp.nodes().len());
        if nodes.len() != n2 * self.config.inputs.d_model || fine.len() != n1 * self.config.c_fine {
            return Err(LearnedError::Inference(format!(
                "{} / {} have {} / {} values for {n2} nodes and {n1} points",
                names[0],
                names[1],
                nodes.len(),
                fine.len()
            )));
        }
        Ok((nodes, fine))
    }

    /// The model branch's features of every side of `model`: cached, or computed now.
    pub fn features_of(&self, model: &PreparedModel) -> Result<Arc<MatchModelViews>, LearnedError> {
        self.features.get_or_compute(model, || {
            let center = model_center(model);
            let sides = super::matcher::match_model_sides(model, self)
                .iter()
                .map(|side| self.model_features(side, &center))
                .collect::<Result<Vec<_>, _>>()?;
            if sides.is_empty() {
                return Err(LearnedError::Inference("the model has no surface samples".into()));
            }
            Ok(MatchModelViews { sides })
        })
    }

    /// Runs the model branch on a model side (see [`MatchSide::build`]); `center` is the
    /// model's center in that side's frame (read by networks trained on views).
    pub fn model_features(
        &self,
        side: &MatchSide,
        center: &[f32; 3],
    ) -> Result<MatchModelFeatures, LearnedError> {
        let inp = &side.inputs;
        let points = flat_points(inp);
        let mut values = branch_values(inp, &points)?;
        values.push(("model_center", view(&[1, 3], center)?));
        let (nodes, fine) = self.encode(&self.model_branch, ["model_nodes", "model_fine"], values, inp)?;
        let g = &inp.graph;
        Ok(MatchModelFeatures {
            network: self.id.clone(),
            nodes,
            fine,
            points_1: points[1].clone(),
            points_2: points[2].clone(),
            knn: g.knn.clone(),
            dist: g.dist.clone(),
            angle: g.angle.clone(),
            geodesic: g
                .geodesic
                .clone()
                .ok_or_else(|| LearnedError::Inference("model side needs geodesic distances".into()))?,
            k: g.k,
            angle_k: g.angle_k,
            up_1: side.up_1.clone(),
        })
    }

    /// Runs the proposal branch of one crop (its inputs and [`Self::crop_features`]) against
    /// one model side's stored features.
    pub fn proposal_outputs(
        &self,
        crop: &MatchSide,
        crop_features: &CropFeatures,
        model: &MatchModelFeatures,
    ) -> Result<MatchOutputs, LearnedError> {
        ensure_same_network(&model.network, &self.id)?;
        let inp = &crop.inputs;
        let (n1, n2) = (inp.levels[1].len(), inp.nodes().len());
        let (m1, m2) = (model.num_fine(), model.num_nodes());
        let g = &inp.graph;
        let geodesic = g
            .geodesic
            .as_deref()
            .ok_or_else(|| LearnedError::Inference("crop inputs need geodesic distances".into()))?;
        let points = flat_points(inp);
        let mut values = branch_values(inp, &points)?;
        let (d, c, k) = (self.config.inputs.d_model, self.config.c_fine, model.k);
        values.push(("geodesic", view(&[n2, g.k], geodesic)?));
        values.push(("crop_up_1", view(&[n1], &crop.up_1)?));
        values.push(("crop_nodes", view(&[n2, d], &crop_features.nodes)?));
        values.push(("crop_fine", view(&[n1, c], &crop_features.fine)?));
        values.push(("model_points_2", view(&[m2, 3], &model.points_2)?));
        values.push(("model_knn", view(&[m2, k], &model.knn)?));
        values.push(("model_dist", view(&[m2, k], &model.dist)?));
        values.push(("model_angle", view(&[m2, k, model.angle_k], &model.angle)?));
        values.push(("model_geodesic", view(&[m2, k], &model.geodesic)?));
        values.push(("model_up_1", view(&[m1], &model.up_1)?));
        values.push(("model_nodes", view(&[m2, d], &model.nodes)?));
        values.push(("model_fine", view(&[m1, c], &model.fine)?));
        const OUTPUTS: [&str; 6] = [
            "inst_logit",
            "overlap_logit",
            "crop_node_feat",
            "model_node_feat",
            "crop_fine_feat",
            "model_fine_feat",
        ];
        let out = self.proposal_branch.with(|s| run_named(s, values, &OUTPUTS))?;
        let mut it = out.into_iter().map(|(_, data)| data);
        let mut next = || it.next().expect("six outputs");
        let o = MatchOutputs {
            inst_logit: next(),
            overlap_logit: next(),
            crop_node_feat: next(),
            model_node_feat: next(),
            crop_fine_feat: next(),
            model_fine_feat: next(),
        };
        let sizes = [
            (o.inst_logit.len(), n2),
            (o.overlap_logit.len(), m2),
            (o.crop_node_feat.len(), n2 * d),
            (o.model_node_feat.len(), m2 * d),
            (o.crop_fine_feat.len(), n1 * c),
            (o.model_fine_feat.len(), m1 * c),
        ];
        if let Some((got, want)) = sizes.iter().find(|(g, w)| g != w) {
            return Err(LearnedError::Inference(format!(
                "proposal branch output of {got} values, expected {want}"
            )));
        }
        Ok(o)
    }
}

impl CachedBranch for MatchNetwork {
    type Features = MatchModelViews;

    fn id(&self) -> &str {
        &self.id
    }

    fn cache(&self) -> &FeatureCache<MatchModelViews> {
        &self.features
    }

    fn features_of(&self, model: &PreparedModel) -> Result<Arc<MatchModelViews>, LearnedError> {
        MatchNetwork::features_of(self, model)
    }
}
