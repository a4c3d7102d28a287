//! `SerialArm`: the [`Arm`] trait over the serial protocol of `PROTOCOL.md`.
//!
//! Every motion is validated here with the same [`ArmModel`] the controller runs before anything is
//! sent, so a bad target is refused without touching the wire; the controller validates again and its
//! nack surfaces as [`ArmError::Rejected`] carrying the controller's code. A move returns once acked;
//! it has completed when the state stream reports `Settled` for that move's sequence number (until the
//! stream has caught up with an accepted move, [`Arm::state`] reports it as `Moving`).
//!
//! The tool on the flange is commanded over the same link ([`SerialTool`], from
//! [`SerialArm::tool_handle`]), so the controller's interlocks apply to it as to motion.

use super::link::{Link, LinkConfig, LinkStats};
use super::protocol::{CtrlMsg, HostMsg, ToolCommand, ToolState, WireState};
use super::{Arm, ArmError, ArmModel, ArmState, Joints, MotionLimits, MotionStatus, RejectCode};
use crate::effector::{EndEffector, ToolError, ToolStatus};
use nalgebra::Isometry3;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// Host-side pre-check of linear moves: one inverse solution every this many metres of travel...
const LINEAR_SAMPLE_M: f64 = 0.002;
/// ...with no joint jumping further than this between samples (a singularity or a flip).
const MAX_JOINT_STEP_RAD: f64 = 0.15;

/// An arm controller on a serial port.
pub struct SerialArm {
    model: ArmModel,
    /// Shared with the [`SerialTool`]s of this arm: one port, one sequence of commands.
    link: Arc<Mutex<Link>>,
    /// Sequence number of the last accepted move or home.
    pending_move: Option<u16>,
}

impl SerialArm {
    /// Opens `path` and performs the version handshake. The controller boots disabled and not homed:
    /// call [`SerialArm::enable`] and [`SerialArm::home`] before moving.
    pub fn connect(path: &str, model: ArmModel, config: LinkConfig) -> Result<Self, ArmError> {
        Ok(Self {
            model,
            link: Arc::new(Mutex::new(Link::open(path, config)?)),
            pending_move: None,
        })
    }

    fn link(&self) -> MutexGuard<'_, Link> {
        lock(&self.link)
    }

    pub fn stats(&self) -> LinkStats {
        self.link().stats()
    }

    /// The state-stream rate the controller announced, Hz.
    pub fn state_hz(&self) -> u16 {
        self.link().state_hz()
    }

    /// The tool on this arm's flange, commanded over this arm's link.
    pub fn tool_handle(&self) -> SerialTool {
        SerialTool {
            link: self.link.clone(),
        }
    }

    /// Sends `msg`; an ack is `Ok`, a nack the typed rejection.
    fn command(&mut self, msg: &HostMsg) -> Result<u16, ArmError> {
        command(&mut self.link(), msg)
    }

    /// Starts a tool action or switches the probe.
    pub fn tool(&mut self, cmd: ToolCommand) -> Result<(), ArmError> {
        self.command(&HostMsg::Tool(cmd)).map(drop)
    }

    /// Asks the controller for a state sample now (a command round trip, unlike [`Arm::state`]).
    pub fn query(&mut self) -> Result<WireState, ArmError> {
        query(&mut self.link())
    }

    /// The latest raw state sample, with what [`ArmState`] does not carry (tool, probe, the
    /// sequence number of the current move, the controller's command count).
    pub fn controller_state(&mut self) -> Result<WireState, ArmError> {
        self.link().state()
    }

    /// Waits until the state stream satisfies `pred`, at most `timeout`.
    pub fn wait_for(
        &mut self,
        pred: impl Fn(&WireState) -> bool,
        timeout: Duration,
    ) -> Result<WireState, ArmError> {
        self.link().wait_state(pred, timeout)
    }

    /// Waits until the last accepted move or home has ended, at most `timeout`: `Ok` when the
    /// controller reports it settled, a rejection carrying the reason when it was halted.
    pub fn wait_settled(&mut self, timeout: Duration) -> Result<ArmState, ArmError> {
        let Some(seq) = self.pending_move else {
            return self.state();
        };
        // Only a sample that names this move is about it: an older one may still show a latch that a
        // reset has since cleared.
        let s = self.link().wait_state(
            |s| {
                s.motion_seq == seq
                    && matches!(s.motion, MotionStatus::Settled | MotionStatus::Stopped)
            },
            timeout,
        )?;
        match halt_reason(&s) {
            Some(code) => Err(ArmError::rejected(code, "the move was halted")),
            None if s.motion == MotionStatus::Settled => Ok(self.to_arm_state(&s)),
            None => Err(ArmError::rejected(
                RejectCode::Fault,
                "the move was stopped before its target",
            )),
        }
    }

    fn to_arm_state(&self, s: &WireState) -> ArmState {
        // A move accepted but not yet seen in the stream is moving, whatever the stream still says.
        let motion = match self.pending_move {
            Some(seq) if s.motion_seq != seq => MotionStatus::Moving,
            _ => s.motion,
        };
        ArmState {
            stamp_s: s.stamp_s,
            joints: s.joints,
            joint_velocities: s.joint_velocities,
            flange: s.tcp * self.model.tool.inverse(),
            tcp: s.tcp,
            motion,
            fault: (s.fault != 0).then_some(s.fault),
            estop: s.estop,
            protective_stop: s.protective_stop,
            enabled: s.enabled,
            homed: s.homed,
        }
    }

    fn start_move(&mut self, msg: HostMsg) -> Result<(), ArmError> {
        let seq = self.command(&msg)?;
        self.pending_move = Some(seq);
        Ok(())
    }
}

