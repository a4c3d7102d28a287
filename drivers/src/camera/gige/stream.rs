//! A GVSP stream channel: reception into reused buffers and frame assembly (GigE Vision 2.x, chapter 24;
//! PACKETRESEND_CMD in 16.7).
//!
//! Every block has a known number of packets (leader, `ceil(payload / data size)` payload packets,
//! trailer), so one bitmap per block tracks what arrived, whatever was lost (leader and trailer too).
//! When a block has holes and the camera advertises PACKETRESEND, the missing ranges are asked for again,
//! up to [`MAX_RESEND_ROUNDS`] times; a block still incomplete after that, or pushed out by newer ones,
//! is counted as incomplete and its buffer reused. Only complete blocks are delivered, in order.
//!
//! A camera without resends cannot fill a hole, but a quiet block is not yet a lost one: a software
//! camera, or a loaded host whose network softirq runs late, pauses tens of milliseconds inside a
//! frame. Such a block waits until a newer block is complete (a camera sends its blocks one after the
//! other, so the holes will not come), or [`FRAME_RETENTION`] at the most, as aravis keeps a frame
//! (`frame-retention`). Packets of a block already delivered or given up are late and dropped, so a
//! straggler never opens a block again. Nor is time in which the receiver itself did not run a
//! block's silence ([`Assembler::excuse_stall`]).
//!
//! [`Assembler`] is the whole of that logic on datagrams and a clock, with no socket, so that it can be
//! fuzzed and tested packet by packet; [`StreamReceiver`] feeds it from a UDP socket.

use super::gvcp::{self, code};
use super::gvsp::{self, Content};
use super::pixel::PixelFormat;
use super::{GigeError, Result};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

/// Resend rounds per block before it is given up.
pub const MAX_RESEND_ROUNDS: u32 = 8;
/// Blocks assembled at once; an older one is given up when a newer one needs the slot. Eight frames
/// of the MV-CA060-10GC are half a second: a block waiting for resends on a busy host keeps its slot.
const IN_FLIGHT: usize = 8;
/// Silence after which a block's holes are asked for again.
pub const RESEND_WAIT: Duration = Duration::from_millis(15);
/// Silence after which a block of a camera without resends is given up, when no newer block has
/// completed: twice aravis's default `frame-retention` (100 ms), since it only delays the report of
/// a frame that is lost anyway.
pub const FRAME_RETENTION: Duration = Duration::from_millis(200);
/// Lateness past its wait beyond which the receiver counts as stalled ([`Assembler::excuse_stall`]).
const STALL: Duration = Duration::from_millis(2);
/// How far behind the newest finished block a packet's block id counts as late rather than as a
/// camera that started counting again.
const LATE_WINDOW: u64 = 4 * IN_FLIGHT as u64;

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

impl std::ops::Add for StreamStats {
    type Output = Self;

    /// The counters of two streams (or two links of one camera) together.
    fn add(self, o: Self) -> Self {
        Self {
            frames: self.frames + o.frames,
            incomplete: self.incomplete + o.incomplete,
            resent_packets: self.resent_packets + o.resent_packets,
            lost_packets: self.lost_packets + o.lost_packets,
            resend_requests: self.resend_requests + o.resend_requests,
            malformed_packets: self.malformed_packets + o.malformed_packets,
        }
    }
}

/// One PACKETRESEND_CMD to send: block, extended-id form, first and last packet id.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ResendRequest {
    pub block_id: u64,
    pub extended: bool,
    pub first: u32,
    pub last: u32,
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

/// Frame assembly from GVSP datagrams, socket-free.
pub struct Assembler {
    resend: bool,
    payload_size: usize,
    data_size: usize,
    blocks: Vec<Block>,
    pool: Vec<Vec<u8>>,
    stats: StreamStats,
    /// The newest block delivered or given up, and whether its id is the 64-bit form.
    newest_done: Option<(u64, bool)>,
}

impl Assembler {
    /// An assembler for blocks of `payload_size` bytes in packets of `packet_size` bytes (the SCPS
    /// value, IP and UDP headers included); `resend` when the camera takes PACKETRESEND_CMD.
    pub fn new(packet_size: usize, payload_size: usize, resend: bool) -> Result<Self> {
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
        Ok(Self {
            resend,
            payload_size,
            data_size,
            blocks: Vec::new(),
            pool: Vec::new(),
            stats: StreamStats::default(),
            newest_done: None,
        })
    }

