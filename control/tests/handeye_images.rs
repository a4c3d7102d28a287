//! `harvester calibrate handeye --images` end to end: an eye-in-hand ZED 2 (left camera, its real lens
//! distortion) on a known hand-eye transform looks at a 9x6 chessboard of 25 mm squares from ten
//! arm poses (the board tilted 20-40 degrees and rolled up to 90 degrees in the image, 0.4-0.55 m
//! away), rendered by the ray-casting renderer with sensor noise; the robot poses written for it carry
//! the robot noise (0.05 mm and 0.005 degrees an axis); an eleventh image misses the board.
//! The binary reads the PNGs, the robot poses and the calibration file, reports the image without a
//! board and skips it, and recovers the transform within 1.5 mm and 0.3 degrees.

mod common;

use common::{harvester, isometry_from_json, pose_cells};
use drivers::camera::StereoCalibration;
use drivers::camera::files::{self, Format};
use firmware_stub::render::{RenderOptions, StereoRenderer};
use firmware_stub::world::{Chessboard, World};
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;
use std::path::{Path, PathBuf};

const BOARD: Chessboard = Chessboard {
    cols: 9,
    rows: 6,
    square: 0.025,
    margin: 0.025,
};

/// Board poses in the camera frame: tilts about x, y and the normal (degrees), then the board
/// centre (metres).
const VIEWS: [[f64; 6]; 10] = [
    [30.0, 0.0, 0.0, 0.0, 0.02, 0.45],
    [0.0, 35.0, 20.0, 0.02, 0.0, 0.5],
    [-25.0, 20.0, -60.0, -0.02, 0.01, 0.42],
    [20.0, -30.0, 90.0, 0.01, -0.02, 0.48],
    [-35.0, -10.0, 45.0, 0.0, 0.0, 0.55],
    [10.0, 38.0, -30.0, 0.03, 0.02, 0.47],
    [-20.0, -30.0, -90.0, -0.01, 0.0, 0.44],
    [38.0, 15.0, 10.0, 0.0, -0.03, 0.52],
    [0.0, -25.0, 70.0, -0.03, 0.0, 0.4],
    [28.0, 28.0, -45.0, 0.02, 0.02, 0.5],
];

