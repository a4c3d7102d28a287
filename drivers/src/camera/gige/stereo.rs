//! A stereo rig of two GigE Vision cameras triggered together by software trigger, as the
//! [`StereoCamera`] the perception pipeline reads from.
//!
//! Both cameras run with `TriggerMode = On`, `TriggerSource = Software`; each pair is one
//! `TriggerSoftware` to the left camera and one to the right, back to back. The two cameras keep
//! clocks of their own, so frames are paired by their timestamps mapped onto the host's clock
//! ([`Clock`], from each camera's timestamp latch): a pair is two frames within the pairing tolerance.
//! A frame left over from an earlier trigger (its partner was lost) is older than the other by about
//! a trigger period and is dropped for the next frame of its camera. Both stamps of a
//! [`StereoFrame`] are on the left camera's clock, in seconds, so that their difference is the real
//! skew of the pair.

use super::pixel::PixelFormat;
use super::session::{Session, Setting};
use super::stream::Frame;
use super::{GigeError, Result};
use crate::camera::{CameraError, StereoCalibration, StereoCamera, StereoFrame};
use image::RgbImage;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

/// Frames of one camera dropped, at most, while looking for the partner of the other's.
const MAX_DROPS: usize = 3;

/// Two software-triggered cameras.
pub struct GigeStereo {
    left: Session,
    right: Session,
    calibration: StereoCalibration,
    tolerance_s: f64,
    timeout: Duration,
    unpaired: u64,
}

fn camera_error(e: GigeError) -> CameraError {
    match e {
        GigeError::Lost(m) => CameraError::Disconnected(m),
        e => CameraError::Other(e.to_string()),
    }
}

impl GigeStereo {
    /// Opens both cameras for software-triggered acquisition, with `settings` applied to each
    /// (geometry, pixel format, exposure). `tolerance_s` is the largest skew of a pair; `timeout`
    /// the longest wait for one frame.
    pub fn open(
        left: SocketAddr,
        right: SocketAddr,
        settings: &[(&str, Setting)],
        calibration: StereoCalibration,
        tolerance_s: f64,
        timeout: Duration,
    ) -> Result<Self> {
        let mut all: Vec<(&str, Setting)> = settings.to_vec();
        all.push(("TriggerMode", Setting::Enum("On".into())));
        all.push(("TriggerSource", Setting::Enum("Software".into())));
        let epoch = Instant::now();
        Ok(Self {
            left: Session::open(left, true, &all, false, epoch)?,
            right: Session::open(right, true, &all, false, epoch)?,
            calibration,
            tolerance_s,
            timeout,
            unpaired: 0,
        })
    }

    /// The two sessions (counters, reconnections).
    pub fn sessions(&self) -> (&Session, &Session) {
        (&self.left, &self.right)
    }

    /// Frames dropped so far because their partner never came.
    pub fn unpaired(&self) -> u64 {
        self.unpaired
    }

    /// Host time of a frame of `side`, seconds.
    fn host_s(side: &Session, f: &Frame) -> Result<f64> {
        side.clock()
            .map(|c| c.host_s(f.timestamp))
            .ok_or_else(|| GigeError::Lost(format!("{}: no clock", side.address())))
    }

    /// One frame of `side` and its host time.
    fn next(
        side: &mut Session,
        timeout: Duration,
    ) -> std::result::Result<(Frame, f64), CameraError> {
        let f = side.next_frame(timeout).map_err(camera_error)?;
        let t = Self::host_s(side, &f).map_err(camera_error)?;
        Ok((f, t))
    }

    /// Triggers both cameras and pairs their frames by host time.
    fn pair(&mut self) -> std::result::Result<(Frame, f64, Frame, f64), CameraError> {
        self.left.execute("TriggerSoftware").map_err(camera_error)?;
        self.right
            .execute("TriggerSoftware")
            .map_err(camera_error)?;
        let (mut l, mut tl) = Self::next(&mut self.left, self.timeout)?;
        let (mut r, mut tr) = Self::next(&mut self.right, self.timeout)?;
        for drop in 0..=MAX_DROPS {
            if (tl - tr).abs() <= self.tolerance_s {
                return Ok((l, tl, r, tr));
            }
            if drop == MAX_DROPS {
                break;
            }
            // The older frame belongs to an earlier trigger: its camera has the partner queued.
            self.unpaired += 1;
            if tl < tr {
                self.left.recycle(l);
                (l, tl) = Self::next(&mut self.left, self.timeout)?;
            } else {
                self.right.recycle(r);
                (r, tr) = Self::next(&mut self.right, self.timeout)?;
            }
        }
        self.left.recycle(l);
        self.right.recycle(r);
        Err(CameraError::Unsynchronised((tl - tr).abs()))
    }
}

fn to_image(f: &Frame) -> std::result::Result<RgbImage, CameraError> {
    let format = PixelFormat::from_pfnc(f.pixel_format).map_err(camera_error)?;
    let rgb = format
        .to_rgb(f.width as usize, f.height as usize, &f.data)
        .map_err(camera_error)?;
    RgbImage::from_raw(f.width, f.height, rgb)
        .ok_or_else(|| CameraError::Other(format!("frame {} has the wrong size", f.block_id)))
}

impl StereoCamera for GigeStereo {
    fn calibration(&self) -> &StereoCalibration {
        &self.calibration
    }

    fn next_pair(&mut self) -> std::result::Result<StereoFrame, CameraError> {
        let (l, tl, r, tr) = self.pair()?;
        // Both stamps on the left camera's clock: host time less its offset.
        let left_offset = self.left.clock().map_or(0.0, |c| c.offset_s);
        let frame = StereoFrame {
            left: to_image(&l)?,
            right: to_image(&r)?,
            left_stamp_s: tl - left_offset,
            right_stamp_s: tr - left_offset,
            calibration_id: self.calibration.id.clone(),
        };
        self.left.recycle(l);
        self.right.recycle(r);
        Ok(frame)
    }
}
