//! `harvester camera`: GigE Vision cameras through our own client ([`drivers::camera::gige`]) and
//! ZED 2 / 2i cameras over V4L2 ([`drivers::camera::zed2`]).
//!
//! `camera list` sends DISCOVERY_CMD (GigE Vision 2.x, 16.1.1) to a given address or the broadcast
//! address and lists who answered, and lists the ZED cameras sysfs shows (with the serial read from
//! each); `camera grab` opens one GigE camera with exclusive privilege, streams `--frames` complete
//! frames (incomplete ones are counted, never saved) and reports the stream's counters, the frame
//! rate and the process's CPU time; `camera grab --zed` does the same with a ZED (frames, dropped,
//! late and incomplete ones, the serial and the factory calibration it loaded).

use anyhow::{Context, bail};
use drivers::camera::StereoCamera;
use drivers::camera::gige::pixel::PixelFormat;
use drivers::camera::gige::{self, GigeCamera};
use drivers::camera::zed2::controls::Setting;
use drivers::camera::zed2::discovery::{self, Roots};
use drivers::camera::zed2::mode::Mode;
use drivers::camera::zed2::sensors::{ImuStream, ImuTally, monotonic_s};
use drivers::camera::zed2::{Calibration, Select, Zed2Camera, Zed2Config};
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct CameraArgs {
    #[command(subcommand)]
    pub command: CameraCmd,
}

#[derive(clap::Subcommand, Debug)]
pub enum CameraCmd {
    /// List the GigE Vision cameras that answer discovery.
    List(ListArgs),
    /// Grab frames from one camera, save them as PNG and print the stream's counters.
    Grab(Box<GrabArgs>),
}

/// Where the ZED cameras are looked for.
#[derive(clap::Args, Debug, Clone)]
pub struct ZedRoots {
    /// The sysfs root ZED cameras are discovered in.
    #[arg(long, default_value = "/sys")]
    pub sysfs: PathBuf,
    /// The folder of the device nodes.
    #[arg(long, default_value = "/dev")]
    pub dev: PathBuf,
}

impl ZedRoots {
    fn roots(&self) -> Roots {
        Roots {
            sys: self.sysfs.clone(),
            dev: self.dev.clone(),
        }
    }
}

#[derive(clap::Args, Debug)]
pub struct ListArgs {
    /// Where to send the GigE Vision discovery: one camera's address, or the camera network's
    /// broadcast address. No default, so that nothing is broadcast on a network nobody named;
    /// without it only ZED cameras are listed.
    #[arg(long)]
    pub address: Option<String>,
    /// How long to collect answers, ms.
    #[arg(long, default_value_t = 500)]
    pub wait_ms: u64,
    /// Print one JSON object: `{"gige": [...], "zed": [...]}`.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub zed: ZedRoots,
}

