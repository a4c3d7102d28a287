//! The workflow's own paths, which the end-to-end tests of `control/tests/handeye_*.rs` reach only
//! through the binary's text: which image became which station (and which robot pose row went with
//! it), why the others were skipped, and the refusals that name their input.

use super::images::{BoardImages, ImagesError, Skip, stations_from_images};
use super::*;
use drivers::camera::StereoCalibration;
use drivers::camera::files::{self, Format};
use firmware_stub::render::{RenderOptions, StereoRenderer};
use firmware_stub::world::{Chessboard, World};
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use perception::calib::chessboard::Board;
use perception::calib::pnp::ViewError;

const BOARD: Chessboard = Chessboard {
    cols: 9,
    rows: 6,
    square: 0.025,
    margin: 0.025,
};

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "harvester-handeye-session-{}-{name}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn iso(r: [f64; 3], t: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_euler_angles(r[0].to_radians(), r[1].to_radians(), r[2].to_radians()),
    )
}

/// A CSV of `g2b_*` (and, when given, `t2c_*`) columns, one row a pose.
fn poses_csv(path: &Path, rows: &[(Isometry3<f64>, Option<Isometry3<f64>>)]) {
    let cols = |p: &str| -> Vec<String> {
        let mut c: Vec<String> = (0..9).map(|k| format!("{p}_r{}{}", k / 3, k % 3)).collect();
        c.extend(["tx", "ty", "tz"].map(|a| format!("{p}_{a}")));
        c
    };
    let cells = |m: &Isometry3<f64>| -> Vec<String> {
        let r = m.rotation.to_rotation_matrix().into_inner();
        let mut v: Vec<String> = (0..9).map(|k| format!("{:e}", r[(k / 3, k % 3)])).collect();
        v.extend(m.translation.vector.iter().map(|x| format!("{x:e}")));
        v
    };
    let mut header = cols("g2b");
    if rows.iter().any(|(_, t)| t.is_some()) {
        header.extend(cols("t2c"));
    }
    let mut text = header.join(",") + "\n";
    for (g, t) in rows {
        let mut row = cells(g);
        if let Some(t) = t {
            row.extend(cells(t));
        }
        text += &(row.join(",") + "\n");
    }
    std::fs::write(path, text).unwrap();
}

/// What an image of the fixture shows.
#[derive(Clone, Copy)]
enum Shot {
    /// The board, seen from `[rx, ry, rz]` degrees at its centre `[x, y, z]` in the camera frame.
    Board([f64; 3], [f64; 3]),
    /// Grey only.
    Blank,
}

/// A folder `images` of the ZED 2's left views (`img_0.png` ...), a `poses.csv` of one robot pose
/// a row (row `k` translated by `k` cm, so that rows can be told apart), the calibration file
/// `zed2.toml`, and a text file among the images that must be ignored.
fn fixture(name: &str, shots: &[Shot]) -> (PathBuf, BoardImages) {
    let dir = tmp(name);
    let rig = StereoCalibration::zed2_hd();
    let renderer = StereoRenderer::new(
        rig.clone(),
        RenderOptions {
            supersample: 1,
            noise_sigma: 0.0,
            seed: 1,
        },
    );
    let world = World::chessboard(&BOARD, &Isometry3::identity());
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    std::fs::write(images.join("notes.txt"), "not an image").unwrap();
    let half = Vector3::new(0.1, 0.0625, 0.0);
    for (k, shot) in shots.iter().enumerate() {
        let file = images.join(format!("img_{k}.png"));
        match *shot {
            Shot::Board(r, t) => {
                let board_in_camera = iso(r, [0.0; 3]);
                let rot = board_in_camera.rotation;
                let board_in_camera = Isometry3::from_parts(
                    Translation3::from(Vector3::new(t[0], t[1], t[2]) - rot * half),
                    rot,
                );
                renderer
                    .render(&world, &board_in_camera.inverse(), k as u64)
                    .left
                    .save(file)
            }
            Shot::Blank => {
                image::GrayImage::from_pixel(rig.left.width, rig.left.height, image::Luma([128]))
                    .save(file)
            }
        }
        .unwrap();
    }
    let rows: Vec<_> = (0..shots.len())
        .map(|k| (iso([0.0; 3], [0.01 * k as f64, 0.0, 0.5]), None))
        .collect();
    poses_csv(&dir.join("poses.csv"), &rows);
    files::save(&dir.join("zed2.toml"), &rig, Format::Toml).unwrap();
    let input = BoardImages {
        dir: images,
        poses: dir.join("poses.csv"),
        calibration: dir.join("zed2.toml"),
        board: Board { cols: 9, rows: 6 },
        square_mm: 25.0,
        max_pnp_rms_px: 1.0,
    };
    (dir, input)
}

