//! Single-camera calibration after Zhang (2000), "A flexible new technique for camera calibration",
//! IEEE TPAMI 22(11): a homography a view ([`super::homography`]), the closed-form intrinsics from the
//! image of the absolute conic (section 3.1, zero skew), the board poses from `K^-1 H` (section 3.1),
//! then Levenberg-Marquardt ([`super::lm`]) over `fx fy cx cy k1 k2 p1 p2 k3` and every pose
//! (section 3.3), with OpenCV's 5-term distortion model. The overall RMS is `calibrateCamera`'s:
//! `sqrt(sum |e|^2 / N)` over all `N` corners.

use super::{CalibError, homography, lm};
use drivers::camera::{Distortion, Intrinsics};
use nalgebra::{
    DVector, Isometry3, Matrix3, Point2, Point3, Rotation3, Translation3, Vector3, Vector6,
};

/// One camera's calibration.
#[derive(Clone, Debug)]
pub struct CameraCalibration {
    pub intrinsics: Intrinsics,
    /// Board-to-camera pose of every view.
    pub poses: Vec<Isometry3<f64>>,
    /// RMS reprojection error of every view, pixels.
    pub per_view_rms: Vec<f64>,
    /// RMS reprojection error over all corners, pixels.
    pub rms: f64,
}

/// Projects a board point seen from `pose` (OpenCV's projectPoints, without the `z > 0` check so
/// the optimiser sees a smooth function).
pub fn project(k: &Intrinsics, pose: &Isometry3<f64>, p: &Point3<f64>) -> Point2<f64> {
    let c = pose * p;
    let (x, y) = k.distortion.distort(c.x / c.z, c.y / c.z);
    Point2::new(k.fx * x + k.cx, k.fy * y + k.cy)
}

/// A pose as `[rx, ry, rz, tx, ty, tz]` (Rodrigues vector, translation).
pub fn pose_to_vec(p: &Isometry3<f64>) -> Vector6<f64> {
    let r = p.rotation.scaled_axis();
    Vector6::new(
        r.x,
        r.y,
        r.z,
        p.translation.x,
        p.translation.y,
        p.translation.z,
    )
}

pub fn vec_to_pose(v: &[f64]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(v[3], v[4], v[5]),
        nalgebra::UnitQuaternion::from_scaled_axis(Vector3::new(v[0], v[1], v[2])),
    )
}

pub fn intrinsics_from(v: &[f64], width: u32, height: u32) -> Intrinsics {
    Intrinsics {
        width,
        height,
        fx: v[0],
        fy: v[1],
        cx: v[2],
        cy: v[3],
        distortion: Distortion {
            k1: v[4],
            k2: v[5],
            p1: v[6],
            p2: v[7],
            k3: v[8],
        },
    }
}

fn intrinsics_to(k: &Intrinsics) -> [f64; 9] {
    let d = k.distortion;
    [k.fx, k.fy, k.cx, k.cy, d.k1, d.k2, d.p1, d.p2, d.k3]
}

/// Zhang's closed form: `K` from the homographies (zero skew).
fn closed_form(hs: &[Matrix3<f64>]) -> Result<Matrix3<f64>, CalibError> {
    let v = |h: &Matrix3<f64>, i: usize, j: usize| {
        [
            h[(0, i)] * h[(0, j)],
            h[(0, i)] * h[(1, j)] + h[(1, i)] * h[(0, j)],
            h[(1, i)] * h[(1, j)],
            h[(2, i)] * h[(0, j)] + h[(0, i)] * h[(2, j)],
            h[(2, i)] * h[(1, j)] + h[(1, i)] * h[(2, j)],
            h[(2, i)] * h[(2, j)],
        ]
    };
    let mut vtv = nalgebra::Matrix6::<f64>::zeros();
    for h in hs {
        // Scale each homography to unit norm so that every view weighs the same.
        let h = h / h.norm();
        let a = v(&h, 0, 1);
        let (b, c) = (v(&h, 0, 0), v(&h, 1, 1));
        let d: [f64; 6] = std::array::from_fn(|k| b[k] - c[k]);
        for row in [a, d] {
            let r = Vector6::from_row_slice(&row);
            vtv += r * r.transpose();
        }
    }
    let eig = nalgebra::SymmetricEigen::new(vtv);
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))
        .ok_or_else(|| CalibError::Degenerate("no homographies".into()))?;
    let b = eig.eigenvectors.column(k);
    let (b11, b12, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4], b[5]);
    let den = b11 * b22 - b12 * b12;
    let v0 = (b12 * b13 - b11 * b23) / den;
    let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    let alpha2 = lambda / b11;
    let beta2 = lambda * b11 / den;
    if !(alpha2 > 0.0 && beta2 > 0.0 && alpha2.is_finite() && beta2.is_finite()) {
        return Err(CalibError::Degenerate(
            "the board views do not determine the focal lengths (boards parallel to the image, or \
             all in one orientation): tilt the board in different directions"
                .into(),
        ));
    }
    let (alpha, beta) = (alpha2.sqrt(), beta2.sqrt());
    let u0 = -b13 * alpha2 / lambda;
    Ok(Matrix3::new(alpha, 0.0, u0, 0.0, beta, v0, 0.0, 0.0, 1.0))
}

