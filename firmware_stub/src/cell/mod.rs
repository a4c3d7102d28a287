//! `firmware_stub cell`: the far end of a whole robot cell in one process, over real links.
//!
//! - the arm controller firmware of `firmware_stub arm` on a pty (`--arm-pty LINK`), its motion on
//!   wall time (`--time-scale K` faster), with the link's impairments and fault schedule;
//! - two emulated GigE Vision cameras (`--cameras LEFT,RIGHT`), the ZED 2 HD rig's two eyes, which
//!   on each trigger render the virtual row from where the rig is at that moment ([`head`]); or, with
//!   `--zed2 ROOT`, that rig as one emulated ZED 2 ([`crate::zed2`]: its nodes under ROOT, reached
//!   through the shim), free-running in the mode the host asks at hd720, each frame exposed from
//!   where the rig is at its start and sent once rendered, its sensor MCU streaming IMU reports;
//! - the crop row with its ground truth (`--truth`), and the tool on the arm's flange, driven over
//!   the arm's link, which takes a target only when the TCP is really at it ([`tool`]: the world's
//!   rule, handed to the firmware as its tool effect);
//! - a referee ([`referee`]) that watches the arm against the cell's own envelope ([`envelope`])
//!   and writes its verdict (`--referee`) when the cell is stopped (SIGINT or SIGTERM).
//!
//! Everything shares one arm ([`crate::arm::VirtualArm`]): the firmware moves it, the cameras and
//! the referee read it. `--seed` seeds the row, the render noise, the link's and the cameras'
//! damage. Readiness: one line a link on stdout, flushed, once all of them are up:
//! `arm: /dev/pts/N -> LINK`, `camera left: ADDR`, `camera right: ADDR` (with `--zed2`:
//! `camera zed2: VIDEO_NODE serial N`, `imu zed2: HIDRAW_NODE`).

pub mod envelope;
pub mod head;
pub mod referee;
pub mod tool;

use crate::arm::VirtualArm;
use crate::controller::impair::Latency;
use crate::controller::{
    Announce, ArmServeArgs, Controller, ScaledClock, parse_disconnect, seconds,
};
use crate::effector::{WorldTool, capture_tolerance};
use crate::gige::pattern::Format;
use crate::gige::scene::Side;
use crate::gige::{Camera, GigeCameraArgs};
use crate::render::{RenderOptions, StereoRenderer};
use crate::rig::Mount;
use crate::world::{Light, RowConfig, World};
use crate::zed2::device::{Product, Scene};
use crate::zed2::{Emulator, Zed2Args};
use anyhow::{Context, anyhow, bail};
use drivers::arm::{ArmModel, MotionStatus};
use drivers::camera::StereoCalibration;
use drivers::camera::files::{ZedResolution, zed};
use drivers::camera::gige::parse_address;
use drivers::clock::Clock;
use drivers::crop::Crop;
use drivers::pose::PoseMmDeg;
use envelope::Envelope;
use handeye::Transform;
use nalgebra::Isometry3;
use referee::{Referee, SAMPLE_PERIOD, Sample, Verdict};
use std::io::Write;
use std::net::{SocketAddr, SocketAddrV4};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The camera on the flange, camera -> flange: control/default.toml's `true_mount`, a bracket
/// 100 mm behind and 100 mm below the flange face looking along the tool.
const EYE_IN_HAND_MM: [f64; 3] = [0.0, 100.0, -100.0];
const EYE_IN_HAND_RPY_DEG: [f64; 3] = [0.3, -0.2, 0.1];
/// The camera fixed in the cell, camera -> base: where `firmware_stub render` puts it, 80 mm in
/// front of the base axis at 460 mm, looking along base +x (image x along -y, image y along -z).
const EYE_TO_HAND_MM: [f64; 3] = [80.0, 0.0, 460.0];
const EYE_TO_HAND_RPY_DEG: [f64; 3] = [-90.0, 0.0, -90.0];
/// The cameras' free-running rate, Hz (the ZED 2's HD rate); a triggered pair is not bound by it.
const CAMERA_FPS: f32 = 30.0;