const FRONT: Shot = Shot::Board([25.0, 0.0, 0.0], [0.0, 0.02, 0.45]);
const SIDE: Shot = Shot::Board([0.0, 30.0, 20.0], [0.02, 0.0, 0.5]);

/// Of a board, a blank image and another board, the blank one is skipped by name with the reason
/// the board was not found, and its robot pose row goes with it: the second station has the third
/// row's pose. The text file in the folder is no image.
#[test]
fn a_skipped_image_takes_its_pose_row_with_it() {
    let (_dir, input) = fixture("skip", &[FRONT, Shot::Blank, SIDE]);
    let (stations, from) = stations_from_images(&input).unwrap();
    let names: Vec<&str> = from.images.iter().map(|i| i.name.as_str()).collect();
    assert_eq!(names, ["img_0.png", "img_1.png", "img_2.png"]);
    assert_eq!(stations.len(), 2);
    assert_eq!(from.corners.len(), 2);
    assert!(from.corners.iter().all(|c| c.len() == 54));
    assert_eq!(
        from.images.iter().map(|i| i.station).collect::<Vec<_>>(),
        [Some(0), None, Some(1)]
    );
    let blank = &from.images[1];
    assert!(
        matches!(blank.skipped, Some(Skip::View(ViewError::NotFound(_)))),
        "{blank:?}"
    );
    assert_eq!(blank.pnp_rms_px, None);
    for k in [0, 2] {
        let rms = from.images[k].pnp_rms_px.unwrap();
        assert!(rms < 0.5, "image {k}: board pose RMS {rms} px");
        assert!(from.images[k].skipped.is_none());
    }
    assert_eq!(stations[0].gripper_to_base.translation.vector.x, 0.0);
    assert_eq!(stations[1].gripper_to_base.translation.vector.x, 0.02);
    assert_eq!(from.image_of(1), Some("img_2.png"));
    assert_eq!(from.image_of(2), None);
    assert_eq!(from.skipped(), ["img_1.png"]);
    let noise = from.pixel_noise();
    assert!(noise > 0.0 && noise < 0.5, "{noise}");
}

/// A board pose that reprojects worse than the limit skips its image with its RMS, the largest
/// error and the limit, and makes no station.
#[test]
fn a_pose_over_the_rms_limit_is_skipped_with_its_figures() {
    let (_dir, mut input) = fixture("rms", &[FRONT]);
    input.max_pnp_rms_px = 1e-9;
    let (stations, from) = stations_from_images(&input).unwrap();
    assert!(stations.is_empty() && from.corners.is_empty());
    let i = &from.images[0];
    let rms = i.pnp_rms_px.unwrap();
    match i.skipped {
        Some(Skip::Reprojection {
            rms_px,
            max_px,
            limit_px,
        }) => {
            assert_eq!(rms_px, rms);
            assert!(max_px >= rms_px);
            assert_eq!(limit_px, 1e-9);
        }
        ref other => panic!("{other:?}"),
    }
    assert_eq!(i.station, None);
    assert_eq!(from.skipped(), ["img_0.png"]);
}

/// Images and pose rows that do not pair up, and an image of another size than the camera's, are
/// refused naming the files and the counts or sizes.
#[test]
fn images_that_do_not_fit_the_poses_or_the_camera_are_refused() {
    let (dir, input) = fixture("refused", &[Shot::Blank, Shot::Blank]);
    poses_csv(&dir.join("poses.csv"), &[(Isometry3::identity(), None)]);
    match stations_from_images(&input) {
        Err(ImagesError::Count { images, rows, .. }) => assert_eq!((images, rows), (2, 1)),
        other => panic!("{other:?}"),
    }
    poses_csv(
        &dir.join("poses.csv"),
        &[(Isometry3::identity(), None), (Isometry3::identity(), None)],
    );
    image::GrayImage::new(640, 480)
        .save(input.dir.join("img_1.png"))
        .unwrap();
    let e = stations_from_images(&input).unwrap_err();
    assert!(
        matches!(
            e,
            ImagesError::Size {
                width: 640,
                height: 480,
                camera_width: 1280,
                camera_height: 720,
                ..
            }
        ),
        "{e:?}"
    );
    assert!(e.to_string().contains("img_1.png: 640x480 pixels"), "{e}");
}

