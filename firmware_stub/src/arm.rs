//! The virtual arm controller: the shared [`ArmModel`] moving in simulated time.
//!
//! Like the real controller it validates every command before moving (joint limits, workspace, a
//! continuous straight-line path for linear moves) and rejects, never clamps, what fails. Joint moves
//! follow a synchronised trapezoidal velocity profile (all joints start and stop together, none above
//! its velocity or acceleration limit); linear moves follow a trapezoidal profile along the path,
//! through joint solutions validated and stored when the move was accepted. Motion is a function of the
//! injected clock, so a simulation is reproducible to the bit.

use drivers::arm::{
    Arm, ArmError, ArmModel, ArmState, Joints, MotionLimits, MotionStatus, RejectCode,
};
use drivers::clock::Clock;
use nalgebra::Isometry3;
use std::sync::{Arc, Mutex, MutexGuard};

/// Time-optimal rest-to-rest trapezoid over a unit path: position s(t) in [0, 1].
#[derive(Clone, Copy, Debug)]
struct Trapezoid {
    v: f64,
    a: f64,
    /// Acceleration time, cruise time.
    ta: f64,
    tc: f64,
}

impl Trapezoid {
    /// Unit distance with velocity `v` and acceleration `a` (units of path per s, s^2).
    fn new(v: f64, a: f64) -> Self {
        let ta = v / a;
        if a * ta * ta >= 1.0 {
            // Triangle: never reaches v.
            let ta = (1.0 / a).sqrt();
            Self {
                v: a * ta,
                a,
                ta,
                tc: 0.0,
            }
        } else {
            Self {
                v,
                a,
                ta,
                tc: (1.0 - a * ta * ta) / v,
            }
        }
    }

    fn duration(&self) -> f64 {
        2.0 * self.ta + self.tc
    }

    /// Position and velocity at time t from the start.
    fn at(&self, t: f64) -> (f64, f64) {
        let t = t.clamp(0.0, self.duration());
        let da = 0.5 * self.a * self.ta * self.ta;
        if t < self.ta {
            (0.5 * self.a * t * t, self.a * t)
        } else if t < self.ta + self.tc {
            (da + self.v * (t - self.ta), self.v)
        } else {
            let r = self.duration() - t;
            (1.0 - 0.5 * self.a * r * r, self.a * r)
        }
    }
}

/// An accepted move: joint waypoints along s in [0, 1] and the profile that runs through them.
#[derive(Clone, Debug)]
struct Motion {
    waypoints: Vec<Joints>,
    profile: Trapezoid,
    start_s: f64,
}

impl Motion {
    fn joints_at(&self, s: f64) -> Joints {
        let n = self.waypoints.len() - 1;
        let x = s.clamp(0.0, 1.0) * n as f64;
        let i = (x.floor() as usize).min(n.saturating_sub(1));
        let f = x - i as f64;
        let (a, b) = (&self.waypoints[i], &self.waypoints[(i + 1).min(n)]);
        std::array::from_fn(|j| a[j] + (b[j] - a[j]) * f)
    }
}

#[derive(Debug)]
struct Core {
    joints: Joints,
    motion: Option<Motion>,
    status: MotionStatus,
    protective_stop: bool,
    fault: Option<u16>,
    estop: bool,
    /// Moves started so far.
    moves: u64,
}

/// The emulated controller; clones share one arm.
#[derive(Clone)]
pub struct VirtualArm {
    model: ArmModel,
    clock: Arc<dyn Clock>,
    core: Arc<Mutex<Core>>,
}

/// Linear moves are validated on a sample every this many metres of TCP travel.
const LINEAR_SAMPLE_M: f64 = 0.002;
/// A linear-path sample may not need a joint jump larger than this (a singularity or a flip).
const MAX_JOINT_STEP_RAD: f64 = 0.15;
/// Rotation counts as this many metres of path per radian when timing a linear move.
const ROTATION_PATH_M_PER_RAD: f64 = 0.1;

