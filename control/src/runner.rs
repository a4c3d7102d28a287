//! The harvest loop, generic over the hardware: one runner for `harvester sim` and `harvester run`.
//!
//! The runner owns nothing but the loop. It is handed an [`Arm`], an [`EndEffector`], a
//! [`Capture`] (the camera and a [`TargetFinder`] behind it) and a [`Pacing`] clock; it turns their
//! outputs into [`Event`]s for the pure sequencer ([`step`]), executes the [`Command`]s it returns,
//! and lets time pass by the control period while it waits. What differs between the simulator and
//! the field is only what is handed in: the simulator's clock is simulated, a capture runs on the spot
//! and costs a fixed simulated time (so a run depends only on its configuration and seed); the
//! field's clock is the host's, its waits are tokio's timers, and its captures run as jobs off the
//! loop ([`crate::capture::Background`]).
//!
//! The loop is an async function so that its waits are the runtime's timers; everything it calls is
//! short (a state sample, a command and its ack), and everything long runs elsewhere. It beats the
//! controller's watchdog ([`Arm::heartbeat`]) once an iteration: if the loop stops, so does the arm.
//!
//! The arm is read by [`Arm::sample`] (a sample taken at the moment of asking), so that in lock-step
//! simulation what the runner sees never depends on when a stream message happened to arrive.

use crate::capture::{Capture, News, Request};
use crate::config::{Config, CropConfig};
use crate::planner::{PlannedTarget, Planner, SkippedTarget};
use crate::recording::{AttemptRecord, Level, LogTopic, Recorder};
use crate::remeasure::{Expected, Policy, Remeasured};
use crate::sequencer::{Command, Context, Event, Outcome, Phase, State, step};
use crate::supervisor::liveness::{Liveness, Verdict};
use drivers::arm::{Arm, ArmError, ArmModel, ArmState, Joints, MotionStatus, RejectCode};
use drivers::clock::{Clock, SimClock, SystemClock};
use drivers::crop::Crop;
use drivers::effector::{EndEffector, ToolStatus};
use handeye::Mount;
use handeye::{Base, Point};
use nalgebra::{Isometry3, Vector3};
use perception::Target3d;
use perception::localize::RectifiedPair;
use std::future::Future;
use std::sync::atomic::{AtomicI32, AtomicU32, Ordering};

/// Seconds homing may take after bring-up.
const HOMING_LIMIT_S: f64 = 30.0;
/// A capture job whose frame has not come this long after the capture's own timeout has a camera
/// driver stuck past its timeout: the liveness watch stops the arm. The driver's own timeout answers
/// first when it works.
const FRAME_GRACE_S: f64 = 1.0;

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("{file}: field `{what}` = {pose_mm:?}: the pose is not reachable: {why}")]
    Pose {
        file: String,
        what: &'static str,
        pose_mm: [f64; 3],
        why: String,
    },
    #[error("the sequence did not finish within {0:.0} seconds")]
    Stuck(f64),
    #[error("arm controller: {0}")]
    Arm(String),
}

/// The runner's time: read it, and let it pass.
pub trait Pacing: Clock {
    /// Lets `seconds` pass (a simulation advances its clock at once; the field sleeps on tokio's
    /// timer, so the runtime's other tasks run meanwhile).
    fn wait(&self, seconds: f64) -> impl Future<Output = ()>;
}

impl Pacing for SimClock {
    fn wait(&self, seconds: f64) -> impl Future<Output = ()> {
        self.advance(seconds);
        std::future::ready(())
    }
}

impl Pacing for SystemClock {
    fn wait(&self, seconds: f64) -> impl Future<Output = ()> {
        let seconds = if seconds.is_finite() { seconds } else { 0.0 };
        tokio::time::sleep(std::time::Duration::from_secs_f64(seconds.max(0.0)))
    }
}

/// Finds the crop's targets in a rectified pair, in the left camera's frame.
pub trait TargetFinder {
    /// Every target of `crop` in the pair; where one is `expected`, it is searched for there too
    /// (a detector that misses it, or boxes it badly, does not hide it from a second look).
    fn find(
        &mut self,
        pair: &RectifiedPair<'_>,
        crop: Crop,
        expected: Option<&Expected>,
    ) -> Result<Vec<Target3d>, String>;
    /// What the report names as the localiser.
    fn name(&self) -> String;
}

/// The run's record of one attempted or skipped measurement.
#[derive(Clone, Debug)]
pub struct Attempt {
    pub measured: Point<Base>,
    pub radius: Option<f64>,
    pub outcome: Outcome,
    pub cycle_s: Option<f64>,
    /// Of the cycle: seconds the arm moved (or was waited on), and the tool acted.
    pub split: Split,
    /// What the second look from the standoff found, where the run re-measures.
    pub remeasured: Option<Remeasured>,
}

/// Where time went, seconds on the runner's clock.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Split {
    /// Taking the pair (on a simulated clock: the capture's fixed budget).
    pub capture_s: f64,
    /// Rectification, detection and localisation.
    pub perception_s: f64,
    /// Moves, from the command to the settled sample.
    pub motion_s: f64,
    /// Tool actions, from the command to done.
    pub tool_s: f64,
}

impl Split {
    /// Books `dt` under the phase the sequence was in.
    fn book(&mut self, phase: &Phase, dt: f64) {
        match phase {
            p if p.is_motion() => self.motion_s += dt,
            Phase::Act | Phase::Release => self.tool_s += dt,
            Phase::Capture | Phase::Remeasure => self.capture_s += dt,
            _ => {}
        }
    }
}

/// Watches a run as it goes (the simulator scores against ground truth this way).
pub trait Observer {
    /// `attempt` has just been recorded.
    fn attempt(&mut self, attempt: &Attempt);
}

/// An observer that watches nothing.
impl Observer for () {
    fn attempt(&mut self, _: &Attempt) {}
}

/// What a run did.
#[derive(Clone, Debug)]
pub struct RunOutcome {
    pub attempts: Vec<Attempt>,
    /// `done` or `safe stop: <reason>`.
    pub ended: String,
    /// The runner's clock at the end.
    pub ended_at_s: f64,
    /// The whole run's time, from the first command to the end.
    pub split: Split,
    /// What the report must say besides the targets: each protective stop and how it was confirmed.
    pub notes: Vec<String>,
}