/// `firmware_stub cell` options.
#[derive(clap::Args, Debug, Clone)]
pub struct CellArgs {
    /// Serve the arm controller on a new pty and point this symbolic link at it.
    #[arg(long, value_name = "LINK")]
    pub arm_pty: PathBuf,
    /// The left and right cameras' GVCP addresses, IPV4[:PORT],IPV4[:PORT] (port 3956 unless
    /// given), e.g. 127.0.0.2,127.0.0.3 or 127.0.0.1:40001,127.0.0.1:40002.
    #[arg(long, value_name = "LEFT,RIGHT", value_parser = parse_cameras, required_unless_present = "zed2")]
    pub cameras: Option<(SocketAddrV4, SocketAddrV4)>,
    /// Instead of the GigE pair: the rig as one emulated ZED 2, its nodes, sysfs tree and shim
    /// under ROOT (`firmware_stub zed2 --root`'s layout).
    #[arg(
        long,
        value_name = "ROOT",
        conflicts_with = "cameras",
        requires = "zed2_conf"
    )]
    pub zed2: Option<PathBuf>,
    /// The emulated ZED 2's factory calibration, `SN<serial>.conf`: the rig the cell renders
    /// through, and the serial the unit reports.
    #[arg(long, value_name = "FILE")]
    pub zed2_conf: Option<PathBuf>,
    /// The camera mount's translation, mm: camera -> flange, or camera -> base with
    /// --eye-to-hand [default: 0 100 -100 on the flange (control/default.toml's true_mount),
    /// 80 0 460 fixed].
    #[arg(long, num_args = 3, value_names = ["X", "Y", "Z"], allow_negative_numbers = true)]
    pub mount_mm: Option<Vec<f64>>,
    /// The camera mount's rotation, roll pitch yaw in degrees (R = Rz(yaw) Ry(pitch) Rx(roll))
    /// [default: 0.3 -0.2 0.1 on the flange, -90 0 -90 fixed: looking along base +x].
    #[arg(long, num_args = 3, value_names = ["R", "P", "Y"], allow_negative_numbers = true)]
    pub mount_rpy_deg: Option<Vec<f64>>,
    /// The cameras are fixed in the cell, not on the flange.
    #[arg(long)]
    pub eye_to_hand: bool,
    /// The arm's model file (drivers::arm::model_file) [default: the built-in 700 mm arm].
    #[arg(long, value_name = "FILE")]
    pub arm_model: Option<PathBuf>,
    /// The crop of the row: tomato, sugarcane, goji or camellia.
    #[arg(long, default_value = "tomato")]
    pub crop: Crop,
    /// Targets in the row.
    #[arg(long, default_value_t = 12)]
    pub targets: usize,
    /// Seeds everything random: the row, the render noise, the arm link's and the cameras' damage.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// The light over the row: sun or shade.
    #[arg(long, default_value = "sun", value_parser = parse_light)]
    pub light: Light,
    /// Write the row's ground truth here at start (JSON: crop, seed, each target's id, centre in
    /// base mm, radius mm).
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    /// The cell's safety envelope the referee judges every motion against (TOML).
    #[arg(long, value_name = "FILE")]
    pub envelope: Option<PathBuf>,
    /// Write the referee's verdict here (JSON) when the cell stops.
    #[arg(long, value_name = "FILE")]
    pub referee: Option<PathBuf>,
    /// Motion runs K times faster than real time.
    #[arg(long, default_value_t = 1.0, value_name = "K")]
    pub time_scale: f64,
    /// Arm link: probability that an outgoing frame has one bit flipped.
    #[arg(long, default_value_t = 0.0, value_name = "RATE")]
    pub corrupt: f64,
    /// Arm link: probability that an outgoing frame is dropped.
    #[arg(long, default_value_t = 0.0, value_name = "RATE")]
    pub drop: f64,
    /// Arm link: delay of outgoing frames, MS[:JITTER_MS].
    #[arg(long, default_value = "0")]
    pub latency: Latency,
    /// Cameras: probability that a stream packet's first transmission is dropped (0 to 0.5).
    #[arg(long, default_value_t = 0.0, value_name = "RATE")]
    pub loss: f64,
    /// Latch the e-stop this many seconds after start.
    #[arg(long, value_name = "S", value_parser = seconds)]
    pub estop_at: Option<f64>,
    /// The cameras stop answering GVCP and stop streaming (the ZED 2 is unplugged) this many
    /// seconds after start.
    #[arg(long, value_name = "S", value_parser = seconds)]
    pub camera_loss_at: Option<f64>,
    /// Pull the arm's cable this many seconds after start, for DOWN seconds (default 1): S[:DOWN].
    #[arg(long, value_name = "S[:DOWN]", value_parser = parse_disconnect)]
    pub disconnect_at: Option<(f64, f64)>,
    /// Renderer samples per pixel along each axis.
    #[arg(long, default_value_t = 2)]
    pub supersample: u32,
}

