//! `harvester sim`: the whole loop on the virtual row, over the same traits the field uses.
//!
//! The runner owns the drivers, turns their outputs into sequencer events, and advances simulated time
//! by the control period while it waits. Capture and processing cost a fixed simulated time, so the
//! report depends only on the configuration and seed, not on the host.
//!
//! The arm is driven the way the field drives it: through the serial driver
//! ([`drivers::arm::serial::SerialArm`]) and the wire protocol of `drivers/src/arm/PROTOCOL.md`, to
//! the emulated controller firmware serving a pseudo-terminal from a thread of this process
//! ([`firmware_stub::controller::embedded`]), whose motion runs on the simulation's clock. Every pick
//! exercises framing, checksums, sequence numbers, acks and the firmware's checks. The runner reads the
//! arm by query round trips (a sample taken after the clock has moved), which keeps the run
//! reproducible while the state stream and the heartbeat watchdog run on wall time.

use crate::config::{Config, LightSetting, MountKind};
use crate::finder::Finder;
use crate::planner::{HandEye, PlannedTarget, Planner, SkippedTarget};
use crate::report::{ArmLinkReport, Report, TargetRow};
use crate::sequencer::{Command, Context, Event, Outcome, Phase, State, step};
use drivers::arm::link::{LinkConfig, LinkStats};
use drivers::arm::serial::SerialArm;
use drivers::arm::{Arm, ArmError, ArmModel, ArmState, Joints, MotionStatus};
use drivers::camera::{StereoCalibration, StereoCamera};
use drivers::clock::{Clock, SimClock};
use drivers::crop::Crop;
use drivers::effector::{EndEffector, ToolStatus};
use firmware_stub::controller::embedded::EmbeddedController;
use firmware_stub::effector::{VirtualTool, capture_tolerance};
use firmware_stub::render::RenderOptions;
use firmware_stub::rig::{Mount, SimRig};
use firmware_stub::world::{Light, RowConfig, World};
use handeye::{Base, Point, Transform};
use nalgebra::{Isometry3, Vector3};
use perception::Rectification;
use perception::localize::RectifiedPair;
use std::time::Instant;

/// Simulated seconds a capture takes: exposure and transfer, rectification, localisation on the
/// controller's CPU (a fixed budget, so the run does not depend on the host's speed).
const CAPTURE_SIM_S: f64 = 0.5;
/// Simulated-time limit of a run: a sequence that has not finished by then is a defect.
const MAX_SIM_S_PER_TARGET: f64 = 120.0;
/// A measurement further than this from every true target is a false detection.
const MATCH_RADIUS_M: f64 = 0.03;
/// The embedded controller's state-stream rate, Hz (the protocol's default).
const STATE_HZ: u16 = 125;
/// Simulated seconds homing may take after boot.
const HOMING_LIMIT_S: f64 = 30.0;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("{0}")]
    Config(#[from] crate::config::ConfigError),
    #[error("virtual row: {0}")]
    World(String),
    #[error("{what} pose {pose_mm:?} mm is not reachable: {why}")]
    Pose {
        what: &'static str,
        pose_mm: [f64; 3],
        why: String,
    },
    #[error("the sequence did not finish within {0:.0} simulated seconds")]
    Stuck(f64),
    #[error("arm controller: {0}")]
    Arm(String),
    #[error("detector: {0}")]
    Detector(String),
}

/// The run's record of one attempted or skipped measurement.
struct Attempt {
    measured: Point<Base>,
    radius: Option<f64>,
    outcome: Outcome,
    cycle_s: Option<f64>,
    /// The target the tool actually took, if any.
    taken: Option<usize>,
}

fn tcp_pose(planner: &Planner, mm: [f64; 3]) -> Isometry3<f64> {
    planner.tool_pose_at(&(Vector3::from(mm) * 1e-3))
}

fn solve(
    model: &ArmModel,
    pose: &Isometry3<f64>,
    from: &Joints,
    what: &'static str,
    mm: [f64; 3],
) -> Result<Joints, SimError> {
    model.inverse(pose, from).map_err(|e| SimError::Pose {
        what,
        pose_mm: mm,
        why: e.to_string(),
    })
}

