//! Stream channel 0: GVSP blocks towards the host named by SCDA and SCP0's port (GigE Vision 2.x,
//! chapter 24 for packets, 25.2 for the image leader and trailer, 28.x for the SCP registers), and the
//! PACKETRESEND_CMD answer (spec 16.7) from a short history of the last frames sent.
//!
//! `--loss` drops first transmissions only, at random with a seeded generator, so that a resend always
//! has something to recover and a run is reproducible.

use super::bootstrap::{Memory, feat};
use super::live::{Exposure, LiveView};
use super::pattern::{self, Format};
use super::scene::Scene;
use drivers::camera::gige::gvcp::reg;
use drivers::camera::gige::gvsp::{self, Content, ImageLeader};
use std::collections::VecDeque;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Frames kept for resends: at least this many, and every frame younger than [`HISTORY_TIME`], as long
/// as they fit [`HISTORY_BYTES`]. A host slowed down by its load asks late; a second covers it.
const HISTORY_FRAMES: usize = 4;
const HISTORY_TIME: Duration = Duration::from_secs(1);
const HISTORY_BYTES: usize = 256 << 20;
/// Packets sent between two pacing checks.
const PACING_CHUNK: usize = 16;
/// Share of a frame period its packets are spread over: most of it, as a camera whose frame rate is
/// bounded by its link (the MV-CA060-10GC's 17 fps fill about 86 % of gigabit Ethernet).
const PACING_SHARE: f64 = 0.85;

/// Acquisition state, shared by the GVCP server and the stream thread.
pub struct Shared {
    pub mem: Memory,
    pub acquiring: bool,
    /// The software triggers not yet served, oldest first: a frame is stamped when its trigger
    /// arrived (the start of exposure), not when the stream thread got to it.
    pub triggers: VecDeque<Trigger>,
    history: VecDeque<Arc<SentFrame>>,
    /// Time zero of the camera's clock (1 GHz ticks, TIMESTAMP_FREQ), for leaders and the latch.
    epoch: Instant,
    /// `--scene`: what the sensor sees, streamed instead of the test pattern.
    pub scene: Option<Scene>,
    /// A view that changes (the robot cell's cameras on the arm), exposed at each trigger or frame
    /// tick; it takes precedence over `scene`.
    pub live: Option<Arc<dyn LiveView>>,
    /// The camera is gone (a pulled cable, a dead camera): it neither answers GVCP nor streams.
    pub lost: bool,
}

/// A software trigger: when it arrived (camera ticks) and, for a live view, what was exposed then.
pub struct Trigger {
    pub timestamp: u64,
    pub exposure: Option<Exposure>,
}

impl Shared {
    pub fn new(mem: Memory) -> Self {
        Self {
            mem,
            acquiring: false,
            triggers: VecDeque::new(),
            history: VecDeque::new(),
            epoch: Instant::now(),
            scene: None,
            live: None,
            lost: false,
        }
    }

    /// A trigger arriving now: stamped and, for a live view, exposed at once.
    pub fn trigger_now(&self) -> Trigger {
        Trigger {
            timestamp: self.timestamp(),
            exposure: self.live.as_ref().map(|l| l.expose()),
        }
    }

    /// The camera's clock now, in ticks (nanoseconds).
    pub fn timestamp(&self) -> u64 {
        self.epoch.elapsed().as_nanos() as u64
    }

    /// Where stream channel 0 sends, if it is open (a zero port closes it, spec 28.x SCP).
    pub fn destination(&self) -> Option<SocketAddr> {
        let port = (self.mem.value(reg::SCP0_HOST_PORT) & 0xFFFF) as u16;
        let ip = Ipv4Addr::from(self.mem.value(reg::SCP0_DEST_ADDR));
        (port != 0 && !ip.is_unspecified()).then(|| SocketAddr::V4(SocketAddrV4::new(ip, port)))
    }

    fn data_size(&self) -> usize {
        (self.mem.value(reg::SCP0_PACKET_SIZE) & 0xFFFF) as usize
            - gvsp::IP_UDP_OVERHEAD
            - gvsp::HEADER
    }
}

/// Locks the shared state; a poisoned lock still holds consistent registers.
pub fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(|p| p.into_inner())
}

/// One frame as sent, for resends.
struct SentFrame {
    block_id: u64,
    extended: bool,
    leader: ImageLeader,
    data: Vec<u8>,
    data_size: usize,
    dest: SocketAddr,
    sent_at: Instant,
}

impl SentFrame {
    fn packets(&self) -> usize {
        self.data.len().div_ceil(self.data_size) + 2
    }

