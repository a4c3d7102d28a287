//! The last step of `nls` when the board corners are known: `X` and the target pose `W` refined on
//! the reprojection error of every corner, in pixels.
//!
//! The pose-space refinement ([`crate::nls`]) fits each station's target -> camera pose, whose
//! rotation and translation errors are correlated (a board seen obliquely is poorly placed in depth
//! and tilt together) and whose noise it can only estimate. The corners are what the camera really
//! measured, with one noise level for all: predicting station `i`'s camera pose as
//! `C_i = X^-1 H_i^-1 W` and projecting every board point through the camera gives the maximum
//! likelihood estimate under isotropic pixel noise with exact robot poses (the reprojection cost of
//! Tabb and Ahmad Yousef 2017, "Solving the robot-world hand-eye(s) calibration problem with
//! iterative methods", Machine Vision and Applications 28). Levenberg-Marquardt runs on the 12
//! parameters of `X` and
//! `W` from the pose-space solution, over the stations that refinement kept; the per-station RMS in
//! pixels then says which station fits worst in the unit the detector works in.
//!
//! The camera model stays with the caller: `project` maps a camera-frame point to a pixel (pinhole
//! and lens distortion), so this crate needs no camera types.

use crate::error::Error;
use crate::nls::perturb;
use crate::solver::Estimate;
use crate::station::Problem;
use nalgebra::{DMatrix, DVector, Isometry3, Point2, Point3, Vector3};

/// One board corner seen at one station.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Corner {
    /// The corner in the board's own frame, metres.
    pub board: Point3<f64>,
    /// Where the camera saw it, pixels.
    pub pixel: Point2<f64>,
}

/// What the refinement returns.
#[derive(Clone, Debug)]
pub struct Refined {
    pub estimate: Estimate,
    /// RMS reprojection error of every station (skipped ones included), pixels.
    pub rms_px: Vec<f64>,
    /// RMS reprojection error over the corners of the stations used, pixels.
    pub rms_px_used: f64,
}

/// The noise levels that weigh the two kinds of residual: the corners' pixels and the robot's own
/// pose readings (1-sigma an axis).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Noise {
    /// Corner detection noise, pixels.
    pub pixel: f64,
    /// Robot pose rotation noise, radians.
    pub robot_rotation: f64,
    /// Robot pose translation noise, metres.
    pub robot_translation: f64,
}

impl Noise {
    /// The corner noise an axis, pixels, pooled from the board poses' fits, each given as its RMS
    /// reprojection error and its number of corners: their squared errors over their degrees of
    /// freedom (2 a corner, less the 6 of the pose), the unbiased residual variance of a least-squares
    /// fit. Floored at 1e-3 px, so that exact corners (or no fits at all) still give [`refine`] the
    /// positive noise it needs.
    pub fn pixel_from_pose_fits(fits: impl IntoIterator<Item = (f64, usize)>) -> f64 {
        let (ss, dof) = fits.into_iter().fold((0.0, 0.0), |(ss, dof), (rms, n)| {
            let n = n as f64;
            (ss + rms * rms * n, dof + 2.0 * n - 6.0)
        });
        (ss / dof).sqrt().max(1e-3)
    }
}

/// The pixel residuals of the stations not in `skip`, with robot poses `hand`.
fn pixel_residuals(
    hand: &[Isometry3<f64>],
    corners: &[Vec<Corner>],
    project: &dyn Fn(&Point3<f64>) -> Point2<f64>,
    e: &Estimate,
    skip: &[usize],
) -> Vec<f64> {
    let mut out = Vec::new();
    for (i, seen) in corners.iter().enumerate() {
        if skip.contains(&i) {
            continue;
        }
        let c = e.x.inverse() * hand[i].inverse() * e.w;
        for k in seen {
            let r = project(&(c * k.board)) - k.pixel;
            out.extend([r.x, r.y]);
        }
    }
    out
}

/// The unknowns: `X`, `W` and each station's correction `c_i` of its robot pose (`H_i c_i`).
#[derive(Clone, Debug)]
struct State {
    e: Estimate,
    c: Vec<Isometry3<f64>>,
}

impl State {
    /// `X`, `W` perturbed as [`perturb`] does, then `c_i <- c_i exp(d_i)` from parameter 12 + 6 i.
    fn step(&self, d: &DVector<f64>) -> State {
        let v = |k: usize| Vector3::new(d[k], d[k + 1], d[k + 2]);
        State {
            e: perturb(&self.e, &d.rows(0, 12).into_owned()),
            c: self
                .c
                .iter()
                .enumerate()
                .map(|(i, c)| c * Isometry3::new(v(12 + 6 * i + 3), v(12 + 6 * i)))
                .collect(),
        }
    }
}

