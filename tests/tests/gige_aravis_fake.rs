//! Our GigE Vision client against aravis's own fake camera (`arv-fake-gv-camera-0.8 -i 127.0.0.1`,
//! Debian package aravis-tools, installed by scripts/deps.d/gige.sh): discovery, GenICam features
//! through its XML, 100 complete frames of its test pattern, and whole frames from a camera that
//! stalls inside them.
//!
//! The fake camera only starts on 127.0.0.1 (an address an interface really has) and port 3956, so the
//! tests take turns through a lock; each starts its own fake camera and kills it when done.

use drivers::camera::gige::{self, GigeCamera};
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

const FAKE: &str = "arv-fake-gv-camera-0.8";

/// The fake camera as a child process, killed on drop.
struct FakeCamera {
    child: Child,
    addr: SocketAddr,
    _turn: MutexGuard<'static, ()>,
}

impl Drop for FakeCamera {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start_fake() -> FakeCamera {
    let turn = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let ip = "127.0.0.1";
    let child = Command::new(FAKE)
        .args(["-i", ip])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| {
            panic!("cannot run {FAKE} ({e}): install aravis-tools (bash scripts/deps.d/gige.sh)")
        });
    let addr: SocketAddr = format!("{ip}:3956").parse().unwrap();
    let cam = FakeCamera {
        child,
        addr,
        _turn: turn,
    };
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        if !gige::discover(addr, Duration::from_millis(200))
            .unwrap()
            .is_empty()
        {
            return cam;
        }
    }
    panic!("{FAKE} on {ip} did not answer discovery within 10 s");
}

#[test]
fn discovery_finds_the_fake_camera() {
    let cam = start_fake();
    let found = gige::discover(cam.addr, Duration::from_millis(300)).unwrap();
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(found[0].manufacturer, "Aravis");
    assert_eq!(found[0].address, cam.addr);
}

#[test]
fn features_read_and_write_through_its_genicam_xml() {
    let fake = start_fake();
    let mut cam = GigeCamera::open(fake.addr, true).unwrap();
    assert_eq!(cam.get_int("Width").unwrap(), 512);
    assert_eq!(cam.get_int("Height").unwrap(), 512);
    assert_eq!(cam.get_enum("PixelFormat").unwrap(), "Mono8");
    cam.set_int("Width", 320).unwrap();
    cam.set_int("Height", 240).unwrap();
    assert_eq!(cam.get_int("Width").unwrap(), 320);
    assert_eq!(cam.get_int("Height").unwrap(), 240);
    assert_eq!(cam.get_int("PayloadSize").unwrap(), 320 * 240);
    let exp = cam.exposure_feature();
    cam.set_float(exp, 20_000.0).unwrap();
    assert_eq!(cam.get_float(exp).unwrap(), 20_000.0);
    assert!(
        cam.set_int("Width", 100_000).is_err(),
        "out of range must be refused"
    );
    assert!(cam.set_enum("PixelFormat", "NoSuchFormat").is_err());
    cam.set_enum("TriggerMode", "Off").unwrap();
    assert_eq!(cam.get_enum("TriggerMode").unwrap(), "Off");
}

#[test]
fn a_second_controller_is_told_the_camera_is_in_use() {
    let fake = start_fake();
    let _first = GigeCamera::open(fake.addr, true).unwrap();
    match GigeCamera::open(fake.addr, true) {
        Err(gige::GigeError::InUse(_)) => {}
        Err(e) => panic!("expected 'in use', got {e}"),
        Ok(_) => panic!("a second exclusive controller was accepted"),
    }
}

/// Grabs `n` frames of `w x h` and checks each against aravis's diagonal ramp,
/// `(x + y + frame offset) % 255` at gain 0 and 10 ms exposure.
fn grab_test_pattern(cam: &mut GigeCamera, n: usize, w: u32, h: u32) -> gige::StreamStats {
    cam.set_int("Width", i64::from(w)).unwrap();
    cam.set_int("Height", i64::from(h)).unwrap();
    let mut frames = 0;
    let mut bad = Vec::new();
    let stats = cam
        .grab(n, Duration::from_secs(3), |f| {
            frames += 1;
            assert_eq!((f.width, f.height, f.pixel_format), (w, h, 0x0108_0001));
            let k = u32::from(f.data[0]);
            let ok = (0..h).all(|y| {
                (0..w).all(|x| u32::from(f.data[(y * w + x) as usize]) == (x + y + k) % 255)
            });
            if !ok {
                bad.push(f.block_id);
            }
        })
        .unwrap();
    assert_eq!(frames, n);
    assert!(bad.is_empty(), "frames {bad:?} are not the test pattern");
    stats
}

#[test]
fn hundred_frames_complete_with_the_test_pattern() {
    let fake = start_fake();
    let mut cam = GigeCamera::open(fake.addr, true).unwrap();
    let stats = grab_test_pattern(&mut cam, 100, 256, 128);
    assert_eq!(stats.incomplete, 0, "{stats:?}");
}

/// Pauses a process with SIGSTOP for 40 ms in every 43 until stopped or dropped, so that a failing
/// test never leaves it signalling a pid that is reused once the process is reaped.
struct Staller {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<u32>>,
}

impl Staller {
    fn start(pid: libc::pid_t) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::spawn(move || {
            let mut stalls = 0;
            while !flag.load(Ordering::Relaxed) {
                // SAFETY: kill(2) on a child of this process that is not reaped while we run.
                unsafe { libc::kill(pid, libc::SIGSTOP) };
                std::thread::sleep(Duration::from_millis(40));
                // SAFETY: as above.
                unsafe { libc::kill(pid, libc::SIGCONT) };
                std::thread::sleep(Duration::from_millis(3));
                stalls += 1;
            }
            stalls
        });
        Self {
            stop,
            thread: Some(thread),
        }
    }

    /// Stops stalling and returns how many stalls there were.
    fn finish(&mut self) -> u32 {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().map_or(0, |t| t.join().unwrap_or(0))
    }
}

impl Drop for Staller {
    fn drop(&mut self) {
        self.finish();
    }
}

/// A software camera, or a loaded host whose network softirq runs late, pauses inside a frame; the
/// fake camera takes no resends, so its quiet block must wait for the rest rather than be given up
/// (a pause of more than 15 ms once failed the test above in CI). A 512 x 512 frame is about 190
/// packets, so some stalls fall inside one: with the old give-up after 15 ms of silence, this test
/// failed 7 runs in 8.
#[test]
fn frames_complete_while_the_camera_stalls_inside_them() {
    let fake = start_fake();
    let mut cam = GigeCamera::open(fake.addr, true).unwrap();
    let mut staller = Staller::start(libc::pid_t::try_from(fake.child.id()).unwrap());
    let stats = grab_test_pattern(&mut cam, 50, 512, 512);
    let stalls = staller.finish();
    assert!(stalls >= 10, "only {stalls} stalls");
    assert_eq!(stats.incomplete, 0, "{stats:?}");
}
