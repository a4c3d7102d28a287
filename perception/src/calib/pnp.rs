//! The pose of a planar board from one image (perspective-n-point), for hand-eye calibration: each
//! station's target -> camera pose from the detected corners and a calibrated camera.
//!
//! The start is the plane-to-image homography of the undistorted, normalised corners
//! ([`super::homography`], Hartley's normalised DLT): with `K = I` it is `[r1 r2 t]` up to scale
//! (Zhang 2000, section 3.1), and the rotation is the nearest one to `[r1 r2 r1 x r2]` (orthogonal
//! Procrustes). Levenberg-Marquardt ([`super::lm`]) then minimises the reprojection error in pixels
//! through the full lens model, as OpenCV's `solvePnP` with `SOLVEPNP_ITERATIVE` does for a planar
//! target. The RMS it reports is what the caller uses to refuse a bad detection.

use super::chessboard::{self, Board};
use super::{homography, lm, zhang};
use drivers::camera::Intrinsics;
use nalgebra::{
    DVector, Isometry3, Matrix3, Point2, Point3, Rotation3, Translation3, UnitQuaternion,
};

/// A board pose and how well it explains the corners.
#[derive(Clone, Debug)]
pub struct BoardPose {
    /// Board -> camera.
    pub pose: Isometry3<f64>,
    /// RMS reprojection error over the corners, pixels.
    pub rms: f64,
    /// Largest reprojection error of one corner, pixels.
    pub max: f64,
}

/// Why no pose could be computed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PnpError {
    #[error("{have} corner correspondences, at least 4 needed")]
    TooFewPoints { have: usize },
    #[error("{board} board points but {image} image points")]
    Mismatched { board: usize, image: usize },
    #[error("board point {index} has z = {z}: only planar boards (z = 0) are supported")]
    NotPlanar { index: usize, z: f64 },
    #[error("{0}")]
    Degenerate(String),
}

/// The smaller principal standard deviation of a point set: zero when the points are collinear or
/// coincide, which leaves the homography undetermined.
fn thinness(p: &[Point2<f64>]) -> f64 {
    let n = p.len() as f64;
    let m = p
        .iter()
        .fold(nalgebra::Vector2::zeros(), |a, q| a + q.coords)
        / n;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for q in p {
        let d = q.coords - m;
        sxx += d.x * d.x / n;
        sxy += d.x * d.y / n;
        syy += d.y * d.y / n;
    }
    let half = 0.5 * (sxx + syy);
    let disc = (0.25 * (sxx - syy).powi(2) + sxy * sxy).sqrt();
    (half - disc).max(0.0).sqrt()
}

/// `[r1 r2 t]` from the homography of normalised coordinates, the board in front of the camera.
fn pose_from_homography(h: &Matrix3<f64>) -> Option<Isometry3<f64>> {
    let (h1, h2, h3) = (h.column(0), h.column(1), h.column(2));
    let mut s = 2.0 / (h1.norm() + h2.norm());
    if !s.is_finite() {
        return None;
    }
    if h3.z * s < 0.0 {
        s = -s;
    }
    let (r1, r2) = (h1 * s, h2 * s);
    let m = Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]);
    let svd = m.svd(true, true);
    let mut r = svd.u? * svd.v_t?;
    if r.determinant() < 0.0 {
        r = -r;
    }
    Some(Isometry3::from_parts(
        Translation3::from(h3 * s),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
    ))
}

