//! The picking sequence as an explicit state machine.
//!
//! [`step`] is pure: `(state, event, now) -> (state, commands)`. It never touches hardware or a clock;
//! the runner turns driver outputs into [`Event`]s, feeds them in with the time, and executes the
//! [`Command`]s. Every waiting phase has a deadline and a retry budget, so a silent arm or tool is noticed.
//!
//! scan -> capture (detect, localise) -> plan (convert to base, check reach, order) -> for each target:
//! [view -> re-measure ->] pre-approach -> approach -> grasp or cut -> retreat -> place -> release ->
//! next; then park. Where the run re-measures ([`crate::remeasure`]), the arm first goes to the
//! target's view (beside its pre-approach point, orbited about the target) and captures again; the fused
//! estimate replaces the scan's, or the target is skipped when the two disagree beyond the limit.
//! A target not seen again from its view is looked at from its other view, on the far side of the
//! target, where that is in reach; a view the arm refuses, or a target seen from neither, leaves the
//! scan's estimate to go for.
//! A rejected approach skips the target with its reason; a failed action is retried, then the target
//! counts as missed; a fault, an e-stop, or a failure while retreating or carrying goes to a safe stop.
//! An operator's stop request (SIGINT, SIGTERM) lets the current motion end, retreats along the
//! approach direction if the tool is at a target, and parks; a halt (a second SIGINT) is a safe stop at
//! once.

use crate::config::{ActionKind, RetryBudget};
use crate::planner::{AfterLook, PlannedTarget, Planner, SkippedTarget};
use crate::remeasure::{Expected, Remeasured};
use drivers::arm::{Joints, MotionLimits, RejectCode};
use drivers::effector::ToolAction;
use nalgebra::Isometry3;
use perception::Target3d;

/// Where the sequence is.
#[derive(Clone, Debug, PartialEq)]
pub enum Phase {
    Start,
    MoveToScan,
    Capture,
    /// To the target's view, to look at it again.
    View,
    /// The capture from the view.
    Remeasure,
    PreApproach,
    Approach,
    Act,
    Retreat,
    Place,
    Release,
    Park,
    Done,
    SafeStop(String),
}

impl Phase {
    /// A phase that waits for the arm to settle from a move.
    pub fn is_motion(&self) -> bool {
        matches!(
            self,
            Phase::MoveToScan
                | Phase::View
                | Phase::PreApproach
                | Phase::Approach
                | Phase::Retreat
                | Phase::Place
                | Phase::Park
        )
    }
}

/// What happened to one target.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    Picked,
    Missed(String),
    Skipped(String),
}

/// What the runner observed.
#[derive(Clone, Debug)]
pub enum Event {
    /// The arm reports settled at the commanded target.
    ArmSettled,
    /// The controller refused the last move.
    ArmRejected(RejectCode, String),
    /// Fault, e-stop or lost link.
    ArmFault(String),
    /// A fault seen while the tool acted, after the tool had finished the action: the action's
    /// result stands (the fruit is in the jaws, the stalk cut), then the safe stop.
    ArmFaultAfterAction(String),
    ToolDone,
    ToolFailed(String),
    /// A capture was localised; `flange` and `joints` are the arm's at capture time.
    Localised {
        targets: Vec<Target3d>,
        flange: Isometry3<f64>,
        joints: Joints,
    },
    CaptureFailed(String),
    /// An operator asks the run to end: finish the current motion, retreat, park.
    StopRequested(String),
    /// An operator asks the run to end now: protective stop where the arm is.
    Halt(String),
}

/// What the runner must do.
#[derive(Clone, Debug)]
pub enum Command {
    MoveJoints(Joints, MotionLimits),
    MoveLinear(Isometry3<f64>, MotionLimits),
    Stop,
    ProtectiveStop,
    /// Take a pair and localise; a second look says where it expects its target.
    Capture(Option<Expected>),
    Tool(ToolAction),
    /// A target's story is over.
    Record {
        target: Box<PlannedTarget>,
        outcome: Outcome,
        started_s: f64,
        ended_s: f64,
    },
    /// A measurement was not attempted.
    RecordSkipped(SkippedTarget),
    Finished,
}

/// Everything [`step`] needs besides the state: fixed for a run.
#[derive(Clone, Debug)]
pub struct Context {
    pub planner: Planner,
    pub scan_joints: Joints,
    pub place_joints: Joints,
    pub action: ActionKind,
    pub place: bool,
    pub joint_motion: MotionLimits,
    pub linear_motion: MotionLimits,
    pub approach_motion: MotionLimits,
    pub move_timeout_s: f64,
    pub tool_timeout_s: f64,
    pub capture_timeout_s: f64,
    pub retries: RetryBudget,
}

/// The sequence's state.
#[derive(Clone, Debug)]
pub struct State {
    pub phase: Phase,
    /// When the current phase times out.
    pub deadline_s: f64,
    /// Retries used in the current phase.
    pub retries: u32,
    pub plan: Vec<PlannedTarget>,
    pub current: usize,
    pub target_started_s: f64,
    /// The current target's outcome once known (the action's result), recorded at the end.
    pub outcome: Option<Outcome>,
    /// Why an operator asked the run to end, once asked.
    pub stop_requested: Option<String>,
}

impl State {
    pub fn new() -> Self {
        Self {
            phase: Phase::Start,
            deadline_s: f64::INFINITY,
            retries: 0,
            plan: Vec::new(),
            current: 0,
            target_started_s: 0.0,
            outcome: None,
            stop_requested: None,
        }
    }

