//! The registration pipeline: prepare the scene, focus on instance centers, crop a proposal
//! around each, match the model to every proposal independently, then refine, verify and
//! de-duplicate the poses.
//!
//! Focusing and matching are trait objects, so the geometric and learned stages combine freely.

pub mod background;
pub mod error;
pub mod output;
pub mod scene;

use std::time::Instant;

use nalgebra::Point3;
use rayon::prelude::*;

pub use self::error::PipelineError;
use self::scene::{SceneData, prepare_scene};
use crate::cloud::PointCloud;
use crate::focus::proposal::{ProposalParams, make_proposals};
use crate::focus::{Center, Focuser};
use crate::geometry::Pose;
use crate::geometry::icp::IcpTarget;
use crate::matching::Matcher;
use crate::model::PreparedModel;
use crate::pose::dedup::{Candidate, suppress_duplicates};
use crate::pose::refine::refine;
use crate::pose::verify::{Support, VerifyParams, confidence, verify};

/// Request-level options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegisterOptions {
    /// At most this many instances are returned (best first).
    pub max_instances: usize,
    /// Instances below this confidence are dropped.
    pub min_confidence: f64,
    /// Remove large support planes (bin floor and walls) before focusing.
    pub remove_planes: bool,
    pub proposals: ProposalParams,
    /// Focus-and-match rounds; each later round works on the points not yet explained.
    pub rounds: usize,
}

impl Default for RegisterOptions {
    fn default() -> Self {
        Self {
            max_instances: 64,
            min_confidence: 0.6,
            remove_planes: true,
            proposals: ProposalParams::default(),
            rounds: 2,
        }
    }
}

/// One found instance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Instance {
    /// Model -> scene.
    pub pose: Pose,
    pub confidence: f64,
    /// The model center placed by `pose`.
    pub center: Point3<f64>,
    /// Supported share of the observable model surface.
    pub inlier_ratio: f64,
    pub support: Support,
}

/// Wall time per stage, milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Timing {
    pub preprocess: f64,
    pub focus: f64,
    pub matching: f64,
    pub refine: f64,
    pub total: f64,
}

/// Result of one registration.
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    pub instances: Vec<Instance>,
    /// The focusing stage's centers (diagnostics, center recall).
    pub centers: Vec<Center>,
    pub timing: Timing,
}

/// A focusing stage and a matching stage.
pub struct Pipeline {
    pub focuser: Box<dyn Focuser>,
    pub matcher: Box<dyn Matcher>,
}

impl Pipeline {
    /// The learning-free pipeline: point-pair focusing and point-pair matching.
    pub fn geometric() -> Self {
        Self {
            focuser: Box::new(crate::focus::geometric::PpfFocuser::default()),
            matcher: Box::new(crate::matching::geometric::PpfMatcher::default()),
        }
    }

    /// Registers `model` in `scan` (camera frame, camera at the origin).
    ///
    /// Runs up to `opts.rounds` rounds: after each, the scene points explained by the
    /// instances found so far are taken out and focusing runs again on the rest, so parts
    /// hidden behind better-visible neighbours get votes of their own.
    pub fn register(
        &self,
        scan: &PointCloud,
        model: &PreparedModel,
        opts: &RegisterOptions,
    ) -> Result<Registration, PipelineError> {
        let t0 = Instant::now();
        let full = prepare_scene(scan, model, opts.remove_planes)?;
        let mut timing = Timing { preprocess: ms_since(t0), ..Timing::default() };
        let dup_distance = (0.5 * model.min_extent()).clamp(2.0 * model.voxel, 0.3 * model.diameter);
        let mut kept: Vec<Candidate<Instance>> = Vec::new();
        let mut all_centers = Vec::new();
        let mut remaining: Option<SceneData> = None;
        for round in 0..opts.rounds.max(1) {
            let scene = remaining.as_ref().unwrap_or(&full);
            let t = Instant::now();
            let centers: Vec<Center> = self
                .focuser
                .focus(scene, model)
                .into_iter()
                .filter(|c| kept.iter().all(|k| (k.center - c.position).norm() >= dup_distance))
                .collect();
            let proposals = make_proposals(scene, model, &centers, &opts.proposals);
            all_centers.extend(centers);
            timing.focus += ms_since(t);
            if proposals.is_empty() {
                break;
            }
            let t = Instant::now();
            let hyps: Vec<Vec<_>> =
                proposals.par_iter().map(|p| self.matcher.match_proposal(scene, p, model)).collect();
            timing.matching += ms_since(t);
            let t = Instant::now();
            let before = kept.len();
            let mut pool = std::mem::take(&mut kept);
            pool.extend(self.verify_proposals(scene, model, hyps, opts));
            kept = suppress_duplicates(pool, dup_distance, 0.25);
            timing.refine += ms_since(t);
            if round + 1 == opts.rounds || kept.len() == before {
                break;
            }
            let t = Instant::now();
            remaining = Some(full.without(&explained_by(&kept, model), 2.0 * model.voxel as f32));
            timing.preprocess += ms_since(t);
        }
        let instances = kept.into_iter().take(opts.max_instances).map(|c| c.payload).collect();
        timing.total = ms_since(t0);
        Ok(Registration { instances, centers: all_centers, timing })
    }

    /// ICP, verification and confidence for every hypothesis; the best of each proposal (one
    /// proposal holds one instance) if it reaches the minimum confidence.
    fn verify_proposals(
        &self,
        scene: &SceneData,
        model: &PreparedModel,
        per_proposal: Vec<Vec<crate::matching::Hypothesis>>,
        opts: &RegisterOptions,
    ) -> Vec<Candidate<Instance>> {
        let voxel = model.voxel as f32;
        let samples = &model.samples.points;
        let normals = model.samples.normals.as_deref().unwrap_or_default();
        let target =
            IcpTarget { points: &scene.fine.points, normals: &scene.fine.normals, index: &scene.fine.index };
        let vparams = VerifyParams::for_voxel(voxel);
        let hyps: Vec<(usize, crate::matching::Hypothesis)> = per_proposal
            .into_iter()
            .enumerate()
            .flat_map(|(k, hs)| hs.into_iter().map(move |h| (k, h)))
            .collect();
        let scored: Vec<(usize, Candidate<Instance>)> = hyps
            .par_iter()
            .map(|(k, h)| {
                let refined = refine(samples, normals, &target, h.pose, voxel);
                let (support, cells) = verify(samples, normals, &refined.pose, &scene.range, &vparams);
                let conf = confidence(&support, &vparams);
                let center = refined.pose * model.center;
                let inst = Instance {
                    pose: refined.pose,
                    confidence: conf,
                    center,
                    inlier_ratio: support.consistency(),
                    support,
                };
                (*k, Candidate { center, confidence: conf, cells, payload: inst })
            })
            .collect();
        let mut best: Vec<Option<Candidate<Instance>>> = Vec::new();
        for (k, c) in scored {
            if best.len() <= k {
                best.resize_with(k + 1, || None);
            }
            if best[k].as_ref().is_none_or(|b| c.confidence > b.confidence) {
                best[k] = Some(c);
            }
        }
        best.into_iter().flatten().filter(|c| c.confidence >= opts.min_confidence).collect()
    }
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// An index over the model samples of every found instance, placed by its pose.
fn explained_by(found: &[Candidate<Instance>], model: &PreparedModel) -> crate::geometry::KdIndex {
    let pts: Vec<Point3<f32>> = found
        .iter()
        .flat_map(|c| crate::geometry::transform::transform_points(&c.payload.pose, &model.samples.points))
        .collect();
    crate::geometry::KdIndex::new(&pts)
}
