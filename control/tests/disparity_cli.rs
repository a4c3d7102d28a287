//! `harvester disparity` as a user runs it, on the aloe pair of Debian's opencv-doc (installed by
//! scripts/deps.d/calib.sh): its JSON, its files, and its errors on bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const SAMPLES: &str = "/usr/share/doc/opencv-doc/examples/data";

fn sample(name: &str) -> String {
    let p = Path::new(SAMPLES).join(name);
    assert!(
        p.exists(),
        "{}: install opencv-doc (scripts/deps.d/calib.sh)",
        p.display()
    );
    p.display().to_string()
}

fn harvester(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_harvester"))
        .arg("disparity")
        .args(args)
        .output()
        .expect("the harvester binary runs")
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("harvester-disparity-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Fails with exit status 1 and one `error:` line that names `what`.
fn fails_naming(args: &[&str], what: &[&str]) {
    let out = harvester(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
    assert!(err.starts_with("error: "), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    for w in what {
        assert!(err.contains(w), "{args:?}: {err:?} does not name {w}");
    }
}

#[test]
fn json_and_both_file_formats() {
    let (l, r) = (sample("aloeL.jpg"), sample("aloeR.jpg"));
    let pfm = tmp("aloe.pfm");
    let out = harvester(&[
        "--left",
        &l,
        "--right",
        &r,
        "--max-disp",
        "224",
        "--out",
        pfm.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(j["width"], 1282);
    assert_eq!(j["height"], 1110);
    let valid = j["valid_fraction"].as_f64().unwrap();
    // OpenCV's StereoSGBM keeps 72.7 % of this pair at these settings (tests/tests/sgbm_aloe.rs).
    assert!(valid > 0.75 && valid < 1.0, "valid fraction {valid}");
    assert!(j["seconds"].as_f64().unwrap() > 0.0);
    let bytes = std::fs::read(&pfm).unwrap();
    let header = b"Pf\n1282 1110\n-1.0\n";
    assert_eq!(&bytes[..header.len()], header);
    assert_eq!(bytes.len(), header.len() + 1282 * 1110 * 4);

    let png = tmp("aloe.png");
    let out = harvester(&[
        "--left",
        &l,
        "--right",
        &r,
        "--max-disp",
        "224",
        "--block",
        "3",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.starts_with("disparity 1282x1110, 224 disparities, block 3"),
        "{text}"
    );
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    // IHDR: width, height, 16 bits, grey.
    assert_eq!(&bytes[16..26], &[0, 0, 5, 0x02, 0, 0, 4, 0x56, 16, 0]);
}

#[test]
fn bad_input_is_named() {
    let (l, r) = (sample("aloeL.jpg"), sample("aloeR.jpg"));
    let small = sample("left01.jpg");
    fails_naming(
        &["--left", &l, "--right", &small, "--max-disp", "64"],
        &["aloeL.jpg", "1282x1110", "left01.jpg", "640x480"],
    );
    let junk = tmp("junk.png");
    std::fs::write(&junk, "not an image").unwrap();
    let junk = junk.to_str().unwrap();
    fails_naming(
        &["--left", &l, "--right", junk, "--max-disp", "64"],
        &[junk],
    );
    let missing = tmp("missing.png");
    let missing = missing.to_str().unwrap();
    fails_naming(
        &["--left", missing, "--right", &r, "--max-disp", "64"],
        &[missing],
    );
    fails_naming(
        &["--left", &l, "--right", &r, "--max-disp", "0"],
        &["--max-disp 0"],
    );
    fails_naming(
        &["--left", &l, "--right", &r, "--max-disp", "2000"],
        &["--max-disp 2000", "1281"],
    );
    fails_naming(
        &[
            "--left",
            &l,
            "--right",
            &r,
            "--max-disp",
            "64",
            "--block",
            "4",
        ],
        &["--block 4"],
    );
    fails_naming(
        &[
            "--left",
            &l,
            "--right",
            &r,
            "--max-disp",
            "64",
            "--out",
            "/tmp/d.tif",
        ],
        &["--out /tmp/d.tif"],
    );
    fails_naming(
        &[
            "--left",
            &l,
            "--right",
            &r,
            "--max-disp",
            "288",
            "--out",
            "/tmp/d.png",
        ],
        &["--out /tmp/d.png", "288", ".pfm"],
    );
    // clap's own error for a value that is not a number, exit status 2.
    let out = harvester(&["--left", &l, "--right", &r, "--max-disp", "many"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--max-disp"));
}
