//! A stereo rig of two GigE Vision cameras triggered together by software trigger, as the
//! [`StereoCamera`] the perception pipeline reads from.
//!
//! Both cameras run with `TriggerMode = On`, `TriggerSource = Software`; each pair is one
//! `TriggerSoftware` to each camera, sent at once from two threads, so that the skew of a pair is
//! the difference of two datagrams' paths rather than a control round trip. The two cameras keep
//! clocks of their own, so frames are paired by their timestamps mapped onto the host's clock
//! ([`Clock`], from each camera's timestamp latch). A frame stamped before this pair's triggers were
//! sent (less the clock's uncertainty) is left over from an earlier trigger whose partner was lost:
//! it is dropped for the next frame of its camera. Two frames of this trigger further apart than the
//! pairing tolerance are refused as [`CameraError::Unsynchronised`] (the caller triggers again);
//! they are never waited on as if a partner were still to come. Both stamps of a [`StereoFrame`]
//! are on the left camera's clock, in seconds, so that their difference is the real skew of the
//! pair.

use super::pixel::PixelFormat;
use super::session::{Clock, Session, Setting};
use super::stream::Frame;
use super::{GigeError, Result};
use crate::camera::{CameraError, StereoCalibration, StereoCamera, StereoFrame};
use image::RgbImage;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

/// Stale frames of one camera dropped, at most, before a pair is given up.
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

    /// Host time of a frame of `side`, seconds, and the clock mapping it came through.
    fn host_s(side: &Session, f: &Frame) -> Result<(f64, Clock)> {
        side.clock()
            .map(|c| (c.host_s(f.timestamp), c))
            .ok_or_else(|| GigeError::Lost(format!("{}: no clock", side.address())))
    }

    /// The first frame of `side` taken at or after host time `sent_s` (its trigger), and its host
    /// time; older frames are left over from earlier triggers and are dropped.
    fn fresh(
        side: &mut Session,
        sent_s: f64,
        timeout: Duration,
        unpaired: &mut u64,
    ) -> std::result::Result<(Frame, f64), CameraError> {
        for _ in 0..=MAX_DROPS {
            let f = side.next_frame(timeout).map_err(camera_error)?;
            let (t, clock) = Self::host_s(side, &f).map_err(camera_error)?;
            if t >= sent_s - clock.uncertainty_s {
                return Ok((f, t));
            }
            *unpaired += 1;
            side.recycle(f);
        }
        Err(CameraError::Other(format!(
            "{}: {} frames older than the trigger in a row",
            side.address(),
            MAX_DROPS + 1
        )))
    }

    /// Triggers both cameras at once and pairs their frames by host time.
    fn pair(&mut self) -> std::result::Result<(Frame, f64, Frame, f64), CameraError> {
        let sent_s = self.left.host_now_s();
        let (left, right) = std::thread::scope(|s| {
            let right = s.spawn(|| self.right.execute("TriggerSoftware"));
            let left = self.left.execute("TriggerSoftware");
            (left, right.join())
        });
        left.map_err(camera_error)?;
        right
            .map_err(|_| CameraError::Other("the right camera's trigger thread panicked".into()))?
            .map_err(camera_error)?;
        let (l, tl) = Self::fresh(&mut self.left, sent_s, self.timeout, &mut self.unpaired)?;
        let (r, tr) = match Self::fresh(&mut self.right, sent_s, self.timeout, &mut self.unpaired) {
            Ok(r) => r,
            Err(e) => {
                self.left.recycle(l);
                return Err(e);
            }
        };
        if (tl - tr).abs() <= self.tolerance_s {
            return Ok((l, tl, r, tr));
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
