//! The registration pipeline: prepare the scene, focus on instance centers, crop a proposal
//! around each, match the model to every proposal independently, then refine, verify and
//! de-duplicate the poses.
//!
//! Focusing and matching are trait objects, so the geometric and learned stages combine freely.
//! The pipeline owns the policy when a learned stage cannot run (its network fails on some
//! input): the point-pair stage takes over for that item, logged and counted, so a broken
//! runtime degrades a request instead of failing it.

pub mod error;
pub mod method;
pub mod output;
pub mod overlay;

use std::sync::Arc;
use std::time::Instant;

use nalgebra::Point3;
use rayon::prelude::*;

pub use self::error::PipelineError;
pub use self::method::{FocusMethod, Loaded, MatchMethod, Method, Resolved, Stages, resolve};
use crate::cloud::PointCloud;
use crate::deadline::Deadline;
use crate::focus::proposal::{Proposal, ProposalParams, make_proposals};
use crate::focus::{Center, FocusError, Focuser};
use crate::geometry::Pose;
use crate::geometry::icp::IcpTarget;
use crate::matching::{Hypothesis, MatchError, Matcher};
use crate::model::PreparedModel;
use crate::pose::ambiguity::{TurnedModel, resolve_turn};
use crate::pose::collision::{Placed, impossible};
use crate::pose::dedup::{Candidate, suppress_duplicates, suppress_duplicates_by};
use crate::pose::evidence::{Calibration, Evidence, ModelSurface, surface_evidence};
use crate::pose::picking::{PosedSurface, mutual_occlusion, visibility};
use crate::pose::refine::refine;
use crate::pose::verify::{VerifyParams, verify};
use crate::scene::{Acquisition, SceneData, prepare_scenes};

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
    /// Work still running when this passes is abandoned (between stages and inside them).
    pub deadline: Deadline,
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
            deadline: Deadline::NONE,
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
    /// Share of the model's surface the scan supports (what of the part is seen).
    pub visibility: f64,
    /// Share of its camera-facing surface that other returned instances cover.
    pub occlusion: f64,
    /// What verification found; `confidence` is the calibrated probability of it.
    pub evidence: Evidence,
    /// Which of the request's models it is an instance of (0 with one model).
    pub model: usize,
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
    pub deadline: Deadline,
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
    pub deadline: Deadline,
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

    /// The networks this pipeline has.
    pub fn loaded(&self) -> Loaded {
        Loaded { focus: self.learned_focuser.is_some(), matching: self.learned_matcher.is_some() }
    }

    /// The matcher a method runs on (point pairs when its network is not loaded).
    fn matcher_for(&self, method: MatchMethod) -> &dyn Matcher {
        match method {
            MatchMethod::Geometric => self.matcher.as_ref(),
            MatchMethod::Learned => self.learned_matcher.as_deref().unwrap_or(self.matcher.as_ref()),
            MatchMethod::MaskedPairs => self.masked_matcher.as_deref().unwrap_or(self.matcher.as_ref()),
        }
    }

    /// The focuser a method runs on (point pairs when its network is not loaded).
    fn focuser_for(&self, method: FocusMethod) -> &dyn Focuser {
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
        model: &Arc<PreparedModel>,
        opts: &RegisterOptions,
    ) -> Result<Registration, PipelineError> {
        self.register_models(scan, Acquisition::Unknown, std::slice::from_ref(model), opts)
    }

    /// Registers several models in one scan on this thread (see [`register_models_staged`]):
    /// the scene is prepared once for all of them.
    pub fn register_models(
        &self,
        scan: &PointCloud,
        acquisition: Acquisition,
        models: &[Arc<PreparedModel>],
        opts: &RegisterOptions,
    ) -> Result<Registration, PipelineError> {
        let t0 = Instant::now();
        let prepared: Vec<&PreparedModel> = models.iter().map(|m| &**m).collect();
        let scenes = prepare_scenes(scan, acquisition, &prepared, opts.remove_planes, opts.deadline)?;
        let preprocess = ms_since(t0);
        let jobs = scenes.into_iter().zip(models.iter().cloned()).collect();
        let mut r = futures::executor::block_on(register_models_staged(&LocalRunner(self), jobs, opts))?;
        r.timing.preprocess += preprocess;
        r.timing.total += preprocess;
        Ok(r)
    }

    /// The centers of a focusing job; a learned focuser that cannot run gives way to point-pair
    /// focusing for this job (the policy of the module comment).
    fn centers(&self, job: &FocusJob) -> Result<Vec<Center>, PipelineError> {
        let focuser = self.focuser_for(job.method);
        match focuser.focus(&job.scene, &job.model, job.deadline) {
            Ok(c) => Ok(c),
            Err(FocusError::Expired(_)) => Err(PipelineError::Expired),
            Err(FocusError::Network(e)) => {
                tracing::error!(focuser = focuser.name(), error = %e, "learned focusing failed; point-pair focusing for this scene");
                metrics::counter!("focusreg_learned_fallbacks_total", "stage" => "focus").increment(1);
                self.focuser.focus(&job.scene, &job.model, job.deadline).map_err(|_| PipelineError::Expired)
            }
        }
    }

    /// The focusing work of one job: centers, minus those of parts already found, and a
    /// proposal around each.
    pub fn focus_job(&self, job: &FocusJob) -> Result<FocusOutput, PipelineError> {
        let centers: Vec<Center> = self
            .centers(job)?
            .into_iter()
            .filter(|c| job.exclude.iter().all(|e| (e - c.position).norm() >= job.exclude_radius))
            .collect();
        let proposals = make_proposals(&job.scene, &job.model, &centers, &job.proposals);
        Ok(FocusOutput { centers, proposals })
    }

    /// The scene without the points explained by the instances found so far.
    pub fn reduce_job(job: &ReduceJob) -> SceneData {
        let pts: Vec<Point3<f32>> = job
            .found
            .iter()
            .flat_map(|p| crate::geometry::transform::transform_points(p, &job.model.samples.points))
            .collect();
        job.full.without(&pts, 2.0 * job.model.voxel as f32)
    }

    /// The hypotheses of a matching job, with the same fallback policy as [`Self::centers`].
    fn hypotheses(&self, job: &MatchJob) -> Result<Vec<Hypothesis>, PipelineError> {
        let matcher = self.matcher_for(job.method);
        match matcher.match_proposal(&job.scene, &job.proposal, &job.model, job.deadline) {
            Ok(h) => Ok(h),
            Err(MatchError::Expired(_)) => Err(PipelineError::Expired),
            Err(MatchError::Network(e)) => {
                tracing::warn!(matcher = matcher.name(), error = %e, "learned matching failed; point-pair matching for this proposal");
                metrics::counter!("focusreg_learned_fallbacks_total", "stage" => "match").increment(1);
                self.matcher
                    .match_proposal(&job.scene, &job.proposal, &job.model, job.deadline)
                    .map_err(|_| PipelineError::Expired)
            }
        }
    }

    /// The matching work of one proposal: hypotheses from the matcher, each refined by ICP
    /// (unless the scan cannot support it after the coarse stage) and checked against the scan;
    /// the few that the scan supports best are also checked against the scene around them, and
    /// the most probably right one (one proposal holds one instance) is kept if it reaches the
    /// minimum confidence.
    pub fn match_job(&self, job: &MatchJob) -> Result<MatchOutcome, PipelineError> {
        let t = Instant::now();
        let (scene, model) = (&*job.scene, &*job.model);
        let voxel = model.voxel as f32;
        let samples = &model.samples.points;
        let normals = model.samples.normals.as_deref().unwrap_or_default();
        let target =
            IcpTarget { points: &scene.fine.points, normals: &scene.fine.normals, index: &scene.fine.index };
        let vparams = VerifyParams::for_voxel(voxel);
        let hyps = self.hypotheses(job)?;
        let match_ms = ms_since(t);
        let t = Instant::now();
        let mut checked = Vec::with_capacity(hyps.len());
        for h in &hyps {
            job.deadline.check()?;
            let (center, radius, range) = (model.center, model.radius, &scene.range);
            let Some(refined) =
                refine(samples, normals, center, radius, &target, h.pose, voxel, range, &vparams)
            else {
                continue; // the scan cannot support it
            };
            let (support, cells) = verify(samples, normals, &refined.pose, &scene.range, &vparams);
            checked.push((Evidence::scan_only(support, &vparams), refined.pose, cells));
        }
        // Stable: among equal scan scores the earlier hypothesis (the matcher's better) leads.
        checked.sort_by(|a, b| b.0.heuristic.total_cmp(&a.0.heuristic));
        let calibration = Calibration::embedded();
        // Indexed on first use: often no hypothesis of a proposal gets that far.
        let surface_model = std::cell::OnceCell::new();
        // A pose with its scan test, checked against the scene around it too.
        let candidate = |pose: Pose, scan_only: Evidence, cells: Vec<(i32, i32)>| -> Candidate<Instance> {
            let surface_model = surface_model.get_or_init(|| {
                ModelSurface::new(samples, normals, model.center, model.radius, vparams.sample_spacing)
            });
            let surface = surface_evidence(surface_model, &pose, &scene.fine, &scene.coarse, &vparams);
            let evidence = Evidence { surface, ..scan_only };
            // A pose on a larger part is wrong whatever the rest of the evidence says.
            let confidence = if surface.on_larger_part() { 0.0 } else { calibration.probability(&evidence) };
            let center = pose * model.center;
            let payload = Instance {
                pose,
                confidence,
                center,
                inlier_ratio: evidence.support.consistency(),
                visibility: visibility(evidence.support.supported, samples.len()),
                occlusion: 0.0,
                evidence,
                model: 0,
            };
            Candidate { center, confidence, cells, payload }
        };
        let mut best: Option<Candidate<Instance>> = None;
        for (scan_only, pose, cells) in checked.into_iter().take(SCENE_CHECKED_HYPOTHESES) {
            if calibration.bound_before_surface(&scan_only) < job.min_confidence {
                continue; // no scene around it could lift it to the minimum
            }
            let c = candidate(pose, scan_only, cells);
            if best.as_ref().is_none_or(|b| c.confidence > b.confidence) {
                best = Some(c);
            }
        }
        let mut found = best.filter(|c| c.confidence >= job.min_confidence);
        if let Some(f) = found.as_mut().filter(|_| !model.near_symmetries.is_empty()) {
            job.deadline.check()?;
            // A nearly round part: the turn of the pose that fits the scan best.
            let turned = TurnedModel {
                samples,
                normals,
                center: model.center,
                radius: model.radius,
                voxel,
                turns: &model.near_symmetries,
                symmetries: &model.symmetries,
            };
            let support = &f.payload.evidence.support;
            if let Some((pose, support, cells)) =
                resolve_turn(&turned, &target, &f.payload.pose, support, &scene.range, &vparams)
            {
                *f = candidate(pose, Evidence::scan_only(support, &vparams), cells);
            }
        }
        let found = found.filter(|c| c.confidence >= job.min_confidence);
        Ok(MatchOutcome { found, match_ms, refine_ms: ms_since(t) })
    }
}

