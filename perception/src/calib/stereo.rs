//! Stereo calibration with the intrinsics fixed, as OpenCV's `stereoCalibrate` with
//! `CALIB_FIX_INTRINSIC`: each camera first ([`super::zhang`]), then Levenberg-Marquardt over the rig
//! `(R, T)` (left to right: `x_r = R x_l + T`) and every left board pose, started from the median of
//! the per-view `R_r R_l^T` and `t_r - R t_l`. The RMS is `stereoCalibrate`'s:
//! `sqrt(sum |e|^2 / (2 N))` over both images of all `N` corners; the epipolar error is the
//! `stereo_calib` sample's.

use super::zhang::{self, CameraCalibration, pose_to_vec, vec_to_pose};
use super::{CalibError, lm};
use drivers::camera::Intrinsics;
use nalgebra::{DVector, Isometry3, Point2, Point3, Rotation3, Vector3};

/// The calibrated rig.
#[derive(Clone, Debug)]
pub struct StereoResult {
    pub left: CameraCalibration,
    pub right: CameraCalibration,
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
    /// RMS over both images of every pair, pixels.
    pub rms: f64,
    pub per_view_rms: Vec<f64>,
    /// Mean epipolar error, pixels, as OpenCV's `stereo_calib` sample computes it: corners
    /// undistorted to pixels, then `|x_r . F x_l| + |x_l . F^T x_r|` with normalised lines, averaged
    /// over the corners.
    pub epipolar_px: f64,
}

/// See [`StereoResult::epipolar_px`].
fn epipolar_error(
    kl: &Intrinsics,
    kr: &Intrinsics,
    rot: &Rotation3<f64>,
    t: &Vector3<f64>,
    left: &[Vec<Point2<f64>>],
    right: &[Vec<Point2<f64>>],
) -> Option<f64> {
    let e = t.cross_matrix() * rot.matrix();
    let f = kr.matrix().try_inverse()?.transpose() * e * kl.matrix().try_inverse()?;
    let undistort = |k: &Intrinsics, p: &Point2<f64>| {
        let (x, y) = k
            .distortion
            .undistort((p.x - k.cx) / k.fx, (p.y - k.cy) / k.fy);
        Vector3::new(k.fx * x + k.cx, k.fy * y + k.cy, 1.0)
    };
    let dist = |line: Vector3<f64>, p: &Vector3<f64>| line.dot(p).abs() / line.xy().norm();
    let (mut sum, mut n) = (0.0, 0usize);
    for (lv, rv) in left.iter().zip(right) {
        for (pl, pr) in lv.iter().zip(rv) {
            let (ul, ur) = (undistort(kl, pl), undistort(kr, pr));
            sum += dist(f * ul, &ur) + dist(f.transpose() * ur, &ul);
            n += 1;
        }
    }
    (n > 0).then(|| sum / n as f64)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Calibrates the rig from the corners of the same board in both images of every pair.
pub fn calibrate(
    board: &[Point3<f64>],
    left: &[Vec<Point2<f64>>],
    right: &[Vec<Point2<f64>>],
    left_size: (u32, u32),
    right_size: (u32, u32),
) -> Result<StereoResult, CalibError> {
    if left.len() != right.len() {
        return Err(CalibError::Degenerate(format!(
            "{} left views but {} right views: they must pair up",
            left.len(),
            right.len()
        )));
    }
    let lc = zhang::calibrate(board, left, left_size.0, left_size.1)?;
    let rc = zhang::calibrate(board, right, right_size.0, right_size.1)?;
    let rel: Vec<Isometry3<f64>> = lc
        .poses
        .iter()
        .zip(&rc.poses)
        .map(|(l, r)| r * l.inverse())
        .collect();
    let mut x0: Vec<f64> = (0..6)
        .map(|k| median(rel.iter().map(|p| pose_to_vec(p)[k]).collect()))
        .collect();
    for p in &lc.poses {
        x0.extend(pose_to_vec(p).iter());
    }
    let (kl, kr) = (lc.intrinsics, rc.intrinsics);
    let residuals = |x: &DVector<f64>| {
        let rig = vec_to_pose(&x.as_slice()[..6]);
        let mut r = Vec::with_capacity(left.len() * board.len() * 4);
        for (v, (li, ri)) in left.iter().zip(right).enumerate() {
            let pl = vec_to_pose(&x.as_slice()[6 + 6 * v..12 + 6 * v]);
            let pr = rig * pl;
            for ((p, ql), qr) in board.iter().zip(li).zip(ri) {
                let el = zhang::project(&kl, &pl, p) - ql;
                let er = zhang::project(&kr, &pr, p) - qr;
                r.extend([el.x, el.y, er.x, er.y]);
            }
        }
        DVector::from_vec(r)
    };
    let sol = lm::minimize(residuals, DVector::from_vec(x0), 100);
    let res = residuals(&sol.x);
    let per = 4 * board.len();
    let per_view_rms: Vec<f64> = res
        .as_slice()
        .chunks(per)
        .map(|c| (c.iter().map(|v| v * v).sum::<f64>() / (per / 2) as f64).sqrt())
        .collect();
    let rig = vec_to_pose(&sol.x.as_slice()[..6]);
    if !sol.cost.is_finite() {
        return Err(CalibError::Degenerate(
            "the stereo optimisation diverged".into(),
        ));
    }
    let rotation = rig.rotation.to_rotation_matrix();
    let translation = rig.translation.vector;
    let epipolar_px = epipolar_error(&kl, &kr, &rotation, &translation, left, right)
        .ok_or_else(|| CalibError::Degenerate("singular camera matrix".into()))?;
    Ok(StereoResult {
        left: lc,
        right: rc,
        rotation,
        translation,
        rms: (sol.cost / (2 * left.len() * board.len()) as f64).sqrt(),
        per_view_rms,
        epipolar_px,
    })
}
