//! The camera -> base transform from probe-touched point pairs ([`handeye::registration`]), with the
//! target registration error it predicts over the touched volume.

use super::table::{TableError, read_pairs};
use handeye::registration::{self, Pair, Registration, TouchedVolume};
use handeye::{Base, Camera, Transform};
use std::path::{Path, PathBuf};

/// Why the pairs gave no transform.
#[derive(Debug, thiserror::Error)]
pub enum PointsError {
    #[error(transparent)]
    Table(#[from] TableError),
    #[error("{}: {error}", path.display())]
    Register {
        path: PathBuf,
        error: handeye::Error,
    },
}

/// The predicted RMS target registration error over the touched volume ([`TouchedVolume`]),
/// millimetres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VolumeTre {
    pub centre_mm: f64,
    /// At each corner of the volume, in [`TouchedVolume::corners`]' order.
    pub corners_mm: [f64; 8],
    /// The largest of the corners': the error to expect at the edges of the touched volume.
    pub edges_mm: f64,
}

/// A registration of point pairs.
#[derive(Clone, Debug)]
pub struct PointsFit {
    pub pairs: Vec<Pair>,
    pub registration: Registration,
    pub camera_to_base: Transform<Camera, Base>,
    pub tre: VolumeTre,
}

/// Reads the pairs of `path` ([`read_pairs`]) and registers them.
pub fn register(path: &Path) -> Result<PointsFit, PointsError> {
    let pairs = read_pairs(path)?;
    let reg = registration::register(&pairs).map_err(|error| PointsError::Register {
        path: path.to_path_buf(),
        error,
    })?;
    let volume = TouchedVolume::of(&pairs);
    let corners_mm = volume.corners.map(|c| reg.predicted_tre(&c) * 1e3);
    Ok(PointsFit {
        camera_to_base: Transform::from_isometry(reg.transform),
        tre: VolumeTre {
            centre_mm: reg.predicted_tre(&volume.centre) * 1e3,
            corners_mm,
            edges_mm: corners_mm.iter().cloned().fold(0.0, f64::max),
        },
        pairs,
        registration: reg,
    })
}
