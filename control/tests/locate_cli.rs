//! `harvester locate` on a rendered pair of the virtual row, and its refusals of bad input.

use control::bench_localize::{render_scene, scan_camera};
use drivers::camera::StereoCalibration;
use drivers::camera::files::{self, Format};
use drivers::crop::Crop;
use firmware_stub::world::{Domain, Light};
use perception::Rectification;
use std::path::{Path, PathBuf};

mod common;

use common::{harvester, json_stdout, numbers};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("harvester-locate-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn boxes_json(path: &Path, boxes: &[(f64, f64, f64, f64)]) {
    let v: Vec<serde_json::Value> = boxes
        .iter()
        .map(|b| serde_json::json!({"x1": b.0, "y1": b.1, "x2": b.2, "y2": b.3, "class": "camellia"}))
        .collect();
    std::fs::write(path, serde_json::to_string(&v).unwrap()).unwrap();
}

/// A rectified camellia pair, its calibration file and the left boxes; the true centres (mm).
fn camellia_pair(d: &Path) -> Vec<[f64; 3]> {
    let cal = StereoCalibration::zed2_hd();
    let rect = Rectification::new(&cal);
    let scene = render_scene(
        Crop::Camellia,
        3,
        Light::Sun,
        Domain::Nominal,
        0.0,
        &cal,
        &rect,
        &scan_camera(),
    )
    .unwrap();
    scene.left.save(d.join("l.png")).unwrap();
    scene.right.save(d.join("r.png")).unwrap();
    files::save(&d.join("cal.toml"), &cal, Format::Toml).unwrap();
    let boxes: Vec<_> = scene
        .truths
        .iter()
        .map(|t| {
            (
                t.left.bbox.x1,
                t.left.bbox.y1,
                t.left.bbox.x2,
                t.left.bbox.y2,
            )
        })
        .collect();
    boxes_json(&d.join("boxes.json"), &boxes);
    scene
        .truths
        .iter()
        .map(|t| (t.centre_cam.coords * 1e3).into())
        .collect()
}

fn args<'a>(d: &'a Path, extra: &[&'a str]) -> Vec<String> {
    let p = |f: &str| d.join(f).display().to_string();
    let mut v = vec![
        "locate".to_string(),
        "--left".into(),
        p("l.png"),
        "--right".into(),
        p("r.png"),
        "--calib".into(),
        p("cal.toml"),
        "--rectified".into(),
        "--boxes".into(),
        p("boxes.json"),
    ];
    v.extend(extra.iter().map(|s| s.to_string()));
    v
}

#[test]
fn locates_the_boxed_fruit_of_a_rendered_pair() {
    let d = dir("ok");
    let truth = camellia_pair(&d);
    assert!(truth.len() >= 6);
    for method in ["lbp-ncc", "census", "region-fit"] {
        let a = args(&d, &["--method", method, "--json"]);
        let out = harvester(&a.iter().map(String::as_str).collect::<Vec<_>>());
        let v = json_stdout(&out);
        let targets = v.as_array().unwrap();
        assert_eq!(targets.len(), truth.len());
        let mut errors = Vec::new();
        for (t, want) in targets.iter().zip(&truth) {
            if t["ok"] == true {
                let xyz = numbers(&t["xyz_mm"]);
                let e = ((xyz[0] - want[0]).powi(2)
                    + (xyz[1] - want[1]).powi(2)
                    + (xyz[2] - want[2]).powi(2))
                .sqrt();
                errors.push(e);
                assert!(t["sigma_mm"][2].as_f64().unwrap() > 0.0);
            }
        }
        errors.sort_by(f64::total_cmp);
        eprintln!("{method}: errors mm {errors:.2?}");
        assert!(
            errors.len() + 1 >= truth.len(),
            "{method}: too many failures"
        );
        assert!(
            errors[errors.len() / 2] < 3.0,
            "{method}: median {:.2}",
            errors[errors.len() / 2]
        );
    }
}

fn refused(a: &[String], needle: &str) {
    let out = harvester(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "accepted: {a:?}");
    assert!(err.contains(needle), "{needle:?} not in: {err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bad_input_is_refused_with_a_clear_error() {
    let d = dir("bad");
    camellia_pair(&d);
    // A box outside the image.
    boxes_json(&d.join("outside.json"), &[(1200.0, 10.0, 1300.0, 60.0)]);
    let mut a = args(&d, &[]);
    let k = a.iter().position(|s| s.ends_with("boxes.json")).unwrap();
    a[k] = d.join("outside.json").display().to_string();
    refused(&a, "outside the image");
    // Pairs of different sizes.
    image::RgbImage::new(640, 360)
        .save(d.join("small.png"))
        .unwrap();
    let mut a = args(&d, &[]);
    let k = a.iter().position(|s| s.ends_with("r.png")).unwrap();
    a[k] = d.join("small.png").display().to_string();
    refused(&a, "a stereo pair has one size");
    // An unknown method, an unreadable image, a class that is not a crop.
    refused(&args(&d, &["--method", "magic"]), "unknown");
    let mut a = args(&d, &[]);
    let k = a.iter().position(|s| s.ends_with("l.png")).unwrap();
    a[k] = d.join("missing.png").display().to_string();
    refused(&a, "missing.png");
    std::fs::write(
        d.join("potato.json"),
        r#"[{"x1":1,"y1":1,"x2":9,"y2":9,"class":"potato"}]"#,
    )
    .unwrap();
    let mut a = args(&d, &[]);
    let k = a.iter().position(|s| s.ends_with("boxes.json")).unwrap();
    a[k] = d.join("potato.json").display().to_string();
    refused(&a, "box 0: class");
}
