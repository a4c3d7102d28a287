//! `harvester run`: the harvest on a robot cell, as `[hardware]` of the configuration names it.

use crate::config::Config;
use crate::field::{self, FieldOptions};
use crate::report::RunReport;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct RunArgs {
    /// Configuration file (TOML) with a [hardware] section: control/examples/cell.toml for the
    /// emulated cell (`firmware_stub cell`), control/examples/field.toml for a real one.
    #[arg(long)]
    pub config: PathBuf,
    /// tomato | sugarcane | goji | camellia (default: the config's [run] crop).
    #[arg(long)]
    pub crop: Option<String>,
    /// ISO 10218-1's reduced speed: 250 mm/s at the TCP (a person may be near).
    #[arg(long)]
    pub reduced_speed: bool,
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
    /// Surveyed true centres of the targets (JSON: crop, targets with id, centre_base_mm and
    /// radius_mm; `firmware_stub cell --truth` writes one): drawn on /targets in another colour
    /// and scored in the report.
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
}

/// The exit status: 0, or 128 + the signal that stopped the run (130 for SIGINT, 143 for SIGTERM).
pub fn run(args: RunArgs) -> anyhow::Result<u8> {
    let cfg = Config::load(&args.config)?;
    let opts = FieldOptions {
        crop: args.crop,
        reduced_speed: args.reduced_speed,
        record: super::sim::destination(args.record, args.no_record),
        report: args.report.clone(),
        view: super::sim::view(args.view, args.view_bind),
        truth: args.truth,
    };
    let run = field::run(&cfg, &opts)?;
    super::emit_report(
        &run.report,
        RunReport::table,
        args.report.as_deref(),
        args.json,
    )?;
    Ok(run.signal.map_or(0, |s| 128 + u8::try_from(s).unwrap_or(0)))
}
