//! `firmware_stub arm`: the arm controller's firmware, emulated, serving the serial protocol of
//! `drivers/src/arm/PROTOCOL.md` on a pseudo-terminal or a serial device.
//!
//! The process is what the host sees of a real controller: it boots disabled and not homed, streams
//! its state at a fixed rate, answers every command once, trips its watchdog when the host falls
//! silent, and on request misbehaves the way real links and drives do (corrupted and dropped frames,
//! latency, a fault, an e-stop, a pulled cable). Motion runs on a clock `--time-scale` times faster
//! than the wall clock; the state rate, latency, watchdog and scheduled events are wall time, since
//! they belong to the link. The watchdog does not count time in which this loop itself was held
//! up ([`firmware::Firmware::excuse_stall`]): a process that shares the host's CPU stalls with it.
//!
//! - [`firmware`]: the protocol's semantics over the shared [`crate::arm::VirtualArm`];
//! - [`impair`]: the seeded damage done to outgoing frames;
//! - [`port`]: the pty or device;
//! - [`embedded`]: the same firmware in a thread of the host's process, in lock-step with a simulated
//!   clock (`harvester sim`).

pub mod embedded;
pub mod firmware;
pub mod impair;
pub mod port;

use crate::arm::VirtualArm;
use anyhow::{Context, bail};
use drivers::arm::ArmModel;
use drivers::arm::protocol::{CtrlMsg, Decoder};
use drivers::clock::Clock;
use firmware::{Firmware, ToolEffect};
use impair::{Impairment, Latency};
use port::{Endpoint, Line};
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Options of `firmware_stub arm`.
#[derive(clap::Args, Debug, Clone)]
pub struct ArmServeArgs {
    /// Serve on a new pseudo-terminal; prints `pty: /dev/pts/N`.
    #[arg(long, conflicts_with = "device")]
    pub pty: bool,
    /// With --pty: also make this symbolic link to the pty, re-pointed after a disconnect.
    #[arg(long, requires = "pty")]
    pub link: Option<PathBuf>,
    /// Serve on an existing serial device (or one end of a socat link).
    #[arg(long)]
    pub device: Option<PathBuf>,
    /// Motion runs K times faster than real time.
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// Probability that an outgoing frame has one bit flipped.
    #[arg(long, default_value_t = 0.0)]
    pub corrupt: f64,
    /// Probability that an outgoing frame is dropped.
    #[arg(long, default_value_t = 0.0)]
    pub drop: f64,
    /// Delay of outgoing frames, MS[:JITTER_MS].
    #[arg(long, default_value = "0")]
    pub latency: Latency,
    /// Latch fault CODE this many seconds after start, S:CODE.
    #[arg(long, value_parser = parse_fault)]
    pub fault_at: Option<(f64, u16)>,
    /// Latch the e-stop this many seconds after start.
    #[arg(long)]
    pub estop_at: Option<f64>,
    /// Pull the cable this many seconds after start, for DOWN seconds (default 1): S[:DOWN].
    #[arg(long, value_parser = parse_disconnect)]
    pub disconnect_at: Option<(f64, f64)>,
    /// State-stream rate, Hz.
    #[arg(long, default_value_t = 125)]
    pub rate: u16,
    /// Seed of --corrupt, --drop and the latency jitter.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

pub(crate) fn seconds(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!("{s:?}: expected seconds >= 0")),
    }
}

pub(crate) fn parse_fault(s: &str) -> Result<(f64, u16), String> {
    let (at, code) = s.split_once(':').ok_or("expected S:CODE")?;
    let code: u16 = code
        .trim()
        .parse()
        .map_err(|_| format!("{code:?}: expected a fault code 1..=65535"))?;
    if code == 0 {
        return Err("fault code 0 means no fault".into());
    }
    Ok((seconds(at)?, code))
}

pub(crate) fn parse_disconnect(s: &str) -> Result<(f64, f64), String> {
    let (at, down) = s.split_once(':').unwrap_or((s, "1"));
    Ok((seconds(at)?, seconds(down)?))
}

/// Wall time since start, scaled.
pub struct ScaledClock {
    origin: Instant,
    scale: f64,
}

impl ScaledClock {
    /// `scale` seconds of motion per second of wall time since `origin`.
    pub fn new(origin: Instant, scale: f64) -> Self {
        Self { origin, scale }
    }
}

impl Clock for ScaledClock {
    fn now(&self) -> f64 {
        self.origin.elapsed().as_secs_f64() * self.scale
    }
}

impl ArmServeArgs {
    fn check(&self) -> anyhow::Result<Endpoint> {
        for (name, p) in [("--corrupt", self.corrupt), ("--drop", self.drop)] {
            if !(0.0..=1.0).contains(&p) {
                bail!("{name} {p}: expected a probability in 0..=1");
            }
        }
        if !(self.time_scale.is_finite() && self.time_scale > 0.0 && self.time_scale <= 1000.0) {
            bail!("--time-scale {}: expected 0 < K <= 1000", self.time_scale);
        }
        if !(1..=1000).contains(&self.rate) {
            bail!("--rate {}: expected 1..=1000 Hz", self.rate);
        }
        match (&self.device, self.pty) {
            (Some(d), _) => Ok(Endpoint::Device(d.clone())),
            (None, true) => Ok(Endpoint::Pty {
                link: self.link.clone(),
            }),
            (None, false) => bail!("give --pty or --device PATH"),
        }
    }
}