/// Runs a simulated harvest as configured.
pub fn run(cfg: &Config) -> Result<Report, SimError> {
    let wall = Instant::now();
    let crop = cfg.crop()?;
    let crop_cfg = *cfg
        .crop_config(crop)
        .ok_or_else(|| SimError::World(format!("no [crops.{}] section", crop.name())))?;
    let model = ArmModel::default_700mm();
    let seq = &cfg.sequence;

    let true_mount = cfg.camera.true_mount.isometry();
    let believed = cfg.camera.hand_eye.map_or(true_mount, |h| h.isometry());
    let (mount, hand_eye) = match cfg.camera.mount {
        MountKind::EyeInHand => (
            Mount::EyeInHand(true_mount),
            HandEye::EyeInHand(Transform::from_isometry(believed)),
        ),
        MountKind::EyeToHand => (
            Mount::EyeToHand(true_mount),
            HandEye::EyeToHand(Transform::from_isometry(believed)),
        ),
    };
    let planner = Planner {
        model: model.clone(),
        hand_eye,
        standoff: seq.standoff_mm * 1e-3,
        approach: Vector3::from(seq.approach_direction).normalize(),
        order: crop_cfg.order,
    };
    let scan_pose = tcp_pose(&planner, seq.scan_tcp_mm);
    let scan_joints = solve(&model, &scan_pose, &model.home, "scan", seq.scan_tcp_mm)?;
    let place_pose = tcp_pose(&planner, seq.place_tcp_mm);
    let place_joints = solve(&model, &place_pose, &scan_joints, "place", seq.place_tcp_mm)?;

    let mut row = RowConfig::new(crop, cfg.sim.targets, cfg.sim.seed);
    row.light = match cfg.sim.light {
        LightSetting::Sun => Light::Sun,
        LightSetting::Shade => Light::Shade,
    };
    let world = World::generate(&row).map_err(|e| SimError::World(e.to_string()))?;
    let truth: Vec<(usize, Point<Base>, f64)> = world
        .targets()
        .iter()
        .map(|t| (t.id, Point::from_point(t.centre), t.radius))
        .collect();
    let rig_cal = StereoCalibration::zed2_hd();
    let rectification = Rectification::new(&rig_cal);
    let mut rig = SimRig::new(
        world,
        model.clone(),
        rig_cal,
        mount,
        RenderOptions {
            supersample: cfg.sim.supersample,
            noise_sigma: cfg.sim.noise_sigma,
            seed: cfg.sim.seed,
        },
        capture_tolerance(crop),
    );
    let mut finder = Finder::new(&cfg.detect, crop).map_err(SimError::Detector)?;
    let controller = EmbeddedController::start(
        rig.arm.clone(),
        std::sync::Arc::new(rig.clock.clone()),
        STATE_HZ,
    )
    .map_err(|e| SimError::Arm(format!("{e:#}")))?;
    let mut arm = bring_up(&controller, &model, &rig.clock, seq.control_period_s)?;

    let ctx = Context {
        planner,
        scan_joints,
        place_joints,
        action: crop_cfg.action,
        place: crop_cfg.place,
        joint_motion: seq.joint_motion,
        linear_motion: seq.linear_motion,
        approach_motion: seq.approach_motion,
        move_timeout_s: seq.timeouts_s.motion,
        tool_timeout_s: seq.timeouts_s.tool,
        capture_timeout_s: seq.timeouts_s.capture,
        retries: seq.retries,
    };

    let mut state = State::new();
    let mut pending: Option<Event> = None;
    let mut awaiting_move: Option<MoveGoal> = None;
    let mut attempts: Vec<Attempt> = Vec::new();
    let limit_s = MAX_SIM_S_PER_TARGET * cfg.sim.targets as f64 + 60.0;
    let clock = rig.clock.clone();

    while !state.is_finished() {
        let now = clock.now();
        if now > limit_s {
            return Err(SimError::Stuck(limit_s));
        }
        let event = pending
            .take()
            .or_else(|| poll(&mut arm, &mut rig.tool, &state.phase, &mut awaiting_move));
        let had_event = event.is_some();
        let (next, cmds) = step(&ctx, state, event, now);
        state = next;
        for cmd in cmds {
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
                    let _ = arm.protective_stop();
                }
                Command::Tool(action) => {
                    if let Err(e) = rig.tool.command(action) {
                        pending = Some(Event::ToolFailed(e.to_string()));
                    }
                }
                Command::Capture => {
                    pending = Some(capture(
                        &mut arm,
                        &mut rig,
                        &rectification,
                        &mut finder,
                        crop,
                    ));
                    clock.advance(CAPTURE_SIM_S);
                }
                Command::Record {
                    target,
                    outcome,
                    started_s,
                    ended_s,
                } => attempts.push(record(&rig, &target, outcome, started_s, ended_s)),
                Command::RecordSkipped(SkippedTarget { measured, reason }) => {
                    attempts.push(Attempt {
                        measured,
                        radius: None,
                        outcome: Outcome::Skipped(reason),
                        cycle_s: None,
                        taken: None,
                    })
                }
                Command::Finished => {}
            }
        }
        if !had_event && pending.is_none() {
            clock.advance(seq.control_period_s);
        }
    }
    let ended = match &state.phase {
        Phase::SafeStop(why) => format!("safe stop: {why}"),
        _ => "done".to_string(),
    };
    let link = arm.stats();
    drop(arm);
    controller
        .shutdown()
        .map_err(|e| SimError::Arm(format!("{e:#}")))?;
    Ok(score(
        link,
        cfg,
        crop,
        &truth,
        attempts,
        clock.now(),
        wall.elapsed().as_secs_f64(),
        &finder.name(),
        ended,
    ))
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

