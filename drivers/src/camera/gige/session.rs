//! A camera that outlives its losses: a [`Session`] streams from one camera, reports it lost when its
//! heartbeat goes unanswered (or its privilege is gone) and no frame comes, and reconnects when the
//! camera answers again: control privilege, the settings it was opened with, extended ids, the stream
//! channel and acquisition, and the camera clock's offset to ours (it restarts with the camera).
//!
//! The clock offset comes from the Timestamp Control latch (GigE Vision 2.x, 28.x: Timestamp Control,
//! Timestamp Value, Timestamp Tick Frequency), bracketed by two host readings; the host time of a
//! camera timestamp is then `ticks / frequency + offset`, good to the latch's round-trip time.

use super::camera::GigeCamera;
use super::gvcp::{self, reg};
use super::stream::{Frame, StreamReceiver, StreamStats};
use super::{GigeError, Result};
use std::net::SocketAddr;
use std::time::{Duration, Instant};

/// A feature value to set on (re)connection.
#[derive(Clone, Debug, PartialEq)]
pub enum Setting {
    Int(i64),
    Float(f64),
    Enum(String),
}

/// How the camera's clock maps onto the host's: `host_s = ticks / hz + offset_s`, good to
/// `uncertainty_s` (half the latch's round trip).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Clock {
    pub hz: f64,
    pub offset_s: f64,
    pub uncertainty_s: f64,
}

impl Clock {
    /// The host time (seconds since the session's epoch) of a camera timestamp.
    pub fn host_s(&self, ticks: u64) -> f64 {
        ticks as f64 / self.hz + self.offset_s
    }
}

struct Link {
    camera: GigeCamera,
    rx: StreamReceiver,
    clock: Clock,
}

/// One camera, streaming, reconnected after a loss.
pub struct Session {
    address: SocketAddr,
    exclusive: bool,
    settings: Vec<(String, Setting)>,
    extended_ids: bool,
    epoch: Instant,
    link: Option<Link>,
    /// Counters of the links before the current one.
    past: StreamStats,
    reconnects: u64,
}

impl Session {
    /// Opens `address`, applies `settings` in order, turns extended ids on if asked and starts the
    /// stream. `epoch` is the host time zero of [`Session::clock`] (share it between cameras whose
    /// frames are to be compared).
    pub fn open(
        address: SocketAddr,
        exclusive: bool,
        settings: &[(&str, Setting)],
        extended_ids: bool,
        epoch: Instant,
    ) -> Result<Self> {
        let mut s = Self {
            address,
            exclusive,
            settings: settings
                .iter()
                .map(|(n, v)| (n.to_string(), v.clone()))
                .collect(),
            extended_ids,
            epoch,
            link: None,
            past: StreamStats::default(),
            reconnects: 0,
        };
        s.link = Some(s.connect()?);
        Ok(s)
    }

    fn connect(&self) -> Result<Link> {
        let mut camera = GigeCamera::open(self.address, self.exclusive)?;
        for (name, v) in &self.settings {
            match v {
                Setting::Int(i) => camera.set_int(name, *i)?,
                Setting::Float(f) => camera.set_float(name, *f)?,
                Setting::Enum(e) => camera.set_enum(name, e)?,
            }
        }
        if self.extended_ids {
            camera.set_extended_ids(true)?;
        }
        let clock = self.sync_clock(&camera)?;
        let rx = camera.start_stream()?;
        Ok(Link { camera, rx, clock })
    }

    /// Latches the camera's clock between two host readings (spec 28.x Timestamp Control).
    fn sync_clock(&self, camera: &GigeCamera) -> Result<Clock> {
        let c = camera.control();
        let hz = (u64::from(c.read_reg(reg::TIMESTAMP_FREQ_HIGH)?) << 32)
            | u64::from(c.read_reg(reg::TIMESTAMP_FREQ_LOW)?);
        if hz == 0 {
            return Err(GigeError::Other(format!(
                "{}: timestamp tick frequency 0",
                self.address
            )));
        }
        let before = self.epoch.elapsed().as_secs_f64();
        c.write_reg(reg::TIMESTAMP_CONTROL, gvcp::TIMESTAMP_LATCH)?;
        let after = self.epoch.elapsed().as_secs_f64();
        let ticks = (u64::from(c.read_reg(reg::TIMESTAMP_LATCHED_HIGH)?) << 32)
            | u64::from(c.read_reg(reg::TIMESTAMP_LATCHED_LOW)?);
        let hz = hz as f64;
        Ok(Clock {
            hz,
            offset_s: (before + after) / 2.0 - ticks as f64 / hz,
            uncertainty_s: (after - before) / 2.0,
        })
    }

    /// The camera's address.
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    /// Whether the camera is connected now.
    pub fn is_connected(&self) -> bool {
        self.link.is_some()
    }

    /// How many times the camera was reconnected after a loss.
    pub fn reconnects(&self) -> u64 {
        self.reconnects
    }

    /// The stream counters over every link so far.
    pub fn stats(&self) -> StreamStats {
        self.past + self.link.as_ref().map(|l| l.rx.stats()).unwrap_or_default()
    }

    /// Host time now, seconds since the epoch the session was opened with.
    pub fn host_now_s(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    /// The current link's clock mapping, if connected.
    pub fn clock(&self) -> Option<Clock> {
        self.link.as_ref().map(|l| l.clock)
    }

    fn lost(&mut self, why: String) -> GigeError {
        if let Some(l) = self.link.take() {
            self.past = self.past + l.rx.stats();
        }
        GigeError::Lost(format!("{}: {why}", self.address))
    }

    /// Connects again if the camera was lost; an error while it still does not answer.
    pub fn ensure_connected(&mut self) -> Result<()> {
        if self.link.is_some() {
            return Ok(());
        }
        match self.connect() {
            Ok(l) => {
                self.link = Some(l);
                self.reconnects += 1;
                Ok(())
            }
            Err(e) => Err(GigeError::Lost(format!(
                "{}: not back yet ({e})",
                self.address
            ))),
        }
    }

    /// Executes a Command feature (e.g. TriggerSoftware), reconnecting first if needed.
    pub fn execute(&mut self, name: &str) -> Result<()> {
        self.ensure_connected()?;
        let link = self.link.as_mut().expect("connected above");
        match link.camera.execute(name) {
            // Silence, or a refusal because our privilege is gone (the camera restarted or timed
            // us out): either way this link is over.
            Err(
                e @ (GigeError::NoAnswer(..)
                | GigeError::Status {
                    status: gvcp::status::ACCESS_DENIED,
                    ..
                }),
            ) => Err(self.lost(e.to_string())),
            r => r,
        }
    }

    /// The next complete frame within `timeout`. A camera found lost is reported as
    /// [`GigeError::Lost`]; the next call tries to reconnect.
    pub fn next_frame(&mut self, timeout: Duration) -> Result<Frame> {
        self.ensure_connected()?;
        let link = self.link.as_mut().expect("connected above");
        match link.rx.next_frame(timeout) {
            Ok(f) => Ok(f),
            Err(e) if link.camera.control().is_lost() => Err(self.lost(e.to_string())),
            Err(e) => Err(e),
        }
    }

    /// Gives a frame's buffer back to the current link's receiver.
    pub fn recycle(&mut self, frame: Frame) {
        if let Some(l) = self.link.as_mut() {
            l.rx.recycle(frame);
        }
    }
}