    /// Counters so far.
    pub fn stats(&self) -> StreamStats {
        self.stats
    }

    /// Packets a block has: leader, payload packets, trailer.
    pub fn packets(&self) -> usize {
        self.payload_size.div_ceil(self.data_size) + 2
    }

    /// Payload bytes in one (full) payload packet.
    pub fn data_size(&self) -> usize {
        self.data_size
    }

    /// Gives a delivered frame's buffer back for reuse.
    pub fn recycle(&mut self, frame: Frame) {
        self.pool.push(frame.data);
    }

    /// Takes one datagram received at `now`; a malformed one is counted and otherwise ignored.
    pub fn push(&mut self, raw: &[u8], now: Instant) {
        if self.on_packet(raw, now).is_err() {
            self.stats.malformed_packets += 1;
        }
    }

    fn on_packet(&mut self, raw: &[u8], now: Instant) -> Result<()> {
        let p = gvsp::parse(raw)?;
        let total = self.packets();
        let pid = p.packet_id as usize;
        if pid >= total {
            return Err(GigeError::Malformed(format!(
                "packet id {pid} past the block's {total}"
            )));
        }
        // Checked before a block is opened, so that a stray packet never evicts a block in flight.
        let want = match p.content {
            Content::Leader if pid != 0 => {
                return Err(GigeError::Malformed(
                    "leader with a non-zero packet id".into(),
                ));
            }
            Content::Leader => None,
            Content::Payload if pid == 0 || pid == total - 1 => {
                return Err(GigeError::Malformed(format!(
                    "payload with packet id {pid}"
                )));
            }
            Content::Payload => {
                let want = self
                    .data_size
                    .min(self.payload_size - (pid - 1) * self.data_size);
                if p.data.len() != want {
                    return Err(GigeError::Malformed(format!(
                        "payload packet {pid} of {} bytes, expected {want}",
                        p.data.len()
                    )));
                }
                Some(want)
            }
            Content::Trailer if pid != total - 1 => {
                return Err(GigeError::Malformed(format!(
                    "trailer at packet {pid}, expected {}",
                    total - 1
                )));
            }
            Content::Trailer => None,
        };
        let leader = match p.content {
            Content::Leader => Some(self.check_leader(p.data)?),
            _ => None,
        };
        let slot = match self.blocks.iter().position(|b| b.id == p.block_id) {
            Some(i) => i,
            // A straggler of a block already delivered or given up.
            None if self.is_late(p.block_id, p.extended) => return Ok(()),
            None => self.open_block(p.block_id, p.extended, total, now),
        };
        let data_size = self.data_size;
        let b = &mut self.blocks[slot];
        if b.got[pid] {
            return Ok(());
        }
        if let Some(l) = leader {
            b.leader = Some(l);
        }
        if let Some(want) = want {
            let at = (pid - 1) * data_size;
            b.data[at..at + want].copy_from_slice(p.data);
        }
        if b.requested[pid] {
            self.stats.resent_packets += 1;
        }
        b.got[pid] = true;
        b.missing -= 1;
        b.last_activity = now;
        Ok(())
    }

    /// An image leader whose image fits the block: a known pixel format whose `width x height` image
    /// is no larger than the payload (spec 25.2.1 fields against the PayloadSize the camera announced).
    fn check_leader(&self, data: &[u8]) -> Result<gvsp::ImageLeader> {
        let l = gvsp::parse_image_leader(data)?;
        let format = PixelFormat::from_pfnc(l.pixel_format)
            .map_err(|e| GigeError::Malformed(format!("leader: {e}")))?;
        let need = format.image_bytes(l.width as usize, l.height as usize);
        if l.width == 0 || l.height == 0 || need > self.payload_size {
            return Err(GigeError::Malformed(format!(
                "leader: {}x{} {} needs {need} bytes, the payload is {}",
                l.width,
                l.height,
                format.name(),
                self.payload_size
            )));
        }
        Ok(l)
    }