/// Operator requests to end the run, counted by whoever receives them (in the field, the handler of
/// SIGINT and SIGTERM). The first lets the current motion end, retreats and parks; a second halts at
/// once.
#[derive(Debug, Default)]
pub struct Interrupts {
    count: AtomicU32,
    signal: AtomicI32,
}

impl Interrupts {
    pub const fn new() -> Self {
        Self {
            count: AtomicU32::new(0),
            signal: AtomicI32::new(0),
        }
    }

    /// Counts one request (async-signal-safe: two atomic stores).
    pub fn raise(&self, signal: i32) {
        self.signal.store(signal, Ordering::SeqCst);
        self.count.fetch_add(1, Ordering::SeqCst);
    }

    pub fn count(&self) -> u32 {
        self.count.load(Ordering::SeqCst)
    }

    /// The signal number of the latest request, if any came.
    pub fn signal(&self) -> Option<i32> {
        (self.count() > 0).then(|| self.signal.load(Ordering::SeqCst))
    }
}

/// Fixed for one run.
pub struct RunOptions {
    pub crop: Crop,
    /// The loop's period while it waits, seconds.
    pub period_s: f64,
    /// Time a capture costs on a simulated clock (exposure, transfer, rectification, localisation on
    /// the controller's CPU as a fixed budget); `None` where the time really passes.
    pub capture_cost_s: Option<f64>,
    /// A sequence that has not finished by this time on the runner's clock is a defect.
    pub limit_s: f64,
    /// Where operator requests to stop arrive, if anywhere.
    pub interrupts: Option<&'static Interrupts>,
    /// The controller's state period, seconds: a state whose stamp has not advanced for three of
    /// them is a dead controller and ends the run in a protective stop
    /// ([`crate::supervisor::liveness`]). Frames have their camera's own timeout (the capture's).
    pub state_period_s: f64,
    /// How the loop reads the arm each period.
    pub arm_reads: ArmReads,
    /// Where the run is recorded ([`crate::recording`]), if it is: the states the loop reads, its
    /// phases, commands and events, each capture (by the capture), each target's story.
    pub recorder: Option<Recorder>,
}

/// How the loop reads the arm while it waits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ArmReads {
    /// A sample taken at the moment of asking ([`Arm::sample`], a round trip): a simulation in
    /// lock-step with its controller sees the same arm on every run.
    Sample,
    /// The newest sample of the arm's own state stream ([`Arm::state`]), which costs the link
    /// nothing: the field's loop does not add a round trip a period to the traffic of a controller
    /// that is also streaming, least of all while perception keeps the host's CPU busy.
    Stream,
}

/// The sequencer's context for a run: the planner, the scan and place poses solved once.
pub fn context(
    cfg: &Config,
    crop: &CropConfig,
    model: &ArmModel,
    hand_eye: Mount,
    supervisor: Option<std::sync::Arc<crate::supervisor::Supervisor>>,
) -> Result<Context, RunError> {
    let seq = &cfg.sequence;
    let r = &seq.remeasure;
    let remeasure = match (&hand_eye, r.enabled) {
        (Mount::EyeInHand(_), None | Some(true)) => Some(Policy {
            skip_beyond: r.skip_beyond_mm * 1e-3,
            pose_sigma: r.pose_sigma_mm * 1e-3,
            view_turn: crop.view_turn_deg.unwrap_or(r.view_turn_deg).to_radians(),
        }),
        _ => None,
    };
    let planner = Planner {
        model: model.clone(),
        hand_eye,
        standoff: seq.standoff_mm * 1e-3,
        approach: Vector3::from(seq.approach_direction).normalize(),
        order: crop.order,
        supervisor,
        remeasure,
    };
    let scan_pose = tcp_pose(&planner, seq.scan_tcp_mm);
    let solve = |pose: &Isometry3<f64>, from: &Joints, what, mm| {
        model.inverse(pose, from).map_err(|e| RunError::Pose {
            file: cfg.source.clone(),
            what,
            pose_mm: mm,
            why: e.to_string(),
        })
    };
    let scan_joints = solve(
        &scan_pose,
        &model.home,
        "sequence.scan_tcp_mm",
        seq.scan_tcp_mm,
    )?;
    let place_pose = tcp_pose(&planner, seq.place_tcp_mm);
    let place_joints = solve(
        &place_pose,
        &scan_joints,
        "sequence.place_tcp_mm",
        seq.place_tcp_mm,
    )?;
    Ok(Context {
        planner,
        scan_joints,
        place_joints,
        action: crop.action,
        place: crop.place,
        joint_motion: seq.joint_motion,
        linear_motion: seq.linear_motion,
        approach_motion: seq.approach_motion,
        move_timeout_s: seq.timeouts_s.motion,
        tool_timeout_s: seq.timeouts_s.tool,
        capture_timeout_s: seq.timeouts_s.capture,
        retries: seq.retries,
    })
}

fn tcp_pose(planner: &Planner, mm: [f64; 3]) -> Isometry3<f64> {
    planner.tool_pose_at(&(Vector3::from(mm) * 1e-3))
}

/// Enables the drives and homes the arm, letting time pass by `period_s` (and beating the watchdog)
/// until it reports homed.
pub async fn bring_up<A: Arm, C: Pacing>(
    arm: &mut A,
    clock: &C,
    period_s: f64,
) -> Result<(), RunError> {
    let err = |e: ArmError| RunError::Arm(e.to_string());
    arm.enable().map_err(err)?;
    arm.home().map_err(err)?;
    let deadline = clock.now() + HOMING_LIMIT_S;
    while !arm.sample().map_err(err)?.homed {
        if clock.now() > deadline {
            return Err(RunError::Arm(format!(
                "not homed after {HOMING_LIMIT_S} seconds"
            )));
        }
        arm.heartbeat().map_err(err)?;
        clock.wait(period_s).await;
    }
    Ok(())
}

/// The hardware one run drives.
pub struct Hardware<'a, A, T, P> {
    pub arm: &'a mut A,
    pub tool: &'a mut T,
    pub capture: &'a mut P,
}