/// The board -> camera pose from the image `image[i]` of each board point `board[i]` (on the board's
/// `z = 0` plane, any length unit: the translation comes out in the same unit).
pub fn solve(
    camera: &Intrinsics,
    board: &[Point3<f64>],
    image: &[Point2<f64>],
) -> Result<BoardPose, PnpError> {
    if board.len() != image.len() {
        return Err(PnpError::Mismatched {
            board: board.len(),
            image: image.len(),
        });
    }
    if board.len() < 4 {
        return Err(PnpError::TooFewPoints { have: board.len() });
    }
    let extent = board
        .iter()
        .map(|p| p.coords.norm())
        .fold(0.0, f64::max)
        .max(f64::MIN_POSITIVE);
    if let Some((index, p)) = board
        .iter()
        .enumerate()
        .find(|(_, p)| !p.z.is_finite() || p.z.abs() > 1e-9 * extent)
    {
        return Err(PnpError::NotPlanar { index, z: p.z });
    }
    let plane: Vec<Point2<f64>> = board.iter().map(|p| Point2::new(p.x, p.y)).collect();
    let normalised: Vec<Point2<f64>> = image
        .iter()
        .map(|q| {
            let (x, y) = camera
                .distortion
                .undistort((q.x - camera.cx) / camera.fx, (q.y - camera.cy) / camera.fy);
            Point2::new(x, y)
        })
        .collect();
    if thinness(&plane) <= 1e-6 * extent || thinness(image) < 1e-3 {
        return Err(PnpError::Degenerate(
            "the board points or their images are collinear or coincide".to_string(),
        ));
    }
    let start = homography::fit(&plane, &normalised)
        .and_then(|h| pose_from_homography(&h))
        .ok_or_else(|| {
            PnpError::Degenerate("no homography from the board to the image".to_string())
        })?;
    let residuals = |x: &DVector<f64>| {
        let pose = zhang::vec_to_pose(x.as_slice());
        let mut r = Vec::with_capacity(2 * board.len());
        for (p, q) in board.iter().zip(image) {
            let e = zhang::project(camera, &pose, p) - q;
            r.extend([e.x, e.y]);
        }
        DVector::from_vec(r)
    };
    let x0 = DVector::from_column_slice(zhang::pose_to_vec(&start).as_slice());
    let sol = lm::minimize(residuals, x0, 50);
    let pose = zhang::vec_to_pose(sol.x.as_slice());
    if !sol.x.iter().all(|v| v.is_finite()) || board.iter().any(|p| (pose * p).z <= 0.0) {
        return Err(PnpError::Degenerate(
            "the pose puts the board behind the camera".to_string(),
        ));
    }
    let errors: Vec<f64> = board
        .iter()
        .zip(image)
        .map(|(p, q)| (zhang::project(camera, &pose, p) - q).norm())
        .collect();
    Ok(BoardPose {
        pose,
        rms: (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt(),
        max: errors.iter().copied().fold(0.0, f64::max),
    })
}

/// A board found in one image, with its pose: what one station of a hand-eye calibration sees.
#[derive(Clone, Debug)]
pub struct BoardView {
    /// The image corners, ordered as [`chessboard::find_corners`] orders them (row by row, as
    /// [`super::board_points`] lists the board's own).
    pub corners: Vec<Point2<f64>>,
    pub pose: BoardPose,
}

/// Why an image gave no board pose.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ViewError {
    #[error("board not found: {0}")]
    NotFound(chessboard::NotFound),
    #[error("no board pose: {0}")]
    NoPose(PnpError),
}

