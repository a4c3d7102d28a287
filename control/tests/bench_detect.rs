//! `harvester bench detect` end to end: the shipped detector (models/virtual_row.onnx) on a few
//! held-out renders of each crop, and the inputs it refuses. Needs ONNX Runtime
//! (scripts/get_onnxruntime.sh, run by scripts/deps.d/onnx.sh).

mod common;

use common::{fails_with, json_stdout};
use std::path::{Path, PathBuf};
use std::process::Output;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn bench(args: &[&str]) -> Output {
    common::harvester(&[&["bench", "detect"], args].concat())
}

#[test]
fn the_shipped_detector_finds_every_crop_on_held_out_renders() {
    let model = root().join("models/virtual_row.onnx");
    let out = bench(&[
        "--model",
        model.to_str().unwrap(),
        "--images",
        "2",
        "--seed",
        "500",
        "--width",
        "640",
        "--height",
        "360",
        "--threads",
        "1",
        "--json",
    ]);
    let r = json_stdout(&out);
    assert_eq!(r["input_size"], serde_json::json!([416, 256]));
    assert_eq!(r["seeds"], serde_json::json!([500, 501]));
    let mut targets = 0;
    for crop in ["tomato", "sugarcane", "goji", "camellia"] {
        let c = &r["crops"][crop];
        assert_eq!(c["images"], 2, "{crop}");
        let n = c["targets"].as_u64().unwrap();
        assert!(n >= 10, "{crop}: {n} targets in two rows");
        targets += n;
        // The bar is mAP50 >= 0.90 a crop; at conf 0.25 sugarcane's precision is the lowest
        // (0.90 on these two rows, 0.86 over 25 at 1280x720: models/README.md).
        for (key, least) in [("map50", 0.9), ("recall", 0.9), ("precision", 0.8)] {
            let v = c[key].as_f64().unwrap();
            assert!(v >= least, "{crop} {key} {v}");
        }
        let (m50, m) = (
            c["map50"].as_f64().unwrap(),
            c["map50_95"].as_f64().unwrap(),
        );
        assert!(m > 0.0 && m <= m50, "{crop}: mAP50-95 {m}, mAP50 {m50}");
        // Every target found has its mask scored; the box's own colour model covers most of
        // what the renderer shows of it (0.86-0.97 a crop over 5 rows at 1280x720).
        let masks = c["masks"].as_u64().unwrap();
        let mask_iou = c["mask_iou"].as_f64().unwrap();
        eprintln!("{crop}: {masks} masks, mean IoU {mask_iou:.3}");
        assert!(
            (n * 9 / 10..=n).contains(&masks),
            "{crop}: {masks} masks of {n} targets"
        );
        assert!(
            (0.7..=1.0).contains(&mask_iou),
            "{crop}: mask IoU {mask_iou}"
        );
        let ms = &c["ms_per_frame"];
        for stage in ["preprocess", "inference", "decode"] {
            assert!(ms[stage].as_f64().unwrap() > 0.0, "{crop} {stage}");
        }
    }
    assert_eq!(r["all"]["images"], 8);
    assert_eq!(r["all"]["targets"].as_u64().unwrap(), targets);
}

#[test]
fn training_seeds_wrong_classes_and_bad_flags_are_refused() {
    fails_with(
        &bench(&["--seed", "99990", "--images", "20"]),
        &["--seed 99990", "99990-100009", "100000"],
    );
    let fixture = root().join("perception/tests/data/models/det.onnx");
    fails_with(
        &bench(&[
            "--model",
            fixture.to_str().unwrap(),
            "--images",
            "1",
            "--crop",
            "goji",
        ]),
        &["det.onnx", "sugarcane node", "virtual row"],
    );
    fails_with(&bench(&["--images", "0"]), &["--images 0"]);
    fails_with(&bench(&["--crop", "maize"]), &["maize"]);
    fails_with(
        &bench(&["--model", "/nowhere/m.onnx"]),
        &["/nowhere/m.onnx"],
    );
}
