//! `harvester sim`: the whole loop on the virtual row, through the generic runner
//! ([`crate::runner`]) over the same traits the field uses; this module builds the emulated rig and
//! scores the run against its ground truth.
//!
//! The arm is driven the way the field drives it: through the serial driver
//! ([`drivers::arm::serial::SerialArm`]) and the wire protocol of `drivers/src/arm/PROTOCOL.md`, to
//! the emulated controller firmware serving a pseudo-terminal from a thread of this process
//! ([`firmware_stub::controller::embedded`]), whose motion runs on the simulation's clock. The tool
//! is driven over the same link ([`drivers::arm::serial::SerialTool`]); the firmware applies its
//! interlocks and asks the virtual row whether the action took a target
//! ([`firmware_stub::effector::WorldTool`]). Every pick exercises framing, checksums, sequence
//! numbers, acks and the firmware's checks. The runner reads the arm by query round trips (a sample
//! taken after the clock has moved), which keeps the run reproducible while the state stream and the
//! heartbeat watchdog run on wall time. Capture and processing cost a fixed simulated time, so the
//! report depends only on the configuration and seed, not on the host.
//!
//! With `--arm can` ([`SimArm::Can`]) the arm is six CiA 402 drives instead: the CANopen master of
//! [`drivers::arm::can::CanArm`] over the slcan line of [`drivers::can::slcan_port::SlcanBus`], to
//! the drives of `firmware_stub can-drives` serving a pty from a thread of this process
//! ([`firmware_stub::can_drives::embedded`]), whose positions place the virtual arm. The cycle runs
//! in lock-step with the simulation's clock and the drives move on its SYNCs, so this run too is
//! reproducible. The CAN bus carries no tool: the tool is its own device on the simulated clock
//! ([`firmware_stub::effector::ClockedTool`]), with the firmware's timing.

use crate::capture::Inline;
use crate::config::{Config, LightSetting};
use crate::finder::Finder;
use crate::recording::{Destination, Recording, RecordingError, Setup, Written};
use crate::remeasure::Remeasured;
use crate::report::{
    ArmLinkReport, CanDriveRow, RemeasureRow, RemeasureSummary, Report, TargetRow,
};
use crate::runner::{
    self, ArmReads, Attempt, Hardware, Observer, RunError, RunOptions, RunOutcome, TargetFinder,
};
use crate::sequencer::{Context, Outcome};
use crate::supervisor::{SupervisedArm, Supervisor};
use drivers::arm::can::{CanArm, CanArmConfig, Lockstep};
use drivers::arm::link::LinkConfig;
use drivers::arm::serial::SerialArm;
use drivers::arm::{Arm, ArmModel};
use drivers::camera::StereoCalibration;
use drivers::can::slcan_port::{SlcanBus, SlcanConfig};
use drivers::canopen::NodeId;
use drivers::crop::Crop;
use drivers::effector::EndEffector;
use firmware_stub::can_drives::Faults;
use firmware_stub::can_drives::embedded::EmbeddedDrives;
use firmware_stub::controller::embedded::EmbeddedController;
use firmware_stub::effector::{ClockedTool, WorldTool, capture_tolerance};
use firmware_stub::render::RenderOptions;
use firmware_stub::rig::SimRig;
use firmware_stub::world::{Light, RowConfig, World};
use handeye::{Base, Mode, Mount, Point, Transform};
use perception::Rectification;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

/// Simulated seconds a capture takes: exposure and transfer, rectification, localisation on the
/// controller's CPU (a fixed budget, so the run does not depend on the host's speed).
const CAPTURE_SIM_S: f64 = 0.5;
/// Simulated-time limit of a run: a sequence that has not finished by then is a defect.
const MAX_SIM_S_PER_TARGET: f64 = 120.0;
/// A measurement further than this from every true target is a false detection.
const MATCH_RADIUS_M: f64 = crate::report::TRUTH_MATCH_RADIUS_M;
/// The embedded controller's state-stream rate, Hz (the protocol's default).
const STATE_HZ: u16 = 125;

/// The arm of a simulated run.
#[derive(Clone, Debug, Default)]
pub enum SimArm {
    /// The controller firmware over our serial protocol (the default).
    #[default]
    Serial,
    /// Six CiA 402 drives (nodes 1 to 6) on CAN, with these faults on demand at simulated seconds.
    Can(Faults),
}

/// The CAN arm's control rate, Hz: a SYNC every 4 ms.
const CAN_RATE_HZ: f64 = 250.0;

/// What a simulated run writes besides its report.
#[derive(Clone, Debug)]
pub struct SimOptions {
    /// The arm it drives.
    pub arm: SimArm,
    /// The recording ([`crate::recording`]).
    pub record: Destination,
    /// The JSON report, rewritten (atomically) after each target and at the end.
    pub report: Option<PathBuf>,
    /// Serve the recording live on this address ([`crate::recording::view`]).
    pub view: Option<std::net::SocketAddr>,
}

