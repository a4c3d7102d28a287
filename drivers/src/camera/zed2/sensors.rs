//! The ZED 2's sensor MCU over Linux hidraw: start the stream, keep it alive, read the reports
//! ([`super::imu`]) and put them on the frames' clock.
//!
//! hidraw (the kernel's Documentation/hid/hidraw.rst): read() returns one input report, its id
//! first for a device with numbered reports; HIDIOCSFEATURE(len) writes a feature report (id in
//! byte 0), HIDIOCGFEATURE(len) reads one (id in byte 0 on the way in, the report on the way out).
//!
//! The clock: the MCU stamps each sample with its own tick counter; V4L2 stamps the frames with
//! CLOCK_MONOTONIC. A report arrives some transport delay after its sample; the smallest
//! (arrival - MCU time) seen so far is the best estimate of the offset between the clocks (the
//! delay's floor; the one-way estimate of NTP-style synchronisation), so each sample's
//! `host_s` is its MCU time plus that minimum. The samples the MCU marks as taken at a frame's
//! start (`frame_sync`) let the caller check the result against the frames' own timestamps.
//! The reference driver (`zed-open-capture`) also rescales the MCU's rate against the host's
//! over 50 sync marks; over the minutes of a picking run the drift of a crystal (tens of ppm) is
//! far below one sample period, so the offset alone is kept.

use super::imu::{Feature, ImuSample, RATE_HZ, RawReport, Scales, decode_stream_status};
use crate::camera::CameraError;
use std::fs::File;
use std::io::Read;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// `_IOC(dir, 'H', nr, len)` of linux/hidraw.h.
const fn hid_ioc(dir: u32, nr: u32, len: usize) -> u32 {
    (dir << 30) | ((len as u32) << 16) | ((b'H' as u32) << 8) | nr
}
const IOC_WRITE: u32 = 1;
const IOC_READ: u32 = 2;

/// HIDIOCSFEATURE(len).
pub const fn hidiocsfeature(len: usize) -> u32 {
    hid_ioc(IOC_WRITE | IOC_READ, 0x06, len)
}
/// HIDIOCGFEATURE(len).
pub const fn hidiocgfeature(len: usize) -> u32 {
    hid_ioc(IOC_WRITE | IOC_READ, 0x07, len)
}
/// HIDIOCGRAWINFO: `struct hidraw_devinfo { u32 bustype; s16 vendor; s16 product; }`.
pub const HIDIOCGRAWINFO: u32 = hid_ioc(IOC_READ, 0x03, 8);
/// The _IOC number of a request with its size field cleared (to match the sized requests).
pub const fn ioc_base(cmd: u32) -> u32 {
    cmd & !(0x3fff << 16)
}

/// One sample on the frames' clock.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct TimedSample {
    /// CLOCK_MONOTONIC, seconds: the clock of the video buffers' timestamps.
    pub host_s: f64,
    #[serde(flatten)]
    pub sample: ImuSample,
}

/// The stream's counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ImuStats {
    pub reports: u64,
    /// Samples the MCU's timestamps say were missed (gaps of more than 1.5 periods).
    pub missed: u64,
    /// Samples dropped because the reader's queue was full.
    pub overflowed: u64,
    pub pings: u64,
    /// The current clock offset, host CLOCK_MONOTONIC minus MCU time, seconds.
    pub offset_s: f64,
}

/// The sensor stream of one camera's MCU, read by a thread of its own.
pub struct ImuStream {
    node: PathBuf,
    file: Arc<File>,
    rx: Receiver<Result<TimedSample, CameraError>>,
    stop: Arc<AtomicBool>,
    stats: Arc<Mutex<ImuStats>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// Queue between the reader and the caller: 10 s of samples.
const QUEUE: usize = 4000;

fn io_err(node: &Path, what: &str, e: std::io::Error) -> CameraError {
    if e.raw_os_error() == Some(libc::ENODEV) {
        CameraError::Disconnected(format!("{}: {what}: {e}", node.display()))
    } else {
        CameraError::Other(format!("{}: {what}: {e}", node.display()))
    }
}

/// One feature-report ioctl on `buf` (its id in byte 0).
fn feature(file: &File, cmd: u32, buf: &mut [u8]) -> std::io::Result<usize> {
    // SAFETY: `buf` is valid for `buf.len()` bytes, the size the request encodes.
    let r = unsafe { libc::ioctl(file.as_raw_fd(), cmd as _, buf.as_mut_ptr()) };
    if r < 0 {
        Err(std::io::Error::last_os_error())
    } else {
        Ok(r as usize)
    }
}

fn send(file: &File, f: Feature) -> std::io::Result<()> {
    let mut b = f.encode();
    feature(file, hidiocsfeature(b.len()), &mut b).map(|_| ())
}

/// CLOCK_MONOTONIC, seconds.
pub fn monotonic_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: writes into `ts`.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// The receiving side's bookkeeping: the clock offset, gaps and the keep-alive, apart from the
/// file so that it is tested without one.
#[derive(Debug)]
pub struct Clock {
    offset_s: Option<f64>,
    last_mcu_ns: Option<u64>,
}

impl Default for Clock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock {
    pub fn new() -> Self {
        Self {
            offset_s: None,
            last_mcu_ns: None,
        }
    }

