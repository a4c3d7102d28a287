//! perception::detect against a reference decoder in Python over ONNX Runtime's raw outputs
//! (scripts/yolo_reference.py, run here in the same run): for each output layout users export, the same
//! boxes within 0.5 px after NMS, the same classes, scores within 1e-4, masks with IoU >= 0.99.
//!
//! The fixtures in tests/data/models are small graphs with the four layouts (scripts/yolo_fixtures.py);
//! the ultralytics exports of ../shared/models are compared too where that folder is present.
//! Needs ONNX Runtime in ./.onnxruntime and onnxruntime + numpy for python3 (scripts/deps.d/onnx.sh).

use perception::detect::{Detection, Detector, DetectorConfig, Layout, RuntimeConfig};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn image_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tomato_row_480x270.png")
}

fn reference(model: &Path, conf: f32, iou: f32) -> Value {
    let out = Command::new("python3")
        .arg(root().join("scripts/yolo_reference.py"))
        .arg("--model")
        .arg(model)
        .arg("--image")
        .arg(image_path())
        .args(["--conf", &conf.to_string(), "--iou", &iou.to_string()])
        .output()
        .expect("python3 runs (scripts/deps.d/onnx.sh installs onnxruntime and numpy)");
    assert!(
        out.status.success(),
        "yolo_reference.py on {}: {}",
        model.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The reference's run-length mask as (x0, y0, width, height, bits).
fn ref_mask(v: &Value) -> (u32, u32, u32, u32, Vec<bool>) {
    let g = |k: &str| v[k].as_u64().unwrap() as u32;
    let mut bits = Vec::new();
    for (i, r) in v["runs"].as_array().unwrap().iter().enumerate() {
        bits.extend(std::iter::repeat_n(
            i % 2 == 1,
            r.as_u64().unwrap() as usize,
        ));
    }
    let (w, h) = (g("width"), g("height"));
    assert_eq!(bits.len(), (w * h) as usize, "reference mask size");
    (g("x0"), g("y0"), w, h, bits)
}

fn mask_iou(ours: &perception::detect::Mask, r: &(u32, u32, u32, u32, Vec<bool>)) -> f64 {
    let (x0, y0, w, h, bits) = r;
    let theirs = |x: u32, y: u32| {
        x >= *x0 && y >= *y0 && x < x0 + w && y < y0 + h && bits[((y - y0) * w + (x - x0)) as usize]
    };
    let (ux0, uy0) = (ours.x0.min(*x0), ours.y0.min(*y0));
    let ux1 = (ours.x0 + ours.width).max(x0 + w);
    let uy1 = (ours.y0 + ours.height).max(y0 + h);
    let (mut inter, mut union) = (0usize, 0usize);
    for y in uy0..uy1 {
        for x in ux0..ux1 {
            let (a, b) = (ours.get(x, y), theirs(x, y));
            inter += (a && b) as usize;
            union += (a || b) as usize;
        }
    }
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// Whether the layout read from a file is the one expected.
type LayoutCheck = fn(Layout) -> bool;

struct Agreement {
    count: usize,
    max_box: f64,
    max_score: f64,
    min_mask_iou: Option<f64>,
}

/// Runs both decoders and checks that every reference detection has its twin.
fn compare(model: &Path, conf: f32, iou: f32, want: LayoutCheck) -> Agreement {
    let cfg = DetectorConfig {
        runtime: RuntimeConfig {
            threads: Some(1),
            ..Default::default()
        },
        conf,
        iou,
        ..Default::default()
    };
    let mut det = Detector::load(model, &cfg).unwrap_or_else(|e| panic!("{e}"));
    assert!(
        want(det.layout()),
        "{}: layout {:?}",
        model.display(),
        det.layout()
    );
    let img = image::open(image_path()).unwrap().to_rgb8();
    let (ours, _) = det.detect(&img).unwrap();
    let r = reference(model, conf, iou);
    let theirs = r["detections"].as_array().unwrap();
    assert_eq!(
        ours.len(),
        theirs.len(),
        "{}: detection count",
        model.display()
    );
    let mut used = vec![false; ours.len()];
    let (mut max_box, mut max_score, mut min_iou) = (0f64, 0f64, None::<f64>);
    for t in theirs {
        let class = t["class"].as_u64().unwrap() as usize;
        let score = t["score"].as_f64().unwrap();
        let tb: Vec<f64> = t["box"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let dev = |d: &Detection| {
            (0..4)
                .map(|k| (d.bbox[k] - tb[k]).abs())
                .fold(0.0, f64::max)
        };
        let (i, d) = ours
            .iter()
            .enumerate()
            .filter(|(i, d)| !used[*i] && d.class == class)
            .min_by(|a, b| dev(a.1).total_cmp(&dev(b.1)))
            .unwrap_or_else(|| panic!("{}: no twin of {t}", model.display()));
        used[i] = true;
        let box_dev = dev(d);
        let score_dev = (d.score as f64 - score).abs();
        assert!(
            box_dev <= 0.5,
            "{}: box {:?} vs {t}",
            model.display(),
            d.bbox
        );
        assert!(
            score_dev <= 1e-4,
            "{}: score {} vs {t}",
            model.display(),
            d.score
        );
        max_box = max_box.max(box_dev);
        max_score = max_score.max(score_dev);
        if let Some(m) = t.get("mask") {
            let ours_mask = d.mask.as_ref().expect("a segment head gives masks");
            let iou = mask_iou(ours_mask, &ref_mask(m));
            assert!(iou >= 0.99, "{}: mask IoU {iou} for {t}", model.display());
            min_iou = Some(min_iou.map_or(iou, |m: f64| m.min(iou)));
        }
    }
    let a = Agreement {
        count: ours.len(),
        max_box,
        max_score,
        min_mask_iou: min_iou,
    };
    println!(
        "{}: {:?}, {} detections, max box deviation {:.2e} px, max score deviation {:.2e}, min mask IoU {}",
        model.file_name().unwrap().to_string_lossy(),
        det.layout(),
        a.count,
        a.max_box,
        a.max_score,
        a.min_mask_iou.map_or("-".into(), |v| format!("{v:.5}"))
    );
    a
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/models")
        .join(name)
}

#[test]
fn anchor_free_v8_v11_detect_head_matches_the_reference() {
    let a = compare(&fixture("det.onnx"), 0.25, 0.5, |l| {
        l == Layout::AnchorFree { classes: 4 }
    });
    assert!(a.count >= 10, "the fixture must give detections to compare");
}

#[test]
fn segment_head_boxes_and_masks_match_the_reference() {
    let a = compare(&fixture("seg.onnx"), 0.5, 0.5, |l| {
        matches!(
            l,
            Layout::Segment {
                classes: 80,
                coefficients: 32
            }
        )
    });
    assert!(a.count >= 10 && a.min_mask_iou.is_some());
}

#[test]
fn yolov5_objectness_head_matches_the_reference() {
    let a = compare(&fixture("v5.onnx"), 0.35, 0.5, |l| {
        l == Layout::Objectness { classes: 80 }
    });
    assert!(a.count >= 10);
}

#[test]
fn nms_inside_export_matches_the_reference() {
    let a = compare(&fixture("nms.onnx"), 0.45, 0.5, |l| {
        matches!(l, Layout::NmsInside { rows: 300, .. })
    });
    assert!(a.count >= 10);
}

/// The ultralytics exports themselves (random weights: their scores sit below 0.01, so the thresholds
/// are low; the NMS export returns zero rows), where ../shared/models is beside the repository.
#[test]
fn the_shared_ultralytics_exports_match_the_reference_where_present() {
    let dir = root().join("../shared/models");
    if !dir.is_dir() {
        eprintln!(
            "{} absent: only the committed fixtures are compared",
            dir.display()
        );
        return;
    }
    let cases: [(&str, f32, LayoutCheck); 4] = [
        ("yolo11n-fruit4-random.onnx", 0.001, |l| {
            l == Layout::AnchorFree { classes: 4 }
        }),
        ("yolo11n-seg-random.onnx", 0.0001, |l| {
            matches!(
                l,
                Layout::Segment {
                    classes: 80,
                    coefficients: 32
                }
            )
        }),
        ("yolov5n-orig-random.onnx", 0.0001, |l| {
            l == Layout::Objectness { classes: 80 }
        }),
        ("yolov8n-nms-random.onnx", 0.25, |l| {
            matches!(
                l,
                Layout::NmsInside {
                    classes: Some(80),
                    rows: 300
                }
            )
        }),
    ];
    for (name, conf, want) in cases {
        compare(&dir.join(name), conf, 0.7, want);
    }
}
