//! The GVCP side of the emulated camera (GigE Vision 2.x, chapters 15 and 16): discovery, register and
//! memory access, control channel privilege (CCP, spec 28.x) kept by the heartbeat (spec 15.4), and
//! PACKETRESEND_CMD (spec 16.7).
//!
//! A datagram with the 0x42 key but a malformed body gets an error acknowledge; one without the key is
//! discarded (spec 15.3.1). Nothing a host sends can panic the device.

use super::bootstrap::Effect;
use super::stream::{self, Shared, lock};
use drivers::camera::gige::gvcp::{self, ccp, code, reg, status};
use std::net::{SocketAddr, UdpSocket};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Most registers in one READREG/WRITEREG (spec 16.3: 540 bytes of payload).
const MAX_REGS: usize = 135;
/// Software triggers queued at most; more, while the stream thread lags, are ignored as a camera
/// ignores a trigger during its readout (trigger overlap off).
const MAX_QUEUED_TRIGGERS: usize = 16;

/// The host holding the control channel.
struct Controller {
    addr: SocketAddr,
    exclusive: bool,
    last_seen: Instant,
}

/// The GVCP server.
pub struct Server<'a> {
    pub socket: UdpSocket,
    pub stream_socket: UdpSocket,
    pub shared: &'a Mutex<Shared>,
    controller: Option<Controller>,
}

type Reply = std::result::Result<Vec<u8>, u16>;