/// The image without the board comes fifth in name order.
const NO_BOARD_AT: usize = 4;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("harvester-handeye-images-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// The board's own frame in the camera frame, centred on the view's point.
fn board_in_camera(v: &[f64; 6]) -> Isometry3<f64> {
    let [rx, ry, rz, x, y, z] = *v;
    let rot = Rotation3::from_euler_angles(rx.to_radians(), ry.to_radians(), rz.to_radians());
    let half = Vector3::new(
        (BOARD.cols - 1) as f64 * BOARD.square / 2.0,
        (BOARD.rows - 1) as f64 * BOARD.square / 2.0,
        0.0,
    );
    Isometry3::from_parts(
        Translation3::from(Vector3::new(x, y, z) - rot * half),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// Every corner of the board's rectangle lands inside the image, 8 px in from the edges.
fn in_view(cam: &drivers::camera::Intrinsics, board_in_cam: &Isometry3<f64>) -> bool {
    let lo = -BOARD.square - BOARD.margin;
    let (x1, y1) = (
        BOARD.cols as f64 * BOARD.square + BOARD.margin,
        BOARD.rows as f64 * BOARD.square + BOARD.margin,
    );
    [(lo, lo), (x1, lo), (lo, y1), (x1, y1)]
        .iter()
        .all(|&(x, y)| {
            cam.project(&(board_in_cam * Point3::new(x, y, 0.0)))
                .is_some_and(|p| {
                    p.x > 8.0
                        && p.y > 8.0
                        && p.x < cam.width as f64 - 9.0
                        && p.y < cam.height as f64 - 9.0
                })
        })
}

fn poses_csv(path: &Path, poses: &[Isometry3<f64>]) {
    let mut cols = vec!["image".to_string()];
    for i in 0..3 {
        for j in 0..3 {
            cols.push(format!("g2b_r{i}{j}"));
        }
    }
    cols.extend(["g2b_tx", "g2b_ty", "g2b_tz"].map(String::from));
    let mut text = cols.join(",") + "\n";
    for (k, p) in poses.iter().enumerate() {
        text += &format!("img_{k:02}.png,{}\n", pose_cells(p).join(","));
    }
    std::fs::write(path, text).unwrap();
}

/// A standard normal sample (Box-Muller).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The controller's reading of a gripper pose: 0.05 mm and 0.005 degrees of noise an axis.
fn robot_reading(truth: &Isometry3<f64>, rng: &mut ChaCha8Rng) -> Isometry3<f64> {
    let mut v = || Vector3::new(normal(rng), normal(rng), normal(rng));
    let dt = v() * 0.05e-3;
    let dr = v() * 0.005f64.to_radians();
    Isometry3::new(dt, dr) * truth
}

/// Renders the stations: images, robot poses and calibration file in one folder. Returns the true
/// camera -> gripper transform.
fn render_stations(dir: &Path) -> Isometry3<f64> {
    let rig = StereoCalibration::zed2_hd();
    let renderer = StereoRenderer::new(
        rig.clone(),
        RenderOptions {
            supersample: 3,
            noise_sigma: 1.5,
            seed: 11,
        },
    );
    let x = Isometry3::from_parts(
        Translation3::new(0.035, -0.07, 0.045),
        UnitQuaternion::from_euler_angles(
            4f64.to_radians(),
            -6f64.to_radians(),
            91f64.to_radians(),
        ),
    );
    let board_in_base = Isometry3::new(Vector3::new(0.7, 0.15, 0.2), Vector3::new(1.2, 0.3, -0.4));
    let world = World::chessboard(&BOARD, &board_in_base);
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    let mut views: Vec<Isometry3<f64>> = VIEWS.iter().map(board_in_camera).collect();
    // The board behind the camera: an image of the sky only.
    views.insert(
        NO_BOARD_AT,
        board_in_camera(&[0.0, 0.0, 0.0, 0.0, 0.0, -0.5]),
    );
    let mut grippers = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for (k, view) in views.iter().enumerate() {
        assert!(
            k == NO_BOARD_AT || in_view(&rig.left, view),
            "view {k}: the board leaves the image"
        );
        let camera_in_base = board_in_base * view.inverse();
        grippers.push(robot_reading(&(camera_in_base * x.inverse()), &mut rng));
        let frame = renderer.render(&world, &camera_in_base, k as u64);
        frame
            .left
            .save(images.join(format!("img_{k:02}.png")))
            .unwrap();
    }
    poses_csv(&dir.join("poses.csv"), &grippers);
    files::save(&dir.join("zed2.toml"), &rig, Format::Toml).unwrap();
    x
}

fn run_json(dir: &Path, method: &str, extra: &[&str]) -> Value {
    let s = |p: PathBuf| p.to_string_lossy().into_owned();
    let (images, poses, calib) = (
        s(dir.join("images")),
        s(dir.join("poses.csv")),
        s(dir.join("zed2.toml")),
    );
    let mut args = vec![
        "calibrate",
        "handeye",
        "--images",
        &images,
        "--poses",
        &poses,
        "--calib",
        &calib,
        "--board",
        "9x6",
        "--square",
        "25",
        "--method",
        method,
        "--json",
    ];
    args.extend(extra);
    let out = harvester(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The X error of a result against the truth: millimetres and degrees.
fn error(j: &Value, truth: &Isometry3<f64>) -> (f64, f64) {
    let x = isometry_from_json(&j["X"]);
    (
        (x.translation.vector - truth.translation.vector).norm() * 1e3,
        x.rotation.angle_to(&truth.rotation).to_degrees(),
    )
}

#[test]
fn recovers_the_hand_eye_transform_from_rendered_board_images() {
    let dir = tmp("rig");
    let truth = render_stations(&dir);
    let j = run_json(&dir, "nls", &[]);
    assert_eq!(j["skipped_images"], serde_json::json!(["img_04.png"]));
    let skipped = &j["images"][NO_BOARD_AT];
    assert!(
        skipped["skipped"]
            .as_str()
            .is_some_and(|s| s.contains("board not found")),
        "{skipped}"
    );
    assert_eq!(j["stations"], 10);
    assert_eq!(j["refined_on_pixels"], true);
    let per: Vec<&Value> = j["per_station"].as_array().unwrap().iter().collect();
    let rms: Vec<f64> = per.iter().map(|s| s["rms_px"].as_f64().unwrap()).collect();
    let pnp: Vec<f64> = j["images"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|i| i["pnp_rms_px"].as_f64())
        .collect();
    println!("board pose RMS per image, px: {pnp:.3?}");
    println!("hand-eye reprojection RMS per station, px: {rms:.3?}");
    assert!(rms.iter().all(|r| *r < 1.0), "{rms:?}");
    assert_eq!(per[4]["image"], "img_05.png");
    let (mm, deg) = error(&j, &truth);
    println!(
        "nls (refined on pixels): X off by {mm:.3} mm and {deg:.4} deg; rejected {}; 95 % point error {} mm",
        j["rejected_stations"], j["point_error_95_mm"]
    );
    for method in ["tsai", "park"] {
        let c = run_json(&dir, method, &[]);
        let (mm, deg) = error(&c, &truth);
        println!("{method}: X off by {mm:.3} mm and {deg:.4} deg");
    }
    assert!(mm < 1.5 && deg < 0.3, "X off by {mm} mm, {deg} deg");
    // A strict limit on the board pose's fit skips the worst-fitting image too, by name and reason.
    let strict = run_json(&dir, "nls", &["--max-pnp-rms", "0.1"]);
    assert_eq!(
        strict["skipped_images"],
        serde_json::json!(["img_00.png", "img_04.png"])
    );
    assert!(
        strict["images"][0]["skipped"]
            .as_str()
            .is_some_and(|s| s.contains("reprojects at 0.128 px RMS")),
        "{}",
        strict["images"][0]
    );
    assert_eq!(strict["stations"], 9);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn stations_and_images_exclude_each_other_and_images_need_their_files() {
    let both = harvester(&[
        "calibrate",
        "handeye",
        "--stations",
        "st.csv",
        "--images",
        "dir",
        "--poses",
        "p.csv",
        "--calib",
        "c.toml",
        "--board",
        "9x6",
        "--square",
        "25",
    ]);
    assert!(!both.status.success());
    assert!(
        String::from_utf8_lossy(&both.stderr).contains("cannot be used with"),
        "{}",
        String::from_utf8_lossy(&both.stderr)
    );
    let partial = harvester(&["calibrate", "handeye", "--images", "dir", "--board", "9x6"]);
    assert!(!partial.status.success());
    let e = String::from_utf8_lossy(&partial.stderr);
    assert!(e.contains("missing: --poses, --calib, --square"), "{e}");
    let stray = harvester(&[
        "calibrate",
        "handeye",
        "--stations",
        "st.csv",
        "--square",
        "25",
    ]);
    assert!(!stray.status.success());
    let e = String::from_utf8_lossy(&stray.stderr);
    assert!(e.contains("--square go with --images"), "{e}");
    let neither = harvester(&["calibrate", "handeye"]);
    assert!(!neither.status.success());
}

#[test]
fn a_pose_file_that_does_not_match_the_images_is_refused() {
    let dir = tmp("mismatch");
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    for k in 0..3 {
        image::GrayImage::new(8, 8)
            .save(images.join(format!("img_{k}.png")))
            .unwrap();
    }
    poses_csv(&dir.join("poses.csv"), &[Isometry3::identity(); 2]);
    files::save(
        &dir.join("zed2.toml"),
        &StereoCalibration::zed2_hd(),
        Format::Toml,
    )
    .unwrap();
    let s = |p: PathBuf| p.to_string_lossy().into_owned();
    let out = harvester(&[
        "calibrate",
        "handeye",
        "--images",
        &s(images),
        "--poses",
        &s(dir.join("poses.csv")),
        "--calib",
        &s(dir.join("zed2.toml")),
        "--board",
        "9x6",
        "--square",
        "25",
    ]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("3 images") && e.contains("2 pose rows"), "{e}");
}