/// Scaled residuals: the pixels of the used stations over `noise.pixel`, then every station's
/// robot correction over the robot noise (its prior).
fn stack(
    p: &Problem,
    corners: &[Vec<Corner>],
    project: &dyn Fn(&Point3<f64>) -> Point2<f64>,
    s: &State,
    skip: &[usize],
    noise: &Noise,
) -> DVector<f64> {
    let hand: Vec<Isometry3<f64>> = p.hand.iter().zip(&s.c).map(|(h, c)| h * c).collect();
    let mut out: Vec<f64> = pixel_residuals(&hand, corners, project, &s.e, skip)
        .into_iter()
        .map(|r| r / noise.pixel)
        .collect();
    for c in &s.c {
        out.extend((c.rotation.scaled_axis() / noise.robot_rotation).iter());
        out.extend((c.translation.vector / noise.robot_translation).iter());
    }
    DVector::from_vec(out)
}

/// Central-difference Jacobian of [`stack`] in the parameters of [`State::step`].
fn jacobian(
    p: &Problem,
    corners: &[Vec<Corner>],
    project: &dyn Fn(&Point3<f64>) -> Point2<f64>,
    s: &State,
    skip: &[usize],
    noise: &Noise,
    rows: usize,
) -> DMatrix<f64> {
    let h = 1e-7;
    let n = 12 + 6 * p.len();
    let mut j = DMatrix::zeros(rows, n);
    for k in 0..n {
        let mut d = DVector::zeros(n);
        d[k] = h;
        let plus = stack(p, corners, project, &s.step(&d), skip, noise);
        d[k] = -h;
        let minus = stack(p, corners, project, &s.step(&d), skip, noise);
        j.set_column(k, &((plus - minus) / (2.0 * h)));
    }
    j
}

/// RMS reprojection error of each station under `e` with the measured robot poses, pixels.
pub fn station_rms(
    p: &Problem,
    corners: &[Vec<Corner>],
    project: &dyn Fn(&Point3<f64>) -> Point2<f64>,
    e: &Estimate,
) -> Vec<f64> {
    (0..p.len())
        .map(|i| {
            let others: Vec<usize> = (0..p.len()).filter(|k| *k != i).collect();
            let r = DVector::from_vec(pixel_residuals(&p.hand, corners, project, e, &others));
            (r.norm_squared() / (r.len() / 2).max(1) as f64).sqrt()
        })
        .collect()
}

