//! `focusreg eval`: scores prediction files against a bench set's ground truth.

use std::path::PathBuf;

use anyhow::Context;

use focusreg::dataset::BenchSet;
use focusreg::eval::{self as ev, EvalOptions, Summation};

/// Score predictions (PRED/<scene>.json) against a bench set: MR, MP, MF per object and overall,
/// as the bench's evaluate.py does.
#[derive(clap::Args)]
pub struct Args {
    /// Bench set folder (models/models.json, scenes/<scene>/gt.json).
    #[arg(long)]
    set: PathBuf,
    /// Folder of prediction files, one <scene>.json per scene.
    #[arg(long)]
    pred: PathBuf,
    /// Also write the scores (per scene, per object, overall) to this JSON file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Instances with a smaller visib_fract are ignored.
    #[arg(long, default_value_t = 0.25)]
    min_visib: f64,
    /// Largest rotation error of a hit, degrees.
    #[arg(long, default_value_t = 15.0)]
    rre: f64,
    /// Largest translation error of a hit, in voxel sizes.
    #[arg(long, default_value_t = 4.0)]
    rte_voxels: f64,
    /// Float summation to agree with evaluate.py run by: python <= 3.11 (sequential) or >= 3.12
    /// (compensated). Only the last bits differ.
    #[arg(long, value_enum, default_value_t = SumArg::Sequential)]
    summation: SumArg,
    /// Also write every scored prediction's verification features and outcome here, one JSON
    /// object per line (what `train/fit_confidence.py` fits the confidence on).
    #[arg(long)]
    features_out: Option<PathBuf>,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum SumArg {
    Sequential,
    Compensated,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    // Errors are flattened into one message: their Display already names the file and the cause.
    let set = BenchSet::open(&args.set)
        .map_err(|e| anyhow::anyhow!("opening bench set {}: {e}", args.set.display()))?;
    let opts = EvalOptions {
        min_visib: args.min_visib,
        rre_max_deg: args.rre,
        rte_voxels: args.rte_voxels,
        summation: match args.summation {
            SumArg::Sequential => Summation::Sequential,
            SumArg::Compensated => Summation::Compensated,
        },
    };
    let report = ev::evaluate_set(&set, &args.pred, &opts).map_err(|e| anyhow::anyhow!("evaluating: {e}"))?;
    print!("{report}");
    if let Some(path) = &args.json {
        report.write_json(path).map_err(|e| anyhow::anyhow!("writing the report: {e}"))?;
    }
    if let Some(path) = &args.features_out {
        write_features(path, &args.pred, &report)?;
    }
    Ok(())
}

/// One line per counted prediction: scene, confidence, outcome and its `evidence` features.
pub fn write_features(
    path: &std::path::Path,
    pred_dir: &std::path::Path,
    report: &ev::EvalReport,
) -> anyhow::Result<()> {
    use std::io::Write as _;
    let mut out = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
    );
    for r in &report.scenes {
        let Ok(file) = ev::PredictionFile::read(&ev::PredictionFile::path_for(pred_dir, &r.scene)) else {
            continue;
        };
        for j in &r.score.outcomes {
            let evidence = file.instances.get(j.prediction).and_then(|p| p.extra.get("evidence"));
            let line = serde_json::json!({
                "scene": r.scene,
                "object": r.object,
                "confidence": j.confidence,
                "outcome": format!("{:?}", j.outcome).to_lowercase(),
                "evidence": evidence,
            });
            writeln!(out, "{line}")?;
        }
    }
    out.flush()?;
    Ok(())
}
