//! The Stereolabs ZED 2 / ZED 2i over V4L2.
//!
//! - [`camera`]: the camera as a [`crate::camera::StereoCamera`] (capture, settings, serial, calibration);
//! - [`mode`]: the video modes;
//! - [`controls`]: the settings (V4L2 controls) and their range check;
//! - [`yuyv`]: the side-by-side YUYV frame to two RGB images;
//! - [`xu`]: the vendor extension unit (the serial number);
//! - [`imu`]: the sensor MCU's reports (IMU, magnetometer, barometer, temperatures);
//! - [`sensors`]: the MCU over hidraw, its samples on the frames' clock;
//! - [`discovery`]: finding the cameras in sysfs.

pub mod camera;
pub mod controls;
pub mod discovery;
pub mod imu;
pub mod mode;
pub mod sensors;
pub mod xu;
pub mod yuyv;

pub use camera::{Calibration, Select, Stats, Zed2Camera, Zed2Config, ZedFrame};
