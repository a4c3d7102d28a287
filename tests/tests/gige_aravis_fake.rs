//! Our GigE Vision client against aravis's own fake camera (`arv-fake-gv-camera-0.8 -i 127.0.0.1`,
//! Debian package aravis-tools, installed by scripts/deps.d/gige.sh): discovery, GenICam features
//! through its XML, and 100 complete frames of its test pattern.
//!
//! The fake camera only starts on 127.0.0.1 (an address an interface really has) and port 3956, so the
//! tests take turns through a lock; each starts its own fake camera and kills it when done.

use drivers::camera::gige::{self, GigeCamera};
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard};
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

#[test]
fn hundred_frames_complete_with_the_test_pattern() {
    let fake = start_fake();
    let mut cam = GigeCamera::open(fake.addr, true).unwrap();
    cam.set_int("Width", 256).unwrap();
    cam.set_int("Height", 128).unwrap();
    let mut frames = 0;
    let mut bad = Vec::new();
    let stats = cam
        .grab(100, Duration::from_secs(3), |f| {
            frames += 1;
            assert_eq!((f.width, f.height, f.pixel_format), (256, 128, 0x0108_0001));
            // aravis's diagonal ramp: (x + y + frame offset) % 255, at gain 0 and 10 ms exposure.
            let k = u32::from(f.data[0]);
            let ok = (0..128u32).all(|y| {
                (0..256u32).all(|x| u32::from(f.data[(y * 256 + x) as usize]) == (x + y + k) % 255)
            });
            if !ok {
                bad.push(f.block_id);
            }
        })
        .unwrap();
    assert_eq!(frames, 100);
    assert_eq!(stats.incomplete, 0, "{stats:?}");
    assert!(bad.is_empty(), "frames {bad:?} are not the test pattern");
}
