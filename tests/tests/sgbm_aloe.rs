//! Our SGBM against OpenCV's StereoSGBM (3-way mode, its recommended settings) on Middlebury's aloe
//! pair with ground truth (Debian opencv-doc: aloeL.jpg, aloeR.jpg, aloeGT.png, GT in pixels,
//! 0 = unknown), at full size (1282x1110) with 224 and 256 disparities and half size with 112 and
//! 128, OpenCV run in the same test.
//!
//! The Python below decodes the JPEGs once, halves them (INTER_AREA, the GT by 2x2 blocks whose four
//! values are known, halved) and writes every input as PNG, so that both matchers see the same
//! pixels; it writes OpenCV's maps as 16-bit PNGs in KITTI's convention, and every figure is then
//! computed here the same way for both maps: bad-2.0 is the share of pixels where both the map and
//! the GT have a value and they differ by more than 2 px, valid the share of pixels with a value.
//!
//! Two tests: the whole image at the first range of each size, and every range on the columns every
//! disparity can reach (`x >= num_disparities`, where OpenCV has a value at all). A wider range gives
//! every pixel more wrong disparities to pick and more that the uniqueness and left-right checks
//! weigh it against, which is where a matcher's valid fraction slips first. Ours runs on a pool of
//! two threads: its map depends slightly on the strips, that is on the threads, whatever the machine.

// Only the Python helpers are used here.
#[allow(dead_code)]
mod calib_common;

use perception::sgbm::{Disparity, Planes, Sgbm};
use serde_json::Value;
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
        res.append(dict(files, size=size, opencv=opencv, num_disparities=nd,
                        width=l.shape[1], height=l.shape[0]))
print(json.dumps(res))
"#;

struct Score {
    bad2: f64,
    valid: f64,
    /// Median |d - GT| over the pixels where both have a value.
    median_err: f64,
}

/// The figures of `map` on the columns `x >= from`.
fn score(map: &Disparity, gt: &Disparity, from: usize) -> Score {
    assert_eq!((map.width(), map.height()), (gt.width(), gt.height()));
    let (mut errs, mut valid) = (Vec::new(), 0usize);
    for y in 0..gt.height() {
        for x in from..gt.width() {
            let Some(d) = map.get(x, y) else { continue };
            valid += 1;
            if let Some(g) = gt.get(x, y) {
                errs.push((d - g).abs());
            }
        }
    }
    let bad = errs.iter().filter(|&&e| e > 2.0).count();
    errs.sort_by(f32::total_cmp);
    Score {
        bad2: bad as f64 / errs.len() as f64,
        valid: valid as f64 / ((gt.width() - from) * gt.height()) as f64,
        median_err: errs[errs.len() / 2] as f64,
    }
}

fn open(files: &Value, key: &str) -> PathBuf {
    PathBuf::from(files[key].as_str().unwrap())
}

/// One case of the reference: the pair, the GT, OpenCV's map and ours, all at one size and range.
struct Case {
    size: String,
    nd: usize,
    width: usize,
    height: usize,
    gt: Disparity,
    theirs: Disparity,
    ours: Disparity,
}

/// Runs OpenCV's reference and ours on every case, in `dir`.
fn cases(dir: &Path) -> Vec<Case> {
    assert!(
        Path::new(SAMPLES).join("aloeL.jpg").exists(),
        "install opencv-doc (scripts/deps.d/calib.sh)"
    );
    std::fs::create_dir_all(dir).unwrap();
    let cv = calib_common::run_python(&["-", dir.to_str().unwrap(), SAMPLES], OPENCV);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let out = cv
        .as_array()
        .unwrap()
        .iter()
        .map(|files| {
            let nd = files["num_disparities"].as_u64().unwrap() as usize;
            let left = Planes::open(&open(files, "left")).unwrap();
            let right = Planes::open(&open(files, "right")).unwrap();
            assert_eq!(left.channels(), 3);
            assert_eq!(left.width() as u64, files["width"].as_u64().unwrap());
            let params = Sgbm::new(nd, 5, 3);
            assert_eq!((params.p1, params.p2), (8 * 3 * 25, 32 * 3 * 25));
            assert_eq!(params.uniqueness_ratio, 10);
            assert_eq!((params.speckle_window_size, params.speckle_range), (100, 2));
            assert_eq!(params.disp12_max_diff, Some(1));
            Case {
                size: files["size"].as_str().unwrap().to_string(),
                nd,
                width: left.width(),
                height: left.height(),
                gt: Disparity::read_png(&open(files, "gt")).unwrap(),
                theirs: Disparity::read_png(&open(files, "opencv")).unwrap(),
                ours: pool.install(|| params.compute(&left, &right)).unwrap(),
            }
        })
        .collect();
    std::fs::remove_dir_all(dir).ok();
    out
}

/// Ours against OpenCV's on the columns `x >= from(case)`: where ours is worse, one line each.
fn compare<'a>(
    cases: impl Iterator<Item = &'a Case>,
    from: impl Fn(&Case) -> usize,
) -> Vec<String> {
    let mut worse = Vec::new();
    for c in cases {
        let (o, t) = (
            score(&c.ours, &c.gt, from(c)),
            score(&c.theirs, &c.gt, from(c)),
        );
        println!(
            "aloe {} {}x{} D={}, x >= {}: bad-2.0 ours {:.4} OpenCV {:.4}; valid ours {:.4} OpenCV \
             {:.4}; median |err| ours {:.3} OpenCV {:.3} px",
            c.size,
            c.width,
            c.height,
            c.nd,
            from(c),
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
        if o.bad2 > t.bad2 || o.valid < t.valid {
            worse.push(format!(
                "{} D={}: bad-2.0 {:.4} (OpenCV {:.4}), valid {:.4} (OpenCV {:.4})",
                c.size, c.nd, o.bad2, t.bad2, o.valid, t.valid
            ));
        }
    }
    worse
}

#[test]
fn sgbm_matches_or_beats_opencv_on_aloe_at_every_size_and_range() {
    let cases = cases(&std::env::temp_dir().join(format!("sgbm-aloe-{}", std::process::id())));
    assert_eq!(cases.len(), 4);
    // The whole image at the first range of each size, then every range on the columns every
    // disparity can reach.
    let mut worse = compare(cases.iter().filter(|c| c.nd == 224 || c.nd == 112), |_| 0);
    worse.extend(compare(cases.iter(), |c| c.nd));
    assert!(worse.is_empty(), "worse than OpenCV: {worse:#?}");
}