    pub fn is_finished(&self) -> bool {
        matches!(self.phase, Phase::Done | Phase::SafeStop(_))
    }
}

impl Default for State {
    fn default() -> Self {
        Self::new()
    }
}

impl Context {
    fn tool_action(&self) -> ToolAction {
        match self.action {
            ActionKind::Grasp => ToolAction::Grasp,
            ActionKind::Cut => ToolAction::Cut,
        }
    }

    /// The command that starts (or retries) a phase, and the phase's timeout.
    fn phase_command(&self, s: &State) -> Option<(Command, f64)> {
        let target = s.plan.get(s.current);
        let mv = self.move_timeout_s;
        Some(match (&s.phase, target) {
            (Phase::MoveToScan | Phase::Park, _) => {
                (Command::MoveJoints(self.scan_joints, self.joint_motion), mv)
            }
            (Phase::Capture, _) => (Command::Capture(None), self.capture_timeout_s),
            (Phase::Remeasure, Some(t)) => {
                let expected = t.view.map(|v| Expected {
                    centre: v.expected,
                    radius: t.radius,
                });
                (Command::Capture(expected), self.capture_timeout_s)
            }
            (Phase::View, Some(PlannedTarget { view: Some(v), .. })) => {
                (Command::MoveJoints(v.q, self.joint_motion), mv)
            }
            (Phase::PreApproach, Some(t)) => (Command::MoveJoints(t.q_pre, self.joint_motion), mv),
            (Phase::Approach, Some(t)) => {
                (Command::MoveLinear(t.target_pose, self.approach_motion), mv)
            }
            (Phase::Act, Some(_)) => (Command::Tool(self.tool_action()), self.tool_timeout_s),
            (Phase::Retreat, Some(t)) => (Command::MoveLinear(t.pre_pose, self.linear_motion), mv),
            (Phase::Place, _) => (
                Command::MoveJoints(self.place_joints, self.joint_motion),
                mv,
            ),
            (Phase::Release, _) => (Command::Tool(ToolAction::Release), self.tool_timeout_s),
            _ => return None,
        })
    }

    fn budget(&self, phase: &Phase) -> u32 {
        match phase {
            Phase::Capture | Phase::Remeasure => self.retries.capture,
            Phase::Act | Phase::Release => self.retries.tool,
            _ => self.retries.motion,
        }
    }
}

/// Enters `phase`: resets its deadline and retries and emits its command. Once a stop is requested
/// nothing new begins: a capture, an approach, a target or a carry becomes the park, and an action at
/// the target becomes the retreat.
fn enter(ctx: &Context, mut s: State, phase: Phase, now: f64, cmds: &mut Vec<Command>) -> State {
    let phase = match (s.stop_requested.clone(), phase) {
        (
            Some(why),
            Phase::Capture
            | Phase::View
            | Phase::Remeasure
            | Phase::PreApproach
            | Phase::Approach
            | Phase::Place,
        ) => {
            return stop_and_park(ctx, s, &why, now, cmds);
        }
        (Some(why), Phase::Act) => {
            s.outcome = Some(Outcome::Skipped(format!("stopped: {why}")));
            Phase::Retreat
        }
        (_, phase) => phase,
    };
    s.phase = phase;
    s.retries = 0;
    match ctx.phase_command(&s) {
        Some((cmd, timeout)) => {
            s.deadline_s = now + timeout;
            cmds.push(cmd);
        }
        None => s.deadline_s = f64::INFINITY,
    }
    if s.phase == Phase::Done {
        cmds.push(Command::Finished);
    }
    s
}

/// Records the current target and moves on to the next one (or parks).
fn finish_target(
    ctx: &Context,
    mut s: State,
    outcome: Outcome,
    now: f64,
    cmds: &mut Vec<Command>,
) -> State {
    if let Some(t) = s.plan.get(s.current) {
        cmds.push(Command::Record {
            target: Box::new(t.clone()),
            outcome,
            started_s: s.target_started_s,
            ended_s: now,
        });
    }
    s.outcome = None;
    s.current += 1;
    next_target(ctx, s, now, cmds)
}

fn next_target(ctx: &Context, mut s: State, now: f64, cmds: &mut Vec<Command>) -> State {
    if let Some(t) = s.plan.get(s.current) {
        let first = if t.view.is_some() {
            Phase::View
        } else {
            Phase::PreApproach
        };
        s.target_started_s = now;
        enter(ctx, s, first, now, cmds)
    } else {
        enter(ctx, s, Phase::Park, now, cmds)
    }
}

/// Records every target not yet done as skipped for `why` (the current one keeps a pick it made).
fn close_books(mut s: State, why: &str, now: f64, cmds: &mut Vec<Command>) -> State {
    let first = s.current;
    for (k, t) in s.plan.iter().enumerate().skip(first) {
        let outcome = match (&s.outcome, k == first) {
            (Some(Outcome::Picked), true) => Outcome::Picked,
            _ => Outcome::Skipped(why.to_string()),
        };
        cmds.push(Command::Record {
            target: Box::new(t.clone()),
            outcome,
            started_s: if k == first { s.target_started_s } else { now },
            ended_s: now,
        });
    }
    s.current = s.plan.len();
    s.outcome = None;
    s
}

/// Closes the books and parks.
fn stop_and_park(ctx: &Context, s: State, why: &str, now: f64, cmds: &mut Vec<Command>) -> State {
    let s = close_books(s, &format!("stopped: {why}"), now, cmds);
    enter(ctx, s, Phase::Park, now, cmds)
}

