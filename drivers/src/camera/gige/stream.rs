//! A GVSP stream channel: reception into reused buffers and frame assembly (GigE Vision 2.x, chapter 24;
//! PACKETRESEND_CMD in 16.7).
//!
//! Every block has a known number of packets (leader, `ceil(payload / data size)` payload packets,
//! trailer), so one bitmap per block tracks what arrived, whatever was lost (leader and trailer too).
//! When a block has holes and the camera advertises PACKETRESEND, the missing ranges are asked for again,
//! up to [`MAX_RESEND_ROUNDS`] times; a block still incomplete after that, or pushed out by newer ones,
//! is counted as incomplete and its buffer reused. Only complete blocks are delivered.

use super::gvcp::{self, code};
use super::gvsp::{self, Content};
use super::{GigeError, Result};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

/// Resend rounds per block before it is given up.
pub const MAX_RESEND_ROUNDS: u32 = 8;
/// Blocks assembled at once; an older one is given up when a newer one needs the slot.
const IN_FLIGHT: usize = 4;
/// Silence after which a block's holes are asked for again.
const RESEND_WAIT: Duration = Duration::from_millis(15);

/// A complete frame.
#[derive(Clone, Debug)]
pub struct Frame {
    pub block_id: u64,
    pub timestamp: u64,
    pub pixel_format: u32,
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

/// What the stream has seen so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct StreamStats {
    pub frames: u64,
    pub incomplete: u64,
    pub resent_packets: u64,
    pub lost_packets: u64,
    pub resend_requests: u64,
    pub malformed_packets: u64,
}

struct Block {
    id: u64,
    extended: bool,
    got: Vec<bool>,
    missing: usize,
    leader: Option<gvsp::ImageLeader>,
    data: Vec<u8>,
    rounds: u32,
    requested: Vec<bool>,
    last_activity: Instant,
}

/// The receiving side of stream channel 0.
pub struct StreamReceiver {
    socket: UdpSocket,
    control: SocketAddr,
    resend: bool,
    payload_size: usize,
    data_size: usize,
    blocks: Vec<Block>,
    pool: Vec<Vec<u8>>,
    stats: StreamStats,
    buf: Vec<u8>,
    resend_id: u16,
    last_done: Option<u64>,
}