/// Refines `start` on the reprojection error of the corners of every station not in `skip`
/// (`corners[i]` are station `i`'s corners; `project` maps camera-frame points to pixels).
///
/// The robot poses are not taken as exact: each station's pose may move, at the cost of its
/// deviation over the robot noise (a prior), as in bundle adjustment with pose priors (Triggs et al.
/// 2000, section 3.4). Without it the pixel fit pulls `X` along its weakest direction to absorb
/// robot errors: on the rendered stations of `control/tests/handeye_images.rs` (robot noise
/// 0.05 mm and 0.005 degrees) it moved `X` from 0.03 mm and 0.006 degrees off to 0.34 mm and 0.080
/// degrees off; with the prior it ends 0.05 mm and 0.010 degrees off.
pub fn refine(
    p: &Problem,
    corners: &[Vec<Corner>],
    project: &dyn Fn(&Point3<f64>) -> Point2<f64>,
    start: &Estimate,
    skip: &[usize],
    noise: &Noise,
) -> Result<Refined, Error> {
    if corners.len() != p.len() {
        return Err(Error::Numerical(format!(
            "{} corner sets for {} stations",
            corners.len(),
            p.len()
        )));
    }
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !(positive(noise.pixel)
        && positive(noise.robot_rotation)
        && positive(noise.robot_translation))
    {
        return Err(Error::Numerical(format!(
            "noise levels must be positive: {noise:?}"
        )));
    }
    let used = (0..p.len()).filter(|i| !skip.contains(i)).count();
    if used < 3 {
        return Err(Error::TooFewStations {
            have: used,
            need: 3,
        });
    }
    let mut s = State {
        e: *start,
        c: vec![Isometry3::identity(); p.len()],
    };
    let mut r = stack(p, corners, project, &s, skip, noise);
    if !r.iter().all(|v| v.is_finite()) {
        return Err(Error::Numerical(
            "the start projects the corners to non-finite pixels".into(),
        ));
    }
    let n = 12 + 6 * p.len();
    let mut cost = r.norm_squared();
    let mut lambda = 1e-6;
    for _ in 0..50 {
        let j = jacobian(p, corners, project, &s, skip, noise, r.len());
        let jtj = j.transpose() * &j;
        let g = j.transpose() * &r;
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj.clone();
            for k in 0..n {
                a[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-&g))) else {
                lambda *= 10.0;
                continue;
            };
            let cand = s.step(&step);
            let rc = stack(p, corners, project, &cand, skip, noise);
            let c = rc.norm_squared();
            if c.is_finite() && c <= cost {
                let small = step.norm() < 1e-12 || (cost - c) <= 1e-14 * cost.max(1e-300);
                s = cand;
                r = rc;
                cost = c;
                lambda = (lambda / 10.0).max(1e-12);
                improved = !small;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let e = s.e;
    let rms_px = station_rms(p, corners, project, &e);
    let used_px = DVector::from_vec(pixel_residuals(&p.hand, corners, project, &e, skip));
    Ok(Refined {
        estimate: e,
        rms_px,
        rms_px_used: (used_px.norm_squared() / (used_px.len() / 2) as f64).sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::station::{Mode, Station};

    /// Two fits of 54 corners at 0.3 and 0.5 px RMS: squared errors 0.09 * 54 + 0.25 * 54 = 18.36 px^2
    /// over 2 * (2 * 54 - 6) = 204 degrees of freedom; exact or missing fits give the floor.
    #[test]
    fn pixel_noise_pools_the_pose_fits_over_their_degrees_of_freedom() {
        let got = Noise::pixel_from_pose_fits([(0.3, 54), (0.5, 54)]);
        assert!((got - (18.36f64 / 204.0).sqrt()).abs() < 1e-12, "{got}");
        assert_eq!(Noise::pixel_from_pose_fits([(0.0, 54)]), 1e-3);
        assert_eq!(Noise::pixel_from_pose_fits([]), 1e-3);
    }

    fn project(p: &Point3<f64>) -> Point2<f64> {
        Point2::new(700.0 * p.x / p.z + 640.0, 700.0 * p.y / p.z + 360.0)
    }

    /// Noise-free corners from a known `X` and `W`, a start off by 2 degrees and 10 mm: the
    /// refinement returns the truth and zero pixels; a skipped station with shifted corners keeps its
    /// error in `rms_px` without moving the result.
    #[test]
    fn recovers_x_and_w_from_corners() {
        let x = Isometry3::new(
            Vector3::new(0.03, -0.06, 0.05),
            Vector3::new(0.2, -0.1, 0.3),
        );
        let board: Vec<Point3<f64>> = (0..6)
            .flat_map(|r| (0..9).map(move |c| Point3::new(c as f64 * 0.025, r as f64 * 0.025, 0.0)))
            .collect();
        let mut stations = Vec::new();
        let mut corners = Vec::new();
        let w = Isometry3::new(Vector3::new(0.6, 0.1, 0.0), Vector3::new(0.0, 0.0, 0.4));
        for k in 0..8 {
            let a = k as f64;
            let c = Isometry3::new(
                Vector3::new(-0.1 + 0.01 * a, -0.06, 0.45 + 0.01 * a),
                Vector3::new(0.4 * (a * 1.3).cos(), 0.4 * (a * 0.7).sin(), 0.8 * a),
            );
            let h = w * c.inverse() * x.inverse();
            stations.push(Station {
                gripper_to_base: h,
                target_to_camera: c,
            });
            let shift = if k == 5 { 3.0 } else { 0.0 };
            corners.push(
                board
                    .iter()
                    .map(|b| Corner {
                        board: *b,
                        pixel: project(&(c * b)) + nalgebra::Vector2::new(shift, 0.0),
                    })
                    .collect::<Vec<_>>(),
            );
        }
        let p = Problem::new(Mode::EyeInHand, &stations);
        let off = Isometry3::new(Vector3::new(0.01, 0.0, 0.0), Vector3::new(0.035, 0.0, 0.0));
        let start = Estimate {
            x: x * off,
            w: off * w,
        };
        let noise = Noise {
            pixel: 0.1,
            robot_rotation: 0.005f64.to_radians(),
            robot_translation: 0.05e-3,
        };
        let got = refine(&p, &corners, &project, &start, &[5], &noise).unwrap();
        let dx = (got.estimate.x.translation.vector - x.translation.vector).norm();
        let rx = got.estimate.x.rotation.angle_to(&x.rotation);
        assert!(dx < 1e-8 && rx < 1e-8, "{dx} m, {rx} rad");
        assert!(got.rms_px_used < 1e-6, "{}", got.rms_px_used);
        assert!((got.rms_px[5] - 3.0).abs() < 1e-6, "{:?}", got.rms_px);
        assert!(
            matches!(
                refine(&p, &corners, &project, &start, &[0, 1, 2, 3, 4, 5], &noise),
                Err(Error::TooFewStations { have: 2, .. })
            ),
            "two stations are refused"
        );
    }
}
