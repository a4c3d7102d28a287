//! `firmware_stub can-drives`: CiA 402 servo drives on one emulated CAN bus, reached through slcan
//! adapters on pseudo-terminals, as six drives and a CANable would be.
//!
//! Every `--slcan LINK` is one adapter on the same bus (a pty, with LINK pointing at it; printed as
//! `slcan: /dev/pts/N -> LINK`): a frame one host sends reaches the drives and every other adapter,
//! so two hosts can share the bus (the test of our master against python's `LocalNode` uses this with
//! `--nodes none`). Each drive ([`drive::Drive`]) has the object dictionary of the EDS (`--eds`,
//! the shipped `drivers/eds/harvester_cia402_drive.eds` by default). The process serves until killed.
//!
//! Faults on demand: `--fault-at S:NODE:CODE` latches a drive fault with that EMCY code,
//! `--silent-node NODE[@S]` silences a drive (from the start, or from S seconds on), `--corrupt RATE`
//! garbles outgoing slcan lines, `--bus-off-at S` puts every adapter's controller bus-off.

pub mod adapter;
pub mod drive;

use adapter::Adapter;
use anyhow::{Context, bail};
use drive::Drive;
use drivers::canopen::{NodeId, eds, parse_nodes};
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// The EDS shipped with the drivers crate.
pub const DEFAULT_EDS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../drivers/eds/harvester_cia402_drive.eds"
);

/// Options of `firmware_stub can-drives`.
#[derive(clap::Args, Debug, Clone)]
pub struct CanDrivesArgs {
    /// An slcan adapter on a new pty, with a symbolic link at this path (repeatable: every adapter
    /// is on the same bus).
    #[arg(long, required = true)]
    pub slcan: Vec<PathBuf>,
    /// Node ids of the drives: "1-6", "1,2,5", or "none" for a bus without drives.
    #[arg(long, default_value = "1-6")]
    pub nodes: String,
    /// The drives' electronic data sheet.
    #[arg(long)]
    pub eds: Option<PathBuf>,
    /// Latch a drive fault: S:NODE:CODE (CODE an EMCY error code, e.g. 0x8611 or 34321).
    #[arg(long, value_parser = parse_fault)]
    pub fault_at: Vec<(f64, u8, u16)>,
    /// Silence a drive from the start, or from S seconds on: NODE[@S].
    #[arg(long, value_parser = parse_silent)]
    pub silent_node: Vec<(u8, f64)>,
    /// Probability that an outgoing slcan line is garbled.
    #[arg(long, default_value_t = 0.0)]
    pub corrupt: f64,
    /// Every adapter's CAN controller goes bus-off this many seconds after start.
    #[arg(long)]
    pub bus_off_at: Option<f64>,
    /// Seed of --corrupt.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

fn parse_u16(s: &str) -> Result<u16, String> {
    let s = s.trim();
    match s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
        Some(hex) => u16::from_str_radix(hex, 16),
        None => s.parse(),
    }
    .map_err(|_| format!("{s:?}: expected a 16-bit code"))
}

fn parse_fault(s: &str) -> Result<(f64, u8, u16), String> {
    let parts: Vec<&str> = s.split(':').collect();
    let [at, node, code] = parts[..] else {
        return Err(format!("{s:?}: expected S:NODE:CODE"));
    };
    let node: u8 = node
        .trim()
        .parse()
        .map_err(|_| format!("{node:?}: not a node id"))?;
    NodeId::new(node).map_err(|e| e.to_string())?;
    let code = parse_u16(code)?;
    if code == 0 {
        return Err("EMCY code 0 means no error".into());
    }
    Ok((crate::controller::seconds(at)?, node, code))
}

fn parse_silent(s: &str) -> Result<(u8, f64), String> {
    let (node, at) = s.split_once('@').unwrap_or((s, "0"));
    let node: u8 = node
        .trim()
        .parse()
        .map_err(|_| format!("{node:?}: not a node id"))?;
    NodeId::new(node).map_err(|e| e.to_string())?;
    Ok((node, crate::controller::seconds(at)?))
}

/// The loop's period: drives advance and adapters are read this often.
const TICK: Duration = Duration::from_millis(1);

/// Runs the bus until killed.
pub fn serve(args: CanDrivesArgs) -> anyhow::Result<()> {
    if !(0.0..=1.0).contains(&args.corrupt) {
        bail!(
            "--corrupt {}: expected a probability in 0..=1",
            args.corrupt
        );
    }
    let nodes = if args.nodes.trim() == "none" {
        Vec::new()
    } else {
        parse_nodes(&args.nodes).map_err(|e| anyhow::anyhow!("--nodes {}: {e}", args.nodes))?
    };
    let eds_path = args
        .eds
        .clone()
        .unwrap_or_else(|| PathBuf::from(DEFAULT_EDS));
    let mut drives = Vec::new();
    for &n in &nodes {
        let od = eds::read(&eds_path, n)?;
        drives.push(Drive::new(n, od));
    }
    for (_, node, _) in &args.fault_at {
        if !nodes.iter().any(|n| n.get() == *node) {
            bail!(
                "--fault-at: node {node} is not among --nodes {}",
                args.nodes
            );
        }
    }
    let mut adapters = Vec::new();
    for (i, link) in args.slcan.iter().enumerate() {
        let a = Adapter::open(link.clone(), args.corrupt, args.seed.wrapping_add(i as u64))
            .with_context(|| format!("slcan adapter at {}", link.display()))?;
        println!("slcan: {} -> {}", a.name().display(), link.display());
        adapters.push(a);
    }
    std::io::stdout().flush()?;
    let start = Instant::now();
    let mut faults = args.fault_at.clone();
    let mut silent = args.silent_node.clone();
    let mut bus_off = args.bus_off_at;
    let mut last = 0.0;
    loop {
        let mut from_hosts = Vec::new();
        for (i, a) in adapters.iter_mut().enumerate() {
            let wait = if i == 0 { TICK } else { Duration::ZERO };
            for f in a.serve(wait)? {
                from_hosts.push((i, f));
            }
        }
        let now = start.elapsed().as_secs_f64();
        let mut out = Vec::new();
        faults.retain(|&(at, node, code)| {
            let due = now >= at;
            if due && let Some(d) = drives.iter_mut().find(|d| d.node.get() == node) {
                eprintln!("node {node}: fault 0x{code:04X} latched");
                d.fault(code, &mut out);
            }
            !due
        });
        silent.retain(|&(node, at)| {
            let due = now >= at;
            if due && let Some(d) = drives.iter_mut().find(|d| d.node.get() == node) {
                eprintln!("node {node}: silenced");
                d.silent = true;
            }
            !due
        });
        if bus_off.is_some_and(|at| now >= at) {
            bus_off = None;
            eprintln!("bus-off");
            adapters.iter_mut().for_each(Adapter::bus_off);
        }
        for (src, frame) in &from_hosts {
            for (j, a) in adapters.iter_mut().enumerate() {
                if j != *src {
                    a.deliver(frame)?;
                }
            }
            for d in drives.iter_mut() {
                d.on_frame(frame, now, &mut out);
            }
        }
        let dt = now - last;
        last = now;
        for d in drives.iter_mut() {
            d.tick(now, dt, &mut out);
        }
        for frame in &out {
            for a in adapters.iter_mut() {
                a.deliver(frame)?;
            }
        }
    }
}