fn lock(link: &Mutex<Link>) -> MutexGuard<'_, Link> {
    link.lock().unwrap_or_else(|p| p.into_inner())
}

/// Sends `msg` on `link`; an ack is `Ok`, a nack the typed rejection.
fn command(link: &mut Link, msg: &HostMsg) -> Result<u16, ArmError> {
    match link.request(msg)? {
        (seq, CtrlMsg::Ack) => Ok(seq),
        (_, CtrlMsg::Nack { code }) => Err(match RejectCode::from_wire(code) {
            Some(c) => ArmError::rejected(c, format!("controller refused {}", name(msg))),
            None => ArmError::rejected(
                RejectCode::Fault,
                format!("controller refused {} with unknown code {code}", name(msg)),
            ),
        }),
        (_, other) => Err(ArmError::Disconnected(format!(
            "{} answered with {other:?}",
            name(msg)
        ))),
    }
}

/// A state sample by a query round trip.
fn query(link: &mut Link) -> Result<WireState, ArmError> {
    match link.request(&HostMsg::Query)? {
        (_, CtrlMsg::State(s)) => Ok(*s),
        (_, CtrlMsg::Nack { code }) => Err(ArmError::rejected(
            RejectCode::from_wire(code).unwrap_or(RejectCode::Fault),
            "controller refused query",
        )),
        (_, other) => Err(ArmError::Disconnected(format!(
            "query answered with {other:?}"
        ))),
    }
}

/// Why the controller is not moving, if it was halted.
fn halt_reason(s: &WireState) -> Option<RejectCode> {
    if s.estop {
        Some(RejectCode::EStopLatched)
    } else if s.protective_stop {
        Some(RejectCode::ProtectiveStop)
    } else if s.fault != 0 {
        Some(RejectCode::Fault)
    } else {
        None
    }
}

fn name(msg: &HostMsg) -> &'static str {
    match msg {
        HostMsg::Hello { .. } => "hello",
        HostMsg::Enable => "enable",
        HostMsg::Home => "home",
        HostMsg::MoveJoints { .. } => "move_joints",
        HostMsg::MoveLinear { .. } => "move_linear",
        HostMsg::Stop => "stop",
        HostMsg::ProtectiveStop => "protective stop",
        HostMsg::Reset => "reset",
        HostMsg::Tool(_) => "tool",
        HostMsg::Heartbeat => "heartbeat",
        HostMsg::Query => "query",
    }
}

