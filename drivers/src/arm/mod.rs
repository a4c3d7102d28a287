//! The six-axis arm: the trait the controller drives, its state stream and its errors.
//!
//! Moves are non-blocking: a move command returns once the controller has accepted it, and completion is
//! read from the state stream ([`MotionStatus::Settled`]). That is how the serial controller and CANopen
//! drives behave, and it lets the picking sequence stay a pure state machine that only reacts to events.

pub mod can;
pub mod link;
pub mod mock;
pub mod model;
pub mod model_file;
pub mod protocol;
pub mod serial;

pub use model::{ArmModel, DriveScale, Joints, OpwGeometry, Workspace};
pub use model_file::ModelFileError;

use nalgebra::Isometry3;
use serde::Serialize;
use std::fmt;

/// What the arm is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum MotionStatus {
    /// Powered, not moving, no move completed since the last reset.
    Idle,
    Moving,
    /// The last accepted move ended at its target.
    Settled,
    /// Motion was halted (stop, protective stop, fault, e-stop) before reaching the target.
    Stopped,
}

/// One message of the arm's state stream.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ArmState {
    /// Controller timestamp, seconds.
    pub stamp_s: f64,
    pub joints: Joints,
    pub joint_velocities: Joints,
    /// Flange pose in the base frame (what a camera mounted on the flange moves with).
    #[serde(skip)]
    pub flange: Isometry3<f64>,
    /// Tool centre point pose in the base frame.
    #[serde(skip)]
    pub tcp: Isometry3<f64>,
    pub motion: MotionStatus,
    /// Controller fault code, if one is latched.
    pub fault: Option<u16>,
    pub estop: bool,
    pub protective_stop: bool,
    /// The drives are powered ([`Arm::enable`]).
    pub enabled: bool,
    /// The arm knows where it is ([`Arm::home`] has finished).
    pub homed: bool,
}

/// Velocity and acceleration limits of one move. For joint moves: rad/s and rad/s^2 (applied to every
/// joint, and capped by the model's per-joint limits); for linear moves: m/s and m/s^2 of the TCP.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct MotionLimits {
    pub velocity: f64,
    pub acceleration: f64,
}

impl MotionLimits {
    /// Both limits finite and positive.
    pub fn is_valid(&self) -> bool {
        self.velocity.is_finite()
            && self.velocity > 0.0
            && self.acceleration.is_finite()
            && self.acceleration > 0.0
    }

    /// [`MotionLimits::is_valid`] as the rejection a controller gives.
    pub fn check(&self) -> Result<(), ArmError> {
        if self.is_valid() {
            Ok(())
        } else {
            Err(ArmError::rejected(
                RejectCode::InvalidArgument,
                format!(
                    "velocity {} and acceleration {} must be finite and positive",
                    self.velocity, self.acceleration
                ),
            ))
        }
    }
}

/// Why a controller refused a command. The numeric codes are the wire codes of the arm protocol.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[repr(u16)]
pub enum RejectCode {
    OutsideJointLimits = 1,
    OutsideWorkspace = 2,
    Unreachable = 3,
    NotHomed = 4,
    Busy = 5,
    EStopLatched = 6,
    Fault = 7,
    BadChecksum = 8,
    UnknownMessage = 9,
    InvalidArgument = 10,
    ProtectiveStop = 11,
}

impl fmt::Display for RejectCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            RejectCode::OutsideJointLimits => "outside joint limits",
            RejectCode::OutsideWorkspace => "outside workspace",
            RejectCode::Unreachable => "unreachable",
            RejectCode::NotHomed => "not homed",
            RejectCode::Busy => "busy",
            RejectCode::EStopLatched => "e-stop latched",
            RejectCode::Fault => "fault",
            RejectCode::BadChecksum => "bad checksum",
            RejectCode::UnknownMessage => "unknown message",
            RejectCode::InvalidArgument => "invalid argument",
            RejectCode::ProtectiveStop => "protective stop",
        };
        write!(f, "{s} (code {})", *self as u16)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ArmError {
    #[error("command rejected: {code}: {detail}")]
    Rejected { code: RejectCode, detail: String },
    #[error("arm disconnected: {0}")]
    Disconnected(String),
    #[error("no answer from the arm within {0:.3} s")]
    Timeout(f64),
}

impl ArmError {
    pub fn rejected(code: RejectCode, detail: impl Into<String>) -> Self {
        ArmError::Rejected {
            code,
            detail: detail.into(),
        }
    }
}

/// A six-axis arm controller.
///
/// Bring-up is part of the trait, since every runner needs it whatever the link: a controller boots
/// with its drives off and its position unknown ([`Arm::enable`], then [`Arm::home`] until
/// [`ArmState::homed`]).
pub trait Arm {
    /// The kinematic model the controller runs (the same for host-side validation).
    fn model(&self) -> &ArmModel;
    /// The latest message of the state stream.
    fn state(&mut self) -> Result<ArmState, ArmError>;
    /// A sample taken now, at the moment of asking (a round trip where the link has one), unlike
    /// [`Arm::state`]: a host that moves simulated time in lock-step with the controller reads the arm
    /// this way, so that what it sees does not depend on when a stream message happened to arrive.
    fn sample(&mut self) -> Result<ArmState, ArmError>;
    /// Powers the drives (and arms the controller's watchdog, where it has one).
    fn enable(&mut self) -> Result<(), ArmError>;
    /// Starts homing; the state reports [`ArmState::homed`] when it has finished.
    fn home(&mut self) -> Result<(), ArmError>;
    /// Starts a joint-space move to `target`.
    fn move_joints(&mut self, target: &Joints, limits: MotionLimits) -> Result<(), ArmError>;
    /// Starts a straight-line TCP move to `target` (base frame).
    fn move_linear(
        &mut self,
        target: &Isometry3<f64>,
        limits: MotionLimits,
    ) -> Result<(), ArmError>;
    /// Decelerates to a halt along the path.
    fn stop(&mut self) -> Result<(), ArmError>;
    /// Halts at once and latches; motion is refused until [`Arm::reset`].
    fn protective_stop(&mut self) -> Result<(), ArmError>;
    /// Clears a protective stop or fault (not a latched e-stop released in hardware: that too, here).
    fn reset(&mut self) -> Result<(), ArmError>;
    /// Tells the controller that the host's control loop is alive. The loop calls it once a
    /// period, so that a loop that stops (stuck, killed) trips the controller's watchdog, which
    /// halts the arm. Required of every arm, so that a wrapper cannot swallow it by default.
    fn heartbeat(&mut self) -> Result<(), ArmError>;
}
