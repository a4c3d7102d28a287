//! `SupervisedArm`: the only way to the arm. It owns the arm and implements [`Arm`] itself, so a runner
//! holding it cannot send a move the supervisor has not seen.
//!
//! A move is checked whole before anything is sent: its path starts where the arm's latest state says
//! the arm is (not where the planner thought it would be), the envelope check covers every sample of
//! the path ([`super::envelope`]), and the speed caps ([`super::speed`]) give the limits the move is
//! sent with. A refusal is an [`ArmError::Rejected`] like a controller's, so the sequencer handles it
//! as it handles the controller's own (a skipped target, or a safe stop), and nothing reaches the arm.
//!
//! A latched e-stop is never cleared by software (ISO 10218-1:2011, 5.5.2; ISO 13850: resetting an
//! emergency stop is a deliberate human action at the machine): [`Arm::reset`] is refused while the
//! arm's state shows one. An operator's `harvester arm reset` goes to the driver directly, not through
//! here.

use super::Supervisor;
use super::speed::Capped;
use drivers::arm::{Arm, ArmError, ArmModel, ArmState, Joints, MotionLimits, RejectCode};
use nalgebra::Isometry3;

/// What the supervisor did to the moves it was given.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SupervisorStats {
    /// Moves sent on to the arm and accepted by it.
    pub forwarded: u32,
    /// Of those, moves sent with a lowered speed.
    pub capped: u32,
    /// Moves and resets refused; nothing was sent for them.
    pub refused: u32,
}

/// An arm behind the safety supervisor.
pub struct SupervisedArm<A: Arm> {
    arm: A,
    supervisor: Supervisor,
    stats: SupervisorStats,
    last_cap: Option<Capped>,
}

impl<A: Arm> SupervisedArm<A> {
    /// Puts `arm` behind `supervisor`. The supervisor's model should be the arm's own
    /// ([`Arm::model`]): the paths it checks are the ones that arm's controller will run.
    pub fn new(arm: A, supervisor: Supervisor) -> Self {
        Self {
            arm,
            supervisor,
            stats: SupervisorStats::default(),
            last_cap: None,
        }
    }

    /// The checks, for what the runner asks before a move exists (targets, the hand-eye transform).
    pub fn supervisor(&self) -> &Supervisor {
        &self.supervisor
    }

    pub fn stats(&self) -> SupervisorStats {
        self.stats
    }

    /// The speed capping of the last forwarded move (`rule` says whether a cap lowered it), for the
    /// report.
    pub fn last_cap(&self) -> Option<Capped> {
        self.last_cap
    }

    /// Read-only access to the arm, for what only the concrete driver has (link statistics, the
    /// announced state rate). Shared, so no move can be started through it.
    pub fn inner(&self) -> &A {
        &self.arm
    }

    fn refuse(&mut self, code: RejectCode, detail: String) -> ArmError {
        self.stats.refused += 1;
        ArmError::rejected(code, format!("safety supervisor: {detail} (not sent)"))
    }

    fn check_limits(&mut self, limits: MotionLimits) -> Result<(), ArmError> {
        if limits.is_valid() {
            return Ok(());
        }
        Err(self.refuse(
            RejectCode::InvalidArgument,
            format!("rule `finite`: limits {limits:?} must be finite and positive"),
        ))
    }

    fn forwarded(&mut self, capped: Capped) {
        self.stats.forwarded += 1;
        if capped.rule.is_some() {
            self.stats.capped += 1;
        }
        self.last_cap = Some(capped);
    }
}

impl<A: Arm> Arm for SupervisedArm<A> {
    fn model(&self) -> &ArmModel {
        self.arm.model()
    }

    fn state(&mut self) -> Result<ArmState, ArmError> {
        self.arm.state()
    }

    fn sample(&mut self) -> Result<ArmState, ArmError> {
        self.arm.sample()
    }

    fn enable(&mut self) -> Result<(), ArmError> {
        self.arm.enable()
    }

    /// Homing is a joint move to the model's home, and its whole path is checked like any other's
    /// before the controller is asked to home.
    fn home(&mut self) -> Result<(), ArmError> {
        let from = self.arm.sample()?.joints;
        let home = self.arm.model().home;
        if let Err(v) = self.supervisor.envelope().check_joint_move(&from, &home) {
            return Err(self.refuse(v.code(), format!("homing: {v}")));
        }
        self.arm.home()
    }

    fn move_joints(&mut self, target: &Joints, limits: MotionLimits) -> Result<(), ArmError> {
        self.check_limits(limits)?;
        // The start from a sample taken now: where the arm is, not where the stream last said it was.
        let from = self.arm.sample()?.joints;
        let path = match self.supervisor.envelope().check_joint_move(&from, target) {
            Ok(p) => p,
            Err(v) => return Err(self.refuse(v.code(), v.to_string())),
        };
        let capped = self.supervisor.speed().cap_joint(&path, limits);
        self.arm.move_joints(target, capped.allowed)?;
        self.forwarded(capped);
        Ok(())
    }

