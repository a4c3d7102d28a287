//! `firmware_stub zed2`: an emulated Stereolabs ZED 2 / ZED 2i for a machine without the camera or
//! a V4L2 kernel.
//!
//! The camera is a plain UVC device (video node: YUYV, both eyes side by side; a vendor extension
//! unit for the serial number) plus a HID sensor MCU. Here the device lives in this process and
//! programs reach it through an LD_PRELOAD shim (`firmware_stub/zed2/preload.c`, built by this
//! crate's build script and written out at start): the shim sends the node's open, ioctl and mmap
//! calls over a Unix socket and this server answers them as the kernel's uvcvideo driver would.
//! Everything the real driver finds in sysfs (the USB ids, the node names) is written under the
//! root the caller chose, so that discovery runs on the same files it reads on a real machine.
//!
//! - [`device`]: the V4L2 node (formats, frame intervals, controls, priorities, buffers, stream);
//! - [`buffers`]: the memfd-backed capture buffers and their queue;
//! - [`frames`]: the render of the virtual row, developed under the controls, in YUYV;
//! - [`controls`]: the controls and their ranges;
//! - [`xu`]: the vendor extension unit (serial number);
//! - [`mcu`]: the sensor MCU behind the hidraw node (feature reports, the 400 Hz report stream);
//! - [`motion`]: the scripted motion its sensors report;
//! - [`wire`]: the shim's messages;
//! - [`sysfs`]: the sysfs tree.

pub mod buffers;
pub mod controls;
pub mod device;
pub mod frames;
pub mod mcu;
pub mod motion;
pub mod sysfs;
pub mod wire;
pub mod xu;

use anyhow::{Context, bail};
use device::{Device, Product, Scene};
use drivers::camera::files::{ZedResolution, zed};
use nix::errno::Errno;
use nix::sys::socket::{
    AddressFamily, Backlog, Shutdown, SockFlag, SockType, UnixAddr, accept, bind, listen, shutdown,
    socket, socketpair,
};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Weak};
use wire::Request;

/// The shim, compiled by the build script.
const PRELOAD: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/libharvester_zed2_preload.so"));

/// `firmware_stub zed2` options.
#[derive(clap::Args, Debug, Clone)]
pub struct Zed2Args {
    /// Folder of the emulated machine: `dev/` (the nodes), `sys/` (sysfs), the socket and the shim.
    #[arg(long)]
    pub root: PathBuf,
    /// Serial number (at most 8 digits), read back through the extension unit.
    #[arg(long, default_value_t = 8452341)]
    pub serial: u32,
    #[arg(long, value_enum, default_value_t = Product::Zed2)]
    pub product: Product,
    /// USB device release (bcdDevice, 4 hex digits): the firmware version `camera list` shows.
    #[arg(long, default_value = "1523")]
    pub firmware: String,
    /// Render through this factory calibration (`SN<serial>.conf`) instead of the default rig.
    #[arg(long)]
    pub conf: Option<PathBuf>,
    /// The crop of the virtual row the cameras look at.
    #[arg(long, default_value = "tomato")]
    pub crop: drivers::crop::Crop,
    /// Seed of the row.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Lose every N-th frame on the way (0: none): the gaps a saturated USB link leaves.
    #[arg(long, default_value_t = 0)]
    pub skip_every: u32,
    /// Send only the first N bytes of each sensor report: a faulty MCU.
    #[arg(long)]
    pub imu_report_bytes: Option<usize>,
}

/// The environment a program needs for the emulated nodes: `LD_PRELOAD`, `HARVESTER_ZED2_SOCKET`,
/// `HARVESTER_ZED2_DEV` (the nodes' folder) and `HARVESTER_ZED2_SYS` (the sysfs overlay).
pub fn environment(root: &Path) -> [(&'static str, PathBuf); 4] {
    [
        ("LD_PRELOAD", root.join("libharvester_zed2_preload.so")),
        ("HARVESTER_ZED2_SOCKET", root.join("zed2.sock")),
        ("HARVESTER_ZED2_DEV", root.join("dev")),
        ("HARVESTER_ZED2_SYS", root.join("sys")),
    ]
}

/// Serves until killed.
pub fn run(args: Zed2Args) -> anyhow::Result<()> {
    let calibration = match &args.conf {
        None => None,
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("--conf {}", path.display()))?;
            // Fail now, not at the first stream, on a file that is not a ZED conf.
            zed::parse(path, &text, ZedResolution::Hd)?;
            let path = path.clone();
            let f: Box<dyn Fn(ZedResolution) -> anyhow::Result<_> + Send + Sync> =
                Box::new(move |res| Ok(zed::parse(&path, &text, res)?));
            Some(f)
        }
    };
    let scene = Scene::Still {
        crop: args.crop,
        seed: args.seed,
        calibration,
    };
    let emulator = Emulator::start(&args, scene)?;
    println!("video: {}", emulator.nodes.video.display());
    println!("hidraw: {}", emulator.nodes.hidraw.display());
    println!("sysfs: {}", args.root.join("sys").display());
    for (k, v) in &environment(&args.root) {
        println!("env: {k}={}", v.display());
    }
    println!("serial: {}", args.serial);
    emulator
        .serving
        .join()
        .map_err(|_| anyhow::anyhow!("the server thread panicked"))?
}