/// Runs the picking sequence from the scan pose to park (or a safe stop) on brought-up hardware.
pub async fn run<A, T, P, C>(
    ctx: &Context,
    hw: Hardware<'_, A, T, P>,
    clock: &C,
    opts: &RunOptions,
    observer: &mut dyn Observer,
) -> Result<RunOutcome, RunError>
where
    A: Arm,
    T: EndEffector,
    P: Capture,
    C: Pacing,
{
    let Hardware { arm, tool, capture } = hw;
    let mut state = State::new();
    let mut pending: Option<Event> = None;
    let mut awaiting_move: Option<MoveGoal> = None;
    let mut attempts: Vec<Attempt> = Vec::new();
    let mut keep = |a: Attempt, attempts: &mut Vec<Attempt>| {
        observer.attempt(&a);
        attempts.push(a);
    };
    // The run's books, and the current target's since its story began.
    let (mut books, mut story) = (Split::default(), Split::default());
    let mut perception_s = 0.0;
    let mut before = clock.now();
    let mut interrupts_seen = 0;
    let mut notes = Vec::new();
    let mut liveness = Liveness::new(
        opts.state_period_s,
        ctx.capture_timeout_s + FRAME_GRACE_S,
        clock.now(),
    );
    let rec = opts.recorder.as_ref();
    let mut recording_failed = false;
    // When the capture under way was asked for: its pair, and so its transforms, are stamped then.
    let mut capture_at = 0.0;

    while !state.is_finished() {
        let now = clock.now();
        if now > opts.limit_s {
            return Err(RunError::Stuck(opts.limit_s));
        }
        books.book(&state.phase, now - before);
        story.book(&state.phase, now - before);
        before = now;
        let was_capturing = state.phase == Phase::Capture;
        if let Err(e) = arm.heartbeat() {
            pending.get_or_insert(Event::ArmFault(format!("heartbeat: {e}")));
        }
        // A recording that fails stops the run as an operator's stop would: the run does not go on
        // unrecorded.
        if pending.is_none()
            && !recording_failed
            && let Some(why) = rec.and_then(Recorder::failure)
        {
            recording_failed = true;
            pending = Some(Event::StopRequested(format!("recording failed: {why}")));
        }
        let event = interrupted(opts.interrupts, &mut interrupts_seen)
            .or_else(|| pending.take())
            .or_else(|| {
                poll(
                    arm,
                    tool,
                    &state.phase,
                    &mut awaiting_move,
                    &mut liveness,
                    (opts.arm_reads, rec),
                    now,
                )
            });
        let had_event = event.is_some();
        if let Some(r) = rec
            && let Some(e) = &event
        {
            record_event(r, ctx, e, (now, capture_at));
        }
        let phase_before = rec.map(|_| state.phase.clone());
        let (next, cmds) = step(ctx, state, event, now);
        state = next;
        if let (Some(r), Some(before)) = (rec, phase_before)
            && before != state.phase
        {
            r.log(
                now,
                LogTopic::Log,
                Level::Info,
                format!("phase {before:?} -> {:?}", state.phase),
            );
        }
        if was_capturing && state.phase != Phase::Capture {
            story = Split::default();
        }
        for cmd in cmds {
            if let Some(r) = rec {
                record_command(r, &cmd, now);
            }
            match cmd {
                Command::MoveJoints(q, limits) => {
                    awaiting_move = Some(MoveGoal::Joints(q));
                    if let Err(e) = arm.move_joints(&q, limits) {
                        pending = Some(arm_error_event(e));
                    }
                }
                Command::MoveLinear(pose, limits) => {
                    awaiting_move = Some(MoveGoal::Pose(pose));
                    if let Err(e) = arm.move_linear(&pose, limits) {
                        pending = Some(arm_error_event(e));
                    }
                }
                Command::Stop => {
                    let _ = arm.stop();
                }
                Command::ProtectiveStop => {
                    let note = protective_stop(arm);
                    if let Some(r) = rec {
                        r.log(now, LogTopic::Supervisor, Level::Error, note.clone());
                    }
                    notes.push(note);
                }
                Command::Tool(action) => {
                    if let Err(e) = tool.command(action) {
                        pending = Some(Event::ToolFailed(e.to_string()));
                    }
                }
                Command::Capture(expected) => {
                    // Where the camera is as the pair is taken (the arm rests for a capture).
                    match arm.sample() {
                        Ok(s) => {
                            liveness.frame_requested(clock.now());
                            capture_at = now;
                            capture.start(Request {
                                crop: opts.crop,
                                expected,
                                flange: s.flange,
                                joints: s.joints,
                                at_s: now,
                                recorder: opts.recorder.clone(),
                            });
                        }
                        Err(e) => {
                            pending =
                                Some(Event::CaptureFailed(format!("arm state at capture: {e}")))
                        }
                    }
                    if let Some(cost) = opts.capture_cost_s {
                        clock.wait(cost).await;
                    }
                }
                Command::Record {
                    target,
                    outcome,
                    started_s,
                    ended_s,
                } => {
                    let split = std::mem::take(&mut story);
                    let attempt = record(&target, outcome, started_s, ended_s, split);
                    if let Some(r) = rec {
                        record_attempt(r, now, attempts.len(), &attempt, Some(target.covariance));
                    }
                    keep(attempt, &mut attempts)
                }
                Command::RecordSkipped(SkippedTarget { measured, reason }) => {
                    let attempt = Attempt {
                        measured,
                        radius: None,
                        outcome: Outcome::Skipped(reason),
                        cycle_s: None,
                        split: Split::default(),
                        remeasured: None,
                    };
                    if let Some(r) = rec {
                        record_attempt(r, now, attempts.len(), &attempt, None);
                    }
                    keep(attempt, &mut attempts)
                }
                Command::Finished => {}
            }
        }
        while pending.is_none()
            && let Some(news) = capture.poll()
        {
            match news {
                News::Frame => liveness.frame_received(),
                News::Done {
                    event,
                    perception_s: took,
                } => {
                    // Over, with or without its frame: none is awaited any more.
                    liveness.frame_received();
                    perception_s += took;
                    pending = Some(event);
                }
            }
        }
        if !had_event && pending.is_none() {
            clock.wait(opts.period_s).await;
        }
    }
    let ended = match (&state.phase, &state.stop_requested) {
        (Phase::SafeStop(why), _) => format!("safe stop: {why}"),
        (_, Some(why)) => format!("stopped: {why}"),
        _ => "done".to_string(),
    };
    // The capture phase's time, less what perception took of it.
    books.perception_s = perception_s.min(books.capture_s);
    books.capture_s -= books.perception_s;
    Ok(RunOutcome {
        attempts,
        ended,
        ended_at_s: clock.now(),
        split: books,
        notes,
    })
}

