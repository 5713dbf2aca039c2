//! `focusreg train-match-data`: training samples for the matching network from labelled synth
//! sets. Each sample is one proposal crop around a ground-truth instance whose center is moved
//! by a random error like the one focusing makes, cut from the prepared scene exactly as the
//! pipeline cuts proposals, with the model's inputs and the instance / pose targets.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Parser;
use nalgebra::{Point3, Vector3};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::train_data::{read_labels, set_name};
use focusreg::cloud::{ReadOptions, read_cloud, read_mesh};
use focusreg::dataset::BenchSet;
use focusreg::deadline::Deadline;
use focusreg::focus::proposal::ProposalParams;
use focusreg::geometry::ball_query::ball_query;
use focusreg::geometry::kdtree::KdIndex;
use focusreg::geometry::transform::pose_from_row_major;
use focusreg::learned::FocusNetConfig;
use focusreg::learned::dataset::{write_match_side, write_match_targets};
use focusreg::learned::focuser::to_diameters;
use focusreg::learned::match_inputs::{MatchSide, crop_frame};
use focusreg::learned::match_targets::match_targets;
use focusreg::learned::match_views::{model_center, model_view_sides, nearest_view};
use focusreg::learned::npy::Array;
use focusreg::model::{PrepareParams, PreparedModel};
use focusreg::scene::prepare_scene;

#[derive(Parser, Debug)]
pub struct Args {
    /// Bench-layout sets with labels.bin per scene (any number).
    #[arg(long = "set", required = true)]
    pub sets: Vec<PathBuf>,
    /// Output folder: one sample folder per crop.
    #[arg(long)]
    pub out: PathBuf,
    /// Crops per scene (instances drawn at random among the visible enough ones).
    #[arg(long, default_value_t = 3)]
    pub per_scene: usize,
    /// Standard deviation of the center error per axis, in model diameters.
    #[arg(long, default_value_t = 0.05)]
    pub jitter: f64,
    /// Fewest fine-level crop points on the instance for it to be used.
    #[arg(long, default_value_t = 30)]
    pub min_points: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The model side of each crop is the one of this many views of the model
    /// (`learned::match_views`) nearest the crop's camera; 0: the whole model.
    #[arg(long, default_value_t = 0)]
    pub model_views: usize,
}

