//! perception::stereo_model on the graphs of scripts/make_stereo_fixture.py (tests/fixtures/stereo),
//! whose outputs are known exactly: the resize of a band to a fixed input and the width-ratio scaling
//! back, the planar RGB layout and which input is left, the padding of a dynamic input, RAFT-style
//! flow with the metadata's input scale, `dense` on a box at the depth f B / d of the model's map, and
//! the refusals of files that are no stereo models.
//!
//! Needs ONNX Runtime in ./.onnxruntime (scripts/deps.d/onnx.sh), found as the detector's tests find it.

use drivers::camera::StereoCalibration;
use drivers::crop::Crop;
use image::{Rgb, RgbImage};
use perception::Rectification;
use perception::localize::RectifiedPair;
use perception::locate::cloud::{DenseSource, band_disparity};
use perception::locate::dense::DenseDepth;
use perception::locate::{BoxPx, Detection, Detections, Localizer};
use perception::stereo_model::StereoModel;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The ramp of `ramp_fixed.onnx` (scripts/make_stereo_fixture.py): RAMP_A + RAMP_B u, 40 x 24 input.
const RAMP_A: f64 = 5.0;
const RAMP_B: f64 = 0.005;
const RAMP_W: f64 = 40.0;
/// A disparity map's rounding to 1/16 px, and f32 arithmetic on top.
const FIXED_TOL: f64 = 1.0 / 32.0 + 1e-3;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/stereo")
        .join(name)
}

fn load(name: &str) -> StereoModel {
    StereoModel::load(&fixture(name)).unwrap_or_else(|e| panic!("{e}"))
}

/// A pair whose pixels differ everywhere, left and right, channel by channel.
fn pattern(w: u32, h: u32, seed: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        let v = |k: u32| ((x * 7 + y * 13 + k * 31 + seed * 101) % 251) as u8;
        Rgb([v(0), v(1), v(2)])
    })
}

/// The ramp's disparity at column x of a band `band_w` wide: bilinear in model columns, scaled.
fn ramp_at(x: u32, band_w: u32) -> f64 {
    let ratio = band_w as f64 / RAMP_W;
    let u = ((x as f64 + 0.5) / ratio - 0.5).clamp(0.0, RAMP_W - 1.0);
    ratio * (RAMP_A + RAMP_B * u)
}

fn square_box(x1: f64, y1: f64, side: f64) -> Detection {
    let b = BoxPx {
        x1,
        y1,
        x2: x1 + side,
        y2: y1 + side,
    };
    let mask = (y1 as u32..=b.y2 as u32)
        .flat_map(|y| (x1 as u32..=b.x2 as u32).map(move |x| (x, y)))
        .collect();
    Detection {
        bbox: b,
        class: Crop::Tomato,
        score: 1.0,
        mask: Some(mask),
    }
}

/// Two different patterns of the rectified size: the models read them, not their content.
fn full_size_pair(rect: &Rectification) -> (RgbImage, RgbImage) {
    (
        pattern(rect.width, rect.height, 1),
        pattern(rect.width, rect.height, 2),
    )
}

#[test]
fn a_fixed_input_is_resized_from_the_band_and_scaled_back_by_the_width_ratio() {
    let rect = Rectification::new(&StereoCalibration::zed2_hd());
    let (l, r) = full_size_pair(&rect);
    let pair = RectifiedPair {
        rectification: &rect,
        left: &l,
        right: &r,
    };
    let model = load("ramp_fixed.onnx");
    assert_eq!(model.input_size(), Some((24, 40)));
    let dets = [square_box(600.0, 300.0, 80.0)];
    let band = band_disparity(&pair, &dets, &DenseSource::Model(Arc::new(model))).unwrap();
    // The rows the box spans with two SGBM blocks of margin: 290..390.
    assert_eq!(
        (band.y0, band.map.width(), band.map.height()),
        (290, 1280, 100)
    );
    let mut worst: f64 = 0.0;
    for y in 290..390 {
        for x in 0..rect.width {
            let d = band.get(x, y).expect("a valid disparity everywhere");
            worst = worst.max((d - ramp_at(x, rect.width)).abs());
        }
    }
    assert!(worst <= FIXED_TOL, "worst disparity error {worst} px");
    assert!(band.get(640, 289).is_none() && band.get(640, 390).is_none());
}