/// Attempts at a protective stop before it is reported unconfirmed.
const STOP_ATTEMPTS: u32 = 3;

/// Sends a protective stop until a state sample shows the arm halted (or e-stopped), at most
/// [`STOP_ATTEMPTS`] times; what happened, for the report. An unconfirmed stop is not taken on trust.
fn protective_stop<A: Arm>(arm: &mut A) -> String {
    let mut last = String::new();
    for attempt in 1..=STOP_ATTEMPTS {
        let sent = arm.protective_stop();
        match (sent, arm.sample()) {
            (_, Ok(s)) if s.protective_stop || s.estop => {
                return format!("protective stop confirmed by a state sample (attempt {attempt})");
            }
            (Err(e), _) => last = e.to_string(),
            (Ok(()), Err(e)) => last = format!("no state sample: {e}"),
            (Ok(()), Ok(_)) => last = "the state sample shows no protective stop".into(),
        }
    }
    format!("protective stop NOT confirmed after {STOP_ATTEMPTS} attempts: {last}")
}

/// The event of an operator request not yet seen: the first asks to stop, any later one halts.
fn interrupted(interrupts: Option<&Interrupts>, seen: &mut u32) -> Option<Event> {
    let i = interrupts?;
    let n = i.count();
    if n <= *seen {
        return None;
    }
    let first = *seen == 0;
    *seen = n;
    let name = match i.signal() {
        Some(2) => "SIGINT".to_string(),
        Some(15) => "SIGTERM".to_string(),
        Some(s) => format!("signal {s}"),
        None => "request".to_string(),
    };
    Some(if first {
        Event::StopRequested(name)
    } else {
        Event::Halt(format!("second {name}: halted at once"))
    })
}

/// What the runner waits for the arm to reach.
enum MoveGoal {
    Joints(Joints),
    Pose(Isometry3<f64>),
}

impl MoveGoal {
    /// Settled at the goal: 1e-4 rad per joint or 0.1 mm and 1 mrad.
    fn reached(&self, s: &ArmState) -> bool {
        match self {
            MoveGoal::Joints(q) => drivers::arm::model::joint_distance(q, &s.joints) < 1e-4,
            MoveGoal::Pose(p) => {
                (p.translation.vector - s.tcp.translation.vector).norm() < 1e-4
                    && p.rotation.angle_to(&s.tcp.rotation) < 1e-3
            }
        }
    }
}

/// A refused move skips what it was for, unless the controller refused it because it is stopped (an
/// e-stop, a fault, its own protective stop): then nothing else can move either, and the run ends
/// in a safe stop at once rather than offering every remaining target to a stopped arm.
fn arm_error_event(e: ArmError) -> Event {
    match e {
        ArmError::Rejected {
            code: code @ (RejectCode::EStopLatched | RejectCode::Fault | RejectCode::ProtectiveStop),
            detail,
        } => Event::ArmFault(format!("the controller is stopped: {code}: {detail}")),
        ArmError::Rejected { code, detail } => Event::ArmRejected(code, detail),
        other => Event::ArmFault(other.to_string()),
    }
}

/// Turns the arm's state and the tool status into the event the current phase waits for.
fn poll<A: Arm, T: EndEffector>(
    arm: &mut A,
    tool: &mut T,
    phase: &Phase,
    awaiting: &mut Option<MoveGoal>,
    liveness: &mut Liveness,
    (reads, rec): (ArmReads, Option<&Recorder>),
    now: f64,
) -> Option<Event> {
    let read = match reads {
        ArmReads::Sample => arm.sample(),
        ArmReads::Stream => arm.state(),
    };
    let mut state = match read {
        Ok(s) => s,
        Err(e) => return Some(Event::ArmFault(e.to_string())),
    };
    liveness.arm_state(state.stamp_s, now);
    let mut verdict = liveness.verdict(now);
    if reads == ArmReads::Stream && verdict != Verdict::Live {
        // Two or three stream frames lost on a damaged line are not a dead controller: ask it
        // directly before stopping. One that does not answer (after the link's retries) is.
        state = match arm.sample() {
            Ok(s) => s,
            Err(e) => return Some(Event::ArmFault(e.to_string())),
        };
        liveness.arm_state(state.stamp_s, now);
        verdict = liveness.verdict(now);
    }
    if let Some(r) = rec {
        r.arm(now, &state);
    }
    let fault = if let Verdict::ProtectiveStop(why) = verdict {
        Some(why)
    } else if state.estop {
        Some("e-stop".into())
    } else if let Some(code) = state.fault {
        Some(format!("controller fault {code}"))
    } else if state.protective_stop {
        // The runner commands a protective stop only as it ends the run: one seen while running is
        // the controller's own (its watchdog, a drive), and ends the move at once rather than at
        // its timeout.
        Some("protective stop on the controller".into())
    } else {
        None
    };
    if let Some(why) = fault {
        // A stop that came while the tool acted may have come after the action ended: the tool
        // says whether it did, so the report holds what the jaws hold.
        let done = *phase == Phase::Act && matches!(tool.status(), Ok(ToolStatus::Done(_)));
        return Some(if done {
            Event::ArmFaultAfterAction(why)
        } else {
            Event::ArmFault(why)
        });
    }
    match phase {
        p if p.is_motion() => {
            let goal = awaiting.as_ref()?;
            (state.motion == MotionStatus::Settled && goal.reached(&state)).then(|| {
                *awaiting = None;
                Event::ArmSettled
            })
        }
        Phase::Act | Phase::Release => match tool.status() {
            Ok(ToolStatus::Done(_)) => Some(Event::ToolDone),
            Ok(ToolStatus::Failed(_, why)) => Some(Event::ToolFailed(why)),
            Ok(_) => None,
            Err(e) => Some(Event::ToolFailed(e.to_string())),
        },
        _ => None,
    }
}

