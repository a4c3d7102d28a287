//! The hand-eye calibration as a user runs it, from files to a go / no-go: the stations from a CSV
//! file ([`table::read_stations`]) or from board images and robot poses ([`images`]), the solve
//! ([`handeye::calibrate`]), the residuals of every station, the 95 % error of a point 0.5 m in front
//! of the camera after conversion to the base frame, and go / no-go against a tolerance; the
//! alternative from probe-touched point pairs is [`points`]. It needs both `perception` (the board and
//! its pose) and `handeye` (the solvers), so it lives here, above both; the `harvester calibrate
//! handeye` and `calibrate points` commands ([`crate::cli::handeye`]) only parse and print.
//!
//! From images, with `nls`, `X` and the target pose are then refined on the reprojection error of
//! every corner ([`handeye::reprojection`]; the robot poses may move by their noise, the corner noise
//! comes from the board poses' fits), and each station has its RMS in pixels with the measured robot
//! poses (the classic methods report theirs without the refinement). The 95 % point error stays the
//! pose-space refinement's, whose error model also absorbs robot-pose noise, which the pixel model
//! takes as zero.

pub mod images;
pub mod points;
pub mod table;

use handeye::degeneracy::Limits;
use handeye::nls::Options;
use handeye::reprojection::{self, Noise};
use handeye::transform_file::{self, TransformFileError};
use handeye::{Base, Calibration, Camera, Flange, Method, Mode, Problem, Station, Transform};
use images::{BoardImages, FromImages, ImagesError};
use nalgebra::{Isometry3, Point2, Point3};
use std::path::{Path, PathBuf};
use table::TableError;

/// Where the stations come from.
#[derive(Clone, Debug, PartialEq)]
pub enum Input {
    /// A stations CSV ([`table::read_stations`]).
    Stations(PathBuf),
    /// Board images and the robot poses they were taken from ([`images::stations_from_images`]).
    Images(BoardImages),
}

/// Why a calibration could not run or gave no result.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error(transparent)]
    Table(#[from] TableError),
    #[error(transparent)]
    Images(#[from] ImagesError),
    /// The solve refused the stations of `input` (a degenerate motion set, with the motion that
    /// would fix it, or too few stations).
    #[error("{}: {error}", input.display())]
    Solve {
        input: PathBuf,
        error: handeye::Error,
    },
    #[error("refinement on the reprojection error: {0}")]
    Refinement(handeye::Error),
}

/// The stations of a calibration, read from its input.
#[derive(Clone, Debug)]
pub struct Observations {
    /// The stations file or the images folder.
    pub source: PathBuf,
    pub stations: Vec<Station>,
    /// From images: what each image gave, and the corners of each station.
    pub images: Option<FromImages>,
}

impl Observations {
    pub fn read(input: &Input) -> Result<Self, SessionError> {
        Ok(match input {
            Input::Stations(path) => Self {
                source: path.clone(),
                stations: table::read_stations(path)?,
                images: None,
            },
            Input::Images(board) => {
                let (stations, from) = images::stations_from_images(board)?;
                Self {
                    source: board.dir.clone(),
                    stations,
                    images: Some(from),
                }
            }
        })
    }
}

/// The robot's pose noise (1-sigma an axis): the prior of the pixel refinement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobotNoise {
    pub translation_mm: f64,
    pub rotation_deg: f64,
}

/// How to solve and judge a calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settings {
    pub mode: Mode,
    pub method: Method,
    pub robot_noise: RobotNoise,
    /// Go when the 95 % point error is within this, millimetres.
    pub tolerance_mm: f64,
}

/// A hand-eye calibration and how good it is.
#[derive(Clone, Debug)]
pub struct HandEyeSession {
    /// The result; from images with `nls`, refined on the reprojection error.
    pub calibration: Calibration,
    /// From images: each station's RMS reprojection error with the measured robot poses, pixels.
    pub rms_px: Option<Vec<f64>>,
    /// Whether `X` was refined on the corners' reprojection error (images and `nls`).
    pub refined_on_pixels: bool,
    /// The 95 % error of a point 0.5 m in front of the camera, in the base frame, millimetres (`nls`
    /// only: the closed-form methods have no error model).
    pub point_error_95_mm: Option<f64>,
    /// Go / no-go against [`Settings::tolerance_mm`], when the error is known.
    pub go: Option<bool>,
}

impl HandEyeSession {
    /// Writes `X` as the transform file of [`handeye::transform_file`]: camera -> flange for
    /// eye-in-hand, camera -> base for eye-to-hand.
    pub fn write_transform(&self, path: &Path) -> Result<(), TransformFileError> {
        let cal = &self.calibration;
        let method = cal.method.name();
        match cal.mode {
            Mode::EyeInHand => transform_file::write(
                path,
                &Transform::<Camera, Flange>::from_isometry(cal.estimate.x),
                method,
            ),
            Mode::EyeToHand => transform_file::write(
                path,
                &Transform::<Camera, Base>::from_isometry(cal.estimate.x),
                method,
            ),
        }
    }
}

/// Solves the hand-eye problem of `obs` and judges the result.
pub fn calibrate(obs: &Observations, settings: &Settings) -> Result<HandEyeSession, SessionError> {
    let mut cal = handeye::calibrate(
        &obs.stations,
        settings.mode,
        settings.method,
        &Limits::default(),
        &Options::default(),
    )
    .map_err(|error| SessionError::Solve {
        input: obs.source.clone(),
        error,
    })?;
    let rms_px = match &obs.images {
        Some(from) => Some(pixels(&mut cal, &obs.stations, from, settings.robot_noise)?),
        None => None,
    };
    let point_error_95_mm = cal.point_error_95.map(|e| e * 1e3);
    let go = point_error_95_mm.map(|_| cal.go(settings.tolerance_mm * 1e-3));
    Ok(HandEyeSession {
        refined_on_pixels: rms_px.is_some() && settings.method == Method::Nls,
        calibration: cal,
        rms_px,
        point_error_95_mm,
        go,
    })
}

/// With corners: for `nls`, `X` and `W` refined on the reprojection error; for every method, the RMS
/// in pixels of each station.
fn pixels(
    cal: &mut Calibration,
    stations: &[Station],
    from: &FromImages,
    robot_noise: RobotNoise,
) -> Result<Vec<f64>, SessionError> {
    let problem = Problem::new(cal.mode, stations);
    let cam = from.camera;
    let project = move |p: &Point3<f64>| -> Point2<f64> {
        perception::calib::zhang::project(&cam, &Isometry3::identity(), p)
    };
    if cal.method != Method::Nls {
        return Ok(reprojection::station_rms(
            &problem,
            &from.corners,
            &project,
            &cal.estimate,
        ));
    }
    let noise = Noise {
        pixel: from.pixel_noise(),
        robot_rotation: robot_noise.rotation_deg.to_radians(),
        robot_translation: robot_noise.translation_mm * 1e-3,
    };
    let r = reprojection::refine(
        &problem,
        &from.corners,
        &project,
        &cal.estimate,
        &cal.rejected,
        &noise,
    )
    .map_err(SessionError::Refinement)?;
    cal.estimate = r.estimate;
    cal.per_station = handeye::quality::residuals(&problem, &r.estimate);
    Ok(r.rms_px)
}

#[cfg(test)]
mod tests;