    fn open_block(&mut self, id: u64, extended: bool, total: usize, now: Instant) -> usize {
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
            last_activity: now,
        });
        self.blocks.len() - 1
    }

    /// Whether block `id` is the newest finished one or fewer than [`LATE_WINDOW`] blocks behind it.
    /// Ids of the 16-bit form run 1 to 0xFFFF and wrap to 1 (0 is never a block id); the 64-bit
    /// form does not wrap.
    fn is_late(&self, id: u64, extended: bool) -> bool {
        let Some((newest, newest_extended)) = self.newest_done else {
            return false;
        };
        if extended != newest_extended {
            return false;
        }
        let behind = if extended {
            newest.wrapping_sub(id)
        } else {
            (newest + 0xFFFF - id) % 0xFFFF
        };
        behind < LATE_WINDOW
    }

    /// Notes block `id` as finished, unless a newer one already is.
    fn finished(&mut self, id: u64, extended: bool) {
        if !self.is_late(id, extended) {
            self.newest_done = Some((id, extended));
        }
    }

    fn give_up(&mut self, b: Block) {
        self.stats.incomplete += 1;
        self.stats.lost_packets += b.missing as u64;
        self.finished(b.id, b.extended);
        self.pool.push(b.data);
    }

    /// The oldest block in flight as a frame, if it is complete. Frames come out in the order their
    /// blocks began: a newer complete block waits while an older one still waits for resends (at
    /// most [`MAX_RESEND_ROUNDS`] rounds, or until it loses its slot).
    ///
    /// Without resends, older blocks still with holes are given up once a newer block is complete:
    /// their missing packets were sent before the newer block's and will not come.
    pub fn take_complete(&mut self) -> Option<Frame> {
        if !self.resend
            && let Some(done) = self.blocks.iter().position(|b| b.missing == 0)
        {
            for _ in 0..done {
                let b = self.blocks.remove(0);
                self.give_up(b);
            }
        }
        if self.blocks.first()?.missing != 0 {
            return None;
        }
        let b = self.blocks.remove(0);
        self.finished(b.id, b.extended);
        let Some(l) = b.leader else {
            // Unreachable: the leader is packet 0, and a block is complete only with every packet.
            self.pool.push(b.data);
            return None;
        };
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

    /// Takes `stalled`, time in which the receiver itself did not run, out of every block's silence
    /// at `now`: packets sent meanwhile are read first anyway, and a camera that stalled with the
    /// host (an emulated one, or any camera on a paused virtual machine) has not gone quiet.
    pub fn excuse_stall(&mut self, stalled: Duration, now: Instant) {
        for b in &mut self.blocks {
            b.last_activity = (b.last_activity + stalled).min(now);
        }
    }

    /// The holes of blocks quiet since [`RESEND_WAIT`] before `now`, as resend requests into `out`
    /// (cleared first); blocks out of rounds, or of a camera without resends quiet since
    /// [`FRAME_RETENTION`], are given up.
    pub fn resend_requests(&mut self, now: Instant, out: &mut Vec<ResendRequest>) {
        out.clear();
        let wait = if self.resend {
            RESEND_WAIT
        } else {
            FRAME_RETENTION
        };
        let mut i = 0;
        while i < self.blocks.len() {
            let b = &self.blocks[i];
            if b.missing == 0 || now.saturating_duration_since(b.last_activity) < wait {
                i += 1;
                continue;
            }
            if !self.resend || b.rounds >= MAX_RESEND_ROUNDS {
                let b = self.blocks.remove(i);
                self.give_up(b);
                continue;
            }
            let b = &mut self.blocks[i];
            b.rounds += 1;
            b.last_activity = now;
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
                out.push(ResendRequest {
                    block_id: b.id,
                    extended: b.extended,
                    first: first as u32,
                    last: (p - 1) as u32,
                });
            }
            i += 1;
        }
        self.stats.resend_requests += out.len() as u64;
    }
}

/// Kernel receive buffer asked for: about ten MV-CA060-10GC frames (6 MiB each).
const RECV_BUFFER: usize = 64 << 20;

