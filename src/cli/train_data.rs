//! `focusreg train-data`: turns simulated bench-layout sets (made with `synth --labels`) into
//! training samples for the focusing network, using the same scene preparation and input
//! builder as inference, so that training sees exactly what serving will.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Parser;
use nalgebra::Point3;

use focusreg::cloud::{ReadOptions, read_cloud, read_mesh};
use focusreg::dataset::BenchSet;
use focusreg::deadline::Deadline;
use focusreg::geometry::transform::{Pose, pose_from_row_major};
use focusreg::learned::dataset::{write_inputs, write_targets};
use focusreg::learned::focuser::{model_inputs, to_diameters};
use focusreg::learned::inputs::build;
use focusreg::learned::targets::{Truth, focus_targets};
use focusreg::learned::{FocusNetConfig, inputs::NetInputs};
use focusreg::model::{PrepareParams, PreparedModel};
use focusreg::scene::prepare_scene;

#[derive(Parser, Debug)]
pub struct Args {
    /// Bench-layout sets with labels.bin per scene (any number).
    #[arg(long = "set", required = true)]
    pub sets: Vec<PathBuf>,
    /// Output folder: one sample folder per scene.
    #[arg(long)]
    pub out: PathBuf,
    /// Pre-processing settings (default: the built-in ones the shipped network uses).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print the neighbour-count percentiles per level (to freeze the limits) and exit.
    #[arg(long)]
    pub calibrate: bool,
}

pub fn run(args: Args) -> Result<()> {
    let cfg: FocusNetConfig = match &args.config {
        Some(p) => {
            serde_json::from_slice(&std::fs::read(p)?).with_context(|| format!("reading {}", p.display()))?
        }
        None => FocusNetConfig::default(),
    };
    cfg.validate().map_err(anyhow::Error::msg)?;
    std::fs::create_dir_all(&args.out)?;
    let read = ReadOptions::default();
    let mut counts: Vec<Vec<usize>> = vec![Vec::new(); cfg.num_levels];
    let mut written = 0usize;
    let started = Instant::now();
    for set_dir in &args.sets {
        let set = BenchSet::open(set_dir)?;
        let mut models: BTreeMap<String, (PreparedModel, NetInputs, Vec<Pose>)> = BTreeMap::new();
        for entry in &set.scenes {
            let labels_path = entry.dir.join("labels.bin");
            if !labels_path.exists() {
                continue;
            }
            let dir = args.out.join(format!("{}__{}", set_name(set_dir), entry.name));
            if !args.calibrate && dir.join("meta.json").exists() {
                continue; // written by an earlier run: data is built incrementally
            }
            let gt = entry.read_gt()?;
            let (object, info) = set.model_for(&entry.name, &gt)?;
            if !models.contains_key(object) {
                let mesh = read_mesh(&set.model_path(info), &read)?;
                let model = PreparedModel::prepare(&mesh, &PrepareParams::default())
                    .with_context(|| format!("preparing {object}"))?;
                let inputs = model_inputs(&model, &cfg).context("empty model")?;
                let syms =
                    info.symmetries.iter().map(|s| pose_from_row_major(s)).collect::<Result<Vec<_>, _>>()?;
                let syms = if syms.is_empty() { vec![Pose::identity()] } else { syms };
                models.insert(object.to_string(), (model, inputs, syms));
            }
            let (model, model_inputs, syms) = &models[object];
            let scan = read_cloud(&entry.cloud_path(), &read)?;
            let labels = read_labels(&labels_path, scan.len())?;
            let scene = match prepare_scene(&scan, model, true, Deadline::NONE) {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("{}: skipped ({e})", entry.name);
                    continue;
                }
            };
            let scaled = to_diameters(&scene.fine.points, model.diameter);
            let Some(scene_inputs) = build(&scaled, &cfg, true) else { continue };
            if args.calibrate {
                for (l, level) in scene_inputs.levels.iter().enumerate() {
                    counts[l].extend(neighbor_counts(level.points.as_slice(), cfg.radius(l)));
                }
                if counts[0].len() > 200_000 {
                    break;
                }
                continue;
            }
            let instances = gt
                .instances
                .iter()
                .map(|i| Ok((i.id, pose_from_row_major(&i.pose)?)))
                .collect::<Result<Vec<_>, focusreg::geometry::transform::PoseError>>()?;
            let truth = Truth {
                scan: &scan.points,
                scan_labels: &labels,
                instances: &instances,
                symmetries: syms,
                center: model.center,
                diameter: model.diameter,
            };
            let targets = focus_targets(scene_inputs.nodes(), model_inputs.nodes(), &truth, &cfg);
            std::fs::create_dir_all(&dir)?;
            write_inputs(&dir, "scene", &scene_inputs)?;
            write_inputs(&dir, "model", model_inputs)?;
            write_targets(&dir, &targets, model_inputs.nodes().len())?;
            std::fs::write(
                dir.join("meta.json"),
                serde_json::to_vec_pretty(&serde_json::json!({
                    "scene": entry.name, "object": object, "diameter_m": model.diameter,
                    "scene_points": scene_inputs.levels.iter().map(|l| l.len()).collect::<Vec<_>>(),
                    "model_points": model_inputs.levels.iter().map(|l| l.len()).collect::<Vec<_>>(),
                }))?,
            )?;
            written += 1;
            if written.is_multiple_of(25) {
                eprintln!("{written} samples ({:.0} s)", started.elapsed().as_secs_f64());
            }
        }
    }
    if args.calibrate {
        for (l, c) in counts.iter_mut().enumerate() {
            c.sort_unstable();
            let q = |f: f64| c.get(((c.len().max(1) - 1) as f64 * f) as usize).copied().unwrap_or(0);
            println!(
                "level {l}: {} points, neighbours p50 {} p80 {} p95 {} max {}",
                c.len(),
                q(0.5),
                q(0.8),
                q(0.95),
                q(1.0)
            );
        }
        return Ok(());
    }
    println!("{written} samples in {}", args.out.display());
    Ok(())
}

fn neighbor_counts(points: &[Point3<f32>], radius: f32) -> Vec<usize> {
    let index = focusreg::geometry::kdtree::KdIndex::new(points);
    points.iter().map(|p| index.within(p, radius).len()).collect()
}

pub(crate) fn set_name(dir: &Path) -> String {
    dir.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "set".into())
}

pub(crate) fn read_labels(path: &Path, n: usize) -> Result<Vec<i16>> {
    let bytes = std::fs::read(path)?;
    anyhow::ensure!(bytes.len() == 2 * n, "{}: {} bytes for {n} points", path.display(), bytes.len());
    Ok(bytes.chunks_exact(2).map(|b| i16::from_le_bytes([b[0], b[1]])).collect())
}
