//! Rectification puts matched points on one row: on OpenCV's sample stereo set (opencv-doc, 13 pairs,
//! 9x6), calibrated by us, the chessboard is detected again on the rectified images (our maps and
//! remap) and the row difference of every matched corner has an RMS of at most 0.3 px. The same
//! figure from the corners detected on the original images and mapped through the rectification
//! (undistortion, R1/R2, the common P) is printed too; it is larger (0.32 px), since corners
//! refined on the distorted originals carry the calibration's residuals, worst on views 02 and 05.

use drivers::camera::{Intrinsics, StereoCalibration};
use image::DynamicImage;
use nalgebra::{Point2, Rotation3, Vector3};
use perception::Rectification;
use perception::calib::chessboard::{self, Board};
use perception::calib::session;
use std::path::PathBuf;

const SAMPLES: &str = "/usr/share/doc/opencv-doc/examples/data";
const BOARD: Board = Board { cols: 9, rows: 6 };
const VIEWS: [usize; 13] = [1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14];

fn samples(side: &str) -> Vec<PathBuf> {
    VIEWS
        .iter()
        .map(|i| PathBuf::from(SAMPLES).join(format!("{side}{i:02}.jpg")))
        .collect()
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt()
}

/// The rectified row of an original (distorted) pixel.
fn rectified_row(
    cam: &Intrinsics,
    r: &Rotation3<f64>,
    rect: &Rectification,
    p: &Point2<f64>,
) -> f64 {
    let (x, y) = cam
        .distortion
        .undistort((p.x - cam.cx) / cam.fx, (p.y - cam.cy) / cam.fy);
    let q = r * Vector3::new(x, y, 1.0);
    rect.f * q.y / q.z + rect.cy
}

#[test]
fn matched_corners_share_a_row_after_rectification() {
    let (left, right) = (samples("left"), samples("right"));
    let s = session::calibrate_stereo(&left, &right, BOARD, 25.0).unwrap();
    let r = &s.result;
    let cal = StereoCalibration {
        id: "opencv-doc samples".into(),
        left: r.left.intrinsics,
        right: r.right.intrinsics,
        rotation: r.rotation,
        translation: r.translation * 1e-3,
    };
    let rect = Rectification::with_alpha(&cal, None);

    let (mut on_images, mut mapped) = (Vec::new(), Vec::new());
    for (lp, rp) in left.iter().zip(&right) {
        let (li, ri) = (
            image::open(lp).unwrap().to_rgb8(),
            image::open(rp).unwrap().to_rgb8(),
        );
        let (lr, rr) = rect.rectify_pair(&li, &ri);
        let find = |img: image::RgbImage, path: &PathBuf| {
            chessboard::find_corners(&DynamicImage::ImageRgb8(img).to_luma8(), BOARD)
                .unwrap_or_else(|e| panic!("{} rectified: {e}", path.display()))
        };
        let (cl, cr) = (find(lr, lp), find(rr, rp));
        let view: Vec<f64> = cl.iter().zip(&cr).map(|(a, b)| a.y - b.y).collect();
        on_images.extend(&view);

        let (ol, or) = (
            chessboard::find_corners(&DynamicImage::ImageRgb8(li).to_luma8(), BOARD).unwrap(),
            chessboard::find_corners(&DynamicImage::ImageRgb8(ri).to_luma8(), BOARD).unwrap(),
        );
        let mapped_view: Vec<f64> = ol
            .iter()
            .zip(&or)
            .map(|(a, b)| {
                rectified_row(&cal.left, &rect.r1, &rect, a)
                    - rectified_row(&cal.right, &rect.r2, &rect, b)
            })
            .collect();
        println!(
            "{}: row RMS {:.4} px detected on the rectified pair, {:.4} px mapped",
            lp.display(),
            rms(&view),
            rms(&mapped_view)
        );
        mapped.extend(mapped_view);
    }
    assert_eq!(on_images.len(), 13 * 54);
    let (a, b) = (rms(&on_images), rms(&mapped));
    println!(
        "row error RMS over {} corners: {a:.4} px detected on the rectified images, {b:.4} px mapped \
         from the originals",
        on_images.len()
    );
    assert!(a <= 0.3, "rectified images: row RMS {a} px");
    // Mapped, the figure carries the calibration's own residuals (views 02 and 05, with per-view
    // reprojection errors of 1.1 and 0.5 px, reach 0.8 and 0.7 px), so it is only held to 0.4 px.
    assert!(b <= 0.4, "mapped corners: row RMS {b} px");
}