/// The recording's side of an event: refusals, faults and stops on `/supervisor`, the rest of the
/// story on `/log`, and where the camera was at each capture on `/tf`.
fn record_event(r: &Recorder, ctx: &Context, event: &Event, (now, capture_at): (f64, f64)) {
    let (topic, level, text) = match event {
        Event::ArmSettled | Event::ToolDone => return,
        Event::ArmRejected(code, why) => (
            LogTopic::Supervisor,
            Level::Warning,
            format!("move refused: {code}: {why}"),
        ),
        Event::ArmFault(why) => (LogTopic::Supervisor, Level::Error, format!("arm: {why}")),
        Event::ArmFaultAfterAction(why) => (
            LogTopic::Supervisor,
            Level::Error,
            format!("arm: {why} (after the tool's action ended)"),
        ),
        Event::ToolFailed(why) => (LogTopic::Log, Level::Warning, format!("tool: {why}")),
        Event::CaptureFailed(why) => (LogTopic::Log, Level::Warning, format!("capture: {why}")),
        Event::StopRequested(why) => (LogTopic::Supervisor, Level::Warning, format!("stop: {why}")),
        Event::Halt(why) => (LogTopic::Supervisor, Level::Error, format!("halt: {why}")),
        Event::Localised {
            targets, flange, ..
        } => {
            let camera_to_base = ctx.planner.camera_to_base(flange);
            let eye_in_hand = matches!(ctx.planner.hand_eye, Mount::EyeInHand(_));
            r.transforms(capture_at, flange, camera_to_base.isometry(), eye_in_hand);
            (
                LogTopic::Log,
                Level::Info,
                format!("localised {} targets", targets.len()),
            )
        }
    };
    r.log(now, topic, level, text);
}

/// Each command on `/log`: a retry shows as the same command again.
fn record_command(r: &Recorder, cmd: &Command, now: f64) {
    let text = match cmd {
        Command::MoveJoints(q, _) => format!("move joints to {q:.4?}"),
        Command::MoveLinear(p, _) => {
            format!("move linear to {:.4?}", p.translation.vector.as_slice())
        }
        Command::Stop => "stop".into(),
        Command::ProtectiveStop => "protective stop".into(),
        Command::Capture(None) => "capture".into(),
        Command::Capture(Some(_)) => "capture (second look)".into(),
        Command::Tool(action) => format!("tool {action:?}"),
        Command::Record { .. } | Command::RecordSkipped(_) | Command::Finished => return,
    };
    r.log(now, LogTopic::Log, Level::Debug, text);
}

/// A target's story on `/targets`; a skip on `/supervisor` with its reason. The file is flushed
/// after each, so a pick is on disk before the next one starts.
fn record_attempt(
    r: &Recorder,
    now: f64,
    index: usize,
    a: &Attempt,
    covariance: Option<nalgebra::Matrix3<f64>>,
) {
    let outcome = match &a.outcome {
        Outcome::Picked => "picked".to_string(),
        Outcome::Missed(why) => format!("missed: {why}"),
        Outcome::Skipped(why) => format!("skipped: {why}"),
    };
    if let Outcome::Skipped(why) = &a.outcome {
        r.log(
            now,
            LogTopic::Supervisor,
            Level::Warning,
            format!("target {index} skipped: {why}"),
        );
    }
    r.attempt(AttemptRecord {
        t: now,
        index,
        estimate: a.measured.coords().into(),
        covariance,
        radius: a.radius,
        outcome,
        cycle_s: a.cycle_s,
    });
    r.flush();
}

