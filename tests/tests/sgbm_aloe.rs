//! Our SGBM against OpenCV's StereoSGBM (3-way mode, its recommended settings) on Middlebury's aloe
//! pair with ground truth (Debian opencv-doc: aloeL.jpg, aloeR.jpg, aloeGT.png, GT in pixels,
//! 0 = unknown), at full size (1282x1110) and half size, OpenCV run in the same test.
//!
//! The Python below decodes the JPEGs once, halves them (INTER_AREA, the GT by 2x2 blocks whose four
//! values are known, halved) and writes every input as PNG, so that both matchers see the same
//! pixels; it writes OpenCV's disparity as a 16-bit PNG in KITTI's convention, and every figure is
//! then computed here the same way for both maps: bad-2.0 is the share of pixels where both the map
//! and the GT have a value and they differ by more than 2 px.

// Only the Python helpers are used here.
#[allow(dead_code)]
mod calib_common;

use perception::sgbm::{Disparity, Planes, Sgbm};
use std::path::{Path, PathBuf};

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
res = {}
for name, nd in (("full", 224), ("half", 112)):
    if name == "full":
        l, r, g = L, R, G.astype(np.float64)
    else:
        h, w = L.shape[0] // 2, L.shape[1] // 2
        l = cv2.resize(L, (w, h), interpolation=cv2.INTER_AREA)
        r = cv2.resize(R, (w, h), interpolation=cv2.INTER_AREA)
        b = G[: 2 * h, : 2 * w].astype(np.float64).reshape(h, 2, w, 2)
        g = np.where((b > 0).all(axis=(1, 3)), b.mean(axis=(1, 3)) / 2, 0)
    sgbm = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=nd, blockSize=5, P1=8 * 3 * 25, P2=32 * 3 * 25,
        disp12MaxDiff=1, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    d = sgbm.compute(l, r).astype(np.int32)
    kitti = np.where(d >= 0, np.maximum(d * 16, 1), 0).astype(np.uint16)
    files = {k: f"{out}/{name}_{k}.png" for k in ("left", "right", "gt", "opencv")}
    cv2.imwrite(files["left"], l)
    cv2.imwrite(files["right"], r)
    cv2.imwrite(files["gt"], np.round(g * 256).astype(np.uint16))
    cv2.imwrite(files["opencv"], kitti)
    res[name] = dict(files, num_disparities=nd, width=l.shape[1], height=l.shape[0])
print(json.dumps(res))
"#;

struct Score {
    bad2: f64,
    valid: f64,
    /// Median |d - GT| over the pixels where both have a value.
    median_err: f64,
}

fn score(map: &Disparity, gt: &Disparity) -> Score {
    assert_eq!((map.width(), map.height()), (gt.width(), gt.height()));
    let mut errs = Vec::new();
    for y in 0..gt.height() {
        for x in 0..gt.width() {
            if let (Some(d), Some(g)) = (map.get(x, y), gt.get(x, y)) {
                errs.push((d - g).abs());
            }
        }
    }
    let bad = errs.iter().filter(|&&e| e > 2.0).count();
    errs.sort_by(f32::total_cmp);
    Score {
        bad2: bad as f64 / errs.len() as f64,
        valid: map.valid_fraction(),
        median_err: errs[errs.len() / 2] as f64,
    }
}

fn open(files: &serde_json::Value, key: &str) -> PathBuf {
    PathBuf::from(files[key].as_str().unwrap())
}

#[test]
fn sgbm_matches_or_beats_opencv_on_aloe_at_full_and_half_size() {
    let dir = std::env::temp_dir().join(format!("sgbm-aloe-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    assert!(
        Path::new(SAMPLES).join("aloeL.jpg").exists(),
        "install opencv-doc (scripts/deps.d/calib.sh)"
    );
    let cv = calib_common::run_python(&["-", dir.to_str().unwrap(), SAMPLES], OPENCV);
    for size in ["full", "half"] {
        let files = &cv[size];
        let nd = files["num_disparities"].as_u64().unwrap() as usize;
        let left = Planes::open(&open(files, "left")).unwrap();
        let right = Planes::open(&open(files, "right")).unwrap();
        assert_eq!(left.channels(), 3);
        assert_eq!(left.width() as u64, files["width"].as_u64().unwrap());
        let gt = Disparity::read_png(&open(files, "gt")).unwrap();
        let theirs = Disparity::read_png(&open(files, "opencv")).unwrap();

        let params = Sgbm::new(nd, 5, 3);
        assert_eq!((params.p1, params.p2), (8 * 3 * 25, 32 * 3 * 25));
        assert_eq!(params.uniqueness_ratio, 10);
        assert_eq!((params.speckle_window_size, params.speckle_range), (100, 2));
        assert_eq!(params.disp12_max_diff, Some(1));
        let ours = params.compute(&left, &right).unwrap();

        let (o, t) = (score(&ours, &gt), score(&theirs, &gt));
        println!(
            "aloe {size} {}x{} D={nd}: bad-2.0 ours {:.4} OpenCV {:.4}; valid ours {:.4} OpenCV {:.4}; \
             median |err| ours {:.3} OpenCV {:.3} px",
            left.width(),
            left.height(),
            o.bad2,
            t.bad2,
            o.valid,
            t.valid,
            o.median_err,
            t.median_err
        );
        // The GT is in pixels at this size: OpenCV's own map agrees with it to well under a pixel.
        assert!(
            t.median_err < 0.5,
            "GT scale: OpenCV median error {}",
            t.median_err
        );
        assert!(
            o.bad2 <= t.bad2,
            "{size}: bad-2.0 ours {} > OpenCV {}",
            o.bad2,
            t.bad2
        );
        assert!(
            o.valid >= t.valid,
            "{size}: valid ours {} < OpenCV {}",
            o.valid,
            t.valid
        );
    }
}
