//! The ZED 2's sensor MCU over hidraw against the emulated camera: `harvester camera grab --zed
//! --imu-out` (run under the emulator's LD_PRELOAD shim) reads the stream beside the frames; its
//! samples are compared with the emulator's scripted motion, its rate counted on the MCU's clock
//! and the host's, and the samples marked at a frame's start compared with the frames' timestamps.

mod zed2;

use drivers::camera::zed2::imu::{ACCEL_SCALE, GYRO_SCALE, MAG_SCALE, RATE_HZ, TEMP_SCALE};
use firmware_stub::zed2::motion;

fn grab(cam: &zed2::Emulated, extra: &[&str]) -> (bool, String, String) {
    let calib = zed2::conf().parent().unwrap().to_str().unwrap().to_string();
    let out = cam
        .command(zed2::harvester().to_str().unwrap())
        .args([
            "camera",
            "grab",
            "--zed",
            "--json",
            "--calibration-dir",
            &calib,
        ])
        .args(extra)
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

fn near(got: f64, want: f64, lsb: f64, what: &str, line: usize) {
    // Half an LSB of quantisation, and the f64 rounding of the scale products.
    assert!(
        (got - want).abs() <= lsb / 2.0 + 1e-9 * want.abs().max(1e-9),
        "sample {line}: {what} {got} where the script says {want} (LSB {lsb})"
    );
}

#[test]
fn the_imu_streams_at_400_hz_with_the_scripted_motion_aligned_to_the_frames() {
    let cam = zed2::start(&[]);
    let path = cam.root.join("imu.jsonl");
    let (ok, out, err) = grab(
        &cam,
        &[
            "--mode",
            "vga@15",
            "--seconds",
            "4",
            "--imu-out",
            path.to_str().unwrap(),
        ],
    );
    assert!(ok, "{err}");
    let r: serde_json::Value = serde_json::from_str(&out).unwrap();
    println!("vga@15 with the IMU, 4 s: {r}");
    let imu = &r["imu"];
    let f = |k: &str| imu[k].as_f64().unwrap();
    for clock in ["rate_mcu_hz", "rate_host_hz"] {
        assert!(
            (f(clock) - RATE_HZ).abs() <= 0.02 * RATE_HZ,
            "{clock}: {imu}"
        );
    }
    assert_eq!(imu["stats"]["missed"], 0, "{imu}");
    // Every frame's start is marked in the sample after it, which is at most one period later.
    // (The frames before the stream's first sample, taken while it started, have none.)
    let frames = imu["frames_during"].as_u64().unwrap();
    let paired = imu["sync_paired"].as_u64().unwrap();
    assert!(
        paired + 1 >= frames && frames >= 20,
        "{frames} frames during the stream, {paired} paired marks"
    );
    assert!(f("sync_error_max_s") <= 2.0 / RATE_HZ, "{imu}");

    let text = std::fs::read_to_string(&path).unwrap();
    let (mut mags, mut envs, mut n) = (0, 0, 0);
    let mut first_last = (None, 0u64);
    for (line, l) in text.lines().enumerate() {
        let s: serde_json::Value = serde_json::from_str(l).unwrap();
        let mcu_ns = s["mcu_ns"].as_u64().unwrap();
        first_last.0.get_or_insert(mcu_ns);
        first_last.1 = mcu_ns;
        let m = motion::at(mcu_ns as f64 * 1e-9);
        let v = |k: &str, i: usize| s[k][i].as_f64().unwrap();
        for i in 0..3 {
            near(v("accel", i), m.accel[i], ACCEL_SCALE, "accel", line);
            near(v("gyro", i), m.gyro[i], GYRO_SCALE, "gyro", line);
        }
        near(
            s["imu_temperature_c"].as_f64().unwrap(),
            m.imu_temperature_c,
            TEMP_SCALE,
            "IMU temperature",
            line,
        );
        if s["magnetic"].is_array() {
            mags += 1;
            for i in 0..3 {
                near(v("magnetic", i), m.magnetic[i], MAG_SCALE, "field", line);
            }
        }
        if let Some(e) = s["environment"].as_object() {
            envs += 1;
            // Firmware 0x1523 (>= 3.9): 0.01 Pa and 0.01 %rH.
            near(
                e["pressure_pa"].as_f64().unwrap(),
                m.pressure_pa,
                0.01,
                "pressure",
                line,
            );
            near(
                e["humidity_pct"].as_f64().unwrap(),
                m.humidity_pct,
                0.01,
                "humidity",
                line,
            );
        }
        n += 1;
    }
    let span = (first_last.1 - first_last.0.unwrap()) as f64 * 1e-9;
    assert!(span >= 3.0, "{span} s of samples");
    // The written samples are the tallied ones; the magnetometer every 8th, the barometer every 16th.
    assert_eq!(n, imu["samples"].as_u64().unwrap());
    assert!((n / 8 - 1..=n / 8 + 1).contains(&mags), "{mags} of {n}");
    assert!((n / 16 - 1..=n / 16 + 1).contains(&envs), "{envs} of {n}");
}

#[test]
fn a_sensor_report_of_the_wrong_length_is_a_clear_error() {
    let cam = zed2::start(&["--imu-report-bytes", "40"]);
    let (ok, _, err) = grab(&cam, &["--mode", "vga@15", "--seconds", "1", "--imu"]);
    assert!(!ok);
    assert!(
        err.contains("hidraw0: a 40-byte sensor report where the ZED 2's MCU sends 62 bytes"),
        "{err}"
    );
}
