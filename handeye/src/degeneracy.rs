//! Refusing motion sets that cannot determine the hand-eye transform, before any solver runs.
//!
//! AX = XB needs at least two relative motions with non-parallel rotation axes (Tsai and Lenz 1989,
//! lemma II; Andreff et al. 2001, section 4): with a single axis direction, the rotation of `X` about it
//! and its translation along it are free, and every method returns an arbitrary value there. The check
//! uses the robot's motions, which are far less noisy than the camera's. Each motion `k` with angle
//! `theta_k` about axis `a_k` constrains the rotation in the plane perpendicular to `a_k`, with a weight
//! growing as `sin^2(theta_k / 2)`; the smallest eigenvalue of `sum w_k (I - a_k a_k^T)` over the total
//! weight is the mean `sin^2` of the angle between the axes and their common direction, the spread.

use crate::error::{Degeneracy, Error};
use crate::station::Problem;
use nalgebra::{Matrix3, Vector3};

/// The thresholds of the check.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Fewest stations (three give two independent motions).
    pub min_stations: usize,
    /// The largest relative rotation must reach this, degrees.
    pub min_rotation_deg: f64,
    /// The spread of the rotation axes about their common direction must reach this, degrees.
    pub min_axis_spread_deg: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            min_stations: 3,
            min_rotation_deg: 10.0,
            min_axis_spread_deg: 5.0,
        }
    }
}

/// What the check measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionSpread {
    /// The largest rotation between two stations, degrees.
    pub largest_rotation_deg: f64,
    /// The spread of the rotation axes, degrees.
    pub axis_spread_deg: f64,
    /// The common direction of the axes (the least constrained one), in the robot's motion frame.
    pub weakest_axis: Vector3<f64>,
}

/// Measures the robot's motions.
pub fn spread(problem: &Problem) -> MotionSpread {
    let mut info = Matrix3::zeros();
    let mut total = 0.0;
    let mut largest: f64 = 0.0;
    for m in problem.motions() {
        let w = m.a.rotation.scaled_axis();
        let theta = w.norm();
        largest = largest.max(theta);
        if theta < 1e-12 {
            continue;
        }
        let axis = w / theta;
        let weight = (theta / 2.0).sin().powi(2);
        info += (Matrix3::identity() - axis * axis.transpose()) * weight;
        total += weight;
    }
    if total == 0.0 {
        return MotionSpread {
            largest_rotation_deg: 0.0,
            axis_spread_deg: 0.0,
            weakest_axis: Vector3::z(),
        };
    }
    let eig = info.symmetric_eigen();
    let k = eig.eigenvalues.imin();
    let mean_sin2 = (eig.eigenvalues[k] / total).clamp(0.0, 1.0);
    MotionSpread {
        largest_rotation_deg: largest.to_degrees(),
        axis_spread_deg: mean_sin2.sqrt().asin().to_degrees(),
        weakest_axis: eig.eigenvectors.column(k).into_owned(),
    }
}

/// Refuses too few stations, too little rotation and parallel rotation axes.
pub fn check(problem: &Problem, limits: &Limits) -> Result<MotionSpread, Error> {
    if problem.len() < limits.min_stations.max(3) {
        return Err(Error::TooFewStations {
            have: problem.len(),
            need: limits.min_stations.max(3),
        });
    }
    let s = spread(problem);
    if s.largest_rotation_deg < limits.min_rotation_deg {
        return Err(Error::Degenerate(Degeneracy::TooLittleRotation {
            largest_deg: s.largest_rotation_deg,
            need_deg: limits.min_rotation_deg,
        }));
    }
    if s.axis_spread_deg < limits.min_axis_spread_deg {
        // Report the axis with its largest component positive, for a stable message.
        let a = s.weakest_axis;
        let a = if a[a.iamax()] < 0.0 { -a } else { a };
        return Err(Error::Degenerate(Degeneracy::ParallelAxes {
            spread_deg: s.axis_spread_deg,
            need_deg: limits.min_axis_spread_deg,
            axis: [a.x, a.y, a.z],
            frame: problem.mode.motion_frame(),
        }));
    }
    Ok(s)
}