/// Finds `board` in `img` ([`chessboard::find_corners`]) and computes its board -> camera pose through
/// `camera` ([`solve`]) from `points`, the board's corners in its own frame ([`super::board_points`],
/// whose length unit the translation takes).
pub fn view(
    img: &image::GrayImage,
    board: Board,
    points: &[Point3<f64>],
    camera: &Intrinsics,
) -> Result<BoardView, ViewError> {
    let corners = chessboard::find_corners(img, board).map_err(ViewError::NotFound)?;
    let pose = solve(camera, points, &corners).map_err(ViewError::NoPose)?;
    Ok(BoardView { corners, pose })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::board_points;
    use drivers::camera::StereoCalibration;
    use nalgebra::Vector3;

    fn pose(r: [f64; 3], t: [f64; 3]) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_euler_angles(
                r[0].to_radians(),
                r[1].to_radians(),
                r[2].to_radians(),
            ),
        )
    }

    /// Noise-free corners of a 9x6 board of 25 mm squares through the ZED 2's distorted left lens, in
    /// tilts up to 40 degrees and rolls up to 90: the pose comes back to 1e-6.
    #[test]
    fn recovers_the_pose_of_a_synthetic_projection() {
        let cam = StereoCalibration::zed2_hd().left;
        let board = board_points(Board { cols: 9, rows: 6 }, 0.025);
        for (r, t) in [
            ([0.0, 0.0, 0.0], [-0.1, -0.06, 0.4]),
            ([35.0, 0.0, 10.0], [-0.1, -0.05, 0.45]),
            ([-20.0, 30.0, -90.0], [0.05, 0.1, 0.5]),
            ([40.0, -25.0, 60.0], [-0.05, -0.1, 0.6]),
            ([170.0, 10.0, 0.0], [-0.1, 0.07, 0.35]),
        ] {
            let truth = pose(r, t);
            let image: Vec<Point2<f64>> = board
                .iter()
                .map(|p| zhang::project(&cam, &truth, p))
                .collect();
            let got = solve(&cam, &board, &image).unwrap();
            let rot = got.pose.rotation.angle_to(&truth.rotation);
            let dt = (got.pose.translation.vector - truth.translation.vector).norm();
            assert!(
                rot < 1e-6 && dt < 1e-6,
                "{r:?} {t:?}: {rot:e} rad, {dt:e} m"
            );
            assert!(got.rms < 1e-6, "rms {}", got.rms);
        }
    }

    /// With 0.3 px of deterministic corner noise the RMS reports the noise and the pose stays within
    /// a millimetre and a tenth of a degree.
    #[test]
    fn noisy_corners_give_their_rms() {
        let cam = StereoCalibration::zed2_hd().left;
        let board = board_points(Board { cols: 9, rows: 6 }, 0.025);
        let truth = pose([25.0, -15.0, 30.0], [-0.08, -0.05, 0.5]);
        let image: Vec<Point2<f64>> = board
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let i = i as f64;
                zhang::project(&cam, &truth, p)
                    + 0.3 * nalgebra::Vector2::new((i * 12.9898).sin(), (i * 78.233).cos())
            })
            .collect();
        let got = solve(&cam, &board, &image).unwrap();
        assert!(got.rms > 0.1 && got.rms < 0.3, "rms {}", got.rms);
        let rot = got.pose.rotation.angle_to(&truth.rotation).to_degrees();
        let dt = (got.pose.translation.vector - truth.translation.vector).norm();
        assert!(rot < 0.1 && dt < 1e-3, "{rot} deg, {dt} m");
    }

    #[test]
    fn refuses_bad_input() {
        let cam = StereoCalibration::zed2_hd().left;
        let board = board_points(Board { cols: 3, rows: 2 }, 0.025);
        let image = vec![Point2::new(600.0, 300.0); 6];
        assert_eq!(
            solve(&cam, &board[..3], &image[..3]).unwrap_err(),
            PnpError::TooFewPoints { have: 3 }
        );
        assert!(matches!(
            solve(&cam, &board, &image[..5]),
            Err(PnpError::Mismatched { .. })
        ));
        let mut bent = board.clone();
        bent[4] += Vector3::new(0.0, 0.0, 0.01);
        assert!(matches!(
            solve(&cam, &bent, &image),
            Err(PnpError::NotPlanar { index: 4, .. })
        ));
        assert!(matches!(
            solve(&cam, &board, &image),
            Err(PnpError::Degenerate(_))
        ));
    }

    /// A 9x6 board of 25 mm squares (white margin) 0.5 m in front of a 640x480 pinhole camera, its
    /// plane facing the camera, drawn with 4x4 supersampling.
    fn facing_board(cam: &Intrinsics, square: f64) -> image::GrayImage {
        let (x0, y0, z) = (-4.0 * square, -2.5 * square, 0.5);
        image::GrayImage::from_fn(cam.width, cam.height, |u, v| {
            let mut white = 0u32;
            for k in 0..16 {
                let du = f64::from(u) + (f64::from(k % 4) + 0.5) / 4.0 - 0.5;
                let dv = f64::from(v) + (f64::from(k / 4) + 0.5) / 4.0 - 0.5;
                let bx = (du - cam.cx) / cam.fx * z - x0;
                let by = (dv - cam.cy) / cam.fy * z - y0;
                let (i, j) = ((bx / square).floor() as i64, (by / square).floor() as i64);
                let on_board = (-1..9).contains(&i) && (-1..6).contains(&j);
                if !on_board || (i + j).rem_euclid(2) == 1 {
                    white += 1;
                }
            }
            image::Luma([(30 + white * 200 / 16) as u8])
        })
    }

    /// The board of [`facing_board`] is found and placed (its centre, which the corner order cannot
    /// flip, within 0.1 mm of 0.5 m ahead); a blank image names the missing board; board points that do
    /// not match the corners name the missing pose.
    #[test]
    fn a_view_finds_the_board_and_its_pose_or_says_which_step_failed() {
        let cam = Intrinsics::from_matrix_and_coefficients(
            640,
            480,
            &[500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0],
            &[],
        );
        let board = Board { cols: 9, rows: 6 };
        let points = board_points(board, 0.025);
        let got = view(&facing_board(&cam, 0.025), board, &points, &cam).unwrap();
        assert_eq!(got.corners.len(), 54);
        let centre = got.pose.pose * Point3::new(0.1, 0.0625, 0.0);
        assert!(
            (centre - Point3::new(0.0, 0.0, 0.5)).norm() < 1e-4,
            "{centre}"
        );
        assert!(got.pose.rms < 0.1, "rms {}", got.pose.rms);

        let blank = image::GrayImage::from_pixel(640, 480, image::Luma([128]));
        let e = view(&blank, board, &points, &cam).unwrap_err();
        assert!(matches!(e, ViewError::NotFound(_)), "{e:?}");
        assert!(e.to_string().starts_with("board not found: "), "{e}");

        let e = view(&facing_board(&cam, 0.025), board, &points[..53], &cam).unwrap_err();
        assert_eq!(
            e,
            ViewError::NoPose(PnpError::Mismatched {
                board: 53,
                image: 54
            })
        );
        assert_eq!(
            e.to_string(),
            "no board pose: 53 board points but 54 image points"
        );
    }
}