/// The connections of the open file handles, so that they can all be cut at once.
#[derive(Default)]
struct Plug {
    unplugged: AtomicBool,
    connections: Mutex<Vec<Weak<OwnedFd>>>,
}

impl Plug {
    /// Keeps `conn` to be cut by [`Plug::pull`]; false once the camera is unplugged.
    fn keep(&self, conn: &Arc<OwnedFd>) -> bool {
        let mut c = self.connections.lock().unwrap_or_else(|p| p.into_inner());
        c.retain(|w| w.strong_count() > 0);
        c.push(Arc::downgrade(conn));
        !self.unplugged.load(Ordering::SeqCst)
    }

    /// Cuts every connection: each handle's server thread sees its end and closes the handle
    /// (its buffers, its stream, the MCU's report stream), and the shim answers every call on the
    /// node with ENODEV, as the kernel does for a removed USB device.
    fn pull(&self) {
        self.unplugged.store(true, Ordering::SeqCst);
        let c = self.connections.lock().unwrap_or_else(|p| p.into_inner());
        for conn in c.iter().filter_map(Weak::upgrade) {
            let _ = shutdown(conn.as_raw_fd(), Shutdown::Both);
        }
    }
}

/// An emulated ZED 2 served by a thread of its own: its nodes and sysfs entries under the root
/// (reached through the shim, [`environment`]) and its device in this process.
pub struct Emulator {
    pub nodes: sysfs::Nodes,
    plug: Arc<Plug>,
    serving: std::thread::JoinHandle<anyhow::Result<()>>,
}

impl Emulator {
    /// Writes the shim and the sysfs tree under `args.root`, and serves the unit `args` describes
    /// (serial, product, firmware, faults), its sensors looking at `scene`.
    pub fn start(args: &Zed2Args, scene: Scene) -> anyhow::Result<Self> {
        if args.firmware.len() != 4 || !args.firmware.chars().all(|c| c.is_ascii_hexdigit()) {
            bail!(
                "--firmware {:?}: 4 hexadecimal digits (bcdDevice)",
                args.firmware
            );
        }
        let unique_id = drivers::camera::zed2::xu::unique_id(args.serial)
            .map_err(|e| anyhow::anyhow!("--serial {}: {}", args.serial, e.0))?;
        std::fs::create_dir_all(&args.root).with_context(|| args.root.display().to_string())?;
        let env = environment(&args.root);
        std::fs::write(&env[0].1, PRELOAD).with_context(|| env[0].1.display().to_string())?;
        let nodes = sysfs::write_tree(&args.root, args.product, args.serial, &args.firmware)?;
        let sock_path = &env[1].1;
        let _ = std::fs::remove_file(sock_path);
        let listener = socket(
            AddressFamily::Unix,
            SockType::SeqPacket,
            SockFlag::SOCK_CLOEXEC,
            None,
        )?;
        bind(listener.as_raw_fd(), &UnixAddr::new(sock_path.as_path())?)
            .with_context(|| sock_path.display().to_string())?;
        listen(&listener, Backlog::new(64)?)?;
        let firmware = u16::from_str_radix(&args.firmware, 16)?;
        let mcu = Arc::new(mcu::Mcu::new(args.product, firmware, args.imu_report_bytes));
        let device = Arc::new(Device::new(
            args.product,
            unique_id,
            scene,
            args.skip_every,
            mcu.clone(),
        ));
        let plug = Arc::new(Plug::default());
        let serving = {
            let plug = Arc::clone(&plug);
            std::thread::Builder::new()
                .name("zed2-accept".into())
                .spawn(move || accept_loop(&listener, &device, &mcu, &plug))?
        };
        Ok(Self {
            nodes,
            plug,
            serving,
        })
    }

    /// The camera unplugged: every open handle is cut and no node opens again.
    pub fn unplug(&self) {
        self.plug.pull();
    }
}

