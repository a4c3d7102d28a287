//! An ideal arm for unit tests: validates like a controller, then arrives at once.
//!
//! It does not refuse motion before [`Arm::enable`] and [`Arm::home`] (it records them): what a
//! controller refuses before bring-up is the firmware's to test (`firmware_stub`).

use super::{Arm, ArmError, ArmModel, ArmState, Joints, MotionLimits, MotionStatus, RejectCode};
use nalgebra::Isometry3;

/// Every accepted move settles immediately at its target; commands are recorded for assertions.
#[derive(Debug)]
pub struct MockArm {
    model: ArmModel,
    joints: Joints,
    motion: MotionStatus,
    protective_stop: bool,
    estop: bool,
    fault: Option<u16>,
    enabled: bool,
    homed: bool,
    /// The e-stop latches when this many moves have been accepted (the last one halted at once).
    estop_after_moves: Option<usize>,
    /// Samples taken: each is stamped 1 ms after the last, as a live controller's are, until frozen.
    samples: u64,
    frozen: bool,
    /// The state stream has stopped after this many samples ([`Arm::state`] repeats that stamp)
    /// while queries ([`Arm::sample`]) are still answered: a line that loses stream frames.
    stream_lost: Option<u64>,
    /// Accepted move targets, in order.
    pub moves: Vec<Joints>,
    /// Heartbeats received.
    pub heartbeats: u64,
}

impl MockArm {
    pub fn new(model: ArmModel) -> Self {
        let joints = model.home;
        Self {
            model,
            joints,
            motion: MotionStatus::Idle,
            protective_stop: false,
            estop: false,
            fault: None,
            enabled: false,
            homed: false,
            estop_after_moves: None,
            samples: 0,
            frozen: false,
            stream_lost: None,
            moves: Vec::new(),
            heartbeats: 0,
        }
    }

    /// Scripts the hardware e-stop: it latches as the `n`-th move is accepted, which then halts
    /// where it started (a button pressed at the start of a move, for tests of what follows).
    pub fn estop_at_move(&mut self, n: usize) {
        self.estop_after_moves = Some(n);
    }

    /// A controller that still answers but whose state no longer advances: every later sample
    /// carries the same stamp.
    pub fn freeze(&mut self) {
        self.frozen = true;
    }

    /// A line that delivers no more stream frames while queries are still answered: the stream's
    /// samples repeat the last stamp, the queried ones advance.
    pub fn lose_stream(&mut self) {
        self.stream_lost = Some(self.samples);
    }

    /// A sample stamped 1 ms after the last (the same stamp once frozen), or the last stream
    /// sample's stamp again where `stream` asks for the stream's and it is lost.
    fn reading(&mut self, stream: bool) -> ArmState {
        let flange = self.model.forward_flange(&self.joints);
        if !self.frozen {
            self.samples += 1;
        }
        let stamp = match self.stream_lost {
            Some(last) if stream => last,
            _ => self.samples,
        };
        ArmState {
            stamp_s: stamp as f64 * 1e-3,
            joints: self.joints,
            joint_velocities: [0.0; 6],
            flange,
            tcp: flange * self.model.tool,
            motion: self.motion,
            fault: self.fault,
            estop: self.estop,
            protective_stop: self.protective_stop,
            enabled: self.enabled,
            homed: self.homed,
        }
    }

    /// The hardware e-stop: latched, motion halted.
    pub fn trigger_estop(&mut self) {
        self.estop = true;
        self.motion = MotionStatus::Stopped;
    }

    /// A drive fault: latched, motion halted.
    pub fn inject_fault(&mut self, code: u16) {
        self.fault = Some(code);
        self.motion = MotionStatus::Stopped;
    }

