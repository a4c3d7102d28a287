//! `harvester run`: the harvest on a robot cell, over the links a real cell has.
//!
//! Everything comes from the configuration's `[hardware]` section: the stereo camera (two GigE
//! Vision cameras and their calibration file, or a ZED 2 / 2i over V4L2 with its factory
//! calibration), the arm (a controller on a serial port, or six
//! CiA 402 drives on a CAN bus, `drivers::arm::can`) with its model file, the tool on the serial
//! arm's link (or none), and the hand-eye transform file `harvester calibrate handeye` wrote. Each is checked before anything moves, and a refusal names the field or the file. The loop
//! is [`crate::runner`]'s, on the host's clock.
//!
//! SIGINT and SIGTERM ask the run to end (the current motion ends, the arm retreats and parks, the
//! report is written, and the process exits 128 + the signal: 130, 143); a second one halts at once.
//!
//! The run's concurrency is tokio's: the loop runs on this thread under the runtime (its waits are
//! the runtime's timers), each capture is a job on the runtime's blocking pool
//! ([`crate::capture::Background`]), and the signals arrive in a task of the runtime. The blocking
//! drivers keep their own threads (the arm link's reader, the GigE sessions' receivers and
//! heartbeats). The arm link sends no heartbeat of its own ([`Heartbeat::Caller`]): the loop beats it,
//! so a loop that stops trips the controller's 200 ms watchdog.

use crate::capture::Background;
use crate::config::{
    ArmHardware, CameraHardware, Config, ConfigError, HardwareConfig, ToolHardware,
};
use crate::finder::Finder;
use crate::recording::Recorder;
use crate::recording::{Destination, Recording, RecordingError, Setup};
use crate::report::{
    ArmLinkReport, Breakdown, ImuReport, RemeasureRow, RemeasureSummary, RunReport, RunRow,
    SupervisorReport, TruthScore,
};
use crate::runner::{
    self, ArmReads, Hardware, Interrupts, RunError, RunOptions, Split, TargetFinder,
};
use crate::sequencer::Outcome;
use crate::supervisor::SupervisedArm;
use drivers::arm::can::{CanArm, CanArmConfig};
use drivers::arm::link::{HEARTBEAT_PERIOD, Heartbeat, LinkConfig};
use drivers::arm::serial::SerialArm;
use drivers::arm::{Arm, ArmModel};
use drivers::camera::gige::{self, GigeStereo, Setting};
use drivers::camera::zed2::discovery::Roots;
use drivers::camera::zed2::sensors::{ImuStream, ImuTally, monotonic_s};
use drivers::camera::zed2::{Calibration, Select, Zed2Camera, Zed2Config};
use drivers::camera::{CameraError, StereoCalibration, StereoCamera, StereoFrame, files};
use drivers::can::BusSpec;
use drivers::clock::{Clock, SystemClock};
use drivers::crop::Crop;
use drivers::effector::{EndEffector, ToolAction, ToolError, ToolStatus};
use handeye::{Base, Camera, Flange, Mode, Mount, transform_file};
use perception::Rectification;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Pairs whose two frames lie further apart than this are refused and taken again.
const PAIRING_TOLERANCE_S: f64 = 0.010;
/// A run that has not ended after this long (wall seconds) is stuck.
const LIMIT_S: f64 = 3600.0;

