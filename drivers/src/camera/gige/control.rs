//! A GVCP control channel to one camera (GigE Vision 2.x, 15.3 and chapter 16).
//!
//! One command is in flight at a time (spec 15.3: a device handles one command at a time, the host waits
//! for its ack); each gets the next non-zero request id and is retried on silence. A PENDING_ACK
//! (spec 16.9) extends the wait by the time it announces without counting as a retry. Privilege
//! (CCP register, spec 28.x) is taken on [`ControlChannel::take_control`] and kept by a heartbeat thread
//! that reads the CCP at a third of the camera's heartbeat timeout (spec 15.4); it is released on drop.
//! A heartbeat that gets no answer marks the camera lost ([`ControlChannel::is_lost`]) until one does.

use super::gvcp::{self, AckOutcome, ccp, code, reg, status};
use super::{GigeError, Result};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long to wait for each try and how often to try.
#[derive(Clone, Copy, Debug)]
pub struct Timing {
    pub timeout: Duration,
    pub retries: u32,
}

impl Default for Timing {
    fn default() -> Self {
        Self {
            timeout: Duration::from_millis(200),
            retries: 3,
        }
    }
}

/// The socket and request counter, shared with the heartbeat thread.
struct Link {
    socket: UdpSocket,
    peer: SocketAddr,
    req_id: u16,
    timing: Timing,
    buf: Vec<u8>,
}

impl Link {
    fn next_id(&mut self) -> u16 {
        // Request id 0 is reserved (spec 15.3.1).
        self.req_id = self.req_id.wrapping_add(1).max(1);
        self.req_id
    }

    /// Sends one command and waits for its ack; returns the ack payload.
    fn transact(
        &mut self,
        name: &'static str,
        command: u16,
        answer: u16,
        payload: &[u8],
    ) -> Result<Vec<u8>> {
        let id = self.next_id();
        let raw = gvcp::encode_cmd(gvcp::FLAG_ACK_REQUIRED, command, id, payload);
        for _ in 0..self.timing.retries {
            self.socket.send_to(&raw, self.peer)?;
            let mut deadline = Instant::now() + self.timing.timeout;
            loop {
                let now = Instant::now();
                if now >= deadline {
                    break;
                }
                self.socket.set_read_timeout(Some(deadline - now))?;
                self.buf.resize(1500, 0);
                let n = match self.socket.recv_from(&mut self.buf) {
                    Ok((n, from)) if from == self.peer => n,
                    Ok(_) => continue,
                    Err(e) if is_timeout(&e) => break,
                    Err(e) => return Err(e.into()),
                };
                match gvcp::interpret_ack(&self.buf[..n], id, name, answer) {
                    AckOutcome::Ignore => {}
                    AckOutcome::Pending(ms) => {
                        deadline = Instant::now()
                            + Duration::from_millis(u64::from(ms))
                            + self.timing.timeout;
                    }
                    AckOutcome::Done(r) => return r.map(<[u8]>::to_vec),
                }
            }
        }
        Err(GigeError::NoAnswer(self.peer, self.timing.retries))
    }

    fn read_regs(&mut self, addrs: &[u32]) -> Result<Vec<u32>> {
        let payload: Vec<u8> = addrs.iter().flat_map(|a| a.to_be_bytes()).collect();
        let ack = self.transact("READREG", code::READREG_CMD, code::READREG_ACK, &payload)?;
        gvcp::readreg_values(&ack, addrs.len())
    }
}

fn is_timeout(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
    )
}

/// A control channel: register and memory access, privilege and heartbeat.
pub struct ControlChannel {
    link: Arc<Mutex<Link>>,
    peer: SocketAddr,
    heartbeat: Option<(Arc<AtomicBool>, JoinHandle<()>)>,
    lost: Arc<AtomicBool>,
}

