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
    let child = Command::new(stub::binary())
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
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        if !gige::discover(addr, Duration::from_millis(100))
            .unwrap()
            .is_empty()
        {
            return cam;
        }
    }
    panic!("the emulated camera on {addr} did not answer discovery within 10 s");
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

#[test]
fn arv_camera_test_receives_frames() {
    let _cam = start(3956, &["--width", "320", "--height", "240", "--fps", "30"]);
    // stdbuf: line-buffered stdout (it execs the tool, so killing the child kills the tool).
    let mut child = Command::new("stdbuf")
        .args([
            "-oL",
            "arv-camera-test-0.8",
            "-n",
            "127.0.0.1",
            "--no-packet-socket",
        ])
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
    // The best one-second rate it reports; the camera runs at 30 fps.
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
