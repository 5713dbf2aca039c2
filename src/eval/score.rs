//! One scene: one-to-one, symmetry-aware matching of predictions to ground-truth instances.
//!
//! Predictions are taken by decreasing confidence (a stable sort: ties keep file order). Each
//! takes, among the unused instances and all their symmetric variants `T_gt S` that pass both
//! thresholds, the one with the smallest translation error (the first such on ties). A hit on a
//! target is a true positive, a hit on an ignored (barely visible) instance is neither, and a
//! prediction that hits nothing — a duplicate included — is a false positive.

use serde::Serialize;

use super::EvalOptions;
use super::arith::{self, IDENTITY, Mat4};
use super::error::EvalError;
use super::predictions::ScoredPrediction;
use crate::dataset::{ModelInfo, SceneGt};

/// A ground-truth instance prepared for matching.
#[derive(Debug, Clone)]
pub struct GtTarget {
    /// `id` in gt.json.
    pub id: i64,
    /// `T_gt S` for every symmetry `S` of the model (identity only if it has none listed).
    pub variants: Vec<Mat4>,
    /// Visible enough to count (`visib_fract >= min_visib`); otherwise ignored.
    pub target: bool,
}

/// The ground truth of a scene, ready to score predictions against.
#[derive(Debug, Clone)]
pub struct SceneTruth {
    pub instances: Vec<GtTarget>,
    /// Largest translation error of a hit: `rte_voxels * voxel` (metres).
    pub rte_max: f64,
}

impl SceneTruth {
    /// Builds the variants of every instance. The voxel size is gt.json's unless that is
    /// missing or zero, then models.json's (evaluate.py's `gt.get("voxel_size") or ...`).
    pub fn new(
        scene: &str,
        gt: &SceneGt,
        model_name: &str,
        model: &ModelInfo,
        opts: &EvalOptions,
    ) -> Result<Self, EvalError> {
        let voxel = gt.voxel_size.filter(|&v| v != 0.0).unwrap_or(model.voxel_size);
        let mut syms = Vec::with_capacity(model.symmetries.len().max(1));
        for (index, s) in model.symmetries.iter().enumerate() {
            let m: Mat4 = s.as_slice().try_into().map_err(|_| EvalError::Symmetry {
                model: model_name.to_string(),
                index,
                len: s.len(),
            })?;
            syms.push(m);
        }
        if syms.is_empty() {
            syms.push(IDENTITY);
        }
        let instances = gt
            .instances
            .iter()
            .map(|inst| {
                let t: Mat4 = inst.pose.as_slice().try_into().map_err(|_| EvalError::GtPose {
                    scene: scene.to_string(),
                    id: inst.id,
                    len: inst.pose.len(),
                })?;
                Ok(GtTarget {
                    id: inst.id,
                    variants: syms.iter().map(|s| arith::mul(&t, s, opts.summation)).collect(),
                    target: inst.visib_fract >= opts.min_visib,
                })
            })
            .collect::<Result<Vec<_>, EvalError>>()?;
        Ok(Self { instances, rte_max: opts.rte_voxels * voxel })
    }

    pub fn targets(&self) -> usize {
        self.instances.iter().filter(|g| g.target).count()
    }
}

/// A prediction that hit a ground-truth instance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Match {
    /// Index of the prediction in its file.
    pub prediction: usize,
    /// Index of the instance in gt.json's `instances`.
    pub gt: usize,
    pub rre_deg: f64,
    pub rte_m: f64,
    /// The instance is a target (a true positive); otherwise an ignored hit.
    pub target: bool,
}

