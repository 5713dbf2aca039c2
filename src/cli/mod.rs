//! Subcommands of the `focusreg` binary. Each file holds one subcommand's arguments and its
//! `run`; they are thin: the work happens in the library.

mod bench;
mod bench_kernels;
mod client;
mod common;
mod eval;
mod load;
mod load_plot;
mod register;
mod serve;
mod synth;
mod train_data;
mod train_match_data;

use clap::{Parser, Subcommand};
use tracing_subscriber::EnvFilter;

#[derive(Parser)]
#[command(name = "focusreg", version, about = "Multi-instance point cloud registration (focus-and-match)")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the registration service (gRPC + HTTP) with its model registry.
    Serve(focusreg::service::config::ServeConfig),
    /// Upload models to / register scenes with a running server (gRPC).
    Client(client::Args),
    /// Bounded gRPC load against a running server: closed-loop sweep or open-loop rate.
    Load(load::Args),
    /// Plot `focusreg load` CSVs (throughput and p50 / p99 latency against concurrency) as a PNG.
    LoadPlot(load_plot::Args),
    /// Register a CAD model in one scene and print every instance's pose as JSON.
    Register(register::Args),
    /// Register every scene of a bench set, write predictions, report times and scores.
    Bench(bench::Args),
    /// Time the geometry kernels (k-d tree, voxel grid, normals, DBSCAN, ...) on 100k / 1M points.
    BenchKernels(bench_kernels::Args),
    /// Score prediction files against a bench set's ground truth (MR / MP / MF), as evaluate.py.
    Eval(eval::Args),
    /// Simulate bin-picking scenes of one object in the bench layout (scene.ply + gt.json).
    Synth(synth::Args),
    /// Turn labelled synth sets into focusing-network training samples (train/ reads them).
    TrainData(train_data::Args),
    /// Turn labelled synth sets into matching-network training samples (one crop per instance).
    TrainMatchData(train_match_data::Args),
}

/// Logs go to standard error, as text or (for `serve --log-json`) JSON lines; `RUST_LOG`
/// selects levels (default info).
fn init_logging(json: bool) {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info,ort=warn"));
    let builder = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr);
    if json {
        builder.json().init();
    } else {
        builder.init();
    }
}

pub fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    init_logging(matches!(&cli.command, Command::Serve(c) if c.log_json));
    let result = match cli.command {
        Command::Serve(cfg) => serve::run(cfg),
        Command::Client(a) => client::run(a),
        Command::Load(a) => load::run(a),
        Command::LoadPlot(a) => load_plot::run(a),
        Command::Register(a) => register::run(a),
        Command::Bench(a) => bench::run(a),
        Command::BenchKernels(a) => bench_kernels::run(a),
        Command::Eval(args) => eval::run(args),
        Command::Synth(args) => synth::run(args),
        Command::TrainData(args) => train_data::run(args),
        Command::TrainMatchData(args) => train_match_data::run(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