impl VirtualArm {
    /// A homed, enabled arm at the model's home position.
    pub fn new(model: ArmModel, clock: Arc<dyn Clock>) -> Self {
        let joints = model.home;
        Self {
            model,
            clock,
            core: Arc::new(Mutex::new(Core {
                joints,
                motion: None,
                status: MotionStatus::Idle,
                protective_stop: false,
                fault: None,
                estop: false,
                moves: 0,
            })),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Core> {
        self.core.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Latches a controller fault (as the firmware would on an overcurrent or a following error).
    pub fn inject_fault(&self, code: u16) {
        let mut core = self.lock();
        self.settle(&mut core);
        core.fault = Some(code);
        core.motion = None;
        core.status = MotionStatus::Stopped;
    }

    /// Latches the emergency stop (as the hardware e-stop chain would): motion halts at once and every
    /// command is refused until [`Arm::reset`].
    pub fn trigger_estop(&self) {
        let mut core = self.lock();
        self.settle(&mut core);
        core.estop = true;
        core.motion = None;
        core.status = MotionStatus::Stopped;
    }

    /// Brings the core up to the current time: ends a finished move.
    fn settle(&self, core: &mut Core) -> Joints {
        let now = self.clock.now();
        let Some(m) = &core.motion else {
            return [0.0; 6];
        };
        let t = now - m.start_s;
        if t >= m.profile.duration() {
            core.joints = *m.waypoints.last().unwrap_or(&core.joints);
            core.motion = None;
            core.status = MotionStatus::Settled;
            return [0.0; 6];
        }
        let (s, ds) = m.profile.at(t);
        core.joints = m.joints_at(s);
        // Joint velocity: the waypoint slope times ds/dt.
        let h = 1e-4;
        let ahead = m.joints_at((s + h).min(1.0));
        std::array::from_fn(|j| (ahead[j] - core.joints[j]) / h * ds)
    }

    fn check_ready(&self, core: &Core) -> Result<(), ArmError> {
        if core.estop {
            return Err(ArmError::rejected(
                RejectCode::EStopLatched,
                "e-stop latched",
            ));
        }
        if core.protective_stop {
            return Err(ArmError::rejected(
                RejectCode::ProtectiveStop,
                "protective stop latched; reset first",
            ));
        }
        if let Some(code) = core.fault {
            return Err(ArmError::rejected(
                RejectCode::Fault,
                format!("fault {code} latched"),
            ));
        }
        if core.motion.is_some() {
            return Err(ArmError::rejected(
                RejectCode::Busy,
                "a move is in progress",
            ));
        }
        Ok(())
    }

    fn start(&self, core: &mut Core, waypoints: Vec<Joints>, profile: Trapezoid) {
        core.motion = Some(Motion {
            waypoints,
            profile,
            start_s: self.clock.now(),
        });
        core.status = MotionStatus::Moving;
        core.moves += 1;
    }

    /// Puts the arm at `joints` at once, ending any move of its own: the arm is where an outside
    /// model of its motion says (the simulator's CAN drives, `can_drives::embedded`), and the
    /// camera renders from there and the tool acts there.
    pub fn place(&self, joints: Joints) {
        let mut core = self.lock();
        core.joints = joints;
        core.motion = None;
    }

    /// The state now, with how many moves have started so far, read together: what an observer
    /// beside the firmware (the cell's referee) sees, so that two moves back to back, with no
    /// sample at rest between them, are still two.
    pub fn observe(&self) -> (ArmState, u64) {
        let mut core = self.lock();
        (self.state_of(&mut core), core.moves)
    }

    fn state_of(&self, core: &mut Core) -> ArmState {
        let joint_velocities = self.settle(core);
        let flange = self.model.forward_flange(&core.joints);
        ArmState {
            stamp_s: self.clock.now(),
            joints: core.joints,
            joint_velocities,
            flange,
            tcp: flange * self.model.tool,
            motion: core.status,
            fault: core.fault,
            estop: core.estop,
            protective_stop: core.protective_stop,
            // The motion core has no power stage and no homing of its own: the controller firmware
            // adds both around it (`controller::firmware`) and reports them on the wire.
            enabled: true,
            homed: true,
        }
    }
}

/// Homing runs at a fixed, gentle speed.
const HOMING: MotionLimits = MotionLimits {
    velocity: 0.5,
    acceleration: 1.0,
};

impl Arm for VirtualArm {
    fn model(&self) -> &ArmModel {
        &self.model
    }

    fn state(&mut self) -> Result<ArmState, ArmError> {
        let mut core = self.lock();
        Ok(self.state_of(&mut core))
    }

    fn sample(&mut self) -> Result<ArmState, ArmError> {
        self.state()
    }

    fn enable(&mut self) -> Result<(), ArmError> {
        if self.lock().estop {
            return Err(ArmError::rejected(
                RejectCode::EStopLatched,
                "e-stop latched",
            ));
        }
        Ok(())
    }

    /// A joint move to the model's home at a fixed, gentle speed.
    fn home(&mut self) -> Result<(), ArmError> {
        let home = self.model.home;
        self.move_joints(&home, HOMING)
    }

    fn move_joints(&mut self, target: &Joints, limits: MotionLimits) -> Result<(), ArmError> {
        let mut core = self.lock();
        self.settle(&mut core);
        self.check_ready(&core)?;
        limits.check()?;
        self.model.check_joint_target(target)?;
        // s runs 0..1 over the move; joint j changes by delta_j, so ds/dt <= v_j / |delta_j|.
        let (mut v, mut a) = (f64::INFINITY, f64::INFINITY);
        for (j, (t, c)) in target.iter().zip(&core.joints).enumerate() {
            let delta = (t - c).abs();
            if delta > 1e-12 {
                v = v.min(limits.velocity.min(self.model.max_joint_velocity[j]) / delta);
                a = a.min(
                    limits
                        .acceleration
                        .min(self.model.max_joint_acceleration[j])
                        / delta,
                );
            }
        }
        if !v.is_finite() {
            core.status = MotionStatus::Settled;
            return Ok(());
        }
        let start = core.joints;
        self.start(&mut core, vec![start, *target], Trapezoid::new(v, a));
        Ok(())
    }

    fn move_linear(
        &mut self,
        target: &Isometry3<f64>,
        limits: MotionLimits,
    ) -> Result<(), ArmError> {
        let mut core = self.lock();
        self.settle(&mut core);
        self.check_ready(&core)?;
        limits.check()?;
        let start_pose = self.model.forward(&core.joints);
        let travel = (target.translation.vector - start_pose.translation.vector).norm();
        let turn = start_pose.rotation.angle_to(&target.rotation);
        let length = travel + turn * ROTATION_PATH_M_PER_RAD;
        let samples = ((length / LINEAR_SAMPLE_M).ceil() as usize).max(10);
        let path = self
            .model
            .linear_path(&core.joints, target, samples, MAX_JOINT_STEP_RAD)
            .map_err(|e| ArmError::rejected(e.into(), format!("linear move: {e}")))?;
        if length < 1e-9 {
            core.status = MotionStatus::Settled;
            return Ok(());
        }
        // Joint speed along the path must also respect the model's joint limits.
        let (mut v, mut a) = (limits.velocity / length, limits.acceleration / length);
        for w in path.windows(2) {
            let ds = 1.0 / samples as f64;
            for (j, (hi, lo)) in w[1].iter().zip(&w[0]).enumerate() {
                let slope = (hi - lo).abs() / ds;
                if slope > 1e-12 {
                    v = v.min(self.model.max_joint_velocity[j] / slope);
                    a = a.min(self.model.max_joint_acceleration[j] / slope);
                }
            }
        }
        self.start(&mut core, path, Trapezoid::new(v, a));
        Ok(())
    }

    fn stop(&mut self) -> Result<(), ArmError> {
        let mut core = self.lock();
        self.settle(&mut core);
        if core.motion.take().is_some() {
            core.status = MotionStatus::Stopped;
        }
        Ok(())
    }

    fn protective_stop(&mut self) -> Result<(), ArmError> {
        let mut core = self.lock();
        self.settle(&mut core);
        core.motion = None;
        core.protective_stop = true;
        core.status = MotionStatus::Stopped;
        Ok(())
    }

    fn reset(&mut self) -> Result<(), ArmError> {
        let mut core = self.lock();
        core.protective_stop = false;
        core.fault = None;
        core.estop = false;
        Ok(())
    }

    /// The drives themselves have no watchdog: the firmware in front of them keeps it
    /// (`controller::firmware`), fed by every frame the host sends.
    fn heartbeat(&mut self) -> Result<(), ArmError> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use drivers::arm::model::joint_distance;
    use drivers::clock::SimClock;

    fn arm() -> (VirtualArm, SimClock) {
        let clock = SimClock::new();
        (
            VirtualArm::new(ArmModel::default_700mm(), Arc::new(clock.clone())),
            clock,
        )
    }

    const LIMITS: MotionLimits = MotionLimits {
        velocity: 1.0,
        acceleration: 2.0,
    };

    #[test]
    fn trapezoid_is_continuous_and_ends_at_one() {
        for (v, a) in [(1.0, 2.0), (10.0, 1.0), (0.3, 5.0)] {
            let p = Trapezoid::new(v, a);
            let mut last = 0.0;
            for i in 0..=1000 {
                let (s, ds) = p.at(p.duration() * i as f64 / 1000.0);
                assert!(s >= last - 1e-12 && ds <= v + 1e-9);
                last = s;
            }
            assert!((last - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn joint_move_settles_at_target_after_its_duration_and_not_before() {
        let (mut arm, clock) = arm();
        let mut target = arm.model().home;
        target[0] += 0.5;
        target[1] -= 0.2;
        arm.move_joints(&target, LIMITS).unwrap();
        clock.advance(0.2);
        let mid = arm.state().unwrap();
        assert_eq!(mid.motion, MotionStatus::Moving);
        assert!(mid.joint_velocities[0] > 0.0 && mid.joint_velocities[0] <= 1.0 + 1e-9);
        assert!(matches!(
            arm.move_joints(&target, LIMITS),
            Err(ArmError::Rejected {
                code: RejectCode::Busy,
                ..
            })
        ));
        clock.advance(5.0);
        let end = arm.state().unwrap();
        assert_eq!(end.motion, MotionStatus::Settled);
        assert!(joint_distance(&end.joints, &target) < 1e-12);
    }

    #[test]
    fn out_of_limit_and_out_of_workspace_targets_are_rejected_not_clamped() {
        let (mut arm, _clock) = arm();
        let before = arm.state().unwrap().joints;
        let mut q = before;
        q[2] = 2.0;
        assert!(matches!(
            arm.move_joints(&q, LIMITS),
            Err(ArmError::Rejected {
                code: RejectCode::OutsideJointLimits,
                ..
            })
        ));
        let far = Isometry3::translation(1.5, 0.0, 0.4);
        assert!(matches!(
            arm.move_linear(&far, LIMITS),
            Err(ArmError::Rejected {
                code: RejectCode::OutsideWorkspace,
                ..
            })
        ));
        assert_eq!(arm.state().unwrap().joints, before);
        assert_eq!(arm.state().unwrap().motion, MotionStatus::Idle);
    }

    #[test]
    fn linear_move_stays_on_the_line_and_reaches_the_pose() {
        let (mut arm, clock) = arm();
        let start = arm.state().unwrap().tcp;
        let target = Isometry3::translation(0.0, -0.1, -0.15) * start;
        arm.move_linear(&target, LIMITS).unwrap();
        let mut worst: f64 = 0.0;
        let dir = (target.translation.vector - start.translation.vector).normalize();
        for _ in 0..200 {
            clock.advance(0.005);
            let p = arm.state().unwrap().tcp.translation.vector - start.translation.vector;
            worst = worst.max((p - dir * p.dot(&dir)).norm());
        }
        clock.advance(10.0);
        let end = arm.state().unwrap();
        assert_eq!(end.motion, MotionStatus::Settled);
        assert!((end.tcp.translation.vector - target.translation.vector).norm() < 1e-6);
        assert!(worst < 1e-4, "left the line by {worst} m");
    }

    #[test]
    fn faults_and_protective_stops_latch_until_reset() {
        let (mut arm, _clock) = arm();
        let home = arm.model().home;
        arm.inject_fault(42);
        assert_eq!(arm.state().unwrap().fault, Some(42));
        assert!(arm.move_joints(&home, LIMITS).is_err());
        arm.reset().unwrap();
        arm.protective_stop().unwrap();
        assert!(arm.move_joints(&home, LIMITS).is_err());
        arm.reset().unwrap();
        arm.move_joints(&home, LIMITS).unwrap();
    }
}
