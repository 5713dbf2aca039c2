//! The registration pipeline: prepare the scene, focus on instance centers, crop a proposal
//! around each, match the model to every proposal independently, then refine, verify and
//! de-duplicate the poses.
//!
//! Focusing and matching are trait objects, so the geometric and learned stages combine freely.

pub mod background;
pub mod error;
pub mod output;
pub mod overlay;
pub mod scene;

use std::sync::Arc;
use std::time::Instant;

use nalgebra::Point3;
use rayon::prelude::*;

pub use self::error::PipelineError;
use self::scene::{SceneData, prepare_scene};
use crate::cloud::PointCloud;
use crate::focus::proposal::{Proposal, ProposalParams, make_proposals};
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
    /// Which focusing stage finds the centers.
    pub focus: FocusMethod,
    /// Which matching stage registers the model to each proposal.
    pub matching: MatchMethod,
}

/// What `auto` focusing means where the network is loaded: the stage with the best measured
/// dev-set MF that is not slower than the geometric pipeline (BENCHMARKS.md sections 10, 11).
/// Today the cascade: learned focusing alone misses instances (MF 91.6) and point-pair voting
/// alone over-proposes (MF 92.8, slower); the network first and voting on what it left reaches
/// 94.2.
pub const AUTO_FOCUS: FocusMethod = FocusMethod::Cascade;

/// A request's choice of stages: the `method` of both APIs and the CLI.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    Geometric,
    /// Learned focusing, point-pair matching.
    LearnedFocusing,
    /// Point-pair focusing, learned matching.
    LearnedMatching,
    /// The full learned 3DFMNet.
    LearnedFull,
    /// Point-pair focusing, point-pair matching on the instance-masked proposal.
    Masked,
    /// Learned focusing, point-pair matching on the instance-masked proposal.
    LearnedMasked,
    /// Learned focusing in the first round, point-pair focusing on what it left; point-pair
    /// matching.
    Cascade,
}

impl Method {
    pub const ALL: [Method; 7] = [
        Method::Geometric,
        Method::LearnedFocusing,
        Method::LearnedMatching,
        Method::LearnedFull,
        Method::Masked,
        Method::LearnedMasked,
        Method::Cascade,
    ];

    /// The name HTTP's `?method=` and the CLI's `--method` use.
    pub fn name(self) -> &'static str {
        match self {
            Method::Geometric => "geometric",
            Method::LearnedFocusing => "learned",
            Method::LearnedMatching => "learned-matching",
            Method::LearnedFull => "learned-full",
            Method::Masked => "masked",
            Method::LearnedMasked => "learned-masked",
            Method::Cascade => "cascade",
        }
    }

    pub fn from_name(name: &str) -> Option<Method> {
        Method::ALL.into_iter().find(|m| m.name() == name)
    }

    pub fn stages(self) -> (FocusMethod, MatchMethod) {
        match self {
            Method::Geometric => (FocusMethod::Geometric, MatchMethod::Geometric),
            Method::LearnedFocusing => (FocusMethod::Learned, MatchMethod::Geometric),
            Method::LearnedMatching => (FocusMethod::Geometric, MatchMethod::Learned),
            Method::LearnedFull => (FocusMethod::Learned, MatchMethod::Learned),
            Method::Masked => (FocusMethod::Geometric, MatchMethod::MaskedPairs),
            Method::LearnedMasked => (FocusMethod::Learned, MatchMethod::MaskedPairs),
            Method::Cascade => (FocusMethod::Cascade, MatchMethod::Geometric),
        }
    }
}

/// What `auto` matching means where the network is loaded (BENCHMARKS.md section 9): today
/// point-pair voting. The learned matcher's dev MF is 32.8 against 92.8; the instance-masked
/// hybrid's is 93.2 but it takes ~40% longer per scene.
pub const AUTO_MATCH: MatchMethod = MatchMethod::Geometric;

