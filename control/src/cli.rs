//! The `harvester` command line.

use crate::config::Config;
use crate::sim;
use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(
    name = "harvester",
    version,
    about = "Fruit- and stalk-picking robot controller"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Cmd,
}

#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// Run a simulated harvest on the virtual crop row and score it against ground truth.
    Sim(SimArgs),
    /// Benchmarks on renders of the virtual row: localisation accuracy by method.
    Bench(crate::bench_cli::BenchArgs),
    /// Locate targets in one stereo pair from the detector's boxes, by a method of the papers.
    Locate(crate::locate_cli::LocateArgs),
    /// Talk to the arm controller on a serial port: status, home, move-joints, bench.
    Arm(crate::arm_cli::ArmArgs),
    /// Stereo calibration files: read, rectify, convert.
    Calibrate(crate::calibrate_cli::CalibrateArgs),
    /// GigE Vision cameras: list, grab.
    Camera(crate::camera_cli::CameraArgs),
    /// The dense disparity map of a rectified pair (semi-global matching).
    Disparity(crate::disparity_cli::DisparityArgs),
    /// Run a YOLO model exported to ONNX on one image: boxes and masks with class names.
    Detect(crate::detect_cli::DetectArgs),
    /// Probe-touch accuracy test: dX, dY, dZ, dE of converted camera points against touched points.
    ProbeTouch(crate::probe_cli::ProbeTouchArgs),
}

#[derive(clap::Args, Debug)]
pub struct SimArgs {
    /// Configuration file (TOML); default: the embedded default.toml.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// tomato | sugarcane | goji | camellia
    #[arg(long)]
    pub crop: Option<String>,
    /// Number of targets in the row.
    #[arg(long)]
    pub targets: Option<usize>,
    /// Seed of the row, the renderer's noise and everything random.
    #[arg(long)]
    pub seed: Option<u64>,
    /// The detector's ONNX model (default: the config's `[detect] model`, the shipped
    /// models/virtual_row.onnx).
    #[arg(long, conflicts_with = "no_detector")]
    pub model: Option<PathBuf>,
    /// Find the targets by colour regions alone, without a detector.
    #[arg(long)]
    pub no_detector: bool,
    /// Write the JSON report here.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Print the JSON report instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Runs a parsed command line; the error is one line for the user.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Cmd::Sim(args) => run_sim(args),
        Cmd::Bench(args) => crate::bench_cli::run(args),
        Cmd::Locate(args) => crate::locate_cli::run(args),
        Cmd::Arm(args) => crate::arm_cli::run(args),
        Cmd::Calibrate(args) => crate::calibrate_cli::run(args),
        Cmd::Camera(args) => crate::camera_cli::run(args),
        Cmd::Disparity(args) => crate::disparity_cli::run(args),
        Cmd::Detect(args) => crate::detect_cli::run(args),
        Cmd::ProbeTouch(args) => crate::probe_cli::run(args),
    }
}

fn run_sim(args: SimArgs) -> anyhow::Result<()> {
    let mut cfg = match &args.config {
        Some(path) => Config::load(path)?,
        None => Config::embedded(),
    };
    if let Some(c) = args.crop {
        cfg.sim.crop = c;
        cfg.source = format!("{} with --crop", cfg.source);
    }
    if let Some(n) = args.targets {
        cfg.sim.targets = n;
        cfg.source = format!("{} with --targets", cfg.source);
    }
    if let Some(s) = args.seed {
        cfg.sim.seed = s;
    }
    if let Some(m) = args.model {
        cfg.detect.model = Some(m);
    }
    if args.no_detector {
        cfg.detect.model = None;
    }
    cfg.validate()?;
    let report = sim::run(&cfg)?;
    let json = serde_json::to_string_pretty(&report)?;
    if let Some(path) = &args.report {
        std::fs::write(path, format!("{json}\n"))
            .map_err(|e| anyhow::anyhow!("{}: cannot write report: {e}", path.display()))?;
    }
    if args.json {
        println!("{json}");
    } else {
        print!("{}", report.table());
    }
    Ok(())
}
