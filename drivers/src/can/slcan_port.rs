//! A serial-line CAN adapter (CANable, USBtin, CANUSB and friends) speaking slcan over `serialport`.
//!
//! Opening follows the CAN232 manual's sequence: flush the adapter's input with bare CRs, close the
//! channel (`C`; an adapter already closed refuses it with BEL, which is fine), set the bit rate (`Sn`),
//! switch timestamps (`Zn`, only while closed), open (`O`). Each setup command waits for its CR or BEL;
//! frames that arrive meanwhile are kept for [`CanBus::receive`]. Transmissions do not wait for the
//! adapter's `z`/`Z`: the host keeps the line busy as a SocketCAN queue would. slcan adapters have no
//! identifier filter of SocketCAN's kind (`M`/`m` are SJA1000 acceptance registers, base frames only),
//! so filters are applied here. Works on a pseudo-terminal, where the line rate is ignored.

use super::slcan::{Bitrate, Command, Decoder, Reply, SlcanError, StatusFlags};
use super::{BusError, BusState, CanBus, CanError, CanEvent, CanFilter, CanFrame, passes};
use serialport::SerialPort;
use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::path::Path;
use std::time::{Duration, Instant};

/// How an slcan adapter is opened.
#[derive(Clone, Copy, Debug)]
pub struct SlcanConfig {
    pub bitrate: Bitrate,
    /// The serial line's rate (a USB CDC adapter or a pty ignores it).
    pub tty_baud: u32,
    /// Ask for the adapter's millisecond timestamps (`Z1`).
    pub timestamps: bool,
    /// How long a setup command waits for its answer.
    pub reply_timeout: Duration,
}

impl Default for SlcanConfig {
    fn default() -> Self {
        Self {
            bitrate: Bitrate::M1,
            tty_baud: 115_200,
            timestamps: true,
            reply_timeout: Duration::from_millis(500),
        }
    }
}

/// Counters of one adapter.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SlcanStats {
    pub sent: u64,
    pub received: u64,
    /// Transmissions the adapter confirmed (`z`/`Z`).
    pub queued: u64,
    /// Lines that were not slcan, dropped.
    pub malformed: u64,
    /// Commands the adapter refused (BEL) outside the setup sequence.
    pub refused: u64,
}

/// An open slcan adapter.
pub struct SlcanBus {
    port: Box<dyn SerialPort>,
    name: String,
    decoder: Decoder,
    queue: VecDeque<CanEvent>,
    filters: Vec<CanFilter>,
    stats: SlcanStats,
    open: bool,
}

impl SlcanBus {
    /// Opens the adapter at `path` and its CAN channel at `config.bitrate`.
    pub fn open(path: &Path, config: SlcanConfig) -> Result<Self, CanError> {
        let name = format!("slcan:{}", path.display());
        let port = serialport::new(path.to_string_lossy(), config.tty_baud)
            .timeout(Duration::from_millis(10))
            .open()
            .map_err(|e| CanError::Unavailable {
                bus: name.clone(),
                reason: e.to_string(),
            })?;
        let mut bus = Self {
            port,
            name,
            decoder: Decoder::new(),
            queue: VecDeque::new(),
            filters: Vec::new(),
            stats: SlcanStats::default(),
            open: false,
        };
        bus.write(b"\r\r\r")?;
        bus.drain(Duration::from_millis(50))?;
        bus.command(Command::Close, config.reply_timeout)?;
        bus.expect_ok(Command::Bitrate(config.bitrate), config.reply_timeout)?;
        bus.expect_ok(Command::Timestamps(config.timestamps), config.reply_timeout)?;
        bus.expect_ok(Command::Open, config.reply_timeout)?;
        bus.open = true;
        Ok(bus)
    }

    pub fn stats(&self) -> SlcanStats {
        self.stats
    }

    /// The adapter's hardware and software versions (`V`).
    pub fn version(&mut self, timeout: Duration) -> Result<(u8, u8), CanError> {
        match self.command(Command::Version, timeout)? {
            Reply::Version { hardware, software } => Ok((hardware, software)),
            other => Err(self.unexpected(Command::Version, &other)),
        }
    }

    /// The status flags (`F`), which clears them in the adapter.
    pub fn status(&mut self, timeout: Duration) -> Result<StatusFlags, CanError> {
        match self.command(Command::ReadStatus, timeout)? {
            Reply::Status(flags) => Ok(flags),
            other => Err(self.unexpected(Command::ReadStatus, &other)),
        }
    }

    /// Closes the CAN channel (`C`); the adapter stays attached.
    pub fn close(&mut self) -> Result<(), CanError> {
        self.open = false;
        self.expect_ok(Command::Close, Duration::from_millis(500))
    }

    fn unexpected(&self, cmd: Command, reply: &Reply) -> CanError {
        CanError::Adapter {
            bus: self.name.clone(),
            message: format!("answered {reply:?} to {cmd:?}"),
        }
    }

