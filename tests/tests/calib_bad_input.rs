//! Bad calibration input gives a clear error naming the file and what is wrong, never a panic and
//! never a silently wrong result: images without a board, too few views, boards parallel to the image
//! (rendered by the virtual row), and calibration files cut at every point.

// Only the data helper is used here.
#[allow(dead_code)]
mod calib_common;
mod common;

use drivers::camera::StereoCalibration;
use drivers::camera::files::{self, Format, ZedResolution};
use firmware_stub::render::{RenderOptions, StereoRenderer};
use firmware_stub::world::{Chessboard, World};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use perception::Rectification;
use perception::calib::chessboard::Board;
use perception::calib::{CalibError, session};
use std::path::{Path, PathBuf};

const SAMPLES: &str = "/usr/share/doc/opencv-doc/examples/data";

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("harvester-calib-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn sample(name: &str) -> PathBuf {
    PathBuf::from(SAMPLES).join(name)
}

#[test]
fn images_without_a_board_are_named_in_the_error() {
    let left: Vec<PathBuf> = ["aloeL.jpg", "baboon.jpg", "fruits.jpg"].map(sample).into();
    let right: Vec<PathBuf> = ["aloeR.jpg", "home.jpg", "right01.jpg"].map(sample).into();
    let err =
        session::calibrate_stereo(&left, &right, Board { cols: 9, rows: 6 }, 25.0).unwrap_err();
    let text = err.to_string();
    println!("{text}");
    assert!(
        matches!(err, CalibError::TooFewViews { found: 0, .. }),
        "{text}"
    );
    for name in ["aloeL.jpg", "baboon.jpg", "fruits.jpg", "home.jpg"] {
        assert!(
            text.contains(name) && text.contains("chessboard not found"),
            "{name}: {text}"
        );
    }
    // right01.jpg has a board: its pair is left out for the left image only.
    assert!(
        !text.contains("right01.jpg: chessboard not found"),
        "{text}"
    );
    // An image that is not one is named too.
    let bad = scratch("not_an_image.png");
    std::fs::write(&bad, b"not a PNG").unwrap();
    let err = session::calibrate_stereo(
        &[bad.clone(), sample("left01.jpg"), sample("left02.jpg")],
        &[
            sample("right01.jpg"),
            sample("right02.jpg"),
            sample("right03.jpg"),
        ],
        Board { cols: 9, rows: 6 },
        25.0,
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("not_an_image.png") && err.contains("cannot read image"),
        "{err}"
    );
}

#[test]
fn too_few_views_and_unpaired_lists_are_errors() {
    let board = Board { cols: 9, rows: 6 };
    let (l, r) = (
        vec![sample("left01.jpg"), sample("left02.jpg")],
        vec![sample("right01.jpg"), sample("right02.jpg")],
    );
    let err = session::calibrate_stereo(&l, &r, board, 25.0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("2 usable views, at least 3 needed"), "{err}");
    let err = session::calibrate_stereo(&l, &r[..1], board, 25.0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("2 left images but 1 right images"), "{err}");
}

/// Boards rendered parallel to the image plane (turned only about the optical axis and moved about)
/// do not determine the focal length: calibration refuses, naming the images, instead of returning
/// one.
#[test]
fn boards_parallel_to_the_image_are_refused() {
    let rig = StereoCalibration::zed2_hd();
    let renderer = StereoRenderer::new(
        rig.clone(),
        RenderOptions {
            supersample: 2,
            noise_sigma: 1.0,
            seed: 3,
        },
    );
    let board = Chessboard {
        cols: 9,
        rows: 6,
        square: 0.03,
        margin: 0.02,
    };
    let camera = common::camera_looking_forward(0.05, 0.0, 0.46);
    let (mut left, mut right) = (Vec::new(), Vec::new());
    for (k, (turn, x, y, z)) in [
        (0.0f64, -0.12, -0.05, 0.5),
        (20.0, 0.0, 0.02, 0.55),
        (-15.0, -0.05, -0.02, 0.6),
        (90.0, -0.02, -0.1, 0.5),
    ]
    .into_iter()
    .enumerate()
    {
        let in_cam = Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_scaled_axis(Vector3::z() * turn.to_radians()),
        );
        let frame = renderer.render(&World::chessboard(&board, &(camera * in_cam)), &camera, 0);
        let (l, r) = (
            scratch(&format!("flat_left{k}.png")),
            scratch(&format!("flat_right{k}.png")),
        );
        frame.left.save(&l).unwrap();
        frame.right.save(&r).unwrap();
        left.push(l);
        right.push(r);
    }
    let err =
        session::calibrate_stereo(&left, &right, Board { cols: 9, rows: 6 }, 30.0).unwrap_err();
    let text = err.to_string();
    println!("{text}");
    assert!(matches!(err, CalibError::Degenerate(_)), "{text}");
    assert!(
        text.contains("parallel")
            && text.contains("flat_left0.png")
            && text.contains("flat_left3.png"),
        "{text}"
    );
}