impl ControlChannel {
    /// Opens a channel from an ephemeral loopback-or-any port to the camera's GVCP port.
    pub fn connect(peer: SocketAddr, timing: Timing) -> Result<Self> {
        let local: SocketAddr = if peer.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        }
        .parse()
        .expect("literal address");
        let socket = UdpSocket::bind(local)?;
        // Connected, so that the kernel picks the interface towards the camera and local_addr() names it.
        socket.connect(peer)?;
        Ok(Self {
            link: Arc::new(Mutex::new(Link {
                socket,
                peer,
                req_id: 0,
                timing,
                buf: vec![0; 1500],
            })),
            peer,
            heartbeat: None,
            lost: Arc::new(AtomicBool::new(false)),
        })
    }

    /// The camera's control address.
    pub fn peer(&self) -> SocketAddr {
        self.peer
    }

    /// The local address the camera answers to (also the right host address for its stream channel).
    pub fn local_addr(&self) -> Result<SocketAddr> {
        Ok(self.lock().socket.local_addr()?)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Link> {
        // A poisoned lock only means the heartbeat thread panicked mid-transaction; the link is still usable.
        self.link.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// READREG of one register (spec 16.3).
    pub fn read_reg(&self, addr: u32) -> Result<u32> {
        Ok(self.lock().read_regs(&[addr])?[0])
    }

    /// WRITEREG of one register (spec 16.4).
    pub fn write_reg(&self, addr: u32, value: u32) -> Result<()> {
        let mut p = addr.to_be_bytes().to_vec();
        p.extend_from_slice(&value.to_be_bytes());
        let ack = self
            .lock()
            .transact("WRITEREG", code::WRITEREG_CMD, code::WRITEREG_ACK, &p)?;
        if ack.len() != 4 || gvcp::be16(&ack, 2) != 1 {
            return Err(GigeError::Malformed(format!(
                "WRITEREG_ACK {ack:02x?}: one register not written"
            )));
        }
        Ok(())
    }

    /// READMEM (spec 16.5) of any length, in chunks of at most 536 bytes; lengths round up to 4 on the wire.
    pub fn read_mem(&self, addr: u32, out: &mut [u8]) -> Result<()> {
        let mut link = self.lock();
        let mut done = 0;
        while done < out.len() {
            let want = (out.len() - done).min(gvcp::MAX_MEM_CHUNK);
            let asked = want.div_ceil(4) * 4;
            let a = addr.checked_add(done as u32).ok_or_else(|| {
                GigeError::Other(format!("READMEM past 0xffffffff from 0x{addr:08x}"))
            })?;
            let mut p = a.to_be_bytes().to_vec();
            p.extend_from_slice(&0u16.to_be_bytes());
            p.extend_from_slice(&(asked as u16).to_be_bytes());
            let ack = link.transact("READMEM", code::READMEM_CMD, code::READMEM_ACK, &p)?;
            let data = gvcp::readmem_data(&ack, a, asked)?;
            out[done..done + want].copy_from_slice(&data[..want]);
            done += want;
        }
        Ok(())
    }

    /// WRITEMEM (spec 16.6); `data` must be a multiple of 4 bytes (the spec's alignment).
    pub fn write_mem(&self, addr: u32, data: &[u8]) -> Result<()> {
        if !data.len().is_multiple_of(4) {
            return Err(GigeError::Other(format!(
                "WRITEMEM of {} bytes: not a multiple of 4",
                data.len()
            )));
        }
        let mut link = self.lock();
        for (i, chunk) in data.chunks(gvcp::MAX_MEM_CHUNK).enumerate() {
            let a = addr + (i * gvcp::MAX_MEM_CHUNK) as u32;
            let mut p = a.to_be_bytes().to_vec();
            p.extend_from_slice(chunk);
            link.transact("WRITEMEM", code::WRITEMEM_CMD, code::WRITEMEM_ACK, &p)?;
        }
        Ok(())
    }

    /// Takes control privilege (`exclusive` or shared control, spec 28.x CCP) and starts the heartbeat.
    ///
    /// A camera controlled by another host answers ACCESS_DENIED or stays silent; both are "in use".
    pub fn take_control(&mut self, exclusive: bool) -> Result<()> {
        let bits = if exclusive {
            ccp::EXCLUSIVE
        } else {
            ccp::CONTROL
        };
        match self.write_reg(reg::CCP, bits) {
            Ok(()) => {}
            Err(GigeError::Status {
                status: status::ACCESS_DENIED,
                ..
            }) => {
                return Err(GigeError::InUse(format!(
                    "{} refused control: another host holds it",
                    self.peer
                )));
            }
            Err(GigeError::NoAnswer(..)) => {
                return Err(GigeError::InUse(format!(
                    "{} did not answer the privilege request",
                    self.peer
                )));
            }
            Err(e) => return Err(e),
        }
        let timeout_ms = self
            .read_reg(reg::HEARTBEAT_TIMEOUT)
            .unwrap_or(3000)
            .clamp(300, 60_000);
        let period = Duration::from_millis(u64::from(timeout_ms) / 3);
        let stop = Arc::new(AtomicBool::new(false));
        let (link, flag, lost) = (
            Arc::clone(&self.link),
            Arc::clone(&stop),
            Arc::clone(&self.lost),
        );
        let handle = std::thread::spawn(move || {
            let mut last = Instant::now();
            while !flag.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(20));
                if last.elapsed() >= period {
                    let mut l = link.lock().unwrap_or_else(|p| p.into_inner());
                    // A heartbeat without answer (after the link's retries) means the camera is gone
                    // or unreachable; one that is answered, that it is back. Our privilege may have
                    // expired meanwhile: the CCP read says whether we still hold it.
                    let held = l
                        .read_regs(&[reg::CCP])
                        .map(|v| v[0] & (ccp::EXCLUSIVE | ccp::CONTROL) != 0);
                    lost.store(!matches!(held, Ok(true)), Ordering::Relaxed);
                    last = Instant::now();
                }
            }
        });
        self.heartbeat = Some((stop, handle));
        Ok(())
    }

    /// Whether the last heartbeat went unanswered, or found our privilege gone (the camera restarted
    /// or timed us out): the camera is lost to this channel and must be opened again.
    pub fn is_lost(&self) -> bool {
        self.lost.load(Ordering::Relaxed)
    }

    /// Stops the heartbeat and gives control back (writes 0 to the CCP).
    pub fn release_control(&mut self) -> Result<()> {
        if let Some((stop, handle)) = self.heartbeat.take() {
            stop.store(true, Ordering::Relaxed);
            let _ = handle.join();
            self.write_reg(reg::CCP, 0)?;
        }
        Ok(())
    }
}

impl Drop for ControlChannel {
    fn drop(&mut self) {
        let _ = self.release_control();
    }
}