    /// Writes packet `pid` (leader 0, payload 1..=n, trailer n + 1) into `out`.
    fn packet(&self, out: &mut Vec<u8>, pid: usize) {
        let last = self.packets() - 1;
        let content = match pid {
            0 => Content::Leader,
            p if p == last => Content::Trailer,
            _ => Content::Payload,
        };
        gvsp::write_header(out, self.block_id, self.extended, pid as u32, content);
        match content {
            Content::Leader => gvsp::write_image_leader(out, &self.leader),
            Content::Trailer => gvsp::write_image_trailer(out, self.leader.height),
            Content::Payload => {
                let at = (pid - 1) * self.data_size;
                let end = (at + self.data_size).min(self.data.len());
                out.extend_from_slice(&self.data[at..end]);
            }
        }
    }
}

/// Answers PACKETRESEND_CMD: sends packets `first..=last` of block `block` (a 16-bit id unless
/// `extended`) again, if still held. A block no longer held is not answered (spec 16.7 allows the
/// device to give up).
pub fn resend(
    shared: &Mutex<Shared>,
    socket: &UdpSocket,
    block: u64,
    extended: bool,
    first: u32,
    last: u32,
) {
    let frame = {
        let s = lock(shared);
        s.history
            .iter()
            .find(|f| {
                f.extended == extended
                    && (f.block_id == block || !extended && f.block_id & 0xFFFF == block & 0xFFFF)
            })
            .cloned()
    };
    let Some(f) = frame else { return };
    let total = f.packets();
    let mut out = Vec::with_capacity(f.data_size + gvsp::HEADER);
    for pid in first as usize..=(last as usize).min(total - 1) {
        f.packet(&mut out, pid);
        let _ = socket.send_to(&out, f.dest);
    }
}

/// Sends one test packet of the SCPS size (spec 28.x: the F bit of SCPS), IP and UDP headers excluded.
pub fn test_packet(shared: &Mutex<Shared>, socket: &UdpSocket) {
    let (dest, size) = {
        let s = lock(shared);
        let size = (s.mem.value(reg::SCP0_PACKET_SIZE) & 0xFFFF) as usize;
        (s.destination(), size - gvsp::IP_UDP_OVERHEAD)
    };
    if let Some(d) = dest {
        let _ = socket.send_to(&vec![0; size], d);
    }
}

/// A small seeded generator (SplitMix64) for `--loss`.
struct Loss {
    rate: f64,
    state: u64,
}

impl Loss {
    fn drop_next(&mut self) -> bool {
        if self.rate <= 0.0 {
            return false;
        }
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 / (1u64 << 53) as f64) < self.rate
    }
}

/// The block id after `id`: 16-bit ids wrap from 0xFFFF to 1, 64-bit ones skip 0 (spec 24.2: block
/// id 0 is not used).
fn next_block_id(id: u64, extended: bool) -> u64 {
    if extended {
        id.wrapping_add(1).max(1)
    } else {
        id % 0xFFFF + 1
    }
}

/// The stream thread: free-running at AcquisitionFrameRate, or one frame per TriggerSoftware. The
/// first block sent has id `first_block_id` (so that tests reach wrap-arounds quickly).
pub fn run(
    shared: Arc<Mutex<Shared>>,
    socket: UdpSocket,
    loss: f64,
    seed: u64,
    first_block_id: u64,
    stop: Arc<AtomicBool>,
) {
    let mut loss = Loss {
        rate: loss,
        state: seed,
    };
    // The id before the first one, so that the first increment yields `first_block_id`.
    let mut block_id: Option<u64> = None;
    let mut frame_no: u64 = 0;
    let mut due: Option<Instant> = None;
    let mut out = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        // What to send is decided under the lock; a live view's exposure is developed outside it.
        let (shot, period) = {
            let mut s = lock(&shared);
            let period =
                Duration::from_secs_f64(1.0 / f64::from(s.mem.float(feat::FRAME_RATE)).max(0.1));
            let shot = match (s.acquiring && !s.lost, s.destination()) {
                (true, Some(_)) if s.mem.value(feat::TRIGGER_MODE) == 1 => {
                    due = None;
                    s.triggers.pop_front()
                }
                (true, Some(_)) => {
                    let d = *due.get_or_insert(now);
                    if now >= d {
                        // Free-running: the next frame one period later, never in a burst to
                        // catch up.
                        due = Some((d + period).max(now));
                        Some(s.trigger_now())
                    } else {
                        None
                    }
                }
                _ => {
                    due = None;
                    None
                }
            };
            (shot, period)
        };
        let Some(shot) = shot else {
            std::thread::sleep(Duration::from_millis(1));
            continue;
        };
        let view = shot.exposure.map(Exposure::develop);
        let frame = {
            let mut s = lock(&shared);
            match s.destination() {
                // Stopped or lost while the exposure was developed: the frame is not sent.
                Some(dest) if s.acquiring && !s.lost => {
                    if s.mem.value(feat::ACQUISITION_MODE) == 1 {
                        s.acquiring = false; // SingleFrame
                    }
                    let extended = s.mem.extended_ids();
                    let id = match block_id {
                        None if extended => first_block_id.max(1),
                        None => (first_block_id.max(1) - 1) % 0xFFFF + 1,
                        Some(id) => next_block_id(id, extended),
                    };
                    block_id = Some(id);
                    let at = shot.timestamp;
                    Some(make_frame(
                        &mut s,
                        id,
                        extended,
                        frame_no,
                        at,
                        dest,
                        view.as_ref(),
                    ))
                }
                _ => None,
            }
        };
        let Some(f) = frame else { continue };
        frame_no += 1;
        send(
            &socket,
            &f,
            &mut loss,
            &mut out,
            period.mul_f64(PACING_SHARE),
        );
    }
}