/// `camera grab --zed`'s options.
#[derive(clap::Args, Debug, Clone)]
pub struct ZedGrabArgs {
    /// Grab from a ZED 2 / 2i over V4L2 instead of a GigE camera.
    #[arg(long)]
    pub zed: bool,
    /// The ZED's video node (default: the first ZED discovered).
    #[arg(long, conflicts_with = "serial")]
    pub device: Option<PathBuf>,
    /// The ZED with this serial number.
    #[arg(long)]
    pub serial: Option<u32>,
    /// Mode: hd2k@15, hd1080@30|15, hd720@60|30|15, vga@100|60|30|15.
    #[arg(long, default_value = "hd720@30")]
    pub mode: String,
    /// Grab for this long, counted from the first frame, instead of --frames, seconds.
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Take --frames pairs one every this many seconds as `harvester run` does (each the first
    /// frame exposed after it is asked for, the camera running free in between), instead of the
    /// stream; reports how long after each ask its frame was exposed.
    #[arg(long, value_name = "S", conflicts_with_all = ["seconds", "imu", "imu_out", "out"])]
    pub every: Option<f64>,
    /// A folder holding SN<serial>.conf (searched before /usr/local/zed/settings); repeatable.
    #[arg(long)]
    pub calibration_dir: Vec<PathBuf>,
    /// The factory calibration file itself.
    #[arg(long, conflicts_with = "calibration_dir")]
    pub calibration: Option<PathBuf>,
    /// A camera setting, NAME=VALUE (brightness, contrast, saturation, hue, sharpness, gamma,
    /// exposure, gain, auto-exposure-gain, white-balance, auto-white-balance); repeatable.
    #[arg(long = "set")]
    pub settings: Vec<String>,
    /// Read the sensor MCU (IMU, magnetometer, barometer) over hidraw beside the frames.
    #[arg(long)]
    pub imu: bool,
    /// Write every IMU sample here, one JSON object a line (implies --imu).
    #[arg(long)]
    pub imu_out: Option<PathBuf>,
    #[command(flatten)]
    pub roots: ZedRoots,
}

#[derive(clap::Args, Debug)]
pub struct GrabArgs {
    /// The GigE camera: IPv4 address, with `:port` if not 3956.
    #[arg(long, required_unless_present = "zed")]
    pub address: Option<String>,
    /// Complete frames to grab.
    #[arg(long, default_value_t = 10)]
    pub frames: usize,
    /// Save every frame here as frame-NNNNN.png.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Longest wait for one frame, ms.
    #[arg(long, default_value_t = 3000)]
    pub timeout_ms: u64,
    /// Ask for extended (64-bit) block ids (GigE Vision 2.0 GevGVSPExtendedIDMode).
    #[arg(long)]
    pub extended_ids: bool,
    #[command(flatten)]
    pub zed: ZedGrabArgs,
}

fn camera_address(s: &str) -> anyhow::Result<SocketAddr> {
    gige::parse_address(s).map_err(anyhow::Error::msg)
}

/// User + system CPU seconds of this process, from /proc/self/stat (fields 14 and 15, in USER_HZ
/// ticks, which Linux fixes at 100 for user space).
fn cpu_seconds() -> anyhow::Result<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").context("/proc/self/stat")?;
    // The command name (field 2) may hold spaces; the fields after its closing parenthesis are fixed.
    let rest = stat
        .rsplit_once(')')
        .map(|(_, r)| r)
        .context("/proc/self/stat: no command name")?;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| -> anyhow::Result<f64> {
        let v: u64 = f
            .get(i)
            .and_then(|v| v.parse().ok())
            .with_context(|| format!("/proc/self/stat: field {}", i + 3))?;
        Ok(v as f64 / 100.0)
    };
    // After ")" come field 3 (state) onwards: utime is field 14, stime 15.
    Ok(tick(11)? + tick(12)?)
}

/// Runs `harvester camera ...`.
pub fn run(args: CameraArgs) -> anyhow::Result<()> {
    match args.command {
        CameraCmd::List(a) => list(a),
        CameraCmd::Grab(a) => grab(*a),
    }
}

fn list(a: ListArgs) -> anyhow::Result<()> {
    let gige_found = match &a.address {
        Some(address) => {
            let target = camera_address(address)?;
            gige::discover(target, Duration::from_millis(a.wait_ms))
                .with_context(|| format!("discovery to {target}"))?
        }
        None => Vec::new(),
    };
    let roots = a.zed.roots();
    let zed: Vec<serde_json::Value> = discovery::discover(&roots)
        .into_iter()
        .map(|f| {
            // The serial is the extension unit's answer: it needs the node opened.
            let serial = drivers::camera::zed2::camera::probe_serial(&f);
            serde_json::json!({
                "model": f.model.name(),
                "device": f.video,
                "imu": f.hidraw,
                "firmware": f.firmware,
                "serial": serial.as_ref().ok(),
                "serial_error": serial.as_ref().err(),
            })
        })
        .collect();
    if a.json {
        let doc = serde_json::json!({ "gige": gige_found, "zed": zed });
        println!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(());
    }
    if let Some(address) = &a.address
        && gige_found.is_empty()
    {
        println!("no GigE Vision camera answered at {address}");
    }
    for d in &gige_found {
        println!(
            "{}  {} {}  serial {}  version {}  GigE Vision {}.{}",
            d.address,
            d.manufacturer,
            d.model,
            d.serial,
            d.device_version,
            d.spec_version.0,
            d.spec_version.1
        );
    }
    if zed.is_empty() {
        println!("no ZED 2 / 2i in {}", roots.sys.display());
    }
    for z in &zed {
        let serial = z["serial"].as_u64().map_or_else(
            || format!("unreadable ({})", z["serial_error"]),
            |s| s.to_string(),
        );
        println!(
            "{}  Stereolabs {}  serial {serial}  firmware {}  imu {}",
            z["device"].as_str().unwrap_or(""),
            z["model"].as_str().unwrap_or(""),
            z["firmware"].as_str().unwrap_or(""),
            z["imu"].as_str().unwrap_or("none")
        );
    }
    Ok(())
}