fn be32(b: &[u8], at: usize) -> u32 {
    u32::from_be_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

impl<'a> Server<'a> {
    pub fn new(socket: UdpSocket, stream_socket: UdpSocket, shared: &'a Mutex<Shared>) -> Self {
        Self {
            socket,
            stream_socket,
            shared,
            controller: None,
        }
    }

    /// Serves until `stop` is set or an I/O error other than a timeout.
    pub fn run(&mut self, stop: &AtomicBool) -> std::io::Result<()> {
        self.socket
            .set_read_timeout(Some(Duration::from_millis(50)))?;
        let mut buf = vec![0u8; 2048];
        while !stop.load(Ordering::Relaxed) {
            self.check_heartbeat();
            let (n, from) = match self.socket.recv_from(&mut buf) {
                Ok(r) => r,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::ConnectionRefused
                    ) =>
                {
                    continue;
                }
                Err(e) => return Err(e),
            };
            if let Some(ack) = self.handle(&buf[..n], from) {
                let _ = self.socket.send_to(&ack, from);
            }
        }
        Ok(())
    }

    /// A controller silent for longer than the heartbeat timeout loses its privilege, and the stream
    /// channel closes (spec 15.4).
    fn check_heartbeat(&mut self) {
        let Some(c) = &self.controller else { return };
        let mut s = lock(self.shared);
        let timeout = Duration::from_millis(u64::from(s.mem.value(reg::HEARTBEAT_TIMEOUT)));
        if c.last_seen.elapsed() > timeout {
            self.controller = None;
            s.acquiring = false;
            let _ = s.mem.set(reg::CCP, 0);
            let _ = s.mem.set(reg::SCP0_HOST_PORT, 0);
        }
    }

    /// One datagram in, at most one acknowledge out; none from a lost camera.
    pub fn handle(&mut self, raw: &[u8], from: SocketAddr) -> Option<Vec<u8>> {
        if lock(self.shared).lost {
            return None;
        }
        let cmd = match gvcp::parse_cmd(raw) {
            Ok(c) => c,
            Err(_) if raw.len() >= 8 && raw[0] == 0x42 => {
                let command = u16::from_be_bytes([raw[2], raw[3]]);
                let id = u16::from_be_bytes([raw[6], raw[7]]);
                return Some(gvcp::encode_ack(
                    status::INVALID_PARAMETER,
                    command.wrapping_add(1),
                    id,
                    &[],
                ));
            }
            Err(_) => return None,
        };
        if let Some(c) = self.controller.as_mut().filter(|c| c.addr == from) {
            c.last_seen = Instant::now();
        }
        let answer = cmd.command.wrapping_add(1);
        let result = match cmd.command {
            code::DISCOVERY_CMD => Ok(lock(self.shared).mem.discovery_payload().to_vec()),
            code::PACKETRESEND_CMD => {
                if let Ok((0, block, first, last)) = gvcp::parse_resend(cmd.flags, cmd.payload) {
                    let extended = cmd.flags & gvcp::FLAG_EXTENDED_ID != 0;
                    stream::resend(
                        self.shared,
                        &self.stream_socket,
                        block,
                        extended,
                        first,
                        last,
                    );
                }
                return None; // no acknowledge (spec 16.7)
            }
            code::READREG_CMD => self.read_regs(cmd.payload, from),
            code::WRITEREG_CMD => self.write_regs(cmd.payload, from),
            code::READMEM_CMD => self.read_mem(cmd.payload, from),
            code::WRITEMEM_CMD => self.write_mem(cmd.payload, from),
            _ => Err(status::NOT_IMPLEMENTED),
        };
        if cmd.flags & gvcp::FLAG_ACK_REQUIRED == 0 {
            return None;
        }
        Some(match result {
            Ok(payload) => gvcp::encode_ack(status::SUCCESS, answer, cmd.req_id, &payload),
            Err(st) => gvcp::encode_ack(st, answer, cmd.req_id, &[]),
        })
    }

    /// Reads are refused only while another host holds exclusive access (spec 28.x CCP).
    fn may_read(&self, from: SocketAddr) -> Result<(), u16> {
        match &self.controller {
            Some(c) if c.exclusive && c.addr != from => Err(status::ACCESS_DENIED),
            _ => Ok(()),
        }
    }

    /// Writes need the privilege, except a request for it.
    fn may_write(&self, from: SocketAddr, addr: u32) -> Result<(), u16> {
        match &self.controller {
            Some(c) if c.addr == from => Ok(()),
            None if addr == reg::CCP => Ok(()),
            _ => Err(status::ACCESS_DENIED),
        }
    }

    fn read_regs(&self, p: &[u8], from: SocketAddr) -> Reply {
        self.may_read(from)?;
        if p.is_empty() || !p.len().is_multiple_of(4) || p.len() / 4 > MAX_REGS {
            return Err(status::INVALID_PARAMETER);
        }
        let s = lock(self.shared);
        let mut out = Vec::with_capacity(p.len());
        for a in p.chunks_exact(4) {
            out.extend_from_slice(&s.mem.get(be32(a, 0))?.to_be_bytes());
        }
        Ok(out)
    }

    fn write_regs(&mut self, p: &[u8], from: SocketAddr) -> Reply {
        if p.is_empty() || !p.len().is_multiple_of(8) || p.len() / 8 > MAX_REGS {
            return Err(status::INVALID_PARAMETER);
        }
        let mut written: u16 = 0;
        for pair in p.chunks_exact(8) {
            let (addr, v) = (be32(pair, 0), be32(pair, 4));
            self.may_write(from, addr)?;
            if addr == reg::CCP {
                self.write_ccp(from, v);
            } else {
                let effect = lock(self.shared).mem.set(addr, v)?;
                self.apply(effect);
            }
            written += 1;
        }
        let mut out = 0u16.to_be_bytes().to_vec();
        out.extend_from_slice(&written.to_be_bytes());
        Ok(out)
    }

    fn read_mem(&self, p: &[u8], from: SocketAddr) -> Reply {
        self.may_read(from)?;
        if p.len() != 8 {
            return Err(status::INVALID_PARAMETER);
        }
        let addr = be32(p, 0);
        let count = usize::from(u16::from_be_bytes([p[6], p[7]]));
        if count == 0 || count > gvcp::MAX_MEM_CHUNK || !count.is_multiple_of(4) {
            return Err(status::INVALID_PARAMETER);
        }
        let s = lock(self.shared);
        let mut out = addr.to_be_bytes().to_vec();
        out.extend_from_slice(s.mem.read(addr, count)?);
        Ok(out)
    }

    fn write_mem(&mut self, p: &[u8], from: SocketAddr) -> Reply {
        if p.len() < 8 || p.len() - 4 > gvcp::MAX_MEM_CHUNK {
            return Err(status::INVALID_PARAMETER);
        }
        let addr = be32(p, 0);
        self.may_write(from, addr)?;
        let data = &p[4..];
        if addr == reg::CCP && data.len() == 4 {
            self.write_ccp(from, be32(data, 0));
        } else {
            let effects = lock(self.shared).mem.write_mem(addr, data)?;
            for e in effects {
                self.apply(e);
            }
        }
        let mut out = 0u16.to_be_bytes().to_vec();
        out.extend_from_slice(&(data.len() as u16).to_be_bytes());
        Ok(out)
    }

    /// Takes, changes or (with 0) gives back the privilege; [`Self::may_write`] has already checked
    /// that `from` may.
    fn write_ccp(&mut self, from: SocketAddr, v: u32) {
        let bits = v & (ccp::EXCLUSIVE | ccp::CONTROL);
        self.controller = (bits != 0).then(|| Controller {
            addr: from,
            exclusive: bits & ccp::EXCLUSIVE != 0,
            last_seen: Instant::now(),
        });
        let mut s = lock(self.shared);
        let _ = s.mem.set(reg::CCP, bits);
        if bits == 0 {
            s.acquiring = false;
        }
    }

    fn apply(&self, effect: Effect) {
        match effect {
            Effect::None => {}
            Effect::Start => {
                let mut s = lock(self.shared);
                s.acquiring = true;
                s.triggers.clear();
            }
            Effect::Stop => lock(self.shared).acquiring = false,
            Effect::Trigger => {
                let mut s = lock(self.shared);
                if s.acquiring && s.triggers.len() < MAX_QUEUED_TRIGGERS {
                    let trigger = s.trigger_now();
                    s.triggers.push_back(trigger);
                }
            }
            Effect::TestPacket => stream::test_packet(self.shared, &self.stream_socket),
            Effect::LatchTimestamp => {
                let mut s = lock(self.shared);
                let now = s.timestamp();
                s.mem.latch_timestamp(now);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gige::bootstrap::{Identity, Memory};
    use crate::gige::pattern::Format;

    fn server(shared: &Mutex<Shared>) -> Server<'_> {
        let sock = || UdpSocket::bind("127.0.0.1:0").unwrap();
        Server::new(sock(), sock(), shared)
    }

    fn shared() -> Mutex<Shared> {
        Mutex::new(Shared::new(Memory::new(&Identity {
            model: "M".into(),
            serial: "1".into(),
            mac: [2, 0, 0, 0, 0, 1],
            ip: std::net::Ipv4Addr::LOCALHOST,
            width: 16,
            height: 8,
            format: Format::Mono8,
            fps: 10.0,
        })))
    }

    #[test]
    fn random_datagrams_never_panic_and_keyed_ones_get_acks() {
        let sh = shared();
        let mut s = server(&sh);
        let from: SocketAddr = "127.0.0.1:9".parse().unwrap();
        let mut x: u64 = 0x1234_5678;
        for i in 0..20_000usize {
            let len = i % 48;
            let mut d: Vec<u8> = (0..len)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    x as u8
                })
                .collect();
            if len >= 8 {
                d[0] = 0x42;
                d[1] |= gvcp::FLAG_ACK_REQUIRED;
                // Reads and unknown codes only: a random write could aim the stream off loopback.
                d[2] = 0;
                d[3] &= 0x85;
            }
            let ack = s.handle(&d, from);
            if len >= 8 && u16::from_be_bytes([d[2], d[3]]) != code::PACKETRESEND_CMD {
                assert!(gvcp::parse_ack(&ack.expect("an ack")).is_ok());
            }
        }
    }

    #[test]
    fn privilege_is_one_host_at_a_time() {
        let sh = shared();
        let mut s = server(&sh);
        let (a, b): (SocketAddr, SocketAddr) = (
            "127.0.0.1:1".parse().unwrap(),
            "127.0.0.1:2".parse().unwrap(),
        );
        let wr = |addr: u32, v: u32| {
            let p = [addr.to_be_bytes(), v.to_be_bytes()].concat();
            gvcp::encode_cmd(gvcp::FLAG_ACK_REQUIRED, code::WRITEREG_CMD, 1, &p)
        };
        let st = |ack: Option<Vec<u8>>| gvcp::parse_ack(&ack.unwrap()).unwrap().status;
        assert_eq!(
            st(s.handle(&wr(reg::CCP, ccp::EXCLUSIVE), a)),
            status::SUCCESS
        );
        assert_eq!(
            st(s.handle(&wr(reg::CCP, ccp::EXCLUSIVE), b)),
            status::ACCESS_DENIED
        );
        let rd = gvcp::encode_cmd(
            gvcp::FLAG_ACK_REQUIRED,
            code::READREG_CMD,
            2,
            &reg::CCP.to_be_bytes(),
        );
        assert_eq!(st(s.handle(&rd, b)), status::ACCESS_DENIED, "exclusive");
        assert_eq!(st(s.handle(&wr(reg::CCP, 0), a)), status::SUCCESS);
        assert_eq!(
            st(s.handle(&wr(reg::CCP, ccp::CONTROL), b)),
            status::SUCCESS
        );
        assert_eq!(
            st(s.handle(&rd, a)),
            status::SUCCESS,
            "control lets others read"
        );
    }
}
