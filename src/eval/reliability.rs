//! Is the confidence a probability? Pooled over every pose of a set: a reliability table (per
//! confidence decile, how many poses and how many of them right), precision and recall at fixed
//! confidence thresholds, and how many bins without a copy of the model got poses.
//!
//! Pooled, not averaged per scene like MR / MP: a robot acts on every pose, so the question is
//! what share of all the poses it is handed at a confidence are right. Hits on barely visible
//! instances (ignored by the protocol) are left out of both counts. Thresholds rescore exactly:
//! matching takes predictions by decreasing confidence, so a prediction's outcome depends only
//! on the ones above it, and the poses at or above a threshold score as a run returning only
//! those would.

use std::fmt::{self, Write as _};

use serde::Serialize;

use super::report::SceneResult;
use super::score::Outcome;

/// Thresholds the table reports precision and recall at.
pub const THRESHOLDS: [f64; 3] = [0.5, 0.7, 0.9];

/// One confidence bin `[lo, hi)` (the last one includes 1).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Bin {
    pub lo: f64,
    pub hi: f64,
    /// Counted poses (hits on targets and wrong ones).
    pub poses: usize,
    pub mean_confidence: Option<f64>,
    /// Share of the poses that are right.
    pub precision: Option<f64>,
}

/// Precision and recall of the poses at or above a confidence.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AtThreshold {
    pub min_confidence: f64,
    pub poses: usize,
    pub right: usize,
    pub precision: Option<f64>,
    /// Right poses over all targets of the set.
    pub recall: Option<f64>,
}

/// The calibration figures of a set.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Reliability {
    pub bins: Vec<Bin>,
    pub thresholds: Vec<AtThreshold>,
    /// Every counted pose, at the confidence the run returned.
    pub overall: AtThreshold,
    /// Scenes with no instance of the model in the ground truth.
    pub empty_scenes: usize,
    /// Of those, how many got at least one pose, and how many poses in all.
    pub empty_scenes_with_poses: usize,
    pub poses_in_empty_scenes: usize,
    /// Largest gap between a bin's mean confidence and its precision, over bins holding at
    /// least [`Self::MIN_BIN`] poses (`None` when no bin does).
    pub max_calibration_gap: Option<f64>,
}

impl Reliability {
    /// Bins with fewer poses than this are too noisy to judge calibration by.
    pub const MIN_BIN: usize = 20;

    pub fn of(scenes: &[SceneResult]) -> Self {
        let targets: usize = scenes.iter().map(|r| r.score.targets).sum();
        let counted: Vec<(f64, bool)> = scenes
            .iter()
            .flat_map(|r| r.score.outcomes.iter())
            .filter(|j| j.outcome != Outcome::Ignored)
            .map(|j| (j.confidence, j.outcome == Outcome::Hit))
            .collect();
        let at = |t: f64| {
            let sel: Vec<bool> = counted.iter().filter(|(c, _)| *c >= t).map(|&(_, h)| h).collect();
            let right = sel.iter().filter(|&&h| h).count();
            AtThreshold {
                min_confidence: t,
                poses: sel.len(),
                right,
                precision: (!sel.is_empty()).then(|| right as f64 / sel.len() as f64),
                recall: (targets > 0).then(|| right as f64 / targets as f64),
            }
        };
        let bins: Vec<Bin> = (0..10)
            .map(|k| {
                let (lo, hi) = (k as f64 / 10.0, (k + 1) as f64 / 10.0);
                let inside: Vec<&(f64, bool)> =
                    counted.iter().filter(|(c, _)| *c >= lo && (*c < hi || (k == 9 && *c <= hi))).collect();
                let n = inside.len();
                Bin {
                    lo,
                    hi,
                    poses: n,
                    mean_confidence: (n > 0).then(|| inside.iter().map(|p| p.0).sum::<f64>() / n as f64),
                    precision: (n > 0).then(|| inside.iter().filter(|p| p.1).count() as f64 / n as f64),
                }
            })
            .collect();
        let max_calibration_gap = bins
            .iter()
            .filter(|b| b.poses >= Self::MIN_BIN)
            .filter_map(|b| Some((b.mean_confidence? - b.precision?).abs()))
            .reduce(f64::max);
        let empty: Vec<&SceneResult> = scenes.iter().filter(|r| r.score.instances == 0).collect();
        Self {
            thresholds: THRESHOLDS.iter().map(|&t| at(t)).collect(),
            overall: at(f64::NEG_INFINITY),
            bins,
            empty_scenes: empty.len(),
            empty_scenes_with_poses: empty.iter().filter(|r| r.score.predictions > 0).count(),
            poses_in_empty_scenes: empty.iter().map(|r| r.score.predictions).sum(),
            max_calibration_gap,
        }
    }
}

