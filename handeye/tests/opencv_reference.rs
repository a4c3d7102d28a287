//! Noise-free agreement with OpenCV: `tests/data/handeye_opencv_reference.json` holds station sets and
//! what OpenCV's `calibrateHandEye` and `calibrateRobotWorldHandEye` return for them, written by
//! `scripts/handeye_opencv_ref.py` (pip opencv-python-headless; the version is in the file). Every
//! classic method must agree with OpenCV's to 1e-6 in every rotation element and translation (metres),
//! `nls` with the truth.

use handeye::degeneracy::Limits;
use handeye::nls::Options;
use handeye::{Method, Mode, Station, calibrate};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde_json::Value;

fn pose(v: &Value) -> Isometry3<f64> {
    let r: Vec<f64> = v["R"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|row| row.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
        .collect();
    let t: Vec<f64> = v["t"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_row_slice(&r));
    Isometry3::from_parts(
        Translation3::from(Vector3::new(t[0], t[1], t[2])),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// The largest difference of a rotation element or a translation component.
fn diff(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    let dr = (a.rotation.to_rotation_matrix().into_inner()
        - b.rotation.to_rotation_matrix().into_inner())
    .abs()
    .max();
    let dt = (a.translation.vector - b.translation.vector).abs().max();
    dr.max(dt)
}

fn reference() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/handeye_opencv_reference.json"
    );
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn every_classic_method_agrees_with_opencv_on_noise_free_stations() {
    let r = reference();
    println!("OpenCV {}", r["opencv_version"]);
    assert!(r["cases"].as_array().unwrap().len() >= 4);
    for case in r["cases"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let mode: Mode = case["mode"].as_str().unwrap().parse().unwrap();
        let stations: Vec<Station> = case["stations"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| Station {
                gripper_to_base: pose(&s["g2b"]),
                target_to_camera: pose(&s["t2c"]),
            })
            .collect();
        let problem = handeye::Problem::new(mode, &stations);
        let largest = problem
            .motions()
            .iter()
            .map(|m| m.a.rotation.angle().to_degrees())
            .fold(0.0, f64::max);
        let smallest = problem
            .motions()
            .iter()
            .map(|m| m.a.rotation.angle().to_degrees())
            .fold(f64::INFINITY, f64::min);
        let mut worst: f64 = 0.0;
        for m in Method::CLASSIC {
            let cal = calibrate(&stations, mode, m, &Limits::default(), &Options::default())
                .unwrap_or_else(|e| panic!("{name} {}: {e}", m.name()));
            let cv = &case["opencv"][m.name()];
            let d = diff(&cal.estimate.x, &pose(&cv["X"]));
            worst = worst.max(d);
            assert!(
                d < 1e-6,
                "{name} {}: X differs from OpenCV's by {d:e}",
                m.name()
            );
            if !cv["W"].is_null() {
                let d = diff(&cal.estimate.w, &pose(&cv["W"]));
                assert!(
                    d < 1e-6,
                    "{name} {}: W differs from OpenCV's by {d:e}",
                    m.name()
                );
            }
        }
        let nls = calibrate(
            &stations,
            mode,
            Method::Nls,
            &Limits::default(),
            &Options::default(),
        )
        .unwrap();
        let d = diff(&nls.estimate.x, &pose(&case["truth"]["X"]));
        assert!(d < 1e-6, "{name} nls: X differs from the truth by {d:e}");
        assert!(
            nls.rejected.is_empty(),
            "{name}: nls rejected {:?}",
            nls.rejected
        );
        println!(
            "{name}: relative rotations {smallest:.6}-{largest:.2} deg; largest difference from OpenCV {worst:.1e}; nls from truth {d:.1e}"
        );
    }
}
