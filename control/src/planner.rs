//! From measurements in the camera frame to an ordered list of reachable picks.
//!
//! Each target is converted to the base frame through `handeye` (the flange pose at capture composed
//! with the hand-eye transform, or the fixed camera mount), given an approach: the tool along the
//! configured approach direction, a pre-approach pose `standoff` back along it, and joint solutions
//! for both checked by the arm model, including the straight line between them. Targets that fail are
//! skipped with the reason; the rest are ordered per crop.

use crate::config::Order;
use drivers::arm::{ArmModel, Joints};
use handeye::{Base, Camera, Flange, Point, Transform};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use perception::Target3d;

/// How the controller believes the camera is mounted.
#[derive(Clone, Copy, Debug)]
pub enum HandEye {
    EyeInHand(Transform<Camera, Flange>),
    EyeToHand(Transform<Camera, Base>),
}

/// One target the arm will go for.
#[derive(Clone, Debug)]
pub struct PlannedTarget {
    /// Index of the measurement in the capture.
    pub measurement: usize,
    pub measured: Point<Base>,
    pub radius: f64,
    pub confidence: f64,
    /// TCP at the target and at the pre-approach point.
    pub target_pose: Isometry3<f64>,
    pub pre_pose: Isometry3<f64>,
    /// Joint solution at the pre-approach pose.
    pub q_pre: Joints,
}

/// A measurement the arm will not go for, and why.
#[derive(Clone, Debug)]
pub struct SkippedTarget {
    pub measured: Point<Base>,
    pub reason: String,
}

#[derive(Clone, Debug)]
pub struct Planner {
    pub model: ArmModel,
    pub hand_eye: HandEye,
    pub standoff: f64,
    /// Unit approach direction, base frame.
    pub approach: Vector3<f64>,
    pub order: Order,
    /// The safety supervisor's plausibility check of each target, where one runs.
    pub supervisor: Option<std::sync::Arc<crate::supervisor::Supervisor>>,
}

/// Samples for checking the straight approach line (one every ~2 mm of an 80 mm standoff).
const APPROACH_SAMPLES: usize = 40;
const MAX_JOINT_STEP_RAD: f64 = 0.15;

impl Planner {
    /// The tool orientation for the approach: tool z along the approach, tool y as close to straight
    /// down as the approach allows (so the camera under the wrist stays upright).
    pub fn tool_rotation(&self) -> UnitQuaternion<f64> {
        let z = self.approach;
        let down = -Vector3::z();
        let mut y = down - z * down.dot(&z);
        if y.norm() < 1e-6 {
            // Approaching vertically: any perpendicular will do.
            y = Vector3::x() - z * z.x;
        }
        let y = y.normalize();
        let x = y.cross(&z);
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            Matrix3::from_columns(&[x, y, z]),
        ))
    }

    /// TCP pose with the approach orientation at a base-frame position.
    pub fn tool_pose_at(&self, p: &Vector3<f64>) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(*p), self.tool_rotation())
    }

    /// Camera -> base at the moment of capture.
    pub fn camera_to_base(&self, flange_at_capture: &Isometry3<f64>) -> Transform<Camera, Base> {
        match &self.hand_eye {
            HandEye::EyeInHand(x) => {
                handeye::eye_in_hand(&Transform::from_isometry(*flange_at_capture), x)
            }
            HandEye::EyeToHand(t) => handeye::eye_to_hand(t),
        }
    }

    /// Converts, checks and orders the measurements of one capture.
    pub fn plan(
        &self,
        measurements: &[Target3d],
        flange_at_capture: &Isometry3<f64>,
        from: &Joints,
    ) -> (Vec<PlannedTarget>, Vec<SkippedTarget>) {
        let to_base = self.camera_to_base(flange_at_capture);
        let mut planned = Vec::new();
        let mut skipped = Vec::new();
        for (i, m) in measurements.iter().enumerate() {
            let in_camera = Point::<Camera>::from_point(m.centre);
            let measured = to_base.apply(&in_camera);
            let approach =
                self.approach_for(&measured, from)
                    .and_then(|a| match &self.supervisor {
                        Some(s) => s
                            .check_target(&in_camera, &a.0, &a.1)
                            .map(|()| a)
                            .map_err(|why| format!("safety supervisor: {why}")),
                        None => Ok(a),
                    });
            match approach {
                Ok((target_pose, pre_pose, q_pre)) => planned.push(PlannedTarget {
                    measurement: i,
                    measured,
                    radius: m.radius,
                    confidence: m.confidence,
                    target_pose,
                    pre_pose,
                    q_pre,
                }),
                Err(reason) => skipped.push(SkippedTarget { measured, reason }),
            }
        }
        let start = self.model.forward(from).translation.vector;
        (self.ordered(planned, start), skipped)
    }

    fn approach_for(
        &self,
        p: &Point<Base>,
        from: &Joints,
    ) -> Result<(Isometry3<f64>, Isometry3<f64>, Joints), String> {
        let target_pose = self.tool_pose_at(&p.coords());
        let pre_pose = self.tool_pose_at(&(p.coords() - self.approach * self.standoff));
        let q_pre = self
            .model
            .inverse(&pre_pose, from)
            .map_err(|e| format!("unreachable: pre-approach {e}"))?;
        self.model
            .linear_path(&q_pre, &target_pose, APPROACH_SAMPLES, MAX_JOINT_STEP_RAD)
            .map_err(|e| format!("unreachable: approach {e}"))?;
        Ok((target_pose, pre_pose, q_pre))
    }

    fn ordered(&self, mut targets: Vec<PlannedTarget>, start: Vector3<f64>) -> Vec<PlannedTarget> {
        match self.order {
            Order::TopDown => {
                targets.sort_by(|a, b| b.measured.coords().z.total_cmp(&a.measured.coords().z));
                targets
            }
            Order::NearestFirst => {
                let mut out = Vec::with_capacity(targets.len());
                let mut at = start;
                while !targets.is_empty() {
                    let (k, _) = targets
                        .iter()
                        .enumerate()
                        .map(|(k, t)| (k, (t.measured.coords() - at).norm()))
                        .min_by(|a, b| a.1.total_cmp(&b.1))
                        .unwrap_or((0, 0.0));
                    let t = targets.swap_remove(k);
                    at = t.measured.coords();
                    out.push(t);
                }
                out
            }
        }
    }
}