/// The numbers of one scene (evaluate.py's per-scene row, without name and failure flag).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneScore {
    /// Ground-truth instances, visible or not (0: a bin without the model).
    #[serde(skip)]
    pub instances: usize,
    pub targets: usize,
    pub predictions: usize,
    pub tp: usize,
    pub fp: usize,
    pub ignored: usize,
    pub recall: f64,
    pub precision: f64,
    /// Mean errors over the true positives; `None` without any.
    pub mean_rre_deg: Option<f64>,
    pub mean_rte_m: Option<f64>,
    /// Every hit, in matching order (true positives and ignored hits).
    #[serde(skip)]
    pub matches: Vec<Match>,
    /// Every prediction's confidence and outcome, in matching order (for calibration: the
    /// outcome of a prediction depends only on those matched before it, so the predictions at
    /// or above a confidence score the same as a run that returned only those).
    #[serde(skip)]
    pub outcomes: Vec<Judged>,
}

/// One prediction's outcome.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Judged {
    /// Index into the scene's predictions.
    pub prediction: usize,
    pub confidence: f64,
    pub outcome: Outcome,
}

/// What one prediction turned out to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// It hit a target.
    Hit,
    /// It hit a barely visible instance: neither right nor wrong.
    Ignored,
    /// It hit nothing (a duplicate, a pose on another part, a wrong pose).
    Wrong,
}

impl SceneScore {
    /// Errors `(rre_deg, rte_m)` of the true positives, in matching order.
    pub fn tp_errors(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.matches.iter().filter(|m| m.target).map(|m| (m.rre_deg, m.rte_m))
    }
}

/// The order in which predictions are matched: `sorted(preds, key=lambda p: -confidence)`.
/// NaN confidences, which Python's sort leaves in an unspecified place, go last.
pub fn matching_order(preds: &[ScoredPrediction]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..preds.len()).collect();
    order.sort_by(|&a, &b| {
        let (x, y) = (-preds[a].confidence, -preds[b].confidence);
        match (x.is_nan(), y.is_nan()) {
            (false, false) => x.partial_cmp(&y).expect("not NaN"),
            (xn, yn) => xn.cmp(&yn),
        }
    });
    order
}

