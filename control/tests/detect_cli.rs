//! `harvester detect` end to end: the fixtures of perception/tests/data (small ONNX graphs in the
//! layouts users export, scripts/yolo_fixtures.py), the reference decoder scripts/yolo_reference.py
//! for the numbers, and every bad input giving one clear line and a non-zero exit.

mod common;

use common::{fails_with, json_stdout};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn data(name: &str) -> PathBuf {
    root().join("perception/tests/data").join(name)
}

fn model(name: &str) -> PathBuf {
    data("models").join(name)
}

fn image() -> PathBuf {
    data("tomato_row_480x270.png")
}

fn harvester(args: &[&str]) -> Output {
    common::harvester(&[&["detect"], args].concat())
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn json_detections_carry_names_and_masks_and_equal_the_reference() {
    let m = model("seg.onnx");
    let out = harvester(&[
        "--model",
        s(&m),
        "--image",
        s(&image()),
        "--conf",
        "0.5",
        "--iou",
        "0.5",
        "--threads",
        "1",
        "--json",
    ]);
    let ours = json_stdout(&out);
    assert!(ours["layout"].as_str().unwrap().starts_with("segment"));
    let reference = Command::new("python3")
        .arg(root().join("scripts/yolo_reference.py"))
        .args([
            "--model",
            s(&m),
            "--image",
            s(&image()),
            "--conf",
            "0.5",
            "--iou",
            "0.5",
        ])
        .output()
        .unwrap();
    assert!(
        reference.status.success(),
        "{}",
        String::from_utf8_lossy(&reference.stderr)
    );
    let theirs: Value = serde_json::from_slice(&reference.stdout).unwrap();
    let (a, b) = (
        ours["detections"].as_array().unwrap(),
        theirs["detections"].as_array().unwrap(),
    );
    assert!(a.len() >= 10);
    assert_eq!(a.len(), b.len());
    for (d, r) in a.iter().zip(b) {
        assert_eq!(d["class"], r["class"]);
        let class = d["class"].as_u64().unwrap();
        assert_eq!(d["name"], format!("class{class}").as_str());
        assert!((d["score"].as_f64().unwrap() - r["score"].as_f64().unwrap()).abs() < 1e-4);
        for k in 0..4 {
            assert!((d["box"][k].as_f64().unwrap() - r["box"][k].as_f64().unwrap()).abs() < 0.5);
        }
        // Same run lengths: the same mask pixel for pixel (IoU 1) on this image.
        assert_eq!(d["mask"]["runs"], r["mask"]["runs"], "{d}");
    }
}

#[test]
fn the_table_names_the_fruit_classes_and_draw_writes_the_boxes() {
    let out_png = std::env::temp_dir().join(format!("detect_draw_{}.png", std::process::id()));
    let out = harvester(&[
        "--model",
        s(&model("det.onnx")),
        "--image",
        s(&image()),
        "--draw",
        s(&out_png),
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("tomato") || text.contains("goji") || text.contains("camellia"),
        "{text}"
    );
    assert!(text.contains("detections (anchor-free"), "{text}");
    let drawn = perception::detect::read_image(&out_png).unwrap();
    let plain = perception::detect::read_image(&image()).unwrap();
    assert_eq!(drawn.dimensions(), plain.dimensions());
    let changed = drawn
        .pixels()
        .zip(plain.pixels())
        .filter(|(a, b)| a != b)
        .count();
    assert!(changed > 100, "{changed} pixels drawn");
    std::fs::remove_file(&out_png).ok();
}

#[test]
fn an_onnx_file_that_is_no_detector_is_refused() {
    let m = model("not_image.onnx");
    let out = harvester(&["--model", s(&m), "--image", s(&image())]);
    fails_with(&out, &["not_image.onnx", "not a YOLO detector", "tokens"]);
}

#[test]
fn an_unknown_output_layout_is_refused_with_its_shapes() {
    let m = model("classifier.onnx");
    let out = harvester(&["--model", s(&m), "--image", s(&image())]);
    fails_with(
        &out,
        &["classifier.onnx", "unknown output layout", "[1, 10]"],
    );
}

#[test]
fn a_file_that_is_no_onnx_model_is_refused() {
    let out = harvester(&["--model", s(&image()), "--image", s(&image())]);
    fails_with(
        &out,
        &[
            "tomato_row_480x270.png",
            "not a model ONNX Runtime can load",
        ],
    );
}

#[test]
fn an_unreadable_image_is_refused_naming_it() {
    let not_image = model("det.onnx");
    let out = harvester(&["--model", s(&model("det.onnx")), "--image", s(&not_image)]);
    fails_with(&out, &["det.onnx", "cannot read image"]);
    let out = harvester(&[
        "--model",
        s(&model("det.onnx")),
        "--image",
        "/nonexistent/row.png",
    ]);
    fails_with(&out, &["/nonexistent/row.png", "cannot read image"]);
}

#[test]
fn a_class_count_that_disagrees_with_the_config_is_refused() {
    let cfg = std::env::temp_dir().join(format!("detect_cfg_{}.toml", std::process::id()));
    std::fs::write(
        &cfg,
        "[detect]\nconf = 0.3\nnames = [\"tomato\", \"goji\", \"camellia\"]\n",
    )
    .unwrap();
    let out = harvester(&[
        "--model",
        s(&model("det.onnx")),
        "--image",
        s(&image()),
        "--config",
        s(&cfg),
    ]);
    fails_with(
        &out,
        &["det.onnx", "4 classes", "the configuration names 3"],
    );
    std::fs::write(&cfg, "[detect]\ncof = 0.3\n").unwrap();
    let out = harvester(&[
        "--model",
        s(&model("det.onnx")),
        "--image",
        s(&image()),
        "--config",
        s(&cfg),
    ]);
    fails_with(&out, &["[detect]", "cof"]);
    std::fs::remove_file(&cfg).ok();
}

#[test]
fn a_missing_onnx_runtime_names_the_place_looked_at() {
    let out = Command::new(env!("CARGO_BIN_EXE_harvester"))
        .args([
            "detect",
            "--model",
            s(&model("det.onnx")),
            "--image",
            s(&image()),
        ])
        .env("ORT_DYLIB_PATH", "/nowhere/libonnxruntime.so")
        .output()
        .unwrap();
    fails_with(&out, &["/nowhere/libonnxruntime.so", "get_onnxruntime.sh"]);
    let out = Command::new(env!("CARGO_BIN_EXE_harvester"))
        .args([
            "detect",
            "--model",
            s(&model("det.onnx")),
            "--image",
            s(&image()),
        ])
        .env("ORT_DYLIB_PATH", s(&image()))
        .output()
        .unwrap();
    fails_with(&out, &["tomato_row_480x270.png", "failed to load"]);
}
