//! The harvester controller. The core: [`config`], the [`runner`] (one loop, generic over the
//! drivers' traits) with the pure [`sequencer`], the [`planner`] with the second look from the standoff ([`remeasure`]), the safety [`supervisor`] every
//! motion passes, the [`finder`] and the [`report`]s; its two front ends over real links, the
//! simulated harvest ([`sim`]) and the field runtime ([`field`]); the hand-eye calibration from files
//! ([`handeye_session`]); the benches; and apart from it all
//! the `harvester` command line ([`cli`], one file a subcommand, parsing and formatting only).
//!
//! Layering: `control` uses `perception`, `handeye` and `drivers`, and the `firmware_stub` emulators for
//! `harvester sim`; nothing depends on `control`.

pub mod bench_detect;
pub mod bench_localize;
pub mod capture;
pub mod cli;
pub mod config;
pub mod field;
pub mod finder;
pub mod handeye_session;
pub mod planner;
pub mod recording;
pub mod remeasure;
pub mod replay;
pub mod report;
pub mod runner;
pub mod sequencer;
pub mod sim;
pub mod supervisor;
