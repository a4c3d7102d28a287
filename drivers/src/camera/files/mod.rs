//! Calibration files users already have, and the ones the harvester writes.
//!
//! | format | read | write | module |
//! |---|---|---|---|
//! | OpenCV `cv::FileStorage` YAML (`%YAML:1.0`, `!!opencv-matrix`, the names of OpenCV's `stereo_calib` sample: `M1 D1 M2 D2 R T`) | yes | yes | [`opencv_yaml`] |
//! | ROS `camera_info` YAML (one file a camera, `<stem>_left.yaml` + `<stem>_right.yaml`) | yes | yes | [`ros`] |
//! | the harvester's own TOML | yes | yes | [`toml_file`] |
//! | ZED factory calibration `SN<serial>.conf` | yes | no | [`zed`] |
//!
//! Every reader returns a [`FileError`] that names the file and what is wrong with it; none panics on
//! bad input. Lengths are metres in memory ([`StereoCalibration`]) and in the YAML and TOML files the
//! harvester writes; the ZED files store millimetres and are converted on reading.

pub mod ini;
pub mod opencv_yaml;
pub mod ros;
pub mod toml_file;
pub mod zed;

use super::StereoCalibration;
use std::path::{Path, PathBuf};

pub use zed::ZedResolution;

/// A calibration file could not be read or written: which file, and what is wrong with it.
#[derive(Debug, thiserror::Error)]
#[error("{}: {message}", path.display())]
pub struct FileError {
    pub path: PathBuf,
    pub message: String,
}

impl FileError {
    pub fn new(path: &Path, message: impl Into<String>) -> Self {
        Self {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}

/// The file formats [`load`] and [`save`] know.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    OpencvYaml,
    Ros,
    Toml,
    ZedConf,
}

impl Format {
    /// Guesses the format from the file name and, for YAML, its first line.
    pub fn detect(path: &Path, text: &str) -> Result<Self, FileError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        match ext.as_str() {
            "conf" => Ok(Self::ZedConf),
            "toml" => Ok(Self::Toml),
            "yml" | "yaml" if text.trim_start().starts_with("%YAML") => Ok(Self::OpencvYaml),
            "yml" | "yaml" => Ok(Self::Ros),
            _ => Err(FileError::new(
                path,
                "unknown calibration format: expected .yaml/.yml (OpenCV or ROS), .toml or a ZED .conf",
            )),
        }
    }
}

fn read_text(path: &Path) -> Result<String, FileError> {
    std::fs::read_to_string(path).map_err(|e| FileError::new(path, format!("cannot read: {e}")))
}

/// Reads a stereo calibration from any supported file. `resolution` picks the sections of a ZED conf
/// (default HD) and is ignored by the other formats.
pub fn load(
    path: &Path,
    resolution: Option<ZedResolution>,
) -> Result<StereoCalibration, FileError> {
    let text = read_text(path)?;
    match Format::detect(path, &text)? {
        Format::ZedConf => zed::parse(path, &text, resolution.unwrap_or(ZedResolution::Hd)),
        Format::Toml => toml_file::parse(path, &text),
        Format::OpencvYaml => opencv_yaml::parse(path, &text),
        Format::Ros => {
            let right = ros::sibling_right(path)?;
            let right_text = read_text(&right)?;
            ros::parse_pair(path, &text, &right, &right_text)
        }
    }
}

/// Writes `cal` at `path` in `format` and returns the files written. ROS needs the rectification
/// (`camera_info` stores R1/R2 and P1/P2), so it goes through [`ros::write_pair`] instead.
pub fn save(
    path: &Path,
    cal: &StereoCalibration,
    format: Format,
) -> Result<Vec<PathBuf>, FileError> {
    let text = match format {
        Format::OpencvYaml => opencv_yaml::to_string(cal),
        Format::Toml => toml_file::to_string(cal),
        Format::Ros => {
            return Err(FileError::new(
                path,
                "ROS camera_info needs the rectification: use files::ros::write_pair",
            ));
        }
        Format::ZedConf => {
            return Err(FileError::new(
                path,
                "writing ZED conf files is not supported",
            ));
        }
    };
    std::fs::write(path, text).map_err(|e| FileError::new(path, format!("cannot write: {e}")))?;
    Ok(vec![path.to_path_buf()])
}
