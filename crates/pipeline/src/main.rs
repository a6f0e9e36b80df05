//! `ssil`: the command line of ssil-rs.
//!
//! Every subcommand has `--help`, exits with status 1 and a one-line cause on bad input (a file
//! problem names the file, and the line where there is one), and logs with `RUST_LOG`.
//! This crate is the only place that prints, installs a tracing subscriber or uses `anyhow`.

// The scanner runs in the build script and the tests; the binary uses its types.
#[allow(dead_code)]
mod code_index;
mod compare_cmd;
mod drive_cmd;
mod fsio;
mod inspect_cmd;
mod label_cmd;
mod labels_csv;
mod odometry_cmd;
mod pipeline;
mod scene_odometry;
mod simulate_cmd;
mod source;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Self-supervised imitation learning for end-to-end driving: pseudo steering labels from LiDAR.
#[derive(Debug, Parser)]
#[command(name = "ssil", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Pseudo labels against a dataset's measured steering, and the fitted steering ratio.
    CompareSteering(compare_cmd::CompareArgs),
    /// A trained network (or the expert) drives a town's evaluation routes: RC, DS, infractions.
    Drive(drive_cmd::DriveArgs),
    /// What a reader makes of one file (LiDAR scan, image, bag), or a dataset's scenes and frames, as JSON.
    Inspect(inspect_cmd::InspectArgs),
    /// Pseudo steering labels (h2) from a pose file, or from a dataset scene (h1 odometry or its recorded poses).
    Label(label_cmd::LabelArgs),
    /// LiDAR odometry (h1): the pose of every sweep.
    Odometry(odometry_cmd::OdometryArgs),
    /// Accuracy of estimated poses against a reference (RPE per step, drift).
    OdometryEval(odometry_cmd::EvalArgs),
    /// Drive the expert through a synthetic town and record the runs as ROS 2 MCAP.
    Simulate(simulate_cmd::SimulateArgs),
    /// SIL vs SSIL end to end on the embedded synthetic world, with a report (cached, resumable).
    Pipeline(pipeline::PipelineArgs),
}

/// mimalloc instead of the system allocator: training allocates and frees tens of MB per
/// step (activations, candle's gradient buffers); glibc hands them back to the OS and refaults
/// them every step (measured: PilotNet training step 340 → 215 ms, ARCHITECTURE.md).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::CompareSteering(args) => compare_cmd::run(&args),
        Command::Drive(args) => drive_cmd::run(&args),
        Command::Inspect(args) => inspect_cmd::run(&args),
        Command::Label(args) => label_cmd::run(&args),
        Command::Odometry(args) => odometry_cmd::run(&args),
        Command::OdometryEval(args) => odometry_cmd::run_eval(&args),
        Command::Simulate(args) => simulate_cmd::run(&args),
        Command::Pipeline(args) => pipeline::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            #[allow(clippy::print_stderr)] // the binary's one place to report a failure
            {
                eprintln!("error: {e:#}");
            }
            ExitCode::FAILURE
        }
    }
}
