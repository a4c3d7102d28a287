//! The one kinematic model of the arm, shared by the controller, the emulated firmware and the tests.
//!
//! A six-axis arm with a parallel base and a spherical wrist, described by its OPW parameters and solved by
//! the `rs-opw-kinematics` crate (closed form, up to eight solutions). Every inverse solution is checked by
//! forward kinematics and against the joint limits (also at +-2 pi for the wide-range wrist joints), and
//! the one nearest the current joints is returned.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rs_opw_kinematics::glam::{DQuat, DVec3};
use rs_opw_kinematics::kinematic_traits::{Kinematics, Pose};
use rs_opw_kinematics::kinematics_impl::OPWKinematics;
use rs_opw_kinematics::parameters::opw_kinematics::Parameters;
use std::f64::consts::PI;
use std::sync::OnceLock;

use super::{ArmError, RejectCode};

/// Joint positions, radians, J1..J6.
pub type Joints = [f64; 6];

/// How one joint's drive counts position (CiA 402 position units): `counts = offset + q * counts_per_rad`.
/// A drive with an absolute encoder reports its joint's angle this way from power-up, so an arm of
/// such drives knows where it is without homing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriveScale {
    pub counts_per_rad: f64,
    /// Counts at the joint's zero.
    pub offset_counts: f64,
}

impl DriveScale {
    /// The drive's position for joint angle `q`, rounded to a count. The model file checks that
    /// every angle within the joint's limits fits an INTEGER32.
    pub fn counts(&self, q: f64) -> i32 {
        (self.offset_counts + q * self.counts_per_rad).round() as i32
    }

    /// The joint angle of a drive position.
    pub fn radians(&self, counts: i32) -> f64 {
        (f64::from(counts) - self.offset_counts) / self.counts_per_rad
    }
}

/// The box (base frame) the TCP may move in, with a keep-out cylinder around the base axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Workspace {
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
    /// No TCP position closer than this to the J1 axis (the arm's own column).
    pub min_radius: f64,
}

impl Workspace {
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
            && (p.x * p.x + p.y * p.y).sqrt() >= self.min_radius
    }
}

/// Why a pose has no usable joint solution.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum IkError {
    #[error("pose is outside the workspace")]
    OutsideWorkspace,
    #[error("pose is out of the arm's reach")]
    Unreachable,
    #[error("every solution violates a joint limit")]
    OutsideJointLimits,
}

impl From<IkError> for RejectCode {
    fn from(e: IkError) -> Self {
        match e {
            IkError::OutsideWorkspace => RejectCode::OutsideWorkspace,
            IkError::Unreachable => RejectCode::Unreachable,
            IkError::OutsideJointLimits => RejectCode::OutsideJointLimits,
        }
    }
}

/// The OPW geometry of an arm with a parallel base and a spherical wrist (Brandstoetter, Angerer and
/// Hofbaur, "An analytical solution of the inverse kinematics problem of industrial serial
/// manipulators with an ortho-parallel basis and a spherical wrist", 2014): link lengths in metres,
/// joint zero offsets in radians, and the sign that turns each joint's direction into the model's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OpwGeometry {
    pub a1: f64,
    pub a2: f64,
    pub b: f64,
    pub c1: f64,
    pub c2: f64,
    pub c3: f64,
    pub c4: f64,
    pub offsets: Joints,
    pub sign_corrections: [i8; 6],
}

impl OpwGeometry {
    /// The closed-form solver of this geometry. `rs-opw-kinematics` panics on an offset outside
    /// +-2 pi, so only a checked geometry (the model file's) may get here.
    pub(super) fn solver(&self) -> OPWKinematics {
        OPWKinematics::new(Parameters {
            a1: self.a1,
            a2: self.a2,
            b: self.b,
            c1: self.c1,
            c2: self.c2,
            c3: self.c3,
            c4: self.c4,
            offsets: self.offsets,
            sign_corrections: self.sign_corrections,
            dof: 6,
        })
    }
}

/// Geometry, limits and tool of an arm. Made only from a checked arm model file
/// ([`ArmModel::load`], [`ArmModel::parse`]; the file format is in [`super::model_file`]).
#[derive(Clone)]
pub struct ArmModel {
    /// What the file calls the arm, for messages and reports.
    pub name: String,
    pub(super) geometry: OpwGeometry,
    /// The solver of `geometry`.
    pub(super) kinematics: OPWKinematics,
    /// Lower and upper limit per joint, radians.
    pub joint_limits: [(f64, f64); 6],
    /// Per-joint velocity limit, rad/s.
    pub max_joint_velocity: Joints,
    /// Per-joint acceleration limit, rad/s^2.
    pub max_joint_acceleration: Joints,
    /// Flange -> TCP.
    pub tool: Isometry3<f64>,
    pub workspace: Workspace,
    /// Where the arm parks after homing.
    pub home: Joints,
    /// Per joint, how its servo drive counts (an arm of CANopen drives needs them; the serial
    /// controller does its own conversion).
    pub drive_scales: Option<[DriveScale; 6]>,
}

