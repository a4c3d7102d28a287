//! The emulated GigE Vision camera, `firmware_stub gige-camera`, against aravis's own client
//! (`arv-tool-0.8`, `arv-camera-test-0.8`, Debian packages aravis-tools-cli and aravis-tools, installed
//! by scripts/deps.d/gige.sh) and against our client, on 127.0.0.1 only.
//!
//! aravis opens a camera by address on the standard port 3956 only, so those tests take turns through a
//! lock; our client's tests each serve on a free port of their own. Every camera is a child process,
//! killed on drop. The stub is looked up beside this test's executable: `cargo build -p firmware_stub`
//! with the same profile and target dir first (scripts/test.sh does this).

mod stub;

use drivers::camera::gige::gvcp::{self, code, reg, status};
use drivers::camera::gige::{self, GigeCamera, GigeError};
use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

static PORT_3956: Mutex<()> = Mutex::new(());

/// A running emulated camera, killed on drop.
struct Emulated {
    child: Child,
    addr: SocketAddr,
    _turn: Option<MutexGuard<'static, ()>>,
}

impl Drop for Emulated {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("a free loopback port")
        .port()
}

/// Starts the camera on `port` (3956 takes the lock) with `extra` options and waits for discovery.
fn start(port: u16, extra: &[&str]) -> Emulated {
    let turn = (port == 3956).then(|| PORT_3956.lock().unwrap_or_else(|p| p.into_inner()));
    let child = Command::new(stub::built("firmware_stub"))
        .args([
            "gige-camera",
            "--addr",
            "127.0.0.1",
            "--port",
            &port.to_string(),
        ])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start firmware_stub gige-camera");
    let addr: SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
    let cam = Emulated {
        child,
        addr,
        _turn: turn,
    };
    // `--scene` renders the row before serving: seconds on a busy machine.
    let deadline = Instant::now() + Duration::from_secs(30);
    while Instant::now() < deadline {
        if !gige::discover(addr, Duration::from_millis(100))
            .unwrap()
            .is_empty()
        {
            return cam;
        }
    }
    panic!("the emulated camera on {addr} did not answer discovery within 30 s");
}