fn parse_cameras(s: &str) -> Result<(SocketAddrV4, SocketAddrV4), String> {
    let one = |a: &str| match parse_address(a.trim())? {
        SocketAddr::V4(v4) => Ok(v4),
        SocketAddr::V6(v6) => Err(format!("{v6}: an IPv4 address")),
    };
    let (l, r) = s
        .split_once(',')
        .ok_or_else(|| format!("{s:?}: expected two addresses, LEFT,RIGHT"))?;
    let (l, r) = (one(l)?, one(r)?);
    if l == r {
        return Err(format!("{s:?}: the two cameras need two addresses"));
    }
    Ok((l, r))
}

fn parse_light(s: &str) -> Result<Light, String> {
    match s {
        "sun" => Ok(Light::Sun),
        "shade" => Ok(Light::Shade),
        _ => Err(format!("{s:?}: expected sun or shade")),
    }
}

/// A pose from millimetres and roll-pitch-yaw degrees.
fn pose(xyz_mm: [f64; 3], rpy_deg: [f64; 3]) -> Isometry3<f64> {
    PoseMmDeg { xyz_mm, rpy_deg }.isometry()
}

impl CellArgs {
    /// Where the cameras are.
    fn mount(&self) -> anyhow::Result<Mount> {
        let (xyz, rpy) = if self.eye_to_hand {
            (EYE_TO_HAND_MM, EYE_TO_HAND_RPY_DEG)
        } else {
            (EYE_IN_HAND_MM, EYE_IN_HAND_RPY_DEG)
        };
        let three = |name: &str, v: &Option<Vec<f64>>, default: [f64; 3]| match v.as_deref() {
            None => Ok(default),
            Some(v) => match <[f64; 3]>::try_from(v) {
                Ok(v) if v.iter().all(|x| x.is_finite()) => Ok(v),
                _ => Err(anyhow!("{name} {v:?}: three finite numbers")),
            },
        };
        let xyz = three("--mount-mm", &self.mount_mm, xyz)?;
        let rpy = three("--mount-rpy-deg", &self.mount_rpy_deg, rpy)?;
        let p = pose(xyz, rpy);
        Ok(if self.eye_to_hand {
            Mount::EyeToHand(Transform::from_isometry(p))
        } else {
            Mount::EyeInHand(Transform::from_isometry(p))
        })
    }

    /// The arm controller's options.
    fn arm(&self) -> ArmServeArgs {
        ArmServeArgs {
            pty: true,
            link: Some(self.arm_pty.clone()),
            device: None,
            time_scale: self.time_scale,
            corrupt: self.corrupt,
            drop: self.drop,
            latency: self.latency,
            fault_at: None,
            estop_at: self.estop_at,
            disconnect_at: self.disconnect_at,
            rate: 125,
            seed: self.seed,
        }
    }

    /// One camera's options: the ZED 2 HD eye's sensor, RGB8 at power-up.
    fn camera(
        &self,
        (left, right): (SocketAddrV4, SocketAddrV4),
        side: Side,
        (w, h): (u32, u32),
    ) -> GigeCameraArgs {
        let (addr, name, n) = match side {
            Side::Left => (left, "Left", 1),
            Side::Right => (right, "Right", 2),
        };
        GigeCameraArgs {
            addr: *addr.ip(),
            port: addr.port(),
            width: w,
            height: h,
            pixel_format: Format::Rgb8,
            fps: CAMERA_FPS,
            loss: self.loss,
            // Each camera's own loss draws (and MAC address), both from --seed.
            seed: self.seed.wrapping_mul(2).wrapping_add(n),
            first_block_id: 1,
            scene: None,
            scene_seed: self.seed,
            scene_side: side,
            model: format!("Harvester-Cell-ZED2-{name}"),
            serial: format!("CELL{}-{}", self.seed % 10_000, &name[..1]),
        }
    }
}

