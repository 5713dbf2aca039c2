//! `focusreg register`: the poses of every instance of a CAD model in one scene file.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args as ClapArgs;
use focusreg::cloud::{ReadOptions, read_cloud, read_mesh};
use focusreg::model::{PrepareParams, PreparedModel};
use focusreg::pipeline::Method;
use focusreg::pipeline::overlay::write_overlay;

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// CAD model (STL, OBJ or PLY mesh, metres).
    #[arg(long)]
    model: PathBuf,
    /// Scene cloud (PLY, PCD, XYZ, ...; camera frame, metres).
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
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let read = ReadOptions::default();
    let mesh =
        read_mesh(&args.model, &read).with_context(|| format!("reading model {}", args.model.display()))?;
    let model = PreparedModel::prepare(&mesh, &PrepareParams::default()).context("preparing the model")?;
    let scan =
        read_cloud(&args.scene, &read).with_context(|| format!("reading scene {}", args.scene.display()))?;
    let loaded = args.opts.pipeline(args.method, super::common::Masks::Both)?;
    let model = std::sync::Arc::new(model);
    loaded.attach(&model)?;
    let options = loaded.options(&args.opts);
    let result = loaded.pipeline.register(&scan, &model, &options)?;
    if let Some(p) = &args.overlay {
        let poses: Vec<_> = result.instances.iter().map(|i| i.pose).collect();
        let file = std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?;
        write_overlay(file, &scan, &model.samples, &poses)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    let json = serde_json::to_string_pretty(&result.to_prediction_file())?;
    match args.out {
        Some(p) => std::fs::write(&p, json + "\n").with_context(|| format!("writing {}", p.display()))?,
        None => println!("{json}"),
    }
    Ok(())
}