fn pct(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| format!("{:.1}", 100.0 * v))
}

/// The reliability table, the thresholds and the empty-bin line.
impl fmt::Display for Reliability {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut out = String::new();
        writeln!(out, "reliability (pooled poses; hits on ignored instances left out)")?;
        writeln!(out, "{:>12} {:>6} {:>10} {:>10}", "confidence", "poses", "mean conf", "precision")?;
        for b in &self.bins {
            let mean = b.mean_confidence.map_or("-".into(), |m| format!("{m:.3}"));
            writeln!(
                out,
                "{:>5.1}-{:<6.1} {:>6} {:>10} {:>10}",
                b.lo,
                b.hi,
                b.poses,
                mean,
                pct(b.precision)
            )?;
        }
        let gap = self.max_calibration_gap.map_or("-".into(), |g| format!("{:.1} points", 100.0 * g));
        writeln!(out, "largest gap |mean conf - precision| over bins of >= {} poses: {gap}", Self::MIN_BIN)?;
        writeln!(
            out,
            "{:>14} {:>6} {:>6} {:>10} {:>7}",
            "min confidence", "poses", "right", "precision", "recall"
        )?;
        for t in self.thresholds.iter().chain(std::iter::once(&self.overall)) {
            let name =
                if t.min_confidence.is_finite() { format!("{:.1}", t.min_confidence) } else { "all".into() };
            writeln!(
                out,
                "{name:>14} {:>6} {:>6} {:>10} {:>7}",
                t.poses,
                t.right,
                pct(t.precision),
                pct(t.recall)
            )?;
        }
        writeln!(
            out,
            "scenes without the model: {}, {} of them got poses ({} poses)",
            self.empty_scenes, self.empty_scenes_with_poses, self.poses_in_empty_scenes
        )?;
        f.write_str(&out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::score::{Judged, SceneScore};

    fn scene(instances: usize, targets: usize, outcomes: &[(f64, Outcome)]) -> SceneResult {
        let count = |o| outcomes.iter().filter(|x| x.1 == o).count();
        SceneResult {
            score: SceneScore {
                instances,
                targets,
                predictions: outcomes.len(),
                tp: count(Outcome::Hit),
                fp: count(Outcome::Wrong),
                ignored: count(Outcome::Ignored),
                recall: 0.0,
                precision: 0.0,
                mean_rre_deg: None,
                mean_rte_m: None,
                matches: Vec::new(),
                outcomes: outcomes
                    .iter()
                    .enumerate()
                    .map(|(prediction, &(confidence, outcome))| Judged { prediction, confidence, outcome })
                    .collect(),
            },
            scene: "s".into(),
            object: "o".into(),
            failed: false,
            error: None,
        }
    }

    #[test]
    fn pools_bins_thresholds_and_empty_scenes() {
        use Outcome::*;
        let mut hits: Vec<(f64, Outcome)> = (0..30).map(|_| (0.95, Hit)).collect();
        hits.push((0.95, Wrong));
        hits.push((0.55, Wrong));
        hits.push((0.55, Hit));
        hits.push((0.3, Ignored));
        let rows = vec![scene(40, 40, &hits), scene(0, 0, &[(0.65, Wrong), (1.0, Wrong)]), scene(0, 0, &[])];
        let r = Reliability::of(&rows);
        let top = &r.bins[9];
        assert_eq!((top.poses, top.precision), (32, Some(30.0 / 32.0)), "1.0 falls in the last bin");
        assert_eq!(r.bins[5].poses, 2);
        assert_eq!(r.bins[3].poses, 0, "ignored hits are not counted");
        let t = |c: f64| r.thresholds.iter().find(|t| t.min_confidence == c).unwrap();
        assert_eq!((t(0.9).poses, t(0.9).right), (32, 30));
        assert_eq!((t(0.5).poses, t(0.5).right), (35, 31));
        assert_eq!(t(0.5).recall, Some(31.0 / 40.0));
        assert_eq!(r.overall.poses, 35);
        assert_eq!((r.empty_scenes, r.empty_scenes_with_poses, r.poses_in_empty_scenes), (2, 1, 2));
        // Only the top bin holds 20 poses: its gap decides.
        let mean_top = (31.0 * 0.95 + 1.0) / 32.0;
        assert!((r.max_calibration_gap.unwrap() - (mean_top - 30.0 / 32.0)).abs() < 1e-12);
        let text = r.to_string();
        assert!(text.contains("scenes without the model: 2, 1 of them got poses (2 poses)"), "{text}");
    }
}