#[derive(Debug, thiserror::Error)]
pub enum FieldError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{0}")]
    File(String),
    #[error(transparent)]
    Run(#[from] RunError),
    #[error(transparent)]
    Recording(#[from] RecordingError),
}

/// Operator requests from SIGINT and SIGTERM, once the run has begun.
static INTERRUPTS: Interrupts = Interrupts::new();

/// Counts each SIGINT and SIGTERM into [`INTERRUPTS`], from tasks of the runtime.
fn catch_stop_signals(runtime: &tokio::runtime::Runtime) -> Result<(), FieldError> {
    use tokio::signal::unix::{SignalKind, signal};
    let _entered = runtime.enter();
    for (kind, number) in [
        (SignalKind::interrupt(), nix::libc::SIGINT),
        (SignalKind::terminate(), nix::libc::SIGTERM),
    ] {
        let mut stream = signal(kind)
            .map_err(|e| FieldError::File(format!("cannot catch signal {number}: {e}")))?;
        runtime.spawn(async move {
            while stream.recv().await.is_some() {
                INTERRUPTS.raise(number);
            }
        });
    }
    Ok(())
}

/// A run's report, and the signal that ended it early, if one did.
pub struct FieldRun {
    pub report: RunReport,
    pub signal: Option<i32>,
}

/// What the command line may override.
#[derive(Clone, Debug, Default)]
pub struct FieldOptions {
    pub crop: Option<String>,
    /// ISO 10218-1's reduced speed (250 mm/s at the TCP) whatever `[safety]` says.
    pub reduced_speed: bool,
    /// The run's recording ([`crate::recording`]).
    pub record: Destination,
    /// The JSON report, rewritten (atomically) after each target; the caller writes the last one.
    pub report: Option<std::path::PathBuf>,
    /// Serve the recording live on this address ([`crate::recording::view`]).
    pub view: Option<std::net::SocketAddr>,
    /// Surveyed true centres of the targets (a truth document, `firmware_stub::truth`: the
    /// emulated cell's `--truth` file, or a test rig's survey in its layout): shown on
    /// `/targets` beside each measurement and scored in the report.
    pub truth: Option<std::path::PathBuf>,
}

/// The surveyed centres of `path` (base frame, metres), for a run of `crop`.
fn surveyed(path: &Path, crop: Crop) -> Result<Vec<[f64; 3]>, FieldError> {
    let fail = |why: String| FieldError::File(format!("--truth {}: {why}", path.display()));
    let text = std::fs::read_to_string(path).map_err(|e| fail(e.to_string()))?;
    let truth = firmware_stub::truth::parse(&text).map_err(fail)?;
    if truth.crop != crop.name() {
        return Err(fail(format!(
            "crop: {} is not the run's crop, {}",
            truth.crop,
            crop.name()
        )));
    }
    Ok(truth.targets.iter().map(|t| t.centre_base_m).collect())
}

/// Rewrites the report after each target's story, so a run that dies leaves its targets so far.
struct IncrementalReport<'a> {
    path: std::path::PathBuf,
    crop: Crop,
    cfg: &'a Config,
    localizer: &'a str,
    clock: &'a SystemClock,
    truth: Option<&'a Truth>,
    started: f64,
    attempts: Vec<runner::Attempt>,
    failed: Option<String>,
}

impl runner::Observer for IncrementalReport<'_> {
    fn attempt(&mut self, attempt: &runner::Attempt) {
        self.attempts.push(attempt.clone());
        let so_far = runner::RunOutcome {
            attempts: self.attempts.clone(),
            ended: format!("running: {} attempts so far", self.attempts.len()),
            ended_at_s: self.clock.now(),
            split: Split::default(),
            notes: Vec::new(),
        };
        let zero_link = ArmLinkReport::counted_at_the_end();
        let zero_supervisor = SupervisorReport {
            forwarded: 0,
            capped: 0,
            refused: 0,
            reduced_speed: false,
        };
        let seconds = self.clock.now() - self.started;
        let partial = report(
            self.crop,
            self.cfg,
            &so_far,
            seconds,
            self.localizer,
            zero_link,
            zero_supervisor,
            self.truth,
            None,
        );
        if let Err(e) = crate::report::write_atomic(&self.path, &partial) {
            self.failed.get_or_insert(e);
        }
    }
}

/// A probe or no tool at all (`tool = { kind = "none" }`): touching is the action, so each action
/// is done the moment it is asked for.
struct NoTool(Option<ToolAction>);

