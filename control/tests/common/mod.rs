//! What the `harvester` binary's tests share: running it, checking a refusal, and the pose formats
//! of the hand-eye fixtures. Each test file uses part of it.
#![allow(dead_code)]

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use serde_json::Value;
use std::process::{Command, Output};

/// The binary run with `args`.
pub fn harvester(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_harvester"))
        .args(args)
        .output()
        .expect("the harvester binary runs")
}

/// The JSON a successful run printed; a failed run shows its stderr.
pub fn json_stdout(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the run printed JSON")
}

/// A JSON array of numbers, such as a target's `xyz_mm`.
pub fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("an array")
        .iter()
        .map(|x| x.as_f64().expect("a number"))
        .collect()
}

/// A refusal: a non-zero exit whose stderr names every needle, without a panic.
pub fn fails_with(out: &Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "should fail: {err}");
    for n in needles {
        assert!(err.contains(n), "{n:?} not in: {err}");
    }
    assert!(!err.contains("panicked"), "{err}");
}

/// A rigid transform as the OpenCV reference fixture writes it: `{"R": 3x3 rows, "t": [x, y, z]}`.
pub fn isometry_from_json(v: &Value) -> Isometry3<f64> {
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
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            Matrix3::from_row_slice(&r),
        )),
    )
}

/// A pose as the CSV columns r00..r22, tx, ty, tz, at full precision.
pub fn pose_cells(p: &Isometry3<f64>) -> Vec<String> {
    let r = p.rotation.to_rotation_matrix().into_inner();
    let mut out: Vec<String> = (0..9)
        .map(|k| format!("{:.17e}", r[(k / 3, k % 3)]))
        .collect();
    out.extend(p.translation.vector.iter().map(|v| format!("{v:.17e}")));
    out
}
