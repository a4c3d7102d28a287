//! Shared by the calibration tests: the committed data, and a Python with OpenCV for the references.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};

/// `tests/data/calib/<name>`.
pub fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("data/calib")
        .join(name)
}

/// The first Python 3 that imports cv2 (Debian's python3-opencv lives under /usr/bin/python3, which a
/// pyenv or venv python3 on PATH may hide).
pub fn python() -> PathBuf {
    for candidate in ["/usr/bin/python3", "python3"] {
        let ok = Command::new(candidate)
            .args(["-c", "import cv2"])
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if ok {
            return PathBuf::from(candidate);
        }
    }
    panic!("no python3 with cv2: install python3-opencv (scripts/deps.d/calib.sh)");
}

/// Runs a Python script with `input` on stdin and returns its stdout as JSON.
pub fn run_python(args: &[&str], input: &str) -> serde_json::Value {
    let mut child = Command::new(python())
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("start python");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(input.as_bytes())
        .expect("write stdin");
    let out = child.wait_with_output().expect("python output");
    assert!(out.status.success(), "python {args:?} failed");
    serde_json::from_slice(&out.stdout).expect("python printed JSON")
}