impl EndEffector for NoTool {
    fn command(&mut self, action: ToolAction) -> Result<(), ToolError> {
        self.0 = Some(action);
        Ok(())
    }

    fn status(&mut self) -> Result<ToolStatus, ToolError> {
        Ok(self.0.map_or(ToolStatus::Idle, ToolStatus::Done))
    }
}

fn invalid(cfg: &Config, field: &str, value: impl std::fmt::Display, why: String) -> FieldError {
    FieldError::Config(ConfigError::Invalid {
        file: cfg.source.clone(),
        field: field.to_string(),
        value: value.to_string(),
        why,
    })
}

/// The crop of the run: the command line's, else `[run] crop`; it needs its `[crops.<name>]`.
fn crop_of(cfg: &Config, opts: &FieldOptions) -> Result<Crop, FieldError> {
    let (field, name) = match (&opts.crop, &cfg.run.crop) {
        (Some(c), _) => ("--crop", c.clone()),
        (None, Some(c)) => ("run.crop", c.clone()),
        (None, None) => {
            return Err(invalid(
                cfg,
                "run.crop",
                "missing",
                "name the crop in [run] or with --crop".into(),
            ));
        }
    };
    let crop: Crop = name
        .parse()
        .map_err(|e: drivers::crop::UnknownCrop| invalid(cfg, field, &name, e.to_string()))?;
    if cfg.crop_config(crop).is_none() {
        return Err(invalid(
            cfg,
            &format!("crops.{}", crop.name()),
            "missing",
            "the crop being harvested needs its [crops.<name>] section".into(),
        ));
    }
    Ok(crop)
}

fn hand_eye(cfg: &Config, path: &Path) -> Result<Mount, FieldError> {
    let file = |e: transform_file::TransformFileError| FieldError::File(e.to_string());
    Ok(match cfg.camera.mount {
        Mode::EyeInHand => {
            Mount::EyeInHand(transform_file::read::<Camera, Flange>(path).map_err(file)?)
        }
        Mode::EyeToHand => {
            Mount::EyeToHand(transform_file::read::<Camera, Base>(path).map_err(file)?)
        }
    })
}

/// The field's stereo camera, of either kind `[hardware] camera` names.
enum FieldCamera {
    Gige(Box<GigeStereo>),
    Zed2(Box<Zed2Camera>),
}

impl StereoCamera for FieldCamera {
    fn calibration(&self) -> &StereoCalibration {
        match self {
            FieldCamera::Gige(c) => c.calibration(),
            FieldCamera::Zed2(c) => c.calibration(),
        }
    }

    fn next_pair(&mut self) -> Result<StereoFrame, CameraError> {
        match self {
            FieldCamera::Gige(c) => c.next_pair(),
            FieldCamera::Zed2(c) => c.next_pair(),
        }
    }
}

/// Capture buffers of a ZED 2 in the field: the runner takes one pair a capture, and the driver
/// passes over every frame exposed before the capture was asked for ([`Zed2Camera`]'s
/// `next_pair`), so a deeper queue would only hold frames it throws away.
const ZED2_BUFFERS: u32 = 2;

/// How often the IMU's thread hands what came to the recording: one batch a period.
const IMU_BATCH: Duration = Duration::from_millis(50);

/// A camera's IMU: its node and its stream.
struct Imu {
    node: PathBuf,
    stream: ImuStream,
}

/// The camera's IMU read through the run on a thread of its own: counted for the report and, when
/// the run is recorded, written to `/imu`.
struct ImuRun {
    stop: Arc<AtomicBool>,
    /// Taken by [`ImuRun::finish`]; a run that fails before it leaves the thread to stop alone.
    thread: Option<std::thread::JoinHandle<ImuReport>>,
}

