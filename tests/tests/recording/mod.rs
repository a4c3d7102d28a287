//! Reading recordings back with the independent Python MCAP reader (`scripts/read_recording.py` on
//! `mcap`, `mcap-protobuf-support` and `foxglove-schemas-protobuf`; `scripts/deps.d/mcap.sh`).

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The Python reader's account of `file` (with each message's digest if `digests`).
pub fn python_read(file: &Path, digests: bool) -> Value {
    let mut cmd = Command::new("python3");
    cmd.arg(repo().join("scripts/read_recording.py")).arg(file);
    if digests {
        cmd.arg("--digests");
    }
    let out = cmd.output().expect("run python3");
    assert!(
        out.status.success(),
        "the Python reader refused {}: {}",
        file.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// What every readable recording must show the Python reader: every message decoded, log times
/// monotonic per topic.
pub fn assert_decodes(py: &Value) {
    assert_eq!(py["failures"], Value::Array(vec![]), "decode failures");
    for (topic, t) in py["topics"].as_object().unwrap() {
        assert_eq!(t["monotonic"], true, "{topic}: log times go back");
    }
}

pub fn count(py: &Value, topic: &str) -> u64 {
    py["topics"][topic]["messages"].as_u64().unwrap_or(0)
}

/// One image pair a capture, each with its calibration, boxes and perception record; the number
/// of captures.
pub fn assert_one_pair_a_capture(py: &Value) -> u64 {
    let captures = count(py, "/perception");
    assert!(captures > 0, "no capture recorded");
    assert_eq!(py["image_pairs"].as_u64().unwrap(), captures);
    for topic in [
        "/camera/left/image",
        "/camera/right/image",
        "/camera/left/calibration",
        "/detections",
    ] {
        assert_eq!(count(py, topic), captures, "{topic}");
    }
    captures
}
