//! The harvester controller: configuration, the picking sequence, planning, and the simulated harvest.
//!
//! Layering: `control` uses `perception`, `handeye` and `drivers`, and the `firmware_stub` emulators for
//! `harvester sim`; nothing depends on `control`.

pub mod arm_cli;
pub mod bench_cli;
pub mod bench_detect;
pub mod bench_localize;
pub mod calibrate_cli;
pub mod camera_cli;
pub mod cli;
pub mod config;
pub mod detect_cli;
pub mod disparity_cli;
pub mod finder;
pub mod handeye_cli;
pub mod locate_cli;
pub mod planner;
pub mod probe_cli;
pub mod report;
pub mod runner;
pub mod sequencer;
pub mod sim;