/// Takes the shim's connections, one thread a file handle.
fn accept_loop(
    listener: &OwnedFd,
    device: &Arc<Device>,
    mcu: &Arc<mcu::Mcu>,
    plug: &Arc<Plug>,
) -> anyhow::Result<()> {
    let ids = AtomicU64::new(1);
    loop {
        let fd = match accept(listener.as_raw_fd()) {
            Ok(fd) => fd,
            Err(Errno::EINTR) => continue,
            Err(e) => return Err(e).context("accept"),
        };
        // SAFETY: accept returned a new descriptor that nothing else owns.
        let conn = Arc::new(unsafe { OwnedFd::from_raw_fd(fd) });
        if !plug.keep(&conn) {
            // An unplugged camera has no nodes: the connection closes unanswered.
            continue;
        }
        let device = device.clone();
        let mcu = mcu.clone();
        let id = ids.fetch_add(1, Ordering::Relaxed);
        std::thread::Builder::new()
            .name(format!("zed2-fh{id}"))
            .spawn(move || serve(&device, &mcu, &conn, id))?;
    }
}

/// One open file handle: OPEN first, then ioctls (and mmaps of the video node) until the
/// application closes it.
fn serve(device: &Arc<Device>, mcu: &Arc<mcu::Mcu>, conn: &OwnedFd, id: u64) {
    let mut buf = vec![0u8; wire::MAX_MSG];
    let Ok(n) = wire::recv(conn, &mut buf) else {
        return;
    };
    let Ok(Request::Open { name, .. }) = wire::parse(&buf[..n]) else {
        let _ = wire::reply(conn, Err(Errno::EINVAL), &[], None);
        return;
    };
    let hidraw = match name {
        "video0" => false,
        "hidraw0" => true,
        _ => {
            let _ = wire::reply(conn, Err(Errno::ENOENT), &[], None);
            return;
        }
    };
    let Ok((app, ours)) = socketpair(
        AddressFamily::Unix,
        SockType::SeqPacket,
        None,
        SockFlag::SOCK_CLOEXEC,
    ) else {
        let _ = wire::reply(conn, Err(Errno::EMFILE), &[], None);
        return;
    };
    if hidraw {
        if wire::reply(conn, Ok(()), &[], Some(&app)).is_ok() {
            drop(app);
            serve_hidraw(mcu, conn, ours, &mut buf);
        }
        return;
    }
    let mut handle = device.open(id, Arc::new(ours));
    if wire::reply(conn, Ok(()), &[], Some(&app)).is_err() {
        device.close(&handle);
        return;
    }
    drop(app);
    while let Ok(n) = wire::recv(conn, &mut buf) {
        if n == 0 {
            break;
        }
        let sent = match wire::parse(&buf[..n]) {
            Ok(Request::Ioctl { cmd }) => {
                let arg = &mut buf[wire::HEADER..n];
                let r = device.ioctl(&mut handle, cmd, arg);
                let arg = &buf[wire::HEADER..n];
                wire::reply(conn, r, arg, None)
            }
            Ok(Request::Events) => {
                let n = device.events_pending(&handle);
                wire::reply(conn, Ok(()), &n.to_le_bytes(), None)
            }
            Ok(Request::Mmap { offset, len }) => match device.buffer_fd(&handle, offset, len) {
                Ok(fd) => wire::reply(conn, Ok(()), &[], Some(&fd)),
                Err(e) => wire::reply(conn, Err(e), &[], None),
            },
            _ => wire::reply(conn, Err(Errno::EINVAL), &[], None),
        };
        if sent.is_err() {
            break;
        }
    }
    device.close(&handle);
}

/// The MCU's handle: its report stream on `ours` (a thread), its feature reports on `conn`.
fn serve_hidraw(mcu: &Arc<mcu::Mcu>, conn: &OwnedFd, ours: OwnedFd, buf: &mut [u8]) {
    let closed = Arc::new(AtomicBool::new(false));
    let streamer = {
        let (mcu, closed) = (mcu.clone(), closed.clone());
        std::thread::Builder::new()
            .name("zed2-mcu".into())
            .spawn(move || mcu.stream(&ours, &closed))
    };
    while let Ok(n) = wire::recv(conn, buf) {
        if n == 0 {
            break;
        }
        let sent = match wire::parse(&buf[..n]) {
            Ok(Request::Ioctl { cmd }) => {
                let r = mcu.ioctl(cmd, &mut buf[wire::HEADER..n]);
                wire::reply(conn, r, &buf[wire::HEADER..n], None)
            }
            _ => wire::reply(conn, Err(Errno::EINVAL), &[], None),
        };
        if sent.is_err() {
            break;
        }
    }
    closed.store(true, Ordering::Relaxed);
    if let Ok(t) = streamer {
        let _ = t.join();
    }
}
