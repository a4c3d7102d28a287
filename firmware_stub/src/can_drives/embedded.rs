//! The six drives of `firmware_stub can-drives` in a thread of the host's own process, behind one
//! slcan adapter on a pty of their own, with their time driven by the master's SYNCs
//! ([`Timing::Sync`]).
//!
//! This is how `harvester sim --arm can` drives its virtual arm through the real CANopen master
//! (`drivers::arm::can::CanArm`), the real slcan line and the drives' own semantics (NMT, SDO, PDO
//! mapping by SDO, the CiA 402 state machine, the following error, heartbeats, faults on demand).
//! In the process rather than as a child process, for the same reasons as the serial arm's
//! [`crate::controller::embedded`]: the drives' positions are the virtual arm's (the camera renders
//! from them and the tool acts at their TCP, through [`VirtualArm::place`]), and the drives move on
//! the SYNCs the master sends rather than on the host's clock, so a simulated harvest is the same on
//! every run whatever the host's load.

use super::adapter::Adapter;
use super::drive::{Drive, Timing};
use super::{Bus, DEFAULT_EDS, Faults};
use crate::arm::VirtualArm;
use crate::served::Served;
use anyhow::Context;
use drivers::arm::Arm;
use drivers::canopen::NodeId;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Drives serving a pty from a thread; stopped when dropped.
pub struct EmbeddedDrives(Served<Vec<DriveEnd>>);

/// How a drive ended, for a simulation's report: the emulator's ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct DriveEnd {
    pub node: NodeId,
    /// Its CiA 402 state.
    pub state: drivers::canopen::cia402::State,
    /// When it first entered quick stop, seconds of SYNC-driven time, and its velocity then
    /// (counts/s), if it did.
    pub quick_stop: Option<(f64, f64)>,
}

impl DriveEnd {
    fn of(d: &Drive) -> Self {
        Self {
            node: d.node,
            state: d.state(),
            quick_stop: d.quick_stop_at,
        }
    }
}

impl EmbeddedDrives {
    /// Opens a pty and starts six drives on it, `nodes` being J1..J6 of `arm`'s model (whose drive
    /// scales turn their positions into the joints `arm` is placed at after every SYNC), with the
    /// dictionary of the shipped EDS and `faults` at seconds of SYNC-driven time.
    pub fn start(arm: VirtualArm, nodes: [NodeId; 6], faults: Faults) -> anyhow::Result<Self> {
        let model = arm.model().clone();
        let scales = model.drive_scales.with_context(|| {
            format!(
                "arm model {:?} gives no drive scales (counts_per_rad, offset_counts)",
                model.name
            )
        })?;
        let adapter = Adapter::open(None, 0.0, 1).context("embedded CAN drives")?;
        let path = adapter.name().to_path_buf();
        let mut bus = Bus::new(
            &nodes,
            Path::new(DEFAULT_EDS),
            Timing::Sync,
            faults,
            vec![adapter],
        )?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name("can-drives".into())
            .spawn(move || {
                while !flag.load(Ordering::Relaxed) {
                    bus.step_with(
                        || 0.0,
                        |drives| {
                            arm.place(std::array::from_fn(|i| {
                                scales[i].radians(drives[i].position())
                            }))
                        },
                    )?;
                }
                Ok(bus.drives().iter().map(DriveEnd::of).collect())
            })
            .context("embedded CAN drives thread")?;
        Ok(Self(Served::new(path, stop, thread, "embedded CAN drives")))
    }

    /// The pty's device, for the host's slcan bus to open.
    pub fn path(&self) -> &Path {
        self.0.path()
    }

    /// Stops serving; how each drive ended, or the error that ended the loop early.
    pub fn shutdown(self) -> anyhow::Result<Vec<DriveEnd>> {
        self.0.shutdown()
    }
}
