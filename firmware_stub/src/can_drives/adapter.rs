//! The adapter's end of an slcan line: what a CANable or USBtin does with the host's commands
//! (Lawicel's CAN232 command set, through the codec of `drivers::can::slcan`), on a pseudo-terminal.
//!
//! The channel must have a bit rate before it opens, and bit rate and timestamps change only while
//! it is closed; refusals are BEL, as the manual has them. A bus-off controller delivers nothing,
//! refuses transmissions and reports the SJA1000's bus-error flag in `F` until the host closes and
//! reopens the channel (the controller's reset-mode recovery).

use crate::controller::port::{Endpoint, Line};
use drivers::can::CanFrame;
use drivers::can::slcan::{Command, Decoder, Reply, StatusFlags, TIMESTAMP_WRAP_MS};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Counters of one adapter.
#[derive(Clone, Copy, Debug, Default)]
pub struct AdapterStats {
    pub commands: u64,
    pub refused: u64,
    pub delivered: u64,
    pub corrupted: u64,
    /// Times a host closed the channel (`C`): the end of a host's session.
    pub closes: u64,
}

/// One slcan adapter attached to the emulated bus.
pub struct Adapter {
    line: Line,
    decoder: Decoder,
    bitrate: bool,
    open: bool,
    listen_only: bool,
    timestamps: bool,
    bus_off: bool,
    flags: u8,
    start: Instant,
    corrupt: f64,
    rng: ChaCha8Rng,
    pub stats: AdapterStats,
}

impl Adapter {
    /// A new pty, with a link at `link` where one is given.
    pub fn open(link: Option<PathBuf>, corrupt: f64, seed: u64) -> anyhow::Result<Self> {
        let line = Endpoint::Pty { link }.open()?;
        Ok(Self {
            line,
            decoder: Decoder::new(),
            bitrate: false,
            open: false,
            listen_only: false,
            timestamps: false,
            bus_off: false,
            flags: 0,
            start: Instant::now(),
            corrupt,
            rng: ChaCha8Rng::seed_from_u64(seed),
            stats: AdapterStats::default(),
        })
    }

    /// The pty the host opens.
    pub fn name(&self) -> &std::path::Path {
        &self.line.name
    }

    /// The controller goes bus-off.
    pub fn bus_off(&mut self) {
        self.bus_off = true;
        self.flags |= StatusFlags::BUS_ERROR | StatusFlags::ERROR_PASSIVE;
    }

    fn write(&mut self, mut bytes: Vec<u8>) -> anyhow::Result<()> {
        if self.corrupt > 0.0 && bytes.len() > 1 && self.rng.random_bool(self.corrupt) {
            // A garbled byte on the serial line: slcan has no checksum, so a substitution into
            // another hex digit would pass unseen; this one always breaks the line's syntax.
            let at = self.rng.random_range(0..bytes.len() - 1);
            bytes[at] = b'#';
            self.stats.corrupted += 1;
        }
        self.line.write(&bytes)
    }

    /// Reads what the host sent within `timeout`, answers each command, and returns the frames it
    /// put on the bus.
    pub fn serve(&mut self, timeout: Duration) -> anyhow::Result<Vec<CanFrame>> {
        let mut buf = [0u8; 1024];
        let n = self.line.read(timeout, &mut buf)?;
        self.decoder.push(&buf[..n]);
        let mut frames = Vec::new();
        while let Some(line) = self.decoder.next_line() {
            let reply = match line
                .map_err(|e| e.to_string())
                .and_then(|l| Command::parse(&l).map_err(|e| e.to_string()))
            {
                Ok(None) => continue,
                Ok(Some(cmd)) => {
                    self.stats.commands += 1;
                    self.command(cmd, &mut frames)
                }
                Err(_) => Reply::Refused,
            };
            if reply == Reply::Refused {
                self.stats.refused += 1;
            }
            self.write(reply.encode())?;
        }
        Ok(frames)
    }

    fn command(&mut self, cmd: Command, frames: &mut Vec<CanFrame>) -> Reply {
        match cmd {
            Command::Bitrate(_) | Command::BitTiming { .. } if !self.open => {
                self.bitrate = true;
                Reply::Ok
            }
            Command::Timestamps(on) if !self.open => {
                self.timestamps = on;
                Reply::Ok
            }
            Command::Open | Command::ListenOnly if !self.open && self.bitrate => {
                self.open = true;
                self.listen_only = cmd == Command::ListenOnly;
                self.start = Instant::now();
                Reply::Ok
            }
            Command::Close if self.open => {
                self.open = false;
                self.stats.closes += 1;
                // Reset mode recovers a bus-off controller.
                self.bus_off = false;
                self.flags = 0;
                Reply::Ok
            }
            Command::Transmit(frame) if self.open && !self.listen_only && !self.bus_off => {
                frames.push(frame);
                Reply::Queued {
                    extended: frame.id().is_extended(),
                }
            }
            Command::ReadStatus if self.open => {
                let flags = StatusFlags(self.flags);
                // Reading clears the flags; bus-off stays until the controller is reset.
                self.flags = if self.bus_off {
                    StatusFlags::BUS_ERROR | StatusFlags::ERROR_PASSIVE
                } else {
                    0
                };
                Reply::Status(flags)
            }
            Command::Version => Reply::Version {
                hardware: 0x10,
                software: 0x19,
            },
            Command::SerialNumber => Reply::SerialNumber(*b"HV19"),
            _ => Reply::Refused,
        }
    }

    /// Hands a frame from the bus to the host.
    pub fn deliver(&mut self, frame: &CanFrame) -> anyhow::Result<()> {
        if !self.open || self.bus_off {
            return Ok(());
        }
        let timestamp_ms = self
            .timestamps
            .then(|| (self.start.elapsed().as_millis() % u128::from(TIMESTAMP_WRAP_MS)) as u16);
        self.stats.delivered += 1;
        self.write(
            Reply::Received {
                frame: *frame,
                timestamp_ms,
            }
            .encode(),
        )
    }
}