impl Drop for ImuRun {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

impl ImuRun {
    /// Starts reading. The samples are stamped on the frames' clock (CLOCK_MONOTONIC); `clock`
    /// is the runner's, which the recording's stamps are on.
    fn start(
        imu: Imu,
        recorder: Option<Recorder>,
        clock: &SystemClock,
    ) -> Result<Self, FieldError> {
        // What came between the camera's opening and now predates the runner's clock, which the
        // recording cannot stamp: the IMU is reported from here on.
        imu.stream
            .drain()
            .map_err(|e| FieldError::File(e.to_string()))?;
        let offset_s = monotonic_s() - clock.now();
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("imu".into())
                .spawn(move || read_imu(&imu, recorder.as_ref(), offset_s, &stop))
                .map_err(|e| FieldError::File(format!("IMU thread: {e}")))?
        };
        Ok(Self {
            stop,
            thread: Some(thread),
        })
    }

    fn finish(mut self) -> Result<ImuReport, FieldError> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .take()
            .and_then(|t| t.join().ok())
            .ok_or_else(|| FieldError::File("the IMU thread panicked".into()))
    }
}

/// Reads `imu` until `stop` (or the stream ends), recording each sample at its time on the
/// runner's clock (its host time less `offset_s`).
fn read_imu(imu: &Imu, recorder: Option<&Recorder>, offset_s: f64, stop: &AtomicBool) -> ImuReport {
    let mut tally = ImuTally::default();
    let mut ended = None;
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(IMU_BATCH);
        match imu.stream.drain() {
            Ok(samples) => {
                samples.iter().for_each(|s| tally.sample(s));
                if let Some(r) = recorder {
                    let stamped: Vec<_> = samples
                        .iter()
                        .map(|s| (s.host_s - offset_s, s.sample))
                        .collect();
                    r.imu(&stamped);
                }
            }
            Err(e) => {
                ended = Some(e.to_string());
                break;
            }
        }
    }
    let summary = tally.summary();
    let stats = imu.stream.stats();
    ImuReport {
        node: imu.node.display().to_string(),
        samples: summary.samples,
        rate_mcu_hz: summary.rate_mcu_hz,
        rate_host_hz: summary.rate_host_hz,
        missed: stats.missed,
        overflowed: stats.overflowed,
        ended,
    }
}

/// The IMU beside a ZED 2 (its sensor MCU's hidraw node), started.
fn open_imu(cfg: &Config, camera: &Zed2Camera) -> Result<Imu, FieldError> {
    let found = camera.found();
    let refuse = |why: String| invalid(cfg, "hardware.camera", found.video.display(), why);
    let node = found
        .hidraw
        .clone()
        .ok_or_else(|| refuse("no sensor MCU (hidraw node) beside it".into()))?;
    let firmware = u16::from_str_radix(&found.firmware, 16)
        .map_err(|_| refuse(format!("firmware {:?}: not 4 hex digits", found.firmware)))?;
    let stream = ImuStream::open(&node, firmware).map_err(|e| refuse(e.to_string()))?;
    Ok(Imu { node, stream })
}

