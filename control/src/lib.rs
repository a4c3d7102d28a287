//! The harvester controller: configuration, the picking sequence, planning, and the simulated harvest.
//!
//! Layering: `control` uses `perception`, `handeye` and `drivers`, and the `firmware_stub` emulators for
//! `harvester sim`; nothing depends on `control`.

pub mod arm_cli;
pub mod calibrate_cli;
pub mod camera_cli;
pub mod cli;
pub mod config;
pub mod planner;
pub mod report;
pub mod sequencer;
pub mod sim;
