//! ZED factory calibration files, `SN<serial>.conf` (Stereolabs; INI, case-insensitive keys).
//!
//! `[LEFT_CAM_<RES>]` / `[RIGHT_CAM_<RES>]` hold fx fy cx cy in pixels for that resolution and k1 k2 p1
//! p2 k3 (OpenCV's 5-term model; a missing term is 0, as in old files with k1/k2 only). `[STEREO]` holds
//! `Baseline` (old files: `BaseLine`), `TY`, `TZ` in millimetres, shared by all resolutions, and
//! `RX_<RES>`, `CV_<RES>`, `RZ_<RES>` in radians.
//!
//! In OpenCV's convention (`x_r = R x_l + T`, see [`StereoCalibration`]) the rig is
//! `T = [-Baseline, TY, TZ]` and `R = Rodrigues([RX, CV, RZ])` of the chosen resolution.
//!
//! Two mistakes of the ZED open-capture examples (`zed-open-capture`, `zed_cpu_ros`) that this reader
//! does not repeat:
//! - they read only the baseline, so TY and TZ are silently taken as 0 (a vertical offset of a few
//!   hundredths of a millimetre is harmless, but TZ moves the rectified rows and Q);
//! - some build T as `[+Baseline, ...]`, which puts the right camera on the left: the rectified views
//!   come out swapped (negative disparities) and R1/R2 turn by 180 degrees about the optical axis.
//!
//! A conf missing the chosen resolution, a key that is not a number, or a truncated file (a section or
//! key cut off) is an error naming the file and the missing piece.

use super::FileError;
use super::ini::Ini;
use crate::camera::{Distortion, Intrinsics, StereoCalibration};
use nalgebra::{Rotation3, Vector3};
use std::path::Path;

/// The four resolutions a ZED stores.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ZedResolution {
    TwoK,
    Fhd,
    Hd,
    Vga,
}

impl ZedResolution {
    pub const ALL: [ZedResolution; 4] = [Self::TwoK, Self::Fhd, Self::Hd, Self::Vga];

    /// The suffix of the section and key names: `2K`, `FHD`, `HD`, `VGA`.
    pub fn tag(self) -> &'static str {
        match self {
            Self::TwoK => "2K",
            Self::Fhd => "FHD",
            Self::Hd => "HD",
            Self::Vga => "VGA",
        }
    }

    /// Image size (width, height) of one eye.
    pub fn size(self) -> (u32, u32) {
        match self {
            Self::TwoK => (2208, 1242),
            Self::Fhd => (1920, 1080),
            Self::Hd => (1280, 720),
            Self::Vga => (672, 376),
        }
    }
}

impl std::str::FromStr for ZedResolution {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|r| r.tag().eq_ignore_ascii_case(s))
            .ok_or_else(|| format!("unknown ZED resolution {s:?}: expected 2K, FHD, HD or VGA"))
    }
}

/// Parses the text of a conf file for one resolution.
pub fn parse(path: &Path, text: &str, res: ZedResolution) -> Result<StereoCalibration, FileError> {
    let ini = Ini::parse(path, text)?;
    let tag = res.tag();
    let present: Vec<&str> = ZedResolution::ALL
        .into_iter()
        .filter(|r| ini.sections.contains_key(&format!("LEFT_CAM_{}", r.tag())))
        .map(|r| r.tag())
        .collect();
    let camera = |side: &str| -> Result<Intrinsics, FileError> {
        let section = format!("{side}_CAM_{tag}");
        if !ini.sections.contains_key(&section) {
            return Err(FileError::new(
                path,
                format!(
                    "no [{section}] section: the file has no {tag} calibration (resolutions present: {})",
                    if present.is_empty() {
                        "none".to_string()
                    } else {
                        present.join(", ")
                    }
                ),
            ));
        }
        let need = |key: &str| -> Result<f64, FileError> {
            ini.number(path, &section, key)?.ok_or_else(|| {
                FileError::new(path, format!("[{section}] has no {key} (truncated file?)"))
            })
        };
        let opt = |key: &str| -> Result<f64, FileError> {
            Ok(ini.number(path, &section, key)?.unwrap_or(0.0))
        };
        let (width, height) = res.size();
        Ok(Intrinsics {
            width,
            height,
            fx: need("FX")?,
            fy: need("FY")?,
            cx: need("CX")?,
            cy: need("CY")?,
            distortion: Distortion {
                k1: opt("K1")?,
                k2: opt("K2")?,
                p1: opt("P1")?,
                p2: opt("P2")?,
                k3: opt("K3")?,
            },
        })
    };
    let left = camera("LEFT")?;
    let right = camera("RIGHT")?;
    if !ini.sections.contains_key("STEREO") {
        return Err(FileError::new(
            path,
            "no [STEREO] section (truncated file?)",
        ));
    }
    let stereo = |key: &str| ini.number(path, "STEREO", key);
    let baseline = stereo("BASELINE")?
        .ok_or_else(|| FileError::new(path, "[STEREO] has no Baseline (truncated file?)"))?;
    let rot = |axis: &str| -> Result<f64, FileError> {
        stereo(&format!("{axis}_{tag}"))?.ok_or_else(|| {
            FileError::new(
                path,
                format!("[STEREO] has no {axis}_{tag} (truncated file?)"),
            )
        })
    };
    let om = Vector3::new(rot("RX")?, rot("CV")?, rot("RZ")?);
    let ty = stereo("TY")?.unwrap_or(0.0);
    let tz = stereo("TZ")?.unwrap_or(0.0);
    let serial = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("zed")
        .to_string();
    Ok(StereoCalibration {
        id: format!("{serial}-{tag}"),
        left,
        right,
        rotation: Rotation3::from_scaled_axis(om),
        translation: Vector3::new(-baseline, ty, tz) * 1e-3,
    })
}
