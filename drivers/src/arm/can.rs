//! The arm as six CiA 402 drives on one CAN bus: an [`Arm`] over the CANopen master.
//!
//! Bring-up ([`CanArm::connect`], by SDO): each drive's boot-up or heartbeat, its identity, its
//! heartbeat producer time, RPDO1 = controlword + target position and TPDO1 = statusword + position
//! actual, both synchronous (CiA 301 §7.2.2), TPDO2 and RPDO2 switched off, cyclic synchronous position
//! mode (CiA 402 mode 8), NMT start. Then a thread runs the control cycle at `rate_hz`: RPDO1 to every
//! drive, one SYNC, the TPDOs back. Joint moves are jerk-limited and time-synchronised over the six
//! joints by Ruckig (`rsruckig`, Berscheid & Kröger, RSS 2021), straight moves a jerk-limited profile
//! along the line with the inverse kinematics solved each cycle; the drives interpolate between the
//! cycle's set-points. The state machine of every drive is walked by the controlword in the RPDO,
//! as a CANopen master does at run time.
//!
//! The cycle runs in a thread on the host's clock, as on a real bus, or in lock-step with an injected
//! clock ([`CanArmConfig::lockstep`], the simulator's): one SYNC per period of that clock, each
//! waiting for the drives' TPDOs, and every call first lets the cycle catch up with the clock, so
//! that what a caller sees depends only on the clock and what it commanded. Drives driven by SYNC
//! (the simulator's `firmware_stub::can_drives::embedded`) then make the whole run reproducible.
//!
//! Safety: the same host-side checks as the serial arm before anything is sent (limits, joint target
//! in limits and workspace, every sample of a straight path), and in the cycle: a drive that reports a
//! fault (statusword bit 3 or an EMCY) or whose heartbeat is overdue (1.5 producer periods, so that the
//! stop comes within two) ends in quick stop on every drive, latched as a protective stop naming the
//! node, until [`Arm::reset`].

use super::{
    Arm, ArmError, ArmModel, ArmState, DriveScale, Joints, MotionLimits, MotionStatus, RejectCode,
};
use crate::can::CanBus;
use crate::canopen::NodeId;
use crate::canopen::cia402::{self, Mode, State, control, objects};
use crate::canopen::drive as drive402;
use crate::canopen::eds;
use crate::canopen::master::{Master, MasterConfig, MasterError, MasterStats};
use crate::canopen::nmt::{NmtCommand, NmtState};
use crate::canopen::pdo::{COB_INVALID, Direction, Mapped, PdoConfig, PdoMapping};
use crate::clock::{Clock, SimClock, SystemClock};
use nalgebra::Isometry3;
use rsruckig::prelude::*;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// EMCY-style code reported when a drive's heartbeat is lost (CiA 301 Table 21: 0x8130).
pub const HEARTBEAT_LOST: u16 = 0x8130;
/// EMCY-style code reported when the bus controller is bus-off (CiA 301 Table 21: 0x8140).
pub const BUS_OFF: u16 = 0x8140;
const LINEAR_SAMPLE_M: f64 = 0.002;
const MAX_JOINT_STEP_RAD: f64 = 0.15;
/// Jerk limit as a multiple of the acceleration limit: the acceleration rises in 0.1 s.
const JERK_PER_ACCELERATION: f64 = 10.0;
/// Homing (the move to the home pose) runs at this share of each joint's speed and acceleration limit.
const HOMING_SHARE: f64 = 0.25;
/// In lock-step, how long (wall time) a cycle waits for a drive's TPDO before counting it missed:
/// far beyond a loaded host's stalls, since a drive that is not lost always answers.
const LOCKSTEP_ANSWER_WAIT: Duration = Duration::from_millis(250);
/// In lock-step, how long (wall time) a caller waits for the cycle to catch up with the clock.
const LOCKSTEP_CATCH_UP: Duration = Duration::from_secs(30);

/// The clock a lock-step cycle follows.
#[derive(Clone)]
pub struct Lockstep(pub Arc<dyn Clock>);

impl std::fmt::Debug for Lockstep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Lockstep(now {:.6} s)", self.0.now())
    }
}

/// How the arm's drives are reached.
#[derive(Clone, Debug)]
pub struct CanArmConfig {
    /// Node ids of J1..J6.
    pub nodes: [NodeId; 6],
    /// Control rate: SYNCs per second.
    pub rate_hz: f64,
    /// The drives' heartbeat producer time, ms.
    pub heartbeat_ms: u16,
    /// The master's own node id: it produces a heartbeat every `heartbeat_ms` from it, and each
    /// drive is configured (0x1016, CiA 301 §7.5.2.19) to consume it within 1.5 periods, so that
    /// a dead master (process killed, host down, cable out) stops the drives.
    pub master_node: NodeId,
    /// How long bring-up waits for each drive's boot-up or heartbeat.
    pub boot_timeout: Duration,
    /// The drives' electronic data sheet, if given: each PDO mapping is checked against it before
    /// it is sent, and messages name objects by it.
    pub eds: Option<PathBuf>,
    /// Run the cycle in lock-step with this clock rather than on the host's.
    pub lockstep: Option<Lockstep>,
}

impl CanArmConfig {
    pub fn new(nodes: [NodeId; 6]) -> Self {
        Self {
            nodes,
            rate_hz: 250.0,
            heartbeat_ms: 100,
            master_node: NodeId::new(127).expect("127 is a node id"),
            boot_timeout: Duration::from_secs(5),
            eds: None,
            lockstep: None,
        }
    }
}

