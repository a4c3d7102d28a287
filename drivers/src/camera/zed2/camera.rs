//! A ZED 2 / 2i as a [`StereoCamera`]: V4L2 capture through the `v4l` crate (memory-mapped
//! streaming, V4L2 UAPI "Streaming I/O (Memory Mapping)"), the serial number through the vendor
//! extension unit ([`super::xu`]), and the factory calibration `SN<serial>.conf` for the streamed
//! resolution.
//!
//! Both eyes arrive in one buffer, so a pair can never be made of two exposures; what can go wrong
//! is counted instead ([`Stats`]): frames the camera produced that never reached us (gaps in the
//! buffers' `sequence`, V4L2 UAPI VIDIOC_DQBUF), frames that waited in the queue longer than a frame
//! period before we took them (late), and buffers the driver marked V4L2_BUF_FLAG_ERROR or filled
//! short (incomplete; skipped). Stamps are the driver's buffer timestamps (CLOCK_MONOTONIC for
//! uvcvideo, V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC), in seconds.

use super::controls::{Range, Setting};
use super::discovery::{self, Found, Roots};
use super::mode::Mode;
use super::xu;
use super::yuyv;
use crate::camera::files::zed;
use crate::camera::{CameraError, StereoCalibration, StereoCamera, StereoFrame};
use image::RgbImage;
use std::path::{Path, PathBuf};
use std::time::Duration;
use v4l::buffer::{Flags, Type};
use v4l::io::traits::CaptureStream;
use v4l::prelude::*;
use v4l::v4l_sys as sys;
use v4l::video::Capture;
use v4l::{Format, FourCC};

/// Where the ZED SDK keeps factory calibrations.
pub const SDK_SETTINGS: &str = "/usr/local/zed/settings";

/// Which camera to open.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Select {
    /// The first ZED 2 / 2i discovery finds.
    First,
    /// The one with this serial number.
    Serial(u32),
    /// The one behind this video node.
    Device(PathBuf),
}

/// Where the factory calibration comes from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Calibration {
    /// `SN<serial>.conf` in these folders, then in [`SDK_SETTINGS`].
    Search(Vec<PathBuf>),
    /// This file, which must be named for the camera's serial.
    File(PathBuf),
}

#[derive(Clone, Debug)]
pub struct Zed2Config {
    pub roots: Roots,
    pub select: Select,
    pub mode: Mode,
    pub calibration: Calibration,
    /// Capture buffers to ask for.
    pub buffers: u32,
    /// Longest wait for one frame.
    pub timeout: Duration,
}

/// The stream's counters since open.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Stats {
    /// Pairs delivered.
    pub frames: u64,
    /// Frames the camera produced that never reached us (sequence gaps).
    pub dropped: u64,
    /// Frames that waited more than a frame period in the queue.
    pub late: u64,
    /// Buffers marked as errors or filled short, skipped.
    pub incomplete: u64,
}

/// One pair with the camera's frame sequence number.
#[derive(Clone, Debug)]
pub struct ZedFrame {
    pub pair: StereoFrame,
    pub sequence: u32,
}

pub struct Zed2Camera {
    found: Found,
    serial: u32,
    conf: PathBuf,
    calibration: StereoCalibration,
    mode: Mode,
    // The stream borrows nothing from the device but must go first (STREAMOFF, munmap, close).
    stream: MmapStream<'static>,
    dev: Device,
    last_sequence: Option<u32>,
    stats: Stats,
    timeout_s: f64,
}

fn other(msg: String) -> CameraError {
    CameraError::Other(msg)
}