    /// Takes a sample that arrived at `arrival_s`; its host time and the samples missed before it.
    pub fn place(&mut self, sample: &ImuSample, arrival_s: f64) -> (f64, u64) {
        let mcu_s = sample.mcu_ns as f64 * 1e-9;
        let delay = arrival_s - mcu_s;
        let offset = self.offset_s.map_or(delay, |o| o.min(delay));
        self.offset_s = Some(offset);
        let period_ns = 1e9 / RATE_HZ;
        let missed = match self.last_mcu_ns {
            Some(prev) if sample.mcu_ns > prev => {
                let periods = (sample.mcu_ns - prev) as f64 / period_ns;
                if periods > 1.5 {
                    periods.round() as u64 - 1
                } else {
                    0
                }
            }
            _ => 0,
        };
        self.last_mcu_ns = Some(sample.mcu_ns);
        (mcu_s + offset, missed)
    }

    pub fn offset_s(&self) -> Option<f64> {
        self.offset_s
    }
}

impl ImuStream {
    /// Opens the MCU's hidraw node, starts its stream and the reader. `firmware` is the MCU's
    /// USB release (bcdDevice), which decides the barometer's units.
    pub fn open(node: &Path, firmware: u16) -> Result<Self, CameraError> {
        let file = File::options()
            .read(true)
            .write(true)
            .open(node)
            .map_err(|e| io_err(node, "open", e))?;
        let mut info = [0u8; 8];
        feature(&file, HIDIOCGRAWINFO, &mut info).map_err(|e| io_err(node, "HIDIOCGRAWINFO", e))?;
        let vendor = u16::from_le_bytes([info[4], info[5]]);
        if vendor != super::discovery::VENDOR {
            return Err(CameraError::Other(format!(
                "{}: HID vendor {vendor:04x}, not Stereolabs' {:04x}",
                node.display(),
                super::discovery::VENDOR
            )));
        }
        send(&file, Feature::Stream(true)).map_err(|e| io_err(node, "start the stream", e))?;
        let mut status = [0u8; 65];
        status[0] = super::imu::REPORT_STREAM_STATUS;
        // The kernel fills the buffer from byte 0 and returns the length; an emulated node may
        // return 0, so the whole buffer is read.
        feature(&file, hidiocgfeature(status.len()), &mut status)
            .map_err(|e| io_err(node, "read the stream status", e))?;
        match decode_stream_status(&status) {
            Ok(true) => {}
            Ok(false) => {
                return Err(CameraError::Other(format!(
                    "{}: the MCU did not start its stream",
                    node.display()
                )));
            }
            Err(e) => return Err(CameraError::Other(format!("{}: {e}", node.display()))),
        }
        let file = Arc::new(file);
        let (tx, rx) = std::sync::mpsc::sync_channel(QUEUE);
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(Mutex::new(ImuStats::default()));
        let reader = Reader {
            node: node.to_path_buf(),
            file: file.clone(),
            scales: Scales::for_firmware(firmware),
            stop: stop.clone(),
            stats: stats.clone(),
            overflowed: AtomicU64::new(0),
        };
        let thread = std::thread::Builder::new()
            .name("zed2-imu".into())
            .spawn(move || reader.run(tx))
            .map_err(|e| CameraError::Other(format!("imu thread: {e}")))?;
        Ok(Self {
            node: node.to_path_buf(),
            file,
            rx,
            stop,
            stats,
            thread: Some(thread),
        })
    }

    /// The next sample, waiting at most `timeout`; `Ok(None)` when none came.
    pub fn next_timeout(&self, timeout: Duration) -> Result<Option<TimedSample>, CameraError> {
        match self.rx.recv_timeout(timeout) {
            Ok(r) => r.map(Some),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(CameraError::Disconnected(format!(
                "{}: the sensor stream ended",
                self.node.display()
            ))),
        }
    }

    /// Every sample already received (without waiting); the first error ends the list.
    pub fn drain(&self) -> Result<Vec<TimedSample>, CameraError> {
        let mut out = Vec::new();
        while let Ok(r) = self.rx.try_recv() {
            out.push(r?);
        }
        Ok(out)
    }

