//! ROS `camera_info` YAML (the layout of `camera_calibration_parsers`): one file a camera, with
//! `camera_matrix` (K), `distortion_coefficients` (plumb_bob: k1 k2 p1 p2 k3), `rectification_matrix`
//! (R1 or R2 of the rectification) and `projection_matrix` (P1 or P2; the right one carries
//! `Tx = -f B` in `P[0][3]`). A stereo pair is two files, `<stem>_left.yaml` and `<stem>_right.yaml`.
//!
//! The rig comes back from the rectification: rectified right = rectified left + `[Tx/f, Ty/f, 0]`,
//! so `R = R2^T R1` and `T = R2^T [Tx/f, Ty/f, 0]` (OpenCV's `x_r = R x_l + T`).

use super::FileError;
use super::opencv_yaml::{Node, matrix, parse_nodes, scalar_u32};
use crate::camera::{Intrinsics, StereoCalibration};
use nalgebra::{Matrix3, Matrix3x4, Rotation3, Vector3};
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// One camera of a `camera_info` file.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraInfo {
    pub name: String,
    pub intrinsics: Intrinsics,
    pub rectification: Matrix3<f64>,
    pub projection: Matrix3x4<f64>,
}

/// The right camera's file next to a left one: the last `left` of the file name becomes `right`.
pub fn sibling_right(left: &Path) -> Result<PathBuf, FileError> {
    let name = left.file_name().and_then(|n| n.to_str()).unwrap_or("");
    let Some(at) = name.rfind("left") else {
        return Err(FileError::new(
            left,
            "a ROS camera_info stereo pair is two files: give the left one, named *left*.yaml",
        ));
    };
    Ok(left.with_file_name(format!("{}right{}", &name[..at], &name[at + 4..])))
}

/// Parses one `camera_info` file.
pub fn parse_camera(path: &Path, text: &str) -> Result<CameraInfo, FileError> {
    let nodes = parse_nodes(path, text)?;
    let (Some(width), Some(height)) = (
        scalar_u32(&nodes, "image_width"),
        scalar_u32(&nodes, "image_height"),
    ) else {
        return Err(FileError::new(path, "no image_width / image_height"));
    };
    if let Some(Node::Scalar(model)) = nodes.get("distortion_model")
        && model != "plumb_bob"
        && model != "rational_polynomial"
    {
        return Err(FileError::new(
            path,
            format!("distortion_model {model:?}: only plumb_bob (k1 k2 p1 p2 k3) is supported"),
        ));
    }
    let sized = |name: &str, r: usize, c: usize| -> Result<&[f64], FileError> {
        let (rr, cc, d) = matrix(path, &nodes, &[name])?;
        if rr * cc != r * c {
            return Err(FileError::new(
                path,
                format!("{name} is {rr}x{cc}, expected {r}x{c}"),
            ));
        }
        Ok(d)
    };
    let k = sized("camera_matrix", 3, 3)?;
    let (_, _, d) = matrix(path, &nodes, &["distortion_coefficients"])?;
    if d.iter().skip(5).any(|x| *x != 0.0) {
        return Err(FileError::new(
            path,
            "distortion_coefficients beyond k3 are not supported (5-term model only)",
        ));
    }
    let name = match nodes.get("camera_name") {
        Some(Node::Scalar(s)) => s.clone(),
        _ => String::new(),
    };
    Ok(CameraInfo {
        name,
        intrinsics: Intrinsics::from_matrix_and_coefficients(width, height, k, d),
        rectification: Matrix3::from_row_slice(sized("rectification_matrix", 3, 3)?),
        projection: Matrix3x4::from_row_slice(sized("projection_matrix", 3, 4)?),
    })
}

/// Rebuilds the rig from a left and a right `camera_info`.
pub fn parse_pair(
    left_path: &Path,
    left_text: &str,
    right_path: &Path,
    right_text: &str,
) -> Result<StereoCalibration, FileError> {
    let l = parse_camera(left_path, left_text)?;
    let r = parse_camera(right_path, right_text)?;
    let p = &r.projection;
    if p[(0, 0)] == 0.0 || p[(1, 1)] == 0.0 {
        return Err(FileError::new(
            right_path,
            "projection_matrix has a zero focal length",
        ));
    }
    let shift = Vector3::new(p[(0, 3)] / p[(0, 0)], p[(1, 3)] / p[(1, 1)], 0.0);
    if shift.norm() == 0.0 {
        return Err(FileError::new(
            right_path,
            "projection_matrix has no baseline (P[0][3] = P[1][3] = 0): is this the left camera?",
        ));
    }
    let r2t = r.rectification.transpose();
    Ok(StereoCalibration {
        id: match l.name.strip_suffix("_left").unwrap_or(&l.name) {
            "" => "ros".to_string(),
            name => name.to_string(),
        },
        left: l.intrinsics,
        right: r.intrinsics,
        rotation: Rotation3::from_matrix(&(r2t * l.rectification)),
        translation: r2t * shift,
    })
}

/// The text of one `camera_info` file.
pub fn camera_to_string(cam: &CameraInfo) -> String {
    let i = &cam.intrinsics;
    let d = i.distortion;
    let mut out = String::new();
    let _ = writeln!(out, "image_width: {}\nimage_height: {}", i.width, i.height);
    let _ = writeln!(out, "camera_name: {}", cam.name);
    let block = |out: &mut String, name: &str, rows: usize, cols: usize, data: &[f64]| {
        let v: Vec<String> = data.iter().map(|x| format!("{x:.17e}")).collect();
        let _ = writeln!(
            out,
            "{name}:\n  rows: {rows}\n  cols: {cols}\n  data: [{}]",
            v.join(", ")
        );
    };
    block(
        &mut out,
        "camera_matrix",
        3,
        3,
        i.matrix().transpose().as_slice(),
    );
    let _ = writeln!(out, "distortion_model: plumb_bob");
    block(
        &mut out,
        "distortion_coefficients",
        1,
        5,
        &[d.k1, d.k2, d.p1, d.p2, d.k3],
    );
    block(
        &mut out,
        "rectification_matrix",
        3,
        3,
        cam.rectification.transpose().as_slice(),
    );
    block(
        &mut out,
        "projection_matrix",
        3,
        4,
        cam.projection.transpose().as_slice(),
    );
    out
}

/// Writes `<stem>_left.yaml` and `<stem>_right.yaml` next to `path` from the rig and its rectification
/// (R1, R2, P1, P2 as OpenCV's stereoRectify gives them); returns the two paths.
pub fn write_pair(
    path: &Path,
    cal: &StereoCalibration,
    rect: [&Matrix3<f64>; 2],
    proj: [&Matrix3x4<f64>; 2],
) -> Result<Vec<PathBuf>, FileError> {
    let stem = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("camera");
    let mut written = Vec::new();
    for (k, (side, intrinsics)) in [("left", cal.left), ("right", cal.right)]
        .into_iter()
        .enumerate()
    {
        let out = path.with_file_name(format!("{stem}_{side}.yaml"));
        let info = CameraInfo {
            name: format!("{}_{side}", cal.id),
            intrinsics,
            rectification: *rect[k],
            projection: *proj[k],
        };
        std::fs::write(&out, camera_to_string(&info))
            .map_err(|e| FileError::new(&out, format!("cannot write: {e}")))?;
        written.push(out);
    }
    Ok(written)
}
