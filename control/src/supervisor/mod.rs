//! The safety supervisor: what stands between the planner and the arm (issue 15).
//!
//! Every command to the arm passes [`SupervisedArm`], which can refuse it. The checks, each in its
//! own module:
//!
//! - [`envelope`]: the whole path of a move, every sample, keeps the tool sphere and (eye-in-hand) the
//!   camera sphere inside the workspace box and out of the keep-out boxes;
//! - [`speed`]: the speed a move gets, capped for joints, for the TCP, and in reduced speed mode at
//!   ISO 10218-1's 250 mm/s;
//! - [`target`]: a measurement is a plausible fruit and its approach poses are inside the envelope;
//! - [`hand_eye`]: a hand-eye calibration is near the bracket as designed;
//! - [`liveness`]: the arm's state and the camera's frames keep coming, or a protective stop.
//!
//! All of it is pure and deterministic: no threads, no clocks (time is an argument).
//!
//! The runner builds one [`Supervisor`] from the `[safety]` section ([`SafetyConfig`]), checks the
//! hand-eye transform, wraps the arm in a [`SupervisedArm`], asks [`Supervisor::check_target`] for
//! each planned target and feeds a [`Liveness`] every tick.

pub mod arm;
pub mod config;
pub mod envelope;
pub mod geometry;
pub mod hand_eye;
pub mod liveness;
pub mod speed;
pub mod target;

pub use arm::{SupervisedArm, SupervisorStats};
pub use config::SafetyConfig;
pub use envelope::{Envelope, Violation};
pub use hand_eye::{HandEyeBounds, HandEyeError};
pub use liveness::{Liveness, Verdict};
pub use speed::{CapRule, Capped, SpeedCaps};
pub use target::TargetVolume;

use crate::config::ConfigError;
use drivers::arm::ArmModel;
use geometry::{Aabb, BodySphere, KeepOut};
use handeye::Mode;
use handeye::Mount;
use handeye::{Camera, Point};
use nalgebra::{Isometry3, Point3, Vector3};

/// Every check, in SI units, built from a validated `[safety]` section.
#[derive(Clone, Debug)]
pub struct Supervisor {
    envelope: Envelope,
    speed: SpeedCaps,
    target: TargetVolume,
    hand_eye: HandEyeBounds,
}

impl Supervisor {
    /// Validates `cfg` (read from `file`) and builds the checks for `model`. With an eye-in-hand
    /// `mount` the camera sphere rides on the flange at the nominal bracket pose
    /// (`safety.hand_eye.nominal`): the camera's body is where the bracket holds it, whatever a
    /// calibration says of its optical frame (which [`Supervisor::check_hand_eye`] keeps near it).
    /// The supervisor of a run's configuration: its `[safety]` section, required, since every motion
    /// of `harvester sim` and `harvester run` passes it; `reduced_speed` holds the run to ISO
    /// 10218-1's reduced speed whatever the section says.
    pub fn for_run(
        cfg: &crate::config::Config,
        model: &ArmModel,
        reduced_speed: bool,
    ) -> Result<Self, ConfigError> {
        let mut safety = cfg.safety.clone().ok_or_else(|| ConfigError::Invalid {
            file: cfg.source.clone(),
            field: "safety".into(),
            value: "missing".into(),
            why: "every motion passes the safety supervisor: give its [safety] limits".into(),
        })?;
        safety.reduced_speed |= reduced_speed;
        Self::new(&safety, &cfg.source, model.clone(), cfg.camera.mount)
    }

