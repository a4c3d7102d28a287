//! `firmware_stub gige-camera`: an emulated GigE Vision 2.x camera on UDP, for the tests and the
//! simulator, built on the packet encoders of `drivers::camera::gige`.
//!
//! - [`bootstrap`]: the register and memory map (spec chapter 28) and the feature registers;
//! - [`xml`]: the camera's own GenICam XML, named by the first URL register;
//! - [`server`]: GVCP (spec chapters 15, 16): discovery, READREG/WRITEREG/READMEM/WRITEMEM, privilege,
//!   heartbeat, PACKETRESEND;
//! - [`stream`]: GVSP stream channel 0 (spec chapters 24, 25): free-running or software-triggered
//!   acquisition, pacing, `--loss`, the resend history;
//! - [`pattern`]: pixel formats and the test pattern;
//! - [`scene`]: `--scene`, renders of the virtual crop row instead of the test pattern.

pub mod bootstrap;
pub mod live;
pub mod pattern;
pub mod scene;
pub mod server;
pub mod stream;
pub mod xml;

use anyhow::{Context, bail};
use bootstrap::{Identity, Memory};
use live::LiveView;
use pattern::Format;
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

/// `firmware_stub gige-camera` options.
#[derive(clap::Args, Debug, Clone)]
pub struct GigeCameraArgs {
    /// IPv4 address to serve on (GVCP and the stream's source).
    #[arg(long)]
    pub addr: Ipv4Addr,
    /// GVCP port (3956 is the standard one, spec 15.1).
    #[arg(long, default_value_t = drivers::camera::gige::gvcp::GVCP_PORT)]
    pub port: u16,
    /// Sensor width, pixels (also the largest Width).
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    /// Sensor height, pixels.
    #[arg(long, default_value_t = 480)]
    pub height: u32,
    /// Mono8, BayerRG8, BayerGR8, BayerGB8, BayerBG8 or RGB8.
    #[arg(long, default_value = "Mono8")]
    pub pixel_format: Format,
    /// Free-running frame rate, Hz (AcquisitionFrameRate).
    #[arg(long, default_value_t = 30.0)]
    pub fps: f32,
    /// Share of first transmissions of stream packets dropped (0 to 1).
    #[arg(long, default_value_t = 0.0)]
    pub loss: f64,
    /// Seed of the loss.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Id of the first block streamed (to reach the 16-bit wrap-around, or ids past 32 bits with
    /// extended ids, in a short test).
    #[arg(long, default_value_t = 1)]
    pub first_block_id: u64,
    /// Stream a render of the virtual row of this crop (tomato, sugarcane, goji, camellia) instead
    /// of the test pattern.
    #[arg(long)]
    pub scene: Option<drivers::crop::Crop>,
    /// Seed of the rendered row.
    #[arg(long, default_value_t = 7)]
    pub scene_seed: u64,
    /// Which camera of the ZED 2 pair the render is seen by.
    #[arg(long, value_enum, default_value_t = scene::Side::Left)]
    pub scene_side: scene::Side,
    /// Model name in the bootstrap and the XML.
    #[arg(long, default_value = "Harvester-GigE-Emulated")]
    pub model: String,
    /// Serial number (at most 15 characters).
    #[arg(long, default_value = "HV0001")]
    pub serial: String,
}

impl GigeCameraArgs {
    fn check(&self) -> anyhow::Result<()> {
        if !(1..=16384).contains(&self.width) || !(1..=16384).contains(&self.height) {
            bail!(
                "--width/--height {}x{}: 1 to 16384",
                self.width,
                self.height
            );
        }
        if !(0.1..=1000.0).contains(&self.fps) {
            bail!("--fps {}: 0.1 to 1000", self.fps);
        }
        if !(0.0..=0.5).contains(&self.loss) {
            bail!("--loss {}: 0 to 0.5", self.loss);
        }
        Ok(())
    }
}

/// An emulated camera serving from threads of this process; stopped when dropped.
pub struct Camera {
    gvcp_addr: SocketAddr,
    shared: Arc<Mutex<stream::Shared>>,
    stop: Arc<AtomicBool>,
    gvcp: Option<JoinHandle<std::io::Result<()>>>,
    streamer: Option<JoinHandle<()>>,
}

