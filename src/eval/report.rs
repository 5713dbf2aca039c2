//! Scene results aggregated per object and over the set; the printed table and the JSON file.
//!
//! The JSON has evaluate.py's keys (`MR`, `MP`, `MF`, `failed`, `scenes` with the same row keys
//! in the same order), plus `per_object`, `overall` (with TP/FP counts and mean errors),
//! `errors` (why each failed scene failed) and `options`.

use std::collections::BTreeMap;
use std::fmt::{self, Write as _};
use std::path::Path;

use serde::Serialize;

use super::reliability::Reliability;
use super::score::SceneScore;
use super::{EvalError, EvalOptions, Summation};
use crate::dataset::write_json;

/// One scene's outcome.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneResult {
    #[serde(flatten)]
    pub score: SceneScore,
    pub scene: String,
    /// The model file's stem, as evaluate.py groups scenes.
    #[serde(skip)]
    pub object: String,
    /// The prediction file was missing or malformed (then scored with no predictions).
    pub failed: bool,
    /// Why it failed.
    #[serde(skip)]
    pub error: Option<String>,
}

/// Aggregate over a group of scenes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub scenes: usize,
    pub failed: usize,
    #[serde(rename = "MR")]
    pub mr: f64,
    #[serde(rename = "MP")]
    pub mp: f64,
    #[serde(rename = "MF")]
    pub mf: f64,
    pub targets: usize,
    pub predictions: usize,
    pub tp: usize,
    pub fp: usize,
    pub ignored: usize,
    /// Mean errors over all true positives of the group (not a mean of scene means).
    pub mean_rre_deg: Option<f64>,
    pub mean_rte_m: Option<f64>,
}

impl Summary {
    /// evaluate.py's `agg()`: means of the scene recalls and precisions, summed as Python sums.
    pub fn of<'a>(rows: impl IntoIterator<Item = &'a SceneResult> + Clone, s: Summation) -> Self {
        let n = rows.clone().into_iter().count();
        let count =
            |f: fn(&SceneScore) -> usize| rows.clone().into_iter().map(|r| f(&r.score)).sum::<usize>();
        let mean = |xs: Vec<f64>| {
            if xs.is_empty() { None } else { Some(s.sum(xs.iter().copied()) / xs.len() as f64) }
        };
        let (mut mr, mut mp) = (0.0, 0.0);
        if n > 0 {
            mr = s.sum(rows.clone().into_iter().map(|r| r.score.recall)) / n as f64;
            mp = s.sum(rows.clone().into_iter().map(|r| r.score.precision)) / n as f64;
        }
        let mf = if mr + mp > 0.0 { 2.0 * mr * mp / (mr + mp) } else { 0.0 };
        let errors: Vec<(f64, f64)> = rows.clone().into_iter().flat_map(|r| r.score.tp_errors()).collect();
        Self {
            scenes: n,
            failed: rows.clone().into_iter().filter(|r| r.failed).count(),
            mr,
            mp,
            mf,
            targets: count(|s| s.targets),
            predictions: count(|s| s.predictions),
            tp: count(|s| s.tp),
            fp: count(|s| s.fp),
            ignored: count(|s| s.ignored),
            mean_rre_deg: mean(errors.iter().map(|e| e.0).collect()),
            mean_rte_m: mean(errors.iter().map(|e| e.1).collect()),
        }
    }
}

/// The scores of a set: per scene (in set order), per object and overall.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalReport {
    pub options: EvalOptions,
    pub scenes: Vec<SceneResult>,
    /// By object name.
    pub per_object: BTreeMap<String, Summary>,
    pub overall: Summary,
    /// Pooled calibration figures.
    pub reliability: Reliability,
}

#[derive(Serialize)]
struct JsonReport<'a> {
    #[serde(rename = "MR")]
    mr: f64,
    #[serde(rename = "MP")]
    mp: f64,
    #[serde(rename = "MF")]
    mf: f64,
    failed: usize,
    scenes: &'a [SceneResult],
    per_object: &'a BTreeMap<String, Summary>,
    overall: &'a Summary,
    errors: BTreeMap<&'a str, &'a str>,
    options: &'a EvalOptions,
    reliability: &'a Reliability,
}

impl EvalReport {
    pub fn new(options: EvalOptions, scenes: Vec<SceneResult>) -> Self {
        let mut groups: BTreeMap<&str, Vec<&SceneResult>> = BTreeMap::new();
        for r in &scenes {
            groups.entry(&r.object).or_default().push(r);
        }
        let per_object = groups
            .into_iter()
            .map(|(k, rows)| (k.to_string(), Summary::of(rows.iter().copied(), options.summation)))
            .collect();
        let overall = Summary::of(&scenes, options.summation);
        let reliability = Reliability::of(&scenes);
        Self { options, scenes, per_object, overall, reliability }
    }

    /// Scenes that failed, with the reason.
    pub fn failures(&self) -> impl Iterator<Item = (&str, &str)> {
        self.scenes
            .iter()
            .filter(|r| r.failed)
            .map(|r| (r.scene.as_str(), r.error.as_deref().unwrap_or("failed")))
    }

