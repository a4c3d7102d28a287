//! `drivers::camera::zed2` against the emulated ZED 2 (`firmware_stub zed2`): discovery on the
//! emulator's sysfs tree, and `harvester camera list` / `camera grab --zed` run as processes under
//! the emulator's LD_PRELOAD shim (it must be loaded when a program starts, so the driver runs in a
//! child), through the `v4l` crate's real calls.

mod zed2;

use drivers::camera::zed2::discovery::{self, DiscoveryError, Model, Roots};
use std::path::Path;
use std::process::Stdio;

/// `harvester ARGS` under the emulator; (success, stdout, stderr).
fn harvester(cam: &zed2::Emulated, args: &[&str]) -> (bool, String, String) {
    let out = cam
        .command(zed2::harvester().to_str().unwrap())
        .args(args)
        .arg("--sysfs")
        .arg(cam.sysfs())
        .arg("--dev")
        .arg(cam.dev())
        .output()
        .expect("run harvester");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn grab(cam: &zed2::Emulated, extra: &[&str]) -> (bool, String, String) {
    let calib = zed2::conf().parent().unwrap().to_str().unwrap().to_string();
    let mut args = vec![
        "camera",
        "grab",
        "--zed",
        "--json",
        "--calibration-dir",
        &calib,
    ];
    args.extend_from_slice(extra);
    harvester(cam, &args)
}

/// Another vendor's camera beside the ZED in the emulator's sysfs (a webcam, 046d:0825).
fn add_webcam(root: &Path) {
    let usb = root.join("sys/devices/pci0000:00/0000:00:14.0/usb1/1-3");
    let node = usb.join("1-3:1.0/video4linux/video2");
    std::fs::create_dir_all(&node).unwrap();
    std::fs::write(usb.join("idVendor"), "046d\n").unwrap();
    std::fs::write(usb.join("idProduct"), "0825\n").unwrap();
    std::fs::write(node.join("index"), "0\n").unwrap();
    std::os::unix::fs::symlink(&node, root.join("sys/class/video4linux/video2")).unwrap();
}

#[test]
fn discovery_finds_the_zed_and_its_imu_and_refuses_another_camera() {
    let cam = zed2::start(&[]);
    add_webcam(&cam.root);
    let roots = Roots {
        sys: cam.sysfs(),
        dev: cam.dev(),
    };
    let found = discovery::discover(&roots);
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(found[0].model, Model::Zed2);
    assert_eq!(found[0].video, cam.dev().join("video0"));
    assert_eq!(found[0].hidraw, Some(cam.dev().join("hidraw0")));
    assert_eq!(found[0].firmware, "1523");
    let e = discovery::identify(&roots, &cam.dev().join("video2")).unwrap_err();
    assert!(
        matches!(e, DiscoveryError::NotAZed { vendor: 0x046d, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("not a ZED 2"), "{e}");
    let e = discovery::identify(&roots, &cam.dev().join("video7")).unwrap_err();
    assert!(e.to_string().contains("no such video node"), "{e}");
}

#[test]
fn camera_list_shows_the_serial_read_through_the_extension_unit() {
    let cam = zed2::start(&["--serial", "31415926", "--product", "zed2i"]);
    let (ok, out, err) = harvester(&cam, &["camera", "list", "--json"]);
    assert!(ok, "{err}");
    let doc: serde_json::Value = serde_json::from_str(&out).unwrap();
    let zed = &doc["zed"][0];
    assert_eq!(zed["serial"], 31415926, "{doc}");
    assert_eq!(zed["model"], "ZED 2i");
    assert_eq!(zed["firmware"], "1523");
}

#[test]
fn grab_accounts_for_every_frame_the_camera_sent() {
    // Every 10th frame is lost on the way: at least 5 gaps among 60 pairs.
    let cam = zed2::start(&["--skip-every", "10"]);
    let (ok, out, err) = grab(&cam, &["--mode", "vga@100", "--frames", "60"]);
    assert!(ok, "{err}");
    let r: serde_json::Value = serde_json::from_str(&out).unwrap();
    println!("vga@100, 60 pairs: {r}");
    assert_eq!(r["frames"], 60);
    assert_eq!(r["serial"], 8452341);
    assert!(
        r["conf"].as_str().unwrap().ends_with("SN8452341.conf"),
        "{r}"
    );
    assert_eq!(
        (r["width"].clone(), r["height"].clone()),
        (672.into(), 376.into())
    );
    // Every sequence number from the first to the last is a pair delivered, dropped or incomplete.
    let n = |k: &str| r[k].as_u64().unwrap();
    assert!(n("dropped") >= 5, "{r}");
    assert_eq!(
        n("last_sequence") - n("first_sequence") + 1,
        n("frames") + n("dropped") + n("incomplete"),
        "{r}"
    );
}

#[test]
fn a_pair_taken_as_the_runner_takes_it_was_exposed_after_it_was_asked_for() {
    let cam = zed2::start(&[]);
    // Half a second between asks at 30 fps: the grab's 8 buffers are full of frames from before
    // each ask (after the first, which starts the stream), and a pair must be none of them.
    let (ok, out, err) = grab(
        &cam,
        &["--mode", "vga@30", "--frames", "3", "--every", "0.5"],
    );
    assert!(ok, "{err}");
    let r: serde_json::Value = serde_json::from_str(&out).unwrap();
    println!("vga@30, a pair every 0.5 s: {r}");
    let after = r["exposed_after_ask_s"].as_array().unwrap();
    assert_eq!(after.len(), 3, "{r}");
    for (k, a) in after.iter().enumerate() {
        let a = a.as_f64().unwrap();
        assert!(
            a >= 0.0,
            "pair {k} was exposed {:.3} s before it was asked for",
            -a
        );
    }
}

/// The sequence number the emulator stamps into row 0 of an eye (32 blocks of 8 pixels).
fn stamp(img: &image::RgbImage) -> u32 {
    (0..32).fold(0, |acc, bit| {
        (acc << 1) | u32::from(img.get_pixel(bit * 8 + 4, 0).0[1] > 128)
    })
}

#[test]
fn both_eyes_of_every_pair_come_from_the_same_frame() {
    let cam = zed2::start(&[]);
    let out_dir = cam.root.join("pairs");
    let (ok, out, err) = grab(
        &cam,
        &[
            "--mode",
            "hd720@15",
            "--frames",
            "6",
            "--out",
            out_dir.to_str().unwrap(),
        ],
    );
    assert!(ok, "{err}");
    let r: serde_json::Value = serde_json::from_str(&out).unwrap();
    let mut pairs = 0;
    for e in std::fs::read_dir(&out_dir).unwrap().flatten() {
        let name = e.file_name().into_string().unwrap();
        let Some(seq) = name
            .strip_prefix("frame-")
            .and_then(|s| s.strip_suffix("-left.png"))
        else {
            continue;
        };
        let seq: u32 = seq.parse().unwrap();
        let left = image::open(e.path()).unwrap().to_rgb8();
        let right = image::open(out_dir.join(format!("frame-{seq:08}-right.png")))
            .unwrap()
            .to_rgb8();
        assert_eq!(left.dimensions(), (1280, 720));
        assert_eq!((stamp(&left), stamp(&right)), (seq, seq), "pair {name}");
        pairs += 1;
    }
    assert_eq!(pairs as u64 + r["unsaved"].as_u64().unwrap(), 6, "{r}");
}

#[test]
fn a_setting_out_of_range_is_refused_with_the_range_and_a_good_one_is_taken() {
    let cam = zed2::start(&[]);
    let (ok, _, err) = grab(
        &cam,
        &["--mode", "vga@15", "--frames", "1", "--set", "gain=300"],
    );
    assert!(!ok);
    assert!(
        err.contains("gain 300 is out of range: the camera takes 0..=100"),
        "{err}"
    );
    let (ok, _, err) = grab(
        &cam,
        &[
            "--mode",
            "vga@15",
            "--frames",
            "1",
            "--set",
            "white-balance=5000",
            "--set",
            "auto-white-balance=0",
        ],
    );
    assert!(ok, "{err}");
    let mut c = cam.command("v4l2-ctl");
    c.arg("-d").arg(&cam.video).args([
        "--get-ctrl",
        "white_balance_temperature,white_balance_automatic",
    ]);
    let (ok, out) = zed2::run_tool(c, "v4l-utils");
    assert!(
        ok && out.contains("white_balance_temperature: 5000")
            && out.contains("white_balance_automatic: 0"),
        "{out}"
    );
}

#[test]
fn bad_modes_nodes_and_calibrations_are_clear_errors() {
    let cam = zed2::start(&[]);
    add_webcam(&cam.root);
    let (ok, _, err) = grab(&cam, &["--mode", "hd1080@60", "--frames", "1"]);
    assert!(!ok && err.contains("no 60 fps at hd1080"), "{err}");
    let webcam = cam.dev().join("video2");
    let (ok, _, err) = grab(
        &cam,
        &["--device", webcam.to_str().unwrap(), "--frames", "1"],
    );
    assert!(
        !ok && err.contains("not a ZED 2") && err.contains("046d:0825"),
        "{err}"
    );
    let other = zed2::conf().with_file_name("SN1267.conf");
    let (ok, _, err) = harvester(
        &cam,
        &[
            "camera",
            "grab",
            "--zed",
            "--frames",
            "1",
            "--calibration",
            other.to_str().unwrap(),
        ],
    );
    assert!(
        !ok && err.contains("calibration of serial 1267") && err.contains("serial 8452341"),
        "{err}"
    );
    let empty = cam.root.join("no-confs");
    std::fs::create_dir_all(&empty).unwrap();
    let (ok, _, err) = harvester(
        &cam,
        &[
            "camera",
            "grab",
            "--zed",
            "--frames",
            "1",
            "--calibration-dir",
            empty.to_str().unwrap(),
        ],
    );
    assert!(!ok && err.contains("no SN8452341.conf"), "{err}");
    // A conf without the streamed resolution.
    let partial = cam.root.join("partial");
    std::fs::create_dir_all(&partial).unwrap();
    let text = std::fs::read_to_string(zed2::conf()).unwrap();
    let cut = text
        .find("[LEFT_CAM_VGA]")
        .map_or(text.as_str(), |i| &text[..i]);
    let cut: String = cut
        .lines()
        .filter(|l| !l.contains("RIGHT_CAM_VGA"))
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(partial.join("SN8452341.conf"), cut).unwrap();
    let (ok, _, err) = harvester(
        &cam,
        &[
            "camera",
            "grab",
            "--zed",
            "--mode",
            "vga@30",
            "--frames",
            "1",
            "--calibration-dir",
            partial.to_str().unwrap(),
        ],
    );
    assert!(!ok && err.contains("VGA"), "{err}");
}

#[test]
fn the_camera_unplugged_mid_stream_ends_the_grab_with_a_disconnection() {
    let mut cam = zed2::start(&[]);
    let out_dir = cam.root.join("unplug");
    let calib = zed2::conf().parent().unwrap().to_path_buf();
    let child = cam
        .command(zed2::harvester().to_str().unwrap())
        .args([
            "camera",
            "grab",
            "--zed",
            "--mode",
            "vga@30",
            "--seconds",
            "600",
            "--out",
        ])
        .arg(&out_dir)
        .arg("--calibration-dir")
        .arg(&calib)
        .arg("--sysfs")
        .arg(cam.sysfs())
        .arg("--dev")
        .arg(cam.dev())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Unplug once pairs are arriving (the first PNG is written).
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while std::fs::read_dir(&out_dir).map_or(0, |d| d.count()) == 0 {
        assert!(std::time::Instant::now() < deadline, "no pair arrived");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    cam.unplug();
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("camera disconnected") && err.contains("video0"),
        "{err}"
    );
}
