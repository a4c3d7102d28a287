//! The hardware's far end, emulated.
//!
//! - [`world`]: the virtual crop row (targets of four crops, leaves, background, light) with ground truth;
//! - [`render`]: a ray-casting stereo renderer of that row, with lens distortion, supersampling, sun and
//!   shade, specular highlights and sensor noise;
//! - [`arm`]: the virtual arm controller: the shared arm model moving in simulated time;
//! - [`effector`]: the virtual gripper and cutter, which succeed only when the tool is really at a target;
//! - [`rig`]: the three wired together over one simulated clock, behind the `drivers` traits;
//! - [`zed2`]: an emulated ZED 2 (V4L2 node, extension unit, sysfs) reached through an LD_PRELOAD shim.

pub mod arm;
pub mod can_drives;
pub mod cell;
pub mod controller;
pub mod dataset;
pub mod effector;
pub mod gige;
pub mod render;
pub mod rig;
pub mod served;
pub mod truth;
pub mod world;
pub mod zed2;
