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
}

impl Default for RegisterOptions {
    fn default() -> Self {
        Self {
            max_instances: 64,
            min_confidence: 0.3,
            remove_planes: true,
            proposals: ProposalParams::default(),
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
    pub fn register(
        &self,
        scan: &PointCloud,
        model: &PreparedModel,
        opts: &RegisterOptions,
    ) -> Result<Registration, PipelineError> {
        let t0 = Instant::now();
        let scene = prepare_scene(scan, model, opts.remove_planes)?;
        let t1 = Instant::now();
        let centers = self.focuser.focus(&scene, model);
        let proposals = make_proposals(&scene, model, &centers, &opts.proposals);
        let t2 = Instant::now();
        let hyps: Vec<Vec<_>> =
            proposals.par_iter().map(|p| self.matcher.match_proposal(&scene, p, model)).collect();
        let t3 = Instant::now();
        let instances = self.refine_and_select(&scene, model, hyps, opts);
        let t4 = Instant::now();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        Ok(Registration {
            instances,
            centers,
            timing: Timing {
                preprocess: ms(t0, t1),
                focus: ms(t1, t2),
                matching: ms(t2, t3),
                refine: ms(t3, t4),
                total: ms(t0, t4),
            },
        })
    }

    /// ICP, verification and confidence for every hypothesis; the best of each proposal (one
    /// proposal holds one instance), then duplicate suppression across proposals.
    fn refine_and_select(
        &self,
        scene: &SceneData,
        model: &PreparedModel,
        per_proposal: Vec<Vec<crate::matching::Hypothesis>>,
        opts: &RegisterOptions,
    ) -> Vec<Instance> {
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
        let cands: Vec<Candidate<Instance>> =
            best.into_iter().flatten().filter(|c| c.confidence >= opts.min_confidence).collect();
        let dup_distance = (0.5 * model.min_extent()).clamp(2.0 * model.voxel, 0.3 * model.diameter);
        suppress_duplicates(cands, dup_distance, 0.5)
            .into_iter()
            .take(opts.max_instances)
            .map(|c| c.payload)
            .collect()
    }
}
