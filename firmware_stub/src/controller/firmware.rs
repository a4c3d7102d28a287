//! What the controller firmware does with each message: the protocol's semantics, free of I/O.
//!
//! Motion is the [`VirtualArm`]'s (the shared arm model, trapezoidal profiles, rejection of targets
//! outside the joint limits or the workspace); this layer adds what a real controller adds around it:
//! boot disabled and not homed, answer each sequence number once (a retransmission gets the cached
//! answer, never a second application), the heartbeat watchdog, and a tool that takes time, with
//! the interlocks of motion (no action with the drives disabled, halted or e-stopped), a stop during
//! an action cutting it short, and its effect on the world, given as a [`ToolEffect`], applied as the
//! action ends.

use crate::arm::VirtualArm;
use drivers::arm::protocol::{
    CtrlMsg, Frame, FrameError, HostMsg, ToolCommand, ToolState, UNSOLICITED, VERSION, WireState,
};
use drivers::arm::{Arm, ArmError, MotionStatus, RejectCode};
use drivers::clock::Clock;
use drivers::effector::ToolAction;
use nalgebra::Isometry3;
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Silence from the host longer than this puts the controller into protective stop.
pub const WATCHDOG: Duration = Duration::from_millis(200);
/// Answers remembered for retransmitted commands; far more than a host has in flight.
const RECENT: usize = 64;

/// Seconds (controller time) a tool action takes.
pub fn tool_duration(action: ToolAction) -> f64 {
    match action {
        ToolAction::Grasp => 0.6,
        ToolAction::Cut => 0.4,
        ToolAction::Release => 0.3,
    }
}

/// What a tool action does to the world the controller works in. The firmware owns the action's
/// timing and interlocks; the effect decides, as a real gripper's or blade's sensing does, whether
/// the action took anything. Without one (a bare controller: `firmware_stub arm`) every action
/// succeeds.
pub trait ToolEffect: Send {
    /// Applies `action` with the tool centre point at `tcp` (base frame); `Err` says why nothing was
    /// taken.
    fn act(&mut self, action: ToolAction, tcp: &Isometry3<f64>) -> Result<(), String>;
}

/// The emulated controller firmware.
pub struct Firmware {
    arm: VirtualArm,
    clock: Arc<dyn Clock>,
    state_hz: u16,
    enabled: bool,
    homed: bool,
    /// Sequence number of the home command in progress.
    homing: Option<u16>,
    motion_seq: u16,
    handled: u32,
    recent: VecDeque<(u16, CtrlMsg)>,
    tool: ToolState,
    tool_done_at: f64,
    effect: Option<Box<dyn ToolEffect>>,
    probe_on: bool,
    /// When the last valid frame arrived (wall time: the watchdog watches the link, not the motion).
    last_heard: Option<Instant>,
}

impl Firmware {
    pub fn new(arm: VirtualArm, clock: Arc<dyn Clock>, state_hz: u16) -> Self {
        Self {
            arm,
            clock,
            state_hz,
            enabled: false,
            homed: false,
            homing: None,
            motion_seq: 0,
            handled: 0,
            recent: VecDeque::new(),
            tool: ToolState::Idle,
            tool_done_at: 0.0,
            effect: None,
            probe_on: false,
            last_heard: None,
        }
    }

    /// The tool acts on the world through `effect`.
    pub fn with_tool_effect(mut self, effect: Box<dyn ToolEffect>) -> Self {
        self.effect = Some(effect);
        self
    }

