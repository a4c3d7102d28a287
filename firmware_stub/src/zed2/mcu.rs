//! The emulated ZED 2's sensor MCU behind its hidraw node: the feature reports that start, stop
//! and keep alive its stream, and the stream itself, one sensor report ([`drivers::camera::zed2::imu`],
//! the driver's own codec) every 1/400 s of CLOCK_MONOTONIC with the readings of the scripted motion
//! ([`super::motion`]) at the report's MCU time.
//!
//! As on the camera: the stream runs from a `[0x32, 1]` feature report until `[0x32, 0]` or until
//! no ping (`[0x21, 0xF2]`) came for [`imu::KEEP_ALIVE`]; the samples are taken on the MCU's own
//! timer (see [`Mcu::stream`]); the sample taken first after a video frame started is
//! marked `frame_sync` with the count of frames started; the magnetometer has a new reading every
//! 8th report (50 Hz), the barometer every 16th (25 Hz). Every open handle gets every report, as
//! hidraw gives each reader its own queue; a handle whose queue is full loses the report.

use super::device::Product;
use drivers::camera::zed2::discovery::{MCU_ZED2, MCU_ZED2I, VENDOR};
use drivers::camera::zed2::imu::{
    self, ACCEL_SCALE, Feature, GYRO_SCALE, MAG_SCALE, RawReport, Reading, Scales, TEMP_SCALE,
    TICK_NS, quantise,
};
use drivers::camera::zed2::sensors::{
    HIDIOCGRAWINFO, hidiocgfeature, hidiocsfeature, ioc_base, monotonic_s,
};
use nix::errno::Errno;
use nix::sys::socket::{MsgFlags, send};
use std::collections::VecDeque;
use std::os::fd::{AsRawFd, OwnedFd};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Frame starts remembered for the sync marks (a second at 100 fps).
const FRAMES_KEPT: usize = 100;

struct State {
    streaming: bool,
    last_contact: Instant,
    /// (CLOCK_MONOTONIC s, count) of the latest frame starts.
    frames: VecDeque<(f64, u32)>,
    frame_count: u32,
}

pub struct Mcu {
    product_id: u16,
    /// Send only this many bytes of each report (a fault for the driver's tests); `None`: all.
    truncate: Option<usize>,
    scales: Scales,
    /// CLOCK_MONOTONIC when the MCU started: its tick 0.
    boot_s: f64,
    state: Mutex<State>,
}

/// A degC or %-like value in units of `scale`, saturated.
fn fixed_i16(v: f64, scale: f64) -> i16 {
    quantise(v, scale)
}

fn fixed_u32(v: f64, scale: f64) -> u32 {
    (v / scale).round().clamp(0.0, f64::from(u32::MAX)) as u32
}