/// Halts the arm and closes the books on every target not yet done.
fn safe_stop(s: State, why: String, now: f64, cmds: &mut Vec<Command>) -> State {
    cmds.push(Command::ProtectiveStop);
    let mut s = close_books(s, &format!("safe stop: {why}"), now, cmds);
    s.phase = Phase::SafeStop(why);
    s.deadline_s = f64::INFINITY;
    cmds.push(Command::Finished);
    s
}

/// Advances the sequence by one event (or none: a tick that only checks the deadline).
pub fn step(ctx: &Context, s: State, event: Option<Event>, now: f64) -> (State, Vec<Command>) {
    let mut cmds = Vec::new();
    if s.is_finished() {
        return (s, cmds);
    }
    if let Some(Event::ArmFault(why) | Event::Halt(why)) = &event {
        let s = safe_stop(s, why.clone(), now, &mut cmds);
        return (s, cmds);
    }
    if let Some(Event::ArmFaultAfterAction(why)) = &event {
        let mut s = s;
        if s.phase == Phase::Act {
            s.outcome = Some(Outcome::Picked);
        }
        let s = safe_stop(s, why.clone(), now, &mut cmds);
        return (s, cmds);
    }
    if let Some(Event::StopRequested(why)) = event {
        let mut s = s;
        if s.stop_requested.is_none() {
            s.stop_requested = Some(why.clone());
        }
        let s = match s.phase {
            // Nothing has moved yet.
            Phase::Start => {
                s.phase = Phase::Done;
                cmds.push(Command::Finished);
                s
            }
            // Nothing is moving: park at once.
            Phase::Capture | Phase::Remeasure => stop_and_park(ctx, s, &why, now, &mut cmds),
            // The current motion or action ends first; `enter` begins nothing new after it.
            _ => s,
        };
        return (s, cmds);
    }
    let Some(event) = event else {
        let s = match s.phase {
            Phase::Start => enter(ctx, s, Phase::MoveToScan, now, &mut cmds),
            _ if now > s.deadline_s => on_timeout(ctx, s, now, &mut cmds),
            _ => s,
        };
        return (s, cmds);
    };
    let s = match (s.phase.clone(), event) {
        (Phase::MoveToScan, Event::ArmSettled) => enter(ctx, s, Phase::Capture, now, &mut cmds),
        (
            Phase::Capture,
            Event::Localised {
                targets,
                flange,
                joints,
            },
        ) => {
            let (plan, skipped) = ctx.planner.plan(&targets, &flange, &joints);
            cmds.extend(skipped.into_iter().map(Command::RecordSkipped));
            if plan.is_empty() && targets.is_empty() {
                retry_or(ctx, s, now, &mut cmds, |ctx, s, now, cmds| {
                    enter(ctx, s, Phase::Park, now, cmds)
                })
            } else {
                let mut s = s;
                s.plan = plan;
                s.current = 0;
                next_target(ctx, s, now, &mut cmds)
            }
        }
        (Phase::Capture, Event::CaptureFailed(why)) => {
            retry_or(ctx, s, now, &mut cmds, move |_, s, now, cmds| {
                safe_stop(s, format!("camera: {why}"), now, cmds)
            })
        }
        (Phase::View, Event::ArmSettled) => enter(ctx, s, Phase::Remeasure, now, &mut cmds),
        (Phase::View, Event::ArmRejected(code, why)) => {
            // Nothing moved: go for the scan's estimate.
            let mut s = s;
            if let Some(t) = s.plan.get_mut(s.current) {
                t.remeasured = Some(Remeasured::Unavailable(format!(
                    "view rejected: {code}: {why}"
                )));
            }
            enter(ctx, s, Phase::PreApproach, now, &mut cmds)
        }
        (
            Phase::Remeasure,
            Event::Localised {
                targets,
                flange,
                joints,
            },
        ) => {
            let mut s = s;
            let Some(t) = s.plan.get(s.current) else {
                return (s, cmds);
            };
            let (t, next) = ctx.planner.remeasure(t, &targets, &flange, &joints);
            s.plan[s.current] = t;
            match next {
                AfterLook::Skip(why) => {
                    finish_target(ctx, s, Outcome::Skipped(why), now, &mut cmds)
                }
                AfterLook::LookAgain => enter(ctx, s, Phase::View, now, &mut cmds),
                AfterLook::Approach => enter(ctx, s, Phase::PreApproach, now, &mut cmds),
            }
        }
        (Phase::Remeasure, Event::CaptureFailed(why)) => {
            retry_or(ctx, s, now, &mut cmds, move |_, s, now, cmds| {
                safe_stop(s, format!("camera: {why}"), now, cmds)
            })
        }
        (Phase::PreApproach, Event::ArmSettled) => enter(ctx, s, Phase::Approach, now, &mut cmds),
        (Phase::PreApproach, Event::ArmRejected(code, why)) => {
            // Nothing moved: skip straight to the next target.
            finish_target(
                ctx,
                s,
                Outcome::Skipped(format!("pre-approach rejected: {code}: {why}")),
                now,
                &mut cmds,
            )
        }
        (Phase::Approach, Event::ArmSettled) => enter(ctx, s, Phase::Act, now, &mut cmds),
        (Phase::Approach, Event::ArmRejected(code, why)) => {
            let mut s = s;
            s.outcome = Some(Outcome::Skipped(format!(
                "approach rejected: {code}: {why}"
            )));
            enter(ctx, s, Phase::Retreat, now, &mut cmds)
        }
        (Phase::Act, Event::ToolDone) => {
            let mut s = s;
            s.outcome = Some(Outcome::Picked);
            enter(ctx, s, Phase::Retreat, now, &mut cmds)
        }
        (Phase::Act, Event::ToolFailed(why)) => {
            retry_or(ctx, s, now, &mut cmds, move |ctx, mut s, now, cmds| {
                s.outcome = Some(Outcome::Missed(why));
                enter(ctx, s, Phase::Retreat, now, cmds)
            })
        }
        (Phase::Retreat, Event::ArmSettled) => {
            let carrying = s.outcome == Some(Outcome::Picked) && ctx.place;
            if carrying {
                enter(ctx, s, Phase::Place, now, &mut cmds)
            } else {
                let outcome = s
                    .outcome
                    .clone()
                    .unwrap_or(Outcome::Missed("no action result".into()));
                finish_target(ctx, s, outcome, now, &mut cmds)
            }
        }
        (Phase::Place, Event::ArmSettled) => enter(ctx, s, Phase::Release, now, &mut cmds),
        (Phase::Release, Event::ToolDone) => finish_target(ctx, s, Outcome::Picked, now, &mut cmds),
        (Phase::Release, Event::ToolFailed(why)) => {
            retry_or(ctx, s, now, &mut cmds, move |_, s, now, cmds| {
                safe_stop(s, format!("release failed: {why}"), now, cmds)
            })
        }
        (Phase::Park, Event::ArmSettled) => enter(ctx, s, Phase::Done, now, &mut cmds),
        (
            Phase::MoveToScan | Phase::Retreat | Phase::Place | Phase::Park,
            Event::ArmRejected(code, why),
        ) => safe_stop(s, format!("move rejected: {code}: {why}"), now, &mut cmds),
        // Anything else is stale or out of place (a late settle after a retry, say): ignore it.
        (_, _) => s,
    };
    (s, cmds)
}

