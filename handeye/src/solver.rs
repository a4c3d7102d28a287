//! The one interface every hand-eye method sits behind, and the list of methods.

use crate::classic::{Andreff, Daniilidis, Horaud, Li, ParkMartin, Shah, TsaiLenz};
use crate::degeneracy::{self, Limits};
use crate::error::Error;
use crate::station::Problem;
use nalgebra::Isometry3;

/// The unknowns of `H_i X C_i = W`: `X` (camera -> gripper, or camera -> base eye-to-hand) and `W`
/// (target -> base, or target -> gripper eye-to-hand).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    pub x: Isometry3<f64>,
    pub w: Isometry3<f64>,
}

/// A hand-eye method.
pub trait Solver {
    /// The method's name on the command line (`tsai`, `park`, ...).
    fn name(&self) -> &'static str;

    /// Solves a problem that has passed [`degeneracy::check`].
    fn estimate(&self, problem: &Problem) -> Result<Estimate, Error>;

    /// Refuses degenerate motion sets, then solves.
    fn solve(&self, problem: &Problem, limits: &Limits) -> Result<Estimate, Error> {
        degeneracy::check(problem, limits)?;
        let e = self.estimate(problem)?;
        let finite = e.x.to_homogeneous().iter().all(|v| v.is_finite())
            && e.w.to_homogeneous().iter().all(|v| v.is_finite());
        if !finite {
            return Err(Error::Numerical(format!(
                "{} gave a non-finite transform",
                self.name()
            )));
        }
        Ok(e)
    }
}

/// Every method the `--method` option names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    Nls,
    Tsai,
    Park,
    Horaud,
    Andreff,
    Daniilidis,
    Shah,
    Li,
}

impl Method {
    /// The seven closed-form methods, in the order of OpenCV's enums (AX = XB, then AX = ZB).
    pub const CLASSIC: [Method; 7] = [
        Method::Tsai,
        Method::Park,
        Method::Horaud,
        Method::Andreff,
        Method::Daniilidis,
        Method::Shah,
        Method::Li,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Method::Nls => "nls",
            Method::Tsai => "tsai",
            Method::Park => "park",
            Method::Horaud => "horaud",
            Method::Andreff => "andreff",
            Method::Daniilidis => "daniilidis",
            Method::Shah => "shah",
            Method::Li => "li",
        }
    }

    /// The closed-form solver of a classic method; `None` for `nls`, which is [`crate::nls`].
    pub fn classic(self) -> Option<Box<dyn Solver>> {
        Some(match self {
            Method::Nls => return None,
            Method::Tsai => Box::new(TsaiLenz),
            Method::Park => Box::new(ParkMartin),
            Method::Horaud => Box::new(Horaud),
            Method::Andreff => Box::new(Andreff),
            Method::Daniilidis => Box::new(Daniilidis),
            Method::Shah => Box::new(Shah),
            Method::Li => Box::new(Li),
        })
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        std::iter::once(Method::Nls)
            .chain(Method::CLASSIC)
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                format!(
                    "unknown method {s:?}: expected one of nls, tsai, park, horaud, andreff, \
                     daniilidis, shah, li"
                )
            })
    }
}
