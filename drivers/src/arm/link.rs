//! The host end of the arm's serial link: one port, a reader thread, heartbeats, acks with retries.
//!
//! Heartbeats ([`Heartbeat`]) come from a thread of the link for a host that has no control loop of its
//! own, or from the caller for one that has: a controller's watchdog exists to stop the arm when the
//! host's control loop stops, and a heartbeat thread that goes on beating beside a stuck loop hides
//! exactly that.
//!
//! The link knows frames and messages, not arms: it sends a command, waits for the answer carrying the
//! same sequence number, retransmits the same bytes (same sequence number, so the controller applies it
//! at most once) when the answer does not come in time, and keeps the latest state-stream sample. A port
//! that errors is marked down; the next request reopens it and repeats the handshake, so the link comes
//! back by itself when the device (or the emulator's pty link) does.

use super::protocol::{CtrlMsg, Decoder, FrameError, HostMsg, UNSOLICITED, VERSION, WireState};
use super::{ArmError, RejectCode};
use serialport::SerialPort;
use std::io::{ErrorKind, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Timing of the link.
#[derive(Clone, Debug)]
pub struct LinkConfig {
    /// Line rate. The state stream alone is 179-byte frames at 125 Hz, about 280 kbit/s on a real
    /// UART; a pseudo-terminal ignores it.
    pub baud: u32,
    /// How long one attempt waits for its answer.
    pub ack_timeout: Duration,
    /// Attempts per command (the first send and its retransmissions).
    pub attempts: u32,
    /// Who sends the heartbeats, and how often.
    pub heartbeat: Heartbeat,
    /// A state sample older than this is not reported as the arm's state.
    pub stale_after: Duration,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            baud: 921_600,
            ack_timeout: Duration::from_millis(100),
            attempts: 6,
            heartbeat: Heartbeat::Background(HEARTBEAT_PERIOD),
            stale_after: Duration::from_millis(250),
        }
    }
}

/// A quarter of the controller's 200 ms watchdog: three heartbeats in a row may be lost.
pub const HEARTBEAT_PERIOD: Duration = Duration::from_millis(50);

/// Who tells the controller that the host is alive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Heartbeat {
    /// A thread of the link, every period, whatever the caller does: for a host with no control
    /// loop of its own (`harvester arm`, a simulation whose loop runs on simulated time).
    Background(Duration),
    /// The caller, by [`Link::heartbeat`] from its control loop; and the link on its behalf, every
    /// period, while the caller waits inside it for an answer or a state (waits bounded by the ack
    /// timeout and attempts). A caller stuck anywhere else sends nothing, and the controller's
    /// watchdog stops the arm: the host's liveness is the loop's, not a thread's.
    Caller(Duration),
    /// None at all (a test of the controller's watchdog).
    Silent,
}

/// Counters since the link was created (kept across reconnections).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Commands sent (each counted once, however many attempts it took).
    pub commands: u64,
    /// Retransmissions.
    pub retries: u64,
    /// Commands that got no answer after every attempt.
    pub timeouts: u64,
    /// Received frames dropped for a bad checksum.
    pub crc_rejected: u64,
    /// Received frames dropped for an oversize length or an invalid payload.
    pub malformed: u64,
    /// State-stream samples received.
    pub state_frames: u64,
    /// Successful reconnections after a lost port.
    pub reconnects: u64,
}

/// What the reader thread shares with the caller.
#[derive(Default)]
struct Inner {
    /// Bumped on each (re)connection; a reader of an older generation is ignored and exits.
    generation: u64,
    up: bool,
    down_reason: String,
    awaiting: Option<u16>,
    response: Option<CtrlMsg>,
    latest: Option<(Instant, WireState)>,
    stats: LinkStats,
}

#[derive(Default)]
struct Shared {
    inner: Mutex<Inner>,
    changed: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn mark_down(&self, generation: u64, reason: String) {
        let mut inner = self.lock();
        if inner.generation == generation && inner.up {
            inner.up = false;
            inner.down_reason = reason;
            self.changed.notify_all();
        }
    }
}

type Port = Arc<Mutex<Option<Box<dyn SerialPort>>>>;

/// The host's serial link to an arm controller.
pub struct Link {
    path: String,
    config: LinkConfig,
    shared: Arc<Shared>,
    port: Port,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    next_seq: u16,
    state_hz: u16,
    /// When the last frame went out: every frame tells the watchdog the host is alive.
    last_sent: Instant,
}

impl Link {
    /// Opens `path` and performs the handshake.
    pub fn open(path: &str, config: LinkConfig) -> Result<Self, ArmError> {
        let mut link = Self {
            path: path.to_string(),
            config,
            shared: Arc::default(),
            port: Arc::default(),
            stop: Arc::default(),
            threads: Vec::new(),
            next_seq: 0,
            state_hz: 0,
            last_sent: Instant::now(),
        };
        if let Heartbeat::Background(period) = link.config.heartbeat {
            let (port, stop) = (link.port.clone(), link.stop.clone());
            link.threads
                .push(std::thread::spawn(move || heartbeat(port, stop, period)));
        }
        link.reconnect()?;
        Ok(link)
    }

