//! The Stereolabs ZED 2 / ZED 2i over V4L2.
//!
//! - [`mode`]: the video modes;
//! - [`xu`]: the vendor extension unit (the serial number);
//! - [`discovery`]: finding the cameras in sysfs.

pub mod discovery;
pub mod mode;
pub mod xu;
