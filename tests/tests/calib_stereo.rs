//! Chessboard detection, Zhang calibration and stereo calibration on OpenCV's sample stereo set
//! (opencv-doc), compared with OpenCV's own figures computed in the same run by
//! scripts/calib_stereo_opencv.py (calibrateCamera per camera, then stereoCalibrate with
//! CALIB_FIX_INTRINSIC).

// Only the Python helpers are used here.
#[allow(dead_code)]
mod calib_common;

use perception::calib::{self, CalibError, chessboard::Board, session};
use std::path::PathBuf;

const SAMPLES: &str = "/usr/share/doc/opencv-doc/examples/data";
const BOARD: Board = Board { cols: 9, rows: 6 };
const SQUARE_MM: f64 = 25.0;
const VIEWS: [usize; 13] = [1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14];

fn samples(side: &str) -> Vec<PathBuf> {
    VIEWS
        .iter()
        .map(|i| PathBuf::from(SAMPLES).join(format!("{side}{i:02}.jpg")))
        .collect()
}

fn within(name: &str, ours: f64, theirs: f64, rel: f64) {
    let e = (ours - theirs).abs() / theirs.abs();
    println!(
        "{name}: ours {ours:.4} OpenCV {theirs:.4} ({:.3} %)",
        e * 100.0
    );
    assert!(e <= rel, "{name}: ours {ours} vs OpenCV {theirs}");
}

#[test]
fn stereo_calibration_matches_opencv_on_its_samples() {
    let (left, right) = (samples("left"), samples("right"));
    let s = session::calibrate_stereo(&left, &right, BOARD, SQUARE_MM).unwrap();
    assert!(s.rejected.is_empty(), "{:#?}", s.rejected);
    assert_eq!(s.used.len(), 13);

    let script =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/calib_stereo_opencv.py");
    let mut args: Vec<String> = vec![
        script.display().to_string(),
        "9x6".into(),
        SQUARE_MM.to_string(),
    ];
    args.extend(left.iter().map(|p| p.display().to_string()));
    args.push("--".into());
    args.extend(right.iter().map(|p| p.display().to_string()));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let cv = calib_common::run_python(&args, "");
    assert_eq!(cv["pairs"], 13);

    let r = &s.result;
    println!(
        "stereo RMS: ours {:.4} px, OpenCV {:.4} px; mono RMS ours {:.4} / {:.4}, OpenCV {:.4} / {:.4}",
        r.rms, cv["rms_px"], r.left.rms, r.right.rms, cv["left"]["rms"], cv["right"]["rms"]
    );
    let f = |v: &serde_json::Value| v.as_f64().unwrap();
    assert!(
        r.rms <= f(&cv["rms_px"]) + 1e-4,
        "stereo RMS worse than OpenCV's"
    );
    for (name, cam, k) in [
        ("left", &cv["left"], &r.left.intrinsics),
        ("right", &cv["right"], &r.right.intrinsics),
    ] {
        within(&format!("{name} fx"), k.fx, f(&cam["fx"]), 0.005);
        within(&format!("{name} fy"), k.fy, f(&cam["fy"]), 0.005);
        within(&format!("{name} cx"), k.cx, f(&cam["cx"]), 0.005);
        within(&format!("{name} cy"), k.cy, f(&cam["cy"]), 0.005);
    }
    within("baseline", r.translation.norm(), f(&cv["baseline"]), 0.005);
    assert_eq!(r.per_view_rms.len(), 13);
    println!(
        "mean epipolar error: ours {:.4} px, OpenCV {:.4} px",
        r.epipolar_px, cv["epipolar_err_px"]
    );
    assert!(r.epipolar_px <= f(&cv["epipolar_err_px"]) * 1.1);
}

#[test]
fn a_missing_board_is_reported_by_file() {
    // A photo of the same sample folder without a chessboard.
    let blank = PathBuf::from(SAMPLES).join("aloeL.jpg");
    let img = calib::load_gray(&blank).unwrap();
    let err = calib::chessboard::find_corners(&img, BOARD).unwrap_err();
    println!("{err}");
    let mut left = samples("left")[..4].to_vec();
    let mut right = samples("right")[..4].to_vec();
    left.push(blank.clone());
    right.push(samples("right")[4].clone());
    let s = session::calibrate_stereo(&left, &right, BOARD, SQUARE_MM).unwrap();
    assert_eq!(s.rejected.len(), 1);
    assert!(
        s.rejected[0].reason.contains("aloeL.jpg"),
        "{}",
        s.rejected[0].reason
    );
    assert!(s.rejected[0].reason.contains("chessboard not found"));
}

#[test]
fn too_few_views_is_an_error() {
    let left = samples("left")[..2].to_vec();
    let right = samples("right")[..2].to_vec();
    let err = session::calibrate_stereo(&left, &right, BOARD, SQUARE_MM).unwrap_err();
    assert!(
        matches!(
            err,
            CalibError::TooFewViews {
                found: 2,
                needed: 3,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("at least 3"));
}