fn open_camera(
    cfg: &Config,
    hw: &HardwareConfig,
) -> Result<(FieldCamera, Option<Imu>), FieldError> {
    let timeout = Duration::from_secs_f64(cfg.sequence.timeouts_s.capture);
    match &hw.camera {
        CameraHardware::GigeStereo {
            left,
            right,
            calibration,
            pixel_format,
        } => {
            let cal =
                files::load(calibration, None).map_err(|e| FieldError::File(e.to_string()))?;
            let address = |field: &str, s: &str| {
                gige::parse_address(s).map_err(|why| invalid(cfg, field, s, why))
            };
            let (l, r) = (
                address("hardware.camera.left", left)?,
                address("hardware.camera.right", right)?,
            );
            let settings = [
                ("Width", Setting::Int(i64::from(cal.left.width))),
                ("Height", Setting::Int(i64::from(cal.left.height))),
                ("PixelFormat", Setting::Enum(pixel_format.clone())),
            ];
            GigeStereo::open(l, r, &settings, cal, PAIRING_TOLERANCE_S, timeout)
                .map(|c| (FieldCamera::Gige(Box::new(c)), None))
                .map_err(|e| {
                    invalid(
                        cfg,
                        "hardware.camera",
                        format!("{left}, {right}"),
                        e.to_string(),
                    )
                })
        }
        CameraHardware::Zed2 {
            device,
            calibration_dir,
            sysfs,
            ..
        } => {
            // Checked by Config::validate; read again here for their values.
            let (mode, serial) = cfg.zed2(&hw.camera)?.expect("a zed2 camera");
            let (select, field, value) = match (serial, device) {
                (Some(s), _) => (Select::Serial(s), "hardware.camera.serial", s.to_string()),
                (None, Some(d)) => (
                    Select::Device(d.clone()),
                    "hardware.camera.device",
                    d.display().to_string(),
                ),
                (None, None) => (Select::First, "hardware.camera.kind", "zed2".to_string()),
            };
            // A node named by its path is looked for in its own folder.
            let dev = device
                .as_deref()
                .and_then(Path::parent)
                .map_or_else(|| Roots::default().dev, Path::to_path_buf);
            let config = Zed2Config {
                roots: Roots {
                    sys: sysfs.clone(),
                    dev,
                },
                select,
                mode,
                calibration: Calibration::Search(calibration_dir.iter().cloned().collect()),
                buffers: ZED2_BUFFERS,
                timeout,
            };
            let camera =
                Zed2Camera::open(&config).map_err(|e| invalid(cfg, field, value, e.to_string()))?;
            let imu = open_imu(cfg, &camera)?;
            Ok((FieldCamera::Zed2(Box::new(camera)), Some(imu)))
        }
        CameraHardware::Sim => Err(invalid(
            cfg,
            "hardware.camera.kind",
            "sim",
            "the virtual rig is harvester sim's; harvester run drives gige-stereo or zed2".into(),
        )),
    }
}