/// Hypotheses per proposal, best by the scan test, that are also checked against the scene
/// around them (a nearest-sample query per scene point near the pose). The point-pair matcher
/// gives three; a matcher giving more gets only its best three checked.
const SCENE_CHECKED_HYPOTHESES: usize = 3;

/// Runs the stages here: each job list in parallel on rayon's pool.
pub struct LocalRunner<'a>(pub &'a Pipeline);

impl StageRunner for LocalRunner<'_> {
    type Error = PipelineError;

    async fn focus(&self, job: FocusJob) -> Result<FocusOutput, PipelineError> {
        self.0.focus_job(&job)
    }

    async fn reduce(&self, job: ReduceJob) -> Result<Arc<SceneData>, PipelineError> {
        Ok(Arc::new(Pipeline::reduce_job(&job)))
    }

    async fn match_proposals(&self, jobs: Vec<MatchJob>) -> Result<Vec<MatchOutcome>, PipelineError> {
        jobs.par_iter().map(|j| self.0.match_job(j)).collect()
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
    register_models_staged(runner, vec![(full, model)], opts).await
}

/// [`register_staged`] for several models in one scan (kitting, mixed bins), each on its
/// prepared scene (see [`crate::scene::prepare_scenes`]): every model is focused and matched
/// on its own, concurrently, then the instances of all are resolved together, so that a
/// surface claimed by one model's instance cannot support another model's (the more probable
/// explanation of it wins). `max_instances` bounds the total. Stage times add up over the
/// models; `total` is the wall time.
pub async fn register_models_staged<R: StageRunner>(
    runner: &R,
    models: Vec<(Arc<SceneData>, Arc<PreparedModel>)>,
    opts: &RegisterOptions,
) -> Result<Registration, R::Error> {
    let t0 = Instant::now();
    let found = futures::future::try_join_all(
        models.iter().enumerate().map(|(k, (scene, model))| find_instances(runner, scene, model, k, opts)),
    )
    .await?;
    let mut timing = Timing::default();
    let mut centers = Vec::new();
    let mut pool = Vec::new();
    for f in found {
        timing.preprocess += f.timing.preprocess;
        timing.focus += f.timing.focus;
        timing.matching += f.timing.matching;
        timing.refine += f.timing.refine;
        centers.extend(f.centers);
        pool.extend(f.kept);
    }
    let t = Instant::now();
    if models.len() > 1 {
        // Parts of different models that would occupy the same space: the one mostly inside
        // the other goes, whatever its confidence (see `pose::collision`).
        let placed: Vec<Placed> = pool
            .iter()
            .map(|c| Placed { model: c.payload.model, pose: c.payload.pose, center: c.payload.center })
            .collect();
        let prepared: Vec<&PreparedModel> = models.iter().map(|(_, m)| &**m).collect();
        let mut gone = impossible(&placed, &prepared).into_iter();
        pool.retain(|_| !gone.next().unwrap_or(false));
        let distances: Vec<f64> = models.iter().map(|(_, m)| duplicate_distance(m)).collect();
        pool = suppress_duplicates_by(
            pool,
            |a, b| distances[a.payload.model].min(distances[b.payload.model]),
            SHARED_CELLS,
        );
    }
    let mut instances: Vec<Instance> = pool.into_iter().take(opts.max_instances).map(|c| c.payload).collect();
    // On the pair-feature samples (a few voxels apart): a share needs no more, and it runs on
    // every request.
    let surfaces: Vec<PosedSurface<'_>> = instances
        .iter()
        .map(|i| {
            let coarse = &models[i.model].1.ppf_points;
            PosedSurface {
                pose: i.pose,
                points: &coarse.points,
                normals: coarse.normals.as_deref().unwrap_or_default(),
            }
        })
        .collect();
    let step =
        models.iter().map(|(_, m)| m.params.ppf_step_voxels as f64 * m.voxel).fold(f64::INFINITY, f64::min);
    for (i, o) in instances.iter_mut().zip(mutual_occlusion(&surfaces, step)) {
        i.occlusion = o;
    }
    timing.refine += ms_since(t);
    timing.total = ms_since(t0);
    Ok(Registration { instances, centers, timing })
}