fn grab(a: GrabArgs) -> anyhow::Result<()> {
    let doc = grab_report(&a)?;
    if a.json {
        println!("{doc}");
    } else if let Some(m) = doc.as_object() {
        for (k, v) in m {
            println!("{k:>15}  {v}");
        }
    }
    Ok(())
}

/// Grabs as `a` says; the report's JSON object.
fn grab_report(a: &GrabArgs) -> anyhow::Result<serde_json::Value> {
    if a.frames == 0 {
        bail!("--frames 0: grab at least one");
    }
    if a.zed.zed {
        return grab_zed(a);
    }
    let address = camera_address(a.address.as_deref().context("--address: which camera")?)?;
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).with_context(|| format!("{}", dir.display()))?;
    }
    let mut cam = GigeCamera::open(address, true).with_context(|| format!("camera {address}"))?;
    if a.extended_ids {
        cam.set_extended_ids(true)
            .with_context(|| format!("camera {address}: extended ids"))?;
    }
    // PNGs are written by a thread of their own, so that encoding never holds up reception.
    let (tx, rx) = std::sync::mpsc::channel::<gige::Frame>();
    let saver = a.out.clone().map(|dir| {
        std::thread::spawn(move || -> anyhow::Result<()> {
            for (n, f) in rx.into_iter().enumerate() {
                let path = dir.join(format!("frame-{n:05}.png"));
                save_png(&path, &f).with_context(|| path.display().to_string())?;
            }
            Ok(())
        })
    });
    let mut geometry = None;
    let started = Instant::now();
    let grabbed = cam.grab(a.frames, Duration::from_millis(a.timeout_ms), |f| {
        geometry = Some((f.width, f.height, f.pixel_format));
        if saver.is_some() {
            let _ = tx.send(f.clone());
        }
    });
    let seconds = started.elapsed().as_secs_f64();
    drop(tx);
    if let Some(h) = saver {
        h.join()
            .map_err(|_| anyhow::anyhow!("the PNG writer panicked"))??;
    }
    let stats = grabbed.with_context(|| format!("grab from {address}"))?;
    let (width, height, pfnc) = geometry.context("no frame")?;
    let pixel_format =
        PixelFormat::from_pfnc(pfnc).map_or_else(|_| format!("0x{pfnc:08x}"), |p| p.name().into());
    let fps = if seconds > 0.0 {
        stats.frames as f64 / seconds
    } else {
        0.0
    };
    Ok(serde_json::json!({
        "frames": stats.frames,
        "incomplete": stats.incomplete,
        "resent_packets": stats.resent_packets,
        "lost_packets": stats.lost_packets,
        "fps": fps,
        "width": width,
        "height": height,
        "pixel_format": pixel_format,
        "cpu_seconds": cpu_seconds()?,
    }))
}

/// `--set NAME=VALUE`.
fn setting(s: &str) -> anyhow::Result<(Setting, i64)> {
    let (name, value) = s
        .split_once('=')
        .with_context(|| format!("--set {s:?}: expected NAME=VALUE"))?;
    let setting: Setting = name.parse().map_err(anyhow::Error::msg)?;
    let value = value
        .parse()
        .with_context(|| format!("--set {s:?}: {value:?} is not a whole number"))?;
    Ok((setting, value))
}