/// Sets SO_RCVBUFFORCE (socket(7)); false where the process lacks the capability.
fn force_recv_buffer(sock: &socket2::Socket, bytes: usize) -> bool {
    use std::os::fd::AsRawFd;
    let v = libc::c_int::try_from(bytes).unwrap_or(libc::c_int::MAX);
    // SAFETY: a valid socket descriptor, and a pointer to a c_int with its exact size, as
    // setsockopt(2) takes for SO_RCVBUFFORCE; the kernel only reads it.
    let rc = unsafe {
        libc::setsockopt(
            sock.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_RCVBUFFORCE,
            (&v as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    rc == 0
}

/// One datagram if one is queued, without waiting (recv(2) with MSG_DONTWAIT).
fn recv_queued(sock: &UdpSocket, buf: &mut [u8]) -> Result<Option<usize>> {
    use std::os::fd::AsRawFd;
    // SAFETY: `buf` is valid for writes of `buf.len()` bytes for the duration of the call.
    let n = unsafe {
        libc::recv(
            sock.as_raw_fd(),
            buf.as_mut_ptr().cast(),
            buf.len(),
            libc::MSG_DONTWAIT,
        )
    };
    if n >= 0 {
        return Ok(Some(n as usize));
    }
    let e = std::io::Error::last_os_error();
    match e.kind() {
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted => Ok(None),
        _ => Err(e.into()),
    }
}

/// The receiving side of stream channel 0.
pub struct StreamReceiver {
    socket: UdpSocket,
    control: SocketAddr,
    assembler: Assembler,
    buf: Vec<u8>,
    requests: Vec<ResendRequest>,
    resend_id: u16,
    timeout: Option<Duration>,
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
        let assembler = Assembler::new(packet_size, payload_size, resend)?;
        let sock = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::DGRAM, None)?;
        // Several frames in flight must fit the kernel's buffer, so that a receiver held up by a busy
        // machine loses nothing: SO_RCVBUFFORCE passes net.core.rmem_max where the process may
        // (CAP_NET_ADMIN), SO_RCVBUF is capped by it otherwise.
        let want = RECV_BUFFER.max(2 * payload_size);
        if !force_recv_buffer(&sock, want) {
            let _ = sock.set_recv_buffer_size(want);
        }
        sock.bind(&SocketAddr::new(local_ip, 0).into())?;
        Ok(Self {
            socket: sock.into(),
            control,
            assembler,
            buf: vec![0; 65536],
            requests: Vec::new(),
            resend_id: 0,
            timeout: None,
        })
    }

    /// The local address to write into the camera's SCDA/SCP registers.
    pub fn local_addr(&self) -> Result<SocketAddr> {
        Ok(self.socket.local_addr()?)
    }

    /// Counters so far.
    pub fn stats(&self) -> StreamStats {
        self.assembler.stats()
    }

    /// Gives a delivered frame's buffer back for reuse.
    pub fn recycle(&mut self, frame: Frame) {
        self.assembler.recycle(frame);
    }

    /// Waits up to `timeout` for the next complete frame.
    ///
    /// Packets already queued in the kernel are read before any decision that depends on time: a
    /// block only looks quiet when the queue is empty, so a receiver held up by a busy machine never
    /// asks again for packets that are only waiting to be read.
    pub fn next_frame(&mut self, timeout: Duration) -> Result<Frame> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(f) = self.assembler.take_complete() {
                return Ok(f);
            }
            if let Some(n) = recv_queued(&self.socket, &mut self.buf)? {
                self.assembler.push(&self.buf[..n], Instant::now());
                continue;
            }
            let now = Instant::now();
            self.service_resends(now)?;
            if now >= deadline {
                return Err(GigeError::Other(format!(
                    "no complete frame within {:.3} s",
                    timeout.as_secs_f64()
                )));
            }
            // One setsockopt per change, not per packet: while packets flow the wait stays the same.
            let wait = (deadline - now)
                .min(RESEND_WAIT)
                .max(Duration::from_millis(1));
            if Some(wait.as_millis()) != self.timeout.map(|w| w.as_millis()) {
                self.socket.set_read_timeout(Some(wait))?;
                self.timeout = Some(wait);
            }
            let due_back = Instant::now() + wait;
            let got = self.socket.recv(&mut self.buf);
            let back = Instant::now();
            let stalled = back.saturating_duration_since(due_back);
            if stalled > STALL {
                self.assembler.excuse_stall(stalled, back);
            }
            let n = match got {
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
            self.assembler.push(&self.buf[..n], back);
        }
    }

    fn service_resends(&mut self, now: Instant) -> Result<()> {
        self.assembler.resend_requests(now, &mut self.requests);
        for r in &self.requests {
            self.resend_id = self.resend_id.wrapping_add(1).max(1);
            let flags = if r.extended {
                gvcp::FLAG_EXTENDED_ID
            } else {
                0
            };
            let payload = gvcp::encode_resend(0, r.block_id, r.extended, r.first, r.last);
            let cmd = gvcp::encode_cmd(flags, code::PACKETRESEND_CMD, self.resend_id, &payload);
            self.socket.send_to(&cmd, self.control)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The packets of one Mono8 block of `payload` bytes in `data_size` pieces.
    fn block(id: u64, extended: bool, payload: &[u8], data_size: usize) -> Vec<Vec<u8>> {
        let n = payload.len().div_ceil(data_size);
        let mut out = Vec::new();
        for pid in 0..n + 2 {
            let mut p = Vec::new();
            let content = match pid {
                0 => Content::Leader,
                p if p == n + 1 => Content::Trailer,
                _ => Content::Payload,
            };
            gvsp::write_header(&mut p, id, extended, pid as u32, content);
            match content {
                Content::Leader => gvsp::write_image_leader(
                    &mut p,
                    &gvsp::ImageLeader {
                        payload_type: gvsp::PAYLOAD_IMAGE,
                        timestamp: id,
                        pixel_format: 0x0108_0001,
                        width: payload.len() as u32,
                        height: 1,
                        offset_x: 0,
                        offset_y: 0,
                    },
                ),
                Content::Trailer => gvsp::write_image_trailer(&mut p, 1),
                Content::Payload => {
                    let at = (pid - 1) * data_size;
                    p.extend_from_slice(&payload[at..(at + data_size).min(payload.len())]);
                }
            }
            out.push(p);
        }
        out
    }

    const PACKET: usize = 10 + gvsp::IP_UDP_OVERHEAD + gvsp::HEADER;

    #[test]
    fn out_of_order_duplicates_and_extended_ids_assemble() {
        let payload: Vec<u8> = (0..95u8).collect();
        for (id, ext) in [(7, false), (1 << 40, true)] {
            let mut a = Assembler::new(PACKET, payload.len(), true).unwrap();
            let mut pk = block(id, ext, &payload, 10);
            pk.reverse();
            let now = Instant::now();
            for p in pk.iter().chain(pk.iter()) {
                a.push(p, now);
            }
            let f = a.take_complete().expect("a complete frame");
            assert_eq!((f.block_id, f.data), (id, payload.clone()));
            assert!(
                a.take_complete().is_none(),
                "the duplicates made a second frame"
            );
        }
    }

    #[test]
    fn holes_are_asked_for_and_a_block_out_of_rounds_is_given_up() {
        let payload = vec![5u8; 95];
        let mut a = Assembler::new(PACKET, payload.len(), true).unwrap();
        let pk = block(3, false, &payload, 10);
        let t0 = Instant::now();
        for (i, p) in pk.iter().enumerate() {
            if i != 4 && i != 5 {
                a.push(p, t0);
            }
        }
        let mut reqs = Vec::new();
        a.resend_requests(t0, &mut reqs);
        assert!(reqs.is_empty(), "asked before the block went quiet");
        a.resend_requests(t0 + RESEND_WAIT, &mut reqs);
        assert_eq!(
            reqs,
            [ResendRequest {
                block_id: 3,
                extended: false,
                first: 4,
                last: 5
            }]
        );
        let mut t = t0 + RESEND_WAIT;
        for _ in 0..MAX_RESEND_ROUNDS {
            t += RESEND_WAIT;
            a.resend_requests(t, &mut reqs);
        }
        assert!(reqs.is_empty());
        assert!(a.take_complete().is_none());
        let s = a.stats();
        assert_eq!((s.incomplete, s.lost_packets, s.frames), (1, 2, 0));
    }

    #[test]
    fn without_resends_a_block_waits_out_a_pause_and_is_given_up_after_the_retention() {
        let payload = vec![6u8; 95];
        let mut a = Assembler::new(PACKET, payload.len(), false).unwrap();
        let pk = block(4, false, &payload, 10);
        let t0 = Instant::now();
        let mut reqs = Vec::new();
        for p in &pk[..5] {
            a.push(p, t0);
        }
        // The camera stalls for 150 ms inside the frame; 15 ms gave a block up before.
        let resumed = t0 + Duration::from_millis(150);
        a.resend_requests(resumed, &mut reqs);
        assert!(reqs.is_empty(), "a camera without resends was asked");
        for p in &pk[5..] {
            a.push(p, resumed);
        }
        let f = a.take_complete().expect("the paused frame");
        assert_eq!((f.block_id, f.data), (4, payload.clone()));

        let pk = block(5, false, &payload, 10);
        for p in &pk[..pk.len() - 1] {
            a.push(p, resumed);
        }
        a.resend_requests(
            resumed + FRAME_RETENTION - Duration::from_millis(1),
            &mut reqs,
        );
        assert_eq!(a.stats().incomplete, 0, "given up before the retention");
        a.resend_requests(resumed + FRAME_RETENTION, &mut reqs);
        let s = a.stats();
        assert_eq!((s.frames, s.incomplete, s.lost_packets), (1, 1, 1));
        assert!(reqs.is_empty() && a.take_complete().is_none());
    }

    #[test]
    fn a_stall_of_the_receiver_itself_is_not_the_cameras_silence() {
        let payload = vec![8u8; 95];
        let mut a = Assembler::new(PACKET, payload.len(), true).unwrap();
        let pk = block(6, false, &payload, 10);
        let t0 = Instant::now();
        for p in &pk[..4] {
            a.push(p, t0);
        }
        let back = t0 + Duration::from_millis(300);
        a.excuse_stall(Duration::from_millis(295), back);
        let mut reqs = Vec::new();
        a.resend_requests(back, &mut reqs);
        assert!(reqs.is_empty(), "asked for packets during its own stall");
        a.resend_requests(back + RESEND_WAIT, &mut reqs);
        assert_eq!(reqs.len(), 1, "silence after the stall still counts");
        // Never past the present.
        a.excuse_stall(Duration::from_secs(9), back + RESEND_WAIT);
        a.resend_requests(back + 2 * RESEND_WAIT, &mut reqs);
        assert_eq!(reqs.len(), 1);
    }

    #[test]
    fn without_resends_a_newer_complete_block_gives_up_the_older_and_stragglers_are_dropped() {
        let payload = vec![7u8; 95];
        let mut a = Assembler::new(PACKET, payload.len(), false).unwrap();
        // Across the 16-bit wrap: 0xFFFF comes before 1.
        let older = block(0xFFFF, false, &payload, 10);
        let newer = block(1, false, &payload, 10);
        let now = Instant::now();
        for (i, p) in older.iter().enumerate() {
            if i != 3 {
                a.push(p, now);
            }
        }
        assert!(a.take_complete().is_none());
        for p in &newer {
            a.push(p, now);
        }
        let f = a.take_complete().expect("the newer, complete frame");
        assert_eq!(f.block_id, 1);
        let s = a.stats();
        assert_eq!((s.frames, s.incomplete, s.lost_packets), (1, 1, 1));
        // The older block's missing packet, late, and a duplicate of the newer: neither opens a block.
        a.push(&older[3], now);
        a.push(&newer[2], now);
        let mut reqs = Vec::new();
        a.resend_requests(now + 2 * FRAME_RETENTION, &mut reqs);
        assert!(a.take_complete().is_none());
        assert_eq!(a.stats(), s, "a straggler was taken for a new block");
        // A camera that starts counting again from 1 later on is not late.
        let mut ids = Vec::new();
        for id in [40, 1] {
            for p in &block(id, false, &payload, 10) {
                a.push(p, now);
            }
            ids.extend(a.take_complete().map(|f| f.block_id));
        }
        assert_eq!(ids, [40, 1]);
    }

    #[test]
    fn a_leader_bigger_than_the_payload_never_completes() {
        let payload = vec![1u8; 95];
        let mut a = Assembler::new(PACKET, payload.len(), true).unwrap();
        let mut pk = block(9, false, &payload, 10);
        pk[0][8 + 16..8 + 20].copy_from_slice(&96u32.to_be_bytes()); // width 96 > 95 bytes
        let now = Instant::now();
        for p in &pk {
            a.push(p, now);
        }
        assert!(a.take_complete().is_none());
        assert_eq!(a.stats().malformed_packets, 1);
    }
}