/// Figures of the control cycle, for `harvester arm --can BUS bench`.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct CycleStats {
    pub cycles: u64,
    /// Periods between consecutive SYNCs as sent, seconds (the last 100 000 at most).
    pub sync_periods_s: Vec<f64>,
    /// TPDOs that had not arrived when the next cycle began (one a drive a SYNC): feedback a cycle
    /// late. Not a missed update: the set-points come from the trajectory, and a drive misses an
    /// update only when a SYNC finds no new target from the host (the drive counts those).
    pub late_feedback: u64,
    pub master: MasterStats,
    /// Seconds the cycle has run.
    pub elapsed_s: f64,
    /// How the cycle's thread is scheduled: `SCHED_FIFO <priority>`, or why not
    /// ([`crate::realtime`]); `lock-step` when it follows an injected clock.
    pub scheduling: String,
}

/// The bench's figures of a [`CycleStats`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct CycleSummary {
    pub syncs: u64,
    pub rate_hz: f64,
    /// |SYNC period - nominal period|, microseconds.
    pub sync_jitter_p50_us: f64,
    pub sync_jitter_p99_us: f64,
    pub sync_jitter_max_us: f64,
    /// Share of the bus's bit rate the traffic took (worst-case stuffing), percent.
    pub bus_load_percent: f64,
    pub late_feedback: u64,
    pub bus_errors: u64,
    pub pdo_errors: u64,
    pub emergencies: u64,
    pub scheduling: String,
}

/// The `q` quantile (0..1) of `v`, nearest rank; 0 for no samples.
pub fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
}

impl CycleStats {
    /// The figures of the interval since `before` (an earlier snapshot of the same cycle).
    pub fn since(&self, before: &CycleStats) -> CycleStats {
        let (a, b) = (&self.master, &before.master);
        CycleStats {
            cycles: self.cycles - before.cycles,
            sync_periods_s: self.sync_periods_s
                [before.sync_periods_s.len().min(self.sync_periods_s.len())..]
                .to_vec(),
            late_feedback: self.late_feedback - before.late_feedback,
            master: MasterStats {
                frames_sent: a.frames_sent - b.frames_sent,
                frames_received: a.frames_received - b.frames_received,
                wire_bits: a.wire_bits - b.wire_bits,
                syncs: a.syncs - b.syncs,
                tpdos: a.tpdos - b.tpdos,
                pdo_errors: a.pdo_errors - b.pdo_errors,
                bus_errors: a.bus_errors - b.bus_errors,
                emergencies: a.emergencies - b.emergencies,
            },
            elapsed_s: self.elapsed_s - before.elapsed_s,
            scheduling: self.scheduling.clone(),
        }
    }

    /// Jitter against the nominal `rate_hz` and bus load at `bitrate` bit/s.
    pub fn summary(&self, rate_hz: f64, bitrate: u32) -> CycleSummary {
        let nominal = 1.0 / rate_hz;
        let jitter: Vec<f64> = self
            .sync_periods_s
            .iter()
            .map(|p| (p - nominal).abs() * 1e6)
            .collect();
        CycleSummary {
            syncs: self.master.syncs,
            rate_hz,
            sync_jitter_p50_us: quantile(&jitter, 0.5),
            sync_jitter_p99_us: quantile(&jitter, 0.99),
            sync_jitter_max_us: jitter.iter().copied().fold(0.0, f64::max),
            bus_load_percent: if self.elapsed_s > 0.0 {
                100.0 * self.master.wire_bits as f64 / self.elapsed_s / f64::from(bitrate)
            } else {
                0.0
            },
            late_feedback: self.late_feedback,
            bus_errors: self.master.bus_errors,
            pdo_errors: self.master.pdo_errors,
            emergencies: self.master.emergencies,
            scheduling: self.scheduling.clone(),
        }
    }
}

/// The trajectory being streamed.
enum Motion {
    Hold,
    Joint {
        otg: Box<Ruckig<6, ThrowErrorHandler>>,
        input: Box<InputParameter<6>>,
        /// Ruckig keeps the trajectory in its output between updates.
        out: Box<OutputParameter<6>>,
    },
    Linear {
        otg: Box<Ruckig<1, ThrowErrorHandler>>,
        input: Box<InputParameter<1>>,
        out: Box<OutputParameter<1>>,
        start: Isometry3<f64>,
        target: Isometry3<f64>,
        length: f64,
    },
}

/// What the caller asks of the cycle and what the cycle reports, behind one lock.
struct Shared {
    joints: Joints,
    velocities: Joints,
    states: [Option<State>; 6],
    motion_status: MotionStatus,
    fault: Option<u16>,
    /// Why the arm stopped on its own (the node and the cause).
    stop_reason: Option<String>,
    protective_stop: bool,
    want_enabled: bool,
    /// A homing move has ended at the home pose since the last protective stop.
    homed: bool,
    /// Cycles run so far.
    cycles: u64,
    command: Option<Command>,
    stamp_s: f64,
    stats: CycleStats,
    /// The cycle ended: the bus failed.
    dead: Option<String>,
}

enum Command {
    Move(Motion),
    /// The move to the home pose, from wherever the drives are once they are enabled.
    Home,
    Stop,
    QuickStop,
    Reset,
}