/// A one-shot event of the fault schedule.
struct Event<T> {
    at: Option<(Instant, T)>,
}

impl<T: Copy> Event<T> {
    fn new(start: Instant, spec: Option<(f64, T)>) -> Self {
        Self {
            at: spec.map(|(s, v)| (start + Duration::from_secs_f64(s), v)),
        }
    }

    /// The event's value, once, when its time has come.
    fn fire(&mut self, now: Instant) -> Option<T> {
        match self.at {
            Some((t, v)) if t <= now => {
                self.at = None;
                Some(v)
            }
            _ => None,
        }
    }

    fn when(&self) -> Option<Instant> {
        self.at.map(|(t, _)| t)
    }
}

/// The state stream catches up on samples missed by at most this much lateness.
const MAX_CATCH_UP: Duration = Duration::from_millis(100);
/// Lateness of the loop past its wait beyond which this thread counts as stalled, and the time is
/// not the host's silence ([`Firmware::excuse_stall`]); a loop on time is back within microseconds.
const STALL: Duration = Duration::from_millis(2);

/// The fault schedule of a run: one-shot events at wall times.
struct Schedule {
    estop: Event<()>,
    fault: Event<u16>,
    disconnect: Event<f64>,
}

impl Schedule {
    fn none(start: Instant) -> Self {
        Self {
            estop: Event::new(start, None),
            fault: Event::new(start, None),
            disconnect: Event::new(start, None),
        }
    }
}

/// How the line is told, at start and at each reopening after a disconnect.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Announce {
    /// Not at all (the embedded controller: its owner holds the path).
    Quiet,
    /// `pty: /dev/pts/N` on stdout (`firmware_stub arm`); a device is named on stderr.
    Pty,
    /// `arm: /dev/pts/N -> LINK` on stdout (`firmware_stub cell`: one line a link).
    Cell,
}

/// The stdout line that tells where the line is, if any.
fn announcement(how: Announce, endpoint: &Endpoint, line: &Line) -> Option<String> {
    match (how, endpoint) {
        (Announce::Pty, Endpoint::Pty { .. }) => Some(format!("pty: {}", line.name.display())),
        (Announce::Cell, Endpoint::Pty { link: Some(link) }) => Some(format!(
            "arm: {} -> {}",
            line.name.display(),
            link.display()
        )),
        (Announce::Cell, _) => Some(format!("arm: {}", line.name.display())),
        (Announce::Pty, Endpoint::Device(_)) | (Announce::Quiet, _) => None,
    }
}

/// Tells where the line is, once per (re)opening.
fn announce(how: Announce, endpoint: &Endpoint, line: &Line) -> anyhow::Result<()> {
    match announcement(how, endpoint, line) {
        Some(text) => {
            println!("{text}");
            std::io::stdout().flush()?;
        }
        None if how == Announce::Pty => eprintln!("serving on {}", line.name.display()),
        None => {}
    }
    Ok(())
}

/// The controller of `args` over `arm`, its line open and not yet served: what `firmware_stub arm`
/// runs, and what the cell (`crate::cell`) runs over an arm it shares with its cameras and referee.
pub struct Controller {
    server: Server,
    endpoint: Endpoint,
    line: Line,
    start: Instant,
}

impl Controller {
    /// Checks `args` and opens the line; `start` is time zero of the fault schedule. The tool's
    /// actions act on the world through `tool` (without one, every action succeeds). `announce`
    /// says how a reopening after a disconnect is told (and what [`Self::announcement`] is).
    pub fn open(
        args: &ArmServeArgs,
        arm: VirtualArm,
        clock: Arc<dyn Clock>,
        start: Instant,
        tool: Option<Box<dyn ToolEffect>>,
        announce: Announce,
    ) -> anyhow::Result<Self> {
        let endpoint = args.check()?;
        let fw = Firmware::new(arm, clock, args.rate);
        let server = Server {
            fw: match tool {
                Some(effect) => fw.with_tool_effect(effect),
                None => fw,
            },
            impair: Impairment::new(args.corrupt, args.drop, args.latency, args.seed),
            schedule: Schedule {
                estop: Event::new(start, args.estop_at.map(|s| (s, ()))),
                fault: Event::new(start, args.fault_at),
                disconnect: Event::new(start, args.disconnect_at),
            },
            period: Duration::from_secs_f64(1.0 / f64::from(args.rate)),
            announce,
        };
        let line = endpoint.open()?;
        Ok(Self {
            server,
            endpoint,
            line,
            start,
        })
    }

    /// The stdout line that tells where the line is now, if any.
    pub fn announcement(&self) -> Option<String> {
        announcement(self.server.announce, &self.endpoint, &self.line)
    }