/// More than this share of the smaller candidate's supporting cells also supporting another
/// one makes them one surface explained twice.
const SHARED_CELLS: f64 = 0.25;

/// The de-duplicated instances of one model, before the request's limit.
struct Found {
    kept: Vec<Candidate<Instance>>,
    centers: Vec<Center>,
    timing: Timing,
}

/// The rounds of focusing and matching of one model (the `index`-th of the request).
async fn find_instances<R: StageRunner>(
    runner: &R,
    full: &Arc<SceneData>,
    model: &Arc<PreparedModel>,
    index: usize,
    opts: &RegisterOptions,
) -> Result<Found, R::Error> {
    let mut timing = Timing::default();
    let dup_distance = duplicate_distance(model);
    let mut kept: Vec<Candidate<Instance>> = Vec::new();
    let mut all_centers = Vec::new();
    let mut scene = Arc::clone(full);
    for round in 0..opts.rounds.max(1) {
        let t = Instant::now();
        let FocusOutput { centers, proposals } = runner
            .focus(FocusJob {
                scene: Arc::clone(&scene),
                model: Arc::clone(model),
                exclude: kept.iter().map(|k| k.center).collect(),
                exclude_radius: dup_distance,
                proposals: opts.proposals,
                method: opts.focus.in_round(round),
                deadline: opts.deadline,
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
                model: Arc::clone(model),
                proposal,
                min_confidence: opts.min_confidence,
                method: opts.matching,
                deadline: opts.deadline,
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
        kept = suppress_duplicates(pool, dup_distance, SHARED_CELLS);
        timing.refine += ms_since(t);
        if round + 1 == opts.rounds || (kept.len() == before && !next_differs) {
            break;
        }
        if kept.len() == before {
            continue; // nothing new to take out of the scene
        }
        let t = Instant::now();
        let found = kept.iter().map(|k| k.payload.pose).collect();
        scene = runner.reduce(ReduceJob { full: Arc::clone(full), model: Arc::clone(model), found }).await?;
        timing.preprocess += ms_since(t);
    }
    for k in &mut kept {
        k.payload.model = index;
    }
    Ok(Found { kept, centers: all_centers, timing })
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

    /// A focusing network that sees nothing (an unusual part, say).
    struct Blind;

    impl Focuser for Blind {
        fn name(&self) -> &'static str {
            "blind"
        }
        fn focus(&self, _: &SceneData, _: &PreparedModel, _: Deadline) -> Result<Vec<Center>, FocusError> {
            Ok(Vec::new())
        }
    }

    #[test]
    fn the_cascade_still_votes_when_the_network_finds_nothing() {
        let mesh = crate::synth::shapes::builtin("nut").unwrap();
        let model = Arc::new(PreparedModel::prepare(&mesh, &crate::model::PrepareParams::default()).unwrap());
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