/// `camera grab --zed`: `--frames` pairs, or for `--seconds`.
fn grab_zed(a: &GrabArgs) -> anyhow::Result<serde_json::Value> {
    let z = &a.zed;
    let mode: Mode = z.mode.parse().map_err(anyhow::Error::msg)?;
    if let Some(s) = z.seconds
        && !(s.is_finite() && s > 0.0 && s <= 3600.0)
    {
        bail!("--seconds {s}: more than 0, at most 3600");
    }
    let settings = z
        .settings
        .iter()
        .map(|s| setting(s))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let config = Zed2Config {
        roots: z.roots.roots(),
        select: match (&z.device, z.serial) {
            (Some(d), _) => Select::Device(d.clone()),
            (None, Some(s)) => Select::Serial(s),
            (None, None) => Select::First,
        },
        mode,
        calibration: match &z.calibration {
            Some(f) => Calibration::File(f.clone()),
            None => Calibration::Search(z.calibration_dir.clone()),
        },
        // 8 buffers: 133 ms of slack at 60 fps against a stall of the reader.
        buffers: 8,
        timeout: Duration::from_millis(a.timeout_ms),
    };
    let mut cam = Zed2Camera::open(&config)?;
    for (setting, value) in settings {
        cam.set(setting, value)?;
    }
    if let Some(every) = z.every {
        return grab_zed_every(&mut cam, every, a.frames);
    }
    let mut imu = if z.imu || z.imu_out.is_some() {
        Some(ImuRecorder::open(&cam, z.imu_out.as_deref())?)
    } else {
        None
    };
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).with_context(|| format!("{}", dir.display()))?;
    }
    // PNGs are written by a thread of their own through a short queue: a pair that finds it full
    // is not saved (and counted), so that neither reception nor memory is held up by encoding.
    let (tx, rx) = std::sync::mpsc::sync_channel::<(u32, drivers::camera::StereoFrame)>(4);
    let saver = a.out.clone().map(|dir| {
        std::thread::spawn(move || -> anyhow::Result<()> {
            for (seq, f) in rx {
                for (eye, img) in [("left", &f.left), ("right", &f.right)] {
                    let path = dir.join(format!("frame-{seq:08}-{eye}.png"));
                    img.save(&path)
                        .with_context(|| path.display().to_string())?;
                }
            }
            Ok(())
        })
    });
    // `--seconds` counts from the first frame: the time to it (the camera's start-up) is reported
    // apart, so that the rate is the stream's.
    let opened = Instant::now();
    let mut started: Option<Instant> = None;
    let (mut first, mut last, mut unsaved) = (None, None, 0u64);
    let result = loop {
        let done = match z.seconds {
            Some(s) => started.is_some_and(|t| t.elapsed().as_secs_f64() >= s),
            None => cam.stats().frames >= a.frames as u64,
        };
        if done {
            break Ok(());
        }
        match cam.next_frame() {
            Ok(f) => {
                started.get_or_insert_with(Instant::now);
                first.get_or_insert(f.sequence);
                last = Some(f.sequence);
                if let Some(r) = &mut imu {
                    r.frame(f.pair.left_stamp_s)?;
                }
                if saver.is_some() && tx.try_send((f.sequence, f.pair)).is_err() {
                    unsaved += 1;
                }
            }
            Err(e) => break Err(e),
        }
    };
    let startup = started.map_or(opened.elapsed(), |t| t - opened);
    let seconds = started.map_or(0.0, |t| t.elapsed().as_secs_f64());
    let imu = imu.map(|r| r.finish()).transpose()?;
    drop(tx);
    if let Some(h) = saver {
        h.join()
            .map_err(|_| anyhow::anyhow!("the PNG writer panicked"))??;
    }
    let node = cam.found().video.display().to_string();
    result.with_context(|| format!("grab from {node}"))?;
    let stats = cam.stats();
    let (w, h) = mode.resolution.size();
    Ok(serde_json::json!({
        "device": node,
        "model": cam.found().model.name(),
        "serial": cam.serial(),
        "firmware": cam.found().firmware,
        "conf": cam.conf(),
        "mode": mode.name(),
        "width": w,
        "height": h,
        "frames": stats.frames,
        "dropped": stats.dropped,
        "late": stats.late,
        "incomplete": stats.incomplete,
        "unsaved": unsaved,
        "first_sequence": first,
        "last_sequence": last,
        "startup_seconds": startup.as_secs_f64(),
        "seconds": seconds,
        // The first frame opens the counted span: the frames after it over its length.
        "fps": if seconds > 0.0 { stats.frames.saturating_sub(1) as f64 / seconds } else { 0.0 },
        "cpu_seconds": cpu_seconds()?,
        "imu": imu,
    }))
}