impl std::fmt::Debug for ArmModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ArmModel")
            .field("name", &self.name)
            .field("geometry", &self.geometry)
            .field("joint_limits", &self.joint_limits)
            .field("tool", &self.tool)
            .finish_non_exhaustive()
    }
}

/// Tolerance of the forward check of an inverse solution: 10 micrometres, 10 microradians.
const FK_CHECK_M: f64 = 1e-5;
const FK_CHECK_RAD: f64 = 1e-5;

/// The default arm's model file, embedded: the one copy of its numbers.
pub const ARM_700MM_TOML: &str = include_str!("../../models/arm_700mm.toml");

impl ArmModel {
    /// The default arm: a compact six-axis arm of about 700 mm reach (the class of the Borunte 0707A of
    /// the Camellia paper, 004). Its OPW geometry is that of the ABB IRB 1200-7/0.7 (ROS-Industrial
    /// parameters: c1 399.1 mm, c2 350 mm, c3 351 mm, a2 -42 mm, c4 82 mm), with a 120 mm gripper.
    /// Read from the embedded `drivers/models/arm_700mm.toml` ([`ARM_700MM_TOML`]) once.
    pub fn default_700mm() -> Self {
        static MODEL: OnceLock<ArmModel> = OnceLock::new();
        MODEL
            .get_or_init(|| {
                // The embedded file is checked by a test; failing here is a build defect, not bad input.
                Self::parse(ARM_700MM_TOML, "<embedded arm_700mm.toml>")
                    .expect("embedded arm_700mm.toml is valid")
            })
            .clone()
    }

    /// The OPW geometry the model solves with.
    pub fn geometry(&self) -> &OpwGeometry {
        &self.geometry
    }

    /// Flange pose (base frame) at joints `q`.
    pub fn forward_flange(&self, q: &Joints) -> Isometry3<f64> {
        from_pose(&self.kinematics.forward(q))
    }

    /// TCP pose (base frame) at joints `q`.
    pub fn forward(&self, q: &Joints) -> Isometry3<f64> {
        self.forward_flange(q) * self.tool
    }

    /// Which joint, if any, is outside its limits (or not finite).
    pub fn joint_violation(&self, q: &Joints) -> Option<usize> {
        (0..6).find(|&i| {
            let (lo, hi) = self.joint_limits[i];
            !(q[i].is_finite() && q[i] >= lo && q[i] <= hi)
        })
    }

    /// Checks a joint-move target as a controller must before moving: every joint within its limits
    /// and the TCP there inside the workspace.
    pub fn check_joint_target(&self, q: &Joints) -> Result<(), ArmError> {
        if let Some(j) = self.joint_violation(q) {
            return Err(ArmError::rejected(
                RejectCode::OutsideJointLimits,
                format!("J{} target {:.4} rad", j + 1, q[j]),
            ));
        }
        let tcp = self.forward(q).translation.vector;
        if !self.workspace.contains(&Point3::from(tcp)) {
            return Err(ArmError::rejected(
                RejectCode::OutsideWorkspace,
                format!("TCP would be at {:?} m", tcp.as_slice()),
            ));
        }
        Ok(())
    }

    /// The joint solution for TCP pose `tcp` nearest to `current`, checked by forward kinematics, within
    /// the joint limits, with the TCP inside the workspace.
    pub fn inverse(&self, tcp: &Isometry3<f64>, current: &Joints) -> Result<Joints, IkError> {
        if !self
            .workspace
            .contains(&Point3::from(tcp.translation.vector))
        {
            return Err(IkError::OutsideWorkspace);
        }
        let flange = tcp * self.tool.inverse();
        let target = to_pose(&flange);
        let mut solutions = self.kinematics.inverse_continuing(&target, current);
        solutions.extend(self.kinematics.inverse(&target));
        let mut found_any = false;
        let mut best: Option<(f64, Joints)> = None;
        for s in solutions {
            if s.iter().any(|v| !v.is_finite()) || !self.pose_matches(&s, &flange) {
                continue;
            }
            found_any = true;
            // Try each joint at its value and one turn either way, keeping the nearest in-limit angle.
            let mut q = s;
            let mut ok = true;
            for i in 0..6 {
                let (lo, hi) = self.joint_limits[i];
                let pick = [s[i], s[i] + 2.0 * PI, s[i] - 2.0 * PI]
                    .into_iter()
                    .filter(|v| *v >= lo && *v <= hi)
                    .min_by(|a, b| (a - current[i]).abs().total_cmp(&(b - current[i]).abs()));
                match pick {
                    Some(v) => q[i] = v,
                    None => {
                        ok = false;
                        break;
                    }
                }
            }
            if !ok {
                continue;
            }
            let d = joint_distance(&q, current);
            if best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, q));
            }
        }
        match best {
            Some((_, q)) => Ok(q),
            None if found_any => Err(IkError::OutsideJointLimits),
            None => Err(IkError::Unreachable),
        }
    }

    fn pose_matches(&self, q: &Joints, flange: &Isometry3<f64>) -> bool {
        let fk = self.forward_flange(q);
        (fk.translation.vector - flange.translation.vector).norm() < FK_CHECK_M
            && fk.rotation.angle_to(&flange.rotation) < FK_CHECK_RAD
    }

    /// Samples the straight TCP line from the pose at `from` to `to` and solves each sample continuously
    /// from the previous one. Fails if any sample leaves the workspace, has no solution, or needs a joint
    /// jump (a pass through a singularity or a configuration flip) larger than `max_step_rad`.
    pub fn linear_path(
        &self,
        from: &Joints,
        to: &Isometry3<f64>,
        samples: usize,
        max_step_rad: f64,
    ) -> Result<Vec<Joints>, IkError> {
        // The target itself first, so that a target outside the workspace or reach is reported as
        // such rather than as the first failing sample on the way.
        self.inverse(to, from)?;
        let start = self.forward(from);
        let mut q = *from;
        let mut path = Vec::with_capacity(samples + 1);
        path.push(q);
        for k in 1..=samples.max(1) {
            let s = k as f64 / samples.max(1) as f64;
            let pose = interpolate(&start, to, s);
            let next = self.inverse(&pose, &q)?;
            if joint_distance(&next, &q) > max_step_rad {
                return Err(IkError::Unreachable);
            }
            q = next;
            path.push(q);
        }
        Ok(path)
    }
}