impl Arm for SerialArm {
    fn model(&self) -> &ArmModel {
        &self.model
    }

    fn state(&mut self) -> Result<ArmState, ArmError> {
        let s = self.link().state()?;
        Ok(self.to_arm_state(&s))
    }

    /// A query round trip: fresh at the moment of asking.
    fn sample(&mut self) -> Result<ArmState, ArmError> {
        let s = self.query()?;
        Ok(self.to_arm_state(&s))
    }

    /// Powers the drives and arms the controller's watchdog.
    fn enable(&mut self) -> Result<(), ArmError> {
        self.command(&HostMsg::Enable).map(drop)
    }

    fn home(&mut self) -> Result<(), ArmError> {
        self.pending_move = Some(self.command(&HostMsg::Home)?);
        Ok(())
    }

    fn move_joints(&mut self, target: &Joints, limits: MotionLimits) -> Result<(), ArmError> {
        limits.check()?;
        self.model.check_joint_target(target)?;
        self.start_move(HostMsg::MoveJoints {
            target: *target,
            limits,
        })
    }

    fn move_linear(
        &mut self,
        target: &Isometry3<f64>,
        limits: MotionLimits,
    ) -> Result<(), ArmError> {
        limits.check()?;
        let current = self.link().state()?.joints;
        let start = self.model.forward(&current);
        // Rotation counts as 0.1 m of path per radian, as on the controller.
        let travel = (target.translation.vector - start.translation.vector).norm()
            + start.rotation.angle_to(&target.rotation) * 0.1;
        let samples = ((travel / LINEAR_SAMPLE_M).ceil() as usize).max(10);
        self.model
            .linear_path(&current, target, samples, MAX_JOINT_STEP_RAD)
            .map_err(|e| ArmError::rejected(e.into(), format!("linear move: {e} (not sent)")))?;
        self.start_move(HostMsg::MoveLinear {
            target: *target,
            limits,
        })
    }

    fn stop(&mut self) -> Result<(), ArmError> {
        self.command(&HostMsg::Stop).map(drop)
    }

    fn protective_stop(&mut self) -> Result<(), ArmError> {
        self.command(&HostMsg::ProtectiveStop).map(drop)
    }

    fn reset(&mut self) -> Result<(), ArmError> {
        self.command(&HostMsg::Reset).map(drop)
    }

    /// The protocol's heartbeat, on the link (for [`super::link::Heartbeat::Caller`] links; with a
    /// background heartbeat it is one more frame the watchdog sees).
    fn heartbeat(&mut self) -> Result<(), ArmError> {
        self.link().heartbeat()
    }
}

/// The tool on a [`SerialArm`]'s flange: the protocol's tool messages on the arm's own link. Its
/// status is read by a query round trip, fresh at the moment of asking (as [`Arm::sample`]).
pub struct SerialTool {
    link: Arc<Mutex<Link>>,
}

fn tool_error(e: ArmError) -> ToolError {
    match e {
        ArmError::Rejected { code, .. } => ToolError::Refused(code.to_string()),
        other => ToolError::Disconnected(other.to_string()),
    }
}

impl EndEffector for SerialTool {
    fn command(&mut self, action: crate::effector::ToolAction) -> Result<(), ToolError> {
        command(
            &mut lock(&self.link),
            &HostMsg::Tool(ToolCommand::Action(action)),
        )
        .map(drop)
        .map_err(tool_error)
    }

    fn status(&mut self) -> Result<ToolStatus, ToolError> {
        let s = query(&mut lock(&self.link)).map_err(tool_error)?;
        Ok(match s.tool {
            ToolState::Idle => ToolStatus::Idle,
            ToolState::Busy(a) => ToolStatus::Busy(a),
            ToolState::Done(a) => ToolStatus::Done(a),
            ToolState::Failed(a) => {
                ToolStatus::Failed(a, format!("the controller reports the {a} failed"))
            }
        })
    }
}