    fn expect_ok(&mut self, cmd: Command, timeout: Duration) -> Result<(), CanError> {
        match self.command(cmd, timeout)? {
            Reply::Ok => Ok(()),
            Reply::Refused => Err(CanError::Adapter {
                bus: self.name.clone(),
                message: format!("refused {cmd:?} (BEL)"),
            }),
            other => Err(self.unexpected(cmd, &other)),
        }
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), CanError> {
        self.port
            .write_all(bytes)
            .and_then(|()| self.port.flush())
            .map_err(|source| CanError::Io {
                bus: self.name.clone(),
                what: "write",
                source,
            })
    }

    /// Reads what the line has within `timeout` into the decoder; false on timeout.
    fn fill(&mut self, timeout: Duration) -> Result<bool, CanError> {
        let mut buf = [0u8; 512];
        self.port
            .set_timeout(timeout.max(Duration::from_millis(1)))
            .map_err(|e| CanError::Unavailable {
                bus: self.name.clone(),
                reason: e.to_string(),
            })?;
        match self.port.read(&mut buf) {
            Ok(0) => Err(CanError::Closed {
                bus: self.name.clone(),
            }),
            Ok(n) => {
                self.decoder.push(&buf[..n]);
                Ok(true)
            }
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => Ok(false),
            Err(e) if e.kind() == ErrorKind::Interrupted => Ok(true),
            Err(source) => Err(CanError::Io {
                bus: self.name.clone(),
                what: "read",
                source,
            }),
        }
    }

    /// Drops whatever the adapter says for `quiet` (answers to the flushing CRs).
    fn drain(&mut self, quiet: Duration) -> Result<(), CanError> {
        while self.fill(quiet)? {
            while self.decoder.next_line().is_some() {}
        }
        while self.decoder.next_line().is_some() {}
        Ok(())
    }

    /// The next reply line, frames kept in the queue; a garbage line is an error naming it.
    fn next_reply(&mut self) -> Option<Result<Reply, SlcanError>> {
        let line = match self.decoder.next_line()? {
            Ok(line) => line,
            Err(e) => return Some(Err(e)),
        };
        Some(Reply::parse(&line))
    }

    /// Sends a setup command and waits for its answer.
    fn command(&mut self, cmd: Command, timeout: Duration) -> Result<Reply, CanError> {
        self.write(&cmd.encode())?;
        let deadline = Instant::now() + timeout;
        loop {
            while let Some(reply) = self.next_reply() {
                match reply {
                    Ok(Reply::Received {
                        frame,
                        timestamp_ms,
                    }) => self.keep(frame, timestamp_ms),
                    Ok(Reply::Queued { .. }) => self.stats.queued += 1,
                    Ok(reply) => return Ok(reply),
                    Err(e) => {
                        return Err(CanError::Adapter {
                            bus: self.name.clone(),
                            message: format!("answered garbage to {cmd:?}: {e}"),
                        });
                    }
                }
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(CanError::Adapter {
                    bus: self.name.clone(),
                    message: format!("no answer to {cmd:?} within {timeout:?}"),
                });
            }
            self.fill(deadline - now)?;
        }
    }

    fn keep(&mut self, frame: CanFrame, timestamp_ms: Option<u16>) {
        self.stats.received += 1;
        if passes(&self.filters, frame.id()) {
            self.queue.push_back(CanEvent::Frame {
                frame,
                timestamp: timestamp_ms.map(|ms| Duration::from_millis(ms.into())),
            });
        }
    }
}

impl Drop for SlcanBus {
    fn drop(&mut self) {
        if self.open {
            let _ = self.write(&Command::Close.encode());
        }
    }
}

impl CanBus for SlcanBus {
    fn name(&self) -> &str {
        &self.name
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        if !self.open {
            return Err(CanError::Closed {
                bus: self.name.clone(),
            });
        }
        self.write(&Command::Transmit(*frame).encode())?;
        self.stats.sent += 1;
        Ok(())
    }

