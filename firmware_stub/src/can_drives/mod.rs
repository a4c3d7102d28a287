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
pub mod embedded;

use adapter::Adapter;
use anyhow::{Context, bail};
use drive::{Drive, Timing};
use drivers::can::{CanFrame, CanId};
use drivers::canopen::sync::SYNC_COB;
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

pub fn parse_fault(s: &str) -> Result<(f64, u8, u16), String> {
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

pub fn parse_silent(s: &str) -> Result<(u8, f64), String> {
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
    let faults = Faults {
        fault_at: args.fault_at.clone(),
        silent: args.silent_node.clone(),
        bus_off_at: args.bus_off_at,
    };
    let mut adapters = Vec::new();
    for (i, link) in args.slcan.iter().enumerate() {
        let a = Adapter::open(
            Some(link.clone()),
            args.corrupt,
            args.seed.wrapping_add(i as u64),
        )
        .with_context(|| format!("slcan adapter at {}", link.display()))?;
        adapters.push(a);
    }
    let mut bus = Bus::new(&nodes, &eds_path, Timing::Wall, faults, adapters)?;
    for (a, link) in bus.adapters.iter().zip(&args.slcan) {
        println!("slcan: {} -> {}", a.name().display(), link.display());
    }
    std::io::stdout().flush()?;
    // The drives stand for hardware, which does not pause when the host is busy.
    if let Err(why) = drivers::realtime::fifo(drivers::realtime::CYCLE_PRIORITY) {
        eprintln!("the drives run at normal priority: {why}");
    }
    let start = Instant::now();
    loop {
        bus.step(|| start.elapsed().as_secs_f64())?;
    }
}

/// Faults on demand, at seconds of the bus's time.
#[derive(Clone, Debug, Default)]
pub struct Faults {
    /// (S, NODE, CODE): a drive fault with that EMCY code.
    pub fault_at: Vec<(f64, u8, u16)>,
    /// (NODE, S): the drive falls silent.
    pub silent: Vec<(u8, f64)>,
    /// Every adapter's controller goes bus-off.
    pub bus_off_at: Option<f64>,
}

/// The drives and adapters on one bus, and the faults still to come.
pub struct Bus {
    adapters: Vec<Adapter>,
    drives: Vec<Drive>,
    faults: Faults,
    timing: Timing,
    last: f64,
    /// Channel closes counted so far, over every adapter.
    closes: u64,
}

impl Bus {
    /// Drives `nodes` with the dictionary of `eds_path`, behind `adapters`.
    pub fn new(
        nodes: &[NodeId],
        eds_path: &std::path::Path,
        timing: Timing,
        faults: Faults,
        adapters: Vec<Adapter>,
    ) -> anyhow::Result<Self> {
        let mut drives = Vec::new();
        for &n in nodes {
            let od = eds::read(eds_path, n)?;
            drives.push(Drive::new(n, od).with_timing(timing));
        }
        for node in faults
            .fault_at
            .iter()
            .map(|f| f.1)
            .chain(faults.silent.iter().map(|s| s.0))
        {
            if !nodes.iter().any(|n| n.get() == node) {
                bail!("a fault on demand names node {node}, which is not on the bus");
            }
        }
        Ok(Self {
            adapters,
            drives,
            faults,
            timing,
            last: 0.0,
            closes: 0,
        })
    }

    /// A host closed its channel: what each drive saw of its session, on stderr, and the counts
    /// start again for the next.
    fn session_ended(&mut self) {
        for d in self.drives.iter_mut() {
            let s = d.stats;
            eprintln!(
                "node {}: {} SYNCs, {} set-points applied, {} missed updates (SYNCs in cyclic \
                 synchronous position with no new target), {} TPDOs",
                d.node.get(),
                s.syncs,
                s.rpdos,
                s.missed_updates,
                s.tpdos
            );
            d.stats = Default::default();
        }
    }

    /// The drives, in the order of their node ids as given.
    pub fn drives(&self) -> &[Drive] {
        &self.drives
    }

    /// The bus's time: the serving loop's clock, or the SYNC-driven time of the drives.
    fn now(&self, wall: f64) -> f64 {
        match self.timing {
            Timing::Wall => wall,
            Timing::Sync => self.drives.iter().map(Drive::sync_time).fold(0.0, f64::max),
        }
    }

    /// Faults whose time has come.
    fn due(&mut self, now: f64, out: &mut Vec<CanFrame>) {
        let drives = &mut self.drives;
        self.faults.fault_at.retain(|&(at, node, code)| {
            let due = now >= at;
            if due && let Some(d) = drives.iter_mut().find(|d| d.node.get() == node) {
                eprintln!("node {node}: fault 0x{code:04X} latched");
                d.fault(code, out);
            }
            !due
        });
        self.faults.silent.retain(|&(node, at)| {
            let due = now >= at;
            if due && let Some(d) = drives.iter_mut().find(|d| d.node.get() == node) {
                eprintln!("node {node}: silenced");
                d.silent = true;
            }
            !due
        });
        if self.faults.bus_off_at.is_some_and(|at| now >= at) {
            self.faults.bus_off_at = None;
            eprintln!("bus-off");
            self.adapters.iter_mut().for_each(Adapter::bus_off);
        }
    }

    /// One turn of the loop: what the hosts sent (waiting up to [`TICK`] on the first adapter),
    /// to the drives and the other adapters, the drives' time advanced, and what they sent, to
    /// every adapter. `on_sync` sees the drives after each SYNC.
    pub fn step(&mut self, wall: impl Fn() -> f64) -> anyhow::Result<()> {
        self.step_with(wall, |_| {})
    }

    /// [`Bus::step`], with `on_sync` called with the drives after each SYNC they took.
    pub fn step_with(
        &mut self,
        wall: impl Fn() -> f64,
        mut on_sync: impl FnMut(&[Drive]),
    ) -> anyhow::Result<()> {
        let mut from_hosts = Vec::new();
        for (i, a) in self.adapters.iter_mut().enumerate() {
            let wait = if i == 0 { TICK } else { Duration::ZERO };
            for f in a.serve(wait)? {
                from_hosts.push((i, f));
            }
        }
        let closes = self.adapters.iter().map(|a| a.stats.closes).sum();
        if closes != self.closes {
            self.closes = closes;
            self.session_ended();
        }
        let wall_now = wall();
        let mut out = Vec::new();
        for (src, frame) in &from_hosts {
            // Faults come between frames: one due at a SYNC acts before the next.
            let now = self.now(wall_now);
            self.due(now, &mut out);
            for (j, a) in self.adapters.iter_mut().enumerate() {
                if j != *src {
                    a.deliver(frame)?;
                }
            }
            for d in self.drives.iter_mut() {
                d.on_frame(frame, now, &mut out);
            }
            if frame.id() == CanId::Standard(SYNC_COB) {
                on_sync(&self.drives);
            }
        }
        let now = self.now(wall_now);
        self.due(now, &mut out);
        let dt = wall_now - self.last;
        self.last = wall_now;
        for d in self.drives.iter_mut() {
            d.tick(wall_now, dt, &mut out);
        }
        for frame in &out {
            for a in self.adapters.iter_mut() {
                a.deliver(frame)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    //! The drives against our master over the in-process bus (the python peers test both against
    //! python `canopen` over slcan in tests/tests/can_canopen_peer.rs).
    use super::*;
    use drivers::can::memory::{MemoryBus, MemoryEndpoint};
    use drivers::can::{CanBus, CanEvent};
    use drivers::canopen::cia402::{Mode, State};
    use drivers::canopen::drive::{self as host, Profile};
    use drivers::canopen::master::{Master, MasterConfig, MasterError};
    use drivers::canopen::nmt::{NmtCommand, NmtState};
    use drivers::canopen::pdo::{Direction, Mapped, PdoConfig, PdoMapping};
    use drivers::clock::SystemClock;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    /// Drives on a memory bus, in a thread, until dropped.
    struct Bench {
        stop: Arc<AtomicBool>,
        thread: Option<std::thread::JoinHandle<Vec<Drive>>>,
    }

    impl Bench {
        fn start(mut ep: MemoryEndpoint, ids: &[u8], silent: Option<u8>) -> Self {
            let mut drives: Vec<Drive> = ids
                .iter()
                .map(|&i| {
                    let n = NodeId::new(i).unwrap();
                    Drive::new(n, eds::read(std::path::Path::new(DEFAULT_EDS), n).unwrap())
                })
                .collect();
            let stop = Arc::new(AtomicBool::new(false));
            let flag = stop.clone();
            let thread = std::thread::spawn(move || {
                let start = Instant::now();
                let mut last = 0.0;
                while !flag.load(Ordering::SeqCst) {
                    let mut out = Vec::new();
                    let now = start.elapsed().as_secs_f64();
                    if let Ok(Some(CanEvent::Frame { frame, .. })) = ep.receive(TICK) {
                        for d in drives.iter_mut() {
                            d.on_frame(&frame, now, &mut out);
                        }
                    }
                    for d in drives.iter_mut() {
                        if Some(d.node.get()) == silent && now > 0.3 {
                            d.silent = true;
                        }
                        d.tick(now, now - last, &mut out);
                    }
                    last = now;
                    for f in &out {
                        ep.send(f).unwrap();
                    }
                }
                drives
            });
            Self {
                stop,
                thread: Some(thread),
            }
        }

        fn finish(mut self) -> Vec<Drive> {
            self.stop.store(true, Ordering::SeqCst);
            self.thread.take().unwrap().join().unwrap()
        }
    }

    fn master(bus: &MemoryBus) -> Master<MemoryEndpoint> {
        let config = MasterConfig {
            sdo_timeout: Duration::from_secs(1),
            heartbeat_timeout_s: 0.25,
            sync_overflow: None,
        };
        Master::new(bus.endpoint(), config, Arc::new(SystemClock::default()))
    }

    fn node(i: u8) -> NodeId {
        NodeId::new(i).unwrap()
    }

    /// Waits for the boot-up or first heartbeat of each node: a drive ignores SDOs before it booted.
    fn wait_boot(m: &mut Master<MemoryEndpoint>, ids: &[u8]) {
        let deadline = Instant::now() + Duration::from_secs(20);
        for &i in ids {
            m.watch_heartbeat(node(i));
            while m.nmt_state(node(i)).is_none_or(|s| s == NmtState::BootUp) {
                assert!(Instant::now() < deadline, "node {i} did not boot");
                m.poll(Duration::from_millis(10)).unwrap();
            }
        }
    }

    #[test]
    fn profile_position_and_a_fault_on_demand_with_its_emergency() {
        let bus = MemoryBus::new();
        let mut m = master(&bus);
        let bench = Bench::start(bus.endpoint(), &[1, 2], None);
        wait_boot(&mut m, &[1, 2]);
        let n = node(2);
        host::set_mode(&mut m, n, Mode::ProfilePosition).unwrap();
        host::enable(&mut m, n).unwrap();
        let profile = Profile {
            velocity: 400_000,
            acceleration: 2_000_000,
            deceleration: 2_000_000,
        };
        host::profile_move(&mut m, n, 54_321, profile).unwrap();
        host::wait_target_reached(&mut m, n, Duration::from_secs(10)).unwrap();
        let pos: i32 = m.read(n, 0x6064, 0).unwrap();
        assert!((pos - 54_321).abs() <= 1, "{pos}");
        // A fault on demand: EMCY with its code, fault state, and enable resets it.
        m.write(n, 0x2001, 0, 0x2310u16).unwrap();
        assert_eq!(host::state(&mut m, n).unwrap().1, State::Fault);
        m.process_until(Instant::now() + Duration::from_millis(20))
            .unwrap();
        let emcy = m.take_emergencies();
        assert_eq!(emcy.len(), 1);
        assert_eq!((emcy[0].0, emcy[0].1.code), (n, 0x2310));
        assert_eq!(emcy[0].1.description(), "continuous over-current");
        host::enable(&mut m, n).unwrap();
        m.process_until(Instant::now() + Duration::from_millis(20))
            .unwrap();
        assert_eq!(m.take_emergencies()[0].1.code, 0x0000, "error reset EMCY");
        // The other drive stayed where it was.
        assert_eq!(m.read::<i32>(node(1), 0x6064, 0).unwrap(), 0);
        bench.finish();
    }

    #[test]
    fn cyclic_synchronous_position_follows_and_a_jump_trips_the_following_error() {
        let bus = MemoryBus::new();
        let mut m = master(&bus);
        let bench = Bench::start(bus.endpoint(), &[3], None);
        wait_boot(&mut m, &[3]);
        let n = node(3);
        let tpdo = PdoConfig {
            direction: Direction::Tx,
            number: 1,
            cob_id: PdoConfig::default_cob(Direction::Tx, 1, n),
            transmission: 1,
            mapping: PdoMapping::new(vec![Mapped::new(0x6041, 0, 16), Mapped::new(0x6064, 0, 32)])
                .unwrap(),
        };
        let rpdo = PdoConfig {
            direction: Direction::Rx,
            number: 1,
            cob_id: PdoConfig::default_cob(Direction::Rx, 1, n),
            transmission: 1,
            mapping: PdoMapping::new(vec![Mapped::new(0x6040, 0, 16), Mapped::new(0x607A, 0, 32)])
                .unwrap(),
        };
        m.configure_pdo(n, tpdo).unwrap();
        m.configure_pdo(n, rpdo).unwrap();
        host::set_mode(&mut m, n, Mode::CyclicSynchronousPosition).unwrap();
        host::enable(&mut m, n).unwrap();
        m.nmt(NmtCommand::Start, Some(n)).unwrap();
        let cw = 0x000Fu16.to_le_bytes();
        for k in 1..=100i32 {
            m.send_rpdo(n, 1, &[&cw, &(k * 50).to_le_bytes()]).unwrap();
            m.sync().unwrap();
            m.process_until(Instant::now() + Duration::from_millis(4))
                .unwrap();
        }
        m.process_until(Instant::now() + Duration::from_millis(50))
            .unwrap();
        let last = i32::from_le_bytes(m.tpdo_value(n, 0x6064, 0).unwrap().try_into().unwrap());
        assert!((last - 5000).abs() <= 60, "TPDO position {last}");
        assert!(m.tpdos_received(n) >= 90);
        // A step of 100 000 counts exceeds the 20 000-count following error window.
        m.send_rpdo(n, 1, &[&cw, &105_000i32.to_le_bytes()])
            .unwrap();
        m.sync().unwrap();
        m.process_until(Instant::now() + Duration::from_millis(50))
            .unwrap();
        let codes: Vec<u16> = m.take_emergencies().iter().map(|(_, e)| e.code).collect();
        assert_eq!(codes, vec![0x8611]);
        let drives = bench.finish();
        assert_eq!(drives[0].state(), State::Fault);
        assert_eq!(drives[0].stats.missed_updates, 0);
    }

    #[test]
    fn a_silent_drive_is_a_lost_heartbeat_and_pre_operational_drives_ignore_pdos() {
        let bus = MemoryBus::new();
        let mut m = master(&bus);
        let bench = Bench::start(bus.endpoint(), &[4, 5], Some(5));
        for i in [4, 5] {
            m.watch_heartbeat(node(i));
        }
        let deadline = Instant::now() + Duration::from_secs(20);
        while m.lost_nodes() != vec![node(5)] || m.nmt_state(node(4)).is_none() {
            assert!(Instant::now() < deadline, "lost: {:?}", m.lost_nodes());
            m.poll(Duration::from_millis(10)).unwrap();
        }
        assert_eq!(m.nmt_state(node(4)), Some(NmtState::PreOperational));
        let err = m.read::<u32>(node(5), 0x1000, 0).unwrap_err();
        assert!(matches!(err, MasterError::Sdo { .. }), "{err}");
        let drives = bench.finish();
        assert_eq!(drives[0].nmt(), NmtState::PreOperational);
        assert_eq!(drives[0].stats.syncs, 0);
    }
}