/// A simulated run: its report, and the recording it wrote.
#[derive(Debug)]
pub struct SimRun {
    pub report: Report,
    pub recording: Option<Written>,
}

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Recording(#[from] RecordingError),
    #[error("{0}")]
    Report(String),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error("virtual row: {0}")]
    World(String),
    #[error(transparent)]
    Run(#[from] RunError),
    #[error("arm controller: {0}")]
    Arm(String),
    #[error("detector: {0}")]
    Detector(String),
}

/// Which target the virtual tool took for each picked attempt: the simulator's side of the score.
/// Where the report has a file, it is rewritten after each attempt, scored so far.
struct TakenLog<'a> {
    tool: WorldTool,
    /// One entry an attempt, in order.
    taken: Vec<Option<usize>>,
    attempts: Vec<Attempt>,
    partial: Option<PartialReport<'a>>,
    /// The first report that could not be written.
    failed: Option<String>,
}

/// What an incremental report needs besides the attempts.
struct PartialReport<'a> {
    path: PathBuf,
    cfg: &'a Config,
    crop: Crop,
    truth: &'a [(usize, Point<Base>, f64)],
    localizer: String,
    clock: drivers::clock::SimClock,
    wall: Instant,
}

impl Observer for TakenLog<'_> {
    fn attempt(&mut self, attempt: &Attempt) {
        self.taken.push(match attempt.outcome {
            Outcome::Picked => self.tool.taken().last().copied(),
            _ => None,
        });
        self.attempts.push(attempt.clone());
        if let Some(p) = &self.partial {
            use drivers::clock::Clock;
            let report = score(
                ArmLinkReport::counted_at_the_end(),
                p.cfg,
                p.crop,
                p.truth,
                &self.attempts,
                &self.taken,
                p.clock.now(),
                p.wall.elapsed().as_secs_f64(),
                &p.localizer,
                format!("running: {} attempts so far", self.attempts.len()),
            );
            if let Err(e) = crate::report::write_atomic(&p.path, &report) {
                self.failed.get_or_insert(e);
            }
        }
    }
}

