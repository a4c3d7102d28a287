//! Calibration recovers a known rig: the virtual row's ZED 2 (`StereoCalibration::zed2_hd`, with its
//! lens distortion and relative rotation) images a virtual 11x8 chessboard (33 mm squares, white
//! margin; `firmware_stub::world::Chessboard`) in 15 poses through the ray-casting renderer
//! (supersampled, with sensor noise); our detection and stereo calibration give back both cameras'
//! focal lengths within 0.2 % and principal points within 0.2 px, and the baseline within 0.2 %.

mod common;

use drivers::camera::{Intrinsics, StereoCalibration};
use firmware_stub::render::{RenderOptions, StereoRenderer};
use firmware_stub::world::{Chessboard, World};
use image::DynamicImage;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use perception::calib::chessboard::{self, Board};
use perception::calib::{board_points, stereo};

const BOARD: Chessboard = Chessboard {
    cols: 11,
    rows: 8,
    square: 0.033,
    margin: 0.03,
};

/// Board poses in the left camera frame: tilts about x, y and the normal (degrees), then the board
/// centre (metres): twelve tilted by 38 degrees about axes 30 degrees apart, as close as they fit
/// in view of both cameras (the strong perspective pins down the principal point), then three
/// milder ones.
const POSES: [[f64; 6]; 15] = [
    [38.0, 0.0, 0.0, 0.12, 0.17, 0.5],
    [33.0, 19.0, 8.0, -0.11, 0.07, 0.5],
    [19.0, 33.0, -8.0, -0.21, 0.05, 0.5],
    [0.0, 38.0, 0.0, 0.1, 0.0, 0.54],
    [-19.0, 33.0, 8.0, -0.21, -0.06, 0.5],
    [-33.0, 19.0, -8.0, -0.11, -0.07, 0.5],
    [-38.0, 0.0, 0.0, 0.0, -0.17, 0.5],
    [-33.0, -19.0, 8.0, 0.24, -0.07, 0.5],
    [-19.0, -33.0, -8.0, 0.34, -0.05, 0.5],
    [0.0, -38.0, 0.0, 0.0, 0.0, 0.54],
    [19.0, -33.0, 8.0, 0.34, 0.06, 0.5],
    [33.0, -19.0, -8.0, 0.24, 0.07, 0.5],
    [25.0, 0.0, 0.0, 0.0, 0.0, 0.55],
    [0.0, 30.0, 0.0, 0.06, 0.0, 0.58],
    [-30.0, 20.0, -20.0, 0.05, -0.03, 0.6],
];

/// The board's own frame in the left camera frame, centred on `pose`'s point.
fn board_in_camera(pose: &[f64; 6]) -> Isometry3<f64> {
    let [rx, ry, rz, x, y, z] = *pose;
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

/// Every corner of the board's rectangle lands inside `cam`'s image, 8 px in from the edges.
fn in_view(cam: &Intrinsics, board_in_cam: &Isometry3<f64>) -> bool {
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

fn report(name: &str, truth: &Intrinsics, got: &Intrinsics) -> Vec<String> {
    let rel = |a: f64, b: f64| (a - b).abs() / b * 100.0;
    println!(
        "{name}: fx {:.3} ({:.4} %) fy {:.3} ({:.4} %) cx {:.3} ({:+.3} px) cy {:.3} ({:+.3} px)",
        got.fx,
        rel(got.fx, truth.fx),
        got.fy,
        rel(got.fy, truth.fy),
        got.cx,
        got.cx - truth.cx,
        got.cy,
        got.cy - truth.cy
    );
    let mut bad = Vec::new();
    for (what, a, b) in [("fx", got.fx, truth.fx), ("fy", got.fy, truth.fy)] {
        if rel(a, b) > 0.2 {
            bad.push(format!("{name} {what} {a} vs {b}"));
        }
    }
    for (what, a, b) in [("cx", got.cx, truth.cx), ("cy", got.cy, truth.cy)] {
        if (a - b).abs() > 0.2 {
            bad.push(format!("{name} {what} {a} vs {b}"));
        }
    }
    bad
}

#[test]
fn calibration_recovers_the_rendered_rig() {
    let rig = StereoCalibration::zed2_hd();
    let renderer = StereoRenderer::new(
        rig.clone(),
        RenderOptions {
            supersample: 4,
            noise_sigma: 1.5,
            seed: 5,
        },
    );
    let camera = common::camera_looking_forward(0.05, 0.0, 0.46);
    let right_from_left = Isometry3::from_parts(
        Translation3::from(rig.translation),
        UnitQuaternion::from_rotation_matrix(&rig.rotation),
    );
    let board = Board {
        cols: BOARD.cols,
        rows: BOARD.rows,
    };
    let (mut left, mut right, mut errors) = (Vec::new(), Vec::new(), Vec::new());
    for (k, pose) in POSES.iter().enumerate() {
        let in_cam = board_in_camera(pose);
        assert!(
            in_view(&rig.left, &in_cam) && in_view(&rig.right, &(right_from_left * in_cam)),
            "pose {k} {pose:?}: the board leaves the view"
        );
        let world = World::chessboard(&BOARD, &(camera * in_cam));
        let frame = renderer.render(&world, &camera, k as u64);
        let find = |img: image::RgbImage, side: &str| {
            chessboard::find_corners(&DynamicImage::ImageRgb8(img).to_luma8(), board)
                .unwrap_or_else(|e| panic!("pose {k} {side}: {e}"))
        };
        let (l, r) = (find(frame.left, "left"), find(frame.right, "right"));
        for (cam, pose, found) in [
            (&rig.left, in_cam, &l),
            (&rig.right, right_from_left * in_cam, &r),
        ] {
            for p in found {
                let nearest = board_points(board, BOARD.square)
                    .iter()
                    .filter_map(|q| cam.project(&(pose * q)))
                    .map(|q| q - p)
                    .min_by(|a, b| a.norm().total_cmp(&b.norm()))
                    .unwrap();
                errors.push(nearest);
            }
        }
        left.push(l);
        right.push(r);
    }
    let n = errors.len() as f64;
    let mean = errors.iter().sum::<nalgebra::Vector2<f64>>() / n;
    let rms = (errors.iter().map(|e| e.norm_squared()).sum::<f64>() / n).sqrt();
    println!("corner error against the true projections: RMS {rms:.4} px, mean {mean:?}");
    let size = (rig.left.width, rig.left.height);
    let points = board_points(board, BOARD.square * 1e3);
    let r = stereo::calibrate(&points, &left, &right, size, size).unwrap();
    println!(
        "stereo RMS {:.4} px (left alone {:.4}, right alone {:.4}) over {} poses",
        r.rms,
        r.left.rms,
        r.right.rms,
        POSES.len()
    );
    let mut bad = report("left", &rig.left, &r.left.intrinsics);
    bad.extend(report("right", &rig.right, &r.right.intrinsics));
    let baseline = r.translation.norm() * 1e-3;
    let e = (baseline - rig.baseline()).abs() / rig.baseline() * 100.0;
    println!(
        "baseline {:.3} mm ({e:.4} %), rotation off by {:.4} deg",
        baseline * 1e3,
        r.rotation.rotation_to(&rig.rotation).angle().to_degrees()
    );
    if e > 0.2 {
        bad.push(format!("baseline {baseline} vs {}", rig.baseline()));
    }
    assert!(bad.is_empty(), "{bad:#?}");
}
