//! The controller's end of the serial line: a pseudo-terminal it creates, or a device it is given.
//!
//! A pty stands in for a USB serial adapter: `--pty` prints `pty: /dev/pts/N` on stdout, and with
//! `--link PATH` also points a symbolic link at it, the way udev names a device by id. A simulated
//! disconnect closes the pty (the host's reads fail, as when a cable is pulled) and removes the link; the
//! reconnection opens a new pty and re-points the link, so a host that opens the link finds it again.
//! The stub keeps the pty's slave end open itself, so the line stays up while no host is attached.

use anyhow::Context;
use nix::fcntl::{FcntlArg, OFlag, fcntl};
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use std::fs::File;
use std::io::{ErrorKind, Read, Write};
use std::os::fd::{AsFd, AsRawFd, OwnedFd};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Where the controller serves.
#[derive(Clone, Debug)]
pub enum Endpoint {
    Pty { link: Option<PathBuf> },
    Device(PathBuf),
}

/// An open line.
pub struct Line {
    file: File,
    /// The pty's slave end, held so that the master never sees a hang-up.
    _slave: Option<OwnedFd>,
    /// What the host opens: the pty's slave device, or the device served on.
    pub name: PathBuf,
    /// Frames dropped because the host was not reading (the line's buffer was full).
    pub overflowed: u64,
}

fn set_raw(fd: impl AsFd) -> nix::Result<()> {
    let mut t = tcgetattr(&fd)?;
    cfmakeraw(&mut t);
    tcsetattr(&fd, SetArg::TCSANOW, &t)
}

impl Endpoint {
    /// Opens the line; for a pty, also makes the link.
    pub fn open(&self) -> anyhow::Result<Line> {
        match self {
            Endpoint::Pty { link } => {
                let pty = nix::pty::openpty(None, None).context("openpty")?;
                set_raw(&pty.slave).context("raw mode on the pty")?;
                let name = nix::unistd::ttyname(&pty.slave).context("ttyname of the pty")?;
                let flags =
                    OFlag::from_bits_truncate(fcntl(pty.master.as_raw_fd(), FcntlArg::F_GETFL)?);
                fcntl(
                    pty.master.as_raw_fd(),
                    FcntlArg::F_SETFL(flags | OFlag::O_NONBLOCK),
                )?;
                if let Some(link) = link {
                    remove_link(link);
                    std::os::unix::fs::symlink(&name, link).with_context(|| {
                        format!("link {} -> {}", link.display(), name.display())
                    })?;
                }
                Ok(Line {
                    file: File::from(pty.master),
                    _slave: Some(pty.slave),
                    name,
                    overflowed: 0,
                })
            }
            Endpoint::Device(path) => {
                let file = std::fs::OpenOptions::new()
                    .read(true)
                    .write(true)
                    .custom_flags(libc_flags())
                    .open(path)
                    .with_context(|| format!("{}", path.display()))?;
                // A plain file or FIFO has no line settings; a tty must be raw.
                if let Err(e) = set_raw(&file)
                    && e != nix::errno::Errno::ENOTTY
                {
                    return Err(e).with_context(|| format!("raw mode on {}", path.display()));
                }
                Ok(Line {
                    file,
                    _slave: None,
                    name: path.clone(),
                    overflowed: 0,
                })
            }
        }
    }

    /// Undoes what `open` made visible (the link), as a device that disappears would.
    pub fn unplug(&self) {
        if let Endpoint::Pty { link: Some(link) } = self {
            remove_link(link);
        }
    }
}

fn libc_flags() -> i32 {
    (OFlag::O_NOCTTY | OFlag::O_NONBLOCK).bits()
}

fn remove_link(link: &Path) {
    if link.is_symlink() {
        let _ = std::fs::remove_file(link);
    }
}

impl Line {
    /// Waits up to `timeout` for input and returns what was read (empty on timeout).
    pub fn read(&mut self, timeout: Duration, buf: &mut [u8]) -> anyhow::Result<usize> {
        // Round up: waking a little late costs nothing, since deadlines are absolute.
        let ms = timeout.as_micros().div_ceil(1000).min(u128::from(u16::MAX)) as u16;
        let mut fds = [PollFd::new(self.file.as_fd(), PollFlags::POLLIN)];
        match poll(&mut fds, PollTimeout::from(ms)) {
            Ok(0) | Err(nix::errno::Errno::EINTR) => return Ok(0),
            Ok(_) => {}
            Err(e) => return Err(e).context("poll"),
        }
        match self.file.read(buf) {
            Ok(n) => Ok(n),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => Ok(0),
            Err(e) => Err(e).context("read"),
        }
    }

    /// Writes one frame, or drops it if the line's buffer is full (nobody is reading): a UART
    /// transmits whether or not anyone listens, and a stale state sample is worth nothing.
    pub fn write(&mut self, frame: &[u8]) -> anyhow::Result<()> {
        match self.file.write(frame) {
            Ok(n) if n == frame.len() => Ok(()),
            Ok(_) => {
                self.overflowed += 1;
                Ok(())
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                self.overflowed += 1;
                Ok(())
            }
            Err(e) => Err(e).context("write"),
        }
    }
}