    /// Handles one decoded frame (or a rejected one) and returns the answer to send, if any, with
    /// its sequence number.
    pub fn on_frame(
        &mut self,
        decoded: Result<Frame, FrameError>,
        now: Instant,
    ) -> Option<(u16, CtrlMsg)> {
        if decoded.is_ok() {
            self.last_heard = Some(now);
        }
        // Bring homing, the tool and the watchdog up to date first, so that an answer (a query's
        // state above all) describes the controller at the moment it is given.
        self.tick(now);
        let frame = match decoded {
            Ok(f) => f,
            // The header's seq may be damaged too; the host ignores a nack it is not waiting for.
            Err(FrameError::BadChecksum { seq }) => {
                return Some((seq, nack(RejectCode::BadChecksum)));
            }
            Err(FrameError::Oversize { .. }) => return None,
        };
        let msg = match HostMsg::from_frame(&frame) {
            Ok(m) => m,
            Err(e) => return Some((frame.seq, nack(e.reject_code()))),
        };
        let seq = frame.seq;
        match msg {
            HostMsg::Heartbeat => None,
            HostMsg::Hello { .. } => {
                // A new session: earlier sequence numbers mean nothing any more.
                self.recent.clear();
                self.handled = 0;
                Some((
                    seq,
                    CtrlMsg::Welcome {
                        version: VERSION,
                        state_hz: self.state_hz,
                    },
                ))
            }
            _ if seq == UNSOLICITED => Some((seq, nack(RejectCode::InvalidArgument))),
            msg => {
                if let Some((_, answer)) = self.recent.iter().find(|(s, _)| *s == seq) {
                    return Some((seq, answer.clone()));
                }
                // Counted before applying, so that a query's answer includes the query.
                self.handled = self.handled.wrapping_add(1);
                let answer = self.apply(seq, msg, now);
                if self.recent.len() == RECENT {
                    self.recent.pop_front();
                }
                self.recent.push_back((seq, answer.clone()));
                Some((seq, answer))
            }
        }
    }

    fn apply(&mut self, seq: u16, msg: HostMsg, now: Instant) -> CtrlMsg {
        let result = match msg {
            HostMsg::Enable => self.enable(now),
            HostMsg::Home => self.ready_to_move(false).and_then(|()| {
                self.arm.home()?;
                self.homing = Some(seq);
                self.motion_seq = seq;
                Ok(())
            }),
            HostMsg::MoveJoints { target, limits } => self
                .ready_to_move(true)
                .and_then(|()| self.arm.move_joints(&target, limits))
                .map(|()| self.motion_seq = seq),
            HostMsg::MoveLinear { target, limits } => self
                .ready_to_move(true)
                .and_then(|()| self.arm.move_linear(&target, limits))
                .map(|()| self.motion_seq = seq),
            HostMsg::Stop => self.arm.stop(),
            HostMsg::ProtectiveStop => {
                // Every latch says why, as the watchdog's does: a protective stop is what an
                // operator asks about first.
                eprintln!("protective stop commanded by the host (seq {seq})");
                self.arm.protective_stop()
            }
            HostMsg::Reset => self.arm.reset(),
            HostMsg::Tool(cmd) => self.tool(cmd),
            HostMsg::Query => return CtrlMsg::State(Box::new(self.state())),
            HostMsg::Hello { .. } | HostMsg::Heartbeat => unreachable!("handled by on_frame"),
        };
        match result {
            Ok(()) => CtrlMsg::Ack,
            Err(ArmError::Rejected { code, .. }) => nack(code),
            Err(_) => nack(RejectCode::Fault),
        }
    }

    fn enable(&mut self, now: Instant) -> Result<(), ArmError> {
        if self.state().estop {
            return Err(ArmError::rejected(RejectCode::EStopLatched, "e-stop"));
        }
        self.enabled = true;
        self.last_heard = Some(now);
        Ok(())
    }

    /// Refusals that come before the arm's own checks (which cover e-stop, faults, busy, limits).
    fn ready_to_move(&mut self, need_homed: bool) -> Result<(), ArmError> {
        let s = self.state();
        if s.estop {
            Err(ArmError::rejected(RejectCode::EStopLatched, "e-stop"))
        } else if !self.enabled {
            Err(ArmError::rejected(
                RejectCode::ProtectiveStop,
                "drives disabled",
            ))
        } else if need_homed && !self.homed {
            Err(ArmError::rejected(RejectCode::NotHomed, "home first"))
        } else {
            Ok(())
        }
    }

    fn tool(&mut self, cmd: ToolCommand) -> Result<(), ArmError> {
        let s = self.state();
        if s.estop {
            return Err(ArmError::rejected(RejectCode::EStopLatched, "e-stop"));
        }
        match cmd {
            ToolCommand::ProbeOn => self.probe_on = true,
            ToolCommand::ProbeOff => self.probe_on = false,
            ToolCommand::Action(_) if !self.enabled => {
                return Err(ArmError::rejected(
                    RejectCode::ProtectiveStop,
                    "drives disabled",
                ));
            }
            ToolCommand::Action(_) if s.protective_stop || s.fault != 0 => {
                return Err(ArmError::rejected(RejectCode::ProtectiveStop, "halted"));
            }
            ToolCommand::Action(_) if matches!(self.tool, ToolState::Busy(_)) => {
                return Err(ArmError::rejected(RejectCode::Busy, "tool busy"));
            }
            ToolCommand::Action(a) => {
                self.tool = ToolState::Busy(a);
                self.tool_done_at = self.clock.now() + tool_duration(a);
            }
        }
        Ok(())
    }

