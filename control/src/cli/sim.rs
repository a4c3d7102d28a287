//! `harvester sim`: a simulated harvest on the virtual row, scored against ground truth.

use crate::config::Config;
use crate::report::Report;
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
}

pub fn run(args: SimArgs) -> anyhow::Result<()> {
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
    let report = crate::sim::run(&cfg)?;
    super::emit_report(&report, Report::table, args.report.as_deref(), args.json)
}
