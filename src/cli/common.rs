//! Options shared by the commands that register scenes.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::{Args, ValueEnum};
use focusreg::focus::proposal::ProposalParams;
use focusreg::learned::{FocusNetwork, MatchNetwork};
use focusreg::pipeline::{FocusMethod, MatchMethod, Method as StageMethod, Pipeline, RegisterOptions};

/// Which focusing and matching stages to run.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// Point-pair focusing and point-pair matching, no training needed.
    Geometric,
    /// Learned 3DFMNet focusing (shipped weights) and point-pair matching.
    Learned,
    /// Point-pair focusing and the learned dual-masking matching network.
    LearnedMatching,
    /// The full learned 3DFMNet: learned focusing and learned matching.
    LearnedFull,
    /// Point-pair focusing; point-pair matching on the points the network's instance mask keeps.
    Masked,
    /// Learned focusing; point-pair matching on the points the instance mask keeps.
    LearnedMasked,
    /// Learned focusing first, point-pair focusing on what it left; point-pair matching.
    Cascade,
    /// The best measured combination whose parts are available here (see BENCHMARKS.md).
    Auto,
}

/// The masks learned matching applies.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Masks {
    Both,
    /// Instance mask only (every model node kept).
    Instance,
    /// Overlap mask only (every crop node kept).
    Overlap,
    None,
}

impl Method {
    /// The stages asked for: the service's [`StageMethod`] of the same name, or for `auto` the
    /// best measured ones.
    fn stages(self) -> (FocusMethod, MatchMethod) {
        match self.stage_method() {
            Some(m) => m.stages(),
            None => (AUTO_FOCUS, AUTO_MATCH),
        }
    }

    /// The pipeline's method with this value's name; `None` for `auto`.
    fn stage_method(self) -> Option<StageMethod> {
        let value = self.to_possible_value()?;
        StageMethod::from_name(value.get_name())
    }
}

/// What `auto` runs when the networks are available: the combination with the best dev-set MF.
pub const AUTO_FOCUS: FocusMethod = focusreg::pipeline::AUTO_FOCUS;
pub const AUTO_MATCH: MatchMethod = focusreg::pipeline::AUTO_MATCH;

/// Registration options of the CLI.
#[derive(Args, Debug, Clone)]
pub struct RegisterArgs {
    #[arg(long, value_enum, default_value_t = Method::Auto)]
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
    /// Learned matching only: which of its two masks select superpoints (the paper's
    /// dual-masking ablation; `none` matches against every node of crop and model).
    #[arg(long, value_enum, default_value_t = Masks::Both)]
    pub match_masks: Masks,
    /// Folder of the shipped networks (`focus/` and `match/` inside it).
    #[arg(long, env = "FOCUSREG_MODELS_DIR", default_value = "models")]
    pub models_dir: PathBuf,
}

/// The pipeline a command runs, the stages its requests use, and the loaded networks (whose
/// model branches the command attaches to its prepared models).
pub struct Loaded {
    pub pipeline: Pipeline,
    pub focus: FocusMethod,
    pub matching: MatchMethod,
    pub focus_net: Option<Arc<FocusNetwork>>,
    pub match_net: Option<Arc<MatchNetwork>>,
}

impl Loaded {
    /// Attaches the model branches of the loaded networks to a prepared model.
    pub fn attach(&self, model: &mut focusreg::model::PreparedModel) -> anyhow::Result<()> {
        if let Some(net) = &self.focus_net {
            focusreg::learned::focuser::attach_model_features(model, net)?;
        }
        if let Some(net) = &self.match_net {
            focusreg::learned::matcher::attach_match_features(model, net)?;
        }
        Ok(())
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
    /// The pipeline for `--method`. A learned stage fails clearly without its network; `auto`
    /// falls back to the geometric stage (with a warning).
    pub fn pipeline(&self) -> anyhow::Result<Loaded> {
        let auto = self.method == Method::Auto;
        let (focus, matching) = self.method.stages();
        let (want_focus, want_match) = (focus.uses_network(), matching != MatchMethod::Geometric);
        let sessions = rayon::current_num_threads();
        let focus_net = load_net(want_focus, auto, self.models_dir.join("focus"), "focusing", |d| {
            FocusNetwork::load(d, sessions, 1)
        })?;
        let masks = self.match_masks;
        let match_net = load_net(want_match, auto, self.models_dir.join("match"), "matching", |d| {
            let mut net = MatchNetwork::load(d, sessions, 1)?;
            let m = &mut net.config.matching;
            m.use_instance_mask = matches!(masks, Masks::Both | Masks::Instance);
            m.use_overlap_mask = matches!(masks, Masks::Both | Masks::Overlap);
            Ok(net)
        })?;
        Ok(Loaded {
            pipeline: Pipeline::with_networks(focus_net.clone(), match_net.clone()),
            // A stage whose network `auto` could not load runs geometrically.
            focus: if focus_net.is_some() { focus } else { FocusMethod::Geometric },
            matching: if match_net.is_some() { matching } else { MatchMethod::Geometric },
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
    fn every_cli_method_but_auto_is_a_pipeline_method_of_the_same_name() {
        for m in Method::value_variants() {
            assert_eq!(m.stage_method().is_none(), *m == Method::Auto, "{m:?}");
        }
        assert_eq!(Method::value_variants().len(), StageMethod::ALL.len() + 1);
    }
}