/// Loads `path`, which holds `text` cut short: an error naming the file, or (when the cut only
/// dropped what this resolution does not use) exactly the full file's calibration.
fn check_cut(path: &Path, text: &str, full: &StereoCalibration, res: Option<ZedResolution>) {
    for cut in (0..text.len()).filter(|&c| text.is_char_boundary(c)) {
        std::fs::write(path, &text[..cut]).unwrap();
        match files::load(path, res) {
            Err(e) => {
                let e = e.to_string();
                let name = path.file_name().unwrap().to_str().unwrap();
                assert!(e.contains(name), "cut at {cut}: {e}");
            }
            Ok(cal) => assert!(
                cal.left == full.left
                    && cal.right == full.right
                    && cal.rotation == full.rotation
                    && cal.translation == full.translation,
                "{}: cut at byte {cut} of {} ({:?}) loads without error but differs",
                path.display(),
                text.len(),
                &text[cut.saturating_sub(20)..cut]
            ),
        }
    }
}

#[test]
fn calibration_files_cut_anywhere_are_errors_naming_the_file() {
    for (name, res) in [
        ("SN8452341.conf", ZedResolution::Hd),
        ("SN1267.conf", ZedResolution::Hd),
        ("SN8452341.conf", ZedResolution::Vga),
    ] {
        let text = std::fs::read_to_string(calib_common::data(name)).unwrap();
        let full = files::load(&calib_common::data(name), Some(res)).unwrap();
        check_cut(&scratch(&format!("cut_{name}")), &text, &full, Some(res));
    }
    let cal = files::load(
        &calib_common::data("SN8452341.conf"),
        Some(ZedResolution::Hd),
    )
    .unwrap();
    for (name, format) in [("cut.yml", Format::OpencvYaml), ("cut.toml", Format::Toml)] {
        let whole = scratch(&format!("whole_{name}"));
        files::save(&whole, &cal, format).unwrap();
        let text = std::fs::read_to_string(&whole).unwrap();
        let full = files::load(&whole, None).unwrap();
        check_cut(&scratch(name), &text, &full, None);
    }
    // ROS: the left file cut, its right sibling whole.
    let rect = Rectification::new(&cal);
    let written = files::ros::write_pair(
        &scratch("ros.yaml"),
        &cal,
        [rect.r1.matrix(), rect.r2.matrix()],
        [&rect.p1, &rect.p2],
    )
    .unwrap();
    let text = std::fs::read_to_string(&written[0]).unwrap();
    let full = files::load(&written[0], None).unwrap();
    let copy = scratch("cut_left.yaml");
    std::fs::copy(&written[1], scratch("cut_right.yaml")).unwrap();
    check_cut(&copy, &text, &full, None);
}

#[test]
fn a_conf_without_the_chosen_resolution_says_which_it_has() {
    let text = std::fs::read_to_string(calib_common::data("SN8452341.conf")).unwrap();
    let only_hd: String = text
        .split('[')
        .filter(|s| !s.starts_with("LEFT_CAM_2K") && !s.starts_with("RIGHT_CAM_2K"))
        .collect::<Vec<_>>()
        .join("[");
    let p = scratch("SN9_no_2k.conf");
    std::fs::write(&p, only_hd).unwrap();
    let e = files::load(&p, Some(ZedResolution::TwoK))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("SN9_no_2k.conf")
            && e.contains("no [LEFT_CAM_2K] section")
            && e.contains("FHD, HD, VGA"),
        "{e}"
    );
}
