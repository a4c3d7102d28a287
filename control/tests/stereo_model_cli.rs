//! `--stereo-model` of `harvester locate` and `harvester bench localize`: `dense` on the map of a
//! fixture whose disparity is known (perception/tests/fixtures/stereo/ramp_fixed.onnx, made by
//! scripts/make_stereo_fixture.py), and every file that is no stereo model refused in one line naming
//! it. Needs ONNX Runtime in ./.onnxruntime (scripts/deps.d/onnx.sh), as the detector's tests.

mod common;

use common::{fails_with, harvester, json_stdout, numbers};
use drivers::camera::StereoCalibration;
use drivers::camera::files::{self, Format};
use image::{Rgb, RgbImage};
use perception::Rectification;
use std::path::{Path, PathBuf};

/// The ramp of ramp_fixed.onnx: RAMP_A + RAMP_B u over its 40 input columns.
const RAMP_A: f64 = 5.0;
const RAMP_B: f64 = 0.005;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../perception/tests/fixtures/stereo")
        .join(name)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A rectified 1280x720 pair (ZED2 HD calibration) with a red disc of radius 40 px at (640, 340) on
/// green in the left image, its box, and the calibration file.
fn disc_pair(name: &str) -> (PathBuf, Rectification) {
    let d = std::env::temp_dir().join(format!("harvester-stereo-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let cal = StereoCalibration::zed2_hd();
    let rect = Rectification::new(&cal);
    let left = RgbImage::from_fn(rect.width, rect.height, |x, y| {
        let (dx, dy) = (x as f64 - 640.0, y as f64 - 340.0);
        let t = ((x * 7 + y * 13) % 40) as u8;
        if dx * dx + dy * dy <= 40.0 * 40.0 {
            Rgb([200 + t, 30, 30])
        } else {
            Rgb([40, 150 + t, 40])
        }
    });
    left.save(d.join("l.png")).unwrap();
    left.save(d.join("r.png")).unwrap();
    files::save(&d.join("cal.toml"), &cal, Format::Toml).unwrap();
    std::fs::write(
        d.join("boxes.json"),
        r#"[{"x1": 600, "y1": 300, "x2": 680, "y2": 380, "class": "tomato"}]"#,
    )
    .unwrap();
    (d, rect)
}

fn locate(d: &Path, extra: &[&str]) -> std::process::Output {
    let p = |f: &str| d.join(f).display().to_string();
    let (l, r, c, b) = (p("l.png"), p("r.png"), p("cal.toml"), p("boxes.json"));
    let mut a = vec![
        "locate",
        "--left",
        &l,
        "--right",
        &r,
        "--calib",
        &c,
        "--rectified",
        "--boxes",
        &b,
    ];
    a.extend_from_slice(extra);
    harvester(&a)
}

#[test]
fn dense_with_a_stereo_model_gives_the_depth_of_its_disparity() {
    let (d, rect) = disc_pair("ok");
    let m = fixture("ramp_fixed.onnx");
    let out = locate(
        &d,
        &["--method", "dense", "--stereo-model", s(&m), "--json"],
    );
    let v = json_stdout(&out);
    let t = &v[0];
    assert_eq!(t["ok"], true, "{t}");
    // The band (1280 wide) is resized to the model's 40 columns: at the box centre, column 640,
    // d = 32 (RAMP_A + RAMP_B (640.5 / 32 - 0.5)) px; the core is symmetric about it, so the median
    // is d within the 1/32 px of the fixed point. The radius from the box (r_px = 40) carries the
    // depth f B / d: r = 40 z / (f - 40).
    let disparity = 32.0 * (RAMP_A + RAMP_B * (640.5 / 32.0 - 0.5));
    let z = rect.f * rect.baseline / disparity;
    let r_mm = 40.0 * z / (rect.f - 40.0) * 1e3;
    let radius = t["radius_mm"].as_f64().unwrap();
    assert!(
        (radius - r_mm).abs() < 1e-3 * r_mm,
        "radius {radius} mm, expected {r_mm} mm at z = {} mm",
        z * 1e3
    );
    // The centre: between half a radius and a radius behind the flat surface at z, along the ray.
    let xyz = numbers(&t["xyz_mm"]);
    let range = (xyz[0].powi(2) + xyz[1].powi(2) + xyz[2].powi(2)).sqrt();
    let cos = 1.0
        / (((640.0 - rect.cx) / rect.f).powi(2) + ((340.0 - rect.cy) / rect.f).powi(2) + 1.0)
            .sqrt();
    let surface = z / cos * 1e3;
    assert!(
        range >= surface + 0.5 * r_mm && range <= surface + r_mm + 0.1,
        "centre range {range} mm, surface {surface} mm, radius {r_mm} mm"
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn files_that_are_no_stereo_models_are_refused_in_one_line() {
    let (d, _) = disc_pair("bad");
    let text = d.join("notes.onnx");
    std::fs::write(&text, "not a model\n").unwrap();
    let missing = d.join("missing.onnx");
    let (one, wrong) = (fixture("one_input.onnx"), fixture("wrong_output.onnx"));
    let cases: [(&Path, &str); 4] = [
        (&missing, "no such file"),
        (&text, "not a model ONNX Runtime can load"),
        (&one, "not a stereo model: 1 inputs"),
        (
            &wrong,
            "not a stereo model: output disparity is Float32 [1, 3, 24, 40]",
        ),
    ];
    for (model, why) in cases {
        for method in ["dense", "sphere-fit"] {
            let out = locate(&d, &["--method", method, "--stereo-model", s(model)]);
            fails_with(&out, &[&format!("{}: {why}", model.display())]);
            assert_eq!(
                String::from_utf8_lossy(&out.stderr).trim().lines().count(),
                1
            );
        }
        let out = harvester(&[
            "bench",
            "localize",
            "--scenes",
            "1",
            "--crop",
            "tomato",
            "--stereo-model",
            s(model),
        ]);
        fails_with(&out, &[&format!("{}: {why}", model.display())]);
        assert_eq!(
            String::from_utf8_lossy(&out.stderr).trim().lines().count(),
            1
        );
    }
    // A method without a dense map has no use for one.
    let ramp = fixture("ramp_fixed.onnx");
    let out = locate(&d, &["--method", "census", "--stereo-model", s(&ramp)]);
    fails_with(
        &out,
        &["--stereo-model", "only dense and sphere-fit", "census"],
    );
    std::fs::remove_dir_all(&d).unwrap();
}