/// Largest per-joint difference, radians.
pub fn joint_distance(a: &Joints, b: &Joints) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Straight-line position and slerped orientation between two poses, `s` in [0, 1].
pub fn interpolate(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    let r = a.rotation.slerp(&b.rotation, s);
    Isometry3::from_parts(Translation3::from(t), r)
}

fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    Pose::from_parts(
        DVec3::new(t.x, t.y, t.z),
        DQuat::from_xyzw(q.i, q.j, q.k, q.w),
    )
}

fn from_pose(p: &Pose) -> Isometry3<f64> {
    let t = p.translation;
    let r = p.rotation;
    Isometry3::from_parts(
        Translation3::new(t.x, t.y, t.z),
        UnitQuaternion::from_quaternion(Quaternion::new(r.w, r.x, r.y, r.z)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_in_limits(model: &ArmModel, rng: &mut ChaCha8Rng) -> Joints {
        let mut q = [0.0; 6];
        for (i, v) in q.iter_mut().enumerate() {
            let (lo, hi) = model.joint_limits[i];
            // Stay a little inside the limits and away from the wrist singularity (J5 = 0).
            *v = rng.random_range(lo * 0.9..hi * 0.9);
        }
        if q[4].abs() < 0.1 {
            q[4] = 0.3;
        }
        q
    }

    #[test]
    fn fk_ik_round_trip_over_random_reachable_poses() {
        let model = ArmModel::default_700mm();
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let mut checked = 0;
        for _ in 0..2000 {
            let q = random_in_limits(&model, &mut rng);
            let pose = model.forward(&q);
            if !model
                .workspace
                .contains(&Point3::from(pose.translation.vector))
            {
                continue;
            }
            // From a nearby start the nearest solution is the original configuration.
            let near = q.map(|v| v + 0.01);
            let back = model
                .inverse(&pose, &near)
                .expect("reachable by construction");
            let fk = model.forward(&back);
            assert!((fk.translation.vector - pose.translation.vector).norm() < 1e-6);
            assert!(fk.rotation.angle_to(&pose.rotation) < 1e-6);
            assert!(joint_distance(&back, &q) < 1e-6, "{q:?} -> {back:?}");
            checked += 1;
        }
        assert!(
            checked > 300,
            "only {checked} random poses were in the workspace"
        );
    }

    #[test]
    fn unreachable_and_out_of_workspace_are_told_apart() {
        let model = ArmModel::default_700mm();
        let far = Isometry3::translation(0.88, 0.6, 1.0);
        assert_eq!(model.inverse(&far, &model.home), Err(IkError::Unreachable));
        let outside = Isometry3::translation(2.0, 0.0, 0.5);
        assert_eq!(
            model.inverse(&outside, &model.home),
            Err(IkError::OutsideWorkspace)
        );
    }

    #[test]
    fn joint_limits_are_reported_per_joint() {
        let model = ArmModel::default_700mm();
        let mut q = model.home;
        assert_eq!(model.joint_violation(&q), None);
        q[2] = 3.0;
        assert_eq!(model.joint_violation(&q), Some(2));
        q[2] = f64::NAN;
        assert_eq!(model.joint_violation(&q), Some(2));
    }

    #[test]
    fn linear_path_ends_at_the_target() {
        let model = ArmModel::default_700mm();
        let start = model.home;
        let target = model.forward(&start) * Isometry3::translation(0.0, 0.05, 0.08);
        let path = model.linear_path(&start, &target, 50, 0.2).unwrap();
        let end = model.forward(path.last().unwrap());
        assert!((end.translation.vector - target.translation.vector).norm() < 1e-6);
    }
}
