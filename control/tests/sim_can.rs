//! `harvester sim --arm can`: the arm as six CiA 402 drives over CANopen on an slcan line, against
//! the serial arm's run of the same row, and a drive that falls silent mid-move.

mod common;

use common::harvester;
use serde_json::Value;
use std::path::PathBuf;
use std::process::Output;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("harvester-sim-can-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// The run's exit and its report.
fn sim(args: &[&str], name: &str) -> (Output, Value) {
    let path = tmp(name);
    let mut all = vec!["sim", "--no-record"];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--report", path.to_str().unwrap()]);
    let out = harvester(&all);
    eprint!("{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("harvester {all:?} wrote no report ({e})"));
    (out, serde_json::from_str(&text).unwrap())
}

const ROW: [&str; 6] = ["--crop", "tomato", "--targets", "4", "--seed", "7"];

#[test]
fn over_can_the_arm_picks_as_the_serial_arm_does_and_the_run_repeats() {
    let (out, serial) = sim(&ROW, "serial.json");
    assert!(out.status.success());
    let can_args = [&ROW[..], &["--arm", "can"]].concat();
    let (out, mut can) = sim(&can_args, "can.json");
    assert!(out.status.success());
    for key in [
        "targets",
        "found",
        "attempted",
        "picked",
        "false_detections",
        "ended",
    ] {
        assert_eq!(can[key], serial[key], "{key}");
    }
    assert_eq!(can["picked"], 4);
    let rows = |r: &Value| r["per_target"].as_array().unwrap().clone();
    for (c, s) in rows(&can).iter().zip(rows(&serial)) {
        assert_eq!(c["outcome"], s["outcome"], "target {}", c["id"]);
        // The drives quantise the joints to counts (1e-4 rad at J1-J3): the views differ by
        // tens of micrometres, and so do the measurements.
        let (ec, es) = (
            c["error_mm"].as_f64().unwrap(),
            s["error_mm"].as_f64().unwrap(),
        );
        assert!((ec - es).abs() < 0.3, "target {}: {ec} vs {es} mm", c["id"]);
    }
    let link = &can["arm_link"];
    assert!(link["transport"].as_str().unwrap().starts_with("CANopen"));
    assert_eq!(link["timeouts"], 0, "TPDOs a cycle late");
    assert_eq!(link["crc_rejected"], 0);
    assert!(link["stop_reason"].is_null());
    assert!(link["commands"].as_u64().unwrap() > 1000);
    // Lock-step with the simulated clock: the same report again, to the bit, but for wall time.
    let (_, mut again) = sim(&can_args, "can-again.json");
    can["wall_seconds"] = 0.into();
    again["wall_seconds"] = 0.into();
    assert_eq!(can, again);
}

#[test]
fn a_drive_silenced_mid_move_quick_stops_all_six_within_two_heartbeat_periods_and_is_named() {
    // 12.3 s into this row the arm is on its way to its second target.
    let silent_at = 12.3;
    // The drives' heartbeat producer time as CanArm configures it (CanArmConfig::new).
    let heartbeat_s = 0.1;
    let args = [&ROW[..], &["--arm", "can", "--silent-node", "3@12.3"]].concat();
    let (out, r) = sim(&args, "silent.json");
    assert_eq!(out.status.code(), Some(3), "the arm stopped by itself");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("the arm stopped: node 3: heartbeat lost"),
        "{stderr}"
    );
    assert_eq!(r["arm_link"]["stop_reason"], "node 3: heartbeat lost");
    assert!(
        r["ended"].as_str().unwrap().starts_with("safe stop"),
        "{}",
        r["ended"]
    );
    assert!(r["picked"].as_u64().unwrap() < 4);
    let drives = r["can_drives"].as_array().unwrap();
    assert_eq!(drives.len(), 6);
    let mut moving = 0;
    for d in drives {
        let at = d["quick_stop_s"]
            .as_f64()
            .unwrap_or_else(|| panic!("node {} never quick-stopped: {d}", d["node"]));
        assert!(
            at > silent_at && at <= silent_at + 2.0 * heartbeat_s,
            "node {} quick-stopped at {at} s",
            d["node"]
        );
        if d["quick_stop_velocity_rad_s"].as_f64().unwrap().abs() > 1e-3 {
            moving += 1;
        }
    }
    assert!(moving > 0, "the stop came at rest: {drives:?}");
}