/// Scores predictions against a scene's ground truth.
pub fn score(truth: &SceneTruth, preds: &[ScoredPrediction], opts: &EvalOptions) -> SceneScore {
    let s = opts.summation;
    let mut used = vec![false; truth.instances.len()];
    let (mut tp, mut fp, mut ignored) = (0, 0, 0);
    let mut matches = Vec::new();
    let mut outcomes = Vec::with_capacity(preds.len());
    for pi in matching_order(preds) {
        let p = &preds[pi].pose;
        // (instance, rte, rre) of the best passing variant so far.
        let mut best: Option<(usize, f64, f64)> = None;
        for (gi, g) in truth.instances.iter().enumerate() {
            if used[gi] {
                continue;
            }
            for v in &g.variants {
                let (r, t) = (arith::rre_deg(p, v, s), arith::rte(p, v, s));
                if r <= opts.rre_max_deg && t <= truth.rte_max && best.is_none_or(|b| t < b.1) {
                    best = Some((gi, t, r));
                }
            }
        }
        let Some((gi, t, r)) = best else {
            fp += 1;
            outcomes.push(Judged {
                prediction: pi,
                confidence: preds[pi].confidence,
                outcome: Outcome::Wrong,
            });
            continue;
        };
        used[gi] = true;
        let target = truth.instances[gi].target;
        if target {
            tp += 1;
        } else {
            ignored += 1;
        }
        let outcome = if target { Outcome::Hit } else { Outcome::Ignored };
        outcomes.push(Judged { prediction: pi, confidence: preds[pi].confidence, outcome });
        matches.push(Match { prediction: pi, gt: gi, rre_deg: r, rte_m: t, target });
    }
    let targets = truth.targets();
    let counted = preds.len() - ignored;
    let recall = if targets > 0 { tp as f64 / targets as f64 } else { 1.0 };
    let precision =
        if counted == 0 { if targets == 0 { 1.0 } else { 0.0 } } else { tp as f64 / counted as f64 };
    let mut out = SceneScore {
        instances: truth.instances.len(),
        targets,
        predictions: preds.len(),
        tp,
        fp,
        ignored,
        recall,
        precision,
        mean_rre_deg: None,
        mean_rte_m: None,
        matches,
        outcomes,
    };
    if tp > 0 {
        out.mean_rre_deg = Some(s.sum(out.tp_errors().map(|e| e.0)) / tp as f64);
        out.mean_rte_m = Some(s.sum(out.tp_errors().map(|e| e.1)) / tp as f64);
    }
    out
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use serde_json::Map;

    use super::*;
    use crate::dataset::GtInstance;
    use crate::geometry::transform::pose_to_row_major;

    const VOXEL: f64 = 0.001;

    fn pose(axis: Vector3<f64>, deg: f64, t: [f64; 3]) -> Mat4 {
        let rot = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians());
        pose_to_row_major(&Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), rot))
    }

    fn gt_at(t: [f64; 3], visib: f64) -> (Mat4, f64) {
        (pose(Vector3::new(0.3, -0.5, 0.8), 40.0, t), visib)
    }

    fn model(symmetries: Vec<Mat4>) -> ModelInfo {
        ModelInfo {
            file: "m.stl".into(),
            diameter_m: 0.05,
            voxel_size: VOXEL,
            symmetries: symmetries.into_iter().map(|s| s.to_vec()).collect(),
            num_symmetries: None,
            continuous_axis: None,
            axis_point: None,
            extra: Map::new(),
        }
    }

    fn truth(gts: &[(Mat4, f64)], model: &ModelInfo, opts: &EvalOptions) -> SceneTruth {
        let gt = SceneGt {
            model: "../../models/m.stl".into(),
            units: "m".into(),
            voxel_size: Some(VOXEL),
            camera: None,
            instances: gts
                .iter()
                .enumerate()
                .map(|(i, (p, v))| GtInstance {
                    id: i as i64,
                    pose: p.to_vec(),
                    visible_points: 100,
                    visib_fract: *v,
                    px_count_all: 100,
                    extra: Map::new(),
                })
                .collect(),
            seed: None,
            scene: None,
            extra: Map::new(),
        };
        SceneTruth::new("s", &gt, "m", model, opts).unwrap()
    }

    fn pred(pose: Mat4, confidence: f64) -> ScoredPrediction {
        ScoredPrediction { pose, confidence }
    }

    fn run(gts: &[(Mat4, f64)], preds: &[ScoredPrediction]) -> SceneScore {
        let opts = EvalOptions::default();
        score(&truth(gts, &model(vec![]), &opts), preds, &opts)
    }

    /// `m` moved by `d` metres along x.
    fn shifted(m: Mat4, d: f64) -> Mat4 {
        let mut o = m;
        o[3] += d;
        o
    }

    /// `m` rotated by `deg` about its model z axis (`m R_z`).
    fn turned(m: Mat4, deg: f64) -> Mat4 {
        arith::mul(&m, &pose(Vector3::z(), deg, [0.0; 3]), Default::default())
    }

    #[test]
    fn exact_hits_everywhere() {
        let gts = [gt_at([0.0, 0.0, 0.5], 0.9), gt_at([0.05, 0.0, 0.5], 0.9)];
        let s = run(&gts, &[pred(gts[0].0, 0.9), pred(gts[1].0, 0.8)]);
        assert_eq!((s.targets, s.predictions, s.tp, s.fp, s.ignored), (2, 2, 2, 0, 0));
        assert_eq!((s.recall, s.precision), (1.0, 1.0));
        assert_eq!(s.mean_rte_m, Some(0.0));
        assert!(s.mean_rre_deg.unwrap() < 1e-5);
    }

    #[test]
    fn duplicate_is_a_false_positive() {
        let gts = [gt_at([0.0, 0.0, 0.5], 0.9), gt_at([0.05, 0.0, 0.5], 0.9)];
        let s = run(&gts, &[pred(gts[0].0, 0.9), pred(shifted(gts[0].0, 0.001), 0.8)]);
        assert_eq!((s.tp, s.fp, s.ignored), (1, 1, 0));
        assert_eq!((s.recall, s.precision), (0.5, 0.5));
    }

    #[test]
    fn symmetric_variant_hits_only_with_the_symmetry() {
        let gts = [gt_at([0.0, 0.0, 0.5], 0.9)];
        let half_turn = pose(Vector3::z(), 180.0, [0.0; 3]);
        let p = [pred(arith::mul(&gts[0].0, &half_turn, Default::default()), 1.0)];
        let opts = EvalOptions::default();
        let plain = score(&truth(&gts, &model(vec![]), &opts), &p, &opts);
        assert_eq!((plain.tp, plain.fp), (0, 1));
        let sym = score(&truth(&gts, &model(vec![IDENTITY, half_turn]), &opts), &p, &opts);
        assert_eq!((sym.tp, sym.fp, sym.recall, sym.precision), (1, 0, 1.0, 1.0));
        assert!(sym.mean_rre_deg.unwrap() < 1e-5, "{:?}", sym.mean_rre_deg);
    }

    #[test]
    fn hit_on_ignored_instance_is_neither_tp_nor_fp() {
        let gts = [gt_at([0.0, 0.0, 0.5], 0.9), gt_at([0.05, 0.0, 0.5], 0.1)];
        let s = run(&gts, &[pred(gts[0].0, 0.9), pred(gts[1].0, 0.8)]);
        assert_eq!((s.targets, s.tp, s.fp, s.ignored), (1, 1, 0, 1));
        assert_eq!((s.recall, s.precision), (1.0, 1.0));
        // Only the ignored one predicted: nothing counted, but there is a target.
        let s = run(&gts, &[pred(gts[1].0, 0.8)]);
        assert_eq!((s.tp, s.fp, s.ignored, s.recall, s.precision), (0, 0, 1, 0.0, 0.0));
        // visib_fract exactly at the threshold is a target.
        let s = run(&[gt_at([0.0; 3], 0.25)], &[]);
        assert_eq!(s.targets, 1);
    }

    #[test]
    fn no_predictions() {
        let gts = [gt_at([0.0, 0.0, 0.5], 0.9)];
        let s = run(&gts, &[]);
        assert_eq!((s.recall, s.precision, s.mean_rre_deg), (0.0, 0.0, None));
    }

    #[test]
    fn scene_without_targets() {
        let s = run(&[], &[]);
        assert_eq!((s.targets, s.recall, s.precision), (0, 1.0, 1.0));
        let s = run(&[], &[pred(IDENTITY, 1.0)]);
        assert_eq!((s.fp, s.recall, s.precision), (1, 1.0, 0.0));
        // Only ignored instances, hit: no counted predictions and no targets.
        let gts = [gt_at([0.0, 0.0, 0.5], 0.0)];
        let s = run(&gts, &[pred(gts[0].0, 1.0)]);
        assert_eq!((s.targets, s.ignored, s.recall, s.precision), (0, 1, 1.0, 1.0));
    }

    #[test]
    fn confidence_decides_who_takes_the_instance() {
        let gts = [gt_at([0.0, 0.0, 0.5], 0.9)];
        let near = pred(shifted(gts[0].0, 0.0005), 0.2);
        let far = pred(shifted(gts[0].0, 0.003), 0.7);
        let s = run(&gts, &[near, far]);
        assert_eq!((s.tp, s.fp), (1, 1));
        assert_eq!(s.matches[0].prediction, 1, "the confident one wins although farther");
        assert!((s.mean_rte_m.unwrap() - 0.003).abs() < 1e-12);
        // Ties keep file order.
        let s = run(&gts, &[pred(near.pose, 0.5), pred(far.pose, 0.5)]);
        assert_eq!(s.matches[0].prediction, 0);
        let s = run(&gts, &[pred(far.pose, 0.5), pred(near.pose, 0.5)]);
        assert_eq!(s.matches[0].prediction, 0);
        // NaN confidences go last.
        let s = run(&gts, &[pred(near.pose, f64::NAN), pred(far.pose, -1.0)]);
        assert_eq!(s.matches[0].prediction, 1);
    }

    #[test]
    fn prediction_takes_the_nearest_unused_instance() {
        let gts = [gt_at([0.0, 0.0, 0.5], 0.9), gt_at([0.002, 0.0, 0.5], 0.9)];
        // Nearer to the second: both pass (4 mm), the second is taken.
        let p = pred(shifted(gts[0].0, 0.0015), 1.0);
        let s = run(&gts, &[p, pred(shifted(gts[0].0, -0.001), 0.5)]);
        assert_eq!((s.matches[0].gt, s.matches[1].gt, s.tp), (1, 0, 2));
    }

    #[test]
    fn thresholds_are_inclusive() {
        let gts = [(IDENTITY, 1.0)];
        let edge = 4.0 * VOXEL;
        let s = run(&gts, &[pred(shifted(IDENTITY, edge), 1.0)]);
        assert_eq!(s.tp, 1, "RTE exactly 4 voxels");
        let s = run(&gts, &[pred(shifted(IDENTITY, edge.next_up()), 1.0)]);
        assert_eq!(s.tp, 0, "RTE just beyond 4 voxels");
        assert_eq!(run(&gts, &[pred(turned(IDENTITY, 14.99), 1.0)]).tp, 1);
        assert_eq!(run(&gts, &[pred(turned(IDENTITY, 15.01), 1.0)]).tp, 0);
        // The RRE limit is inclusive too: with the limit set to a prediction's exact RRE it hits,
        // one ulp below it misses.
        let p = pred(turned(IDENTITY, 15.0), 1.0);
        let r = arith::rre_deg(&p.pose, &IDENTITY, Default::default());
        assert!((r - 15.0).abs() < 1e-9);
        for (limit, tp) in [(r, 1), (r.next_down(), 0)] {
            let opts = EvalOptions { rre_max_deg: limit, ..Default::default() };
            assert_eq!(score(&truth(&gts, &model(vec![]), &opts), &[p], &opts).tp, tp);
        }
    }

    #[test]
    fn bad_ground_truth_is_an_error() {
        let opts = EvalOptions::default();
        let mut m = model(vec![IDENTITY]);
        m.symmetries[0].pop();
        let gt: SceneGt = serde_json::from_str(r#"{"model": "m.stl", "instances": []}"#).unwrap();
        assert!(matches!(
            SceneTruth::new("s", &gt, "m", &m, &opts),
            Err(EvalError::Symmetry { len: 15, .. })
        ));
        let gt: SceneGt =
            serde_json::from_str(r#"{"model": "m.stl", "instances": [{"id": 3, "pose": [1]}]}"#).unwrap();
        assert!(matches!(
            SceneTruth::new("s", &gt, "m", &model(vec![]), &opts),
            Err(EvalError::GtPose { id: 3, len: 1, .. })
        ));
        // gt.json's voxel size wins over models.json's unless it is absent or 0.
        let gt: SceneGt = serde_json::from_str(r#"{"model": "m.stl", "voxel_size": 0.002}"#).unwrap();
        assert_eq!(SceneTruth::new("s", &gt, "m", &model(vec![]), &opts).unwrap().rte_max, 0.008);
        let gt: SceneGt = serde_json::from_str(r#"{"model": "m.stl", "voxel_size": 0}"#).unwrap();
        assert_eq!(SceneTruth::new("s", &gt, "m", &model(vec![]), &opts).unwrap().rte_max, 0.004);
    }
}