    /// Prints where the line is.
    pub fn announce(&self) -> anyhow::Result<()> {
        announce(self.server.announce, &self.endpoint, &self.line)
    }

    /// Serves until `stop` is set or the line fails for good.
    pub fn serve(self, stop: &AtomicBool) -> anyhow::Result<()> {
        self.server.run(&self.endpoint, self.line, self.start, stop)
    }
}

/// Serves until killed (or until the line fails for good).
pub fn serve(args: ArmServeArgs) -> anyhow::Result<()> {
    let start = Instant::now();
    let clock: Arc<dyn Clock> = Arc::new(ScaledClock::new(start, args.time_scale));
    let arm = VirtualArm::new(ArmModel::default_700mm(), clock.clone());
    let controller = Controller::open(&args, arm, clock, start, None, Announce::Pty)?;
    controller.announce()?;
    controller.serve(&AtomicBool::new(false))
}

/// The controller's main loop and what it runs on.
struct Server {
    fw: Firmware,
    impair: Impairment,
    schedule: Schedule,
    /// State-stream period.
    period: Duration,
    /// How the line is told when it is reopened after a disconnect.
    announce: Announce,
}

impl Server {
    /// Serves `line` until `stop` is set or the line fails for good.
    fn run(
        mut self,
        endpoint: &Endpoint,
        line: Line,
        start: Instant,
        stop: &AtomicBool,
    ) -> anyhow::Result<()> {
        let fw = &mut self.fw;
        let impair = &mut self.impair;
        let sched = &mut self.schedule;
        let mut line = Some(line);
        let mut decoder = Decoder::new();
        let mut reconnect_at: Option<Instant> = None;
        let mut next_state = start + self.period;
        let mut buf = [0u8; 4096];
        // When the loop should be back at its top at the latest: its wait's end.
        let mut due_back = start;
        while !stop.load(Ordering::Relaxed) {
            let now = Instant::now();
            let stalled = now.saturating_duration_since(due_back);
            if stalled > STALL {
                fw.excuse_stall(stalled, now);
            }
            if sched.estop.fire(now).is_some() {
                eprintln!("e-stop latched");
                fw.estop();
            }
            if let Some(code) = sched.fault.fire(now) {
                eprintln!("fault {code} latched");
                fw.fault(code);
            }
            if let Some(down) = sched.disconnect.fire(now) {
                eprintln!("disconnected for {down} s");
                line = None;
                endpoint.unplug();
                impair.clear();
                decoder = Decoder::new();
                reconnect_at = Some(now + Duration::from_secs_f64(down));
            }
            if reconnect_at.is_some_and(|t| t <= now) {
                reconnect_at = None;
                let l = endpoint.open()?;
                announce(self.announce, endpoint, &l)?;
                line = Some(l);
            }
            // Frames that arrived while this thread was not running were on time: take them in
            // before the watchdog looks at the silence.
            if let Some(l) = line.as_mut() {
                receive(fw, impair, &mut decoder, l, Duration::ZERO, &mut buf)?;
            }
            fw.tick(now);
            if now >= next_state {
                let state = CtrlMsg::State(Box::new(fw.state())).to_frame(0);
                impair.send(state.encode().context("state frame")?, now);
                // A fixed-rate timer: a late wake-up sends the missed samples at once, so the rate
                // holds on a loaded host; only a long stall (the process was stopped) restarts the
                // schedule.
                next_state += self.period;
                if now.duration_since(next_state.min(now)) > MAX_CATCH_UP {
                    next_state = now + self.period;
                }
            }
            if let Some(l) = line.as_mut() {
                while let Some(frame) = impair.due(now) {
                    l.write(&frame)?;
                }
            } else {
                impair.clear();
            }
            let wake = [
                Some(next_state),
                impair.next_release(),
                sched.estop.when(),
                sched.fault.when(),
                sched.disconnect.when(),
                reconnect_at,
            ]
            .into_iter()
            .flatten()
            .min()
            .unwrap_or(next_state);
            let before = Instant::now();
            let timeout = wake.saturating_duration_since(before);
            due_back = before + timeout;
            let Some(l) = line.as_mut() else {
                std::thread::sleep(timeout);
                continue;
            };
            receive(fw, impair, &mut decoder, l, timeout, &mut buf)?;
        }
        Ok(())
    }
}

/// Waits up to `timeout` for input, handles every complete frame and sends the answers at once.
fn receive(
    fw: &mut Firmware,
    impair: &mut Impairment,
    decoder: &mut Decoder,
    line: &mut Line,
    timeout: Duration,
    buf: &mut [u8],
) -> anyhow::Result<()> {
    let n = line.read(timeout, buf)?;
    if n == 0 {
        return Ok(());
    }
    decoder.push(&buf[..n]);
    let now = Instant::now();
    while let Some(decoded) = decoder.next_frame() {
        if let Some((seq, answer)) = fw.on_frame(decoded, now) {
            impair.send(answer.to_frame(seq).encode().context("answer")?, now);
        }
    }
    // Answers go out at once, not at the next wake-up.
    while let Some(frame) = impair.due(Instant::now()) {
        line.write(&frame)?;
    }
    Ok(())
}
