//! The `harvester` command line: one file a subcommand, parsing and formatting only; the workflows
//! live in the library (the controller core: `config`, `runner`, `sequencer`, `planner`, `finder`,
//! `report`, `sim`; and the other crates).

pub mod arm;
pub mod arm_can;
pub mod bench;
pub mod calibrate;
pub mod camera;
pub mod detect;
pub mod disparity;
pub mod handeye;
pub mod locate;
pub mod probe;
pub mod recording;
pub mod replay;
pub mod run;
pub mod sim;

use clap::{Parser, Subcommand};
use std::path::Path;

/// Writes a run's JSON report to `file` if one is given, and prints it (`json`) or its table.
pub fn emit_report<R: serde::Serialize>(
    report: &R,
    table: impl FnOnce(&R) -> String,
    file: Option<&Path>,
    json: bool,
) -> anyhow::Result<()> {
    if let Some(path) = file {
        crate::report::write_atomic(path, report).map_err(anyhow::Error::msg)?;
    }
    if json {
        println!("{}", serde_json::to_string_pretty(report)?);
    } else {
        print!("{}", table(report));
    }
    Ok(())
}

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
    Sim(sim::SimArgs),
    /// Harvest on a robot cell: the camera, arm and tool of the config's [hardware] section.
    Run(run::RunArgs),
    /// Benchmarks on renders of the virtual row: localisation accuracy by method.
    Bench(crate::cli::bench::BenchArgs),
    /// Locate targets in one stereo pair from the detector's boxes, by a method of the papers.
    Locate(crate::cli::locate::LocateArgs),
    /// Talk to the arm controller on a serial port: status, home, move-joints, bench.
    Arm(crate::cli::arm::ArmArgs),
    /// Stereo calibration files: read, rectify, convert.
    Calibrate(crate::cli::calibrate::CalibrateArgs),
    /// GigE Vision cameras: list, grab.
    Camera(crate::cli::camera::CameraArgs),
    /// The dense disparity map of a rectified pair (semi-global matching).
    Disparity(crate::cli::disparity::DisparityArgs),
    /// Run a YOLO model exported to ONNX on one image: boxes and masks with class names.
    Detect(crate::cli::detect::DetectArgs),
    /// Probe-touch accuracy test: dX, dY, dZ, dE of converted camera points against touched points.
    ProbeTouch(crate::cli::probe::ProbeTouchArgs),
    /// Recordings (MCAP): check and repair one cut short, summarise a run.
    Recording(crate::cli::recording::RecordingArgs),
    /// Perception again on a recording's frames, compared with what the run found.
    Replay(crate::cli::replay::ReplayArgs),
}

/// Runs a parsed command line; the exit status, or the error as one line for the user.
pub fn run(cli: Cli) -> anyhow::Result<u8> {
    match cli.command {
        Cmd::Sim(args) => sim::run(args),
        Cmd::Run(args) => run::run(args),
        Cmd::Bench(args) => crate::cli::bench::run(args).map(|()| 0),
        Cmd::Locate(args) => crate::cli::locate::run(args).map(|()| 0),
        Cmd::Arm(args) => crate::cli::arm::run(args).map(|()| 0),
        Cmd::Calibrate(args) => crate::cli::calibrate::run(args).map(|()| 0),
        Cmd::Camera(args) => crate::cli::camera::run(args).map(|()| 0),
        Cmd::Disparity(args) => crate::cli::disparity::run(args).map(|()| 0),
        Cmd::Detect(args) => crate::cli::detect::run(args).map(|()| 0),
        Cmd::ProbeTouch(args) => crate::cli::probe::run(args).map(|()| 0),
        Cmd::Recording(args) => crate::cli::recording::run(args),
        Cmd::Replay(args) => crate::cli::replay::run(args).map(|()| 0),
    }
}