    pub fn stats(&self) -> ImuStats {
        *self.stats.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl Drop for ImuStream {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let _ = send(&self.file, Feature::Stream(false));
    }
}

struct Reader {
    node: PathBuf,
    file: Arc<File>,
    scales: Scales,
    stop: Arc<AtomicBool>,
    stats: Arc<Mutex<ImuStats>>,
    overflowed: AtomicU64,
}

impl Reader {
    fn run(self, tx: SyncSender<Result<TimedSample, CameraError>>) {
        if let Err(e) = self.read_all(&tx) {
            let _ = tx.send(Err(e));
        }
    }

    fn read_all(
        &self,
        tx: &SyncSender<Result<TimedSample, CameraError>>,
    ) -> Result<(), CameraError> {
        let mut clock = Clock::new();
        let mut last_ping = Instant::now();
        // One byte more than a report, so that a longer one is seen as such.
        let mut buf = [0u8; super::imu::REPORT_LEN + 1];
        let mut file: &File = &self.file;
        while !self.stop.load(Ordering::Relaxed) {
            // The reference pings about once a second, well inside the MCU's keep-alive.
            if last_ping.elapsed() >= Duration::from_secs(1) {
                send(&self.file, Feature::Ping).map_err(|e| io_err(&self.node, "ping", e))?;
                last_ping = Instant::now();
                self.stats.lock().unwrap_or_else(|p| p.into_inner()).pings += 1;
            }
            let mut p = libc::pollfd {
                fd: self.file.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: one valid pollfd.
            let r = unsafe { libc::poll(&mut p, 1, 100) };
            if r < 0 {
                let e = std::io::Error::last_os_error();
                if e.kind() == std::io::ErrorKind::Interrupted {
                    continue;
                }
                return Err(io_err(&self.node, "poll", e));
            }
            if p.revents & (libc::POLLHUP | libc::POLLERR) != 0 && p.revents & libc::POLLIN == 0 {
                return Err(CameraError::Disconnected(format!(
                    "{}: the sensor MCU is gone",
                    self.node.display()
                )));
            }
            if r == 0 {
                continue;
            }
            let n = file
                .read(&mut buf)
                .map_err(|e| io_err(&self.node, "read", e))?;
            if n == 0 {
                return Err(CameraError::Disconnected(format!(
                    "{}: the sensor MCU is gone",
                    self.node.display()
                )));
            }
            let arrival = monotonic_s();
            let raw = RawReport::decode(&buf[..n])
                .map_err(|e| CameraError::Other(format!("{}: {e}", self.node.display())))?;
            let sample = raw.to_si(&self.scales);
            let (host_s, missed) = clock.place(&sample, arrival);
            {
                let mut s = self.stats.lock().unwrap_or_else(|p| p.into_inner());
                s.reports += 1;
                s.missed += missed;
                s.offset_s = clock.offset_s().unwrap_or(0.0);
                s.overflowed = self.overflowed.load(Ordering::Relaxed);
            }
            match tx.try_send(Ok(TimedSample { host_s, sample })) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) => {
                    self.overflowed.fetch_add(1, Ordering::Relaxed);
                }
                Err(TrySendError::Disconnected(_)) => return Ok(()),
            }
        }
        Ok(())
    }
}

/// What a stream delivered beside the frames: the rate on both clocks and how the samples marked
/// at a frame's start sit against the frames' own timestamps.
#[derive(Debug, Default)]
pub struct ImuTally {
    samples: u64,
    first: Option<(u64, f64)>,
    last: Option<(u64, f64)>,
    /// host_s of the samples marked `frame_sync`.
    marks: Vec<f64>,
    frames: Vec<f64>,
}

/// [`ImuTally`]'s figures.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ImuSummary {
    pub samples: u64,
    /// Samples per second of the MCU's clock (first to last sample).
    pub rate_mcu_hz: f64,
    /// Samples per second of the host's clock (first to last arrival on the frames' clock).
    pub rate_host_hz: f64,
    /// Samples marked as taken at a frame's start.
    pub sync_marks: u64,
    /// Marks with a frame within half the frames' spacing.
    pub sync_paired: u64,
    /// Frames taken while the samples came (first to last sample): each should have its mark.
    pub frames_during: u64,
    /// The largest |mark - its frame's timestamp| over the paired marks, seconds.
    pub sync_error_max_s: Option<f64>,
}

impl ImuTally {
    pub fn sample(&mut self, s: &TimedSample) {
        self.samples += 1;
        let at = (s.sample.mcu_ns, s.host_s);
        self.first.get_or_insert(at);
        self.last = Some(at);
        if s.sample.frame_sync.is_some() {
            self.marks.push(s.host_s);
        }
    }

    /// A frame's timestamp (CLOCK_MONOTONIC s), in the order they came.
    pub fn frame(&mut self, stamp_s: f64) {
        self.frames.push(stamp_s);
    }