type Fallback = dyn FnOnce(&Context, State, f64, &mut Vec<Command>) -> State;

/// Re-issues the phase's command if its budget allows, otherwise falls back.
fn retry_or(
    ctx: &Context,
    mut s: State,
    now: f64,
    cmds: &mut Vec<Command>,
    fallback: impl FnOnce(&Context, State, f64, &mut Vec<Command>) -> State,
) -> State {
    if s.retries < ctx.budget(&s.phase)
        && let Some((cmd, timeout)) = ctx.phase_command(&s)
    {
        s.retries += 1;
        s.deadline_s = now + timeout;
        if matches!(cmd, Command::MoveJoints(..) | Command::MoveLinear(..)) {
            cmds.push(Command::Stop);
        }
        cmds.push(cmd);
        return s;
    }
    fallback(ctx, s, now, cmds)
}

fn on_timeout(ctx: &Context, s: State, now: f64, cmds: &mut Vec<Command>) -> State {
    let phase = s.phase.clone();
    let fallback: Box<Fallback> = match phase {
        Phase::View | Phase::PreApproach | Phase::Approach => {
            Box::new(move |ctx, mut s, now, cmds| {
                s.outcome = Some(Outcome::Skipped(format!("timeout in {phase:?}")));
                enter(ctx, s, Phase::Retreat, now, cmds)
            })
        }
        Phase::Act => Box::new(|ctx, mut s, now, cmds| {
            s.outcome = Some(Outcome::Missed("tool timeout".into()));
            enter(ctx, s, Phase::Retreat, now, cmds)
        }),
        other => Box::new(move |_, s, now, cmds| {
            safe_stop(s, format!("timeout in {other:?}"), now, cmds)
        }),
    };
    retry_or(ctx, s, now, cmds, fallback)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Order;
    use crate::planner::test_measurement;
    use drivers::arm::ArmModel;
    use handeye::Mount;
    use handeye::Transform;
    use nalgebra::Vector3;

    fn ctx(place: bool) -> Context {
        let model = ArmModel::default_700mm();
        let planner = Planner {
            model: model.clone(),
            hand_eye: Mount::EyeToHand(Transform::identity()),
            standoff: 0.08,
            approach: Vector3::x(),
            order: Order::TopDown,
            supervisor: None,
            remeasure: None,
        };
        let scan = planner.tool_pose_at(&Vector3::new(0.3, 0.0, 0.56));
        let scan_joints = model.inverse(&scan, &model.home).unwrap();
        let limits = MotionLimits {
            velocity: 1.0,
            acceleration: 1.0,
        };
        Context {
            planner,
            scan_joints,
            place_joints: model.home,
            action: ActionKind::Grasp,
            place,
            joint_motion: limits,
            linear_motion: limits,
            approach_motion: limits,
            move_timeout_s: 5.0,
            tool_timeout_s: 2.0,
            capture_timeout_s: 2.0,
            retries: RetryBudget {
                motion: 1,
                tool: 1,
                capture: 1,
            },
        }
    }

    fn localised(ctx: &Context, points: &[[f64; 3]]) -> Event {
        Event::Localised {
            targets: points.iter().copied().map(test_measurement).collect(),
            flange: Isometry3::identity(),
            joints: ctx.scan_joints,
        }
    }

    /// Feeds events one by one, returning the final state and every command.
    fn run(ctx: &Context, events: Vec<(Option<Event>, f64)>) -> (State, Vec<Command>) {
        let mut s = State::new();
        let mut all = Vec::new();
        for (e, t) in events {
            let (n, c) = step(ctx, s, e, t);
            s = n;
            all.extend(c);
        }
        (s, all)
    }

    fn outcomes(cmds: &[Command]) -> Vec<Outcome> {
        cmds.iter()
            .filter_map(|c| match c {
                Command::Record { outcome, .. } => Some(outcome.clone()),
                _ => None,
            })
            .collect()
    }

    fn at_scan(ctx: &Context, points: &[[f64; 3]]) -> Vec<(Option<Event>, f64)> {
        vec![
            (None, 0.0),
            (Some(Event::ArmSettled), 1.0),
            (Some(localised(ctx, points)), 1.5),
        ]
    }

    #[test]
    fn a_pick_goes_through_every_phase_in_order() {
        let c = ctx(true);
        let mut s = State::new();
        let mut phases = vec![];
        let script = [
            None,
            Some(Event::ArmSettled),
            Some(localised(&c, &[[0.55, 0.0, 0.4]])),
            Some(Event::ArmSettled),
            Some(Event::ArmSettled),
            Some(Event::ToolDone),
            Some(Event::ArmSettled),
            Some(Event::ArmSettled),
            Some(Event::ToolDone),
            Some(Event::ArmSettled),
        ];
        let mut cmds = vec![];
        for (i, e) in script.into_iter().enumerate() {
            let (n, c2) = step(&c, s, e, i as f64);
            s = n;
            phases.push(s.phase.clone());
            cmds.extend(c2);
        }
        use Phase::*;
        assert_eq!(
            phases,
            [
                MoveToScan,
                Capture,
                PreApproach,
                Approach,
                Act,
                Retreat,
                Place,
                Release,
                Park,
                Done
            ]
        );
        assert_eq!(outcomes(&cmds), [Outcome::Picked]);
        assert!(matches!(cmds.last(), Some(Command::Finished)));
        // The approach is a straight move to the measured point itself.
        let approach = cmds.iter().find_map(|c| match c {
            Command::MoveLinear(p, _) => Some(*p),
            _ => None,
        });
        assert!(
            (approach.unwrap().translation.vector - Vector3::new(0.55, 0.0, 0.4)).norm() < 1e-12
        );
    }

    #[test]
    fn a_cut_without_place_goes_to_the_next_target_after_retreat() {
        let c = ctx(false);
        let mut ev = at_scan(&c, &[[0.55, 0.0, 0.5], [0.55, 0.1, 0.4]]);
        for (e, t) in [
            (Event::ArmSettled, 2.0),
            (Event::ArmSettled, 3.0),
            (Event::ToolDone, 4.0),
            (Event::ArmSettled, 5.0),
        ] {
            ev.push((Some(e), t));
        }
        let (s, cmds) = run(&c, ev);
        assert_eq!(s.phase, Phase::PreApproach);
        assert_eq!(s.current, 1);
        assert_eq!(outcomes(&cmds), [Outcome::Picked]);
    }

    #[test]
    fn a_move_timeout_is_retried_once_then_the_target_is_skipped() {
        let c = ctx(true);
        let mut ev = at_scan(&c, &[[0.55, 0.0, 0.4]]);
        // Pre-approach started at 1.5 with a 5 s timeout.
        ev.push((None, 6.0));
        ev.push((None, 6.6));
        let (s, cmds) = run(&c, ev.clone());
        assert_eq!(s.phase, Phase::PreApproach);
        assert_eq!(s.retries, 1);
        let stops = cmds.iter().filter(|c| matches!(c, Command::Stop)).count();
        assert_eq!(stops, 1, "a retried move is preceded by a stop");
        ev.push((None, 12.0));
        ev.push((Some(Event::ArmSettled), 13.0));
        let (s, cmds) = run(&c, ev);
        assert_eq!(s.phase, Phase::Park);
        assert!(matches!(&outcomes(&cmds)[..], [Outcome::Skipped(w)] if w.contains("timeout")));
    }

    #[test]
    fn a_failed_grasp_is_retried_then_missed_and_nothing_is_placed() {
        let c = ctx(true);
        let mut ev = at_scan(&c, &[[0.55, 0.0, 0.4]]);
        ev.push((Some(Event::ArmSettled), 2.0));
        ev.push((Some(Event::ArmSettled), 3.0));
        ev.push((Some(Event::ToolFailed("empty".into())), 4.0));
        let (s, cmds) = run(&c, ev.clone());
        assert_eq!(s.phase, Phase::Act);
        let grasps = cmds
            .iter()
            .filter(|c| matches!(c, Command::Tool(ToolAction::Grasp)))
            .count();
        assert_eq!(grasps, 2);
        ev.push((Some(Event::ToolFailed("empty".into())), 5.0));
        ev.push((Some(Event::ArmSettled), 6.0));
        let (s, cmds) = run(&c, ev);
        assert_eq!(s.phase, Phase::Park);
        assert_eq!(outcomes(&cmds), [Outcome::Missed("empty".into())]);
    }

    #[test]
    fn a_rejected_approach_skips_the_target_with_the_code() {
        let c = ctx(true);
        let mut ev = at_scan(&c, &[[0.55, 0.0, 0.4], [0.55, 0.1, 0.3]]);
        ev.push((
            Some(Event::ArmRejected(RejectCode::OutsideWorkspace, "x".into())),
            2.0,
        ));
        let (s, cmds) = run(&c, ev);
        assert_eq!(s.phase, Phase::PreApproach);
        assert_eq!(s.current, 1);
        assert!(
            matches!(&outcomes(&cmds)[..], [Outcome::Skipped(w)] if w.contains("outside workspace"))
        );
    }

    /// The phases a script of events goes through, and every command.
    fn phases(c: &Context, script: Vec<Option<Event>>) -> (Vec<Phase>, Vec<Command>) {
        let mut s = State::new();
        let (mut phases, mut cmds) = (vec![], vec![]);
        for (i, e) in script.into_iter().enumerate() {
            let (n, c2) = step(c, s, e, i as f64);
            s = n;
            phases.push(s.phase.clone());
            cmds.extend(c2);
        }
        (phases, cmds)
    }

    #[test]
    fn a_stop_request_at_the_target_ends_the_approach_then_retreats_and_parks() {
        let c = ctx(true);
        let two = [[0.55, 0.0, 0.4], [0.55, 0.1, 0.3]];
        let stop = || Some(Event::StopRequested("SIGINT".into()));
        let script = vec![
            None,
            Some(Event::ArmSettled),
            Some(localised(&c, &two)),
            Some(Event::ArmSettled),
            stop(),
            Some(Event::ArmSettled),
            Some(Event::ArmSettled),
            Some(Event::ArmSettled),
        ];
        let (ph, cmds) = phases(&c, script);
        use Phase::*;
        // The approach in progress ends; no grasp, the retreat along the approach line, the park.
        assert_eq!(
            ph,
            [
                MoveToScan,
                Capture,
                PreApproach,
                Approach,
                Approach,
                Retreat,
                Park,
                Done
            ]
        );
        assert!(!cmds.iter().any(|c| matches!(c, Command::Tool(_))));
        let retreat = cmds
            .iter()
            .filter_map(|c| match c {
                Command::MoveLinear(p, _) => Some(*p),
                _ => None,
            })
            .nth(1)
            .unwrap();
        assert!((retreat.translation.vector - Vector3::new(0.47, 0.0, 0.4)).norm() < 1e-12);
        let o = outcomes(&cmds);
        assert_eq!(o.len(), 2);
        assert!(
            o.iter()
                .all(|o| matches!(o, Outcome::Skipped(w) if w == "stopped: SIGINT"))
        );
        assert!(!cmds.iter().any(|c| matches!(c, Command::ProtectiveStop)));
    }

    #[test]
    fn a_stop_request_while_carrying_keeps_the_pick_and_parks_without_placing() {
        let c = ctx(true);
        let script = vec![
            None,
            Some(Event::ArmSettled),
            Some(localised(&c, &[[0.55, 0.0, 0.4]])),
            Some(Event::ArmSettled),
            Some(Event::ArmSettled),
            Some(Event::ToolDone),
            Some(Event::StopRequested("SIGTERM".into())),
            Some(Event::ArmSettled),
            Some(Event::ArmSettled),
        ];
        let (ph, cmds) = phases(&c, script);
        use Phase::*;
        assert_eq!(
            ph,
            [
                MoveToScan,
                Capture,
                PreApproach,
                Approach,
                Act,
                Retreat,
                Retreat,
                Park,
                Done
            ]
        );
        assert_eq!(outcomes(&cmds), [Outcome::Picked]);
    }

    #[test]
    fn a_halt_is_a_protective_stop_at_once() {
        let c = ctx(true);
        let mut ev = at_scan(&c, &[[0.55, 0.0, 0.4]]);
        ev.push((Some(Event::StopRequested("SIGINT".into())), 1.8));
        ev.push((Some(Event::Halt("second SIGINT".into())), 1.9));
        let (s, cmds) = run(&c, ev);
        assert!(matches!(s.phase, Phase::SafeStop(ref w) if w == "second SIGINT"));
        assert!(matches!(
            cmds.iter().rev().nth(2),
            Some(Command::ProtectiveStop)
        ));
    }

    #[test]
    fn a_fault_stops_safely_and_closes_every_open_target() {
        let c = ctx(true);
        let mut ev = at_scan(&c, &[[0.55, 0.0, 0.4], [0.55, 0.1, 0.3]]);
        ev.push((Some(Event::ArmSettled), 2.0));
        ev.push((Some(Event::ArmFault("overcurrent J2".into())), 2.5));
        let (s, cmds) = run(&c, ev.clone());
        assert!(matches!(s.phase, Phase::SafeStop(ref w) if w.contains("overcurrent")));
        assert!(cmds.iter().any(|c| matches!(c, Command::ProtectiveStop)));
        assert_eq!(outcomes(&cmds).len(), 2);
        // Once stopped, nothing more happens.
        let (s2, more) = step(&c, s, Some(Event::ArmSettled), 3.0);
        assert!(more.is_empty() && s2.is_finished());
    }

    #[test]
    fn a_fault_after_the_tool_has_acted_keeps_the_pick_and_a_fault_before_it_does_not() {
        let c = ctx(true);
        let mut ev = at_scan(&c, &[[0.55, 0.0, 0.4], [0.55, 0.1, 0.3]]);
        ev.push((Some(Event::ArmSettled), 2.0));
        ev.push((Some(Event::ArmSettled), 2.5));
        let (s, _) = run(&c, ev.clone());
        assert_eq!(s.phase, Phase::Act);
        let (s, cmds) = step(
            &c,
            s,
            Some(Event::ArmFaultAfterAction("e-stop".into())),
            3.0,
        );
        assert!(matches!(s.phase, Phase::SafeStop(ref w) if w == "e-stop"));
        assert!(matches!(cmds[0], Command::ProtectiveStop));
        assert!(
            !cmds
                .iter()
                .any(|c| matches!(c, Command::MoveLinear(..) | Command::MoveJoints(..))),
            "nothing moves after the fault"
        );
        assert_eq!(
            outcomes(&cmds),
            [
                Outcome::Picked,
                Outcome::Skipped("safe stop: e-stop".into())
            ]
        );
        // The same fault before the tool finished: nothing was taken.
        let (s, _) = run(&c, ev);
        let (_, cmds) = step(&c, s, Some(Event::ArmFault("e-stop".into())), 3.0);
        assert_eq!(
            outcomes(&cmds),
            [
                Outcome::Skipped("safe stop: e-stop".into()),
                Outcome::Skipped("safe stop: e-stop".into())
            ]
        );
    }

    #[test]
    fn a_camera_that_keeps_failing_ends_in_a_safe_stop_after_its_retries() {
        let c = ctx(true);
        let ev = vec![
            (None, 0.0),
            (Some(Event::ArmSettled), 1.0),
            (Some(Event::CaptureFailed("timeout".into())), 1.5),
            (Some(Event::CaptureFailed("timeout".into())), 2.0),
        ];
        let (s, cmds) = run(&c, ev);
        assert!(matches!(s.phase, Phase::SafeStop(ref w) if w.contains("camera")));
        assert_eq!(
            cmds.iter()
                .filter(|c| matches!(c, Command::Capture(_)))
                .count(),
            2
        );
    }

    #[test]
    fn nothing_found_after_rescans_parks() {
        let c = ctx(true);
        let ev = vec![
            (None, 0.0),
            (Some(Event::ArmSettled), 1.0),
            (Some(localised(&c, &[])), 1.5),
            (Some(localised(&c, &[])), 2.0),
            (Some(Event::ArmSettled), 3.0),
        ];
        let (s, _) = run(&c, ev);
        assert_eq!(s.phase, Phase::Done);
    }

    /// A context that re-measures: the camera 100 mm below and behind the flange, looking along the tool.
    fn remeasuring() -> Context {
        let mut c = ctx(true);
        let mount = Isometry3::translation(0.0, 0.1, -0.1);
        c.planner.hand_eye = Mount::EyeInHand(Transform::from_isometry(mount));
        c.planner.remeasure = Some(crate::remeasure::Policy {
            skip_beyond: 0.005,
            pose_sigma: 0.0005,
            view_turn: 20f64.to_radians(),
        });
        c
    }

    /// What the camera measures of base-frame points with the flange at `flange`.
    fn seen(c: &Context, flange: Isometry3<f64>, joints: Joints, base: &[[f64; 3]]) -> Event {
        let to_camera = c.planner.camera_to_base(&flange).inverse();
        let targets = base
            .iter()
            .map(|&[x, y, z]| {
                let p = to_camera.apply(&handeye::Point::new(x, y, z));
                test_measurement(p.coords().into())
            })
            .collect();
        Event::Localised {
            targets,
            flange,
            joints,
        }
    }

    /// Steps from the start to the current target's re-measure capture, seeing `base` from the scan.
    fn to_remeasure(c: &Context, base: &[[f64; 3]]) -> (State, Vec<Command>) {
        let flange = c.planner.model.forward_flange(&c.scan_joints);
        let mut cmds = vec![];
        let mut s = State::new();
        for e in [
            None,
            Some(Event::ArmSettled),
            Some(seen(c, flange, c.scan_joints, base)),
            Some(Event::ArmSettled),
        ] {
            let (n, more) = step(c, s, e, 1.0);
            s = n;
            cmds.extend(more);
        }
        assert_eq!(s.phase, Phase::Remeasure);
        (s, cmds)
    }

    /// The re-measure capture's event: `base` seen from the current target's view.
    fn seen_from_view(c: &Context, s: &State, base: &[[f64; 3]]) -> Event {
        let view = s.plan[s.current].view.expect("a view");
        seen(c, view.pose * c.planner.model.tool.inverse(), view.q, base)
    }

    #[test]
    fn a_remeasured_target_is_looked_at_again_from_its_view_and_approached_at_the_fused_point() {
        let c = remeasuring();
        let target = [0.55, 0.0, 0.4];
        let (s, cmds) = to_remeasure(&c, &[target]);
        let view = s.plan[0].view.unwrap();
        assert!(matches!(cmds.last(), Some(Command::Capture(Some(_)))));
        assert!(
            cmds.iter()
                .any(|m| matches!(m, Command::MoveJoints(q, _) if *q == view.q)),
            "the arm goes to the view first"
        );
        // From the view the target shows 1 mm further along x.
        let moved = [0.551, 0.0, 0.4];
        let e = seen_from_view(&c, &s, &[moved]);
        let (s, cmds) = step(&c, s, Some(e), 2.0);
        assert_eq!(s.phase, Phase::PreApproach);
        let t = &s.plan[0];
        // Equal covariances: the fused point is the mean, and the pre-approach is planned to it.
        let fused = Vector3::new(0.5505, 0.0, 0.4);
        assert!(
            (t.measured.coords() - fused).norm() < 1e-9,
            "{:?}",
            t.measured
        );
        assert!(matches!(cmds[..], [Command::MoveJoints(q, _)] if q == t.q_pre));
        let Some(crate::remeasure::Remeasured::Fused {
            correction,
            difference,
            ..
        }) = &t.remeasured
        else {
            panic!("{:?}", t.remeasured)
        };
        assert!((correction - Vector3::new(0.0005, 0.0, 0.0)).norm() < 1e-9);
        assert!((difference - 0.001).abs() < 1e-9);
        // Then the straight approach to the fused point.
        let (_, cmds) = step(&c, s, Some(Event::ArmSettled), 3.0);
        assert!(
            matches!(cmds[..], [Command::MoveLinear(p, _)] if (p.translation.vector - fused).norm() < 1e-9)
        );
    }

    #[test]
    fn estimates_that_differ_beyond_the_limit_skip_the_target_before_any_approach() {
        let c = remeasuring();
        let (s, _) = to_remeasure(&c, &[[0.55, 0.0, 0.4], [0.55, 0.15, 0.3]]);
        let e = seen_from_view(&c, &s, &[[0.55, 0.0, 0.408]]);
        let (s, cmds) = step(&c, s, Some(e), 2.0);
        assert!(
            matches!(&outcomes(&cmds)[..], [Outcome::Skipped(w)] if w.starts_with("re-measure: the scan and the standoff differ by 8.0 mm")),
            "{cmds:?}"
        );
        assert!(!cmds.iter().any(|m| matches!(m, Command::MoveLinear(..))));
        assert_eq!(
            (s.current, &s.phase),
            (1, &Phase::View),
            "on to the next target"
        );
    }

    #[test]
    fn a_target_not_seen_from_its_view_is_looked_at_from_the_other_side() {
        let c = remeasuring();
        let target = [0.55, 0.0, 0.4];
        let (s, _) = to_remeasure(&c, &[target]);
        let (first, other) = (s.plan[0].view.unwrap(), s.plan[0].other_view.unwrap());
        // The two sides: turned one way and the other about the target.
        let turn = |v: &crate::planner::View| {
            (v.pose.rotation * s.plan[0].pre_pose.rotation.inverse()).scaled_axis()
        };
        assert!((turn(&first) + turn(&other)).norm() < 1e-9);
        // Only a neighbour 60 mm away is seen from the first: the arm goes to the other side.
        let e = seen_from_view(&c, &s, &[[0.55, 0.06, 0.4]]);
        let (s, cmds) = step(&c, s, Some(e), 2.0);
        assert_eq!(s.phase, Phase::View);
        assert!(matches!(cmds[..], [Command::MoveJoints(q, _)] if q == other.q));
        assert_eq!((s.plan[0].view, s.plan[0].other_view), (Some(other), None));
        assert_eq!(s.plan[0].remeasured, None);
        let (s, cmds) = step(&c, s, Some(Event::ArmSettled), 3.0);
        assert_eq!(s.phase, Phase::Remeasure);
        assert!(
            matches!(cmds[..], [Command::Capture(Some(e))] if (e.centre.coords() - other.expected.coords()).norm() < 1e-12)
        );
        // Seen from there 1 mm off: fused, and on to the pre-approach.
        let e = seen_from_view(&c, &s, &[[0.551, 0.0, 0.4]]);
        let (s, _) = step(&c, s, Some(e), 4.0);
        assert_eq!(s.phase, Phase::PreApproach);
        assert!(matches!(
            s.plan[0].remeasured,
            Some(crate::remeasure::Remeasured::Fused { difference, .. }) if (difference - 0.001).abs() < 1e-9
        ));
    }

    #[test]
    fn a_target_seen_from_neither_side_or_a_refused_view_keeps_the_scan_estimate() {
        let c = remeasuring();
        let target = [0.55, 0.0, 0.4];
        let (mut s, _) = to_remeasure(&c, &[target]);
        let planned = s.plan[0].clone();
        for (i, now) in [(0, 2.0), (1, 4.0)] {
            // Only a neighbour 60 mm away is seen, from either side: not this target.
            let e = seen_from_view(&c, &s, &[[0.55, 0.06, 0.4]]);
            let (n, _) = step(&c, s, Some(e), now);
            s = n;
            if i == 0 {
                let (n, _) = step(&c, s, Some(Event::ArmSettled), now + 1.0);
                s = n;
            }
        }
        assert_eq!(s.phase, Phase::PreApproach);
        assert_eq!(s.plan[0].measured, planned.measured);
        assert_eq!(
            s.plan[0].remeasured,
            Some(crate::remeasure::Remeasured::Unavailable(
                "not seen from the standoff".into()
            ))
        );

        let (s, _) = to_remeasure(&c, &[target]);
        let mut s = s;
        s.phase = Phase::View;
        let refused = Event::ArmRejected(RejectCode::OutsideWorkspace, "keep-out".into());
        let (s, cmds) = step(&c, s, Some(refused), 2.0);
        assert_eq!(s.phase, Phase::PreApproach);
        assert!(matches!(cmds[..], [Command::MoveJoints(q, _)] if q == planned.q_pre));
        assert!(
            matches!(&s.plan[0].remeasured, Some(crate::remeasure::Remeasured::Unavailable(w)) if w.starts_with("view rejected"))
        );
    }

    #[test]
    fn a_stop_request_while_looking_again_parks_at_once() {
        let c = remeasuring();
        let (s, _) = to_remeasure(&c, &[[0.55, 0.0, 0.4]]);
        let (s, cmds) = step(&c, s, Some(Event::StopRequested("SIGINT".into())), 2.0);
        assert_eq!(s.phase, Phase::Park);
        assert!(matches!(&outcomes(&cmds)[..], [Outcome::Skipped(w)] if w == "stopped: SIGINT"));
    }
}