fn record(
    target: &PlannedTarget,
    outcome: Outcome,
    started_s: f64,
    ended_s: f64,
    split: Split,
) -> Attempt {
    Attempt {
        measured: target.measured,
        radius: Some(target.radius),
        outcome,
        cycle_s: Some(ended_s - started_s),
        split,
        remeasured: target.remeasured.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::{Background, Inline};
    use drivers::arm::mock::MockArm;
    use drivers::camera::mock::MockStereoCamera;
    use drivers::camera::{CameraError, StereoCalibration, StereoCamera, StereoFrame};
    use drivers::effector::ToolAction;
    use drivers::effector::mock::MockEffector;
    use handeye::{Camera, Transform};
    use image::RgbImage;
    use nalgebra::Matrix3;
    use perception::Rectification;
    use std::sync::Arc;
    use std::time::{Duration, Instant};

    /// Returns one list of targets a capture, in turn, and nothing once they run out (all picked).
    struct Scripted(std::collections::VecDeque<Vec<Target3d>>);

    impl TargetFinder for Scripted {
        fn find(
            &mut self,
            _: &RectifiedPair<'_>,
            _: Crop,
            _: Option<&Expected>,
        ) -> Result<Vec<Target3d>, String> {
            Ok(self.0.pop_front().unwrap_or_default())
        }
        fn name(&self) -> String {
            "scripted".into()
        }
    }

    fn setup() -> (Context, ArmModel) {
        let cfg = Config::embedded();
        let model = ArmModel::default_700mm();
        let mount = Transform::from_isometry(cfg.camera.true_mount.isometry());
        let crop = *cfg.crop_config(Crop::Tomato).unwrap();
        let ctx = context(&cfg, &crop, &model, Mount::EyeInHand(mount), None).unwrap();
        (ctx, model)
    }

    /// What each capture sees of targets at these base-frame points: all of them from the scan pose,
    /// then each from its view, in the order the plan takes them.
    fn looks(ctx: &Context, model: &ArmModel, base_mm: &[[f64; 3]]) -> Vec<Vec<Target3d>> {
        let flange = model.forward_flange(&ctx.scan_joints);
        let scan = seen_from(ctx, &flange, base_mm);
        let (plan, _) = ctx.planner.plan(&scan, &flange, &ctx.scan_joints);
        let mut out = vec![scan];
        for t in plan {
            let view = t.view.expect("every target has a view");
            let at_view = view.pose * model.tool.inverse();
            out.push(seen_from(ctx, &at_view, &[base_mm[t.measurement]]));
        }
        out
    }

    /// Targets at these base-frame points, as the camera sees them with the flange at `flange`.
    fn seen_from(ctx: &Context, flange: &Isometry3<f64>, base_mm: &[[f64; 3]]) -> Vec<Target3d> {
        let to_camera = ctx.planner.camera_to_base(flange).inverse();
        base_mm
            .iter()
            .map(|&[x, y, z]| {
                let p: Point<Camera> = to_camera.apply(&Point::new(x * 1e-3, y * 1e-3, z * 1e-3));
                Target3d {
                    centre: p.point(),
                    radius: 0.035,
                    covariance: Matrix3::identity() * 1e-6,
                    confidence: 0.9,
                    method: "scripted",
                    flags: Vec::new(),
                    points: 100,
                    bbox: [0, 0, 1, 1],
                }
            })
            .collect()
    }

    fn camera(frames: usize) -> MockStereoCamera {
        let cal = StereoCalibration::zed2_hd();
        let mut cam = MockStereoCamera::new(cal.clone());
        let (w, h) = (cal.left.width, cal.left.height);
        for i in 0..frames {
            cam.push(StereoFrame {
                left: RgbImage::new(w, h),
                right: RgbImage::new(w, h),
                left_stamp_s: i as f64,
                right_stamp_s: i as f64,
                calibration_id: cal.id.clone(),
            });
        }
        cam
    }

    const ROW: [[f64; 3]; 3] = [
        [520.0, -100.0, 450.0],
        [540.0, 80.0, 520.0],
        [500.0, 0.0, 380.0],
    ];

    /// The runner's options in these tests: a 5 ms period on a simulated clock.
    fn options(capture_cost_s: Option<f64>) -> RunOptions {
        RunOptions {
            crop: Crop::Tomato,
            period_s: 0.005,
            capture_cost_s,
            limit_s: 600.0,
            interrupts: None,
            state_period_s: 0.008,
            arm_reads: ArmReads::Sample,
            recorder: None,
        }
    }

    fn runtime() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap()
    }

    fn harvest(
        arm: &mut MockArm,
        tool: &mut MockEffector,
        cam: &mut MockStereoCamera,
        looks: Vec<Vec<Target3d>>,
        ctx: &Context,
    ) -> RunOutcome {
        harvest_reading(arm, tool, cam, looks, ctx, ArmReads::Sample)
    }

    fn harvest_reading(
        arm: &mut MockArm,
        tool: &mut MockEffector,
        cam: &mut MockStereoCamera,
        looks: Vec<Vec<Target3d>>,
        ctx: &Context,
        arm_reads: ArmReads,
    ) -> RunOutcome {
        let clock = SimClock::new();
        let rt = runtime();
        rt.block_on(bring_up(arm, &clock, 0.005)).unwrap();
        let rect = Rectification::new(cam.calibration());
        let mut finder = Scripted(looks.into());
        let mut capture = Inline::new(cam, &mut finder, &rect, &clock);
        let hw = Hardware {
            arm,
            tool,
            capture: &mut capture,
        };
        let opts = RunOptions {
            arm_reads,
            ..options(Some(0.5))
        };
        rt.block_on(run(ctx, hw, &clock, &opts, &mut ())).unwrap()
    }

    fn outcomes(run: &RunOutcome) -> Vec<Outcome> {
        run.attempts.iter().map(|a| a.outcome.clone()).collect()
    }

    #[test]
    fn reachable_targets_are_all_picked_and_placed_on_mocks() {
        let (ctx, model) = setup();
        let mut arm = MockArm::new(model.clone());
        let mut tool = MockEffector::new();
        let mut cam = camera(4);
        let looks = looks(&ctx, &model, &ROW);
        let run = harvest(&mut arm, &mut tool, &mut cam, looks, &ctx);
        assert_eq!(run.ended, "done");
        assert_eq!(outcomes(&run), vec![Outcome::Picked; 3]);
        let grasp_release = [ToolAction::Grasp, ToolAction::Release];
        assert_eq!(tool.actions, grasp_release.repeat(3));
        // Home, scan; per target view, pre-approach, approach, retreat, place; park.
        assert_eq!(arm.moves.len(), 2 + 5 * 3 + 1);
        assert!(run.attempts.iter().all(|a| matches!(
            a.remeasured,
            Some(Remeasured::Fused { difference, .. }) if difference < 1e-9
        )));
        assert_eq!(arm.moves.last(), Some(&ctx.scan_joints));
        // Each measurement is recorded where the camera put it, in the base frame.
        let mut measured: Vec<[f64; 3]> = run
            .attempts
            .iter()
            .map(|a| (a.measured.coords() * 1e3).into())
            .collect();
        measured.sort_by(|a, b| a[2].total_cmp(&b[2]));
        let mut expected = ROW.to_vec();
        expected.sort_by(|a, b| a[2].total_cmp(&b[2]));
        for (m, e) in measured.iter().zip(&expected) {
            assert!((0..3).all(|k| (m[k] - e[k]).abs() < 1e-6), "{m:?} vs {e:?}");
        }
        // The mocks arrive and act at once, taking a control period at most now and then; each of
        // the four captures (the scan, a second look at each target) costs its budget.
        assert!((run.split.capture_s + run.split.perception_s - 4.0 * 0.5).abs() < 1e-9);
        assert!(
            run.split.motion_s + run.split.tool_s < 0.05,
            "{:?}",
            run.split
        );
        // Simulated time passes by the loop's waits (a heartbeat each) and the captures' budgets.
        let waits = (run.ended_at_s - 4.0 * 0.5) / 0.005;
        assert!(
            arm.heartbeats as f64 >= waits.floor(),
            "{} heartbeats over {waits} waits",
            arm.heartbeats
        );
    }

    /// A finder that holds its answer until the loop has let `hold_s` of simulated time pass (the
    /// loop goes on while perception runs), giving up after a few wall seconds if it never does.
    struct Slow {
        looks: Scripted,
        clock: SimClock,
        hold_s: f64,
    }

    impl TargetFinder for Slow {
        fn find(
            &mut self,
            pair: &RectifiedPair<'_>,
            crop: Crop,
            expected: Option<&Expected>,
        ) -> Result<Vec<Target3d>, String> {
            let (from, wall) = (self.clock.now(), Instant::now());
            while self.clock.now() < from + self.hold_s {
                if wall.elapsed() > Duration::from_secs(5) {
                    return Err("the loop stood still while perception ran".into());
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            self.looks.find(pair, crop, expected)
        }
        fn name(&self) -> String {
            "slow".into()
        }
    }

    /// Simulated time that also lets a millisecond of wall time pass a wait, so that a loop waiting
    /// on a job of the blocking pool runs at most five times faster than the job's wall clock.
    struct Paced(SimClock);

    impl Clock for Paced {
        fn now(&self) -> f64 {
            self.0.now()
        }
    }

    impl Pacing for Paced {
        async fn wait(&self, seconds: f64) {
            self.0.advance(seconds);
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    }

    fn background_harvest<S: StereoCamera + Send + 'static, F: TargetFinder + Send + 'static>(
        arm: &mut MockArm,
        cam: S,
        finder: F,
        clock: &SimClock,
        ctx: &Context,
    ) -> RunOutcome {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .unwrap();
        let clock = &Paced(clock.clone());
        rt.block_on(bring_up(arm, clock, 0.005)).unwrap();
        let rect = Arc::new(Rectification::new(cam.calibration()));
        let mut capture = Background::new(rt.handle().clone(), cam, finder, rect);
        let hw = Hardware {
            arm,
            tool: &mut MockEffector::new(),
            capture: &mut capture,
        };
        let run = rt.block_on(run(ctx, hw, clock, &options(None), &mut ()));
        drop(capture);
        rt.shutdown_background();
        run.unwrap()
    }

    #[test]
    fn the_loop_beats_and_polls_while_a_capture_runs_in_the_background() {
        let (ctx, model) = setup();
        let mut arm = MockArm::new(model.clone());
        let clock = SimClock::new();
        let finder = Slow {
            looks: Scripted(looks(&ctx, &model, &ROW).into()),
            clock: clock.clone(),
            hold_s: 0.2,
        };
        let run = background_harvest(&mut arm, camera(4), finder, &clock, &ctx);
        assert_eq!(run.ended, "done");
        assert_eq!(outcomes(&run), vec![Outcome::Picked; 3]);
        // Each capture held for 0.2 s of loop time, 40 periods, each with its heartbeat (the job
        // times perception on the wall clock, which the capture's books then share with it).
        let captures = run.split.capture_s + run.split.perception_s;
        assert!(captures >= 4.0 * 0.2, "{:?}", run.split);
        assert!(arm.heartbeats >= 4 * 40, "{} heartbeats", arm.heartbeats);
    }

    /// A camera whose driver hangs past its own timeout: it returns only when the test lets it go
    /// (or after half a minute, so that a runner that waits for it fails rather than hangs).
    struct Hung(StereoCalibration, std::sync::mpsc::Receiver<()>);

    impl StereoCamera for Hung {
        fn calibration(&self) -> &StereoCalibration {
            &self.0
        }
        fn next_pair(&mut self) -> Result<StereoFrame, CameraError> {
            let _ = self.1.recv_timeout(Duration::from_secs(30));
            Err(CameraError::Timeout(30.0))
        }
    }

    #[test]
    fn a_camera_hung_past_its_timeout_ends_in_a_protective_stop_without_waiting_for_it() {
        let (ctx, model) = setup();
        let mut arm = MockArm::new(model.clone());
        let clock = SimClock::new();
        let finder = Scripted(Default::default());
        let (release, hold) = std::sync::mpsc::channel();
        let hung = Hung(StereoCalibration::zed2_hd(), hold);
        let run = background_harvest(&mut arm, hung, finder, &clock, &ctx);
        // Still held: the run ended without the driver's answer.
        let still_hung = release.send(()).is_ok();
        assert!(
            run.ended.starts_with("safe stop: camera silent"),
            "{}",
            run.ended
        );
        assert!(still_hung, "the run waited for the hung driver");
        assert!(arm.state().unwrap().protective_stop);
    }

    /// Fails the recording as the first target's story ends (the disk filled up under it).
    struct DiskFills(Arc<std::sync::Mutex<Option<String>>>);

    impl Observer for DiskFills {
        fn attempt(&mut self, _: &Attempt) {
            *self.0.lock().unwrap() = Some("No space left on device".into());
        }
    }

    #[test]
    fn a_recording_that_fails_stops_the_run_safely_and_no_target_is_attempted_unrecorded() {
        let (ctx, model) = setup();
        let mut arm = MockArm::new(model.clone());
        let mut tool = MockEffector::new();
        let mut cam = camera(4);
        let clock = SimClock::new();
        let rt = runtime();
        rt.block_on(bring_up(&mut arm, &clock, 0.005)).unwrap();
        let rect = Rectification::new(cam.calibration());
        let mut finder = Scripted(looks(&ctx, &model, &ROW).into());
        let mut capture = Inline::new(&mut cam, &mut finder, &rect, &clock);
        let (recorder, failure) = Recorder::detached();
        let opts = RunOptions {
            recorder: Some(recorder),
            ..options(Some(0.5))
        };
        let hw = Hardware {
            arm: &mut arm,
            tool: &mut tool,
            capture: &mut capture,
        };
        let run = rt
            .block_on(run(&ctx, hw, &clock, &opts, &mut DiskFills(failure)))
            .unwrap();
        assert_eq!(
            run.ended,
            "stopped: recording failed: No space left on device"
        );
        assert_eq!(outcomes(&run)[0], Outcome::Picked);
        assert!(
            outcomes(&run)[1..]
                .iter()
                .all(|o| matches!(o, Outcome::Skipped(_))),
            "{:?}",
            outcomes(&run)
        );
        assert_eq!(tool.actions.len(), 2, "one grasp and its release only");
        assert_eq!(arm.moves.last(), Some(&ctx.scan_joints), "parked");
    }

    #[test]
    fn a_tool_that_takes_nothing_is_retried_then_missed_and_nothing_is_placed() {
        let (ctx, model) = setup();
        let mut arm = MockArm::new(model.clone());
        let mut tool = MockEffector::new();
        tool.script(Some("empty jaws"));
        tool.script(Some("empty jaws"));
        let mut cam = camera(2);
        let looks = looks(&ctx, &model, &ROW[..1]);
        let run = harvest(&mut arm, &mut tool, &mut cam, looks, &ctx);
        assert_eq!(outcomes(&run), vec![Outcome::Missed("empty jaws".into())]);
        assert_eq!(tool.actions, vec![ToolAction::Grasp, ToolAction::Grasp]);
    }

    #[test]
    fn an_estop_ends_the_run_in_a_safe_stop_and_nothing_moves_after_it() {
        let (ctx, model) = setup();
        let mut arm = MockArm::new(model.clone());
        // Home, scan, then the first view is where the button is pressed.
        arm.estop_at_move(3);
        let mut tool = MockEffector::new();
        let mut cam = camera(4);
        let looks = looks(&ctx, &model, &ROW);
        let run = harvest(&mut arm, &mut tool, &mut cam, looks, &ctx);
        assert_eq!(run.ended, "safe stop: e-stop");
        assert_eq!(arm.moves.len(), 3, "no move is accepted after the e-stop");
        assert!(tool.actions.is_empty());
        assert!(
            outcomes(&run)
                .iter()
                .all(|o| matches!(o, Outcome::Skipped(why) if why.contains("e-stop")))
        );
        assert!(
            arm.state().unwrap().estop,
            "the runner never clears the latch"
        );
        assert_eq!(
            run.notes,
            ["protective stop confirmed by a state sample (attempt 1)"]
        );
    }

    #[test]
    fn an_estop_seen_while_the_tool_acts_asks_the_tool_whether_it_had_finished() {
        let model = ArmModel::default_700mm();
        let mut arm = MockArm::new(model.clone());
        arm.estop_at_move(1);
        let limits = drivers::arm::MotionLimits {
            velocity: 1.0,
            acceleration: 2.0,
        };
        arm.move_joints(&model.home, limits).unwrap();
        let mut liveness = Liveness::new(0.008, 2.0, 0.0);
        let mut poll_in = |tool: &mut MockEffector, phase: &Phase| {
            poll(
                &mut arm,
                tool,
                phase,
                &mut None,
                &mut liveness,
                (ArmReads::Sample, None),
                0.001,
            )
        };
        // The grasp had ended before the stop: its result stands.
        let mut done = MockEffector::new();
        done.command(ToolAction::Grasp).unwrap();
        assert!(matches!(
            poll_in(&mut done, &Phase::Act),
            Some(Event::ArmFaultAfterAction(w)) if w == "e-stop"
        ));
        // Not acting, or the action not ended: a plain fault.
        assert!(matches!(
            poll_in(&mut done, &Phase::Retreat),
            Some(Event::ArmFault(w)) if w == "e-stop"
        ));
        let mut idle = MockEffector::new();
        assert!(matches!(
            poll_in(&mut idle, &Phase::Act),
            Some(Event::ArmFault(w)) if w == "e-stop"
        ));
    }

    #[test]
    fn a_controller_whose_state_stops_advancing_ends_in_a_protective_stop() {
        let (ctx, model) = setup();
        let mut arm = MockArm::new(model.clone());
        arm.freeze();
        let mut tool = MockEffector::new();
        let mut cam = camera(4);
        let looks = looks(&ctx, &model, &ROW);
        let run = harvest(&mut arm, &mut tool, &mut cam, looks, &ctx);
        assert!(
            run.ended.starts_with("safe stop: ") && run.ended.contains("stamp"),
            "{}",
            run.ended
        );
        assert!(
            tool.actions.is_empty(),
            "nothing was picked on a dead controller"
        );
        assert!(arm.state().unwrap().protective_stop);
    }

    #[test]
    fn reading_the_stream_a_lost_stream_is_asked_after_and_only_a_dead_controller_stops() {
        let (ctx, model) = setup();
        let on_stream = |arm: &mut MockArm| {
            let (mut tool, mut cam) = (MockEffector::new(), camera(4));
            let scripted = looks(&ctx, &model, &ROW);
            let run = harvest_reading(arm, &mut tool, &mut cam, scripted, &ctx, ArmReads::Stream);
            (run, tool)
        };
        let mut arm = MockArm::new(model.clone());
        arm.lose_stream();
        let (run, _) = on_stream(&mut arm);
        assert_eq!(run.ended, "done", "a controller that answers is alive");
        assert_eq!(outcomes(&run), vec![Outcome::Picked; 3]);

        let mut arm = MockArm::new(model.clone());
        arm.freeze();
        let (run, tool) = on_stream(&mut arm);
        assert!(run.ended.contains("stamp"), "{}", run.ended);
        assert!(tool.actions.is_empty());
    }

    #[test]
    fn a_camera_that_never_delivers_ends_in_a_safe_stop_after_its_retries() {
        let (ctx, model) = setup();
        let mut arm = MockArm::new(model.clone());
        let mut tool = MockEffector::new();
        let mut cam = camera(0);
        let run = harvest(&mut arm, &mut tool, &mut cam, Vec::new(), &ctx);
        assert!(
            run.ended.starts_with("safe stop: camera: "),
            "{}",
            run.ended
        );
        assert!(run.attempts.is_empty());
        assert_eq!(arm.moves.len(), 2, "home and scan only");
    }

    #[test]
    fn a_move_refused_by_a_stopped_controller_ends_the_run_and_others_skip_the_target() {
        let stopped = ArmError::Rejected {
            code: RejectCode::ProtectiveStop,
            detail: "watchdog".into(),
        };
        assert!(
            matches!(arm_error_event(stopped), Event::ArmFault(w) if w.contains("protective stop"))
        );
        let outside = ArmError::Rejected {
            code: RejectCode::OutsideWorkspace,
            detail: "x".into(),
        };
        assert!(matches!(
            arm_error_event(outside),
            Event::ArmRejected(RejectCode::OutsideWorkspace, _)
        ));
    }
}