    /// Takes `stalled`, time in which this firmware itself did not run, out of the host's silence,
    /// so that silence counts only while the watchdog watches. A real controller has a processor of
    /// its own and never stalls with its host; the emulator shares the host's, and a paused virtual
    /// machine or a starved process stops both sides at once. Running the sim tests on a 2-core
    /// virtual machine, the host's heartbeat thread and this loop were held up together, by up to
    /// 340 ms, and the watchdog tripped on the resume: 2 of 7 runs of the sim tests failed so.
    pub fn excuse_stall(&mut self, stalled: Duration, now: Instant) {
        if let Some(t) = self.last_heard.as_mut() {
            *t = (*t + stalled).min(now);
        }
    }

    /// Advances what runs on its own: the watchdog, homing, the tool.
    pub fn tick(&mut self, now: Instant) {
        let s = self.state();
        if self.enabled
            && !s.protective_stop
            && self
                .last_heard
                .is_some_and(|t| now.duration_since(t) > WATCHDOG)
        {
            eprintln!("watchdog: no frame for {WATCHDOG:?}: protective stop");
            let _ = self.arm.protective_stop();
        }
        if self.homing.is_some() {
            match s.motion {
                MotionStatus::Settled => {
                    self.homed = true;
                    self.homing = None;
                }
                MotionStatus::Stopped => self.homing = None,
                MotionStatus::Idle | MotionStatus::Moving => {}
            }
        }
        if let ToolState::Busy(a) = self.tool {
            // Read again: the watchdog may have stopped the arm a moment ago.
            let s = self.state();
            if s.estop || s.protective_stop || s.fault != 0 {
                // A stop cuts the tool's power mid-action: the jaws never closed, nothing was taken.
                self.tool = ToolState::Failed(a);
            } else if self.clock.now() >= self.tool_done_at {
                // The action takes effect as it ends, with the TCP where it is then, so that a stop
                // during it leaves the world as it was.
                let took = match self.effect.as_mut() {
                    Some(effect) => effect.act(a, &s.tcp),
                    None => Ok(()),
                };
                self.tool = match took {
                    Ok(()) => ToolState::Done(a),
                    Err(_) => ToolState::Failed(a),
                };
            }
        }
    }

    /// Latches the e-stop.
    pub fn estop(&mut self) {
        self.arm.trigger_estop();
    }

    /// Latches a fault code.
    pub fn fault(&mut self, code: u16) {
        self.arm.inject_fault(code);
    }

    /// The state sample the stream sends now.
    pub fn state(&mut self) -> WireState {
        let s = self
            .arm
            .state()
            .expect("the virtual arm's state cannot fail");
        WireState {
            stamp_s: s.stamp_s,
            joints: s.joints,
            joint_velocities: s.joint_velocities,
            tcp: s.tcp,
            motion: s.motion,
            tool: self.tool,
            fault: s.fault.unwrap_or(0),
            estop: s.estop,
            protective_stop: s.protective_stop,
            probe_contact: false,
            homed: self.homed,
            enabled: self.enabled,
            probe_on: self.probe_on,
            motion_seq: self.motion_seq,
            handled: self.handled,
        }
    }
}

