//! A stereo camera that replays frames given to it, for unit tests.

use super::{CameraError, StereoCalibration, StereoCamera, StereoFrame};
use std::collections::VecDeque;

/// Replays queued pairs in order; an empty queue reports a timeout, as a real camera would.
#[derive(Debug)]
pub struct MockStereoCamera {
    calibration: StereoCalibration,
    frames: VecDeque<StereoFrame>,
}

impl MockStereoCamera {
    pub fn new(calibration: StereoCalibration) -> Self {
        Self {
            calibration,
            frames: VecDeque::new(),
        }
    }

    pub fn push(&mut self, frame: StereoFrame) {
        self.frames.push_back(frame);
    }
}

impl StereoCamera for MockStereoCamera {
    fn calibration(&self) -> &StereoCalibration {
        &self.calibration
    }

    fn next_pair(&mut self) -> Result<StereoFrame, CameraError> {
        self.frames.pop_front().ok_or(CameraError::Timeout(0.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::RgbImage;

    #[test]
    fn replays_in_order_then_times_out() {
        let cal = StereoCalibration::zed2_hd();
        let mut cam = MockStereoCamera::new(cal.clone());
        for i in 0..2 {
            cam.push(StereoFrame {
                left: RgbImage::new(2, 2),
                right: RgbImage::new(2, 2),
                left_stamp_s: i as f64,
                right_stamp_s: i as f64,
                calibration_id: cal.id.clone(),
            });
        }
        assert_eq!(cam.next_pair().unwrap().left_stamp_s, 0.0);
        assert_eq!(cam.next_pair().unwrap().left_stamp_s, 1.0);
        assert!(matches!(cam.next_pair(), Err(CameraError::Timeout(_))));
    }
}