    pub fn stats(&self) -> LinkStats {
        self.shared.lock().stats
    }

    /// The state-stream rate the controller announced in its handshake.
    pub fn state_hz(&self) -> u16 {
        self.state_hz
    }

    fn next_seq(&mut self) -> u16 {
        self.next_seq = self.next_seq.wrapping_add(1);
        if self.next_seq == UNSOLICITED {
            self.next_seq = 1;
        }
        self.next_seq
    }

    /// Reopens the port if it was lost.
    fn ensure_up(&mut self) -> Result<(), ArmError> {
        if self.shared.lock().up {
            Ok(())
        } else {
            self.reconnect()
        }
    }

    fn reconnect(&mut self) -> Result<(), ArmError> {
        let disconnected = |e: String| ArmError::Disconnected(e);
        let port = serialport::new(&self.path, self.config.baud)
            .timeout(Duration::from_millis(20))
            .open()
            .map_err(|e| disconnected(format!("{}: {e}", self.path)))?;
        let reader = port
            .try_clone()
            .map_err(|e| disconnected(format!("{}: {e}", self.path)))?;
        let first = {
            let mut inner = self.shared.lock();
            inner.generation += 1;
            inner.up = true;
            inner.latest = None;
            inner.awaiting = None;
            inner.generation == 1
        };
        let generation = self.shared.lock().generation;
        *lock_port(&self.port) = Some(port);
        let (shared, stop) = (self.shared.clone(), self.stop.clone());
        self.threads.push(std::thread::spawn(move || {
            read_loop(reader, shared, stop, generation)
        }));
        let welcome = self.request_up(&HostMsg::Hello { version: VERSION });
        let result = match welcome {
            Ok((_, CtrlMsg::Welcome { version, state_hz })) if version == VERSION => {
                self.state_hz = state_hz;
                self.shared.lock().stats.reconnects += u64::from(!first);
                Ok(())
            }
            Ok((_, CtrlMsg::Welcome { version, .. })) => Err(ArmError::rejected(
                RejectCode::InvalidArgument,
                format!("controller speaks protocol version {version}, this host {VERSION}"),
            )),
            Ok((_, other)) => Err(disconnected(format!("handshake answered with {other:?}"))),
            Err(e) => Err(e),
        };
        if result.is_err() {
            *lock_port(&self.port) = None;
            self.shared.mark_down(generation, "handshake failed".into());
        }
        result
    }

    /// Sends `msg` and returns its sequence number and the controller's answer, reconnecting first
    /// if the port was lost.
    pub fn request(&mut self, msg: &HostMsg) -> Result<(u16, CtrlMsg), ArmError> {
        self.ensure_up()?;
        self.request_up(msg)
    }

    fn request_up(&mut self, msg: &HostMsg) -> Result<(u16, CtrlMsg), ArmError> {
        let seq = self.next_seq();
        let bytes = msg
            .to_frame(seq)
            .encode()
            .map_err(|e| ArmError::rejected(RejectCode::InvalidArgument, e.to_string()))?;
        let generation = {
            let mut inner = self.shared.lock();
            inner.stats.commands += 1;
            inner.generation
        };
        for attempt in 0..self.config.attempts {
            {
                let mut inner = self.shared.lock();
                if attempt > 0 {
                    inner.stats.retries += 1;
                }
                inner.awaiting = Some(seq);
                inner.response = None;
            }
            if let Err(e) = self.write(&bytes) {
                self.shared.mark_down(generation, e.clone());
                return Err(ArmError::Disconnected(e));
            }
            match self.wait_answer(generation)? {
                // The controller saw our frame damaged: send it again at once.
                Some(CtrlMsg::Nack { code }) if code == RejectCode::BadChecksum as u16 => {}
                Some(answer) => {
                    self.shared.lock().awaiting = None;
                    return Ok((seq, answer));
                }
                None => {}
            }
        }
        let mut inner = self.shared.lock();
        inner.awaiting = None;
        inner.stats.timeouts += 1;
        Err(ArmError::Timeout(
            self.config.ack_timeout.as_secs_f64() * f64::from(self.config.attempts),
        ))
    }

    /// The answer to the awaited command, `None` on this attempt's timeout.
    fn wait_answer(&mut self, generation: u64) -> Result<Option<CtrlMsg>, ArmError> {
        let deadline = Instant::now() + self.config.ack_timeout;
        loop {
            {
                let mut inner = self.shared.lock();
                if inner.generation != generation || !inner.up {
                    return Err(ArmError::Disconnected(inner.down_reason.clone()));
                }
                if let Some(answer) = inner.response.take() {
                    return Ok(Some(answer));
                }
                if Instant::now() >= deadline {
                    return Ok(None);
                }
                self.wait_changed(inner, deadline);
            }
            self.beat_if_due();
        }
    }