    fn accept(&mut self, q: Joints, limits: MotionLimits) -> Result<(), ArmError> {
        if self.estop {
            return Err(ArmError::rejected(RejectCode::EStopLatched, "e-stop"));
        }
        if self.fault.is_some() {
            return Err(ArmError::rejected(RejectCode::Fault, "fault latched"));
        }
        if self.protective_stop {
            return Err(ArmError::rejected(
                RejectCode::ProtectiveStop,
                "reset first",
            ));
        }
        if !limits.is_valid() {
            return Err(ArmError::rejected(
                RejectCode::InvalidArgument,
                format!("limits {limits:?}"),
            ));
        }
        if let Some(j) = self.model.joint_violation(&q) {
            return Err(ArmError::rejected(
                RejectCode::OutsideJointLimits,
                format!("J{} = {:.4} rad", j + 1, q[j]),
            ));
        }
        self.moves.push(q);
        if self.estop_after_moves == Some(self.moves.len()) {
            self.trigger_estop();
            return Ok(());
        }
        self.joints = q;
        self.motion = MotionStatus::Settled;
        Ok(())
    }
}

impl Arm for MockArm {
    fn model(&self) -> &ArmModel {
        &self.model
    }

    fn state(&mut self) -> Result<ArmState, ArmError> {
        Ok(self.reading(true))
    }

    fn sample(&mut self) -> Result<ArmState, ArmError> {
        Ok(self.reading(false))
    }

    fn enable(&mut self) -> Result<(), ArmError> {
        if self.estop {
            return Err(ArmError::rejected(RejectCode::EStopLatched, "e-stop"));
        }
        self.enabled = true;
        Ok(())
    }

    fn home(&mut self) -> Result<(), ArmError> {
        let home = self.model.home;
        self.accept(
            home,
            MotionLimits {
                velocity: 0.5,
                acceleration: 1.0,
            },
        )?;
        self.homed = true;
        Ok(())
    }

    fn move_joints(&mut self, target: &Joints, limits: MotionLimits) -> Result<(), ArmError> {
        self.accept(*target, limits)
    }

    fn move_linear(
        &mut self,
        target: &Isometry3<f64>,
        limits: MotionLimits,
    ) -> Result<(), ArmError> {
        let q = self
            .model
            .inverse(target, &self.joints)
            .map_err(|e| ArmError::rejected(e.into(), e.to_string()))?;
        self.accept(q, limits)
    }

    fn stop(&mut self) -> Result<(), ArmError> {
        self.motion = MotionStatus::Stopped;
        Ok(())
    }

    fn protective_stop(&mut self) -> Result<(), ArmError> {
        self.protective_stop = true;
        self.motion = MotionStatus::Stopped;
        Ok(())
    }

    fn reset(&mut self) -> Result<(), ArmError> {
        self.protective_stop = false;
        self.fault = None;
        self.estop = false;
        Ok(())
    }

    fn heartbeat(&mut self) -> Result<(), ArmError> {
        self.heartbeats += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: MotionLimits = MotionLimits {
        velocity: 1.0,
        acceleration: 2.0,
    };

    #[test]
    fn rejects_out_of_limit_targets_and_keeps_position() {
        let mut arm = MockArm::new(ArmModel::default_700mm());
        let before = arm.state().unwrap().joints;
        let err = arm.move_joints(&[0.0, 0.0, 3.0, 0.0, 0.0, 0.0], LIMITS);
        assert!(matches!(
            err,
            Err(ArmError::Rejected {
                code: RejectCode::OutsideJointLimits,
                ..
            })
        ));
        assert_eq!(arm.state().unwrap().joints, before);
    }

    #[test]
    fn protective_stop_latches_until_reset() {
        let mut arm = MockArm::new(ArmModel::default_700mm());
        arm.protective_stop().unwrap();
        let home = arm.model().home;
        assert!(arm.move_joints(&home, LIMITS).is_err());
        arm.reset().unwrap();
        arm.move_joints(&home, LIMITS).unwrap();
        assert_eq!(arm.state().unwrap().motion, MotionStatus::Settled);
    }
}