fn make_frame(
    s: &mut Shared,
    block_id: u64,
    extended: bool,
    frame_no: u64,
    timestamp: u64,
    dest: SocketAddr,
    view: Option<&Scene>,
) -> Arc<SentFrame> {
    let format = Format::from_pfnc(s.mem.value(feat::PIXEL_FORMAT)).unwrap_or(Format::Mono8);
    let (w, h) = (s.mem.value(feat::WIDTH), s.mem.value(feat::HEIGHT));
    let mut data = Vec::new();
    let mut bytes: usize = s.history.iter().map(|f| f.data.len()).sum();
    while s.history.len() >= HISTORY_FRAMES
        && s.history.front().is_some_and(|f| {
            f.sent_at.elapsed() > HISTORY_TIME || bytes + f.data.len() > HISTORY_BYTES
        })
    {
        if let Some(old) = s.history.pop_front() {
            bytes -= old.data.len();
            // The buffer is reused unless a resend still holds it.
            data = Arc::try_unwrap(old).map(|f| f.data).unwrap_or_default();
        }
    }
    match view.or(s.scene.as_ref()) {
        Some(scene) => {
            let (ox, oy) = (s.mem.value(feat::OFFSET_X), s.mem.value(feat::OFFSET_Y));
            let window = (ox as usize, oy as usize, w as usize, h as usize);
            scene.frame(&mut data, format, window);
        }
        None => pattern::render(&mut data, format, w as usize, h as usize, frame_no),
    }
    let f = Arc::new(SentFrame {
        block_id,
        extended,
        leader: ImageLeader {
            payload_type: gvsp::PAYLOAD_IMAGE,
            timestamp,
            pixel_format: format.pfnc(),
            width: w,
            height: h,
            offset_x: s.mem.value(feat::OFFSET_X),
            offset_y: s.mem.value(feat::OFFSET_Y),
        },
        data,
        data_size: s.data_size(),
        dest,
        sent_at: Instant::now(),
    });
    s.history.push_back(Arc::clone(&f));
    f
}

fn send(socket: &UdpSocket, f: &SentFrame, loss: &mut Loss, out: &mut Vec<u8>, budget: Duration) {
    let total = f.packets();
    let start = Instant::now();
    for pid in 0..total {
        if pid % PACING_CHUNK == 0 && pid > 0 {
            let target = start + budget.mul_f64(pid as f64 / total as f64);
            let now = Instant::now();
            if target > now {
                std::thread::sleep(target - now);
            }
        }
        if loss.drop_next() {
            continue;
        }
        f.packet(out, pid);
        let _ = socket.send_to(out, f.dest);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packets_cover_the_frame_and_parse() {
        let f = SentFrame {
            block_id: 9,
            extended: false,
            leader: ImageLeader {
                payload_type: gvsp::PAYLOAD_IMAGE,
                timestamp: 1,
                pixel_format: 0x0108_0001,
                width: 10,
                height: 10,
                offset_x: 0,
                offset_y: 0,
            },
            data: (0..100u8).collect(),
            data_size: 30,
            dest: "127.0.0.1:1".parse().unwrap(),
            sent_at: Instant::now(),
        };
        assert_eq!(f.packets(), 6);
        let mut out = Vec::new();
        let mut data = Vec::new();
        for pid in 0..6 {
            f.packet(&mut out, pid);
            let p = gvsp::parse(&out).unwrap();
            assert_eq!((p.block_id, p.packet_id as usize), (9, pid));
            if p.content == Content::Payload {
                data.extend_from_slice(p.data);
            }
        }
        assert_eq!(data, f.data);
    }

    #[test]
    fn block_ids_wrap_and_skip_zero() {
        assert_eq!(next_block_id(0xFFFE, false), 0xFFFF);
        assert_eq!(next_block_id(0xFFFF, false), 1);
        assert_eq!(next_block_id(0xFFFF, true), 0x1_0000);
        assert_eq!(next_block_id(u64::MAX, true), 1);
    }

    #[test]
    fn loss_rate_is_about_right() {
        let mut l = Loss {
            rate: 0.02,
            state: 7,
        };
        let dropped = (0..100_000).filter(|_| l.drop_next()).count();
        assert!((1500..2500).contains(&dropped), "{dropped}");
    }
}