/// Runs a harvest on the hardware of `cfg`.
pub fn run(cfg: &Config, opts: &FieldOptions) -> Result<FieldRun, FieldError> {
    let hw = cfg.hardware.as_ref().ok_or_else(|| {
        invalid(
            cfg,
            "hardware",
            "missing",
            "harvester run needs the [hardware] it drives (camera, arm, tool, hand_eye)".into(),
        )
    })?;
    let crop = crop_of(cfg, opts)?;
    let truth = match &opts.truth {
        Some(path) => Some(Truth {
            file: path.display().to_string(),
            centres: surveyed(path, crop)?,
        }),
        None => None,
    };
    let crop_cfg = *cfg.crop_config(crop).expect("checked by crop_of");
    let model = ArmModel::load(hw.arm.model()).map_err(|e| FieldError::File(e.to_string()))?;
    let hand_eye = hand_eye(cfg, &hw.hand_eye)?;
    let supervisor = crate::supervisor::Supervisor::for_run(cfg, &model, opts.reduced_speed)?;
    supervisor
        .check_hand_eye(&hand_eye, &hw.hand_eye.display().to_string())
        .map_err(|e| FieldError::File(e.to_string()))?;
    let ctx = runner::context(
        cfg,
        &crop_cfg,
        &model,
        hand_eye,
        Some(std::sync::Arc::new(supervisor.clone())),
    )?;
    let finder = Finder::new(&cfg.detect, crop).map_err(FieldError::File)?;
    let job = Job {
        cfg,
        opts,
        crop,
        ctx: &ctx,
        finder,
        truth,
    };
    match &hw.arm {
        ArmHardware::Serial { port, baud, .. } => {
            let port_name = port.display().to_string();
            if !port.exists() {
                return Err(invalid(
                    cfg,
                    "hardware.arm.port",
                    &port_name,
                    "no such device".into(),
                ));
            }
            let (camera, imu) = open_camera(cfg, hw)?;
            let link = LinkConfig {
                baud: *baud,
                heartbeat: Heartbeat::Caller(HEARTBEAT_PERIOD),
                ..LinkConfig::default()
            };
            let serial = SerialArm::connect(&port_name, model, link)
                .map_err(|e| invalid(cfg, "hardware.arm.port", &port_name, e.to_string()))?;
            let state_period_s = 1.0 / f64::from(serial.state_hz().max(1));
            let mut serial_tool = serial.tool_handle();
            let arm = SupervisedArm::new(serial, supervisor);
            let link = |a: &SerialArm| {
                let link = a.stats();
                ArmLinkReport {
                    transport: format!("serial protocol on {port_name}"),
                    commands: link.commands,
                    retries: link.retries,
                    timeouts: link.timeouts,
                    crc_rejected: link.crc_rejected,
                    stop_reason: None,
                }
            };
            let linked = Linked {
                name: port_name.clone(),
                state_period_s,
                report: link,
            };
            match hw.tool {
                ToolHardware::Serial => job.harvest((camera, imu), arm, &mut serial_tool, linked),
                ToolHardware::None => job.harvest((camera, imu), arm, &mut NoTool(None), linked),
            }
        }
        ArmHardware::Can {
            bus, nodes, eds, ..
        } => {
            // Both checked by Config::validate; read again here for their values.
            let spec: BusSpec = bus
                .parse()
                .map_err(|why| invalid(cfg, "hardware.arm.bus", bus, why))?;
            let nodes = cfg.can_nodes(nodes)?;
            let (camera, imu) = open_camera(cfg, hw)?;
            let opened = spec
                .open()
                .map_err(|e| invalid(cfg, "hardware.arm.bus", bus, e.to_string()))?;
            let mut config = CanArmConfig::new(nodes);
            config.eds = eds.clone();
            let rate_hz = config.rate_hz;
            let can = CanArm::connect(opened, model, config)
                .map_err(|e| invalid(cfg, "hardware.arm", bus, e.to_string()))?;
            let arm = SupervisedArm::new(can, supervisor);
            let bitrate = spec.bitrate();
            let linked = Linked {
                name: bus.clone(),
                state_period_s: 1.0 / rate_hz,
                report: |a: &CanArm| {
                    let stats = a.stats();
                    let m = &stats.master;
                    ArmLinkReport {
                        transport: format!(
                            "CANopen on {bus} (commands: frames sent; timeouts: TPDOs a cycle \
                             late; crc_rejected: bus and PDO errors; {} SYNCs, bus \
                             load {:.1} %)",
                            m.syncs,
                            stats.summary(rate_hz, bitrate).bus_load_percent
                        ),
                        commands: m.frames_sent,
                        retries: 0,
                        timeouts: stats.late_feedback,
                        crc_rejected: m.bus_errors + m.pdo_errors,
                        stop_reason: a.stop_reason(),
                    }
                },
            };
            // validate_arm refused a serial tool: the CAN bus carries none.
            job.harvest((camera, imu), arm, &mut NoTool(None), linked)
        }
    }
}

/// What a run is, whatever its arm.
struct Job<'a> {
    cfg: &'a Config,
    opts: &'a FieldOptions,
    crop: Crop,
    ctx: &'a crate::sequencer::Context,
    finder: Finder,
    /// The surveyed centres of `--truth`, drawn and scored.
    truth: Option<Truth>,
}

/// The arm's link, as the run's recording and report name it.
struct Linked<F> {
    /// The port or bus.
    name: String,
    /// The period of the arm's state, seconds.
    state_period_s: f64,
    /// The report's account of the link, read at the end.
    report: F,
}