/// The arm over CAN.
pub struct CanArm {
    model: ArmModel,
    /// The control period, seconds: Ruckig's step.
    period_s: f64,
    lockstep: Option<Lockstep>,
    shared: Arc<Mutex<Shared>>,
    /// Signalled by the cycle after each cycle, and by callers that wait for one.
    changed: Arc<Condvar>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

fn lock(m: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn arm_err(e: MasterError) -> ArmError {
    ArmError::Disconnected(e.to_string())
}

fn scales(model: &ArmModel) -> Result<[DriveScale; 6], ArmError> {
    model.drive_scales.ok_or_else(|| {
        ArmError::rejected(
            RejectCode::InvalidArgument,
            format!(
                "arm model {:?} gives no drive scales (joints[i].counts_per_rad, offset_counts): \
                 needed for an arm of CAN drives",
                model.name
            ),
        )
    })
}

impl CanArm {
    /// Brings the six drives up on `bus` and starts the control cycle.
    pub fn connect<B: CanBus + 'static>(
        bus: B,
        model: ArmModel,
        config: CanArmConfig,
    ) -> Result<Self, ArmError> {
        let scales = scales(&model)?;
        if config.nodes.contains(&config.master_node) {
            return Err(ArmError::rejected(
                RejectCode::InvalidArgument,
                format!("the master's {} is also a drive's", config.master_node),
            ));
        }
        if !(config.rate_hz.is_finite() && (10.0..=1000.0).contains(&config.rate_hz)) {
            return Err(ArmError::rejected(
                RejectCode::InvalidArgument,
                format!("control rate {} Hz: expected 10 to 1000", config.rate_hz),
            ));
        }
        // The master's heartbeat goes out with a SYNC, so its period is rounded up to a cycle:
        // the drives' consumer time (1.5 periods) must still exceed it.
        if f64::from(config.heartbeat_ms) * 1e-3 < 2.0 / config.rate_hz {
            return Err(ArmError::rejected(
                RejectCode::InvalidArgument,
                format!(
                    "heartbeat {} ms: expected at least two control periods ({:.1} ms)",
                    config.heartbeat_ms,
                    2e3 / config.rate_hz
                ),
            ));
        }
        // In lock-step the master's time (its heartbeat consumer's) is the cycle's: a period a cycle.
        let cycle_clock = SimClock::new();
        let clock: Arc<dyn Clock> = match &config.lockstep {
            Some(_) => Arc::new(cycle_clock.clone()),
            None => Arc::new(SystemClock::default()),
        };
        let mc = MasterConfig {
            heartbeat_timeout_s: 1.5 * f64::from(config.heartbeat_ms) * 1e-3,
            ..MasterConfig::default()
        };
        let mut m = Master::new(bus, mc, clock);
        if let Some(path) = &config.eds {
            for &n in &config.nodes {
                let od = eds::read(path, n).map_err(|e| {
                    ArmError::rejected(RejectCode::InvalidArgument, format!("{n}: {e}"))
                })?;
                m.set_dictionary(n, od);
            }
        }
        let joints = bring_up(&mut m, &config, &scales).map_err(arm_err)?;
        for (i, q) in joints.iter().enumerate() {
            let (lo, hi) = model.joint_limits[i];
            if !(lo..=hi).contains(q) {
                return Err(ArmError::rejected(
                    RejectCode::OutsideJointLimits,
                    format!(
                        "{} (J{}) reports {q:.4} rad, outside the model's limits",
                        config.nodes[i],
                        i + 1
                    ),
                ));
            }
        }
        let shared = Arc::new(Mutex::new(Shared {
            joints,
            velocities: [0.0; 6],
            states: [None; 6],
            motion_status: MotionStatus::Idle,
            fault: None,
            stop_reason: None,
            protective_stop: false,
            want_enabled: false,
            homed: false,
            cycles: 0,
            command: None,
            stamp_s: 0.0,
            stats: CycleStats::default(),
            dead: None,
        }));
        let changed = Arc::new(Condvar::new());
        let stop = Arc::new(AtomicBool::new(false));
        let period_s = 1.0 / config.rate_hz;
        let cycle = Cycle {
            master: m,
            nodes: config.nodes,
            scales,
            model: model.clone(),
            period: Duration::from_secs_f64(period_s),
            shared: shared.clone(),
            changed: changed.clone(),
            stop: stop.clone(),
            command: joints,
            prev_cw: [0; 6],
            motion: Motion::Hold,
            home_when_enabled: false,
            homing: false,
            master_node: config.master_node,
            heartbeat_s: f64::from(config.heartbeat_ms) * 1e-3,
            next_heartbeat_s: 0.0,
        };
        let lockstep = config.lockstep.clone();
        let follow = lockstep.clone();
        let thread = std::thread::Builder::new()
            .name("can-arm-cycle".into())
            .spawn(move || match follow {
                None => cycle.run(),
                Some(Lockstep(clock)) => cycle.run_lockstep(&*clock, &cycle_clock),
            })
            .map_err(|e| ArmError::Disconnected(format!("cannot start the control cycle: {e}")))?;
        Ok(Self {
            model,
            period_s,
            lockstep,
            shared,
            changed,
            stop,
            thread: Some(thread),
        })
    }

    /// In lock-step, waits until the cycle has run every cycle the clock owes; at once otherwise.
    fn catch_up(&self) -> Result<(), ArmError> {
        let Some(Lockstep(clock)) = &self.lockstep else {
            return Ok(());
        };
        let owed = cycles_owed(clock.now(), self.period_s);
        let deadline = Instant::now() + LOCKSTEP_CATCH_UP;
        let mut s = lock(&self.shared);
        while s.cycles < owed && s.dead.is_none() {
            self.changed.notify_all();
            let now = Instant::now();
            if now >= deadline {
                return Err(ArmError::Timeout(LOCKSTEP_CATCH_UP.as_secs_f64()));
            }
            s = self
                .changed
                .wait_timeout(s, (deadline - now).min(Duration::from_millis(10)))
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
        Ok(())
    }

    /// The control cycle's figures so far.
    pub fn stats(&self) -> CycleStats {
        lock(&self.shared).stats.clone()
    }

    /// Waits until the state satisfies `done` (polling the cycle's state) or `timeout` passes.
    pub fn wait(
        &mut self,
        done: impl Fn(&ArmState) -> bool,
        timeout: Duration,
    ) -> Result<ArmState, ArmError> {
        let deadline = Instant::now() + timeout;
        loop {
            let s = self.state()?;
            if done(&s) {
                return Ok(s);
            }
            if Instant::now() >= deadline {
                return Err(ArmError::Timeout(timeout.as_secs_f64()));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Waits for the move in progress to end; a stop on the way is an error naming its cause.
    pub fn wait_settled(&mut self, timeout: Duration) -> Result<ArmState, ArmError> {
        let s = self.wait(|s| s.motion != MotionStatus::Moving, timeout)?;
        if s.motion == MotionStatus::Settled {
            return Ok(s);
        }
        let why = self.stop_reason().unwrap_or_else(|| "stopped".into());
        Err(ArmError::rejected(
            if s.protective_stop {
                RejectCode::ProtectiveStop
            } else {
                RejectCode::Fault
            },
            format!("the move was halted: {why}"),
        ))
    }

    /// Why the arm stopped by itself, if it did: the node and the cause.
    pub fn stop_reason(&self) -> Option<String> {
        lock(&self.shared).stop_reason.clone()
    }

    /// The shared state, once the cycle has caught up with the clock (in lock-step).
    fn shared(&self) -> Result<MutexGuard<'_, Shared>, ArmError> {
        self.catch_up()?;
        let s = lock(&self.shared);
        if let Some(why) = &s.dead {
            return Err(ArmError::Disconnected(why.clone()));
        }
        Ok(s)
    }

    fn ready_to_move(&self, s: &Shared) -> Result<(), ArmError> {
        if s.protective_stop {
            let why = s
                .stop_reason
                .clone()
                .unwrap_or_else(|| "protective stop".into());
            return Err(ArmError::rejected(RejectCode::ProtectiveStop, why));
        }
        if let Some(code) = s.fault {
            return Err(ArmError::rejected(
                RejectCode::Fault,
                format!("drive fault 0x{code:04X}"),
            ));
        }
        if !s
            .states
            .iter()
            .all(|st| *st == Some(State::OperationEnabled))
        {
            return Err(ArmError::rejected(
                RejectCode::Fault,
                "the drives are not enabled",
            ));
        }
        Ok(())
    }

    fn send(&self, command: Command, moving: bool) -> Result<(), ArmError> {
        let mut s = self.shared()?;
        s.command = Some(command);
        if moving {
            s.motion_status = MotionStatus::Moving;
        }
        Ok(())
    }
}

impl Drop for CanArm {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Arm for CanArm {
    fn model(&self) -> &ArmModel {
        &self.model
    }

    fn state(&mut self) -> Result<ArmState, ArmError> {
        let s = self.shared()?;
        let flange = self.model.forward_flange(&s.joints);
        Ok(ArmState {
            stamp_s: s.stamp_s,
            joints: s.joints,
            joint_velocities: s.velocities,
            flange,
            tcp: flange * self.model.tool,
            motion: s.motion_status,
            fault: s.fault,
            estop: false,
            protective_stop: s.protective_stop,
            enabled: s
                .states
                .iter()
                .all(|st| *st == Some(State::OperationEnabled)),
            // Absolute encoders: the drives know the joints' angles from power-up (bring-up read
            // them); homed says the move to the home pose has ended, as a runner's bring-up asks.
            homed: s.homed,
        })
    }

    /// The TPDOs of the last SYNC are the sample: every cycle reads the drives afresh.
    fn sample(&mut self) -> Result<ArmState, ArmError> {
        self.state()
    }

    fn enable(&mut self) -> Result<(), ArmError> {
        self.shared()?.want_enabled = true;
        Ok(())
    }

    /// Starts the move to the home pose; drives being enabled ([`Arm::enable`]) start it once they
    /// are, as a controller homes after power-up.
    fn home(&mut self) -> Result<(), ArmError> {
        {
            let s = self.shared()?;
            let enabling = s.want_enabled && !s.protective_stop && s.fault.is_none();
            if !enabling {
                self.ready_to_move(&s)?;
            }
        }
        self.send(Command::Home, true)
    }

    fn move_joints(&mut self, target: &Joints, limits: MotionLimits) -> Result<(), ArmError> {
        limits.check()?;
        self.model.check_joint_target(target)?;
        let from = {
            let s = self.shared()?;
            self.ready_to_move(&s)?;
            s.joints
        };
        let motion = joint_motion(&self.model, self.period_s, (&from, target), limits, 1.0);
        self.send(Command::Move(motion), true)
    }

    fn move_linear(
        &mut self,
        target: &Isometry3<f64>,
        limits: MotionLimits,
    ) -> Result<(), ArmError> {
        limits.check()?;
        let current = {
            let s = self.shared()?;
            self.ready_to_move(&s)?;
            s.joints
        };
        let start = self.model.forward(&current);
        let length = (target.translation.vector - start.translation.vector).norm()
            + start.rotation.angle_to(&target.rotation) * 0.1;
        let samples = ((length / LINEAR_SAMPLE_M).ceil() as usize).max(10);
        self.model
            .linear_path(&current, target, samples, MAX_JOINT_STEP_RAD)
            .map_err(|e| ArmError::rejected(e.into(), format!("linear move: {e} (not sent)")))?;
        let mut input = Box::new(InputParameter::<1>::new(None));
        input.current_position[0] = 0.0;
        input.target_position[0] = length;
        input.max_velocity[0] = limits.velocity;
        input.max_acceleration[0] = limits.acceleration;
        input.max_jerk[0] = limits.acceleration * JERK_PER_ACCELERATION;
        let period = self.period_s;
        let motion = Motion::Linear {
            otg: Box::new(Ruckig::new(None, period)),
            input,
            out: Box::new(OutputParameter::new(None)),
            start,
            target: *target,
            length,
        };
        self.send(Command::Move(motion), true)
    }

    fn stop(&mut self) -> Result<(), ArmError> {
        self.send(Command::Stop, false)
    }

    fn protective_stop(&mut self) -> Result<(), ArmError> {
        self.send(Command::QuickStop, false)
    }

    fn reset(&mut self) -> Result<(), ArmError> {
        self.send(Command::Reset, false)
    }

    /// Nothing to send: the control cycle produces the master's heartbeat, which the drives
    /// consume (0x1016), so a master that dies stops them; the caller's loop runs beside the
    /// cycle and stopping it stops no drive (the runner's liveness watch covers the loop).
    fn heartbeat(&mut self) -> Result<(), ArmError> {
        Ok(())
    }
}

/// A jerk-limited joint move of `model` from `from` to `target`, each joint within `share` of its
/// limits and within `limits`, in steps of `period` seconds.
fn joint_motion(
    model: &ArmModel,
    period: f64,
    (from, target): (&Joints, &Joints),
    limits: MotionLimits,
    share: f64,
) -> Motion {
    let mut input = Box::new(InputParameter::<6>::new(None));
    for i in 0..6 {
        input.current_position[i] = from[i];
        input.target_position[i] = target[i];
        let v = limits.velocity.min(model.max_joint_velocity[i] * share);
        let a = limits
            .acceleration
            .min(model.max_joint_acceleration[i] * share);
        input.max_velocity[i] = v;
        input.max_acceleration[i] = a;
        input.max_jerk[i] = a * JERK_PER_ACCELERATION;
    }
    Motion::Joint {
        otg: Box::new(Ruckig::new(None, period)),
        input,
        out: Box::new(OutputParameter::new(None)),
    }
}

/// Cycles a lock-step cycle owes at clock time `now`: one at every multiple of `period` up to it.
fn cycles_owed(now: f64, period: f64) -> u64 {
    (now / period + 1e-9).floor().max(0.0) as u64 + 1
}

/// Bring-up by SDO; the joints the drives report.
fn bring_up<B: CanBus>(
    m: &mut Master<B>,
    config: &CanArmConfig,
    scales: &[DriveScale; 6],
) -> Result<Joints, MasterError> {
    // Communication reset first (CiA 302-2's boot-up of a network): every drive answers with its
    // boot-up message, and nothing an earlier session configured (PDOs, heartbeat, SDO state)
    // remains; the drives' CiA 402 state is not touched.
    m.nmt(NmtCommand::ResetCommunication, None)?;
    for &n in &config.nodes {
        m.watch_heartbeat(n);
    }
    let deadline = Instant::now() + config.boot_timeout;
    let mut booted = [false; 6];
    while let Some(i) = booted.iter().position(|b| !b) {
        if Instant::now() >= deadline {
            return Err(MasterError::Drive {
                node: config.nodes[i],
                message: format!(
                    "no boot-up within {:?} of the communication reset",
                    config.boot_timeout
                ),
            });
        }
        m.poll(Duration::from_millis(10))?;
        for (b, &n) in booted.iter_mut().zip(&config.nodes) {
            *b |= m.nmt_state(n) == Some(NmtState::BootUp);
        }
    }
    let mut joints = [0.0; 6];
    for (i, &n) in config.nodes.iter().enumerate() {
        m.nmt(NmtCommand::EnterPreOperational, Some(n))?;
        let device_type: u32 = m.read(n, 0x1000, 0)?;
        if device_type & 0xFFFF != 402 {
            return Err(MasterError::Drive {
                node: n,
                message: format!("device type 0x{device_type:08X} (0x1000) is not a CiA 402 drive"),
            });
        }
        m.write(n, 0x1017, 0, config.heartbeat_ms)?;
        // Consumer heartbeat time of the master: node id in bits 16..23, time in ms below.
        let consumer_ms = u32::from(config.heartbeat_ms) * 3 / 2;
        m.write(
            n,
            0x1016,
            1,
            (u32::from(config.master_node.get()) << 16) | consumer_ms,
        )?;
        // The communication cycle period (CiA 301 §7.5.2.6): the SYNC interval the drives
        // interpolate over.
        m.write(n, 0x1006, 0, (1e6 / config.rate_hz).round() as u32)?;
        let rpdo = PdoConfig {
            direction: Direction::Rx,
            number: 1,
            cob_id: PdoConfig::default_cob(Direction::Rx, 1, n),
            transmission: 1,
            mapping: PdoMapping::new(vec![
                Mapped::new(objects::CONTROLWORD, 0, 16),
                Mapped::new(objects::TARGET_POSITION, 0, 32),
            ])
            .expect("48 bits"),
        };
        let tpdo = PdoConfig {
            direction: Direction::Tx,
            number: 1,
            cob_id: PdoConfig::default_cob(Direction::Tx, 1, n),
            transmission: 1,
            mapping: PdoMapping::new(vec![
                Mapped::new(objects::STATUSWORD, 0, 16),
                Mapped::new(objects::POSITION_ACTUAL, 0, 32),
            ])
            .expect("48 bits"),
        };
        m.configure_pdo(n, rpdo)?;
        m.configure_pdo(n, tpdo)?;
        for comm in [0x1401u16, 0x1801] {
            let cob: u32 = m.read(n, comm, 1)?;
            m.write(n, comm, 1, cob | COB_INVALID)?;
        }
        drive402::set_mode(m, n, Mode::CyclicSynchronousPosition)?;
        let counts: i32 = m.read(n, objects::POSITION_ACTUAL, 0)?;
        joints[i] = scales[i].radians(counts);
        // The cyclic target starts where the drive is.
        m.write(n, objects::TARGET_POSITION, 0, counts)?;
    }
    m.nmt(NmtCommand::Start, None)?;
    Ok(joints)
}

/// The control cycle's own state, in its thread.
struct Cycle<B: CanBus> {
    master: Master<B>,
    nodes: [NodeId; 6],
    scales: [DriveScale; 6],
    model: ArmModel,
    period: Duration,
    shared: Arc<Mutex<Shared>>,
    changed: Arc<Condvar>,
    stop: Arc<AtomicBool>,
    /// The joint set-point of this cycle.
    command: Joints,
    prev_cw: [u16; 6],
    motion: Motion,
    /// A homing move waits for the drives to be enabled.
    home_when_enabled: bool,
    /// The motion is the homing move.
    homing: bool,
    /// The master's heartbeat: its node, period and next time (cycle time, seconds).
    master_node: NodeId,
    heartbeat_s: f64,
    next_heartbeat_s: f64,
}

/// At most this many SYNC periods are kept for the bench.
const KEEP_PERIODS: usize = 100_000;

impl<B: CanBus> Cycle<B> {
    fn run(mut self) {
        // The SYNC producer's timing is its job: real-time priority where the host allows it.
        lock(&self.shared).stats.scheduling =
            match crate::realtime::fifo(crate::realtime::CYCLE_PRIORITY) {
                Ok(()) => format!("SCHED_FIFO {}", crate::realtime::CYCLE_PRIORITY),
                Err(why) => why,
            };
        let start = Instant::now();
        let mut next = start;
        let mut last_sync: Option<Instant> = None;
        let mut seen = [0u64; 6];
        while !self.stop.load(Ordering::SeqCst) {
            let stamp = start.elapsed().as_secs_f64();
            if let Err(e) = self.step(&mut last_sync, &mut seen, stamp) {
                self.die(e);
                return;
            }
            next += self.period;
            let now = Instant::now();
            if next < now {
                // Late by more than a period: start again from now rather than bursting SYNCs.
                next = now;
            }
            if let Err(e) = self.master.process_until(next) {
                self.die(e);
                return;
            }
        }
    }

    fn die(&self, e: MasterError) {
        lock(&self.shared).dead = Some(e.to_string());
        self.changed.notify_all();
    }

    /// The cycle in lock-step with `clock`: cycle k runs once the clock has reached k periods, at
    /// `cycle_clock` (the master's) k periods, and waits for every drive's TPDO of its SYNC.
    fn run_lockstep(mut self, clock: &dyn Clock, cycle_clock: &SimClock) {
        lock(&self.shared).stats.scheduling = "lock-step".into();
        let period = self.period.as_secs_f64();
        let mut last_sync: Option<Instant> = None;
        let mut seen = [0u64; 6];
        let mut k = 0u64;
        while !self.stop.load(Ordering::SeqCst) {
            if k >= cycles_owed(clock.now(), period) {
                // Idle until a caller asks for a cycle (or a moment passes), taking what came.
                let s = lock(&self.shared);
                drop(
                    self.changed
                        .wait_timeout(s, Duration::from_millis(1))
                        .unwrap_or_else(|p| p.into_inner()),
                );
                if let Err(e) = self.master.poll(Duration::ZERO) {
                    self.die(e);
                    return;
                }
                continue;
            }
            if k > 0 {
                cycle_clock.advance(period);
            }
            let stamp = k as f64 * period;
            let answered = self
                .step(&mut last_sync, &mut seen, stamp)
                .and_then(|()| self.await_tpdos(&seen));
            if let Err(e) = answered {
                self.die(e);
                return;
            }
            k += 1;
            lock(&self.shared).cycles = k;
            self.changed.notify_all();
        }
    }

    /// Waits (wall time, at most [`LOCKSTEP_ANSWER_WAIT`]) until every drive not lost has sent a
    /// TPDO since `before`.
    fn await_tpdos(&mut self, before: &[u64; 6]) -> Result<(), MasterError> {
        let deadline = Instant::now() + LOCKSTEP_ANSWER_WAIT;
        loop {
            let lost = self.master.lost_nodes();
            let answered = self
                .nodes
                .iter()
                .zip(before)
                .all(|(n, b)| lost.contains(n) || self.master.tpdos_received(*n) > *b);
            let now = Instant::now();
            if answered || now >= deadline {
                return Ok(());
            }
            self.master.poll(deadline - now)?;
        }
    }

    fn step(
        &mut self,
        last_sync: &mut Option<Instant>,
        seen: &mut [u64; 6],
        stamp: f64,
    ) -> Result<(), MasterError> {
        // What is already queued counts before any decision (a late cycle must not call a drive
        // silent whose heartbeat waits in the queue); bounded, since frames keep coming.
        for _ in 0..256 {
            if !self.master.poll(Duration::ZERO)? {
                break;
            }
        }
        // What the drives reported since the last SYNC.
        let mut states = [None; 6];
        let mut joints = [0.0; 6];
        let mut missed = 0;
        for (i, &n) in self.nodes.iter().enumerate() {
            let got = self.master.tpdos_received(n);
            if last_sync.is_some() && got == seen[i] {
                missed += 1;
            }
            seen[i] = got;
            states[i] = self
                .master
                .tpdo_value(n, objects::STATUSWORD, 0)
                .map(|b| u16::from_le_bytes([b[0], b[1]]))
                .and_then(State::from_statusword);
            joints[i] = self
                .master
                .tpdo_value(n, objects::POSITION_ACTUAL, 0)
                .map_or(self.command[i], |b| {
                    self.scales[i].radians(i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                });
        }
        let emergencies = self.master.take_emergencies();
        let lost = self.master.lost_nodes();
        // Every drive silent at once, with the bus reporting errors: ask the controller why (a
        // bus-off controller hears no drive, and the stop should say so rather than blame one).
        let bus_off = lost.len() == self.nodes.len()
            && self.master.stats().bus_errors > 0
            && !lock(&self.shared).protective_stop
            && matches!(self.master.bus_state(), Ok(crate::can::BusState::BusOff));
        let shared = self.shared.clone();
        let mut s = lock(&shared);
        s.stats.late_feedback += missed;
        let dt = self.period.as_secs_f64();
        let previous = s.joints;
        s.velocities = std::array::from_fn(|i| (joints[i] - previous[i]) / dt);
        s.joints = joints;
        s.states = states;
        s.stamp_s = stamp;
        // Safety first: a faulted or silent drive stops every drive.
        let faulted = self
            .nodes
            .iter()
            .zip(&states)
            .find(|(_, st)| matches!(st, Some(State::Fault | State::FaultReactionActive)));
        let reason = if bus_off {
            let bus = self.master.bus().name().to_string();
            Some((BUS_OFF, format!("{bus}: bus-off, no drive reachable")))
        } else if let Some(n) = lost.first() {
            Some((HEARTBEAT_LOST, format!("{n}: heartbeat lost")))
        } else if let Some((n, e)) = emergencies.iter().find(|(_, e)| e.code != 0) {
            Some((
                e.code,
                format!("{n}: EMCY 0x{:04X} ({})", e.code, e.description()),
            ))
        } else {
            faulted.map(|(n, _)| (0x1000, format!("{n}: drive in fault")))
        };
        if let Some((code, why)) = reason
            && !s.protective_stop
        {
            s.protective_stop = true;
            s.fault = Some(code);
            s.stop_reason = Some(why);
            s.motion_status = MotionStatus::Stopped;
            s.homed = false;
            self.motion = Motion::Hold;
            self.homing = false;
        }
        let enabled = states.iter().all(|st| *st == Some(State::OperationEnabled));
        match s.command.take() {
            Some(Command::Move(m)) => {
                self.motion = m;
                self.homing = false;
            }
            Some(Command::Home) => self.home_when_enabled = true,
            Some(Command::Stop) => self.stop_motion(),
            Some(Command::QuickStop) => {
                s.protective_stop = true;
                s.homed = false;
                s.stop_reason
                    .get_or_insert_with(|| "protective stop requested".into());
                s.motion_status = MotionStatus::Stopped;
                self.motion = Motion::Hold;
            }
            Some(Command::Reset) => {
                s.protective_stop = false;
                s.fault = None;
                s.stop_reason = None;
            }
            None => {}
        }
        // The set-points of this cycle.
        if !enabled || s.protective_stop {
            // Not following: the set-point is where the drives are.
            self.command = joints;
            self.motion = Motion::Hold;
            self.homing = false;
        }
        if s.protective_stop {
            self.home_when_enabled = false;
        } else if enabled && std::mem::take(&mut self.home_when_enabled) {
            let limits = MotionLimits {
                velocity: f64::INFINITY,
                acceleration: f64::INFINITY,
            };
            let period = self.period.as_secs_f64();
            let (from, home) = (self.command, self.model.home);
            self.motion = joint_motion(&self.model, period, (&from, &home), limits, HOMING_SHARE);
            self.homing = true;
        }
        match self.advance() {
            Some(Ok(true)) => {
                s.motion_status = MotionStatus::Settled;
                s.homed |= std::mem::take(&mut self.homing);
                self.motion = Motion::Hold;
            }
            Some(Err(why)) => {
                s.motion_status = MotionStatus::Stopped;
                s.stop_reason = Some(why);
                self.motion = Motion::Hold;
                self.homing = false;
            }
            Some(Ok(false)) | None => {}
        }
        let want_enabled = s.want_enabled;
        let latched = s.protective_stop;
        if last_sync.is_some() {
            let now = Instant::now();
            if let Some(prev) = *last_sync
                && s.stats.sync_periods_s.len() < KEEP_PERIODS
            {
                s.stats.sync_periods_s.push((now - prev).as_secs_f64());
            }
        }
        s.stats.cycles += 1;
        s.stats.master = self.master.stats();
        s.stats.elapsed_s = stamp;
        drop(s);
        for (i, state) in states.iter().enumerate() {
            let cw = if latched {
                match state {
                    Some(State::OperationEnabled | State::QuickStopActive) => control::QUICK_STOP,
                    _ => control::DISABLE_VOLTAGE,
                }
            } else if want_enabled {
                match state.and_then(cia402::command_toward) {
                    // Fault reset is an edge: a cycle of 0 between two resets.
                    Some(control::FAULT_RESET) if self.prev_cw[i] == control::FAULT_RESET => 0,
                    Some(cw) => cw,
                    None => control::ENABLE_OPERATION,
                }
            } else {
                control::SHUTDOWN
            };
            self.prev_cw[i] = cw;
            let target = self.scales[i].counts(self.command[i]);
            self.master.send_rpdo(
                self.nodes[i],
                1,
                &[&cw.to_le_bytes(), &target.to_le_bytes()],
            )?;
        }
        self.master.sync()?;
        *last_sync = Some(Instant::now());
        if stamp >= self.next_heartbeat_s {
            self.master
                .send(&NmtState::Operational.heartbeat(self.master_node))?;
            self.next_heartbeat_s = (self.next_heartbeat_s + self.heartbeat_s).max(stamp);
        }
        Ok(())
    }

    /// Replaces the motion by a jerk-limited stop from where it is.
    fn stop_motion(&mut self) {
        match &mut self.motion {
            Motion::Joint { input, .. } => {
                input.control_interface = ControlInterface::Velocity;
                for i in 0..6 {
                    input.target_velocity[i] = 0.0;
                    input.target_acceleration[i] = 0.0;
                }
            }
            Motion::Linear { input, .. } => {
                input.control_interface = ControlInterface::Velocity;
                input.target_velocity[0] = 0.0;
                input.target_acceleration[0] = 0.0;
            }
            Motion::Hold => {}
        }
    }

    /// One Ruckig step of the motion into `self.command`: whether it has finished, or why the
    /// trajectory cannot go on; `None` when holding.
    fn advance(&mut self) -> Option<Result<bool, String>> {
        match &mut self.motion {
            Motion::Hold => None,
            Motion::Joint { otg, input, out } => {
                let r = match otg.update(input, out) {
                    Ok(r) => r,
                    Err(e) => return Some(Err(format!("joint trajectory: {e}"))),
                };
                if !matches!(r, RuckigResult::Working | RuckigResult::Finished) {
                    return Some(Err(format!("joint trajectory: {r:?}")));
                }
                for i in 0..6 {
                    self.command[i] = out.new_position[i];
                }
                out.pass_to_input(input);
                Some(Ok(r == RuckigResult::Finished))
            }
            Motion::Linear {
                otg,
                input,
                out,
                start,
                target,
                length,
            } => {
                let r = match otg.update(input, out) {
                    Ok(r) => r,
                    Err(e) => return Some(Err(format!("straight-line trajectory: {e}"))),
                };
                if !matches!(r, RuckigResult::Working | RuckigResult::Finished) {
                    return Some(Err(format!("straight-line trajectory: {r:?}")));
                }
                let s = (out.new_position[0] / *length).clamp(0.0, 1.0);
                out.pass_to_input(input);
                let pose = super::model::interpolate(start, target, s);
                match self.model.inverse(&pose, &self.command) {
                    Ok(q) => self.command = q,
                    // Checked before the move; a sample that fails now ends the move where it is.
                    Err(e) => return Some(Err(format!("straight line at s = {s:.3}: {e}"))),
                }
                Some(Ok(r == RuckigResult::Finished))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ruckig_joint_profile_reaches_the_target() {
        let mut input = InputParameter::<6>::new(None);
        for i in 0..6 {
            input.current_position[i] = 0.0;
            input.target_position[i] = 0.1 * i as f64;
            input.max_velocity[i] = 0.5;
            input.max_acceleration[i] = 1.0;
            input.max_jerk[i] = 10.0;
        }
        let mut otg = Ruckig::<6, ThrowErrorHandler>::new(None, 0.004);
        let mut out = OutputParameter::<6>::new(None);
        let mut steps = 0;
        loop {
            let r = otg.update(&input, &mut out).unwrap();
            out.pass_to_input(&mut input);
            steps += 1;
            if r != RuckigResult::Working {
                assert_eq!(r, RuckigResult::Finished);
                break;
            }
        }
        assert!(steps > 100, "{steps}");
        assert!((input.current_position[5] - 0.5).abs() < 1e-9);
    }

    #[test]
    fn configurations_the_heartbeats_cannot_keep_are_refused_before_anything_is_sent() {
        let bus = crate::can::memory::MemoryBus::new();
        let mut watch = bus.endpoint();
        let nodes = [1, 2, 3, 4, 5, 6].map(|n| NodeId::new(n).unwrap());
        let connect = |config: CanArmConfig| match CanArm::connect(
            bus.endpoint(),
            ArmModel::default_700mm(),
            config,
        ) {
            Ok(_) => panic!("connected"),
            Err(e) => e.to_string(),
        };
        let mut config = CanArmConfig::new(nodes);
        config.master_node = NodeId::new(4).unwrap();
        let err = connect(config);
        assert!(
            err.contains("the master's node 4 is also a drive's"),
            "{err}"
        );
        let mut config = CanArmConfig::new(nodes);
        config.heartbeat_ms = 5;
        let err = connect(config);
        assert!(
            err.contains("heartbeat 5 ms: expected at least two control periods (8.0 ms)"),
            "{err}"
        );
        assert!(
            watch.receive(Duration::ZERO).unwrap().is_none(),
            "nothing on the bus"
        );
    }
}