    fn move_linear(
        &mut self,
        target: &Isometry3<f64>,
        limits: MotionLimits,
    ) -> Result<(), ArmError> {
        self.check_limits(limits)?;
        let from = self.arm.sample()?.joints;
        if let Err(v) = self.supervisor.envelope().check_linear_move(&from, target) {
            return Err(self.refuse(v.code(), v.to_string()));
        }
        let capped = self.supervisor.speed().cap_linear(limits);
        self.arm.move_linear(target, capped.allowed)?;
        self.forwarded(capped);
        Ok(())
    }

    fn stop(&mut self) -> Result<(), ArmError> {
        self.arm.stop()
    }

    fn protective_stop(&mut self) -> Result<(), ArmError> {
        self.arm.protective_stop()
    }

    fn heartbeat(&mut self) -> Result<(), ArmError> {
        self.arm.heartbeat()
    }

    fn reset(&mut self) -> Result<(), ArmError> {
        if self.arm.sample()?.estop {
            return Err(self.refuse(
                RejectCode::EStopLatched,
                "rule `e-stop`: the e-stop is latched; release it at the machine and reset it with \
                 `harvester arm reset`, never from the running sequence"
                    .to_string(),
            ));
        }
        self.arm.reset()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::supervisor::testing::{example, joints_at, supervisor, tool_pose, with_keep_out};
    use crate::supervisor::{CapRule, SafetyConfig};
    use drivers::arm::mock::MockArm;
    use handeye::Mode;

    /// What reached the arm.
    #[derive(Debug, PartialEq)]
    enum Sent {
        Joints(Joints, MotionLimits),
        Linear(Isometry3<f64>, MotionLimits),
        Stop,
        ProtectiveStop,
        Reset,
        Home,
    }

    /// The mock arm, recording every command it receives, with an e-stop that can be latched.
    struct Recorder {
        mock: MockArm,
        estop: bool,
        sent: Vec<Sent>,
    }

    impl Recorder {
        /// At rest at `joints`.
        fn at(joints: Joints) -> Self {
            let mut mock = MockArm::new(ArmModel::default_700mm());
            mock.move_joints(&joints, LIMITS).unwrap();
            Self {
                mock,
                estop: false,
                sent: Vec::new(),
            }
        }
    }

    impl Arm for Recorder {
        fn model(&self) -> &ArmModel {
            self.mock.model()
        }
        fn state(&mut self) -> Result<ArmState, ArmError> {
            let mut s = self.mock.state()?;
            s.estop = self.estop;
            Ok(s)
        }
        fn sample(&mut self) -> Result<ArmState, ArmError> {
            self.state()
        }
        fn enable(&mut self) -> Result<(), ArmError> {
            self.mock.enable()
        }
        fn home(&mut self) -> Result<(), ArmError> {
            self.sent.push(Sent::Home);
            self.mock.home()
        }
        fn move_joints(&mut self, target: &Joints, limits: MotionLimits) -> Result<(), ArmError> {
            self.sent.push(Sent::Joints(*target, limits));
            self.mock.move_joints(target, limits)
        }
        fn move_linear(
            &mut self,
            target: &Isometry3<f64>,
            limits: MotionLimits,
        ) -> Result<(), ArmError> {
            self.sent.push(Sent::Linear(*target, limits));
            self.mock.move_linear(target, limits)
        }
        fn stop(&mut self) -> Result<(), ArmError> {
            self.sent.push(Sent::Stop);
            self.mock.stop()
        }
        fn protective_stop(&mut self) -> Result<(), ArmError> {
            self.sent.push(Sent::ProtectiveStop);
            self.mock.protective_stop()
        }
        fn reset(&mut self) -> Result<(), ArmError> {
            self.sent.push(Sent::Reset);
            self.mock.reset()
        }
        fn heartbeat(&mut self) -> Result<(), ArmError> {
            self.mock.heartbeat()
        }
    }

    const LIMITS: MotionLimits = MotionLimits {
        velocity: 0.2,
        acceleration: 1.0,
    };

    fn supervised(cfg: &SafetyConfig, at: Joints) -> SupervisedArm<Recorder> {
        SupervisedArm::new(Recorder::at(at), supervisor(cfg, Mode::EyeInHand))
    }

    fn rejected(r: Result<(), ArmError>) -> (RejectCode, String) {
        match r {
            Err(ArmError::Rejected { code, detail }) => (code, detail),
            other => panic!("not a rejection: {other:?}"),
        }
    }

    #[test]
    fn an_approach_through_a_keep_out_box_is_refused_from_where_the_arm_is_and_nothing_is_sent() {
        // A branch across the line from (300, 0, 560) to (550, 0, 560) mm, clear of both ends.
        let cfg = with_keep_out(
            example(),
            "branch",
            [380.0, -20.0, 570.0],
            [390.0, 20.0, 610.0],
        );
        let target = tool_pose([0.55, 0.0, 0.56]);
        let mut arm = supervised(&cfg, joints_at(&tool_pose([0.30, 0.0, 0.56])));
        let (code, detail) = rejected(arm.move_linear(&target, LIMITS));
        assert_eq!(code, RejectCode::OutsideWorkspace);
        assert!(
            detail.contains("rule `keep-out`")
                && detail.contains("`branch`")
                && detail.contains("not sent"),
            "{detail}"
        );
        assert!(arm.inner().sent.is_empty());
        assert_eq!(
            arm.stats(),
            SupervisorStats {
                forwarded: 0,
                capped: 0,
                refused: 1
            }
        );
        // From past the branch (the arm's state, not the planner's idea of it, is the start) the
        // same target is reached by a clear line and is sent as asked.
        let mut beside = supervised(&cfg, joints_at(&tool_pose([0.52, 0.0, 0.56])));
        beside.move_linear(&target, LIMITS).unwrap();
        assert_eq!(beside.inner().sent, [Sent::Linear(target, LIMITS)]);
        assert_eq!(beside.stats().forwarded, 1);
    }

    #[test]
    fn a_joint_move_sweeping_out_of_the_workspace_is_refused_and_nothing_is_sent() {
        let q = |j1| [j1, 0.9, -0.6, 0.0, -0.3, 0.0];
        let mut arm = supervised(&example(), q(0.785));
        let (code, detail) = rejected(arm.move_joints(&q(-0.785), LIMITS));
        assert_eq!(code, RejectCode::OutsideWorkspace);
        assert!(detail.contains("rule `workspace`"), "{detail}");
        assert!(arm.inner().sent.is_empty());
        assert_eq!(arm.stats().refused, 1);
    }

    #[test]
    fn non_finite_targets_and_limits_are_refused_as_invalid_and_nothing_is_sent() {
        let home = ArmModel::default_700mm().home;
        let mut arm = supervised(&example(), home);
        let mut q = home;
        q[1] = f64::NAN;
        assert_eq!(
            rejected(arm.move_joints(&q, LIMITS)).0,
            RejectCode::InvalidArgument
        );
        let mut pose = tool_pose([0.5, 0.0, 0.5]);
        pose.translation.vector.x = f64::NAN;
        assert_eq!(
            rejected(arm.move_linear(&pose, LIMITS)).0,
            RejectCode::InvalidArgument
        );
        let bad = MotionLimits {
            velocity: f64::INFINITY,
            acceleration: 1.0,
        };
        let (code, detail) = rejected(arm.move_joints(&home, bad));
        assert_eq!(code, RejectCode::InvalidArgument);
        assert!(detail.contains("rule `finite`"), "{detail}");
        assert!(arm.inner().sent.is_empty());
        assert_eq!(arm.stats().refused, 3);
    }

    #[test]
    fn moves_are_sent_with_the_capped_limits_and_the_caps_counted() {
        let mut cfg = example();
        cfg.reduced_speed = true;
        let start = joints_at(&tool_pose([0.45, 0.0, 0.5]));
        let mut arm = supervised(&cfg, start);
        let target = tool_pose([0.55, 0.05, 0.45]);
        let limits_at = |velocity| MotionLimits {
            velocity,
            acceleration: 1.0,
        };
        let fast = limits_at(0.6);
        arm.move_linear(&target, fast).unwrap();
        let cap = arm.last_cap().unwrap();
        assert_eq!(cap.rule, Some(CapRule::ReducedSpeed));
        assert_eq!(
            arm.inner().sent,
            [Sent::Linear(
                target,
                MotionLimits {
                    velocity: 0.25,
                    ..fast
                }
            )]
        );
        arm.move_linear(&tool_pose([0.5, 0.0, 0.5]), LIMITS)
            .unwrap();
        assert_eq!(arm.last_cap().unwrap().rule, None);
        // A joint move: 1.2 rad of J1 at 2 rad/s would take the TCP far past 250 mm/s.
        let mut turned = arm.state().unwrap().joints;
        turned[0] += 1.2;
        arm.move_joints(&turned, limits_at(2.0)).unwrap();
        let cap = arm.last_cap().unwrap();
        assert_eq!(cap.rule, Some(CapRule::ReducedSpeed));
        assert!(cap.allowed.velocity < 0.6, "{cap:?}");
        assert_eq!(
            arm.inner().sent.last(),
            Some(&Sent::Joints(turned, cap.allowed))
        );
        assert_eq!(
            arm.stats(),
            SupervisorStats {
                forwarded: 3,
                capped: 2,
                refused: 0
            }
        );
    }

    #[test]
    fn reset_is_refused_while_the_e_stop_is_latched_and_stops_pass_through() {
        let mut arm = supervised(&example(), ArmModel::default_700mm().home);
        arm.protective_stop().unwrap();
        arm.stop().unwrap();
        arm.arm.estop = true;
        let (code, detail) = rejected(arm.reset());
        assert_eq!(code, RejectCode::EStopLatched);
        assert!(detail.contains("harvester arm reset"), "{detail}");
        assert_eq!(arm.inner().sent, [Sent::ProtectiveStop, Sent::Stop]);
        // A protective stop without an e-stop is the software's to clear.
        arm.arm.estop = false;
        arm.reset().unwrap();
        assert_eq!(
            arm.inner().sent,
            [Sent::ProtectiveStop, Sent::Stop, Sent::Reset]
        );
    }
}