impl Job<'_> {
    /// Brings the arm up and runs the harvest with the camera (and its IMU), the tool and the arm
    /// given.
    fn harvest<A: Arm, T: EndEffector, F: Fn(&A) -> ArmLinkReport>(
        self,
        (camera, imu): (FieldCamera, Option<Imu>),
        mut arm: SupervisedArm<A>,
        tool: &mut T,
        linked: Linked<F>,
    ) -> Result<FieldRun, FieldError> {
        let Job {
            cfg,
            opts,
            crop,
            ctx,
            finder,
            truth,
        } = self;
        let localizer = finder.name();
        let rectification = Rectification::new(camera.calibration());
        let clock = SystemClock::default();
        // The recording's clock is the loop's, offset to UNIX time.
        let origin_ns = crate::recording::wall_ns();
        let recording = match opts.record.resolve(crop.name())? {
            None => None,
            Some(path) => {
                let mut run = BTreeMap::from([
                    ("mode".to_string(), "run".to_string()),
                    ("crop".to_string(), crop.name().to_string()),
                    ("config".to_string(), cfg.source.clone()),
                    ("localizer".to_string(), localizer.clone()),
                    ("arm".to_string(), linked.name.clone()),
                ]);
                if let Some(m) = &cfg.detect.model {
                    // Absolute, so that a replay finds it from anywhere.
                    let m = m.canonicalize().unwrap_or_else(|_| m.clone());
                    run.insert("model".to_string(), m.display().to_string());
                }
                let cal = camera.calibration();
                let model = (arm.inner().model(), linked.state_period_s);
                let mut setup =
                    Setup::for_run(path, origin_ns, cfg, model, (cal, &rectification), run);
                setup.view = opts.view;
                setup.imu = imu.is_some();
                setup.truth = truth.as_ref().map_or_else(Vec::new, |t| t.centres.clone());
                Some(Recording::start(setup)?)
            }
        };
        let period = cfg.sequence.control_period_s;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .map_err(|e| FieldError::File(format!("async runtime: {e}")))?;
        // From before the bring-up: the IMU's queue holds seconds, not a slow homing.
        let imu = imu
            .map(|i| ImuRun::start(i, recording.as_ref().map(Recording::recorder), &clock))
            .transpose()?;
        runtime.block_on(runner::bring_up(&mut arm, &clock, period))?;

        catch_stop_signals(&runtime)?;
        let run_opts = RunOptions {
            crop,
            period_s: period,
            capture_cost_s: None,
            limit_s: clock.now() + LIMIT_S,
            interrupts: Some(&INTERRUPTS),
            state_period_s: linked.state_period_s,
            arm_reads: ArmReads::Stream,
            recorder: recording.as_ref().map(Recording::recorder),
        };
        let started = clock.now();
        let mut capture = Background::new(
            runtime.handle().clone(),
            camera,
            finder,
            std::sync::Arc::new(rectification),
        );
        let mut partial = opts.report.clone().map(|path| IncrementalReport {
            path,
            crop,
            cfg,
            localizer: &localizer,
            clock: &clock,
            truth: truth.as_ref(),
            started,
            attempts: Vec::new(),
            failed: None,
        });
        let observer: &mut dyn runner::Observer = match &mut partial {
            Some(p) => p,
            None => &mut (),
        };
        let outcome = runtime.block_on(runner::run(
            ctx,
            Hardware {
                arm: &mut arm,
                tool,
                capture: &mut capture,
            },
            &clock,
            &run_opts,
            observer,
        ));
        let partial_failed = partial.and_then(|p| p.failed);
        // A capture job stuck in its driver (the run ended on it) is not waited for.
        drop(capture);
        runtime.shutdown_background();
        let imu = imu.map(ImuRun::finish).transpose()?;
        let outcome = outcome?;
        let refusals = arm.stats();
        let seconds = clock.now() - started;
        let report = report(
            crop,
            cfg,
            &outcome,
            seconds,
            &localizer,
            (linked.report)(arm.inner()),
            SupervisorReport {
                forwarded: refusals.forwarded,
                capped: refusals.capped,
                refused: refusals.refused,
                reduced_speed: opts.reduced_speed
                    || cfg.safety.as_ref().is_some_and(|s| s.reduced_speed),
            },
            truth.as_ref(),
            imu,
        );
        if let Some(why) = partial_failed {
            return Err(FieldError::File(why));
        }
        if let Some(r) = recording {
            let failed = r.recorder().failure();
            let path = r.path().display().to_string();
            let json =
                serde_json::to_string(&report).map_err(|e| FieldError::File(e.to_string()))?;
            let written = r.finish(Some(json));
            if let Some(why) = failed {
                return Err(RecordingError::Write { path, why }.into());
            }
            written?;
        }
        Ok(FieldRun {
            report,
            signal: INTERRUPTS.signal(),
        })
    }
}