/// `--zed2-conf`: the serial its name gives, and its HD rig.
fn zed2_conf(path: &Path) -> anyhow::Result<(u32, StereoCalibration)> {
    let serial = path
        .file_name()
        .and_then(|n| n.to_str())
        .and_then(|n| n.strip_prefix("SN")?.strip_suffix(".conf")?.parse().ok())
        .with_context(|| {
            format!(
                "--zed2-conf {}: a factory calibration is named SN<serial>.conf",
                path.display()
            )
        })?;
    let text =
        std::fs::read_to_string(path).with_context(|| format!("--zed2-conf {}", path.display()))?;
    let rig = zed::parse(path, &text, ZedResolution::Hd)?;
    Ok((serial, rig))
}

/// The cell's camera: the GigE pair or the ZED 2.
enum Eyes {
    Gige(Arc<[Camera; 2]>),
    Zed2 { emulator: Emulator, serial: u32 },
}

impl Eyes {
    /// The camera lost: the GigE pair stops answering, the ZED 2 is unplugged.
    fn lose(&self) {
        match self {
            Eyes::Gige(cameras) => cameras.iter().for_each(Camera::lose),
            Eyes::Zed2 { emulator, .. } => emulator.unplug(),
        }
    }
}

/// Locks a mutex whose holder may have panicked (the data is still consistent for our uses).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// A running cell; stopped by [`Cell::stop`] (or when dropped).
pub struct Cell {
    start: Instant,
    /// `arm: /dev/pts/N -> LINK`.
    arm_line: String,
    link: PathBuf,
    eyes: Arc<Eyes>,
    referee: Arc<Mutex<Referee>>,
    /// Stops the arm controller and the camera-loss schedule.
    stop: Arc<AtomicBool>,
    /// Stops the referee, after the controller.
    stop_referee: Arc<AtomicBool>,
    controller: Option<JoinHandle<anyhow::Result<()>>>,
    referee_thread: Option<JoinHandle<()>>,
    schedule: Option<JoinHandle<()>>,
}

impl Cell {
    /// Builds the row, writes the truth, opens every link and starts serving them.
    pub fn start(args: &CellArgs) -> anyhow::Result<Self> {
        let mount = args.mount()?;
        let model = match &args.arm_model {
            Some(path) => ArmModel::load(path)?,
            None => ArmModel::default_700mm(),
        };
        let envelope = args
            .envelope
            .as_deref()
            .map(|p| Envelope::load(p).map(|e| (p.display().to_string(), e)))
            .transpose()?;
        let mut row = RowConfig::new(args.crop, args.targets, args.seed);
        row.light = args.light;
        let world = World::generate(&row).with_context(|| {
            format!(
                "--crop {} --targets {} --seed {}",
                args.crop.name(),
                args.targets,
                args.seed
            )
        })?;
        if let Some(path) = &args.truth {
            let doc = crate::truth::document(&world, args.seed);
            write_json(path, &doc).with_context(|| format!("--truth {}", path.display()))?;
        }
        let world = Arc::new(Mutex::new(world));
        let zed2 = match (&args.zed2, &args.zed2_conf) {
            (Some(root), Some(conf)) => Some((root, zed2_conf(conf)?)),
            _ => None,
        };
        let rig = zed2
            .as_ref()
            .map_or_else(StereoCalibration::zed2_hd, |(_, (_, rig))| rig.clone());
        let sensor = (rig.left.width, rig.left.height);
        let options = RenderOptions {
            supersample: args.supersample,
            seed: args.seed,
            ..RenderOptions::default()
        };
        // Its ray tables take seconds to build: before time zero of the fault schedule.
        let renderer = StereoRenderer::new(rig, options);
        let start = Instant::now();
        let clock: Arc<dyn Clock> = Arc::new(ScaledClock::new(start, args.time_scale));
        let arm = VirtualArm::new(model.clone(), clock.clone());
        let camera = match mount {
            Mount::EyeInHand(x) => referee::Camera::OnFlange(*x.isometry()),
            Mount::EyeToHand(_) => referee::Camera::Fixed,
        };
        let referee = Arc::new(Mutex::new(Referee::new(model, envelope, camera)));

        let head = head::Head::new(renderer, Arc::clone(&world), arm.clone(), mount, sensor)?;
        let eyes = Arc::new(match (zed2, args.cameras) {
            (Some((root, (serial, _))), _) => {
                let unit = Zed2Args {
                    root: root.clone(),
                    serial,
                    product: Product::Zed2,
                    firmware: "1523".into(),
                    conf: args.zed2_conf.clone(),
                    crop: args.crop,
                    seed: args.seed,
                    skip_every: 0,
                    imu_report_bytes: None,
                };
                let emulator = Emulator::start(&unit, Scene::Live(head))
                    .with_context(|| format!("--zed2 {}", root.display()))?;
                Eyes::Zed2 { emulator, serial }
            }
            (None, Some(addrs)) => Eyes::Gige(Arc::new([
                Camera::start(
                    &args.camera(addrs, Side::Left, sensor),
                    Some(head.eye(Side::Left)),
                )
                .context("camera left")?,
                Camera::start(
                    &args.camera(addrs, Side::Right, sensor),
                    Some(head.eye(Side::Right)),
                )
                .context("camera right")?,
            ])),
            (None, None) => bail!("--cameras LEFT,RIGHT or --zed2 ROOT"),
        });
        let tool = tool::RefereedTool::new(
            WorldTool::new(Arc::clone(&world), capture_tolerance(args.crop)),
            Arc::clone(&world),
            Arc::clone(&referee),
            start,
        );
        let controller = Controller::open(
            &args.arm(),
            arm.clone(),
            clock,
            start,
            Some(Box::new(tool)),
            Announce::Cell,
        )
        .with_context(|| format!("--arm-pty {}", args.arm_pty.display()))?;
        let arm_line = controller
            .announcement()
            .context("the arm controller names its pty")?;

        let (stop, stop_referee) = (
            Arc::new(AtomicBool::new(false)),
            Arc::new(AtomicBool::new(false)),
        );
        // The referee watches before the firmware runs, so that it sees every latch.
        let referee_thread = {
            let (stop, referee) = (Arc::clone(&stop_referee), Arc::clone(&referee));
            std::thread::Builder::new()
                .name("referee".into())
                .spawn(move || watch(arm, &referee, start, &stop))?
        };
        let serving = {
            let stop = Arc::clone(&stop);
            std::thread::Builder::new()
                .name("arm controller".into())
                .spawn(move || controller.serve(&stop))?
        };
        let schedule = match args.camera_loss_at {
            Some(at) => {
                let (stop, eyes) = (Arc::clone(&stop), Arc::clone(&eyes));
                let at = start + Duration::from_secs_f64(at);
                Some(
                    std::thread::Builder::new()
                        .name("camera loss".into())
                        .spawn(move || {
                            if sleep_until(at, &stop) {
                                eprintln!("cameras lost");
                                eyes.lose();
                            }
                        })?,
                )
            }
            None => None,
        };
        Ok(Self {
            start,
            arm_line,
            link: args.arm_pty.clone(),
            eyes,
            referee,
            stop,
            stop_referee,
            controller: Some(serving),
            referee_thread: Some(referee_thread),
            schedule,
        })
    }

