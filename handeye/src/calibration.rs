//! The hand-eye calibration as a user runs it: stations in, the transform and how good it is out.

use crate::degeneracy::{self, Limits};
use crate::error::Error;
use crate::nls::{self, Options};
use crate::quality::{self, StationResidual};
use crate::solver::{Estimate, Method};
use crate::station::{Mode, Problem, Station};
use crate::{Base, Camera, Flange, Transform};

/// A hand-eye result with its quality.
#[derive(Clone, Debug)]
pub struct Calibration {
    pub method: Method,
    pub mode: Mode,
    pub estimate: Estimate,
    /// Stations the method refused to use (only `nls` rejects), ascending indices.
    pub rejected: Vec<usize>,
    /// Residual of every station, rejected ones included.
    pub per_station: Vec<StationResidual>,
    /// The 95 % error of a point `point_depth_m` in front of the camera after conversion to the base
    /// frame, metres (`nls` only: the closed-form methods have no error model).
    pub point_error_95: Option<f64>,
    /// For `nls`, the classic method it started from.
    pub start: Option<Method>,
}

impl Calibration {
    /// Camera -> flange (eye-in-hand), to use with [`crate::eye_in_hand`].
    pub fn camera_in_flange(&self) -> Option<Transform<Camera, Flange>> {
        (self.mode == Mode::EyeInHand).then(|| Transform::from_isometry(self.estimate.x))
    }

    /// Camera -> base (eye-to-hand), to use with [`crate::eye_to_hand`].
    pub fn camera_in_base(&self) -> Option<Transform<Camera, Base>> {
        (self.mode == Mode::EyeToHand).then(|| Transform::from_isometry(self.estimate.x))
    }

    /// Go when the 95 % point error is known and within `tolerance` (metres).
    pub fn go(&self, tolerance: f64) -> bool {
        self.point_error_95.is_some_and(|e| e <= tolerance)
    }
}

/// Every input value must be finite and every rotation a rotation: checked by the callers that parse
/// files; here only the non-finite case, which would poison every solver.
fn finite(stations: &[Station]) -> Result<(), Error> {
    for (i, s) in stations.iter().enumerate() {
        let ok = s
            .gripper_to_base
            .to_homogeneous()
            .iter()
            .all(|v| v.is_finite())
            && s.target_to_camera
                .to_homogeneous()
                .iter()
                .all(|v| v.is_finite());
        if !ok {
            return Err(Error::Numerical(format!(
                "station {i} has a non-finite value"
            )));
        }
    }
    Ok(())
}

/// Calibrates with one method after the degeneracy check.
pub fn calibrate(
    stations: &[Station],
    mode: Mode,
    method: Method,
    limits: &Limits,
    opts: &Options,
) -> Result<Calibration, Error> {
    finite(stations)?;
    let problem = Problem::new(mode, stations);
    degeneracy::check(&problem, limits)?;
    let (estimate, rejected, point_error_95, start) = match method.classic() {
        Some(solver) => (solver.solve(&problem, limits)?, Vec::new(), None, None),
        None => {
            let r = nls::refine(&problem, opts)?;
            (
                r.estimate,
                r.rejected,
                Some(r.point_error_95),
                Some(r.start),
            )
        }
    };
    Ok(Calibration {
        method,
        mode,
        estimate,
        rejected,
        per_station: quality::residuals(&problem, &estimate),
        point_error_95,
        start,
    })
}