    pub fn summary(&self) -> ImuSummary {
        let rate = |a: f64, b: f64| {
            if b > a {
                (self.samples - 1) as f64 / (b - a)
            } else {
                0.0
            }
        };
        let (rate_mcu_hz, rate_host_hz) = match (self.first, self.last) {
            (Some(f), Some(l)) => (rate(f.0 as f64 * 1e-9, l.0 as f64 * 1e-9), rate(f.1, l.1)),
            _ => (0.0, 0.0),
        };
        let mut frames = self.frames.clone();
        frames.sort_by(f64::total_cmp);
        let nearest = |t: f64| {
            let i = frames.partition_point(|&f| f < t);
            [i.checked_sub(1), Some(i)]
                .into_iter()
                .flatten()
                .filter_map(|j| frames.get(j))
                .map(|f| (f - t).abs())
                .reduce(f64::min)
        };
        // A mark is paired with the nearest frame within half the frames' spacing (the median
        // one); a mark without one is a frame the caller did not get (dropped, or before the
        // first / after the last it took).
        let mut gaps: Vec<f64> = frames.windows(2).map(|w| w[1] - w[0]).collect();
        gaps.sort_by(f64::total_cmp);
        let spacing = gaps.get(gaps.len() / 2).copied().unwrap_or(f64::INFINITY);
        let paired: Vec<f64> = self
            .marks
            .iter()
            .filter_map(|&m| nearest(m))
            .filter(|&d| d <= spacing / 2.0)
            .collect();
        ImuSummary {
            samples: self.samples,
            rate_mcu_hz,
            rate_host_hz,
            sync_marks: self.marks.len() as u64,
            sync_paired: paired.len() as u64,
            frames_during: match (self.first, self.last) {
                (Some(f), Some(l)) => {
                    frames.iter().filter(|&&t| t >= f.1 && t <= l.1).count() as u64
                }
                _ => 0,
            },
            sync_error_max_s: paired.into_iter().reduce(f64::max),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(mcu_ns: u64) -> ImuSample {
        RawReport {
            timestamp: (mcu_ns as f64 / super::super::imu::TICK_NS).round() as u64,
            ..RawReport::default()
        }
        .to_si(&Scales::for_firmware(0x0309))
    }

    #[test]
    fn the_offset_is_the_smallest_delay_and_gaps_are_counted() {
        let mut c = Clock::new();
        // MCU time 1 s arrives at host 101.003 s, then a faster one shows the floor of 1 ms.
        let (t, missed) = c.place(&at(1_000_000_000), 101.003);
        assert!((t - 101.003).abs() < 1e-6 && missed == 0);
        let (t, missed) = c.place(&at(1_002_500_000), 101.0035);
        assert!((t - 101.0035).abs() < 1e-4, "{t}");
        assert_eq!(missed, 0);
        // Three periods later: two samples missed; placed with the 1 ms floor.
        let (t, missed) = c.place(&at(1_010_000_000), 101.020);
        assert_eq!(missed, 2);
        assert!((t - (1.010 + c.offset_s().unwrap())).abs() < 1e-9);
        assert!((c.offset_s().unwrap() - 100.001).abs() < 1e-4);
    }

    #[test]
    fn the_tally_counts_the_rate_on_both_clocks_and_the_marks_against_the_frames() {
        let mut t = ImuTally::default();
        for k in 0..=800u64 {
            let mut s = at(k * 2_500_000);
            s.frame_sync = (k % 40 == 3).then_some(k as u32);
            t.sample(&TimedSample {
                host_s: 50.0 + k as f64 * 0.0025,
                sample: s,
            });
        }
        for f in 0..20 {
            t.frame(50.0 + f as f64 * 0.1 + 0.006);
        }
        let s = t.summary();
        assert_eq!(s.samples, 801);
        assert!((s.rate_mcu_hz - 400.0).abs() < 0.1, "{s:?}");
        assert!((s.rate_host_hz - 400.0).abs() < 1e-6, "{s:?}");
        assert_eq!(s.sync_marks, 20);
        assert_eq!(s.sync_paired, 20);
        assert_eq!(s.frames_during, 20);
        // Marks at 7.5 ms after each 100 ms, frames at 6 ms: 1.5 ms apart.
        assert!((s.sync_error_max_s.unwrap() - 0.0015).abs() < 1e-6, "{s:?}");
    }

    #[test]
    fn ioctl_numbers_are_the_kernels() {
        // linux/hidraw.h on x86-64: HIDIOCGRAWINFO 0x80084803, HIDIOCSFEATURE(2) 0xC0024806.
        assert_eq!(HIDIOCGRAWINFO, 0x8008_4803);
        assert_eq!(hidiocsfeature(2), 0xC002_4806);
        assert_eq!(hidiocgfeature(65), 0xC041_4807);
        assert_eq!(ioc_base(hidiocsfeature(9)), ioc_base(hidiocsfeature(2)));
    }
}