fn nack(code: RejectCode) -> CtrlMsg {
    CtrlMsg::Nack { code: code as u16 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use drivers::arm::{ArmModel, MotionLimits};
    use drivers::clock::SimClock;

    fn firmware() -> (Firmware, SimClock) {
        let clock = SimClock::new();
        let arm = VirtualArm::new(ArmModel::default_700mm(), Arc::new(clock.clone()));
        (Firmware::new(arm, Arc::new(clock.clone()), 125), clock)
    }

    fn send(fw: &mut Firmware, seq: u16, msg: HostMsg, now: Instant) -> Option<CtrlMsg> {
        fw.on_frame(Ok(msg.to_frame(seq)), now).map(|(s, m)| {
            assert_eq!(s, seq);
            m
        })
    }

    const LIMITS: MotionLimits = MotionLimits {
        velocity: 1.0,
        acceleration: 2.0,
    };

    fn nudge(fw: &mut Firmware) -> HostMsg {
        let mut target = fw.arm.model().home;
        target[0] += 0.1;
        HostMsg::MoveJoints {
            target,
            limits: LIMITS,
        }
    }

    #[test]
    fn boots_disabled_and_not_homed_then_moves_after_enable_and_home() {
        let (mut fw, clock) = firmware();
        let t = Instant::now();
        let mv = nudge(&mut fw);
        let code = |c: RejectCode| Some(CtrlMsg::Nack { code: c as u16 });
        assert_eq!(
            send(&mut fw, 1, mv.clone(), t),
            code(RejectCode::ProtectiveStop)
        );
        assert_eq!(send(&mut fw, 2, HostMsg::Enable, t), Some(CtrlMsg::Ack));
        assert_eq!(send(&mut fw, 3, mv.clone(), t), code(RejectCode::NotHomed));
        assert_eq!(send(&mut fw, 4, HostMsg::Home, t), Some(CtrlMsg::Ack));
        clock.advance(5.0);
        fw.tick(t);
        assert!(fw.state().homed);
        assert_eq!(send(&mut fw, 5, mv, t), Some(CtrlMsg::Ack));
        assert_eq!(fw.state().motion_seq, 5);
    }

    #[test]
    fn a_retransmitted_command_gets_the_cached_answer_and_is_not_applied_again() {
        let (mut fw, _clock) = firmware();
        let t = Instant::now();
        send(&mut fw, 1, HostMsg::Enable, t);
        send(&mut fw, 2, HostMsg::Home, t);
        fw.tick(t);
        let mv = nudge(&mut fw);
        assert_eq!(send(&mut fw, 3, mv.clone(), t), Some(CtrlMsg::Ack));
        // Applied again this would be refused as busy; the retransmission is acked from the cache.
        assert_eq!(send(&mut fw, 3, mv, t), Some(CtrlMsg::Ack));
        assert_eq!(fw.state().handled, 3);
    }

    #[test]
    fn watchdog_trips_on_silence_and_latches_until_reset() {
        let (mut fw, _clock) = firmware();
        let t = Instant::now();
        send(&mut fw, 1, HostMsg::Enable, t);
        fw.tick(t + Duration::from_millis(150));
        assert!(!fw.state().protective_stop);
        fw.tick(t + Duration::from_millis(250));
        assert!(fw.state().protective_stop);
        let later = t + Duration::from_millis(300);
        send(&mut fw, 2, HostMsg::Reset, later);
        fw.tick(later);
        assert!(!fw.state().protective_stop);
    }

    #[test]
    fn a_stall_of_the_firmware_itself_is_not_silence_but_silence_around_it_is() {
        let (mut fw, _clock) = firmware();
        let t = Instant::now();
        send(&mut fw, 1, HostMsg::Enable, t);
        // Back 250 ms after the last frame, 150 ms of which this loop did not run.
        let back = t + Duration::from_millis(250);
        fw.excuse_stall(Duration::from_millis(150), back);
        fw.tick(back);
        assert!(!fw.state().protective_stop, "its own stall counted");
        fw.tick(t + Duration::from_millis(340));
        assert!(!fw.state().protective_stop);
        fw.tick(t + Duration::from_millis(360));
        assert!(fw.state().protective_stop, "200 ms of watched silence");
        // An excuse never moves the last frame past the present.
        let (mut fw, _clock) = firmware();
        send(&mut fw, 1, HostMsg::Enable, t);
        fw.excuse_stall(Duration::from_secs(5), t + Duration::from_millis(10));
        fw.tick(t + Duration::from_millis(220));
        assert!(fw.state().protective_stop);
    }

    #[test]
    fn damaged_and_unknown_frames_are_nacked_and_change_nothing() {
        let (mut fw, _clock) = firmware();
        let t = Instant::now();
        let bad = fw.on_frame(Err(FrameError::BadChecksum { seq: 9 }), t);
        assert_eq!(
            bad,
            Some((
                9,
                CtrlMsg::Nack {
                    code: RejectCode::BadChecksum as u16
                }
            ))
        );
        let unknown = Frame {
            seq: 10,
            kind: 0x55,
            payload: vec![],
        };
        assert_eq!(
            fw.on_frame(Ok(unknown), t),
            Some((
                10,
                CtrlMsg::Nack {
                    code: RejectCode::UnknownMessage as u16
                }
            ))
        );
        assert_eq!(fw.state().handled, 0);
        assert!(!fw.state().enabled);
    }

    #[test]
    fn tool_actions_take_time() {
        let (mut fw, clock) = firmware();
        let t = Instant::now();
        assert_eq!(send(&mut fw, 1, HostMsg::Enable, t), Some(CtrlMsg::Ack));
        let cut = HostMsg::Tool(ToolCommand::Action(ToolAction::Cut));
        assert_eq!(send(&mut fw, 2, cut.clone(), t), Some(CtrlMsg::Ack));
        assert_eq!(
            send(&mut fw, 3, cut, t),
            Some(CtrlMsg::Nack {
                code: RejectCode::Busy as u16
            })
        );
        clock.advance(0.3);
        fw.tick(t);
        assert_eq!(fw.state().tool, ToolState::Busy(ToolAction::Cut));
        clock.advance(0.2);
        fw.tick(t);
        assert_eq!(fw.state().tool, ToolState::Done(ToolAction::Cut));
    }

    /// A tool that takes nothing when the TCP is below 1 m, and records where it was asked to act.
    struct Picky(std::sync::Arc<std::sync::Mutex<Vec<f64>>>);

    impl ToolEffect for Picky {
        fn act(&mut self, _: ToolAction, tcp: &Isometry3<f64>) -> Result<(), String> {
            self.0.lock().unwrap().push(tcp.translation.z);
            if tcp.translation.z < 1.0 {
                Err("nothing here".into())
            } else {
                Ok(())
            }
        }
    }

    /// A firmware with a [`Picky`] tool that has just begun a grasp: it, its clock, where the tool
    /// was asked to act, and the wall time of the frames.
    fn grasping() -> (Firmware, SimClock, Arc<std::sync::Mutex<Vec<f64>>>, Instant) {
        let (fw, clock) = firmware();
        let asked = Arc::default();
        let mut fw = fw.with_tool_effect(Box::new(Picky(Arc::clone(&asked))));
        let t = Instant::now();
        send(&mut fw, 1, HostMsg::Enable, t);
        let grasp = HostMsg::Tool(ToolCommand::Action(ToolAction::Grasp));
        assert_eq!(send(&mut fw, 2, grasp, t), Some(CtrlMsg::Ack));
        (fw, clock, asked, t)
    }

    #[test]
    fn a_failed_action_ends_failed_at_its_time_and_the_effect_sees_the_tcp() {
        let (mut fw, clock, asked, t) = grasping();
        let z = fw.state().tcp.translation.z;
        clock.advance(0.5);
        fw.tick(t);
        assert_eq!(fw.state().tool, ToolState::Busy(ToolAction::Grasp));
        assert!(
            asked.lock().unwrap().is_empty(),
            "nothing done before the end"
        );
        clock.advance(0.2);
        fw.tick(t);
        assert_eq!(fw.state().tool, ToolState::Failed(ToolAction::Grasp));
        assert_eq!(*asked.lock().unwrap(), vec![z]);
    }

    /// An e-stop while the jaws close cuts the action: it ends failed and the world is untouched,
    /// so that what the host reports (no pick) is what happened.
    #[test]
    fn an_estop_during_an_action_cuts_it_and_takes_nothing() {
        let (mut fw, clock, asked, t) = grasping();
        clock.advance(0.3);
        fw.estop();
        fw.tick(t);
        assert_eq!(fw.state().tool, ToolState::Failed(ToolAction::Grasp));
        clock.advance(0.5);
        fw.tick(t);
        assert_eq!(fw.state().tool, ToolState::Failed(ToolAction::Grasp));
        assert!(asked.lock().unwrap().is_empty(), "the effect never ran");
    }

    #[test]
    fn the_tool_is_interlocked_like_motion() {
        let (mut fw, _clock) = firmware();
        let t = Instant::now();
        let code = |c: RejectCode| Some(CtrlMsg::Nack { code: c as u16 });
        let grasp = HostMsg::Tool(ToolCommand::Action(ToolAction::Grasp));
        assert_eq!(
            send(&mut fw, 1, grasp.clone(), t),
            code(RejectCode::ProtectiveStop),
            "drives disabled"
        );
        send(&mut fw, 2, HostMsg::Enable, t);
        send(&mut fw, 3, HostMsg::ProtectiveStop, t);
        assert_eq!(
            send(&mut fw, 4, grasp.clone(), t),
            code(RejectCode::ProtectiveStop),
            "protective stop"
        );
        send(&mut fw, 5, HostMsg::Reset, t);
        fw.estop();
        assert_eq!(
            send(&mut fw, 6, grasp, t),
            code(RejectCode::EStopLatched),
            "e-stop"
        );
        assert_eq!(fw.state().tool, ToolState::Idle);
    }
}
