//! Options shared by the commands that register scenes.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::{Args, ValueEnum};
use focusreg::cloud::{NonFinite, PointCloud, Units};
use focusreg::focus::proposal::ProposalParams;
use focusreg::learned::{FocusNetwork, MatchNetwork};
use focusreg::pipeline::{Loaded as Networks, Method, Pipeline, RegisterOptions, Resolved, resolve};
use focusreg::scene::frame::{OutputFrame, PickOrder};
use focusreg::service::convert::{
    DepthParts, frame_from_parts, numbers_by_name, scene_by_encoding, sort_by_name,
};

/// The masks learned matching applies (`focusreg bench --match-masks`, the paper's
/// dual-masking ablation).
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Masks {
    Both,
    /// Instance mask only (every model node kept).
    Instance,
    /// Overlap mask only (every crop node kept).
    Overlap,
    None,
}

/// `--method` of `focusreg register`: the product's methods only (the research ones are
/// `focusreg bench`'s).
pub fn product_method(s: &str) -> Result<Method, String> {
    match s.parse::<Method>() {
        Ok(m) if m.is_product() => Ok(m),
        Ok(m) => Err(format!("{m} is a research configuration, run by `focusreg bench --method {m}` only")),
        Err(e) => Err(e.to_string()),
    }
}

/// Where the scene's numbers live and where the poses go: the same options as the service's
/// `units`, `camera_pose`, `roi` and `sort`.
#[derive(Args, Debug, Clone)]
pub struct FrameArgs {
    /// Units of the scene file's coordinates, of `--camera-pose`'s translation and of
    /// `--roi` (`m`, `cm`, `mm` or `in`); poses and centers come back in them.
    #[arg(long, default_value = "m")]
    pub units: String,
    /// Camera -> robot base, 16 comma-separated numbers, row-major: poses are then given in
    /// the base frame.
    #[arg(long, allow_hyphen_values = true)]
    pub camera_pose: Option<String>,
    /// Region of interest in the output frame: `xmin,ymin,zmin,xmax,ymax,zmax`, in `--units`.
    #[arg(long, allow_hyphen_values = true)]
    pub roi: Option<String>,
    /// `confidence` (the default) or `height` (the part on top first).
    #[arg(long, default_value = "confidence")]
    pub sort: String,
}

impl FrameArgs {
    /// The frame and the order, checked as the service checks them.
    pub fn frame(&self) -> anyhow::Result<(OutputFrame, PickOrder)> {
        let numbers = |what: &str, v: &Option<String>| numbers_by_name(what, v.as_deref().unwrap_or(""));
        let frame = frame_from_parts(
            &self.units,
            &numbers("camera_pose", &self.camera_pose)?,
            &numbers("roi", &self.roi)?,
        )?;
        Ok((frame, sort_by_name(&self.sort)?))
    }
}

/// How the scene file is encoded: a point cloud file, or a depth image with its camera.
#[derive(Args, Debug, Clone)]
pub struct SceneArgs {
    /// `file` (PLY / PCD / XYZ), `depth-png` (16-bit grey PNG of depth counts) or `depth-f32`
    /// (raw little-endian float32 depths, with `--width` and `--height`).
    #[arg(long, default_value = "file")]
    pub encoding: String,
    /// Depth images: `fx,fy,cx,cy` in pixels.
    #[arg(long)]
    pub intrinsics: Option<String>,
    /// Depth images: metres per count (default 0.001, millimetre counts).
    #[arg(long)]
    pub depth_scale: Option<f64>,
    /// `depth-f32`: the image's width and height in pixels.
    #[arg(long)]
    pub width: Option<u32>,
    #[arg(long)]
    pub height: Option<u32>,
}

impl SceneArgs {
    pub fn depth(&self) -> anyhow::Result<DepthParts> {
        Ok(DepthParts {
            intrinsics: numbers_by_name("intrinsics", self.intrinsics.as_deref().unwrap_or(""))?,
            depth_scale_m: self.depth_scale.unwrap_or(0.0),
            width: self.width.unwrap_or(0),
            height: self.height.unwrap_or(0),
        })
    }

    pub fn is_file(&self) -> bool {
        self.encoding == "file"
    }

    /// A depth image as points in `units` (files are read by path, format from the name).
    pub fn read_depth(
        &self,
        path: &std::path::Path,
        units: Units,
    ) -> anyhow::Result<(PointCloud, focusreg::scene::Acquisition)> {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let input = scene_by_encoding(Some(&self.encoding), bytes.into(), &self.depth()?, units)?;
        let decoded = input.decode(usize::MAX, NonFinite::Drop)?;
        Ok((decoded.cloud, decoded.acquisition))
    }
}