    /// The readiness lines, one a link.
    pub fn links(&self) -> [String; 3] {
        let [first, second] = match &*self.eyes {
            Eyes::Gige(cameras) => [
                format!("camera left: {}", cameras[0].address()),
                format!("camera right: {}", cameras[1].address()),
            ],
            Eyes::Zed2 { emulator, serial } => [
                format!(
                    "camera zed2: {} serial {serial}",
                    emulator.nodes.video.display()
                ),
                format!("imu zed2: {}", emulator.nodes.hidraw.display()),
            ],
        };
        [self.arm_line.clone(), first, second]
    }

    /// Wall seconds since the cell started.
    pub fn elapsed_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Whether the arm controller's loop has ended (its line failed for good).
    pub fn controller_ended(&self) -> bool {
        self.controller.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// The referee's verdict so far.
    pub fn verdict(&self) -> Verdict {
        lock(&self.referee).verdict()
    }

    /// Stops every link and the referee; the verdict, and the error that ended the arm
    /// controller's loop early, if any.
    pub fn stop(mut self) -> (Verdict, anyhow::Result<()>) {
        let result = self.halt();
        (self.verdict(), result)
    }

    fn halt(&mut self) -> anyhow::Result<()> {
        self.stop.store(true, Ordering::Relaxed);
        let ended = match self.controller.take().map(JoinHandle::join) {
            None | Some(Ok(Ok(()))) => Ok(()),
            Some(Ok(Err(e))) => Err(e.context("arm controller")),
            Some(Err(_)) => Err(anyhow!("the arm controller's thread panicked")),
        };
        // The pty is gone with the controller; a link left to it could name another's pty later.
        if self.link.is_symlink() {
            let _ = std::fs::remove_file(&self.link);
        }
        // The firmware has stopped: the referee's last sample sees all it did.
        self.stop_referee.store(true, Ordering::Relaxed);
        for t in [self.schedule.take(), self.referee_thread.take()]
            .into_iter()
            .flatten()
        {
            let _ = t.join();
        }
        ended
    }
}

impl Drop for Cell {
    fn drop(&mut self) {
        let _ = self.halt();
    }
}

/// Sleeps until `at` or until `stop` is set; whether `at` came.
fn sleep_until(at: Instant, stop: &AtomicBool) -> bool {
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if now >= at {
            return true;
        }
        std::thread::sleep((at - now).min(Duration::from_millis(20)));
    }
    false
}

