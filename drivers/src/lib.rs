//! Hardware behind traits.
//!
//! Everything the rest of the harvester is written against lives here: the [`camera::StereoCamera`],
//! [`arm::Arm`] and [`effector::EndEffector`] traits with their data types, the calibration types shared by
//! perception and the emulators, the one arm model ([`arm::model::ArmModel`]) that the controller, the
//! firmware emulators and the tests all use (read from an arm model file, [`arm::model_file`]), and an injected [`clock::Clock`] so that simulations are
//! reproducible. Every trait has an in-process mock for unit tests.
//!
//! Units are SI throughout: metres, radians, seconds. Reports convert to millimetres at the edge.

pub mod arm;
pub mod camera;
pub mod can;
pub mod canopen;
pub mod clock;
pub mod crop;
pub mod effector;
pub mod pose;
pub mod realtime;

pub use image::RgbImage;
