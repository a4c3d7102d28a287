//! The controller firmware in a thread of the host's own process, on a pseudo-terminal of its own,
//! with its motion on the caller's clock.
//!
//! This is how `harvester sim` drives its virtual arm through the real serial driver
//! (`drivers::arm::serial::SerialArm`), the real framing and the real firmware semantics while keeping
//! a simulated harvest reproducible: motion, homing and the tool's timing follow the injected clock,
//! which only the simulation advances, so a state sample queried after the clock has moved is the same
//! on every run. What belongs to the link stays on wall time, as on the process (`firmware_stub arm`):
//! the state stream's rate and the 200 ms heartbeat watchdog, which the driver's heartbeat thread feeds.

use super::firmware::{Firmware, ToolEffect};
use super::impair::{Impairment, Latency};
use super::port::Endpoint;
use super::{Announce, Schedule, Server};
use crate::arm::VirtualArm;
use crate::served::Served;
use anyhow::Context;
use drivers::clock::Clock;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// A controller serving a pty from a thread; stopped when dropped.
pub struct EmbeddedController(Served<()>);

impl EmbeddedController {
    /// Opens a pty and starts serving `arm` on it, streaming state at `state_hz`; the tool's actions
    /// act on the world through `tool` (without one, every action succeeds).
    pub fn start(
        arm: VirtualArm,
        clock: Arc<dyn Clock>,
        state_hz: u16,
        tool: Option<Box<dyn ToolEffect>>,
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(
            (1..=1000).contains(&state_hz),
            "state rate {state_hz} Hz: expected 1..=1000"
        );
        let endpoint = Endpoint::Pty { link: None };
        let line = endpoint.open().context("embedded arm controller")?;
        let path = line.name.clone();
        let stop = Arc::new(AtomicBool::new(false));
        let fw = Firmware::new(arm, clock, state_hz);
        let server = Server {
            fw: match tool {
                Some(effect) => fw.with_tool_effect(effect),
                None => fw,
            },
            impair: Impairment::new(0.0, 0.0, Latency::default(), 0),
            schedule: Schedule::none(Instant::now()),
            period: Duration::from_secs_f64(1.0 / f64::from(state_hz)),
            announce: Announce::Quiet,
        };
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name("arm-controller".into())
            .spawn(move || server.run(&endpoint, line, Instant::now(), &flag))
            .context("embedded arm controller thread")?;
        Ok(Self(Served::new(
            path,
            stop,
            thread,
            "embedded arm controller",
        )))
    }

    /// The pty's device, for the host's serial driver to open.
    pub fn path(&self) -> &Path {
        self.0.path()
    }

    /// Stops serving; the error that ended the loop early, if any.
    pub fn shutdown(self) -> anyhow::Result<()> {
        self.0.shutdown()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use drivers::arm::link::LinkConfig;
    use drivers::arm::serial::SerialArm;
    use drivers::arm::{Arm, ArmModel, MotionLimits, MotionStatus};
    use drivers::clock::SimClock;

    #[test]
    fn a_serial_arm_moves_in_lock_step_with_the_simulated_clock() {
        let clock = SimClock::new();
        let model = ArmModel::default_700mm();
        let arm = VirtualArm::new(model.clone(), Arc::new(clock.clone()));
        let ctl = EmbeddedController::start(arm, Arc::new(clock.clone()), 125, None).unwrap();
        let path = ctl.path().to_str().unwrap().to_string();
        let mut host = SerialArm::connect(&path, model.clone(), LinkConfig::default()).unwrap();
        host.enable().unwrap();
        host.home().unwrap();
        assert!(
            host.query().unwrap().homed,
            "already at home: homing ends at once"
        );
        let mut target = model.home;
        target[0] += 0.2;
        let limits = MotionLimits {
            velocity: 1.0,
            acceleration: 2.0,
        };
        host.move_joints(&target, limits).unwrap();
        // Wall time passes, simulated time does not: the arm has not moved.
        std::thread::sleep(Duration::from_millis(30));
        let s = host.sample().unwrap();
        assert_eq!(s.joints, model.home);
        assert_eq!(s.motion, MotionStatus::Moving);
        clock.advance(5.0);
        let s = host.sample().unwrap();
        assert_eq!(s.motion, MotionStatus::Settled);
        assert!((s.joints[0] - target[0]).abs() < 1e-9);
        drop(host);
        ctl.shutdown().unwrap();
    }
}