/// The referee's eyes: samples the arm every [`SAMPLE_PERIOD`] of wall time until `stop`, and
/// once more after it (the firmware has stopped by then: nothing it did goes unseen).
fn watch(arm: VirtualArm, referee: &Mutex<Referee>, start: Instant, stop: &AtomicBool) {
    let sample = || {
        let (s, moves) = arm.observe();
        Sample {
            t_s: start.elapsed().as_secs_f64(),
            joints: s.joints,
            moving: s.motion == MotionStatus::Moving,
            estop: s.estop,
            protective_stop: s.protective_stop,
            fault: s.fault,
            moves,
        }
    };
    let mut next = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        lock(referee).observe(sample());
        // A fixed-rate schedule; after a stall of this thread, on from now, not in a burst.
        next = (next + SAMPLE_PERIOD).max(Instant::now());
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    lock(referee).observe(sample());
}

/// Writes `doc` to `path` whole: into a temporary file beside it, then renamed over it, so that a
/// reader never sees half a file.
fn write_json(path: &Path, doc: &impl serde::Serialize) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(doc)?;
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".part");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, text + "\n").with_context(|| tmp.display().to_string())?;
    std::fs::rename(&tmp, path).with_context(|| path.display().to_string())?;
    Ok(())
}

/// `firmware_stub cell`: serves until SIGINT or SIGTERM, then writes the verdict and exits 0; if
/// the arm's line fails for good, writes the verdict and fails.
pub fn run(args: CellArgs) -> anyhow::Result<()> {
    use nix::sys::signal::{SigSet, Signal};
    // Blocked here, before any thread exists, so that every thread inherits the mask and the
    // signals wait for the one thread that takes them.
    let mut signals = SigSet::empty();
    signals.add(Signal::SIGINT);
    signals.add(Signal::SIGTERM);
    signals
        .thread_block()
        .context("blocking SIGINT and SIGTERM")?;
    let cell = Cell::start(&args)?;
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            if let Ok(sig) = signals.wait() {
                let _ = tx.send(sig);
            }
        })?;
    let mut out = std::io::stdout().lock();
    for line in cell.links() {
        writeln!(out, "{line}")?;
    }
    out.flush()?;
    drop(out);
    let signal = loop {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(sig) => break Some(sig),
            Err(_) if cell.controller_ended() => break None,
            Err(_) => {}
        }
    };
    let (verdict, ended) = cell.stop();
    if let Some(path) = &args.referee {
        write_json(path, &verdict).with_context(|| format!("--referee {}", path.display()))?;
    }
    match signal {
        Some(sig) => {
            eprintln!("{sig}: cell stopped");
            ended
        }
        None => ended.and(Err(anyhow!("the arm controller stopped"))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    #[test]
    fn the_fixed_camera_by_default_looks_along_base_x_from_firmware_stub_renders_place() {
        let p = pose(EYE_TO_HAND_MM, EYE_TO_HAND_RPY_DEG);
        let want = Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        let got = p.rotation.to_rotation_matrix().into_inner();
        assert!((got - want).abs().max() < 1e-12, "{got}");
        assert!((p.translation.vector - nalgebra::Vector3::new(0.08, 0.0, 0.46)).norm() < 1e-12);
    }

    #[test]
    fn camera_addresses_take_the_standard_port_unless_given() {
        let (l, r) = parse_cameras("127.0.0.2,127.0.0.3:4000").unwrap();
        assert_eq!(l.to_string(), "127.0.0.2:3956");
        assert_eq!(r.to_string(), "127.0.0.3:4000");
        assert!(parse_cameras("127.0.0.2").is_err());
        assert!(parse_cameras("127.0.0.2,127.0.0.2:3956").is_err());
        assert!(parse_cameras("127.0.0.2,nowhere.invalid").is_err());
    }
}