/// The board pose from `K^-1 H`, its rotation made orthonormal.
fn pose_from_h(k_inv: &Matrix3<f64>, h: &Matrix3<f64>) -> Isometry3<f64> {
    let m = k_inv * h;
    let (h1, h2, h3) = (m.column(0), m.column(1), m.column(2));
    let mut s = 1.0 / h1.norm();
    if h3.z * s < 0.0 {
        s = -s;
    }
    let (r1, r2) = (h1 * s, h2 * s);
    let r = Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]);
    let svd = r.svd(true, true);
    let mut rot = match (svd.u, svd.v_t) {
        (Some(u), Some(vt)) => u * vt,
        _ => Matrix3::identity(),
    };
    if rot.determinant() < 0.0 {
        rot = -rot;
    }
    let rot = Rotation3::from_matrix_unchecked(rot);
    Isometry3::from_parts(
        Translation3::from(h3 * s),
        nalgebra::UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// Below this largest tilt of the board against the image plane, over all views, the focal length
/// is not determined: with every board parallel to the image, the homographies are similarities and
/// Zhang's constraints (section 3.1) leave the scale free, so noise picks a focal length (and the
/// closed form may still come out positive). OpenCV returns such a value; we refuse.
const MIN_TILT_DEG: f64 = 5.0;

/// Refuses views that are all nearly parallel to the image plane (see [`MIN_TILT_DEG`]).
fn check_tilts(poses: &[Isometry3<f64>]) -> Result<(), CalibError> {
    let tilt = |p: &Isometry3<f64>| {
        let n = p.rotation * Vector3::z();
        n.z.abs().min(1.0).acos().to_degrees()
    };
    let largest = poses.iter().map(tilt).fold(0.0, f64::max);
    if largest < MIN_TILT_DEG {
        return Err(CalibError::Degenerate(format!(
            "the board is nearly parallel to the image in every view (largest tilt {largest:.1} \
             degrees, at least {MIN_TILT_DEG} needed): the focal lengths are not determined; tilt \
             the board by 20-45 degrees in different directions"
        )));
    }
    Ok(())
}

/// Per-view RMS of `sum |e|^2` over that view's corners.
fn view_rms(
    k: &Intrinsics,
    pose: &Isometry3<f64>,
    board: &[Point3<f64>],
    img: &[Point2<f64>],
) -> (f64, f64) {
    let ss: f64 = board
        .iter()
        .zip(img)
        .map(|(p, q)| (project(k, pose, p) - q).norm_squared())
        .sum();
    (ss, (ss / board.len() as f64).sqrt())
}

/// Calibrates one camera of `width x height` pixels from the corners of every view (`views[v][i]`
/// is the image of `board[i]`, a point on the board's `z = 0` plane).
pub fn calibrate(
    board: &[Point3<f64>],
    views: &[Vec<Point2<f64>>],
    width: u32,
    height: u32,
) -> Result<CameraCalibration, CalibError> {
    if views.len() < 3 {
        return Err(CalibError::TooFewViews {
            found: views.len(),
            needed: 3,
            detail: String::new(),
        });
    }
    let plane: Vec<Point2<f64>> = board.iter().map(|p| Point2::new(p.x, p.y)).collect();
    let hs: Vec<Matrix3<f64>> = views
        .iter()
        .enumerate()
        .map(|(i, v)| {
            homography::fit(&plane, v)
                .ok_or_else(|| CalibError::Degenerate(format!("view {i}: no homography")))
        })
        .collect::<Result<_, _>>()?;
    let k = closed_form(&hs)?;
    let k_inv = k
        .try_inverse()
        .ok_or_else(|| CalibError::Degenerate("singular camera matrix".into()))?;
    let mut x0 = vec![
        k[(0, 0)],
        k[(1, 1)],
        k[(0, 2)],
        k[(1, 2)],
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    ];
    for h in &hs {
        x0.extend(pose_to_vec(&pose_from_h(&k_inv, h)).iter());
    }
    let residuals = |x: &DVector<f64>| {
        let k = intrinsics_from(&x.as_slice()[..9], width, height);
        let mut r = Vec::with_capacity(views.len() * board.len() * 2);
        for (v, img) in views.iter().enumerate() {
            let pose = vec_to_pose(&x.as_slice()[9 + 6 * v..15 + 6 * v]);
            for (p, q) in board.iter().zip(img) {
                let e = project(&k, &pose, p) - q;
                r.extend([e.x, e.y]);
            }
        }
        DVector::from_vec(r)
    };
    let sol = lm::minimize(residuals, DVector::from_vec(x0), 100);
    let intrinsics = intrinsics_from(&sol.x.as_slice()[..9], width, height);
    if !intrinsics_to(&intrinsics).iter().all(|v| v.is_finite())
        || intrinsics.fx <= 0.0
        || intrinsics.fy <= 0.0
    {
        return Err(CalibError::Degenerate("the optimisation diverged".into()));
    }
    let poses: Vec<Isometry3<f64>> = (0..views.len())
        .map(|v| vec_to_pose(&sol.x.as_slice()[9 + 6 * v..15 + 6 * v]))
        .collect();
    check_tilts(&poses)?;
    let (mut total, mut per_view_rms) = (0.0, Vec::new());
    for (pose, img) in poses.iter().zip(views) {
        let (ss, rms) = view_rms(&intrinsics, pose, board, img);
        total += ss;
        per_view_rms.push(rms);
    }
    Ok(CameraCalibration {
        intrinsics,
        poses,
        per_view_rms,
        rms: (total / (views.len() * board.len()) as f64).sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::{board_points, chessboard::Board};

    fn truth() -> Intrinsics {
        intrinsics_from(
            &[
                700.0, 690.0, 330.0, 245.0, -0.2, 0.08, 0.001, -0.0005, -0.01,
            ],
            640,
            480,
        )
    }

    fn views(k: &Intrinsics, tilts: &[[f64; 3]]) -> (Vec<Point3<f64>>, Vec<Vec<Point2<f64>>>) {
        let board = board_points(Board { cols: 9, rows: 6 }, 25.0);
        let views = tilts
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let t = [-100.0 + 5.0 * i as f64, -60.0, 450.0 + 10.0 * i as f64];
                let pose = vec_to_pose(&[r[0], r[1], r[2], t[0], t[1], t[2]]);
                board.iter().map(|p| project(k, &pose, p)).collect()
            })
            .collect();
        (board, views)
    }

    #[test]
    fn recovers_a_synthetic_camera() {
        let k = truth();
        let tilts = [
            [0.3, 0.0, 0.0],
            [0.0, 0.35, 0.1],
            [-0.3, 0.2, -0.1],
            [0.2, -0.3, 0.05],
            [-0.25, -0.25, 0.0],
        ];
        let (board, views) = views(&k, &tilts);
        let c = calibrate(&board, &views, 640, 480).unwrap();
        let e = c.intrinsics;
        assert!(c.rms < 1e-6, "rms {}", c.rms);
        assert!(
            (e.fx - k.fx).abs() < 1e-3 && (e.fy - k.fy).abs() < 1e-3,
            "{e:?}"
        );
        assert!(
            (e.cx - k.cx).abs() < 1e-3 && (e.cy - k.cy).abs() < 1e-3,
            "{e:?}"
        );
        assert!((e.distortion.k1 - k.distortion.k1).abs() < 1e-5, "{e:?}");
    }

    #[test]
    fn boards_parallel_to_the_image_are_degenerate() {
        let k = truth();
        let (board, views) = views(&k, &[[0.0, 0.0, 0.0], [0.0, 0.0, 0.3], [0.0, 0.0, -0.4]]);
        let err = calibrate(&board, &views, 640, 480).unwrap_err();
        assert!(matches!(err, CalibError::Degenerate(_)), "{err}");
        // With detection noise (0.1 px, deterministic) and tilts of at most 4 degrees the closed
        // form comes out positive; the tilt check still refuses rather than guess a focal length.
        let small = [
            [0.06, 0.0, 0.0],
            [0.0, -0.06, 0.3],
            [-0.04, 0.05, -0.4],
            [0.03, 0.03, 1.0],
        ];
        let (board, mut noisy) = self::views(&k, &small);
        for (i, p) in noisy.iter_mut().flatten().enumerate() {
            let i = i as f64;
            p.x += 0.1 * (i * 12.9898).sin();
            p.y += 0.1 * (i * 78.233).cos();
        }
        let err = calibrate(&board, &noisy, 640, 480).unwrap_err();
        assert!(
            matches!(&err, CalibError::Degenerate(m) if m.contains("largest tilt")),
            "{err}"
        );
    }
}
