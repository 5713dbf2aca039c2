//! Options shared by the commands that register scenes.

use clap::{Args, ValueEnum};
use focusreg::focus::proposal::ProposalParams;
use focusreg::pipeline::{Pipeline, RegisterOptions};

/// Which focusing and matching stages to run.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// Point-pair focusing and point-pair matching, no training needed.
    Geometric,
}

impl Method {
    pub fn pipeline(self) -> Pipeline {
        match self {
            Method::Geometric => Pipeline::geometric(),
        }
    }
}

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
}

impl RegisterArgs {
    pub fn options(&self) -> RegisterOptions {
        RegisterOptions {
            max_instances: self.max_instances,
            min_confidence: self.min_confidence,
            remove_planes: !self.keep_planes,
            proposals: ProposalParams { radius_factor: self.proposal_radius, ..ProposalParams::default() },
            rounds: self.rounds,
        }
    }
}