fn settings(method: Method, tolerance_mm: f64) -> Settings {
    Settings {
        mode: Mode::EyeInHand,
        method,
        robot_noise: RobotNoise {
            translation_mm: 0.05,
            rotation_deg: 0.005,
        },
        tolerance_mm,
    }
}

/// Images in which no board was found leave no station: the solve is refused naming the folder,
/// after every image has been read and reported as skipped.
#[test]
fn no_board_in_any_image_is_refused_naming_the_folder() {
    let (_dir, input) = fixture("none", &[Shot::Blank; 3]);
    let obs = Observations::read(&Input::Images(input.clone())).unwrap();
    assert!(obs.stations.is_empty());
    assert_eq!(obs.source, input.dir);
    assert_eq!(obs.images.as_ref().unwrap().skipped().len(), 3);
    let e = calibrate(&obs, &settings(Method::Nls, 1.0)).unwrap_err();
    assert!(
        matches!(&e, SessionError::Solve { input: i, .. } if *i == input.dir),
        "{e:?}"
    );
    assert!(
        e.to_string()
            .starts_with(&format!("{}: ", input.dir.display())),
        "{e}"
    );
}

/// Consistent eye-in-hand stations (camera -> flange `x`, the board fixed in the base frame), their
/// camera poses off by up to 0.2 mm.
fn stations(gripper_rotations: &[[f64; 3]]) -> Vec<(Isometry3<f64>, Option<Isometry3<f64>>)> {
    let x = iso([3.0, -5.0, 88.0], [0.03, -0.06, 0.05]);
    let w = iso([170.0, 5.0, 30.0], [0.7, 0.1, 0.05]);
    gripper_rotations
        .iter()
        .enumerate()
        .map(|(k, r)| {
            let g = iso(*r, [0.5 + 0.02 * k as f64, 0.1, 0.4]);
            let k = k as f64;
            let wobble = Translation3::new(2e-4 * k.sin(), 2e-4 * (1.7 * k).cos(), 0.0);
            (g, Some(wobble * ((g * x).inverse() * w)))
        })
        .collect()
}

/// Rotations all about one axis leave the hand-eye translation undetermined: refused naming the
/// stations file.
#[test]
fn parallel_rotation_axes_are_refused_naming_the_file() {
    let path = tmp("parallel").join("stations.csv");
    let rows: Vec<[f64; 3]> = (0..5).map(|k| [0.0, 0.0, 20.0 * k as f64]).collect();
    poses_csv(&path, &stations(&rows));
    let obs = Observations::read(&Input::Stations(path.clone())).unwrap();
    assert_eq!(obs.stations.len(), 5);
    let e = calibrate(&obs, &settings(Method::Nls, 1.0)).unwrap_err();
    assert!(
        matches!(&e, SessionError::Solve { input, error: handeye::Error::Degenerate(_) } if *input == path),
        "{e:?}"
    );
    assert!(e.to_string().starts_with(&format!("{}: ", path.display())));
}

/// `nls` from a stations file has a 95 % point error, and go says whether it is within the
/// tolerance; a classic method has neither; without images there are no pixel figures.
#[test]
fn go_is_the_point_error_against_the_tolerance() {
    let path = tmp("go").join("stations.csv");
    let rows = [
        [0.0, 0.0, 0.0],
        [30.0, 0.0, 10.0],
        [0.0, 35.0, -20.0],
        [-25.0, 20.0, 40.0],
        [20.0, -30.0, -45.0],
        [-15.0, -25.0, 60.0],
    ];
    poses_csv(&path, &stations(&rows));
    let obs = Observations::read(&Input::Stations(path)).unwrap();
    let nls = calibrate(&obs, &settings(Method::Nls, 1.0)).unwrap();
    let e95 = nls.point_error_95_mm.unwrap();
    assert!(e95 > 0.0 && e95 < 5.0, "{e95} mm");
    assert_eq!(nls.rms_px, None);
    assert!(!nls.refined_on_pixels);
    for (tolerance, go) in [(2.0 * e95, true), (0.5 * e95, false)] {
        let s = calibrate(&obs, &settings(Method::Nls, tolerance)).unwrap();
        assert_eq!(s.go, Some(go), "{e95} mm against {tolerance} mm");
    }
    let tsai = calibrate(&obs, &settings(Method::Tsai, 1.0)).unwrap();
    assert_eq!((tsai.point_error_95_mm, tsai.go), (None, None));
}