    /// Waits until the reader has news, `until`, or the caller's next heartbeat is due.
    fn wait_changed(&self, inner: MutexGuard<'_, Inner>, until: Instant) {
        let until = match self.config.heartbeat {
            Heartbeat::Caller(period) => until.min(self.last_sent + period),
            _ => until,
        };
        let wait = until.saturating_duration_since(Instant::now());
        drop(self.shared.changed.wait_timeout(inner, wait));
    }

    /// The caller's heartbeat, sent on its behalf while it waits inside the link.
    fn beat_if_due(&mut self) {
        if let Heartbeat::Caller(period) = self.config.heartbeat
            && self.last_sent.elapsed() >= period
        {
            // A failed write is the reader's to notice, as for the background heartbeat.
            let _ = self.write(&heartbeat_frame());
        }
    }

    /// Tells the controller the host is alive: the protocol's heartbeat, which has no answer. A
    /// control loop calls this once a period ([`Heartbeat::Caller`]).
    pub fn heartbeat(&mut self) -> Result<(), ArmError> {
        self.ensure_up()?;
        self.write(&heartbeat_frame())
            .map_err(ArmError::Disconnected)
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), String> {
        let written = match lock_port(&self.port).as_mut() {
            Some(port) => port
                .write_all(bytes)
                .map_err(|e| format!("{}: write: {e}", self.path)),
            None => Err(format!("{}: not open", self.path)),
        };
        if written.is_ok() {
            self.last_sent = Instant::now();
        }
        written
    }

    /// The latest state sample no older than the configured staleness, waiting up to one ack timeout
    /// for one; reconnects first if the port was lost.
    pub fn state(&mut self) -> Result<WireState, ArmError> {
        self.ensure_up()?;
        self.wait_state(|_| true, self.config.ack_timeout)
    }

    /// Waits until a fresh state sample satisfies `pred`, at most `timeout`.
    pub fn wait_state(
        &mut self,
        pred: impl Fn(&WireState) -> bool,
        timeout: Duration,
    ) -> Result<WireState, ArmError> {
        let deadline = Instant::now() + timeout;
        loop {
            {
                let inner = self.shared.lock();
                if !inner.up {
                    return Err(ArmError::Disconnected(inner.down_reason.clone()));
                }
                let now = Instant::now();
                if let Some((at, s)) = &inner.latest
                    && now.duration_since(*at) <= self.config.stale_after
                    && pred(s)
                {
                    return Ok(s.clone());
                }
                if now >= deadline {
                    return Err(ArmError::Timeout(timeout.as_secs_f64()));
                }
                self.wait_changed(inner, deadline);
            }
            self.beat_if_due();
        }
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn lock_port(port: &Port) -> MutexGuard<'_, Option<Box<dyn SerialPort>>> {
    port.lock().unwrap_or_else(|p| p.into_inner())
}

/// Sends a heartbeat every `period` while a port is open, so that the controller's watchdog stays
/// quiet between commands. A failed write is left to the reader to notice.
fn heartbeat(port: Port, stop: Arc<AtomicBool>, period: Duration) {
    let bytes = heartbeat_frame();
    while !stop.load(Ordering::SeqCst) {
        std::thread::sleep(period);
        if let Some(p) = lock_port(&port).as_mut() {
            let _ = p.write_all(&bytes);
        }
    }
}

fn heartbeat_frame() -> Vec<u8> {
    HostMsg::Heartbeat
        .to_frame(UNSOLICITED)
        .encode()
        .expect("an empty payload fits")
}

/// Reads and decodes until the port fails, the link moves to a newer generation, or it is dropped.
fn read_loop(
    mut port: Box<dyn SerialPort>,
    shared: Arc<Shared>,
    stop: Arc<AtomicBool>,
    generation: u64,
) {
    let mut decoder = Decoder::new();
    let mut buf = [0u8; 4096];
    while !stop.load(Ordering::SeqCst) && shared.lock().generation == generation {
        let n = match port.read(&mut buf) {
            Ok(0) => {
                shared.mark_down(generation, "port closed".into());
                return;
            }
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::TimedOut | ErrorKind::Interrupted | ErrorKind::WouldBlock
                ) =>
            {
                continue;
            }
            Err(e) => {
                shared.mark_down(generation, format!("read: {e}"));
                return;
            }
        };
        decoder.push(&buf[..n]);
        let mut inner = shared.lock();
        if inner.generation != generation {
            return;
        }
        while let Some(decoded) = decoder.next_frame() {
            match decoded {
                Err(FrameError::BadChecksum { .. }) => inner.stats.crc_rejected += 1,
                Err(FrameError::Oversize { .. }) => inner.stats.malformed += 1,
                Ok(frame) => match CtrlMsg::from_frame(&frame) {
                    Err(_) => inner.stats.malformed += 1,
                    Ok(msg) => {
                        if let CtrlMsg::State(s) = &msg {
                            inner.latest = Some((Instant::now(), (**s).clone()));
                            if frame.seq == UNSOLICITED {
                                inner.stats.state_frames += 1;
                            }
                        }
                        if frame.seq != UNSOLICITED && inner.awaiting == Some(frame.seq) {
                            inner.response = Some(msg);
                        }
                    }
                },
            }
        }
        shared.changed.notify_all();
    }
}