/// `camera grab --zed --every S`: `frames` pairs as the runner takes them, one every `every` s.
fn grab_zed_every(
    cam: &mut Zed2Camera,
    every: f64,
    frames: usize,
) -> anyhow::Result<serde_json::Value> {
    if !(every.is_finite() && every > 0.0 && every <= 60.0) {
        bail!("--every {every}: more than 0, at most 60 seconds");
    }
    let node = cam.found().video.display().to_string();
    let mut after = Vec::with_capacity(frames);
    for _ in 0..frames {
        std::thread::sleep(Duration::from_secs_f64(every));
        let asked = monotonic_s();
        let pair = cam
            .next_pair()
            .with_context(|| format!("grab from {node}"))?;
        after.push(pair.left_stamp_s - asked);
    }
    let min = after.iter().copied().fold(f64::INFINITY, f64::min);
    Ok(serde_json::json!({
        "device": node,
        "serial": cam.serial(),
        "mode": cam.mode().name(),
        "every_s": every,
        "pairs": after.len(),
        "exposed_after_ask_s": after,
        "min_exposed_after_ask_s": min,
    }))
}

/// The IMU beside a grab: its samples tallied (and written, with `--imu-out`).
struct ImuRecorder {
    node: PathBuf,
    stream: ImuStream,
    tally: ImuTally,
    out: Option<(PathBuf, std::io::BufWriter<std::fs::File>)>,
}

impl ImuRecorder {
    fn open(cam: &Zed2Camera, out: Option<&std::path::Path>) -> anyhow::Result<Self> {
        let found = cam.found();
        let node = found.hidraw.clone().with_context(|| {
            format!(
                "{}: no sensor MCU (hidraw node) beside it",
                found.video.display()
            )
        })?;
        let firmware = u16::from_str_radix(&found.firmware, 16)
            .with_context(|| format!("firmware {:?}: not 4 hex digits", found.firmware))?;
        let out = match out {
            Some(p) => {
                let f = std::fs::File::create(p).with_context(|| p.display().to_string())?;
                Some((p.to_path_buf(), std::io::BufWriter::new(f)))
            }
            None => None,
        };
        Ok(Self {
            stream: ImuStream::open(&node, firmware)?,
            node,
            tally: ImuTally::default(),
            out,
        })
    }

    /// Takes what arrived so far, and the frame's timestamp.
    fn frame(&mut self, stamp_s: f64) -> anyhow::Result<()> {
        self.tally.frame(stamp_s);
        self.take()
    }

    fn take(&mut self) -> anyhow::Result<()> {
        let samples = self
            .stream
            .drain()
            .with_context(|| format!("IMU {}", self.node.display()))?;
        for s in &samples {
            self.tally.sample(s);
            if let Some((p, w)) = &mut self.out {
                serde_json::to_writer(&mut *w, s)?;
                writeln!(w).with_context(|| p.display().to_string())?;
            }
        }
        Ok(())
    }

    fn finish(mut self) -> anyhow::Result<serde_json::Value> {
        self.take()?;
        if let Some((p, mut w)) = self.out.take() {
            w.flush().with_context(|| p.display().to_string())?;
        }
        let mut v = serde_json::to_value(self.tally.summary())?;
        v["node"] = self.node.display().to_string().into();
        v["stats"] = serde_json::to_value(self.stream.stats())?;
        Ok(v)
    }
}