/// Runs an aravis tool to completion within 20 s; its stdout.
fn aravis(tool: &str, args: &[&str]) -> String {
    let out = Command::new("timeout")
        .arg("20")
        .arg(tool)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {tool} ({e}): bash scripts/deps.d/gige.sh"));
    assert!(
        out.status.success(),
        "{tool} {args:?}: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn arv_tool_lists_it_and_reads_and_writes_its_features() {
    let _cam = start(3956, &["--width", "320", "--height", "240"]);
    let list = aravis("arv-tool-0.8", &["-a", "127.0.0.1"]);
    assert!(list.contains("127.0.0.1"), "{list}");
    let feats = aravis("arv-tool-0.8", &["-a", "127.0.0.1", "features"]);
    for f in ["Width", "PixelFormat", "ExposureTime", "TriggerSoftware"] {
        assert!(feats.contains(f), "{f} missing from:\n{feats}");
    }
    let a = ["-a", "127.0.0.1", "control"];
    let set = [
        "Width=200",
        "Height=100",
        "PixelFormat=BayerRG8",
        "ExposureTime=20000",
    ];
    aravis("arv-tool-0.8", &[&a[..], &set[..]].concat());
    let got = aravis(
        "arv-tool-0.8",
        &[
            &a[..],
            &[
                "Width",
                "Height",
                "PixelFormat",
                "ExposureTime",
                "PayloadSize",
            ][..],
        ]
        .concat(),
    );
    for want in [
        "Width = 200",
        "Height = 100",
        "PixelFormat = BayerRG8",
        "ExposureTime = 20000",
        "PayloadSize = 20000",
    ] {
        assert!(got.contains(want), "{want} not in:\n{got}");
    }
}

/// The best one-second frame rate `arv-camera-test-0.8` reports from the camera started with
/// `camera` options, run with `tool` options, within 15 s.
fn arv_camera_test_rate(camera: &[&str], tool: &[&str]) -> (u32, Vec<String>) {
    let _cam = start(3956, camera);
    // stdbuf: line-buffered stdout (it execs the tool, so killing the child kills the tool).
    let mut child = Command::new("stdbuf")
        .args([
            "-oL",
            "arv-camera-test-0.8",
            "-n",
            "127.0.0.1",
            "--no-packet-socket",
        ])
        .args(tool)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("run arv-camera-test-0.8 (bash scripts/deps.d/gige.sh)");
    let stdout = child.stdout.take().expect("piped stdout");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let deadline = Instant::now() + Duration::from_secs(15);
    let mut seen = Vec::new();
    let mut best = 0;
    while best < 25 && Instant::now() < deadline {
        let Ok(line) = rx.recv_timeout(Duration::from_millis(200)) else {
            continue;
        };
        // " 30 frames/s -    2.20 MiB/s"
        if let Some(n) = line
            .split("frame")
            .next()
            .and_then(|n| n.trim().parse::<u32>().ok())
        {
            best = best.max(n);
        }
        seen.push(line);
    }
    let _ = child.kill();
    let _ = child.wait();
    (best, seen)
}

#[test]
fn arv_camera_test_receives_frames() {
    // The camera runs at 30 fps.
    let (best, seen) =
        arv_camera_test_rate(&["--width", "320", "--height", "240", "--fps", "30"], &[]);
    assert!(best >= 10, "arv-camera-test-0.8 said:\n{}", seen.join("\n"));
}

#[test]
fn arv_camera_test_receives_extended_ids_with_resends() {
    // aravis switches GevGVSPExtendedIDMode on through our XML, then reads 64-bit block ids past
    // 32 bits and asks for the dropped packets in the extended PACKETRESEND form.
    let camera = [
        "--width",
        "320",
        "--height",
        "240",
        "--fps",
        "30",
        "--first-block-id",
        "4294967290",
        "--loss",
        "0.01",
    ];
    let (best, seen) = arv_camera_test_rate(&camera, &["--features", "GevGVSPExtendedIDMode=On"]);
    assert!(best >= 10, "arv-camera-test-0.8 said:\n{}", seen.join("\n"));
}

/// `(x + y + k) mod 256`, the emulated camera's ramp, with `k` the frame's own offset.
fn is_test_pattern(data: &[u8], w: usize, h: usize) -> bool {
    let k = usize::from(data[0]);
    data.len() == w * h
        && (0..h).all(|y| (0..w).all(|x| usize::from(data[y * w + x]) == (x + y + k) % 256))
}

/// 100 frames at `fps`, checked against the test pattern.
fn hundred_frames(fps: &str, extra: &[&str]) -> gige::StreamStats {
    let emu = start(
        free_port(),
        &[
            &["--width", "320", "--height", "240", "--fps", fps][..],
            extra,
        ]
        .concat(),
    );
    let mut cam = GigeCamera::open(emu.addr, true).unwrap();
    let mut bad = Vec::new();
    let mut frames = 0;
    let stats = cam
        .grab(100, Duration::from_secs(3), |f| {
            frames += 1;
            assert_eq!((f.width, f.height, f.pixel_format), (320, 240, 0x0108_0001));
            if !is_test_pattern(&f.data, 320, 240) {
                bad.push(f.block_id);
            }
        })
        .unwrap();
    assert_eq!(frames, 100);
    assert!(bad.is_empty(), "frames {bad:?} are not the test pattern");
    stats
}

#[test]
fn our_client_receives_hundred_complete_frames() {
    let stats = hundred_frames("100", &[]);
    assert_eq!(stats.incomplete, 0, "{stats:?}");
    assert_eq!(stats.lost_packets, 0, "{stats:?}");
}

#[test]
fn two_percent_loss_is_recovered_by_resends() {
    // At 30 fps a resent packet has a frame time to arrive even on a busy machine (at 100 fps with
    // other builds running, one frame in a few runs was given up before its resend came).
    let stats = hundred_frames("30", &["--loss", "0.02", "--seed", "3"]);
    assert_eq!(stats.incomplete, 0, "{stats:?}");
    assert!(stats.resent_packets > 0, "{stats:?}");
}

#[test]
fn software_trigger_sends_one_frame_per_trigger() {
    let emu = start(free_port(), &["--width", "64", "--height", "48"]);
    let mut cam = GigeCamera::open(emu.addr, true).unwrap();
    cam.set_enum("TriggerMode", "On").unwrap();
    assert_eq!(cam.get_enum("TriggerSource").unwrap(), "Software");
    let mut rx = cam.start_stream().unwrap();
    assert!(
        rx.next_frame(Duration::from_millis(300)).is_err(),
        "a frame came without a trigger"
    );
    for _ in 0..3 {
        cam.execute("TriggerSoftware").unwrap();
        let f = rx.next_frame(Duration::from_secs(2)).unwrap();
        assert!(is_test_pattern(&f.data, 64, 48));
        rx.recycle(f);
    }
    cam.stop_stream().unwrap();
    assert_eq!(rx.stats().incomplete, 0);
}

#[test]
fn features_and_privilege_through_our_client() {
    let emu = start(
        free_port(),
        &[
            "--width",
            "3072",
            "--height",
            "2048",
            "--pixel-format",
            "BayerRG8",
        ],
    );
    let mut cam = GigeCamera::open(emu.addr, true).unwrap();
    assert_eq!(cam.get_int("Width").unwrap(), 3072);
    assert_eq!(cam.get_enum("PixelFormat").unwrap(), "BayerRG8");
    assert_eq!(cam.get_int("PayloadSize").unwrap(), 3072 * 2048);
    cam.set_int("Width", 1024).unwrap();
    cam.set_enum("PixelFormat", "RGB8").unwrap();
    assert_eq!(cam.get_int("PayloadSize").unwrap(), 1024 * 2048 * 3);
    cam.set_float("ExposureTime", 5000.0).unwrap();
    assert_eq!(cam.get_float("ExposureTime").unwrap(), 5000.0);
    assert!(cam.set_int("Width", 4000).is_err(), "past the sensor");
    match GigeCamera::open(emu.addr, true) {
        Err(GigeError::InUse(_)) => {}
        Err(e) => panic!("expected 'in use', got {e}"),
        Ok(_) => panic!("a second exclusive controller was accepted"),
    }
}

/// One raw GVCP transaction from `sock`; the ack's status and payload.
fn raw(sock: &UdpSocket, to: SocketAddr, datagram: &[u8]) -> (u16, Vec<u8>) {
    sock.send_to(datagram, to).unwrap();
    let mut buf = [0u8; 1500];
    let n = sock.recv(&mut buf).expect("an acknowledge");
    let ack = gvcp::parse_ack(&buf[..n]).expect("a well-formed acknowledge");
    (ack.status, ack.payload.to_vec())
}

#[test]
fn malformed_commands_get_error_acks_and_the_heartbeat_expires() {
    let emu = start(free_port(), &[]);
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let to = emu.addr;
    let ack = gvcp::FLAG_ACK_REQUIRED;
    // Length field says 9 bytes, none follow.
    assert_eq!(
        raw(&sock, to, &[0x42, 1, 0, 0x80, 0, 9, 0, 5]).0,
        status::INVALID_PARAMETER
    );
    assert_eq!(
        raw(&sock, to, &gvcp::encode_cmd(ack, 0x1234, 6, &[])).0,
        status::NOT_IMPLEMENTED
    );
    let rd = |a: u32| gvcp::encode_cmd(ack, code::READREG_CMD, 7, &a.to_be_bytes());
    assert_eq!(raw(&sock, to, &rd(0x0A01)).0, status::BAD_ALIGNMENT);
    assert_eq!(raw(&sock, to, &rd(0x0800_0000)).0, status::INVALID_ADDRESS);
    assert_eq!(
        raw(
            &sock,
            to,
            &gvcp::encode_cmd(ack, code::READREG_CMD, 8, &[1, 2])
        )
        .0,
        status::INVALID_PARAMETER
    );
    let wr = |a: u32, v: u32| {
        let p = [a.to_be_bytes(), v.to_be_bytes()].concat();
        gvcp::encode_cmd(ack, code::WRITEREG_CMD, 9, &p)
    };
    assert_eq!(
        raw(&sock, to, &wr(reg::HEARTBEAT_TIMEOUT, 500)).0,
        status::ACCESS_DENIED,
        "no privilege yet"
    );
    assert_eq!(
        raw(&sock, to, &wr(reg::CCP, gvcp::ccp::CONTROL)).0,
        status::SUCCESS
    );
    assert_eq!(
        raw(&sock, to, &wr(reg::HEARTBEAT_TIMEOUT, 500)).0,
        status::SUCCESS
    );
    // Silent for more than 500 ms: the privilege goes, and our client may take it.
    std::thread::sleep(Duration::from_millis(900));
    let cam = GigeCamera::open(emu.addr, true).expect("the privilege expired");
    drop(cam);
    assert!(
        !gige::discover(to, Duration::from_millis(200))
            .unwrap()
            .is_empty()
    );
}

/// Rows 0, h/2 and h-1 of a frame are the ramp (a cheap check, fast enough not to hold up reception).
fn rows_are_test_pattern(data: &[u8], w: usize, h: usize) -> bool {
    let k = usize::from(data[0]);
    data.len() == w * h
        && [0, h / 2, h - 1]
            .iter()
            .all(|&y| (0..w).all(|x| usize::from(data[y * w + x]) == (x + y + k) % 256))
}

/// Streams of tens of seconds take turns: two at once would measure the machine, not the client.
static LONG_STREAM: Mutex<()> = Mutex::new(());

/// 30 s of the MV-CA060-10GC's stream (3072x2048 BayerRG8 at 17 fps, about 860 Mbit/s) on loopback.
fn thirty_seconds_of_mv_ca060(extra: &[&str]) -> (gige::StreamStats, f64) {
    let _turn = LONG_STREAM.lock().unwrap_or_else(|p| p.into_inner());
    let emu = start(
        free_port(),
        &[
            &[
                "--width",
                "3072",
                "--height",
                "2048",
                "--pixel-format",
                "BayerRG8",
                "--fps",
                "17",
            ][..],
            extra,
        ]
        .concat(),
    );
    let mut cam = GigeCamera::open(emu.addr, true).unwrap();
    let mut bad = Vec::new();
    let started = Instant::now();
    let stats = cam
        .grab(30 * 17, Duration::from_secs(3), |f| {
            assert_eq!(
                (f.width, f.height, f.pixel_format),
                (3072, 2048, 0x0108_0009)
            );
            if !rows_are_test_pattern(&f.data, 3072, 2048) {
                bad.push(f.block_id);
            }
        })
        .unwrap();
    let seconds = started.elapsed().as_secs_f64();
    assert!(bad.is_empty(), "frames {bad:?} are not the test pattern");
    eprintln!("MV-CA060-10GC {extra:?}: {seconds:.1} s, {stats:?}");
    (stats, seconds)
}

#[test]
fn mv_ca060_streams_30_s_with_no_incomplete_frame() {
    let (stats, seconds) = thirty_seconds_of_mv_ca060(&[]);
    assert_eq!((stats.frames, stats.incomplete), (510, 0), "{stats:?}");
    assert!(seconds >= 29.0, "510 frames at 17 fps in {seconds:.1} s");
}

#[test]
fn mv_ca060_streams_30_s_with_2_percent_loss_and_no_incomplete_frame() {
    let (stats, _) = thirty_seconds_of_mv_ca060(&["--loss", "0.02", "--seed", "5"]);
    assert_eq!((stats.frames, stats.incomplete), (510, 0), "{stats:?}");
    // 2 % of about 4,200 packets a frame are dropped at first sending and must come back as resends.
    assert!(stats.resent_packets > 510 * 4200 / 100, "{stats:?}");
}

/// Block ids of `n` frames with extended ids `on` or off, from a camera whose first id is `first`.
fn block_ids(first: u64, extended: bool, n: usize) -> (Vec<u64>, gige::StreamStats) {
    let emu = start(
        free_port(),
        &[
            "--width",
            "64",
            "--height",
            "48",
            "--fps",
            "100",
            "--loss",
            "0.05",
            "--first-block-id",
            &first.to_string(),
        ],
    );
    let mut cam = GigeCamera::open(emu.addr, true).unwrap();
    cam.set_extended_ids(extended).unwrap();
    let mut ids = Vec::new();
    let stats = cam
        .grab(n, Duration::from_secs(3), |f| {
            assert!(is_test_pattern(&f.data, 64, 48));
            ids.push(f.block_id);
        })
        .unwrap();
    (ids, stats)
}

#[test]
fn sixteen_bit_block_ids_wrap_from_ffff_to_1() {
    let (ids, stats) = block_ids(0xFFF0, false, 40);
    assert_eq!(stats.incomplete, 0, "{stats:?}");
    let wrapped = ids.windows(2).filter(|w| w[1] < w[0]).count();
    assert_eq!(wrapped, 1, "{ids:?}");
    assert!(ids.contains(&0xFFFF) && ids.contains(&1) && !ids.contains(&0));
    assert!(
        stats.resent_packets > 0,
        "loss was recovered by 16-bit resends"
    );
}

#[test]
fn extended_block_ids_go_past_32_bits() {
    let first = (1u64 << 40) - 5;
    let (ids, stats) = block_ids(first, true, 40);
    assert_eq!(stats.incomplete, 0, "{stats:?}");
    assert_eq!(ids, (first..first + 40).collect::<Vec<_>>());
    assert!(
        stats.resent_packets > 0,
        "loss was recovered by extended resends"
    );
}

#[test]
fn a_lost_camera_is_reported_and_reconnected_when_it_answers_again() {
    use drivers::camera::gige::Session;
    let port = free_port();
    let args = ["--width", "64", "--height", "48", "--fps", "50"];
    let emu = start(port, &args);
    let mut s = Session::open(emu.addr, true, &[], false, Instant::now()).unwrap();
    for _ in 0..5 {
        let f = s.next_frame(Duration::from_secs(2)).unwrap();
        assert!(is_test_pattern(&f.data, 64, 48));
        s.recycle(f);
    }
    drop(emu); // the camera goes away (killed)
    let deadline = Instant::now() + Duration::from_secs(10);
    let lost = loop {
        assert!(Instant::now() < deadline, "the loss was never reported");
        match s.next_frame(Duration::from_millis(500)) {
            Ok(f) => s.recycle(f),
            Err(GigeError::Lost(m)) => break m,
            Err(_) => {} // a timeout before the heartbeat noticed
        }
    };
    assert!(!s.is_connected(), "{lost}");
    assert!(
        matches!(
            s.next_frame(Duration::from_millis(100)),
            Err(GigeError::Lost(_))
        ),
        "reported connected while the camera is away"
    );
    let _emu = start(port, &args); // it answers again, on the same address
    let deadline = Instant::now() + Duration::from_secs(15);
    let f = loop {
        assert!(Instant::now() < deadline, "never reconnected");
        match s.next_frame(Duration::from_millis(500)) {
            Ok(f) => break f,
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
        }
    };
    assert!(is_test_pattern(&f.data, 64, 48));
    assert_eq!(s.reconnects(), 1);
    assert!(s.is_connected());
}

#[test]
fn a_stereo_pair_of_emulated_cameras_triggers_together_and_pairs_by_timestamp() {
    use drivers::camera::gige::GigeStereo;
    use drivers::camera::{CameraError, StereoCalibration, StereoCamera};
    let args = ["--width", "64", "--height", "48"];
    let (l, r) = (start(free_port(), &args), start(free_port(), &args));
    let tolerance = 0.010;
    let mut rig = GigeStereo::open(
        l.addr,
        r.addr,
        &[],
        StereoCalibration::zed2_hd(),
        tolerance,
        Duration::from_secs(2),
    )
    .unwrap();
    // A pair whose frames lie further apart than the tolerance is refused, and the next trigger
    // tries again: a loaded host can delay one camera's trigger. Every trigger makes one frame of
    // each camera, so the ramp's value is the trigger's number either way.
    let (mut last, mut triggers, mut refused) = (f64::NEG_INFINITY, 0u8, 0);
    for _ in 0..20 {
        let p = loop {
            let n = triggers;
            triggers += 1;
            match rig.next_pair() {
                Ok(p) => break (n, p),
                Err(CameraError::Unsynchronised(skew)) if refused < 3 => {
                    eprintln!("trigger {n}: pair refused, {skew:.4} s apart");
                    refused += 1;
                }
                Err(e) => panic!("trigger {n}: {e}"),
            }
        };
        let (n, p) = p;
        assert_eq!(p.left.dimensions(), (64, 48));
        assert_eq!(p.right.dimensions(), (64, 48));
        // The emulated camera's ramp starts at its frame number: both cameras saw the same trigger.
        assert_eq!(p.left.get_pixel(0, 0).0, [n; 3]);
        assert_eq!(p.right.get_pixel(0, 0).0, [n; 3]);
        assert!((p.left_stamp_s - p.right_stamp_s).abs() <= tolerance);
        assert!(p.left_stamp_s > last, "stamps go forward");
        last = p.left_stamp_s;
        assert_eq!(p.calibration_id, rig.calibration().id);
    }
    assert_eq!(rig.unpaired(), 0);
    let (ls, rs) = rig.sessions();
    let frames = u64::from(triggers);
    assert_eq!((ls.stats().frames, rs.stats().frames), (frames, frames));
}

#[test]
fn scene_streams_the_render_of_the_virtual_row_as_firmware_stub_render_writes_it() {
    let dir = std::env::temp_dir().join(format!("harvester-gige-scene-{}", std::process::id()));
    let status = Command::new(stub::built("firmware_stub"))
        .args(["render", "--crop", "tomato", "--seed", "7", "--out"])
        .arg(&dir)
        .stdout(Stdio::null())
        .status()
        .expect("run firmware_stub render");
    assert!(status.success());
    for side in ["left", "right"] {
        let png = image::open(dir.join(format!("{side}.png")))
            .unwrap()
            .to_rgb8();
        let emu = start(
            free_port(),
            &[
                "--width",
                "1280",
                "--height",
                "720",
                "--pixel-format",
                "RGB8",
                "--scene",
                "tomato",
                "--scene-seed",
                "7",
                "--scene-side",
                side,
            ],
        );
        let mut cam = GigeCamera::open(emu.addr, true).unwrap();
        let mut frames = Vec::new();
        cam.grab(2, Duration::from_secs(3), |f| frames.push(f.data.clone()))
            .unwrap();
        assert_eq!(frames.len(), 2);
        for f in &frames {
            assert!(f == png.as_raw(), "the {side} frame is not {side}.png");
        }
        // A Bayer window of the same render: each pixel its own colour of the RGB image.
        cam.set_int("Width", 640).unwrap();
        cam.set_int("OffsetX", 100).unwrap();
        cam.set_enum("PixelFormat", "BayerRG8").unwrap();
        let mut bayer = Vec::new();
        cam.grab(1, Duration::from_secs(3), |f| bayer = f.data.clone())
            .unwrap();
        let ok = (0..720).all(|y| {
            (0..640).all(|x| {
                let c = match (x % 2, y % 2) {
                    (0, 0) => 0,
                    (1, 1) => 2,
                    _ => 1,
                };
                bayer[y * 640 + x] == png.get_pixel(100 + x as u32, y as u32).0[c]
            })
        });
        assert!(ok, "the BayerRG8 window is not the {side} render's mosaic");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