impl StreamReceiver {
    /// Binds a socket on `local_ip` for a stream of `payload_size` bytes a block in packets of
    /// `packet_size` bytes (the SCPS value, IP and UDP headers included).
    pub fn bind(
        local_ip: std::net::IpAddr,
        control: SocketAddr,
        packet_size: usize,
        payload_size: usize,
        resend: bool,
    ) -> Result<Self> {
        let data_size = packet_size
            .checked_sub(gvsp::IP_UDP_OVERHEAD + gvsp::HEADER)
            .filter(|&d| d > 0)
            .ok_or_else(|| {
                GigeError::Other(format!("stream packet size {packet_size} is too small"))
            })?;
        if payload_size == 0 || payload_size > 1 << 30 {
            return Err(GigeError::Other(format!(
                "payload size {payload_size} out of range"
            )));
        }
        let sock = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::DGRAM, None)?;
        // A frame in flight must fit the kernel's buffer; the kernel caps this at net.core.rmem_max.
        let _ = sock.set_recv_buffer_size(64 << 20);
        sock.bind(&SocketAddr::new(local_ip, 0).into())?;
        Ok(Self {
            socket: sock.into(),
            control,
            resend,
            payload_size,
            data_size,
            blocks: Vec::new(),
            pool: Vec::new(),
            stats: StreamStats::default(),
            buf: vec![0; 65536],
            resend_id: 0,
            last_done: None,
        })
    }

    /// The local address to write into the camera's SCDA/SCP registers.
    pub fn local_addr(&self) -> Result<SocketAddr> {
        Ok(self.socket.local_addr()?)
    }

    /// Counters so far.
    pub fn stats(&self) -> StreamStats {
        self.stats
    }

    /// Gives a delivered frame's buffer back for reuse.
    pub fn recycle(&mut self, frame: Frame) {
        self.pool.push(frame.data);
    }

    fn packets(&self) -> usize {
        self.payload_size.div_ceil(self.data_size) + 2
    }

    /// Waits up to `timeout` for the next complete frame.
    pub fn next_frame(&mut self, timeout: Duration) -> Result<Frame> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(f) = self.take_complete() {
                return Ok(f);
            }
            self.service_resends()?;
            let now = Instant::now();
            if now >= deadline {
                return Err(GigeError::Other(format!(
                    "no complete frame within {:.3} s",
                    timeout.as_secs_f64()
                )));
            }
            self.socket
                .set_read_timeout(Some((deadline - now).min(RESEND_WAIT)))?;
            let n = match self.socket.recv(&mut self.buf) {
                Ok(n) => n,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    continue;
                }
                Err(e) => return Err(e.into()),
            };
            self.on_datagram(n);
        }
    }

    fn on_datagram(&mut self, n: usize) {
        let buf = std::mem::take(&mut self.buf);
        if self.on_packet(&buf[..n]).is_err() {
            self.stats.malformed_packets += 1;
        }
        self.buf = buf;
    }

    fn on_packet(&mut self, raw: &[u8]) -> Result<()> {
        let p = gvsp::parse(raw)?;
        let total = self.packets();
        let pid = p.packet_id as usize;
        if pid >= total {
            return Err(GigeError::Malformed(format!(
                "packet id {pid} past the block's {total}"
            )));
        }
        if self.last_done.is_some_and(|d| d == p.block_id) {
            return Ok(()); // a late duplicate of a block already delivered or given up
        }
        let slot = match self.blocks.iter().position(|b| b.id == p.block_id) {
            Some(i) => i,
            None => self.open_block(p.block_id, p.extended, total),
        };
        let data_size = self.data_size;
        let payload_size = self.payload_size;
        let b = &mut self.blocks[slot];
        if b.got[pid] {
            return Ok(());
        }
        match p.content {
            Content::Leader => {
                if pid != 0 {
                    return Err(GigeError::Malformed(
                        "leader with a non-zero packet id".into(),
                    ));
                }
                let l = gvsp::parse_image_leader(p.data)?;
                b.leader = Some(l);
            }
            Content::Payload => {
                if pid == 0 || pid == total - 1 {
                    return Err(GigeError::Malformed(format!(
                        "payload with packet id {pid}"
                    )));
                }
                let at = (pid - 1) * data_size;
                let want = data_size.min(payload_size - at);
                if p.data.len() != want {
                    return Err(GigeError::Malformed(format!(
                        "payload packet {pid} of {} bytes, expected {want}",
                        p.data.len()
                    )));
                }
                b.data[at..at + want].copy_from_slice(p.data);
            }
            Content::Trailer => {
                if pid != total - 1 {
                    return Err(GigeError::Malformed(format!(
                        "trailer at packet {pid}, expected {}",
                        total - 1
                    )));
                }
            }
        }
        if b.requested[pid] {
            self.stats.resent_packets += 1;
        }
        b.got[pid] = true;
        b.missing -= 1;
        b.last_activity = Instant::now();
        Ok(())
    }

    fn open_block(&mut self, id: u64, extended: bool, total: usize) -> usize {
        if self.blocks.len() >= IN_FLIGHT {
            // The oldest block loses its slot: it stays incomplete.
            let oldest = self.blocks.remove(0);
            self.give_up(oldest);
        }
        let mut data = self.pool.pop().unwrap_or_default();
        data.resize(self.payload_size, 0);
        self.blocks.push(Block {
            id,
            extended,
            got: vec![false; total],
            missing: total,
            leader: None,
            data,
            rounds: 0,
            requested: vec![false; total],
            last_activity: Instant::now(),
        });
        self.blocks.len() - 1
    }

    fn give_up(&mut self, b: Block) {
        self.stats.incomplete += 1;
        self.stats.lost_packets += b.missing as u64;
        self.last_done = Some(b.id);
        self.pool.push(b.data);
    }

    fn take_complete(&mut self) -> Option<Frame> {
        let i = self.blocks.iter().position(|b| b.missing == 0)?;
        let b = self.blocks.remove(i);
        self.last_done = Some(b.id);
        let l = b.leader?;
        self.stats.frames += 1;
        Some(Frame {
            block_id: b.id,
            timestamp: l.timestamp,
            pixel_format: l.pixel_format,
            width: l.width,
            height: l.height,
            data: b.data,
        })
    }

    /// Asks again for the holes of blocks that went quiet; gives up blocks out of rounds.
    fn service_resends(&mut self) -> Result<()> {
        let now = Instant::now();
        let mut i = 0;
        while i < self.blocks.len() {
            let quiet = now.duration_since(self.blocks[i].last_activity) >= RESEND_WAIT;
            if !quiet || self.blocks[i].missing == 0 {
                i += 1;
                continue;
            }
            if !self.resend || self.blocks[i].rounds >= MAX_RESEND_ROUNDS {
                let b = self.blocks.remove(i);
                self.give_up(b);
                continue;
            }
            let requests = {
                let b = &mut self.blocks[i];
                b.rounds += 1;
                b.last_activity = now;
                let mut ranges = Vec::new();
                let mut p = 0;
                while p < b.got.len() {
                    if b.got[p] {
                        p += 1;
                        continue;
                    }
                    let first = p;
                    while p < b.got.len() && !b.got[p] {
                        b.requested[p] = true;
                        p += 1;
                    }
                    ranges.push((first as u32, (p - 1) as u32));
                }
                (b.id, b.extended, ranges)
            };
            let (id, ext, ranges) = requests;
            for (first, last) in ranges {
                self.resend_id = self.resend_id.wrapping_add(1).max(1);
                let flags = if ext { gvcp::FLAG_EXTENDED_ID } else { 0 };
                let payload = gvcp::encode_resend(0, id, ext, first, last);
                let cmd = gvcp::encode_cmd(flags, code::PACKETRESEND_CMD, self.resend_id, &payload);
                self.socket.send_to(&cmd, self.control)?;
                self.stats.resend_requests += 1;
            }
            i += 1;
        }
        Ok(())
    }
}
