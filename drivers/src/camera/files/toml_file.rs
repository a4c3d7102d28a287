//! The harvester's own calibration file (TOML): one table a camera and the rig, lengths in metres,
//! `R` row-major, OpenCV's convention `x_r = R x_l + T`.
//!
//! ```toml
//! id = "zed2-hd"
//! [left]
//! width = 1280
//! height = 720
//! fx = 700.0
//! fy = 700.0
//! cx = 640.0
//! cy = 360.0
//! dist = [-0.17, 0.026, 0.0, 0.0, 0.0]   # k1 k2 p1 p2 k3
//! [right]
//! # ... as [left]
//! [stereo]
//! R = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
//! T = [-0.12, 0.0, 0.0]
//! ```

use super::FileError;
use crate::camera::{Distortion, Intrinsics, StereoCalibration};
use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Camera {
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    dist: [f64; 5],
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Stereo {
    #[serde(rename = "R")]
    r: [[f64; 3]; 3],
    #[serde(rename = "T")]
    t: [f64; 3],
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    id: String,
    left: Camera,
    right: Camera,
    stereo: Stereo,
}

impl From<&Intrinsics> for Camera {
    fn from(i: &Intrinsics) -> Self {
        let d = i.distortion;
        Self {
            width: i.width,
            height: i.height,
            fx: i.fx,
            fy: i.fy,
            cx: i.cx,
            cy: i.cy,
            dist: [d.k1, d.k2, d.p1, d.p2, d.k3],
        }
    }
}

impl From<&Camera> for Intrinsics {
    fn from(c: &Camera) -> Self {
        let [k1, k2, p1, p2, k3] = c.dist;
        Self {
            width: c.width,
            height: c.height,
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            distortion: Distortion { k1, k2, p1, p2, k3 },
        }
    }
}

/// Parses the TOML text.
pub fn parse(path: &Path, text: &str) -> Result<StereoCalibration, FileError> {
    let f: File = toml::from_str(text).map_err(|e| FileError::new(path, e.to_string()))?;
    let m = Matrix3::from_fn(|i, j| f.stereo.r[i][j]);
    if (m.transpose() * m - Matrix3::identity()).norm() > 1e-4 || m.determinant() < 0.0 {
        return Err(FileError::new(path, "[stereo] R is not a rotation matrix"));
    }
    Ok(StereoCalibration {
        id: f.id,
        left: (&f.left).into(),
        right: (&f.right).into(),
        rotation: Rotation3::from_matrix(&m),
        translation: Vector3::from(f.stereo.t),
    })
}

/// The TOML text of a calibration.
pub fn to_string(cal: &StereoCalibration) -> String {
    let m = cal.rotation.matrix();
    let f = File {
        id: cal.id.clone(),
        left: (&cal.left).into(),
        right: (&cal.right).into(),
        stereo: Stereo {
            r: [0, 1, 2].map(|i| [m[(i, 0)], m[(i, 1)], m[(i, 2)]]),
            t: [cal.translation.x, cal.translation.y, cal.translation.z],
        },
    };
    toml::to_string(&f).unwrap_or_default()
}