/// Runs a simulated harvest as configured, recording it and writing its report as `opts` say.
pub fn run(cfg: &Config, options: &SimOptions) -> Result<SimRun, SimError> {
    let wall = Instant::now();
    let crop = cfg.crop()?;
    let crop_cfg = *cfg
        .crop_config(crop)
        .ok_or_else(|| SimError::World(format!("no [crops.{}] section", crop.name())))?;
    let model = ArmModel::default_700mm();

    let true_mount = cfg.camera.true_mount.isometry();
    let believed = cfg.camera.hand_eye.map_or(true_mount, |h| h.isometry());
    let (mount, hand_eye) = match cfg.camera.mount {
        Mode::EyeInHand => (
            Mount::EyeInHand(Transform::from_isometry(true_mount)),
            Mount::EyeInHand(Transform::from_isometry(believed)),
        ),
        Mode::EyeToHand => (
            Mount::EyeToHand(Transform::from_isometry(true_mount)),
            Mount::EyeToHand(Transform::from_isometry(believed)),
        ),
    };
    let supervisor = Supervisor::for_run(cfg, &model, false)?;
    let ctx = runner::context(
        cfg,
        &crop_cfg,
        &model,
        hand_eye,
        Some(std::sync::Arc::new(supervisor.clone())),
    )?;

    let mut row = RowConfig::new(crop, cfg.sim.targets, cfg.sim.seed);
    row.domain = cfg.sim.domain;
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
    let rig_cal_for_recording = rig_cal.clone();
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
    let localizer = finder.name();
    let recording = match options.record.resolve(crop.name())? {
        None => None,
        Some(path) => {
            let mut run = BTreeMap::from([
                ("mode".to_string(), "sim".to_string()),
                ("crop".to_string(), crop.name().to_string()),
                ("seed".to_string(), cfg.sim.seed.to_string()),
                ("targets".to_string(), cfg.sim.targets.to_string()),
                ("config".to_string(), cfg.source.clone()),
                ("localizer".to_string(), localizer.clone()),
            ]);
            if let Some(m) = &cfg.detect.model {
                // Absolute, so that a replay finds it from anywhere.
                let m = m.canonicalize().unwrap_or_else(|_| m.clone());
                run.insert("model".to_string(), m.display().to_string());
            }
            let period = match options.arm {
                SimArm::Serial => 1.0 / f64::from(STATE_HZ),
                SimArm::Can(_) => 1.0 / CAN_RATE_HZ,
            };
            let mut setup = Setup::for_run(
                path,
                0,
                cfg,
                (&model, period),
                (&rig_cal_for_recording, &rectification),
                run,
            );
            setup.truth = truth.iter().map(|(_, p, _)| p.coords().into()).collect();
            setup.view = options.view;
            Some(Recording::start(setup)?)
        }
    };
    let mut taken = TakenLog {
        tool: rig.tool.clone(),
        taken: Vec::new(),
        attempts: Vec::new(),
        partial: options.report.clone().map(|path| PartialReport {
            path,
            cfg,
            crop,
            truth: &truth,
            localizer: localizer.clone(),
            clock: rig.clock.clone(),
            wall,
        }),
        failed: None,
    };
    let mut looped = Loop {
        ctx: &ctx,
        cfg,
        crop,
        rig: &mut rig,
        finder: &mut finder,
        rectification: &rectification,
        recording: recording.as_ref(),
        taken: &mut taken,
    };
    let mut can_drives = None;
    let (outcome, link) = match &options.arm {
        SimArm::Serial => {
            let controller = EmbeddedController::start(
                looped.rig.arm.clone(),
                std::sync::Arc::new(looped.rig.clock.clone()),
                STATE_HZ,
                Some(Box::new(looped.rig.tool.clone())),
            )
            .map_err(|e| SimError::Arm(format!("{e:#}")))?;
            let path = controller.path().display().to_string();
            let arm = SerialArm::connect(&path, model.clone(), LinkConfig::default())
                .map_err(|e| SimError::Arm(format!("{path}: {e}")))?;
            let mut tool = arm.tool_handle();
            let mut arm = SupervisedArm::new(arm, supervisor);
            let outcome = looped.harvest(&mut arm, &mut tool, 1.0 / f64::from(STATE_HZ))?;
            let link = arm.inner().stats();
            drop(tool);
            drop(arm);
            controller
                .shutdown()
                .map_err(|e| SimError::Arm(format!("{e:#}")))?;
            let link = ArmLinkReport {
                transport: "serial protocol over a pseudo-terminal to the embedded controller \
                            firmware"
                    .to_string(),
                commands: link.commands,
                retries: link.retries,
                timeouts: link.timeouts,
                crc_rejected: link.crc_rejected,
                stop_reason: None,
            };
            (outcome, link)
        }
        SimArm::Can(faults) => {
            let nodes = [1, 2, 3, 4, 5, 6].map(|n| NodeId::new(n).expect("1..=6 are node ids"));
            let drives = EmbeddedDrives::start(looped.rig.arm.clone(), nodes, faults.clone())
                .map_err(|e| SimError::Arm(format!("{e:#}")))?;
            let path = drives.path().to_path_buf();
            let bus = SlcanBus::open(&path, SlcanConfig::default())
                .map_err(|e| SimError::Arm(e.to_string()))?;
            let mut config = CanArmConfig::new(nodes);
            config.rate_hz = CAN_RATE_HZ;
            let clock: std::sync::Arc<dyn drivers::clock::Clock> =
                std::sync::Arc::new(looped.rig.clock.clone());
            config.lockstep = Some(Lockstep(clock.clone()));
            let arm = CanArm::connect(bus, model.clone(), config)
                .map_err(|e| SimError::Arm(format!("{}: {e}", path.display())))?;
            let mut tool = ClockedTool::new(looped.rig.tool.clone(), looped.rig.arm.clone(), clock);
            let mut arm = SupervisedArm::new(arm, supervisor);
            let outcome = looped.harvest(&mut arm, &mut tool, 1.0 / CAN_RATE_HZ)?;
            let stats = arm.inner().stats();
            let stop_reason = arm.inner().stop_reason();
            drop(arm);
            let ends = drives
                .shutdown()
                .map_err(|e| SimError::Arm(format!("{e:#}")))?;
            // Connected, so the model has its drive scales.
            let scales = model.drive_scales.map(|s| s.to_vec()).unwrap_or_default();
            can_drives = Some(
                ends.iter()
                    .zip(scales)
                    .map(|(d, scale)| CanDriveRow {
                        node: d.node.get(),
                        state: format!("{:?}", d.state),
                        quick_stop_s: d.quick_stop.map(|q| q.0),
                        quick_stop_velocity_rad_s: d.quick_stop.map(|q| q.1 / scale.counts_per_rad),
                    })
                    .collect(),
            );
            let m = &stats.master;
            let link = ArmLinkReport {
                transport: format!(
                    "CANopen over slcan on a pseudo-terminal to six emulated CiA 402 drives \
                     (commands: frames sent; timeouts: TPDOs a cycle late; \
                     crc_rejected: bus and PDO errors; {} SYNCs)",
                    m.syncs
                ),
                commands: m.frames_sent,
                retries: 0,
                timeouts: stats.late_feedback,
                crc_rejected: m.bus_errors + m.pdo_errors,
                stop_reason,
            };
            (outcome, link)
        }
    };
    let failed = recording.as_ref().and_then(|r| r.recorder().failure());
    let mut report = score(
        link,
        cfg,
        crop,
        &truth,
        &outcome.attempts,
        &taken.taken,
        outcome.ended_at_s,
        wall.elapsed().as_secs_f64(),
        &localizer,
        outcome.ended,
    );
    report.can_drives = can_drives;
    if let Some(why) = taken.failed {
        return Err(SimError::Report(why));
    }
    let written = match recording {
        None => None,
        Some(r) => {
            let json =
                serde_json::to_string(&report).map_err(|e| SimError::Report(e.to_string()))?;
            let path = r.path().display().to_string();
            let written = r.finish(Some(json));
            // The run stopped for the recording: that is the error, whatever the finish says.
            if let Some(why) = failed {
                return Err(RecordingError::Write { path, why }.into());
            }
            Some(written?)
        }
    };
    Ok(SimRun {
        report,
        recording: written,
    })
}