    pub fn new(
        cfg: &SafetyConfig,
        file: &str,
        model: ArmModel,
        mount: Mode,
    ) -> Result<Self, ConfigError> {
        cfg.validate(file)?;
        let m = |v: [f64; 3]| Vector3::from(v) * 1e-3;
        let sphere = |s: &config::SphereMm| BodySphere {
            centre: Point3::from(m(s.centre_mm)),
            radius: s.radius_mm * 1e-3,
        };
        let nominal = cfg.hand_eye.nominal.isometry();
        let camera = match mount {
            Mode::EyeInHand => Some((sphere(&cfg.camera_sphere), nominal)),
            Mode::EyeToHand => None,
        };
        let envelope = Envelope::new(
            model,
            Aabb {
                min: m(cfg.workspace.min_mm),
                max: m(cfg.workspace.max_mm),
            },
            cfg.keep_out
                .iter()
                .map(|k| KeepOut {
                    name: k.name.clone(),
                    region: Aabb {
                        min: m(k.min_mm),
                        max: m(k.max_mm),
                    },
                })
                .collect(),
            sphere(&cfg.tool_sphere),
            camera,
        );
        Ok(Self {
            envelope,
            speed: SpeedCaps {
                max_tcp: cfg.max_tcp_speed_mm_s * 1e-3,
                max_joint: cfg.max_joint_speed_deg_s.to_radians(),
                reduced: cfg
                    .reduced_speed
                    .then_some(cfg.reduced_tcp_speed_mm_s * 1e-3),
            },
            target: TargetVolume {
                near: cfg.target_depth_mm[0] * 1e-3,
                far: cfg.target_depth_mm[1] * 1e-3,
                max_off_axis: cfg.target_max_off_axis_deg.to_radians(),
            },
            hand_eye: HandEyeBounds {
                nominal,
                max_offset: cfg.hand_eye.max_offset_mm * 1e-3,
                max_rotation: cfg.hand_eye.max_rotation_deg.to_radians(),
            },
        })
    }

    pub fn envelope(&self) -> &Envelope {
        &self.envelope
    }

    pub fn speed(&self) -> &SpeedCaps {
        &self.speed
    }

    /// One measurement the planner made a target of: `in_camera` as measured (`Target3d::centre`),
    /// and the planned TCP poses at the target and the pre-approach point. `Err` is the reason to
    /// record it as skipped.
    pub fn check_target(
        &self,
        in_camera: &Point<Camera>,
        target_pose: &Isometry3<f64>,
        pre_pose: &Isometry3<f64>,
    ) -> Result<(), String> {
        self.target
            .check(&self.envelope, in_camera, target_pose, pre_pose)
    }

    /// The hand-eye transform the run will convert targets with, read from `file`.
    pub fn check_hand_eye(&self, hand_eye: &Mount, file: &str) -> Result<(), HandEyeError> {
        self.hand_eye.check(hand_eye, file)
    }
}

/// What the supervisor's tests share: the example `[safety]` section on the 700 mm arm.
#[cfg(test)]
pub(crate) mod testing {
    use super::*;
    use nalgebra::{Matrix3, Rotation3, UnitQuaternion};

    pub(crate) use super::config::tests::example;

    pub(crate) fn supervisor(cfg: &SafetyConfig, mount: Mode) -> Supervisor {
        Supervisor::new(cfg, "example.toml", ArmModel::default_700mm(), mount).unwrap()
    }

    /// `cfg` with one more keep-out box, millimetres.
    pub(crate) fn with_keep_out(
        mut cfg: SafetyConfig,
        name: &str,
        min_mm: [f64; 3],
        max_mm: [f64; 3],
    ) -> SafetyConfig {
        cfg.keep_out.push(config::KeepOutMm {
            name: name.to_string(),
            min_mm,
            max_mm,
        });
        cfg
    }

    /// The planner's approach pose at `p` metres: the tool along +x, its y straight down.
    pub(crate) fn tool_pose(p: [f64; 3]) -> Isometry3<f64> {
        let r = Matrix3::from_columns(&[-Vector3::y(), -Vector3::z(), Vector3::x()]);
        Isometry3::from_parts(
            Vector3::from(p).into(),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
        )
    }

    /// The joints of `pose` nearest home.
    pub(crate) fn joints_at(pose: &Isometry3<f64>) -> drivers::arm::Joints {
        let model = ArmModel::default_700mm();
        model.inverse(pose, &model.home).unwrap()
    }
}
