//! OpenCV `cv::FileStorage` YAML (`%YAML:1.0`, matrices tagged `!!opencv-matrix` with `rows`, `cols`,
//! `dt`, `data`), with the names of OpenCV's `stereo_calib` sample: `M1 D1 M2 D2` (intrinsics.yml) and
//! `R T` (extrinsics.yml), in one file, plus `image_width` / `image_height` (or `imageSize: [w, h]`).
//!
//! OpenCV's YAML 1.0 header is not YAML 1.2, so general YAML crates refuse it; this is a small reader
//! for the subset `cv::FileStorage` writes for top-level scalars, flow sequences and matrices. `T` is in
//! metres (OpenCV stores whatever unit the board square was given in).

use super::FileError;
use crate::camera::{Intrinsics, StereoCalibration};
use nalgebra::{Matrix3, Rotation3, Vector3};
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::Path;

/// A top-level value of a FileStorage file.
#[derive(Clone, Debug, PartialEq)]
pub enum Node {
    Scalar(String),
    Seq(Vec<f64>),
    Matrix {
        rows: usize,
        cols: usize,
        data: Vec<f64>,
    },
}

/// Reads the top-level nodes of a FileStorage (or ROS camera_info) YAML text.
pub fn parse_nodes(path: &Path, text: &str) -> Result<BTreeMap<String, Node>, FileError> {
    let err = |line: usize, m: String| FileError::new(path, format!("line {line}: {m}"));
    let mut lines = text.lines().enumerate().peekable();
    let mut nodes = BTreeMap::new();
    while let Some((n, raw)) = lines.next() {
        let line = raw.trim_end();
        if line.trim().is_empty()
            || line.starts_with('#')
            || line.starts_with('%')
            || line.starts_with("---")
        {
            continue;
        }
        if line.starts_with(' ') {
            // Children of a node we do not interpret (nested maps).
            continue;
        }
        let Some((key, value)) = line.split_once(':') else {
            return Err(err(n + 1, format!("expected `key: value`, found {line:?}")));
        };
        let key = key.trim().to_string();
        let value = value.trim();
        // `!!opencv-matrix` in FileStorage; an untagged map of rows/cols/data in ROS camera_info.
        let node = if value.starts_with("!!opencv-matrix") || value.is_empty() {
            let mut fields: BTreeMap<String, String> = BTreeMap::new();
            while let Some((_, child)) = lines.peek() {
                if !child.starts_with(' ') {
                    break;
                }
                let (m, child) = lines.next().unwrap_or((n, ""));
                let Some((k, v)) = child.split_once(':') else {
                    return Err(err(
                        m + 1,
                        format!("expected `field: value` in matrix {key}"),
                    ));
                };
                let mut v = v.trim().to_string();
                if k.trim() == "data" {
                    while !v.contains(']') {
                        match lines.next() {
                            Some((_, more)) => {
                                v.push(' ');
                                v.push_str(more.trim());
                            }
                            None => {
                                return Err(FileError::new(
                                    path,
                                    format!("matrix {key}: data is cut off (truncated file?)"),
                                ));
                            }
                        }
                    }
                }
                fields.insert(k.trim().to_string(), v);
            }
            let dim = |f: &str| -> Result<usize, FileError> {
                fields
                    .get(f)
                    .and_then(|v| v.parse().ok())
                    .ok_or_else(|| FileError::new(path, format!("matrix {key}: no valid `{f}`")))
            };
            let (rows, cols) = (dim("rows")?, dim("cols")?);
            let data = fields
                .get("data")
                .ok_or_else(|| {
                    FileError::new(path, format!("matrix {key}: no `data` (truncated file?)"))
                })
                .and_then(|d| parse_seq(path, &key, d))?;
            if data.len() != rows * cols {
                return Err(FileError::new(
                    path,
                    format!(
                        "matrix {key}: {rows}x{cols} needs {} numbers, data has {}",
                        rows * cols,
                        data.len()
                    ),
                ));
            }
            Node::Matrix { rows, cols, data }
        } else if value.starts_with('[') {
            let mut v = value.to_string();
            while !v.contains(']') {
                match lines.next() {
                    Some((_, more)) => v.push_str(more.trim()),
                    None => {
                        return Err(FileError::new(path, format!("{key}: sequence is cut off")));
                    }
                }
            }
            Node::Seq(parse_seq(path, &key, &v)?)
        } else {
            Node::Scalar(value.trim_matches('"').to_string())
        };
        nodes.insert(key, node);
    }
    Ok(nodes)
}

fn parse_seq(path: &Path, key: &str, text: &str) -> Result<Vec<f64>, FileError> {
    let inner = text
        .trim()
        .strip_prefix('[')
        .and_then(|t| t.strip_suffix(']'))
        .ok_or_else(|| FileError::new(path, format!("{key}: expected [ ... ]")))?;
    inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<f64>()
                .map_err(|_| FileError::new(path, format!("{key}: {s:?} is not a number")))
        })
        .collect()
}

