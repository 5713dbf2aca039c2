//! Options shared by the commands that register scenes.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::{Args, ValueEnum};
use focusreg::focus::proposal::ProposalParams;
use focusreg::learned::FocusNetwork;
use focusreg::pipeline::{FocusMethod, Pipeline, RegisterOptions};

/// Which focusing and matching stages to run.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// Point-pair focusing and point-pair matching, no training needed.
    Geometric,
    /// Learned 3DFMNet focusing (shipped weights) and point-pair matching.
    Learned,
    /// The best measured combination whose parts are available here (see BENCHMARKS.md).
    Auto,
}

/// What `auto` runs when the network is available: the combination with the best dev-set MF.
pub const AUTO_FOCUS: FocusMethod = focusreg::pipeline::AUTO_FOCUS;

/// Registration options of the CLI.
#[derive(Args, Debug, Clone)]
pub struct RegisterArgs {
    #[arg(long, value_enum, default_value_t = Method::Geometric)]
    pub method: Method,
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
    /// Folder of the shipped networks (`focus/` inside it).
    #[arg(long, env = "FOCUSREG_MODELS_DIR", default_value = "models")]
    pub models_dir: PathBuf,
}

impl RegisterArgs {
    /// The pipeline for `--method` and the focusing stage requests should use. `learned` fails
    /// clearly without the network; `auto` falls back to geometric focusing (with a warning).
    pub fn pipeline(&self) -> anyhow::Result<(Pipeline, FocusMethod, Option<Arc<FocusNetwork>>)> {
        let wants_net = self.method == Method::Learned
            || (self.method == Method::Auto && AUTO_FOCUS == FocusMethod::Learned);
        if !wants_net {
            return Ok((Pipeline::geometric(), FocusMethod::Geometric, None));
        }
        let dir = self.models_dir.join("focus");
        match FocusNetwork::load(&dir, rayon::current_num_threads(), 1) {
            Ok(net) => {
                let net = Arc::new(net);
                Ok((Pipeline::with_learned(Arc::clone(&net)), FocusMethod::Learned, Some(net)))
            }
            Err(e) if self.method == Method::Auto => {
                eprintln!("warning: learned focusing unavailable ({e}); using geometric focusing");
                Ok((Pipeline::geometric(), FocusMethod::Geometric, None))
            }
            Err(e) => Err(e).with_context(|| format!("loading the focusing network from {}", dir.display())),
        }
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