pub fn run(args: Args) -> Result<()> {
    let cfg = FocusNetConfig::default();
    let proposals = ProposalParams::default();
    std::fs::create_dir_all(&args.out)?;
    let read = ReadOptions::default();
    let started = Instant::now();
    let mut written = 0usize;
    let jitter = Normal::new(0.0, args.jitter.max(0.0)).context("jitter")?;
    for set_dir in &args.sets {
        let set = BenchSet::open(set_dir)?;
        let mut models: BTreeMap<String, (PreparedModel, MatchSide, Vec<Option<MatchSide>>)> =
            BTreeMap::new();
        for (scene_no, entry) in set.scenes.iter().enumerate() {
            let labels_path = entry.dir.join("labels.bin");
            if !labels_path.exists() {
                continue;
            }
            let prefix = format!("{}__{}", set_name(set_dir), entry.name);
            if args.out.join(format!("{prefix}__0")).join("meta.json").exists() {
                continue; // written by an earlier run: data is built incrementally
            }
            let gt = entry.read_gt()?;
            let (object, info) = set.model_for(&entry.name, &gt)?;
            if !models.contains_key(object) {
                let mesh = read_mesh(&set.model_path(info), &read)?;
                let model = PreparedModel::prepare(&mesh, &PrepareParams::default())
                    .with_context(|| format!("preparing {object}"))?;
                let side = MatchSide::build(&to_diameters(&model.samples.points, model.diameter), &cfg)
                    .context("empty model")?;
                let views = model_view_sides(&model, &cfg, args.model_views);
                models.insert(object.to_string(), (model, side, views));
            }
            let (model, whole_model, views) = &models[object];
            let scan = read_cloud(&entry.cloud_path(), &read)?;
            let labels = read_labels(&labels_path, scan.len())?;
            let Ok(scene) = prepare_scene(&scan, model, true, Deadline::NONE) else { continue };
            // Each fine point takes the label of its nearest scan point.
            let scan_index = KdIndex::new(&scan.points);
            let fine_labels: Vec<i16> = scene
                .fine
                .points
                .iter()
                .map(|p| scan_index.nearest(p).map_or(-1, |n| labels[n.index]))
                .collect();
            let mut rng = ChaCha8Rng::seed_from_u64(args.seed ^ (scene_no as u64).wrapping_mul(0x9e37_79b9));
            let mut instances = gt.instances.clone();
            instances.shuffle(&mut rng);
            let radius = proposals.radius_factor * model.radius;
            let mut k = 0usize;
            for inst in &instances {
                if k == args.per_scene {
                    break;
                }
                let pose = pose_from_row_major(&inst.pose)?;
                let error = Vector3::from_fn(|_, _| jitter.sample(&mut rng)).cap_magnitude(3.0 * args.jitter);
                let center: Point3<f64> = pose * model.center + error * model.diameter;
                let idx = ball_query(
                    &scene.fine.index,
                    &center.cast(),
                    radius as f32,
                    proposals.max_points,
                    rng.random(),
                );
                let on: Vec<bool> = idx.iter().map(|&i| fine_labels[i] as i64 == inst.id).collect();
                if on.iter().filter(|&&b| b).count() < args.min_points {
                    continue;
                }
                let pts: Vec<Point3<f32>> = idx.iter().map(|&i| scene.fine.points[i]).collect();
                let crop = crop_frame(&pts, &center, model.diameter);
                let Some(side) = MatchSide::build(&crop, &cfg) else { continue };
                let targets = match_targets(&crop, &on, &side, &pose, &center, model.diameter);
                // The camera sits at the scan's origin: its direction from the part, in the
                // model's frame, picks the view.
                let view = (!views.is_empty()).then(|| {
                    let toward = pose.rotation.inverse() * -(pose * model.center).coords;
                    nearest_view(views, &toward)
                });
                let model_side = match view {
                    Some(Some(k)) => views[k].as_ref().expect("a present view"),
                    Some(None) => continue, // no view shows enough of the part
                    None => whole_model,
                };
                let dir = args.out.join(format!("{prefix}__{k}"));
                std::fs::create_dir_all(&dir)?;
                write_match_side(&dir, "crop", &side)?;
                // The cloud the crop's inputs were built from: the parity test rebuilds them.
                Array::new(vec![crop.len(), 3], crop.iter().flat_map(|p| [p.x, p.y, p.z]).collect())
                    .write(&dir.join("crop_source.npy"))?;
                write_match_side(&dir, "model", model_side)?;
                write_match_targets(&dir, &targets)?;
                Array::new(vec![1, 3], model_center(model).to_vec()).write(&dir.join("model_center.npy"))?;
                std::fs::write(
                    dir.join("meta.json"),
                    serde_json::to_vec_pretty(&serde_json::json!({
                        "scene": entry.name, "object": object, "instance": inst.id,
                        "diameter_m": model.diameter, "jitter": error.as_slice(),
                        "crop_points": side.inputs.levels.iter().map(|l| l.len()).collect::<Vec<_>>(),
                        "model_points": model_side.inputs.levels.iter().map(|l| l.len()).collect::<Vec<_>>(),
                        "model_view": view.flatten(), "model_views": args.model_views,
                    }))?,
                )?;
                k += 1;
                written += 1;
                if written.is_multiple_of(100) {
                    eprintln!("{written} samples ({:.0} s)", started.elapsed().as_secs_f64());
                }
            }
        }
    }
    println!("{written} samples in {}", args.out.display());
    Ok(())
}
