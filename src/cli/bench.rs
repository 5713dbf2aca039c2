//! `focusreg bench`: registers every scene of a bench set (each model prepared once), writes
//! `<scene>.json` predictions, prints per-scene times and, where the set has ground truth, the
//! evaluator's MR / MP / MF and the focusing stage's center recall / precision.
//!
//! Ground-truth poses are read only after all scenes are registered, and only for scoring.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::Context;
use clap::Args as ClapArgs;
use focusreg::cloud::{Mesh, ReadOptions, read_cloud, read_mesh};
use focusreg::dataset::BenchSet;
use focusreg::deadline::Deadline;
use focusreg::eval::centers::{CenterScore, score_centers, summarise};
use focusreg::eval::{EvalOptions, PredictionFile, evaluate_set};
use focusreg::focus::{Center, FocusError, Focuser};
use focusreg::geometry::transform::pose_from_row_major;
use focusreg::model::{PrepareParams, PreparedModel};
use focusreg::pipeline::{FocusMethod, Method};
use focusreg::scene::{Acquisition, SceneData};

use super::common::{Loaded, Masks};
use nalgebra::{Point3, Vector3};

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// Bench set folder (models/ and scenes/).
    #[arg(long)]
    set: PathBuf,
    /// Folder for the `<scene>.json` predictions (created).
    #[arg(long)]
    pred_out: PathBuf,
    /// Only the first N scenes of each object.
    #[arg(long)]
    per_object: Option<usize>,
    /// Only these scenes (comma separated names).
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// Keep every K-th scene point (1 = all): for measuring how time grows with scene size.
    #[arg(long, default_value_t = 1)]
    subsample: usize,
    /// Oracle focusing: the ground-truth centers of the visible instances replace the focusing
    /// stage (the paper's "3DFMNet*" upper bound of the matching stage). Reads the ground
    /// truth before registering, so it is for measurement only.
    #[arg(long)]
    gt_centers: bool,
    /// Also write the summary (times, scores) as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Which stages run: the product's `auto`, `geometric`, `cascade`, or a research
    /// configuration (`learned`, `learned-matching`, `learned-full`, `masked`, `learned-masked`).
    #[arg(long, value_enum, default_value_t = Method::Auto)]
    method: Method,
    /// Learned matching only: which of its two masks select superpoints (the paper's
    /// dual-masking ablation; `none` matches against every node of crop and model).
    #[arg(long, value_enum, default_value_t = Masks::Both)]
    match_masks: Masks,
    /// Also write every scored prediction's verification features and outcome here, one JSON
    /// object per line (what `train/fit_confidence.py` fits the confidence on).
    #[arg(long)]
    features_out: Option<PathBuf>,
    /// Also ask for this part (a CAD mesh in metres, or `builtin:NAME`; repeatable) in every
    /// scene, as a cell controller naming everything its bin holds would: the parts are
    /// resolved together, and only the set's own part is written and scored (`--max-instances`
    /// bounds the instances of every part asked for, before that).
    #[arg(long = "also-model", value_name = "MESH")]
    also_model: Vec<String>,
    #[command(flatten)]
    opts: super::common::RegisterArgs,
}

struct SceneRun {
    name: String,
    object: String,
    total_ms: f64,
    load_ms: f64,
    points: usize,
    instances: usize,
    centers: Vec<(Point3<f64>, f64)>,
    /// Peak heap bytes of the registration above what was held before it.
    heap_bytes: Option<usize>,
}

const MIB: f64 = 1024.0 * 1024.0;