fn arm_error_event(e: ArmError) -> Event {
    match e {
        ArmError::Rejected { code, detail } => Event::ArmRejected(code, detail),
        other => Event::ArmFault(other.to_string()),
    }
}

/// Connects the serial driver to the embedded controller, enables the drives and homes the arm,
/// advancing simulated time until the controller reports it homed.
fn bring_up(
    controller: &EmbeddedController,
    model: &ArmModel,
    clock: &SimClock,
    period_s: f64,
) -> Result<SerialArm, SimError> {
    let path = controller.path().display().to_string();
    let err = |e: ArmError| SimError::Arm(format!("{path}: {e}"));
    let mut arm = SerialArm::connect(&path, model.clone(), LinkConfig::default()).map_err(err)?;
    arm.enable().map_err(err)?;
    arm.home().map_err(err)?;
    let deadline = clock.now() + HOMING_LIMIT_S;
    while !arm.query().map_err(err)?.homed {
        if clock.now() > deadline {
            return Err(SimError::Arm(format!(
                "{path}: not homed after {HOMING_LIMIT_S} simulated seconds"
            )));
        }
        clock.advance(period_s);
    }
    Ok(arm)
}

/// Turns the arm's state and the tool status into the event the current phase waits for.
fn poll(
    arm: &mut SerialArm,
    tool: &mut VirtualTool,
    phase: &Phase,
    awaiting: &mut Option<MoveGoal>,
) -> Option<Event> {
    let state = match arm.sampled_state() {
        Ok(s) => s,
        Err(e) => return Some(Event::ArmFault(e.to_string())),
    };
    if state.estop {
        return Some(Event::ArmFault("e-stop".into()));
    }
    if let Some(code) = state.fault {
        return Some(Event::ArmFault(format!("controller fault {code}")));
    }
    match phase {
        Phase::MoveToScan
        | Phase::PreApproach
        | Phase::Approach
        | Phase::Retreat
        | Phase::Place
        | Phase::Park => {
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

fn capture(
    arm: &mut SerialArm,
    rig: &mut SimRig,
    rect: &Rectification,
    finder: &mut Finder,
    crop: Crop,
) -> Event {
    let arm = match arm.sampled_state() {
        Ok(s) => s,
        Err(e) => return Event::CaptureFailed(format!("arm state at capture: {e}")),
    };
    let frame = match rig.camera.next_pair() {
        Ok(f) => f,
        Err(e) => return Event::CaptureFailed(e.to_string()),
    };
    let (left, right) = rect.rectify_pair(&frame.left, &frame.right);
    let pair = RectifiedPair {
        rectification: rect,
        left: &left,
        right: &right,
    };
    match finder.find(&pair, crop) {
        Ok(targets) => Event::Localised {
            targets,
            flange: arm.flange,
            joints: arm.joints,
        },
        Err(e) => Event::CaptureFailed(format!("detection: {e}")),
    }
}

fn record(
    rig: &SimRig,
    target: &PlannedTarget,
    outcome: Outcome,
    started_s: f64,
    ended_s: f64,
) -> Attempt {
    let taken = match outcome {
        Outcome::Picked => rig.tool.taken.last().copied(),
        _ => None,
    };
    Attempt {
        measured: target.measured,
        radius: Some(target.radius),
        outcome,
        cycle_s: Some(ended_s - started_s),
        taken,
    }
}

#[allow(clippy::too_many_arguments)]
fn score(
    link: LinkStats,
    cfg: &Config,
    crop: Crop,
    truth: &[(usize, Point<Base>, f64)],
    attempts: Vec<Attempt>,
    sim_s: f64,
    wall_s: f64,
    localizer: &str,
    ended: String,
) -> Report {
    // Pair measurements with true targets: the tool's own record first, then nearest, one to one.
    let mut owner: Vec<Option<usize>> = vec![None; truth.len()];
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (a, at) in attempts.iter().enumerate() {
        for (t, (_, p, _)) in truth.iter().enumerate() {
            let d = at.measured.distance(p);
            let own = at.taken == Some(truth[t].0);
            if own || d < MATCH_RADIUS_M {
                pairs.push((if own { -1.0 } else { d }, a, t));
            }
        }
    }
    pairs.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut used = vec![false; attempts.len()];
    for (_, a, t) in pairs {
        if !used[a] && owner[t].is_none() {
            used[a] = true;
            owner[t] = Some(a);
        }
    }
    let to_mm = |p: &Point<Base>| (p.coords() * 1e3).into();
    let per_target: Vec<TargetRow> = truth
        .iter()
        .enumerate()
        .map(|(t, (id, p, r))| {
            let at = owner[t].map(|a| &attempts[a]);
            TargetRow {
                id: *id,
                truth_base_mm: to_mm(p),
                measured_base_mm: at.map(|a| to_mm(&a.measured)),
                error_mm: at.map(|a| a.measured.distance(p) * 1e3),
                outcome: match at.map(|a| &a.outcome) {
                    None => "not found".to_string(),
                    Some(Outcome::Picked) if at.and_then(|a| a.taken) == Some(*id) => {
                        "picked".to_string()
                    }
                    Some(Outcome::Picked) => "missed".to_string(),
                    Some(Outcome::Missed(_)) => "missed".to_string(),
                    Some(Outcome::Skipped(why)) => format!("skipped: {why}"),
                },
                cycle_s: at.and_then(|a| a.cycle_s),
                truth_radius_mm: r * 1e3,
                measured_radius_mm: at.and_then(|a| a.radius).map(|r| r * 1e3),
            }
        })
        .collect();
    let errors: Vec<f64> = per_target.iter().filter_map(|r| r.error_mm).collect();
    let attempted = per_target
        .iter()
        .filter(|r| r.outcome == "picked" || r.outcome == "missed")
        .count();
    Report {
        crop: crop.name().to_string(),
        seed: cfg.sim.seed,
        targets: truth.len(),
        attempted,
        picked: per_target.iter().filter(|r| r.outcome == "picked").count(),
        found: errors.len(),
        false_detections: used.iter().filter(|u| !**u).count(),
        mean_error_mm: (!errors.is_empty())
            .then(|| errors.iter().sum::<f64>() / errors.len() as f64),
        max_error_mm: errors.iter().copied().reduce(f64::max),
        sim_seconds: sim_s,
        sim_seconds_per_target: sim_s / truth.len() as f64,
        wall_seconds: wall_s,
        localizer: localizer.to_string(),
        mount: match cfg.camera.mount {
            MountKind::EyeInHand => "eye-in-hand",
            MountKind::EyeToHand => "eye-to-hand",
        }
        .to_string(),
        light: format!("{:?}", cfg.sim.light).to_lowercase(),
        ended,
        arm_link: ArmLinkReport {
            transport: "serial protocol over a pseudo-terminal to the embedded controller firmware"
                .to_string(),
            commands: link.commands,
            retries: link.retries,
            timeouts: link.timeouts,
            crc_rejected: link.crc_rejected,
        },
        per_target,
    }
}
