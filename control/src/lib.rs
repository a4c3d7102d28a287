//! The harvester controller: configuration, the picking sequence, planning, and the simulated harvest.
//!
//! Layering: `control` uses `perception`, `handeye` and `drivers`, and the `firmware_stub` emulators for
//! `harvester sim`; nothing depends on `control`.

pub mod bench_detect;
pub mod bench_localize;
pub mod cli;
pub mod config;
pub mod finder;
pub mod planner;
pub mod report;
pub mod runner;
pub mod sequencer;
pub mod sim;