    fn receive(&mut self, timeout: Duration) -> Result<Option<CanEvent>, CanError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(event) = self.queue.pop_front() {
                return Ok(Some(event));
            }
            while let Some(reply) = self.next_reply() {
                match reply {
                    Ok(Reply::Received {
                        frame,
                        timestamp_ms,
                    }) => self.keep(frame, timestamp_ms),
                    Ok(Reply::Queued { .. }) | Ok(Reply::Ok) => self.stats.queued += 1,
                    Ok(Reply::Refused) => {
                        self.stats.refused += 1;
                        self.queue.push_back(CanEvent::Error(BusError::Refused));
                    }
                    Ok(_) | Err(_) => self.stats.malformed += 1,
                }
                if !self.queue.is_empty() {
                    break;
                }
            }
            if let Some(event) = self.queue.pop_front() {
                return Ok(Some(event));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            self.fill(deadline - now)?;
        }
    }

    fn set_filters(&mut self, filters: &[CanFilter]) -> Result<(), CanError> {
        self.filters = filters.to_vec();
        Ok(())
    }

    /// From the status flags: bus error (an adapter's bus-off), error passive, error warning.
    fn state(&mut self) -> Result<BusState, CanError> {
        let flags = self.status(Duration::from_millis(500))?;
        Ok(if flags.has(StatusFlags::BUS_ERROR) {
            BusState::BusOff
        } else if flags.has(StatusFlags::ERROR_PASSIVE) {
            BusState::ErrorPassive
        } else if flags.has(StatusFlags::ERROR_WARNING) {
            BusState::ErrorWarning
        } else {
            BusState::ErrorActive
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::CanId;
    use crate::can::slcan::Line;
    use std::fs::File;
    use std::os::fd::FromRawFd;

    /// A pty pair: the adapter's end (the master) and the path the host opens.
    fn pty() -> (File, std::path::PathBuf) {
        let (mut master, mut slave) = (0, 0);
        let mut name = [0 as libc::c_char; 128];
        // SAFETY: openpty writes two descriptors and a NUL-terminated name into the buffers given.
        let rc = unsafe {
            libc::openpty(
                &mut master,
                &mut slave,
                name.as_mut_ptr(),
                std::ptr::null(),
                std::ptr::null(),
            )
        };
        assert_eq!(rc, 0, "openpty");
        // SAFETY: name is NUL-terminated by openpty; master is a descriptor we now own.
        let path = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }
            .to_string_lossy()
            .into_owned();
        let master = unsafe { File::from_raw_fd(master) };
        // The slave stays open (leaked into the test process) so that the line never hangs up.
        let _ = slave;
        (master, path.into())
    }

    /// An adapter that answers each line with `answer(line)`, until the host closes.
    fn adapter(mut port: File, answer: fn(&Line) -> Vec<u8>) -> std::thread::JoinHandle<Vec<Line>> {
        std::thread::spawn(move || {
            let mut seen = Vec::new();
            let mut d = Decoder::new();
            let mut buf = [0u8; 256];
            while let Ok(n) = port.read(&mut buf) {
                if n == 0 {
                    break;
                }
                d.push(&buf[..n]);
                while let Some(Ok(line)) = d.next_line() {
                    let reply = answer(&line);
                    let closing = line.body == b"C" && seen.iter().any(|l: &Line| l.body == b"O");
                    seen.push(line);
                    if port.write_all(&reply).is_err() || closing {
                        return seen;
                    }
                }
            }
            seen
        })
    }

    #[test]
    fn opens_in_the_manuals_order_and_sends_frames() {
        let (master, path) = pty();
        let peer = adapter(master, |line| match line.body.first() {
            None => Vec::new(),
            Some(b't') => b"z\r".to_vec(),
            Some(_) => b"\r".to_vec(),
        });
        let mut bus = SlcanBus::open(&path, SlcanConfig::default()).unwrap();
        let f = CanFrame::new(CanId::Standard(0x000), &[0x01, 0x00]).unwrap();
        bus.send(&f).unwrap();
        drop(bus);
        let seen: Vec<Vec<u8>> = peer
            .join()
            .unwrap()
            .into_iter()
            .map(|l| l.body)
            .filter(|b| !b.is_empty())
            .collect();
        assert_eq!(
            seen,
            vec![
                b"C".to_vec(),
                b"S8".to_vec(),
                b"Z1".to_vec(),
                b"O".to_vec(),
                b"t00020100".to_vec(),
                b"C".to_vec()
            ]
        );
    }

    #[test]
    fn an_adapter_that_answers_garbage_is_named() {
        let (master, path) = pty();
        let _peer = adapter(master, |line| {
            if line.body.is_empty() {
                Vec::new()
            } else {
                b"?!garbage\r".to_vec()
            }
        });
        let err = SlcanBus::open(&path, SlcanConfig::default())
            .err()
            .expect("garbage must not open");
        let msg = err.to_string();
        assert!(
            msg.starts_with(&format!("slcan:{}", path.display())),
            "{msg}"
        );
        assert!(msg.contains("answered garbage to Close"), "{msg}");
        assert!(msg.contains("garbage"), "{msg}");
    }

    #[test]
    fn an_adapter_that_refuses_the_bit_rate_is_named() {
        let (master, path) = pty();
        let _peer = adapter(master, |line| match line.body.first() {
            None => Vec::new(),
            Some(b'S') => vec![0x07],
            Some(_) => b"\r".to_vec(),
        });
        let err = SlcanBus::open(&path, SlcanConfig::default()).err().unwrap();
        assert!(
            err.to_string().contains("refused Bitrate(M1) (BEL)"),
            "{err}"
        );
    }
}
