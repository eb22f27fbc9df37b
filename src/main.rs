//! The `deepavo` command line. Each subcommand lives in `src/cli/<name>.rs` with its own
//! clap `Args` struct and a `run` function.

mod cli;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "deepavo",
    version,
    about = "DeepAVO monocular visual odometry on the GPU (wgpu / WGSL) or the CPU backend"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Per-frame latency of the pose network, PWC-Net, the flow front ends and the full
    /// pipeline, on the GPU or the CPU backend, with per-layer ms and GFLOP/s.
    Bench(cli::bench::BenchArgs),
    /// Render a synthetic sequence, run the pipeline on it with the shipped weights,
    /// evaluate it and write the trajectory plot and a flow colour image.
    Demo(cli::demo::DemoArgs),
    /// Print the GPU adapter the engine would use, its limits and optional features.
    Gpu(cli::gpu::GpuArgs),
    /// Dense optical flow between two frames (.flo, optional colour PNG and EPE).
    Flow(cli::flow::FlowArgs),
    /// Run the whole pipeline on a KITTI-layout sequence and write its trajectory.
    Run(cli::run::RunArgs),
    /// Export the training set of KITTI-layout sequences (pooled flow quadrants + targets).
    Features(cli::features::FeaturesArgs),
    /// Run the pose network on one flow field and print Δp (m) and Δφ (rad).
    Pose(cli::pose::PoseArgs),
    /// Inspect pose-network weight files.
    #[command(subcommand)]
    Weights(cli::pose::WeightsCommand),
    /// Evaluate pose files with the KITTI odometry metric (t_rel, r_rel), ATE and RPE.
    Eval(cli::eval::EvalArgs),
    /// Render synthetic KITTI-layout driving sequences with exact ground-truth poses and flow.
    Synth(cli::synth::SynthArgs),
}

fn main() {
    deepavo::cpu::retain_freed_memory();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Bench(args) => cli::bench::run(args),
        Command::Demo(args) => cli::demo::run(args),
        Command::Gpu(args) => cli::gpu::run(args),
        Command::Flow(args) => cli::flow::run(args),
        Command::Features(args) => cli::features::run(args),
        Command::Pose(args) => cli::pose::run(args),
        Command::Run(args) => cli::run::run(args),
        Command::Weights(cmd) => cli::pose::run_weights(cmd),
        Command::Eval(args) => cli::eval::run(args),
        Command::Synth(args) => cli::synth::run(args),
    };
    if let Err(e) = result {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}