/// A 30 mm target measured at `p` (camera frame), for tests.
#[cfg(test)]
pub(crate) fn test_measurement(p: [f64; 3]) -> Target3d {
    Target3d {
        centre: nalgebra::Point3::from(p),
        radius: 0.03,
        covariance: Matrix3::zeros(),
        confidence: 1.0,
        method: "test",
        flags: vec![],
        points: 100,
        bbox: [0; 4],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn planner(order: Order) -> Planner {
        Planner {
            model: ArmModel::default_700mm(),
            hand_eye: HandEye::EyeToHand(Transform::identity()),
            standoff: 0.08,
            approach: Vector3::x(),
            order,
            supervisor: None,
        }
    }

    fn measurement(x: f64, y: f64, z: f64) -> Target3d {
        test_measurement([x, y, z])
    }

    #[test]
    fn tool_points_along_the_approach_with_y_down() {
        let p = planner(Order::TopDown);
        let r = p.tool_rotation();
        assert!((r * Vector3::z() - Vector3::x()).norm() < 1e-12);
        assert!((r * Vector3::y() + Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn unreachable_targets_are_skipped_with_a_reason_and_the_rest_ordered() {
        let p = planner(Order::TopDown);
        let from = p.model.home;
        // With an identity eye-to-hand mount, camera coordinates are base coordinates.
        let ms = [
            measurement(0.55, 0.0, 0.35),
            measurement(0.55, 0.1, 0.55),
            measurement(1.6, 0.0, 0.4),
        ];
        let (plan, skipped) = p.plan(&ms, &Isometry3::identity(), &from);
        assert_eq!(plan.len(), 2);
        assert_eq!(
            plan[0].measurement, 1,
            "top-down puts the higher target first"
        );
        assert_eq!(skipped.len(), 1);
        assert!(
            skipped[0].reason.starts_with("unreachable"),
            "{}",
            skipped[0].reason
        );
        let pre = plan[0].pre_pose.translation.vector;
        assert!((pre - Vector3::new(0.47, 0.1, 0.55)).norm() < 1e-12);
    }

    #[test]
    fn nearest_first_chains_from_the_tool() {
        let p = planner(Order::NearestFirst);
        let from = p.model.home;
        let tcp = p.model.forward(&from).translation.vector;
        let ms = [
            measurement(0.55, 0.25, 0.4),
            measurement(tcp.x, tcp.y - 0.05, tcp.z - 0.2),
            measurement(0.55, 0.1, 0.4),
        ];
        let (plan, _) = p.plan(&ms, &Isometry3::identity(), &from);
        let order: Vec<usize> = plan.iter().map(|t| t.measurement).collect();
        assert_eq!(order[0], 1);
        assert_eq!(order.len(), 3);
    }
}
