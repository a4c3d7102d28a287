//! `harvester sim` end to end, as a user runs it: the binary, its report, its errors.

mod common;

use common::harvester;
use std::path::PathBuf;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("harvester-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn report(args: &[&str], name: &str) -> serde_json::Value {
    let path = tmp(name);
    // Recording has its own tests (tests/tests/recording_mcap.rs): these leave no files behind.
    let mut all = vec!["sim", "--no-record"];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--report", path.to_str().unwrap()]);
    let out = harvester(&all);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "harvester {all:?} failed: {stderr}");
    // Shown with a failing test: what the run said of itself (a watchdog's protective stop, say).
    eprint!("{stderr}");
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

#[test]
fn the_same_seed_gives_the_same_report() {
    let args = ["--crop", "camellia", "--targets", "4", "--seed", "11"];
    let mut a = report(&args, "a.json");
    let mut b = report(&args, "b.json");
    assert!(a["wall_seconds"].as_f64().unwrap() > 0.0);
    a["wall_seconds"] = 0.into();
    b["wall_seconds"] = 0.into();
    // The arm's serial link runs on wall time: a loaded host may make it retransmit, which changes
    // nothing in the run (a command is applied once) but the count.
    assert_eq!(a["arm_link"]["timeouts"], 0);
    a["arm_link"]["retries"] = 0.into();
    b["arm_link"]["retries"] = 0.into();
    assert_eq!(a, b);
    assert!(a["arm_link"]["commands"].as_u64().unwrap() > 100);
    assert_eq!(a["targets"], 4);
    assert_eq!(a["per_target"].as_array().unwrap().len(), 4);
}

#[test]
fn a_different_seed_gives_a_different_row() {
    let a = report(
        &["--crop", "tomato", "--targets", "3", "--seed", "1"],
        "c.json",
    );
    let b = report(
        &["--crop", "tomato", "--targets", "3", "--seed", "2"],
        "d.json",
    );
    assert_ne!(
        a["per_target"][0]["truth_base_mm"],
        b["per_target"][0]["truth_base_mm"]
    );
}

#[test]
fn every_crop_meets_its_harvest_bounds() {
    for (crop, min_picked) in [
        ("tomato", 11),
        ("sugarcane", 10),
        ("goji", 10),
        ("camellia", 10),
    ] {
        let r = report(
            &["--crop", crop, "--targets", "12", "--seed", "5"],
            &format!("{crop}.json"),
        );
        let picked = r["picked"].as_u64().unwrap();
        let mean = r["mean_error_mm"].as_f64().unwrap();
        let max = r["max_error_mm"].as_f64().unwrap();
        eprintln!("{crop}: picked {picked}, mean {mean:.2} mm, max {max:.2} mm");
        assert!(
            picked >= min_picked,
            "{crop}: picked {picked}, ended {}",
            r["ended"]
        );
        assert!(mean <= 3.0 && max <= 8.0, "{crop}: mean {mean} max {max}");
        if crop == "tomato" {
            assert_eq!(r["attempted"], 12);
        }
        // Every row is scored: found targets carry their error, the rest say why not.
        for row in r["per_target"].as_array().unwrap() {
            let outcome = row["outcome"].as_str().unwrap();
            assert!(
                ["picked", "missed", "not found"].contains(&outcome)
                    || outcome.starts_with("skipped: "),
                "{outcome}"
            );
            assert_eq!(row["error_mm"].is_null(), outcome == "not found");
        }
    }
}

#[test]
fn bad_input_gives_one_line_and_a_non_zero_exit() {
    let bad_config = tmp("bad.toml");
    std::fs::write(&bad_config, "[sim]\ncrop = \"tomato\"\n").unwrap();
    let models = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../perception/tests/data/models"
    );
    let not_detector = format!("{models}/classifier.onnx");
    let other_classes = format!("{models}/det.onnx");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["sim", "--crop", "potato"], "potato"),
        (vec!["sim", "--targets", "0"], "sim.targets"),
        (vec!["sim", "--targets", "many"], "many"),
        (
            vec!["sim", "--config", "/nonexistent/h.toml"],
            "/nonexistent/h.toml",
        ),
        (
            vec!["sim", "--config", bad_config.to_str().unwrap()],
            "bad.toml",
        ),
        (
            vec!["sim", "--model", "/nonexistent/m.onnx"],
            "/nonexistent/m.onnx",
        ),
        // An ONNX file that is no detector, and a detector whose classes are not the crops.
        (vec!["sim", "--model", &not_detector], "classifier.onnx"),
        (
            vec!["sim", "--crop", "sugarcane", "--model", &other_classes],
            "have none named sugarcane",
        ),
    ];
    for (args, needle) in cases {
        let out = harvester(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

/// The embedded default, edited: the same text users start their own configuration from. Written
/// elsewhere, its relative model path would be read from there; it names the shipped model instead.
fn config_with(edits: &[(&str, &str)], name: &str) -> PathBuf {
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/virtual_row.onnx");
    let mut text = control::config::DEFAULT_TOML.replace(
        "model = \"../models/virtual_row.onnx\"",
        &format!("model = {model:?}"),
    );
    assert_ne!(
        text,
        control::config::DEFAULT_TOML,
        "default.toml names no model"
    );
    for (from, to) in edits {
        assert!(text.contains(from), "default.toml has no {from:?}");
        text = text.replace(from, to);
    }
    let path = tmp(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn a_fixed_camera_eye_to_hand_harvests_too() {
    let cfg = config_with(
        &[
            ("mount = \"eye-in-hand\"", "mount = \"eye-to-hand\""),
            (
                "true_mount = { xyz_mm = [0.0, 100.0, -100.0], rpy_deg = [0.3, -0.2, 0.1] }",
                "true_mount = { xyz_mm = [80.0, 0.0, 460.0], rpy_deg = [-90.0, 0.0, -90.0] }",
            ),
        ],
        "e2h.toml",
    );
    let r = report(
        &[
            "--config",
            cfg.to_str().unwrap(),
            "--targets",
            "4",
            "--seed",
            "3",
        ],
        "e2h.json",
    );
    assert_eq!(r["mount"], "eye-to-hand");
    assert_eq!(r["picked"], 4);
    assert!(r["mean_error_mm"].as_f64().unwrap() < 3.0);
}

#[test]
fn a_wrong_hand_eye_calibration_shows_as_error_in_the_base_frame() {
    // The controller believes the camera sits 6 mm further along the flange's x than it does.
    let cfg = config_with(
        &[(
            "# hand_eye = { xyz_mm = [0.0, 100.0, -100.0], rpy_deg = [0.0, 0.0, 0.0] }",
            "hand_eye = { xyz_mm = [6.0, 100.0, -100.0], rpy_deg = [0.3, -0.2, 0.1] }",
        )],
        "bad-hand-eye.toml",
    );
    let r = report(
        &[
            "--config",
            cfg.to_str().unwrap(),
            "--crop",
            "camellia",
            "--targets",
            "4",
            "--seed",
            "3",
        ],
        "bad-hand-eye.json",
    );
    let mean = r["mean_error_mm"].as_f64().unwrap();
    assert!(
        (mean - 6.0).abs() < 1.5,
        "mean error {mean} mm with a 6 mm hand-eye error"
    );
}