/// One UVCIOC_CTRL_QUERY on the vendor unit.
fn xu_query(fd: i32, query: u8, data: &mut [u8]) -> std::io::Result<()> {
    let mut q = xu::UvcXuControlQuery {
        unit: xu::CBS_UNIT,
        selector: xu::CBS_SELECTOR,
        query,
        size: data.len() as u16,
        data: data.as_mut_ptr(),
    };
    // SAFETY: `q` and the buffer it points to live across the call; the request's size matches
    // `struct uvc_xu_control_query`.
    let r = unsafe { libc::ioctl(fd, xu::UVCIOC_CTRL_QUERY as libc::Ioctl, &mut q) };
    if r < 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

/// The serial number, read from the unit's flash through the extension unit.
pub fn read_serial(fd: i32) -> Result<u32, String> {
    let mut len = [0u8; 2];
    xu_query(fd, xu::request::GET_LEN, &mut len)
        .map_err(|e| format!("extension unit 4 GET_LEN: {e}"))?;
    let n = xu::parse_len(&len).map_err(|e| e.to_string())?;
    if n != xu::CBS_LEN {
        return Err(format!(
            "the extension unit's control is {n} bytes, not {} (a USB 2 link?)",
            xu::CBS_LEN
        ));
    }
    let mut cmd = xu::flash_read_command(xu::UNIQUE_ID_ADDR, xu::UNIQUE_ID_LEN);
    let sent = cmd;
    xu_query(fd, xu::request::SET_CUR, &mut cmd)
        .map_err(|e| format!("extension unit SET_CUR: {e}"))?;
    let mut answer = [0u8; xu::CBS_LEN];
    xu_query(fd, xu::request::GET_CUR, &mut answer)
        .map_err(|e| format!("extension unit GET_CUR: {e}"))?;
    let id = xu::flash_data(&sent, &answer).map_err(|e| e.to_string())?;
    xu::parse_serial(id).map_err(|e| e.to_string())
}

/// The serial number of the camera `found` (opens its node for the extension unit's answer).
pub fn probe_serial(found: &Found) -> Result<u32, String> {
    let dev = Device::with_path(&found.video)
        .map_err(|e| format!("open {}: {e}", found.video.display()))?;
    read_serial(dev.handle().fd()).map_err(|e| format!("{}: {e}", found.video.display()))
}

/// The factory calibration file of `serial`.
pub fn find_conf(serial: u32, calibration: &Calibration) -> Result<PathBuf, String> {
    let name = format!("SN{serial}.conf");
    match calibration {
        Calibration::File(path) => {
            let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
            if let Some(other) = stem.strip_prefix("SN").and_then(|s| s.parse::<u32>().ok())
                && other != serial
            {
                return Err(format!(
                    "{} is the calibration of serial {other}; this camera is serial {serial}",
                    path.display()
                ));
            }
            Ok(path.clone())
        }
        Calibration::Search(dirs) => {
            let mut looked = Vec::new();
            for dir in dirs.iter().cloned().chain([PathBuf::from(SDK_SETTINGS)]) {
                let p = dir.join(&name);
                if p.is_file() {
                    return Ok(p);
                }
                looked.push(dir.display().to_string());
            }
            Err(format!(
                "no {name} (the factory calibration of serial {serial}) in {}: get it from \
                 Stereolabs for this serial, or name its folder with --calibration-dir",
                looked.join(", ")
            ))
        }
    }
}

/// Opens the video node of `found` and reads its serial.
fn open_node(found: &Found) -> Result<(Device, u32), CameraError> {
    let node = found.video.display();
    let dev = Device::with_path(&found.video).map_err(|e| other(format!("open {node}: {e}")))?;
    let caps = dev
        .query_caps()
        .map_err(|e| other(format!("{node}: VIDIOC_QUERYCAP: {e}")))?;
    let need = v4l::capability::Flags::VIDEO_CAPTURE | v4l::capability::Flags::STREAMING;
    if !caps.capabilities.contains(need) {
        return Err(other(format!(
            "{node} ({}) cannot stream video: capabilities {}",
            caps.card, caps.capabilities
        )));
    }
    let serial = read_serial(dev.handle().fd()).map_err(|e| other(format!("{node}: {e}")))?;
    Ok((dev, serial))
}

impl Zed2Camera {
    pub fn open(config: &Zed2Config) -> Result<Self, CameraError> {
        let sys_root = config.roots.sys.display();
        let (found, dev, serial) = match &config.select {
            Select::Device(node) => {
                let found =
                    discovery::identify(&config.roots, node).map_err(|e| other(e.to_string()))?;
                let (dev, serial) = open_node(&found)?;
                (found, dev, serial)
            }
            Select::First => {
                let found = discovery::discover(&config.roots)
                    .into_iter()
                    .next()
                    .ok_or_else(|| other(format!("no ZED 2 / 2i in {sys_root}")))?;
                let (dev, serial) = open_node(&found)?;
                (found, dev, serial)
            }
            Select::Serial(want) => {
                let mut seen = Vec::new();
                let mut hit = None;
                for found in discovery::discover(&config.roots) {
                    let (dev, serial) = open_node(&found)?;
                    if serial == *want {
                        hit = Some((found, dev, serial));
                        break;
                    }
                    seen.push(serial.to_string());
                }
                hit.ok_or_else(|| {
                    other(format!(
                        "no ZED 2 / 2i with serial {want} in {sys_root} (serials found: {})",
                        if seen.is_empty() {
                            "none".to_string()
                        } else {
                            seen.join(", ")
                        }
                    ))
                })?
            }
        };
        let conf = find_conf(serial, &config.calibration).map_err(other)?;
        let text = std::fs::read_to_string(&conf)
            .map_err(|e| other(format!("{}: {e}", conf.display())))?;
        let calibration =
            zed::parse(&conf, &text, config.mode.resolution).map_err(|e| other(e.to_string()))?;
        let node = found.video.display().to_string();
        let (w, h) = config.mode.frame_size();
        let yuyv = FourCC::new(b"YUYV");
        let got = dev
            .set_format(&Format::new(w, h, yuyv))
            .map_err(|e| other(format!("{node}: VIDIOC_S_FMT {w}x{h} YUYV: {e}")))?;
        if (got.width, got.height, got.fourcc) != (w, h, yuyv) {
            return Err(other(format!(
                "{node}: the camera has no mode {} (asked {w}x{h} YUYV, it gave {}x{} {})",
                config.mode, got.width, got.height, got.fourcc
            )));
        }
        let params = dev
            .set_params(&v4l::video::capture::Parameters::with_fps(config.mode.fps))
            .map_err(|e| {
                other(format!(
                    "{node}: VIDIOC_S_PARM {} fps: {e}",
                    config.mode.fps
                ))
            })?;
        let fps = params.interval.denominator as f64 / params.interval.numerator.max(1) as f64;
        if (fps - f64::from(config.mode.fps)).abs() > 0.01 {
            return Err(other(format!(
                "{node}: the camera has no mode {} (it runs {w}x{h} at {fps:.3} fps)",
                config.mode
            )));
        }
        let mut stream = MmapStream::with_buffers(&dev, Type::VideoCapture, config.buffers.max(2))
            .map_err(|e| other(format!("{node}: VIDIOC_REQBUFS / mmap: {e}")))?;
        stream.set_timeout(config.timeout);
        Ok(Self {
            found,
            serial,
            conf,
            calibration,
            mode: config.mode,
            stream,
            dev,
            last_sequence: None,
            stats: Stats::default(),
            timeout_s: config.timeout.as_secs_f64(),
        })
    }

    pub fn serial(&self) -> u32 {
        self.serial
    }

    pub fn found(&self) -> &Found {
        &self.found
    }

    /// The factory calibration file in use.
    pub fn conf(&self) -> &Path {
        &self.conf
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn stats(&self) -> Stats {
        self.stats
    }

    /// The camera's range of `setting`.
    pub fn range(&self, setting: Setting) -> Result<Range, CameraError> {
        // SAFETY: all-zero is a valid v4l2_query_ext_ctrl.
        let mut q: sys::v4l2_query_ext_ctrl = unsafe { std::mem::zeroed() };
        q.id = setting.id();
        // SAFETY: `q` is the request's argument struct and lives across the call.
        unsafe {
            v4l::v4l2::ioctl(
                self.dev.handle().fd(),
                v4l::v4l2::vidioc::VIDIOC_QUERY_EXT_CTRL,
                &mut q as *mut _ as *mut std::os::raw::c_void,
            )
        }
        .map_err(|e| {
            other(format!(
                "{}: the camera has no {} control ({e})",
                self.found.video.display(),
                setting.name()
            ))
        })?;
        Ok(Range {
            min: q.minimum,
            max: q.maximum,
            step: q.step,
            default: q.default_value,
        })
    }

    /// Sets `setting`, refusing a value outside the camera's range.
    pub fn set(&mut self, setting: Setting, value: i64) -> Result<(), CameraError> {
        let value = self.range(setting)?.check(setting, value).map_err(other)?;
        self.dev
            .set_control(v4l::Control {
                id: setting.id(),
                value: v4l::control::Value::Integer(value),
            })
            .map_err(|e| {
                other(format!(
                    "{}: set {}: {e}",
                    self.found.video.display(),
                    setting.name()
                ))
            })
    }

    pub fn get(&self, setting: Setting) -> Result<i64, CameraError> {
        let c = self.dev.control(setting.id()).map_err(|e| {
            other(format!(
                "{}: get {}: {e}",
                self.found.video.display(),
                setting.name()
            ))
        })?;
        match c.value {
            v4l::control::Value::Integer(v) => Ok(v),
            v4l::control::Value::Boolean(b) => Ok(i64::from(b)),
            v => Err(other(format!(
                "{}: {} is {v:?}, not a number",
                self.found.video.display(),
                setting.name()
            ))),
        }
    }

    /// The next pair and its sequence number.
    pub fn next_frame(&mut self) -> Result<ZedFrame, CameraError> {
        let node = self.found.video.display().to_string();
        let (w, h) = self.mode.frame_size();
        let period = 1.0 / f64::from(self.mode.fps);
        loop {
            let (buf, meta) = match self.stream.next() {
                Ok(x) => x,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                    return Err(CameraError::Timeout(self.timeout_s));
                }
                Err(e) => return Err(CameraError::Disconnected(format!("{node}: {e}"))),
            };
            if let Some(prev) = self.last_sequence {
                self.stats.dropped += u64::from(meta.sequence.wrapping_sub(prev).wrapping_sub(1));
            }
            self.last_sequence = Some(meta.sequence);
            if meta.flags.contains(Flags::ERROR) || (meta.bytesused as usize) < (2 * w * h) as usize
            {
                self.stats.incomplete += 1;
                continue;
            }
            let stamp = meta.timestamp.sec as f64 + meta.timestamp.usec as f64 * 1e-6;
            if monotonic_now() - stamp > period {
                self.stats.late += 1;
            }
            let (mut left, mut right) = (RgbImage::new(0, 0), RgbImage::new(0, 0));
            yuyv::split(buf, w, h, &mut left, &mut right)
                .map_err(|e| other(format!("{node}: {e}")))?;
            self.stats.frames += 1;
            return Ok(ZedFrame {
                sequence: meta.sequence,
                pair: StereoFrame {
                    left,
                    right,
                    left_stamp_s: stamp,
                    right_stamp_s: stamp,
                    calibration_id: self.calibration.id.clone(),
                },
            });
        }
    }
}

/// CLOCK_MONOTONIC in seconds: the clock of the buffers' timestamps.
fn monotonic_now() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: writes into `ts`.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

impl StereoCamera for Zed2Camera {
    fn calibration(&self) -> &StereoCalibration {
        &self.calibration
    }

    /// The first pair exposed after the call. The camera runs free and its queued buffers hold
    /// frames exposed earlier (while the arm was still moving, when a runner asks for a pair
    /// once it has settled); those are passed over, by their start-of-exposure stamps.
    fn next_pair(&mut self) -> Result<StereoFrame, CameraError> {
        let asked = monotonic_now();
        loop {
            let f = self.next_frame()?;
            if f.pair.left_stamp_s >= asked {
                return Ok(f.pair);
            }
        }
    }
}
