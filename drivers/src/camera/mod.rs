//! Stereo cameras: the trait the perception pipeline reads from, and the calibration that comes with it.

pub mod calibration;
pub mod files;
pub mod gige;
pub mod mock;
pub mod zed2;

pub use calibration::{Distortion, Intrinsics, StereoCalibration};

use image::RgbImage;

/// One synchronised stereo pair as the camera delivered it (not yet rectified).
#[derive(Clone, Debug)]
pub struct StereoFrame {
    pub left: RgbImage,
    pub right: RgbImage,
    /// Capture time of each image on the camera's clock, in seconds.
    pub left_stamp_s: f64,
    pub right_stamp_s: f64,
    /// The [`StereoCalibration::id`] that applies to this pair.
    pub calibration_id: String,
}

/// Why a pair could not be delivered.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    #[error("camera disconnected: {0}")]
    Disconnected(String),
    #[error("no frame within {0:.3} s")]
    Timeout(f64),
    #[error("left and right images are {0:.4} s apart, more than the pairing tolerance")]
    Unsynchronised(f64),
    #[error("camera error: {0}")]
    Other(String),
}

/// A calibrated stereo camera.
pub trait StereoCamera {
    /// The calibration of the rig as it is now (factory or user calibration).
    fn calibration(&self) -> &StereoCalibration;
    /// Blocks until the next synchronised pair.
    fn next_pair(&mut self) -> Result<StereoFrame, CameraError>;
}
