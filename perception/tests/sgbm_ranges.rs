//! Our SGBM against OpenCV's StereoSGBM (3-way mode, the same settings) on Middlebury's aloe pair at
//! four disparity ranges: full size (1282x1110) with 224 and 256 disparities, half size with 112
//! and 128. OpenCV runs in the same test, in the Python below (the pattern of
//! tests/tests/sgbm_aloe.rs): it decodes the JPEGs once, halves them (INTER_AREA, the GT by 2x2
//! blocks whose four values are known, halved), writes every input as PNG so that both matchers see
//! the same pixels, and writes OpenCV's maps as 16-bit PNGs in KITTI's convention.
//!
//! Both maps are scored here the same way, on the columns every disparity can reach
//! (`x >= num_disparities`, where OpenCV has a value at all): bad-2.0 is the share of the pixels
//! where the map and the GT both have a value that differ by more than 2 px, valid the share of the
//! columns' pixels with a value. A wider range gives every pixel more wrong disparities to pick and
//! more that the uniqueness and left-right checks weigh it against, which is where a matcher's
//! valid fraction slips first.

use perception::sgbm::{Disparity, Planes, Sgbm};
use serde_json::Value;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

const SAMPLES: &str = "/usr/share/doc/opencv-doc/examples/data";

const OPENCV: &str = r#"
import json, sys
import cv2
import numpy as np

out, src = sys.argv[1], sys.argv[2]
L = cv2.imread(src + "/aloeL.jpg")
R = cv2.imread(src + "/aloeR.jpg")
G = cv2.imread(src + "/aloeGT.png", cv2.IMREAD_GRAYSCALE)
assert L is not None and R is not None and G is not None
res = []
for size, ranges in (("full", (224, 256)), ("half", (112, 128))):
    if size == "full":
        l, r, g = L, R, G.astype(np.float64)
    else:
        h, w = L.shape[0] // 2, L.shape[1] // 2
        l = cv2.resize(L, (w, h), interpolation=cv2.INTER_AREA)
        r = cv2.resize(R, (w, h), interpolation=cv2.INTER_AREA)
        b = G[: 2 * h, : 2 * w].astype(np.float64).reshape(h, 2, w, 2)
        g = np.where((b > 0).all(axis=(1, 3)), b.mean(axis=(1, 3)) / 2, 0)
    files = {k: f"{out}/{size}_{k}.png" for k in ("left", "right", "gt")}
    cv2.imwrite(files["left"], l)
    cv2.imwrite(files["right"], r)
    cv2.imwrite(files["gt"], np.round(g * 256).astype(np.uint16))
    for nd in ranges:
        sgbm = cv2.StereoSGBM_create(
            minDisparity=0, numDisparities=nd, blockSize=5, P1=8 * 3 * 25, P2=32 * 3 * 25,
            disp12MaxDiff=1, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
            mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
        d = sgbm.compute(l, r).astype(np.int32)
        kitti = np.where(d >= 0, np.maximum(d * 16, 1), 0).astype(np.uint16)
        opencv = f"{out}/{size}_{nd}_opencv.png"
        cv2.imwrite(opencv, kitti)
        res.append(dict(files, size=size, opencv=opencv, num_disparities=nd))
print(json.dumps(res))
"#;

/// Runs the Python above with Debian's python3 (python3-opencv), which a venv on PATH may hide.
fn opencv_reference(dir: &Path) -> Value {
    let python = ["/usr/bin/python3", "python3"]
        .into_iter()
        .find(|p| {
            Command::new(p)
                .args(["-c", "import cv2"])
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        })
        .expect("a python3 with cv2: install python3-opencv (scripts/deps.d/calib.sh)");
    let mut child = Command::new(python)
        .args(["-", dir.to_str().unwrap(), SAMPLES])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("start python");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(OPENCV.as_bytes())
        .unwrap();
    let out = child.wait_with_output().expect("python output");
    assert!(out.status.success(), "the OpenCV reference failed");
    serde_json::from_slice(&out.stdout).expect("python printed JSON")
}

struct Score {
    bad2: f64,
    valid: f64,
}

/// Bad-2.0 and the valid fraction of `map` on the columns `x >= from`.
fn score(map: &Disparity, gt: &Disparity, from: usize) -> Score {
    assert_eq!((map.width(), map.height()), (gt.width(), gt.height()));
    let (mut compared, mut bad, mut valid) = (0usize, 0usize, 0usize);
    for y in 0..gt.height() {
        for x in from..gt.width() {
            let Some(d) = map.get(x, y) else { continue };
            valid += 1;
            if let Some(g) = gt.get(x, y) {
                compared += 1;
                bad += ((d - g).abs() > 2.0) as usize;
            }
        }
    }
    Score {
        bad2: bad as f64 / compared as f64,
        valid: valid as f64 / ((gt.width() - from) * gt.height()) as f64,
    }
}

fn file(v: &Value, key: &str) -> PathBuf {
    PathBuf::from(v[key].as_str().unwrap())
}

#[test]
fn sgbm_matches_or_beats_opencv_on_aloe_at_every_disparity_range() {
    assert!(
        Path::new(SAMPLES).join("aloeL.jpg").exists(),
        "install opencv-doc (scripts/deps.d/calib.sh)"
    );
    let dir = std::env::temp_dir().join(format!("sgbm-ranges-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cases = opencv_reference(&dir);
    let cases = cases.as_array().unwrap();
    assert_eq!(cases.len(), 4);
    // Our map depends slightly on the strips, that is on the threads: two, whatever the machine.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let mut failures = Vec::new();
    for case in cases {
        let nd = case["num_disparities"].as_u64().unwrap() as usize;
        let size = case["size"].as_str().unwrap();
        let left = Planes::open(&file(case, "left")).unwrap();
        let right = Planes::open(&file(case, "right")).unwrap();
        let gt = Disparity::read_png(&file(case, "gt")).unwrap();
        let theirs = Disparity::read_png(&file(case, "opencv")).unwrap();
        let ours = pool
            .install(|| Sgbm::new(nd, 5, 3).compute(&left, &right))
            .unwrap();
        let (o, t) = (score(&ours, &gt, nd), score(&theirs, &gt, nd));
        println!(
            "aloe {size} {}x{} D={nd}, x >= {nd}: bad-2.0 ours {:.4} OpenCV {:.4}; \
             valid ours {:.4} OpenCV {:.4}",
            left.width(),
            left.height(),
            o.bad2,
            t.bad2,
            o.valid,
            t.valid
        );
        if o.bad2 > t.bad2 || o.valid < t.valid {
            failures.push(format!(
                "{size} D={nd}: bad-2.0 {:.4} (OpenCV {:.4}), valid {:.4} (OpenCV {:.4})",
                o.bad2, t.bad2, o.valid, t.valid
            ));
        }
    }
    std::fs::remove_dir_all(&dir).ok();
    assert!(failures.is_empty(), "worse than OpenCV: {failures:#?}");
}