/// Registration options of the CLI.
#[derive(Args, Debug, Clone)]
pub struct RegisterArgs {
    /// Most instances returned.
    #[arg(long, default_value_t = RegisterOptions::default().max_instances)]
    pub max_instances: usize,
    /// Instances below this confidence are dropped.
    #[arg(long, default_value_t = RegisterOptions::default().min_confidence)]
    pub min_confidence: f64,
    /// Keep the large support planes (bin floor, walls) instead of removing them.
    #[arg(long)]
    pub keep_planes: bool,
    /// Focus-and-match rounds (later rounds work on the points not yet explained).
    #[arg(long, default_value_t = RegisterOptions::default().rounds)]
    pub rounds: usize,
    /// Proposal ball radius in model radii.
    #[arg(long, default_value_t = ProposalParams::default().radius_factor)]
    pub proposal_radius: f64,
    /// Folder of the shipped networks (`focus/` and `match/` inside it); default: `models/`
    /// here, beside the executable, or in the checkout it was built in.
    #[arg(long, env = "FOCUSREG_MODELS_DIR")]
    pub models_dir: Option<PathBuf>,
}

/// The pipeline a command runs, what its requests resolved to, and the loaded networks (whose
/// model branches the command attaches to its prepared models).
pub struct Loaded {
    pub pipeline: Pipeline,
    pub resolved: Resolved,
    pub focus_net: Option<Arc<FocusNetwork>>,
    pub match_net: Option<Arc<MatchNetwork>>,
}

impl Loaded {
    /// Computes the loaded networks' model branches of a prepared model now (they are
    /// cached by the networks), so that the first scene's time does not include them.
    pub fn attach(&self, model: &focusreg::model::PreparedModel) -> anyhow::Result<()> {
        if let Some(net) = &self.focus_net {
            net.features_of(model)?;
        }
        if let Some(net) = &self.match_net {
            net.features_of(model)?;
        }
        Ok(())
    }

    /// Request options with the resolved stages.
    pub fn options(&self, args: &RegisterArgs) -> RegisterOptions {
        let s = self.resolved.stages;
        RegisterOptions { focus: s.focus, matching: s.matching, ..args.options() }
    }
}

/// Loads one network: `None` when not wanted; with `auto` a missing one is a warning.
fn load_net<T>(
    wanted: bool,
    auto: bool,
    dir: PathBuf,
    what: &str,
    load: impl FnOnce(&std::path::Path) -> Result<T, focusreg::learned::LearnedError>,
) -> anyhow::Result<Option<Arc<T>>> {
    if !wanted {
        return Ok(None);
    }
    match load(&dir) {
        Ok(net) => Ok(Some(Arc::new(net))),
        Err(e) if auto => {
            eprintln!("warning: learned {what} unavailable ({e}); using the geometric stage");
            Ok(None)
        }
        Err(e) => Err(e).with_context(|| format!("loading the {what} network from {}", dir.display())),
    }
}

impl RegisterArgs {
    /// The pipeline for `method`, loading the networks it can use. An explicit learned method
    /// fails clearly without its network; `auto` resolves to what loaded (with a warning).
    pub fn pipeline(&self, method: Method, masks: Masks) -> anyhow::Result<Loaded> {
        let auto = method == Method::Auto;
        // What the best method auto could resolve to needs; explicit methods need their own.
        let wanted = if auto {
            resolve(Method::Auto, Networks { focus: true, matching: true })?.method.needs()
        } else {
            method.needs()
        };
        let sessions = rayon::current_num_threads();
        let models_dir =
            self.models_dir.clone().unwrap_or_else(focusreg::learned::runtime::default_models_dir);
        // One request at a time here, and the focusing network is the one stage that runs on one
        // thread while the others wait: its session gets every core (the whole network 0.78x on
        // dev, BENCHMARKS 26). The service keeps one thread per session, its parallelism coming
        // from concurrent requests.
        let focus_net = load_net(wanted.focus, auto, models_dir.join("focus"), "focusing", |d| {
            FocusNetwork::load(d, 1, sessions)
        })?;
        let match_net = load_net(wanted.matching, auto, models_dir.join("match"), "matching", |d| {
            let mut net = MatchNetwork::load(d, sessions, 1)?;
            let m = &mut net.config.matching;
            m.use_instance_mask = matches!(masks, Masks::Both | Masks::Instance);
            m.use_overlap_mask = matches!(masks, Masks::Both | Masks::Overlap);
            Ok(net)
        })?;
        let resolved =
            resolve(method, Networks { focus: focus_net.is_some(), matching: match_net.is_some() })?;
        Ok(Loaded {
            pipeline: Pipeline::with_networks(focus_net.clone(), match_net.clone()),
            resolved,
            focus_net,
            match_net,
        })
    }

    pub fn options(&self) -> RegisterOptions {
        RegisterOptions {
            max_instances: self.max_instances,
            min_confidence: self.min_confidence,
            remove_planes: !self.keep_planes,
            proposals: ProposalParams { radius_factor: self.proposal_radius, ..ProposalParams::default() },
            rounds: self.rounds,
            ..RegisterOptions::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn register_takes_the_product_methods_only() {
        for m in Method::ALL {
            assert_eq!(product_method(m.name()).is_ok(), m.is_product(), "{m}");
        }
        assert!(product_method("learned-full").unwrap_err().contains("focusreg bench"));
        assert!(product_method("neural").is_err());
    }
}
