//! `harvester camera`: GigE Vision cameras through our own client ([`drivers::camera::gige`]).
//!
//! `camera list` sends DISCOVERY_CMD (GigE Vision 2.x, 16.1.1) to a given address or the broadcast
//! address and lists who answered; `camera grab` opens one camera with exclusive privilege, streams
//! `--frames` complete frames (incomplete ones are counted, never saved) and reports the stream's
//! counters, the frame rate and the process's CPU time.

use anyhow::{Context, bail};
use drivers::camera::gige::pixel::PixelFormat;
use drivers::camera::gige::{self, GigeCamera};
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
    Grab(GrabArgs),
}

#[derive(clap::Args, Debug)]
pub struct ListArgs {
    /// Where to send the discovery: one camera's address, or the camera network's broadcast
    /// address. No default, so that nothing is broadcast on a network nobody named.
    #[arg(long)]
    pub address: String,
    /// How long to collect answers, ms.
    #[arg(long, default_value_t = 500)]
    pub wait_ms: u64,
    /// Print one JSON array.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args, Debug)]
pub struct GrabArgs {
    /// The camera: IPv4 address, with `:port` if not 3956.
    #[arg(long)]
    pub address: String,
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
        CameraCmd::Grab(a) => grab(a),
    }
}

fn list(a: ListArgs) -> anyhow::Result<()> {
    let target = camera_address(&a.address)?;
    let found = gige::discover(target, Duration::from_millis(a.wait_ms))
        .with_context(|| format!("discovery to {target}"))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&found)?);
        return Ok(());
    }
    if found.is_empty() {
        println!("no GigE Vision camera answered at {target}");
    }
    for d in &found {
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
    let address = camera_address(&a.address)?;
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
            address: address.clone(),
            wait_ms: 200,
            json: true,
        })
        .unwrap();
        let dir = std::env::temp_dir().join(format!("harvester-camera-grab-{port}"));
        let doc = grab_report(&GrabArgs {
            address,
            frames: 5,
            out: Some(dir.clone()),
            json: true,
            timeout_ms: 3000,
            extended_ids: true,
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

    #[test]
    fn cpu_time_is_read() {
        let t = cpu_seconds().unwrap();
        assert!(t >= 0.0 && t.is_finite());
    }
}
