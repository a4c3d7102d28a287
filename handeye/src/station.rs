//! Calibration stations in OpenCV's conventions, and the one problem every solver sees.
//!
//! A station is what the user records at one robot pose: the gripper -> base pose from the controller and
//! the target -> camera pose from the board (OpenCV's `calibrateHandEye` inputs). Both set-ups reduce to
//! `H_i X C_i = W` with `W` constant: eye-in-hand (camera on the flange) has `H_i` = gripper -> base,
//! `X` = camera -> gripper and `W` = target -> base; eye-to-hand (camera fixed in the cell, board on the
//! flange) has `H_i` = base -> gripper, `X` = camera -> base and `W` = target -> gripper, which is
//! OpenCV's documented trick of passing the inverted robot poses.

use nalgebra::Isometry3;

/// Where the camera is mounted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Camera on the flange; the result is camera -> gripper.
    EyeInHand,
    /// Camera fixed in the cell, target on the flange; the result is camera -> base.
    EyeToHand,
}

impl Mode {
    /// The frame the result maps the camera into.
    pub fn result_frame(self) -> &'static str {
        match self {
            Mode::EyeInHand => "gripper",
            Mode::EyeToHand => "base",
        }
    }

    /// The frame the robot's relative rotation axes are expressed in (for the degeneracy message).
    pub fn motion_frame(self) -> &'static str {
        match self {
            Mode::EyeInHand => "gripper",
            Mode::EyeToHand => "base",
        }
    }
}

/// The name [`std::str::FromStr`] reads: `eye-in-hand` or `eye-to-hand`.
impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Mode::EyeInHand => "eye-in-hand",
            Mode::EyeToHand => "eye-to-hand",
        })
    }
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "eye-in-hand" => Ok(Mode::EyeInHand),
            "eye-to-hand" => Ok(Mode::EyeToHand),
            other => Err(format!(
                "unknown mode {other:?}: expected eye-in-hand or eye-to-hand"
            )),
        }
    }
}

/// One robot pose and the board pose the camera saw there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Station {
    /// Gripper (flange) -> base, from the robot controller.
    pub gripper_to_base: Isometry3<f64>,
    /// Target (board) -> camera, from PnP on the board image.
    pub target_to_camera: Isometry3<f64>,
}

/// The stations in the common form `H_i X C_i = W`.
#[derive(Clone, Debug)]
pub struct Problem {
    pub mode: Mode,
    /// `H_i`: gripper -> base (eye-in-hand) or base -> gripper (eye-to-hand).
    pub hand: Vec<Isometry3<f64>>,
    /// `C_i`: target -> camera.
    pub camera: Vec<Isometry3<f64>>,
}

/// One relative motion between stations `i < j`: `A X = X B` with `A = H_j^-1 H_i`, `B = C_j C_i^-1`
/// (OpenCV's `Hgij` and `Hcij`, Tsai and Lenz 1989, eqs. 6-7).
#[derive(Clone, Copy, Debug)]
pub struct Motion {
    pub i: usize,
    pub j: usize,
    pub a: Isometry3<f64>,
    pub b: Isometry3<f64>,
}

impl Problem {
    pub fn new(mode: Mode, stations: &[Station]) -> Self {
        let hand = stations
            .iter()
            .map(|s| match mode {
                Mode::EyeInHand => s.gripper_to_base,
                Mode::EyeToHand => s.gripper_to_base.inverse(),
            })
            .collect();
        let camera = stations.iter().map(|s| s.target_to_camera).collect();
        Self { mode, hand, camera }
    }

    pub fn len(&self) -> usize {
        self.hand.len()
    }

    pub fn is_empty(&self) -> bool {
        self.hand.is_empty()
    }

    /// The same problem without the stations in `drop` (sorted or not).
    pub fn without(&self, drop: &[usize]) -> Problem {
        let keep = |k: &usize| !drop.contains(k);
        Problem {
            mode: self.mode,
            hand: (0..self.len()).filter(keep).map(|k| self.hand[k]).collect(),
            camera: (0..self.len())
                .filter(keep)
                .map(|k| self.camera[k])
                .collect(),
        }
    }

    /// Every pair `i < j`, as OpenCV's `calibrateHandEye` builds them.
    pub fn motions(&self) -> Vec<Motion> {
        let mut out = Vec::with_capacity(self.len() * self.len().saturating_sub(1) / 2);
        for i in 0..self.len() {
            for j in i + 1..self.len() {
                out.push(Motion {
                    i,
                    j,
                    a: self.hand[j].inverse() * self.hand[i],
                    b: self.camera[j] * self.camera[i].inverse(),
                });
            }
        }
        out
    }
}
