//! Pinhole cameras with Brown-Conrady distortion, and the stereo rig.
//!
//! The model is OpenCV's 5-term one (k1 k2 p1 p2 k3), which is also what MATLAB's toolbox, ROS
//! `camera_info` (plumb_bob) and the ZED factory files use, so a calibration from any of them drops in.
//! Camera frames follow the optical convention: x right, y down, z forward.

use nalgebra::{Matrix3, Point2, Point3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// Radial (k1, k2, k3) and tangential (p1, p2) lens distortion, OpenCV order.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

impl Distortion {
    /// Applies the distortion to normalised image coordinates (x/z, y/z).
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        (xd, yd)
    }

    /// Inverts [`Distortion::distort`] by fixed-point iteration (as OpenCV's undistortPoints), refined
    /// with Newton steps so the round trip is exact to well below a thousandth of a pixel.
    pub fn undistort(&self, xd: f64, yd: f64) -> (f64, f64) {
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let (fx, fy) = self.distort(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            if ex * ex + ey * ey < 1e-24 {
                break;
            }
            // Numerical Jacobian of distort at (x, y).
            let h = 1e-7;
            let (ax, ay) = self.distort(x + h, y);
            let (bx, by) = self.distort(x, y + h);
            let (j11, j21) = ((ax - fx) / h, (ay - fy) / h);
            let (j12, j22) = ((bx - fx) / h, (by - fy) / h);
            let det = j11 * j22 - j12 * j21;
            if det.abs() < 1e-12 {
                x -= ex;
                y -= ey;
            } else {
                x -= (j22 * ex - j12 * ey) / det;
                y -= (-j21 * ex + j11 * ey) / det;
            }
        }
        (x, y)
    }
}

/// One camera: image size, pinhole matrix, distortion.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub distortion: Distortion,
}

impl Intrinsics {
    /// From a row-major 3x3 camera matrix and OpenCV-ordered distortion coefficients (k1 k2 p1 p2 k3;
    /// missing trailing terms are 0), as calibration files store them.
    pub fn from_matrix_and_coefficients(width: u32, height: u32, k: &[f64], d: &[f64]) -> Self {
        let at = |i: usize| d.get(i).copied().unwrap_or(0.0);
        Self {
            width,
            height,
            fx: k[0],
            fy: k[4],
            cx: k[2],
            cy: k[5],
            distortion: Distortion {
                k1: at(0),
                k2: at(1),
                p1: at(2),
                p2: at(3),
                k3: at(4),
            },
        }
    }

    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Projects a camera-frame point to a (distorted) pixel; `None` behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        if p.z <= 1e-9 {
            return None;
        }
        let (xd, yd) = self.distortion.distort(p.x / p.z, p.y / p.z);
        Some(Point2::new(self.fx * xd + self.cx, self.fy * yd + self.cy))
    }

    /// The unit viewing ray (camera frame) through a distorted pixel position.
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        let (x, y) = self
            .distortion
            .undistort((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        Vector3::new(x, y, 1.0).normalize()
    }
}

/// A calibrated stereo rig. `rotation` and `translation` map left-camera coordinates into the right
/// camera's (OpenCV's stereoCalibrate convention: `x_r = R x_l + T`), so a right camera mounted `B` to the
/// right of the left one has `T ~ [-B, 0, 0]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StereoCalibration {
    /// Identifies this calibration in frames and recordings.
    pub id: String,
    pub left: Intrinsics,
    pub right: Intrinsics,
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
}

impl StereoCalibration {
    /// Baseline length in metres.
    pub fn baseline(&self) -> f64 {
        self.translation.norm()
    }

    /// A point in the left camera frame expressed in the right camera frame.
    pub fn left_to_right(&self, p: &Point3<f64>) -> Point3<f64> {
        self.rotation * p + self.translation
    }

    /// The default simulated rig: a ZED 2 at 1280x720 (HD), fx about 700 px, B = 120 mm, with the small
    /// lens distortion and relative rotation of a real unit (values of the order of the factory file
    /// `shared/data/zed/SN8452341.conf`).
    pub fn zed2_hd() -> Self {
        let left = Intrinsics {
            width: 1280,
            height: 720,
            fx: 699.4,
            fy: 699.1,
            cx: 641.3,
            cy: 362.6,
            distortion: Distortion {
                k1: -0.171,
                k2: 0.026,
                p1: 0.0004,
                p2: -0.0002,
                k3: 0.0,
            },
        };
        let right = Intrinsics {
            fx: 700.2,
            fy: 699.8,
            cx: 636.9,
            cy: 359.8,
            distortion: Distortion {
                k1: -0.169,
                k2: 0.024,
                p1: -0.0003,
                p2: 0.0005,
                k3: 0.0,
            },
            ..left
        };
        Self {
            id: "zed2-hd-sim".to_string(),
            left,
            right,
            rotation: Rotation3::from_scaled_axis(Vector3::new(0.0021, -0.0035, 0.0012)),
            translation: Vector3::new(-0.1200, 0.0003, -0.0006),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undistort_inverts_distort_across_the_image() {
        let cam = StereoCalibration::zed2_hd().left;
        for &(u, v) in &[(0.0, 0.0), (640.0, 360.0), (1279.0, 719.0), (100.0, 650.0)] {
            let ray = cam.ray(u, v);
            let p = Point3::from(ray * 0.7);
            let px = cam.project(&p).unwrap();
            assert!(
                (px.x - u).abs() < 1e-6 && (px.y - v).abs() < 1e-6,
                "{u},{v} -> {px}"
            );
        }
    }

    #[test]
    fn project_rejects_points_behind_the_camera() {
        let cam = StereoCalibration::zed2_hd().left;
        assert!(cam.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }
}