impl Mcu {
    /// `firmware`: the MCU's USB release (bcdDevice), which decides the barometer's units.
    /// `truncate`: send only the first bytes of each report (a faulty MCU).
    pub fn new(product: Product, firmware: u16, truncate: Option<usize>) -> Self {
        Self {
            truncate,
            product_id: match product {
                Product::Zed2 => MCU_ZED2,
                Product::Zed2i => MCU_ZED2I,
            },
            scales: Scales::for_firmware(firmware),
            boot_s: monotonic_s(),
            state: Mutex::new(State {
                streaming: false,
                last_contact: Instant::now(),
                frames: VecDeque::new(),
                frame_count: 0,
            }),
        }
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A video frame starts now: its CLOCK_MONOTONIC time (the buffer's timestamp), read under
    /// the MCU's lock so that the sample after it sees it.
    pub fn frame_started(&self) -> f64 {
        let mut s = self.lock();
        let t = monotonic_s();
        s.frame_count = s.frame_count.wrapping_add(1);
        let count = s.frame_count;
        s.frames.push_back((t, count));
        if s.frames.len() > FRAMES_KEPT {
            s.frames.pop_front();
        }
        t
    }

    /// One hidraw ioctl: `arg` holds the request's `_IOC_SIZE` bytes and is answered in place.
    pub fn ioctl(&self, cmd: u32, arg: &mut [u8]) -> Result<(), Errno> {
        if cmd == HIDIOCGRAWINFO {
            if arg.len() < 8 {
                return Err(Errno::EFAULT);
            }
            const BUS_USB: u32 = 3;
            arg[..4].copy_from_slice(&BUS_USB.to_le_bytes());
            arg[4..6].copy_from_slice(&VENDOR.to_le_bytes());
            arg[6..8].copy_from_slice(&self.product_id.to_le_bytes());
            Ok(())
        } else if ioc_base(cmd) == ioc_base(hidiocsfeature(0)) {
            // A request the MCU does not know is stalled on the bus: EPIPE, as hidraw returns.
            let f = Feature::decode(arg).map_err(|_| Errno::EPIPE)?;
            let mut s = self.lock();
            s.last_contact = Instant::now();
            if let Feature::Stream(on) = f {
                s.streaming = on;
            }
            Ok(())
        } else if ioc_base(cmd) == ioc_base(hidiocgfeature(0)) {
            if arg.len() < 2 || arg[0] != imu::REPORT_STREAM_STATUS {
                return Err(Errno::EPIPE);
            }
            let on = self.streams();
            arg.fill(0);
            arg[0] = imu::REPORT_STREAM_STATUS;
            arg[1] = u8::from(on);
            Ok(())
        } else {
            Err(Errno::ENOTTY)
        }
    }

    /// Whether the stream is on (and the host's pings have kept it so).
    fn streams(&self) -> bool {
        Self::streaming(&mut self.lock())
    }

    fn streaming(s: &mut State) -> bool {
        if s.streaming && s.last_contact.elapsed() > imu::KEEP_ALIVE {
            s.streaming = false;
        }
        s.streaming
    }

    /// The report of the `k`-th sample, taken at CLOCK_MONOTONIC `t_s`, the previous one at
    /// `prev_s`; `frames`: the latest frame starts.
    fn report(&self, frames: &VecDeque<(f64, u32)>, k: u64, t_s: f64, prev_s: f64) -> RawReport {
        let ticks = ((t_s - self.boot_s) * 1e9 / TICK_NS).round().max(0.0) as u64;
        let m = super::motion::at(ticks as f64 * TICK_NS * 1e-9);
        let sync = frames
            .iter()
            .rev()
            .find(|&&(tf, _)| tf > prev_s && tf <= t_s)
            .map(|&(_, c)| c);
        let new_every = |n: u64| {
            if k.is_multiple_of(n) {
                Reading::New
            } else {
                Reading::Old
            }
        };
        let moving = m.gyro.iter().map(|g| g * g).sum::<f64>().sqrt() > 0.3;
        RawReport {
            imu_valid: true,
            timestamp: ticks,
            gyro: m.gyro.map(|g| quantise(g, GYRO_SCALE)),
            accel: m.accel.map(|a| quantise(a, ACCEL_SCALE)),
            frame_sync: sync.is_some(),
            sync_capable: true,
            frame_sync_count: sync.unwrap_or(0),
            imu_temp: fixed_i16(m.imu_temperature_c, TEMP_SCALE),
            mag_status: new_every(8),
            mag: m.magnetic.map(|b| quantise(b, MAG_SCALE)),
            moving,
            moving_count: 0,
            falling: false,
            falling_count: 0,
            env_status: new_every(16),
            env_temp: fixed_i16(m.air_temperature_c, TEMP_SCALE),
            pressure: fixed_u32(m.pressure_pa, self.scales.pressure),
            humidity: fixed_u32(m.humidity_pct, self.scales.humidity),
            temp_left: fixed_i16(m.sensor_temperatures_c[0], TEMP_SCALE),
            temp_right: fixed_i16(m.sensor_temperatures_c[1], TEMP_SCALE),
        }
    }

    /// Streams to one handle (`out`: the server's end of the descriptor the application reads)
    /// until `closed`. The sensor samples on its own timer, whatever the host does: sample `k`
    /// is taken at `start + k / 400 s`, and a thread that woke late sends the samples whose time
    /// has come, each with its own time (the emulator's scheduling is not the MCU's).
    pub fn stream(&self, out: &OwnedFd, closed: &AtomicBool) {
        let period = 1.0 / imu::RATE_HZ;
        let start = monotonic_s();
        let mut k = 1u64;
        while !closed.load(Ordering::Relaxed) {
            let wait = start + k as f64 * period - monotonic_s();
            if wait > 0.0 {
                std::thread::sleep(Duration::from_secs_f64(wait));
            }
            loop {
                let t = start + k as f64 * period;
                let report = {
                    // The clock is read under the lock that frame starts are recorded under, so
                    // a frame that started before `t` is seen.
                    let mut s = self.lock();
                    if t > monotonic_s() {
                        break;
                    }
                    Self::streaming(&mut s).then(|| self.report(&s.frames, k, t, t - period))
                };
                k += 1;
                let Some(r) = report else { continue };
                let bytes = r.encode();
                let n = self.truncate.unwrap_or(bytes.len()).min(bytes.len());
                match send(
                    out.as_raw_fd(),
                    &bytes[..n],
                    MsgFlags::MSG_DONTWAIT | MsgFlags::MSG_NOSIGNAL,
                ) {
                    // A full queue loses the report, as hidraw's ring does.
                    Ok(_) | Err(Errno::EAGAIN) => {}
                    Err(_) => return,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use drivers::camera::zed2::imu::RawReport;

    #[test]
    fn feature_reports_start_and_stop_the_stream_and_unknown_ones_stall() {
        let mcu = Mcu::new(Product::Zed2, 0x1523, None);
        let mut status = [imu::REPORT_STREAM_STATUS, 9, 9];
        mcu.ioctl(hidiocgfeature(3), &mut status).unwrap();
        assert_eq!(status, [0x32, 0, 0]);
        let mut on = Feature::Stream(true).encode();
        mcu.ioctl(hidiocsfeature(2), &mut on).unwrap();
        mcu.ioctl(hidiocgfeature(3), &mut status).unwrap();
        assert_eq!(status[1], 1);
        let mut bad = [0x21u8, 0x01];
        assert_eq!(mcu.ioctl(hidiocsfeature(2), &mut bad), Err(Errno::EPIPE));
        mcu.lock().last_contact = Instant::now() - imu::KEEP_ALIVE - Duration::from_secs(1);
        assert!(
            !mcu.streams(),
            "no ping for longer than the keep-alive: the stream stops"
        );
        let mut ping = Feature::Ping.encode();
        mcu.ioctl(hidiocsfeature(2), &mut ping).unwrap();
        assert!(!mcu.streams(), "a ping does not restart a stopped stream");
        let mut info = [0u8; 8];
        mcu.ioctl(HIDIOCGRAWINFO, &mut info).unwrap();
        assert_eq!(&info[4..8], &[0x03, 0x2b, 0x81, 0xf7]);
        assert_eq!(mcu.ioctl(0x1234, &mut info), Err(Errno::ENOTTY));
    }

    #[test]
    fn a_report_carries_the_motion_and_marks_the_sample_after_a_frame() {
        let mcu = Mcu::new(Product::Zed2, 0x1523, None);
        let before = monotonic_s();
        let tf = mcu.frame_started();
        let frames = mcu.lock().frames.clone();
        let r = mcu.report(&frames, 16, tf + 0.001, before);
        let back = RawReport::decode(&r.encode()).unwrap();
        assert_eq!(back, r);
        assert_eq!(r.frame_sync_count, 1);
        assert!(r.frame_sync);
        let s = r.to_si(&mcu.scales);
        let m = super::super::motion::at(s.mcu_ns as f64 * 1e-9);
        for i in 0..3 {
            assert!((s.accel[i] - m.accel[i]).abs() <= ACCEL_SCALE / 2.0 + 1e-12);
            assert!((s.gyro[i] - m.gyro[i]).abs() <= GYRO_SCALE / 2.0 + 1e-12);
        }
        assert!(
            s.environment.is_some() && s.magnetic.is_some(),
            "k = 16: both new"
        );
        let later = mcu.report(&frames, 17, tf + 0.0035, tf + 0.001);
        assert!(!later.frame_sync, "one mark a frame");
        assert_eq!(later.env_status, Reading::Old);
    }
}
