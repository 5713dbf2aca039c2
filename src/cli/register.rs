//! `focusreg register`: the poses of every instance of a CAD model (or of several) in one
//! scene file.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::Args as ClapArgs;
use focusreg::cloud::{PointCloud, ReadOptions, Shape, read_cloud, read_mesh};
use focusreg::model::{PrepareParams, PreparedModel};
use focusreg::pipeline::Method;
use focusreg::pipeline::overlay::write_overlay;
use focusreg::scene::Acquisition;
use focusreg::scene::frame::scale_warnings;
use focusreg::service::convert::units_by_name;
use focusreg::service::dispatcher::MAX_MODELS_PER_REQUEST;
use focusreg::service::registry::to_declared_units;

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// CAD model (STL, OBJ or PLY mesh). Repeat it to find several parts in one scene (at
    /// most 8); each instance then names its model (the file's stem) in `model_id`.
    #[arg(long, required = true)]
    model: Vec<PathBuf>,
    /// Units of the model files (`m`, `cm`, `mm` or `in`).
    #[arg(long, default_value = "m")]
    model_units: String,
    /// Scene cloud (PLY, PCD, XYZ, ...; camera frame, in `--units`).
    #[arg(long)]
    scene: PathBuf,
    /// Write the JSON result here instead of standard output.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also write the scene (grey) plus every placed instance (the model's samples moved by
    /// its pose, a colour each) as a binary PLY with colours, for MeshLab / CloudCompare.
    #[arg(long, value_name = "PLY")]
    overlay: Option<PathBuf>,
    /// `auto` (the best measured stages whose networks are here), `geometric` or `cascade`.
    #[arg(long, default_value = "auto", value_parser = super::common::product_method)]
    method: Method,
    #[command(flatten)]
    opts: super::common::RegisterArgs,
    #[command(flatten)]
    frame: super::common::FrameArgs,
    #[command(flatten)]
    encoding: super::common::SceneArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let read = ReadOptions::default();
    let (frame, order) = args.frame.frame()?;
    let model_units = units_by_name(&args.model_units)?;
    anyhow::ensure!(
        args.model.len() <= MAX_MODELS_PER_REQUEST,
        "{} models: at most {MAX_MODELS_PER_REQUEST} per registration",
        args.model.len()
    );
    let mut models = Vec::with_capacity(args.model.len());
    for path in &args.model {
        let mesh = read_mesh(path, &read).with_context(|| format!("reading model {}", path.display()))?;
        let Shape::Mesh(mesh) = to_declared_units(Shape::Mesh(mesh), model_units)? else {
            unreachable!("units keep the kind of shape")
        };
        let model = PreparedModel::prepare(&mesh, &PrepareParams::default())
            .with_context(|| format!("preparing model {}", path.display()))?
            .find_symmetries(&mesh);
        models.push(Arc::new(model));
    }
    let (sent, acquisition) = if args.encoding.is_file() {
        let cloud = read_cloud(&args.scene, &read)
            .with_context(|| format!("reading scene {}", args.scene.display()))?;
        (cloud, Acquisition::Unknown)
    } else {
        args.encoding.read_depth(&args.scene, frame.units)?
    };
    let framed = frame.scene_in(sent);
    anyhow::ensure!(
        !framed.cloud.is_empty(),
        "no scene point lies inside the roi ({} outside)",
        framed.outside_roi
    );
    for model in &models {
        for w in scale_warnings(&framed.cloud, model.diameter, frame.units) {
            eprintln!("warning: {w}");
        }
    }
    let scan = framed.cloud;
    let loaded = args.opts.pipeline(args.method, super::common::Masks::Both)?;
    for model in &models {
        loaded.attach(model)?;
    }
    let options = loaded.options(&args.opts);
    let mut result = loaded.pipeline.register_models(&scan, acquisition, &models, &options)?;
    let symmetries: Vec<&[focusreg::geometry::Pose]> = models.iter().map(|m| &m.symmetries[..]).collect();
    result.place_in(&frame, order, &symmetries);
    if let Some(p) = &args.overlay {
        // Drawn as the JSON says: the returned poses, the scene and the models in the client's
        // frame and units.
        let samples: Vec<PointCloud> = models
            .iter()
            .map(|m| {
                let mut s = m.samples.clone();
                focusreg::cloud::scale_cloud(&mut s, (1.0 / frame.units.metres()) as f32);
                s
            })
            .collect();
        let placed: Vec<_> = result.instances.iter().map(|i| (&samples[i.model], i.pose)).collect();
        let file = std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?;
        write_overlay(file, &frame.cloud_out(&scan), &placed)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    let mut file = result.to_prediction_file();
    if models.len() > 1 {
        let names: Vec<String> = args
            .model
            .iter()
            .map(|p| p.file_stem().unwrap_or_default().to_string_lossy().into_owned())
            .collect();
        for (pred, inst) in file.instances.iter_mut().zip(&result.instances) {
            pred.extra.insert("model_id".into(), names[inst.model].clone().into());
        }
    }
    file.extra.insert("frame".into(), frame.name().into());
    file.extra.insert("units".into(), frame.units.name().into());
    let json = serde_json::to_string_pretty(&file)?;
    match args.out {
        Some(p) => std::fs::write(&p, json + "\n").with_context(|| format!("writing {}", p.display()))?,
        None => println!("{json}"),
    }
    Ok(())
}