pub fn matrix<'a>(
    path: &Path,
    nodes: &'a BTreeMap<String, Node>,
    names: &[&str],
) -> Result<(usize, usize, &'a [f64]), FileError> {
    for name in names {
        match nodes.get(*name) {
            Some(Node::Matrix { rows, cols, data }) => return Ok((*rows, *cols, data)),
            Some(_) => {
                return Err(FileError::new(
                    path,
                    format!("{name} is not an !!opencv-matrix"),
                ));
            }
            None => {}
        }
    }
    Err(FileError::new(
        path,
        format!("no {} matrix", names.join(" / ")),
    ))
}

pub fn scalar_u32(nodes: &BTreeMap<String, Node>, name: &str) -> Option<u32> {
    match nodes.get(name) {
        Some(Node::Scalar(s)) => s.parse().ok(),
        _ => None,
    }
}

fn image_size(path: &Path, nodes: &BTreeMap<String, Node>) -> Result<(u32, u32), FileError> {
    if let (Some(w), Some(h)) = (
        scalar_u32(nodes, "image_width"),
        scalar_u32(nodes, "image_height"),
    ) {
        return Ok((w, h));
    }
    for name in ["imageSize", "image_size"] {
        if let Some(Node::Seq(s)) = nodes.get(name)
            && s.len() == 2
        {
            return Ok((s[0] as u32, s[1] as u32));
        }
    }
    Err(FileError::new(
        path,
        "no image size: expected image_width and image_height (or imageSize: [w, h])",
    ))
}

fn camera(
    path: &Path,
    nodes: &BTreeMap<String, Node>,
    k: &str,
    d: &str,
    size: (u32, u32),
) -> Result<Intrinsics, FileError> {
    let (r, c, m) = matrix(path, nodes, &[k])?;
    if (r, c) != (3, 3) {
        return Err(FileError::new(
            path,
            format!("{k} is {r}x{c}, expected 3x3"),
        ));
    }
    let (_, _, dist) = matrix(path, nodes, &[d])?;
    if dist.len() < 4 || dist.iter().skip(5).any(|x| *x != 0.0) {
        return Err(FileError::new(
            path,
            format!(
                "{d} has {} coefficients: only the 5-term model k1 k2 p1 p2 k3 is supported",
                dist.len()
            ),
        ));
    }
    Ok(Intrinsics::from_matrix_and_coefficients(
        size.0, size.1, m, dist,
    ))
}

/// Parses a stereo calibration (`M1 D1 M2 D2 R T` and the image size).
pub fn parse(path: &Path, text: &str) -> Result<StereoCalibration, FileError> {
    if !text.trim_start().starts_with("%YAML") {
        return Err(FileError::new(
            path,
            "not an OpenCV FileStorage file: no %YAML header",
        ));
    }
    let nodes = parse_nodes(path, text)?;
    let size = image_size(path, &nodes)?;
    let left = camera(path, &nodes, "M1", "D1", size)?;
    let right = camera(path, &nodes, "M2", "D2", size)?;
    let (rr, rc, r) = matrix(path, &nodes, &["R"])?;
    if (rr, rc) != (3, 3) {
        return Err(FileError::new(
            path,
            format!("R is {rr}x{rc}, expected 3x3"),
        ));
    }
    let (_, _, t) = matrix(path, &nodes, &["T"])?;
    if t.len() != 3 {
        return Err(FileError::new(
            path,
            format!("T has {} numbers, expected 3", t.len()),
        ));
    }
    let m = Matrix3::from_row_slice(r);
    if (m.transpose() * m - Matrix3::identity()).norm() > 1e-4 || m.determinant() < 0.0 {
        return Err(FileError::new(path, "R is not a rotation matrix"));
    }
    let id = match nodes.get("calibration_id") {
        Some(Node::Scalar(s)) => s.clone(),
        _ => path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("opencv")
            .to_string(),
    };
    Ok(StereoCalibration {
        id,
        left,
        right,
        rotation: Rotation3::from_matrix(&m),
        translation: Vector3::new(t[0], t[1], t[2]),
    })
}

/// Writes one `!!opencv-matrix` node.
pub fn write_matrix(out: &mut String, name: &str, rows: usize, cols: usize, data: &[f64]) {
    let values: Vec<String> = data.iter().map(|v| format!("{v:.17e}")).collect();
    let _ = writeln!(out, "{name}: !!opencv-matrix");
    let _ = writeln!(out, "   rows: {rows}\n   cols: {cols}\n   dt: d");
    let _ = writeln!(out, "   data: [ {} ]", values.join(", "));
}

/// The file text of a stereo calibration.
pub fn to_string(cal: &StereoCalibration) -> String {
    let mut out = String::from("%YAML:1.0\n---\n");
    let _ = writeln!(out, "calibration_id: \"{}\"", cal.id);
    let _ = writeln!(
        out,
        "image_width: {}\nimage_height: {}",
        cal.left.width, cal.left.height
    );
    for (k, d, c) in [("M1", "D1", &cal.left), ("M2", "D2", &cal.right)] {
        let m = c.matrix();
        write_matrix(&mut out, k, 3, 3, m.transpose().as_slice());
        let dd = c.distortion;
        write_matrix(&mut out, d, 1, 5, &[dd.k1, dd.k2, dd.p1, dd.p2, dd.k3]);
    }
    write_matrix(
        &mut out,
        "R",
        3,
        3,
        cal.rotation.matrix().transpose().as_slice(),
    );
    write_matrix(&mut out, "T", 3, 1, cal.translation.as_slice());
    out
}
