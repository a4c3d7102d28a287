//! `harvester sim`: a simulated harvest on the virtual row, scored against ground truth.

use crate::config::Config;
use crate::recording::Destination;
use crate::report::Report;
use crate::sim::{SimArm, SimOptions};
use firmware_stub::can_drives::Faults;
use std::path::PathBuf;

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
    /// nominal | shifted: the row of today, or shapes, colours, light and camera beyond it
    /// (default: the config's `[sim] domain`).
    #[arg(long, value_enum)]
    pub domain: Option<firmware_stub::world::Domain>,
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
    /// Record the run to this MCAP file (default: runs/<UTC timestamp>-<crop>.mcap).
    #[arg(long, value_name = "FILE", conflicts_with = "no_record")]
    pub record: Option<PathBuf>,
    /// Do not record the run.
    #[arg(long)]
    pub no_record: bool,
    /// Serve the recording live to Foxglove (WebSocket, foxglove.sdk.v1) on 127.0.0.1:8765.
    #[arg(long, conflicts_with = "no_record")]
    pub view: bool,
    /// Serve the live view on this address instead (implies --view; port 0: one the OS picks,
    /// printed on stderr); beyond loopback, a warning.
    #[arg(long, value_name = "ADDR", conflicts_with = "no_record")]
    pub view_bind: Option<std::net::SocketAddr>,
    /// The arm: `serial` (the controller firmware over our serial protocol) or `can` (six CiA 402
    /// drives over CANopen on an slcan line).
    #[arg(long, value_enum, default_value = "serial")]
    pub arm: ArmKind,
    /// With `--arm can`: drive NODE falls silent from S simulated seconds on (NODE[@S]).
    #[arg(long, value_parser = firmware_stub::can_drives::parse_silent)]
    pub silent_node: Vec<(u8, f64)>,
    /// With `--arm can`: a drive fault with EMCY code CODE at S simulated seconds (S:NODE:CODE).
    #[arg(long, value_parser = firmware_stub::can_drives::parse_fault)]
    pub fault_at: Vec<(f64, u8, u16)>,
}

/// The live view's address of `--view` / `--view-bind ADDR`.
pub fn view(view: bool, bind: Option<std::net::SocketAddr>) -> Option<std::net::SocketAddr> {
    bind.or(view.then_some(crate::recording::view::DEFAULT_BIND))
}

/// `--arm`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ArmKind {
    Serial,
    Can,
}

/// The recording's destination of `--record FILE` / `--no-record`.
pub fn destination(record: Option<PathBuf>, no_record: bool) -> Destination {
    match (record, no_record) {
        (_, true) => Destination::Off,
        (Some(f), false) => Destination::File(f),
        (None, false) => Destination::Default,
    }
}

/// Exit status of a run that ended because the arm stopped by itself (a CAN drive's fault or lost
/// heartbeat, named in the report's `arm_link.stop_reason`): the report is written all the same.
pub const ARM_STOPPED: u8 = 3;

/// Runs the simulation; the exit status (0, or [`ARM_STOPPED`]).
pub fn run(args: SimArgs) -> anyhow::Result<u8> {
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
    if let Some(d) = args.domain {
        cfg.sim.domain = d;
    }
    if let Some(m) = args.model {
        cfg.detect.model = Some(m);
    }
    if args.no_detector {
        cfg.detect.model = None;
    }
    cfg.validate()?;
    let arm = match args.arm {
        ArmKind::Serial => {
            if !(args.silent_node.is_empty() && args.fault_at.is_empty()) {
                anyhow::bail!(
                    "--silent-node and --fault-at are faults of the CAN drives: add --arm can"
                );
            }
            SimArm::Serial
        }
        ArmKind::Can => SimArm::Can(Faults {
            fault_at: args.fault_at.clone(),
            silent: args.silent_node.clone(),
            bus_off_at: None,
        }),
    };
    let opts = SimOptions {
        arm,
        record: destination(args.record, args.no_record),
        report: args.report.clone(),
        view: view(args.view, args.view_bind),
    };
    let run = crate::sim::run(&cfg, &opts)?;
    super::emit_report(
        &run.report,
        Report::table,
        args.report.as_deref(),
        args.json,
    )?;
    if let Some(w) = run.recording {
        eprintln!(
            "recorded {} ({} messages, {:.1} MB)",
            w.path.display(),
            w.messages,
            w.bytes as f64 / 1e6
        );
    }
    if let Some(why) = &run.report.arm_link.stop_reason {
        eprintln!("the arm stopped: {why}");
        return Ok(ARM_STOPPED);
    }
    Ok(0)
}