/// The matching stage of a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MatchMethod {
    /// Point-pair voting inside the proposal.
    #[default]
    Geometric,
    /// The 3DFMNet dual-masking matching network (falls back to point pairs if it cannot run).
    Learned,
    /// Point-pair matching on the proposal points the network's instance mask keeps.
    MaskedPairs,
}

/// The focusing stage of a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FocusMethod {
    /// Point-pair center voting: needs no network, works on any model at once.
    #[default]
    Geometric,
    /// The 3DFMNet focusing network (falls back to point-pair voting if it cannot run).
    Learned,
    /// The network in the first round, point-pair voting in the later ones. The network's
    /// centers are few and nearly all right, so the first round is cheap and precise; voting
    /// on the points it left finds the instances it missed.
    Cascade,
}

impl FocusMethod {
    /// The stage that runs in `round` (0-based).
    pub fn in_round(self, round: usize) -> FocusMethod {
        match self {
            FocusMethod::Cascade if round == 0 => FocusMethod::Learned,
            FocusMethod::Cascade => FocusMethod::Geometric,
            m => m,
        }
    }

    /// Whether some round runs the focusing network.
    pub fn uses_network(self) -> bool {
        matches!(self, FocusMethod::Learned | FocusMethod::Cascade)
    }
}

impl Default for RegisterOptions {
    fn default() -> Self {
        Self {
            max_instances: 64,
            min_confidence: 0.6,
            remove_planes: true,
            proposals: ProposalParams::default(),
            rounds: 2,
            focus: FocusMethod::Geometric,
            matching: MatchMethod::Geometric,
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
    /// Waiting in the service's queues (0 when run locally).
    pub queue: f64,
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

/// A focusing stage and a matching stage, and the work each does on one item. Who runs the
/// items (this thread and rayon, or the service's batching queues) is a [`StageRunner`].
pub struct Pipeline {
    pub focuser: Box<dyn Focuser>,
    /// The learned focuser, when its network loaded; requests for it otherwise get `focuser`.
    pub learned_focuser: Option<Box<dyn Focuser>>,
    pub matcher: Box<dyn Matcher>,
    /// The learned matcher, when its network loaded; requests for it otherwise get `matcher`.
    pub learned_matcher: Option<Box<dyn Matcher>>,
    /// The instance-masked point-pair matcher (same network).
    pub masked_matcher: Option<Box<dyn Matcher>>,
}

/// One focusing work item: a (possibly reduced) scene and the model. Centers within
/// `exclude_radius` of an `exclude` point (instances already found) are dropped.
#[derive(Clone)]
pub struct FocusJob {
    pub scene: Arc<SceneData>,
    pub model: Arc<PreparedModel>,
    pub exclude: Vec<Point3<f64>>,
    pub exclude_radius: f64,
    pub proposals: ProposalParams,
    pub method: FocusMethod,
}

/// What focusing produced: the centers and the proposal cropped around each.
#[derive(Debug, Clone, Default)]
pub struct FocusOutput {
    pub centers: Vec<Center>,
    pub proposals: Vec<Proposal>,
}

/// One scene reduction between rounds: the full scene without what `found` explains.
#[derive(Clone)]
pub struct ReduceJob {
    pub full: Arc<SceneData>,
    pub model: Arc<PreparedModel>,
    pub found: Vec<Pose>,
}

/// One matching work item: a proposal of a scene.
#[derive(Clone)]
pub struct MatchJob {
    pub scene: Arc<SceneData>,
    pub model: Arc<PreparedModel>,
    pub proposal: Proposal,
    pub min_confidence: f64,
    pub method: MatchMethod,
}

/// Runs work items; the orchestration in [`register_staged`] does not care where.
pub trait StageRunner: Sync {
    /// What can go wrong running a job (the service adds overload, deadlines, cancellation).
    type Error: From<PipelineError> + Send;
    /// Centers and proposals of one focusing job.
    fn focus(&self, job: FocusJob) -> impl Future<Output = Result<FocusOutput, Self::Error>> + Send;
    /// The scene left for the next round.
    fn reduce(&self, job: ReduceJob) -> impl Future<Output = Result<Arc<SceneData>, Self::Error>> + Send;
    /// The outcome of each matching job, in job order.
    fn match_proposals(
        &self,
        jobs: Vec<MatchJob>,
    ) -> impl Future<Output = Result<Vec<MatchOutcome>, Self::Error>> + Send;
}

/// What one matching job produced, and how its time split between pose search and refinement.
#[derive(Debug, Clone)]
pub struct MatchOutcome {
    /// The verified instance, `None` when no hypothesis reached the minimum confidence.
    pub found: Option<Candidate<Instance>>,
    pub match_ms: f64,
    pub refine_ms: f64,
}

impl Pipeline {
    /// The learning-free pipeline: point-pair focusing and point-pair matching.
    pub fn geometric() -> Self {
        Self {
            focuser: Box::new(crate::focus::geometric::PpfFocuser::default()),
            learned_focuser: None,
            matcher: Box::new(crate::matching::geometric::PpfMatcher::default()),
            learned_matcher: None,
            masked_matcher: None,
        }
    }

    /// The geometric pipeline plus learned focusing with `net`.
    pub fn with_learned(net: Arc<crate::learned::FocusNetwork>) -> Self {
        Self::with_networks(Some(net), None)
    }

    /// The geometric stages plus whichever learned stages have a network.
    pub fn with_networks(
        focus: Option<Arc<crate::learned::FocusNetwork>>,
        matching: Option<Arc<crate::learned::MatchNetwork>>,
    ) -> Self {
        Self {
            learned_focuser: focus
                .map(|n| Box::new(crate::learned::LearnedFocuser::new(n)) as Box<dyn Focuser>),
            masked_matcher: matching
                .clone()
                .map(|n| Box::new(crate::learned::matcher::MaskedPairMatcher::new(n)) as Box<dyn Matcher>),
            learned_matcher: matching
                .map(|n| Box::new(crate::learned::LearnedMatcher::new(n)) as Box<dyn Matcher>),
            ..Self::geometric()
        }
    }

    /// The matcher a method runs on.
    pub fn matcher_for(&self, method: MatchMethod) -> &dyn Matcher {
        match (method, &self.learned_matcher) {
            (MatchMethod::Learned, Some(m)) => m.as_ref(),
            (MatchMethod::MaskedPairs, _) => self.masked_matcher.as_deref().unwrap_or(self.matcher.as_ref()),
            _ => self.matcher.as_ref(),
        }
    }

    /// The focuser a method runs on.
    pub fn focuser_for(&self, method: FocusMethod) -> &dyn Focuser {
        match (method.in_round(0), &self.learned_focuser) {
            (FocusMethod::Learned, Some(f)) => f.as_ref(),
            _ => self.focuser.as_ref(),
        }
    }

    /// Registers `model` in `scan` (camera frame, camera at the origin) on this thread, with
    /// rayon parallelism inside the stages.
    pub fn register(
        &self,
        scan: &PointCloud,
        model: &PreparedModel,
        opts: &RegisterOptions,
    ) -> Result<Registration, PipelineError> {
        let t0 = Instant::now();
        let scene = Arc::new(prepare_scene(scan, model, opts.remove_planes)?);
        let preprocess = ms_since(t0);
        let model = Arc::new(model.clone());
        let mut r = futures::executor::block_on(register_staged(&LocalRunner(self), scene, model, opts))?;
        r.timing.preprocess += preprocess;
        r.timing.total += preprocess;
        Ok(r)
    }

    /// The focusing work of one job: centers, minus those of parts already found, and a
    /// proposal around each.
    pub fn focus_job(&self, job: &FocusJob) -> FocusOutput {
        let centers: Vec<Center> = self
            .focuser_for(job.method)
            .focus(&job.scene, &job.model)
            .into_iter()
            .filter(|c| job.exclude.iter().all(|e| (e - c.position).norm() >= job.exclude_radius))
            .collect();
        let proposals = make_proposals(&job.scene, &job.model, &centers, &job.proposals);
        FocusOutput { centers, proposals }
    }

    /// The scene without the points explained by the instances found so far.
    pub fn reduce_job(job: &ReduceJob) -> SceneData {
        let pts: Vec<Point3<f32>> = job
            .found
            .iter()
            .flat_map(|p| crate::geometry::transform::transform_points(p, &job.model.samples.points))
            .collect();
        job.full.without(&crate::geometry::KdIndex::new(&pts), 2.0 * job.model.voxel as f32)
    }

    /// The matching work of one proposal: hypotheses from the matcher, each refined by ICP and
    /// verified against the scan; the best one (one proposal holds one instance) if it reaches
    /// the minimum confidence.
    pub fn match_job(&self, job: &MatchJob) -> MatchOutcome {
        let t = Instant::now();
        let (scene, model) = (&*job.scene, &*job.model);
        let voxel = model.voxel as f32;
        let samples = &model.samples.points;
        let normals = model.samples.normals.as_deref().unwrap_or_default();
        let target =
            IcpTarget { points: &scene.fine.points, normals: &scene.fine.normals, index: &scene.fine.index };
        let vparams = VerifyParams::for_voxel(voxel);
        let hyps = self.matcher_for(job.method).match_proposal(scene, &job.proposal, model);
        let match_ms = ms_since(t);
        let t = Instant::now();
        let found = hyps
            .iter()
            .map(|h| {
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
                Candidate { center, confidence: conf, cells, payload: inst }
            })
            .max_by(|a, b| a.confidence.total_cmp(&b.confidence))
            .filter(|c| c.confidence >= job.min_confidence);
        MatchOutcome { found, match_ms, refine_ms: ms_since(t) }
    }
}

/// Runs the stages here: each job list in parallel on rayon's pool.
pub struct LocalRunner<'a>(pub &'a Pipeline);

impl StageRunner for LocalRunner<'_> {
    type Error = PipelineError;

    async fn focus(&self, job: FocusJob) -> Result<FocusOutput, PipelineError> {
        Ok(self.0.focus_job(&job))
    }

    async fn reduce(&self, job: ReduceJob) -> Result<Arc<SceneData>, PipelineError> {
        Ok(Arc::new(Pipeline::reduce_job(&job)))
    }

    async fn match_proposals(&self, jobs: Vec<MatchJob>) -> Result<Vec<MatchOutcome>, PipelineError> {
        Ok(jobs.par_iter().map(|j| self.0.match_job(j)).collect())
    }
}

/// Focus, match and de-duplicate on a prepared scene, for up to `opts.rounds` rounds: after
/// each, the scene points explained by the instances found so far are taken out and focusing
/// runs again on the rest, so parts hidden behind better-visible neighbours get votes of their
/// own. `timing.preprocess` covers only the scene reductions between rounds.
pub async fn register_staged<R: StageRunner>(
    runner: &R,
    full: Arc<SceneData>,
    model: Arc<PreparedModel>,
    opts: &RegisterOptions,
) -> Result<Registration, R::Error> {
    let t0 = Instant::now();
    let mut timing = Timing::default();
    let dup_distance = duplicate_distance(&model);
    let mut kept: Vec<Candidate<Instance>> = Vec::new();
    let mut all_centers = Vec::new();
    let mut scene = Arc::clone(&full);
    for round in 0..opts.rounds.max(1) {
        let t = Instant::now();
        let FocusOutput { centers, proposals } = runner
            .focus(FocusJob {
                scene: Arc::clone(&scene),
                model: Arc::clone(&model),
                exclude: kept.iter().map(|k| k.center).collect(),
                exclude_radius: dup_distance,
                proposals: opts.proposals,
                method: opts.focus.in_round(round),
            })
            .await?;
        all_centers.extend(centers);
        timing.focus += ms_since(t);
        // A cascade's next round runs another focuser, which may find what this one did not,
        // so it runs even when this round found nothing.
        let next_differs =
            round + 1 < opts.rounds && opts.focus.in_round(round + 1) != opts.focus.in_round(round);
        if proposals.is_empty() {
            if next_differs {
                continue;
            }
            break;
        }
        let t = Instant::now();
        let jobs = proposals
            .into_iter()
            .map(|proposal| MatchJob {
                scene: Arc::clone(&scene),
                model: Arc::clone(&model),
                proposal,
                min_confidence: opts.min_confidence,
                method: opts.matching,
            })
            .collect();
        let outcomes = runner.match_proposals(jobs).await?;
        // Jobs run in parallel: split the stage's wall time by the work each part did.
        let wall = ms_since(t);
        let (m, r): (f64, f64) =
            outcomes.iter().fold((0.0, 0.0), |a, o| (a.0 + o.match_ms, a.1 + o.refine_ms));
        let refine_share = if m + r > 0.0 { r / (m + r) } else { 0.0 };
        timing.matching += wall * (1.0 - refine_share);
        timing.refine += wall * refine_share;
        let t = Instant::now();
        let before = kept.len();
        let mut pool = std::mem::take(&mut kept);
        pool.extend(outcomes.into_iter().filter_map(|o| o.found));
        kept = suppress_duplicates(pool, dup_distance, 0.25);
        timing.refine += ms_since(t);
        if round + 1 == opts.rounds || (kept.len() == before && !next_differs) {
            break;
        }
        if kept.len() == before {
            continue; // nothing new to take out of the scene
        }
        let t = Instant::now();
        let found = kept.iter().map(|k| k.payload.pose).collect();
        scene =
            runner.reduce(ReduceJob { full: Arc::clone(&full), model: Arc::clone(&model), found }).await?;
        timing.preprocess += ms_since(t);
    }
    let instances = kept.into_iter().take(opts.max_instances).map(|c| c.payload).collect();
    timing.total = ms_since(t0);
    Ok(Registration { instances, centers: all_centers, timing })
}

/// Two poses whose centers are closer than this are one part: half the part's smallest extent,
/// kept between two voxels and 0.3 diameters.
pub fn duplicate_distance(model: &PreparedModel) -> f64 {
    (0.5 * model.min_extent()).clamp(2.0 * model.voxel, 0.3 * model.diameter)
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cascade_runs_the_network_first_and_voting_after() {
        let rounds: Vec<FocusMethod> = (0..3).map(|r| FocusMethod::Cascade.in_round(r)).collect();
        assert_eq!(rounds, [FocusMethod::Learned, FocusMethod::Geometric, FocusMethod::Geometric]);
        for m in [FocusMethod::Learned, FocusMethod::Geometric] {
            assert!((0..3).all(|r| m.in_round(r) == m), "{m:?} changes between rounds");
        }
        assert!(FocusMethod::Cascade.uses_network() && !FocusMethod::Geometric.uses_network());
    }

    /// A focusing network that sees nothing (an unusual part, say).
    struct Blind;

    impl Focuser for Blind {
        fn name(&self) -> &'static str {
            "blind"
        }
        fn focus(&self, _: &SceneData, _: &PreparedModel) -> Vec<Center> {
            Vec::new()
        }
    }

    #[test]
    fn the_cascade_still_votes_when_the_network_finds_nothing() {
        let mesh = crate::synth::shapes::builtin("nut").unwrap();
        let model = PreparedModel::prepare(&mesh, &crate::model::PrepareParams::default()).unwrap();
        let scan = PointCloud::new(crate::synth::scene::quick_scene(&mesh, 4, 3).scan.points);
        let pipeline = Pipeline { learned_focuser: Some(Box::new(Blind)), ..Pipeline::geometric() };
        let found = |focus| {
            let opts = RegisterOptions { focus, ..RegisterOptions::default() };
            pipeline.register(&scan, &model, &opts).unwrap().instances.len()
        };
        assert_eq!(found(FocusMethod::Learned), 0);
        let (cascade, geometric) = (found(FocusMethod::Cascade), found(FocusMethod::Geometric));
        assert!(cascade >= 2, "the cascade found {cascade} (point-pair voting alone {geometric})");
    }
}