pub fn run(args: Args) -> anyhow::Result<()> {
    let set = BenchSet::open(&args.set)?;
    std::fs::create_dir_all(&args.pred_out)
        .with_context(|| format!("creating {}", args.pred_out.display()))?;
    let mut loaded = args.opts.pipeline(args.method, args.match_masks)?;
    let oracle = OracleCenters::default();
    let mut options = loaded.options(&args.opts);
    if args.gt_centers {
        loaded.pipeline.focuser = Box::new(oracle.clone());
        options.focus = FocusMethod::Geometric; // the slot the oracle took
        options.rounds = 1; // every center is known: nothing is left for a second round
    }
    let pipeline = &loaded.pipeline;
    let read = ReadOptions::default();
    let mut models: BTreeMap<String, Arc<PreparedModel>> = BTreeMap::new();
    let mut per_object_count: BTreeMap<String, usize> = BTreeMap::new();
    let mut runs = Vec::new();
    let extras = args
        .also_model
        .iter()
        .map(|spec| {
            let (mesh, _) = focusreg::synth::load_model(spec).with_context(|| format!("reading {spec}"))?;
            prepare(&mesh, spec, &loaded)
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    for entry in &set.scenes {
        if !args.only.is_empty() && !args.only.contains(&entry.name) {
            continue;
        }
        let gt = entry.read_gt()?;
        let (object, info) = set.model_for(&entry.name, &gt)?;
        let seen = per_object_count.entry(object.to_string()).or_default();
        if args.per_object.is_some_and(|n| *seen >= n) {
            continue;
        }
        *seen += 1;
        if !models.contains_key(object) {
            let t = Instant::now();
            let path = set.model_path(info);
            let mesh = read_mesh(&path, &read).with_context(|| format!("reading {}", path.display()))?;
            let m = prepare(&mesh, object, &loaded)?;
            eprintln!("prepared {object} in {:.0} ms", t.elapsed().as_secs_f64() * 1e3);
            models.insert(object.to_string(), m);
        }
        let model = &models[object];
        if args.gt_centers {
            let centers = gt
                .instances
                .iter()
                .filter(|i| i.visib_fract >= EvalOptions::default().min_visib)
                .map(|i| Ok(Center { position: pose_from_row_major(&i.pose)? * model.center, score: 1.0 }))
                .collect::<Result<Vec<_>, focusreg::geometry::transform::PoseError>>()?;
            *oracle.0.lock().expect("oracle lock") = centers;
        }
        let t = Instant::now();
        let mut scan =
            read_cloud(&entry.cloud_path(), &read).with_context(|| format!("reading {}", entry.name))?;
        if args.subsample > 1 {
            scan.points = scan.points.into_iter().step_by(args.subsample).collect();
        }
        let num_points = scan.len();
        let load_ms = t.elapsed().as_secs_f64() * 1e3;
        let mark = focusreg::memory::mark();
        let result = if extras.is_empty() {
            pipeline.register(&scan, model, &options)
        } else {
            let asked: Vec<_> = std::iter::once(Arc::clone(model)).chain(extras.iter().cloned()).collect();
            pipeline.register_models(&scan, Acquisition::Unknown, &asked, &options).map(|mut r| {
                r.instances.retain(|i| i.model == 0);
                r
            })
        }
        .with_context(|| format!("registering {}", entry.name))?;
        let heap_bytes = focusreg::memory::peak_since(mark);
        result.to_prediction_file().write(&PredictionFile::path_for(&args.pred_out, &entry.name))?;
        eprintln!(
            "{:28} {:>3} instances {:>8.0} ms (pre {:.0}, focus {:.0}, match {:.0}, refine {:.0})",
            entry.name,
            result.instances.len(),
            result.timing.total,
            result.timing.preprocess,
            result.timing.focus,
            result.timing.matching,
            result.timing.refine
        );
        runs.push(SceneRun {
            name: entry.name.clone(),
            object: object.to_string(),
            total_ms: result.timing.total,
            load_ms,
            points: num_points,
            instances: result.instances.len(),
            centers: result.centers.iter().map(|c| (c.position, c.score)).collect(),
            heap_bytes,
        });
    }
    anyhow::ensure!(!runs.is_empty(), "no scene selected");
    let times: focusreg::stats::Timings = runs.iter().map(|r| r.total_ms).collect();
    let q = |f: f64| times.quantile_ms(f);
    let load: f64 = runs.iter().map(|r| r.load_ms).sum::<f64>() / runs.len() as f64;
    let mean_points = runs.iter().map(|r| r.points).sum::<usize>() / runs.len();
    println!(
        "{} scenes ({mean_points} points on average), {} instances returned; time per scene: median {:.0} ms, p90 {:.0} ms, max {:.0} ms (file load {:.1} ms mean, not included)",
        runs.len(),
        runs.iter().map(|r| r.instances).sum::<usize>(),
        q(0.5),
        q(0.9),
        q(1.0),
        load
    );
    // The heap a registration takes on top of the scan and the prepared model (its peak).
    let heap_mib: Vec<f64> = runs.iter().filter_map(|r| r.heap_bytes).map(|b| b as f64 / MIB).collect();
    let heap = (!heap_mib.is_empty()).then(|| {
        let at = |f: f64| focusreg::stats::quantile(&heap_mib, f);
        (at(0.5), at(0.9), at(1.0))
    });
    if let Some((median, p90, max)) = heap {
        println!(
            "heap per registration (peak above the loaded scan): median {median:.1} MiB, p90 {p90:.1} MiB, max {max:.1} MiB"
        );
    }
    let mut summary = serde_json::json!({
        "scenes": runs.len(),
        "heap_mib": heap.map(|(median, p90, max)| serde_json::json!({"median": median, "p90": p90, "max": max})),
        "per_scene_heap_mib": runs.iter().filter_map(|r| Some((r.name.clone(), r.heap_bytes? as f64 / MIB))).collect::<BTreeMap<_, _>>(),
        "time_ms": {"median": q(0.5), "p90": q(0.9), "max": q(1.0)},
        "mean_points": mean_points,
        "per_scene_ms": runs.iter().map(|r| (r.name.clone(), r.total_ms)).collect::<BTreeMap<_, _>>(),
        // What ran, after `auto` and any fallback for a network that did not load.
        "stages": {
            "method": loaded.resolved.method,
            "focus": format!("{:?}", options.focus),
            "matching": format!("{:?}", options.matching),
            "rounds": options.rounds,
            "gt_centers": args.gt_centers,
            "also_models": args.also_model,
        },
    });
    // Scoring, if the set has ground truth.
    // (A bin without the model has ground truth too: an empty instance list.)
    let has_truth = set.scenes.iter().any(|e| e.read_gt().is_ok());
    if has_truth {
        let scored = BenchSet {
            scenes: set.scenes.iter().filter(|e| runs.iter().any(|r| r.name == e.name)).cloned().collect(),
            ..set.clone()
        };
        let report = evaluate_set(&scored, &args.pred_out, &EvalOptions::default())?;
        println!("{report}");
        summary["eval"] = report.to_json();
        if let Some(path) = &args.features_out {
            super::eval::write_features(path, &args.pred_out, &report)?;
        }
        if !extras.is_empty() {
            println!(
                "focusing (centers): not scored with --also-model (every asked part's centers are mixed)"
            );
        } else {
            score_focusing(&scored, &runs, &models, &mut summary)?;
        }
    }
    if let Some(p) = &args.json {
        std::fs::write(p, serde_json::to_string_pretty(&summary)? + "\n")?;
    }
    Ok(())
}

/// A part prepared with the default parameters, with the loaded networks' model branches.
fn prepare(mesh: &Mesh, name: &str, loaded: &Loaded) -> anyhow::Result<Arc<PreparedModel>> {
    let m = Arc::new(
        PreparedModel::prepare(mesh, &PrepareParams::default())
            .with_context(|| format!("preparing {name}"))?,
    );
    loaded.attach(&m).with_context(|| format!("model branches of {name}"))?;
    Ok(m)
}

/// The focusing stage's centers against the true ones: per object at the paper's hit radius,
/// then at looser radii.
fn score_focusing(
    scored: &BenchSet,
    runs: &[SceneRun],
    models: &BTreeMap<String, Arc<PreparedModel>>,
    summary: &mut serde_json::Value,
) -> anyhow::Result<()> {
    let truths = center_truths(scored, runs, models)?;
    let score_at = |hit: &dyn Fn(&PreparedModel) -> f64| -> Vec<CenterScore> {
        runs.iter().zip(&truths).map(|(r, t)| score_centers(&r.centers, t, hit(&models[&r.object]))).collect()
    };
    let centers = score_at(&|m| CENTER_HIT_FRACTION * m.radius);
    println!("{:28} {:>6} {:>7} {:>7} {:>9}", "focusing (centers)", "scenes", "MR", "MP", "RMSE mm");
    let mut by_object: BTreeMap<&str, Vec<CenterScore>> = BTreeMap::new();
    for (r, s) in runs.iter().zip(&centers) {
        by_object.entry(r.object.as_str()).or_default().push(*s);
    }
    for (obj, s) in by_object
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .chain([("ALL".to_string(), centers.clone())])
    {
        let (mr, mp, rmse) = summarise(&s);
        println!("{:28} {:>6} {:>7.2} {:>7.2} {:>9.2}", obj, s.len(), 100.0 * mr, 100.0 * mp, 1e3 * rmse);
    }
    let (mr, mp, rmse) = summarise(&centers);
    summary["centers"] = serde_json::json!({"MR": mr, "MP": mp, "RMSE_m": rmse});
    // How far off the centers are: the same measure with looser hit radii, and with the
    // criterion the reference code's focusing diagnostic really applies (see
    // `reference_code_hit_radius`), which is what the paper's Table 3 figures were
    // measured with.
    let mut sweep = Vec::new();
    println!("{:28} {:>7} {:>7} {:>9}", "centers, hit radius", "MR", "MP", "RMSE mm");
    for (label, s) in CENTER_SWEEP
        .iter()
        .map(|&f| (format!("{f} x radius"), score_at(&|m| f * m.radius)))
        .chain([("reference code".to_string(), score_at(&|m| reference_code_hit_radius(&m.extents)))])
    {
        let (mr, mp, rmse) = summarise(&s);
        println!("{:28} {:>7.2} {:>7.2} {:>9.2}", label, 100.0 * mr, 100.0 * mp, 1e3 * rmse);
        sweep.push(serde_json::json!({"hit": label, "MR": mr, "MP": mp, "RMSE_m": rmse}));
    }
    summary["centers_sweep"] = serde_json::Value::Array(sweep);
    Ok(())
}

/// The paper's hit radius for a center, as a fraction of the instance radius.
const CENTER_HIT_FRACTION: f64 = 0.1;
/// Looser hit radii reported beside it, to show how far off the centers are.
const CENTER_SWEEP: [f64; 3] = [0.25, 0.5, 1.0];

/// The reference code's focusing diagnostic counts a hit when the *squared* distance in metres
/// is below 0.1 x the model's half-diagonal, i.e. within sqrt(0.1 x half-diagonal): 51 mm, about
/// two radii, for a 30 mm cube. The paper's text says 0.1 x radius.
fn reference_code_hit_radius(extents: &Vector3<f64>) -> f64 {
    (0.1 * extents.norm() / 2.0).sqrt()
}

/// A true center and whether it counts as a target (visible enough).
type TrueCenter = (Point3<f64>, bool);

/// The true centers of every scored scene: `(position, counts as a target)`, with the same
/// visibility rule as the pose evaluator.
fn center_truths(
    set: &BenchSet,
    runs: &[SceneRun],
    models: &BTreeMap<String, Arc<PreparedModel>>,
) -> anyhow::Result<Vec<Vec<TrueCenter>>> {
    let opts = EvalOptions::default();
    runs.iter()
        .map(|r| {
            let entry = set.scenes.iter().find(|e| e.name == r.name).context("scene vanished")?;
            let gt = entry.read_gt()?;
            let model = &models[&r.object];
            gt.instances
                .iter()
                .map(|i| {
                    let pose =
                        pose_from_row_major(&i.pose).with_context(|| format!("GT pose in {}", r.name))?;
                    Ok((pose * model.center, i.visib_fract >= opts.min_visib))
                })
                .collect()
        })
        .collect()
}

/// The ground-truth centers of the scene being registered (`--gt-centers`).
#[derive(Default, Clone)]
struct OracleCenters(Arc<Mutex<Vec<Center>>>);

impl Focuser for OracleCenters {
    fn name(&self) -> &'static str {
        "ground truth"
    }

    fn focus(
        &self,
        _scene: &SceneData,
        _model: &PreparedModel,
        _: Deadline,
    ) -> Result<Vec<Center>, FocusError> {
        Ok(self.0.lock().expect("oracle lock").clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reference_code_criterion_is_far_looser_than_a_tenth_of_the_radius() {
        // A 30 mm cube: half-diagonal 26 mm, so the hit radius is sqrt(0.0026 m^2) = 51 mm,
        // twice the part's own radius, against 2.6 mm for 0.1 x radius.
        let r = reference_code_hit_radius(&Vector3::new(0.03, 0.03, 0.03));
        assert!((r - (0.1f64 * 0.03 * 3f64.sqrt() / 2.0).sqrt()).abs() < 1e-12);
        assert!((r - 0.051).abs() < 1e-3, "{r}");
    }
}