impl Camera {
    /// Binds GVCP and the stream channel as `args` say and starts serving; with `live`, each frame
    /// shows what that view exposes at the frame's trigger instead of `--scene` or the test
    /// pattern.
    pub fn start(args: &GigeCameraArgs, live: Option<Arc<dyn LiveView>>) -> anyhow::Result<Self> {
        args.check()?;
        let gvcp_addr = SocketAddr::from((args.addr, args.port));
        let socket = UdpSocket::bind(gvcp_addr).with_context(|| format!("GVCP on {gvcp_addr}"))?;
        let stream_socket = UdpSocket::bind(SocketAddr::from((args.addr, 0)))
            .with_context(|| format!("stream channel on {}", args.addr))?;
        let s = args.seed.to_be_bytes();
        let id = Identity {
            model: args.model.clone(),
            serial: args.serial.clone(),
            mac: [0x02, 0x48, s[4], s[5], s[6], s[7]],
            ip: args.addr,
            width: args.width,
            height: args.height,
            format: args.pixel_format,
            fps: args.fps,
        };
        let mut state = stream::Shared::new(Memory::new(&id));
        if let Some(crop) = args.scene {
            state.scene = Some(scene::Scene::render(
                crop,
                args.scene_seed,
                args.scene_side,
                args.width,
                args.height,
            )?);
        }
        state.live = live;
        let shared = Arc::new(Mutex::new(state));
        let stop = Arc::new(AtomicBool::new(false));
        let streamer = {
            let (shared, stop) = (Arc::clone(&shared), Arc::clone(&stop));
            let sock = stream_socket.try_clone()?;
            let (loss, seed, first) = (args.loss, args.seed, args.first_block_id);
            std::thread::Builder::new()
                .name(format!("gvsp {gvcp_addr}"))
                .spawn(move || stream::run(shared, sock, loss, seed, first, stop))?
        };
        let gvcp = {
            let (shared, stop) = (Arc::clone(&shared), Arc::clone(&stop));
            std::thread::Builder::new()
                .name(format!("gvcp {gvcp_addr}"))
                .spawn(move || server::Server::new(socket, stream_socket, &shared).run(&stop))?
        };
        Ok(Self {
            gvcp_addr,
            shared,
            stop,
            gvcp: Some(gvcp),
            streamer: Some(streamer),
        })
    }

    /// Where GVCP answers.
    pub fn address(&self) -> SocketAddr {
        self.gvcp_addr
    }

    /// From now on the camera neither answers GVCP nor streams, as a camera whose cable was pulled.
    pub fn lose(&self) {
        let mut s = stream::lock(&self.shared);
        s.lost = true;
        s.triggers.clear();
    }

    /// Serves until GVCP fails (an I/O error other than a timeout).
    pub fn wait(mut self) -> anyhow::Result<()> {
        let result = match self.gvcp.take().map(JoinHandle::join) {
            Some(Ok(r)) => r.context("GVCP"),
            Some(Err(_)) => Err(anyhow::anyhow!("the GVCP thread panicked")),
            None => Ok(()),
        };
        self.shut();
        result
    }

    fn shut(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.gvcp.take() {
            let _ = t.join();
        }
        if let Some(t) = self.streamer.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Camera {
    fn drop(&mut self) {
        self.shut();
    }
}

/// Serves the emulated camera until killed.
pub fn serve(args: GigeCameraArgs) -> anyhow::Result<()> {
    let camera = Camera::start(&args, None)?;
    eprintln!(
        "gige-camera: {} {}x{} {} at {} fps on {}",
        args.model,
        args.width,
        args.height,
        args.pixel_format.name(),
        args.fps,
        camera.address()
    );
    camera.wait()
}

#[cfg(test)]
mod tests {
    use super::*;
    use drivers::camera::gige::{self as client, GigeCamera};
    use std::time::Duration;

    #[test]
    fn a_lost_camera_answers_nothing_and_streams_nothing() {
        let port = UdpSocket::bind("127.0.0.1:0")
            .and_then(|s| s.local_addr())
            .unwrap()
            .port();
        let args = GigeCameraArgs {
            addr: Ipv4Addr::LOCALHOST,
            port,
            width: 32,
            height: 16,
            pixel_format: Format::Mono8,
            fps: 30.0,
            loss: 0.0,
            seed: 1,
            first_block_id: 1,
            scene: None,
            scene_seed: 7,
            scene_side: scene::Side::Left,
            model: "M".into(),
            serial: "1".into(),
        };
        let camera = Camera::start(&args, None).unwrap();
        let mut host = GigeCamera::open(camera.address(), true).unwrap();
        let mut frames = 0;
        host.grab(2, Duration::from_secs(10), |_| frames += 1)
            .unwrap();
        assert_eq!(frames, 2);
        camera.lose();
        let found = client::discover(camera.address(), Duration::from_millis(300)).unwrap();
        assert!(found.is_empty(), "a lost camera answered discovery");
        let mut after = 0;
        assert!(
            host.grab(1, Duration::from_secs(1), |_| after += 1)
                .is_err()
        );
        assert_eq!(after, 0);
    }
}