    /// The JSON document written by [`Self::write_json`].
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self.json()).expect("report serialises")
    }

    fn json(&self) -> JsonReport<'_> {
        JsonReport {
            mr: self.overall.mr,
            mp: self.overall.mp,
            mf: self.overall.mf,
            failed: self.overall.failed,
            scenes: &self.scenes,
            per_object: &self.per_object,
            overall: &self.overall,
            errors: self.failures().collect(),
            options: &self.options,
            reliability: &self.reliability,
        }
    }

    pub fn write_json(&self, path: &Path) -> Result<(), EvalError> {
        Ok(write_json(path, &self.json())?)
    }
}

/// The table: one row per object and `ALL`, MR/MP/MF in percent, errors of the hits, counts;
/// then the failed scenes with their reasons.
impl fmt::Display for EvalReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut out = String::new();
        let width = self.per_object.keys().map(|k| k.len()).max().unwrap_or(0).max(24);
        writeln!(
            out,
            "{:width$} {:>6} {:>7} {:>7} {:>7} {:>8} {:>7} {:>6} {:>6} {:>7} {:>6}",
            "object", "scenes", "MR", "MP", "MF", "RRE deg", "RTE mm", "TP", "FP", "targets", "failed"
        )?;
        let row = |out: &mut String, name: &str, s: &Summary| {
            let opt = |x: Option<f64>, k: f64| x.map_or("-".to_string(), |v| format!("{:.2}", v * k));
            writeln!(
                out,
                "{name:width$} {:>6} {:>7.2} {:>7.2} {:>7.2} {:>8} {:>7} {:>6} {:>6} {:>7} {:>6}",
                s.scenes,
                100.0 * s.mr,
                100.0 * s.mp,
                100.0 * s.mf,
                opt(s.mean_rre_deg, 1.0),
                opt(s.mean_rte_m, 1000.0),
                s.tp,
                s.fp,
                s.targets,
                s.failed
            )
        };
        for (name, s) in &self.per_object {
            row(&mut out, name, s)?;
        }
        row(&mut out, "ALL", &self.overall)?;
        writeln!(out, "failed scenes: {}", self.overall.failed)?;
        for (scene, why) in self.failures() {
            writeln!(out, "  {scene}: {why}")?;
        }
        write!(out, "{}", self.reliability)?;
        f.write_str(&out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(object: &str, recall: f64, precision: f64, failed: bool, rre: &[f64]) -> SceneResult {
        let matches = rre
            .iter()
            .enumerate()
            .map(|(i, &r)| super::super::Match {
                prediction: i,
                gt: i,
                rre_deg: r,
                rte_m: r / 1000.0,
                target: true,
            })
            .collect();
        SceneResult {
            score: SceneScore {
                instances: 4,
                targets: 4,
                predictions: rre.len(),
                tp: rre.len(),
                fp: 0,
                ignored: 0,
                recall,
                precision,
                mean_rre_deg: None,
                mean_rte_m: None,
                matches,
                outcomes: Vec::new(),
            },
            scene: format!("{object}_{recall}"),
            object: object.into(),
            failed,
            error: failed.then(|| "no prediction file".to_string()),
        }
    }

    #[test]
    fn aggregates_per_object_and_overall() {
        let rows = vec![
            result("a", 1.0, 0.5, false, &[1.0, 2.0]),
            result("a", 0.5, 1.0, false, &[3.0]),
            result("b", 0.0, 0.0, true, &[]),
        ];
        let rep = EvalReport::new(EvalOptions::default(), rows);
        let a = &rep.per_object["a"];
        assert_eq!((a.scenes, a.mr, a.mp), (2, 0.75, 0.75));
        assert_eq!(a.mf, 0.75);
        assert_eq!(a.mean_rre_deg, Some(2.0), "pooled over hits: (1 + 2 + 3) / 3");
        let b = &rep.per_object["b"];
        assert_eq!((b.mf, b.failed, b.mean_rre_deg), (0.0, 1, None));
        assert_eq!(rep.overall.mr, 0.5);
        assert_eq!(rep.overall.tp, 3);
        let all_mf = 2.0 * 0.5 * 0.5 / (0.5 + 0.5);
        assert_eq!(rep.overall.mf, all_mf);

        let j = rep.to_json();
        assert_eq!(j["MR"], 0.5);
        assert_eq!(j["failed"], 1);
        assert_eq!(j["per_object"]["a"]["MP"], 0.75);
        assert_eq!(j["errors"]["b_0"], "no prediction file");
        let row = j["scenes"][2].as_object().unwrap();
        let mut keys: Vec<&str> = row.keys().map(String::as_str).collect();
        keys.sort();
        let mut expect = vec![
            "targets",
            "predictions",
            "tp",
            "fp",
            "ignored",
            "recall",
            "precision",
            "mean_rre_deg",
            "mean_rte_m",
            "scene",
            "failed",
        ];
        expect.sort();
        assert_eq!(keys, expect);
        assert!(row["mean_rre_deg"].is_null());

        let table = rep.to_string();
        assert!(table.contains("failed scenes: 1"), "{table}");
        assert!(table.lines().any(|l| l.starts_with("ALL") && l.contains("50.00")), "{table}");
        assert!(table.contains("  b_0: no prediction file"), "{table}");
    }
}