fn save_png(path: &std::path::Path, f: &gige::Frame) -> anyhow::Result<()> {
    let format = PixelFormat::from_pfnc(f.pixel_format)?;
    let rgb = format.to_rgb(f.width as usize, f.height as usize, &f.data)?;
    let img = drivers::RgbImage::from_raw(f.width, f.height, rgb).context("frame size")?;
    img.save(path)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_default_to_the_gvcp_port() {
        assert_eq!(camera_address("127.0.0.1").unwrap().port(), 3956);
        assert_eq!(camera_address("127.0.0.1:4000").unwrap().port(), 4000);
        assert!(camera_address("not an address").is_err());
    }

    #[test]
    fn list_finds_it_and_grab_reports_every_key_and_saves_pngs() {
        let port = std::net::UdpSocket::bind("127.0.0.1:0")
            .and_then(|s| s.local_addr())
            .unwrap()
            .port();
        let args = firmware_stub::gige::GigeCameraArgs {
            addr: std::net::Ipv4Addr::LOCALHOST,
            port,
            width: 64,
            height: 32,
            pixel_format: "BayerRG8".parse().unwrap(),
            fps: 100.0,
            loss: 0.0,
            seed: 1,
            first_block_id: 1,
            scene: None,
            scene_seed: 7,
            scene_side: firmware_stub::gige::scene::Side::Left,
            model: "test".into(),
            serial: "1".into(),
        };
        // The camera serves until the test process ends.
        std::thread::spawn(move || firmware_stub::gige::serve(args));
        let address = format!("127.0.0.1:{port}");
        let deadline = Instant::now() + Duration::from_secs(10);
        while gige::discover(
            camera_address(&address).unwrap(),
            Duration::from_millis(100),
        )
        .unwrap()
        .is_empty()
        {
            assert!(
                Instant::now() < deadline,
                "the emulated camera did not start"
            );
        }
        list(ListArgs {
            address: Some(address.clone()),
            wait_ms: 200,
            json: true,
            zed: ZedRoots {
                sysfs: dir_without_cameras(),
                dev: dir_without_cameras(),
            },
        })
        .unwrap();
        let dir = std::env::temp_dir().join(format!("harvester-camera-grab-{port}"));
        let doc = grab_report(&GrabArgs {
            address: Some(address),
            frames: 5,
            out: Some(dir.clone()),
            json: true,
            timeout_ms: 3000,
            extended_ids: true,
            zed: ZedGrabArgs {
                zed: false,
                device: None,
                serial: None,
                mode: "hd720@30".into(),
                seconds: None,
                every: None,
                calibration_dir: Vec::new(),
                calibration: None,
                settings: Vec::new(),
                imu: false,
                imu_out: None,
                roots: ZedRoots {
                    sysfs: dir_without_cameras(),
                    dev: dir_without_cameras(),
                },
            },
        })
        .unwrap();
        for k in [
            "frames",
            "incomplete",
            "resent_packets",
            "lost_packets",
            "fps",
            "width",
            "height",
            "pixel_format",
            "cpu_seconds",
        ] {
            assert!(doc.get(k).is_some(), "{k} missing from {doc}");
        }
        assert_eq!(doc["frames"], 5);
        assert_eq!(doc["incomplete"], 0);
        assert_eq!(
            (doc["width"].clone(), doc["height"].clone()),
            (64.into(), 32.into())
        );
        assert_eq!(doc["pixel_format"], "BayerRG8");
        let pngs = std::fs::read_dir(&dir).unwrap().count();
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(pngs, 5);
    }

    /// A sysfs root with no cameras in it.
    fn dir_without_cameras() -> PathBuf {
        std::env::temp_dir().join("harvester-no-zed")
    }

    #[test]
    fn zed_settings_parse_and_bad_ones_are_named() {
        assert_eq!(setting("gain=40").unwrap(), (Setting::Gain, 40));
        assert!(
            setting("gain")
                .unwrap_err()
                .to_string()
                .contains("NAME=VALUE")
        );
        assert!(
            setting("iso=100")
                .unwrap_err()
                .to_string()
                .contains("unknown ZED setting")
        );
        assert!(
            setting("gain=x")
                .unwrap_err()
                .to_string()
                .contains("not a whole number")
        );
    }

    #[test]
    fn cpu_time_is_read() {
        let t = cpu_seconds().unwrap();
        assert!(t >= 0.0 && t.is_finite());
    }
}