fn breakdown(s: Split, over: f64) -> Breakdown {
    Breakdown {
        capture_s: s.capture_s / over,
        perception_s: s.perception_s / over,
        motion_s: s.motion_s / over,
        tool_s: s.tool_s / over,
    }
}

/// The surveyed centres a run is scored against, and the file they came from.
struct Truth {
    file: String,
    centres: Vec<[f64; 3]>,
}

#[allow(clippy::too_many_arguments)]
fn report(
    crop: Crop,
    cfg: &Config,
    run: &runner::RunOutcome,
    seconds: f64,
    localizer: &str,
    arm_link: ArmLinkReport,
    supervisor: SupervisorReport,
    truth: Option<&Truth>,
    imu: Option<ImuReport>,
) -> RunReport {
    let per_target: Vec<RunRow> = run
        .attempts
        .iter()
        .map(|a| {
            let measured: [f64; 3] = a.measured.coords().into();
            let true_centre =
                truth.and_then(|t| crate::report::nearest_truth(&t.centres, measured));
            RunRow {
                truth_base_mm: true_centre.map(|t| t.map(|v| v * 1e3)),
                truth_error_mm: true_centre.map(|t| {
                    (nalgebra::Vector3::from(t) - nalgebra::Vector3::from(measured)).norm() * 1e3
                }),
                measured_base_mm: (a.measured.coords() * 1e3).into(),
                measured_radius_mm: a.radius.map(|r| r * 1e3),
                outcome: match &a.outcome {
                    Outcome::Picked => "picked".to_string(),
                    Outcome::Missed(why) => format!("missed: {why}"),
                    Outcome::Skipped(why) => format!("skipped: {why}"),
                },
                cycle_s: a.cycle_s,
                motion_s: a.split.motion_s,
                tool_s: a.split.tool_s,
                remeasure: a.remeasured.as_ref().map(RemeasureRow::from),
            }
        })
        .collect();
    let count = |f: fn(&Outcome) -> bool| run.attempts.iter().filter(|a| f(&a.outcome)).count();
    let picked = count(|o| matches!(o, Outcome::Picked));
    let missed = count(|o| matches!(o, Outcome::Missed(_)));
    let attempted = picked + missed;
    RunReport {
        crop: crop.name().to_string(),
        targets: run.attempts.len(),
        attempted,
        picked,
        missed,
        skipped: count(|o| matches!(o, Outcome::Skipped(_))),
        seconds,
        cycle_s_per_target: (attempted > 0).then(|| seconds / attempted as f64),
        per_target_split: (attempted > 0).then(|| breakdown(run.split, attempted as f64)),
        split: breakdown(run.split, 1.0),
        localizer: localizer.to_string(),
        mount: cfg.camera.mount.to_string(),
        ended: run.ended.clone(),
        arm_link,
        supervisor,
        remeasure: RemeasureSummary::of(per_target.iter().filter_map(|r| r.remeasure.as_ref())),
        notes: run.notes.clone(),
        truth: truth.map(|t| TruthScore::of(&t.file, t.centres.len(), &per_target)),
        imu,
        per_target,
    }
}