#[test]
fn dense_on_a_box_gives_the_depth_of_the_models_disparity() {
    let rect = Rectification::new(&StereoCalibration::zed2_hd());
    let (l, r) = full_size_pair(&rect);
    let pair = RectifiedPair {
        rectification: &rect,
        left: &l,
        right: &r,
    };
    let dense = DenseDepth {
        source: DenseSource::Model(Arc::new(load("ramp_fixed.onnx"))),
        ..Default::default()
    };
    let dets = [square_box(600.0, 300.0, 80.0)];
    let t = dense
        .locate(
            &pair,
            &Detections {
                left: &dets,
                right: None,
            },
        )
        .remove(0)
        .unwrap_or_else(|e| panic!("{e}"));
    // The core (the middle 60 % of the box) is symmetric about the centre column 640, so the median
    // disparity is the ramp's there, d = 32 (5 + 0.005 (640.5 / 32 - 0.5)) = 163.2 px, within the
    // 1/32 px of the fixed point: depth f B / d to 0.02 %.
    let d = ramp_at(640, rect.width);
    let z = rect.f * rect.baseline / d;
    // The radius from the box: r_px z / (f - r_px), r_px = 40 (dense::radius_from_box); it carries z.
    let r = 40.0 * z / (rect.f - 40.0);
    assert!(
        (t.radius - r).abs() < 1e-3 * r,
        "radius {} mm, expected {} mm (z {} mm)",
        t.radius * 1e3,
        r * 1e3,
        z * 1e3
    );
    // A flat surface at depth z: each core pixel's range on the centre ray plus sqrt(r^2 - rho^2),
    // rho up to 0.85 r in the core's corners, so the centre lies between 0.5 r and r behind the
    // surface along the ray (whose range to the surface is z / cos of its angle to the axis).
    let (bcx, bcy) = dets[0].bbox.centre();
    let cos = 1.0
        / (((bcx - rect.cx) / rect.f).powi(2) + ((bcy - rect.cy) / rect.f).powi(2) + 1.0).sqrt();
    let range = t.centre.coords.norm();
    let surface = z / cos;
    assert!(
        range >= surface + 0.5 * r && range <= surface + r + 1e-4,
        "centre range {} mm, surface {} mm, radius {} mm",
        range * 1e3,
        surface * 1e3,
        r * 1e3
    );
}

#[test]
fn a_dynamic_input_is_padded_to_32_and_reads_the_left_images_red_plane() {
    let model = load("red_dynamic.onnx");
    assert_eq!(model.input_size(), None);
    // 50 x 33: both padded (to 64 x 64); the graph lists `right` first, the names decide.
    let (l, r) = (pattern(50, 33, 1), pattern(50, 33, 2));
    let map = model.compute(&l, &r).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((map.width(), map.height()), (50, 33));
    for (x, y, px) in l.enumerate_pixels() {
        assert_eq!(
            map.get(x as usize, y as usize),
            Some(px[0] as f32),
            "({x}, {y})"
        );
    }
}

#[test]
fn raft_style_flow_gives_minus_flow_x_with_the_metadatas_input_scale() {
    let model = load("flow_dynamic.onnx");
    assert!((model.input_scale() - 1.0 / 255.0).abs() < 1e-9);
    let (l, r) = (pattern(50, 33, 1), pattern(50, 33, 2));
    let map = model.compute(&l, &r).unwrap_or_else(|e| panic!("{e}"));
    // flow_x = -64 * red(image1) / 255 (the first input is left).
    for (x, y, px) in l.enumerate_pixels() {
        let d = map.get(x as usize, y as usize).unwrap() as f64;
        let want = 64.0 * px[0] as f64 / 255.0;
        assert!((d - want).abs() <= FIXED_TOL, "({x}, {y}): {d} vs {want}");
    }
}

#[test]
fn files_that_are_no_stereo_models_are_refused_by_name() {
    let msg = |p: &Path| StereoModel::load(p).unwrap_err().to_string();
    let one = msg(&fixture("one_input.onnx"));
    assert!(
        one.contains("one_input.onnx: not a stereo model: 1 inputs"),
        "{one}"
    );
    let wrong = msg(&fixture("wrong_output.onnx"));
    assert!(
        wrong.contains(
            "wrong_output.onnx: not a stereo model: output disparity is Float32 [1, 3, 24, 40]"
        ),
        "{wrong}"
    );
    let text = std::env::temp_dir().join(format!("stereo-text-{}.onnx", std::process::id()));
    std::fs::write(&text, "not a model\n").unwrap();
    let t = msg(&text);
    assert!(
        t.starts_with(&format!(
            "{}: not a model ONNX Runtime can load",
            text.display()
        )),
        "{t}"
    );
    assert!(!t.contains('\n'), "{t}");
    std::fs::remove_file(&text).unwrap();
}

#[test]
fn the_committed_fixtures_are_what_the_generator_makes() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = std::env::temp_dir().join(format!("stereo-fixtures-{}", std::process::id()));
    let run = std::process::Command::new("python3")
        .arg(root.join("scripts/make_stereo_fixture.py"))
        .arg(&out)
        .output()
        .expect("python3 runs (scripts/deps.d/onnx.sh installs onnx)");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    for name in [
        "ramp_fixed.onnx",
        "red_dynamic.onnx",
        "flow_dynamic.onnx",
        "one_input.onnx",
        "wrong_output.onnx",
    ] {
        assert_eq!(
            std::fs::read(out.join(name)).unwrap(),
            std::fs::read(fixture(name)).unwrap(),
            "{name} differs from scripts/make_stereo_fixture.py's"
        );
    }
    std::fs::remove_dir_all(&out).unwrap();
}
