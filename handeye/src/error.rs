//! What can go wrong in a calibration, each case with the motion or input that would fix it.

use std::fmt;

/// Why a calibration refuses to give an answer.
#[derive(Clone, Debug, PartialEq)]
pub enum Error {
    /// Fewer stations than a solution needs.
    TooFewStations { have: usize, need: usize },
    /// Fewer point pairs than a registration needs.
    TooFewPoints { have: usize, need: usize },
    /// The stations cannot determine the transform: the answer would be arbitrary in some direction.
    Degenerate(Degeneracy),
    /// A solver met a numerical failure (for example a non-finite input).
    Numerical(String),
}

/// The kinds of degenerate motion sets (Tsai and Lenz 1989, section III; Andreff et al. 2001, section 4).
#[derive(Clone, Debug, PartialEq)]
pub enum Degeneracy {
    /// The largest rotation between any two stations is below the limit: the translation is unobservable.
    TooLittleRotation { largest_deg: f64, need_deg: f64 },
    /// All relative rotation axes lie near one direction: the rotation about it and the translation along
    /// it are unobservable.
    ParallelAxes {
        spread_deg: f64,
        need_deg: f64,
        axis: [f64; 3],
        frame: &'static str,
    },
}

impl fmt::Display for Degeneracy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Degeneracy::TooLittleRotation {
                largest_deg,
                need_deg,
            } => write!(
                f,
                "degenerate motion: the largest rotation between two stations is {largest_deg:.2} deg \
                 (need at least {need_deg:.0} deg); rotate the flange by 30 deg or more between \
                 stations, about at least two different axes"
            ),
            Degeneracy::ParallelAxes {
                spread_deg,
                need_deg,
                axis,
                frame,
            } => {
                let perp = perpendicular(axis);
                write!(
                    f,
                    "degenerate motion: every rotation between stations is about nearly the same axis \
                     ({:.3}, {:.3}, {:.3}) in the {frame} frame (spread {spread_deg:.2} deg, need at \
                     least {need_deg:.0} deg); add stations that rotate the flange about an axis \
                     perpendicular to it, e.g. ({:.3}, {:.3}, {:.3})",
                    axis[0], axis[1], axis[2], perp[0], perp[1], perp[2]
                )
            }
        }
    }
}

/// A unit vector perpendicular to `a`, the one nearest the coordinate axis `a` has least of.
fn perpendicular(a: &[f64; 3]) -> [f64; 3] {
    let a = nalgebra::Vector3::from(*a);
    let k = a.iamin();
    let mut e = nalgebra::Vector3::zeros();
    e[k] = 1.0;
    let p = (e - a * a.dot(&e)).normalize();
    [p.x, p.y, p.z]
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::TooFewStations { have, need } => write!(
                f,
                "too few stations: {have} given, at least {need} needed (record more robot poses, \
                 each rotated from the others about a different axis)"
            ),
            Error::TooFewPoints { have, need } => write!(
                f,
                "too few point pairs: {have} given, at least {need} needed (touch more points, not all \
                 on one line)"
            ),
            Error::Degenerate(d) => d.fmt(f),
            Error::Numerical(m) => write!(f, "numerical failure: {m}"),
        }
    }
}

impl std::error::Error for Error {}