/// What the harvest loop of a simulated run works with, whatever its arm.
struct Loop<'r, 'c> {
    ctx: &'r Context,
    cfg: &'r Config,
    crop: Crop,
    rig: &'r mut SimRig,
    finder: &'r mut Finder,
    rectification: &'r Rectification,
    recording: Option<&'r Recording>,
    taken: &'r mut TakenLog<'c>,
}

impl Loop<'_, '_> {
    /// Brings the arm up and runs the harvest, the loop's waits completing at once on the
    /// simulated clock (a runtime on this thread runs it).
    fn harvest<A: Arm, T: EndEffector>(
        &mut self,
        arm: &mut SupervisedArm<A>,
        tool: &mut T,
        state_period_s: f64,
    ) -> Result<RunOutcome, SimError> {
        let seq = &self.cfg.sequence;
        let clock = self.rig.clock.clone();
        let runtime = tokio::runtime::Builder::new_current_thread()
            .build()
            .map_err(|e| SimError::Arm(format!("async runtime: {e}")))?;
        runtime.block_on(runner::bring_up(arm, &clock, seq.control_period_s))?;
        let opts = RunOptions {
            crop: self.crop,
            period_s: seq.control_period_s,
            capture_cost_s: Some(CAPTURE_SIM_S),
            limit_s: MAX_SIM_S_PER_TARGET * self.cfg.sim.targets as f64 + 60.0,
            interrupts: None,
            state_period_s,
            arm_reads: ArmReads::Sample,
            recorder: self.recording.map(Recording::recorder),
        };
        let mut capture = Inline::new(
            &mut self.rig.camera,
            &mut *self.finder,
            self.rectification,
            &clock,
        );
        Ok(runtime.block_on(runner::run(
            self.ctx,
            Hardware {
                arm,
                tool,
                capture: &mut capture,
            },
            &clock,
            &opts,
            &mut *self.taken,
        ))?)
    }
}

#[allow(clippy::too_many_arguments)]
fn score(
    arm_link: ArmLinkReport,
    cfg: &Config,
    crop: Crop,
    truth: &[(usize, Point<Base>, f64)],
    attempts: &[Attempt],
    taken: &[Option<usize>],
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
            let own = taken[a] == Some(truth[t].0);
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
            let took = owner[t].and_then(|a| taken[a]);
            TargetRow {
                id: *id,
                truth_base_mm: to_mm(p),
                measured_base_mm: at.map(|a| to_mm(&a.measured)),
                error_mm: at.map(|a| a.measured.distance(p) * 1e3),
                outcome: match at.map(|a| &a.outcome) {
                    None => "not found".to_string(),
                    Some(Outcome::Picked) if took == Some(*id) => "picked".to_string(),
                    Some(Outcome::Picked) => "missed".to_string(),
                    Some(Outcome::Missed(_)) => "missed".to_string(),
                    Some(Outcome::Skipped(why)) => format!("skipped: {why}"),
                },
                cycle_s: at.and_then(|a| a.cycle_s),
                truth_radius_mm: r * 1e3,
                measured_radius_mm: at.and_then(|a| a.radius).map(|r| r * 1e3),
                remeasure: at
                    .and_then(|a| a.remeasured.as_ref())
                    .map(RemeasureRow::from),
                scan_error_mm: at.and_then(|a| match &a.remeasured {
                    Some(Remeasured::Fused { scan, .. }) => Some(scan.distance(p) * 1e3),
                    _ => None,
                }),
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
        mount: cfg.camera.mount.to_string(),
        light: format!("{:?}", cfg.sim.light).to_lowercase(),
        ended,
        arm_link,
        can_drives: None,
        remeasure: RemeasureSummary::of(per_target.iter().filter_map(|r| r.remeasure.as_ref())),
        per_target,
    }
}
