//! `perception::Rectification` is OpenCV's `stereoRectify` (CALIB_ZERO_DISPARITY) on the ZED factory
//! files at HD and on the simulated rig, for alpha -1, 0, 0.5 and 1: R1, R2 within 0.01 degrees, P1,
//! P2 within 0.1 px, Q and the valid ROIs the same. OpenCV runs in the same test (python3-opencv,
//! scripts/calib_stereo_rectify.py).

mod calib_common;

use drivers::camera::StereoCalibration;
use drivers::camera::files::{self, ZedResolution};
use nalgebra::{Matrix3, Rotation3};
use perception::Rectification;
use serde_json::{Value, json};

fn case(cal: &StereoCalibration, alpha: f64) -> Value {
    let k = |c: &drivers::camera::Intrinsics| {
        let m = c.matrix();
        (0..9).map(|i| m[(i / 3, i % 3)]).collect::<Vec<_>>()
    };
    let d = |c: &drivers::camera::Intrinsics| {
        let d = c.distortion;
        vec![d.k1, d.k2, d.p1, d.p2, d.k3]
    };
    let r = cal.rotation.matrix();
    json!({
        "K1": k(&cal.left), "D1": d(&cal.left), "K2": k(&cal.right), "D2": d(&cal.right),
        "R": (0..9).map(|i| r[(i / 3, i % 3)]).collect::<Vec<_>>(),
        "T": [cal.translation.x, cal.translation.y, cal.translation.z],
        "size": [cal.left.width, cal.left.height],
        "alpha": alpha,
    })
}

fn nums(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn angle_deg(a: &Rotation3<f64>, b: &[f64]) -> f64 {
    let b = Rotation3::from_matrix_unchecked(Matrix3::from_row_slice(b));
    a.rotation_to(&b).angle().to_degrees()
}

#[test]
fn rectification_matches_opencv_stereo_rectify() {
    let mut rigs = vec![StereoCalibration::zed2_hd()];
    for name in ["SN8452341.conf", "SN1267.conf"] {
        rigs.push(files::load(&calib_common::data(name), Some(ZedResolution::Hd)).unwrap());
    }
    let alphas = [-1.0, 0.0, 0.5, 1.0];
    let cases: Vec<Value> = rigs
        .iter()
        .flat_map(|cal| alphas.iter().map(|&a| case(cal, a)))
        .collect();
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/calib_stereo_rectify.py");
    let reference = calib_common::run_python(
        &[script.to_str().unwrap()],
        &serde_json::to_string(&cases).unwrap(),
    );
    let mut worst = (0.0f64, 0.0f64, 0.0f64);
    for (i, cv) in reference.as_array().unwrap().iter().enumerate() {
        let (cal, alpha) = (&rigs[i / alphas.len()], alphas[i % alphas.len()]);
        let rect = Rectification::with_alpha(cal, (alpha >= 0.0).then_some(alpha));
        let what = format!("{} alpha {alpha}", cal.id);
        let (a1, a2) = (
            angle_deg(&rect.r1, &nums(&cv["R1"])),
            angle_deg(&rect.r2, &nums(&cv["R2"])),
        );
        assert!(a1 < 0.01 && a2 < 0.01, "{what}: R1 {a1} deg, R2 {a2} deg");
        let p_err = |ours: &nalgebra::Matrix3x4<f64>, theirs: Vec<f64>| {
            (0..12)
                .map(|k| (ours[(k / 4, k % 4)] - theirs[k]).abs())
                .fold(0.0, f64::max)
        };
        let (e1, e2) = (
            p_err(&rect.p1, nums(&cv["P1"])),
            p_err(&rect.p2, nums(&cv["P2"])),
        );
        assert!(
            e1 < 0.1 && e2 < 0.1,
            "{what}: P1 off by {e1} px, P2 by {e2} px"
        );
        for (k, theirs) in nums(&cv["Q"]).into_iter().enumerate() {
            let ours = rect.q[(k / 4, k % 4)];
            assert!(
                (ours - theirs).abs() <= 1e-3 * theirs.abs().max(1.0),
                "{what}: Q[{k}] {ours} vs OpenCV {theirs}"
            );
        }
        for (roi, key) in [(rect.roi_left, "roi1"), (rect.roi_right, "roi2")] {
            let theirs = nums(&cv[key]);
            let ours = [roi.x, roi.y, roi.width, roi.height].map(f64::from);
            let off = ours
                .iter()
                .zip(&theirs)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(off <= 1.0, "{what}: {key} {ours:?} vs OpenCV {theirs:?}");
        }
        worst = (worst.0.max(a1.max(a2)), worst.1.max(e1.max(e2)), worst.2);
    }
    eprintln!(
        "vs OpenCV {}: worst R {:.2e} deg, worst P {:.2e} px",
        reference[0]["opencv"], worst.0, worst.1
    );
}
