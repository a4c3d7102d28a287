//! From a match's pixel uncertainty to the covariance of a triangulated point.
//!
//! In the rectified frame X = (u - cx) B / d, Y = (v - cy) B / d, Z = f B / d. The Jacobian with
//! respect to (u, v, d) carries the matching uncertainty of the disparity (sigma_d, the dominant term:
//! sigma_Z = Z^2 / (f B) sigma_d) and of the image position (sigma_uv) into metres; the radius
//! uncertainty of a box-centre method adds along the viewing ray. The result is rotated back into the
//! unrectified left camera frame, where targets are reported.

use crate::rectify::Rectification;
use nalgebra::{Matrix3, Vector3};

/// Covariance (m^2, unrectified left camera frame) of the point triangulated at rectified (u, v, d).
pub fn point_covariance(
    rect: &Rectification,
    u: f64,
    v: f64,
    d: f64,
    sigma_uv: f64,
    sigma_d: f64,
) -> Matrix3<f64> {
    let b = rect.baseline;
    let j = Matrix3::new(
        b / d,
        0.0,
        -(u - rect.cx) * b / (d * d),
        0.0,
        b / d,
        -(v - rect.cy) * b / (d * d),
        0.0,
        0.0,
        -rect.f * b / (d * d),
    );
    let s = Matrix3::from_diagonal(&Vector3::new(
        sigma_uv * sigma_uv,
        sigma_uv * sigma_uv,
        sigma_d * sigma_d,
    ));
    let rect_cov = j * s * j.transpose();
    let r = rect.r1.inverse();
    let r = r.matrix();
    r * rect_cov * r.transpose()
}

/// `cov` plus a variance `sigma^2` along the unit direction `dir`.
pub fn add_along(cov: &Matrix3<f64>, dir: &Vector3<f64>, sigma: f64) -> Matrix3<f64> {
    let u = dir.normalize();
    cov + u * u.transpose() * (sigma * sigma)
}

#[cfg(test)]
mod tests {
    use super::*;
    use drivers::camera::StereoCalibration;

    #[test]
    fn depth_sigma_follows_z_squared_over_f_b() {
        let rect = Rectification::new(&StereoCalibration::zed2_hd());
        let d = rect.f * rect.baseline / 0.5;
        let cov = point_covariance(&rect, rect.cx, rect.cy, d, 0.0, 0.2);
        let sigma_z = cov.trace().sqrt();
        let expected = 0.25 / (rect.f * rect.baseline) * 0.2;
        assert!((sigma_z - expected).abs() < 1e-9 * expected.max(1.0) + 1e-6 * expected);
    }
}
