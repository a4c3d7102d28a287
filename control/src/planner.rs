//! From measurements in the camera frame to an ordered list of reachable picks.
//!
//! Each target is converted to the base frame through `handeye` (the flange pose at capture composed
//! with the hand-eye transform, or the fixed camera mount), given an approach: the tool along the
//! configured approach direction, a pre-approach pose `standoff` back along it, and joint solutions
//! for both checked by the arm model, including the straight line between them. Targets that fail are
//! skipped with the reason; the rest are ordered per crop. Where the run re-measures
//! ([`crate::remeasure`]), each target also gets the view it is looked at again from, and the
//! second look's estimate is fused into a new approach.

use crate::config::Order;
use crate::remeasure::{DISCREPANCY_SIGMA, Estimate, Policy, Remeasured, nearest};
use drivers::arm::{ArmModel, Joints};
use handeye::{Base, Camera, Mount, Point, Transform};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use perception::Target3d;

/// One target the arm will go for.
#[derive(Clone, Debug)]
pub struct PlannedTarget {
    /// Index of the measurement in the capture.
    pub measurement: usize,
    pub measured: Point<Base>,
    /// The measurement's covariance, base frame (m²).
    pub covariance: Matrix3<f64>,
    pub radius: f64,
    pub confidence: f64,
    /// TCP at the target and at the pre-approach point.
    pub target_pose: Isometry3<f64>,
    pub pre_pose: Isometry3<f64>,
    /// Joint solution at the pre-approach pose.
    pub q_pre: Joints,
    /// Where the camera looks at the target again from, where the run re-measures and a view exists.
    pub view: Option<View>,
    /// The view from the other side of the target, where one is in reach: looked from when the
    /// first does not see the target again (a leaf, a neighbour or a glare in the way from there).
    pub other_view: Option<View>,
    /// What the second look found; `None` where the run does not re-measure (or has not yet).
    pub remeasured: Option<Remeasured>,
}

/// The pose the target is looked at again from, and where its camera should see the target.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    pub pose: Isometry3<f64>,
    pub q: Joints,
    /// The scan's estimate in the camera's frame at this pose: where the second look searches.
    pub expected: Point<Camera>,
}

/// What follows a second look at a target.
#[derive(Clone, Debug, PartialEq)]
pub enum AfterLook {
    /// On to the pre-approach, for the fused estimate or, not seen again, the scan's.
    Approach,
    /// Not seen from the first view: to the other view (now the target's `view`) and look again.
    LookAgain,
    /// Not to be approached, for this reason.
    Skip(String),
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
    /// How the controller believes the camera is mounted (the hand-eye result it was given).
    pub hand_eye: Mount,
    pub standoff: f64,
    /// Unit approach direction, base frame.
    pub approach: Vector3<f64>,
    pub order: Order,
    /// The safety supervisor's plausibility check of each target, where one runs.
    pub supervisor: Option<std::sync::Arc<crate::supervisor::Supervisor>>,
    /// How each target is looked at again from its standoff; `None`: it is not.
    pub remeasure: Option<Policy>,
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
        self.hand_eye
            .camera_to_base(&Transform::from_isometry(*flange_at_capture))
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
            match self.checked_approach(&measured, &in_camera, from) {
                Ok((target_pose, pre_pose, q_pre)) => {
                    let (view, other_view, remeasured) = match &self.remeasure {
                        None => (None, None, None),
                        Some(policy) => {
                            match self.views_for(&measured, &pre_pose, &q_pre, policy) {
                                Ok((v, other)) => (Some(v), other, None),
                                Err(why) => (
                                    None,
                                    None,
                                    Some(Remeasured::Unavailable(format!("no view: {why}"))),
                                ),
                            }
                        }
                    };
                    planned.push(PlannedTarget {
                        measurement: i,
                        measured,
                        covariance: to_base.apply_covariance(&m.covariance),
                        radius: m.radius,
                        confidence: m.confidence,
                        target_pose,
                        pre_pose,
                        q_pre,
                        view,
                        other_view,
                        remeasured,
                    })
                }
                Err(reason) => skipped.push(SkippedTarget { measured, reason }),
            }
        }
        let start = self.model.forward(from).translation.vector;
        (self.ordered(planned, start), skipped)
    }

    /// The approach to `p` (seen at `in_camera`), checked for reach and by the supervisor.
    fn checked_approach(
        &self,
        p: &Point<Base>,
        in_camera: &Point<Camera>,
        from: &Joints,
    ) -> Result<(Isometry3<f64>, Isometry3<f64>, Joints), String> {
        self.approach_for(p, from)
            .and_then(|a| match &self.supervisor {
                Some(s) => s
                    .check_target(in_camera, &a.0, &a.1)
                    .map(|()| a)
                    .map_err(|why| format!("safety supervisor: {why}")),
                None => Ok(a),
            })
    }

    /// The views of the target at `p`: the pre-approach pose orbited about the vertical line through
    /// the target by the policy's turn, first towards the arm's mid-plane, then the other way, each
    /// raised or lowered until the camera is level with the target; those in reach, the first to
    /// look from and the other where the first does not see the target again. The camera keeps its
    /// horizontal distance and its level, and sees the target in the middle of the image, away
    /// from the edges that cut its neighbours: the localisers assume an upright target in the
    /// image (the sugarcane node's upright cylinder), so a view that pitched the camera to centre
    /// the target would bias them. The turn is what makes the two looks differ in orientation,
    /// without which a hand-eye translation error could not show; about the vertical it shows
    /// every error but one along the vertical ([`crate::remeasure`]).
    pub fn views_for(
        &self,
        p: &Point<Base>,
        pre_pose: &Isometry3<f64>,
        q_pre: &Joints,
        policy: &Policy,
    ) -> Result<(View, Option<View>), String> {
        if matches!(self.hand_eye, Mount::EyeToHand(_)) {
            return Err("the camera is fixed in the cell".into());
        }
        let towards_middle = if p.coords().y > 0.0 { 1.0 } else { -1.0 };
        let mut why = String::new();
        let mut views = Vec::new();
        // No turn, one view: the other side would be the same pose.
        let sides = if policy.view_turn == 0.0 { 1 } else { 2 };
        for side in [towards_middle, -towards_middle].into_iter().take(sides) {
            let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), side * policy.view_turn);
            let orbited = Isometry3::rotation_wrt_point(turn, p.point()) * pre_pose;
            let camera = self.camera_to_base(&(orbited * self.model.tool.inverse()));
            let lift = p.coords().z - camera.apply(&Point::new(0.0, 0.0, 0.0)).coords().z;
            let pose = Translation3::new(0.0, 0.0, lift) * orbited;
            match self.model.inverse(&pose, q_pre) {
                Ok(q) => {
                    let camera = self.camera_to_base(&(pose * self.model.tool.inverse()));
                    let expected = camera.inverse().apply(p);
                    views.push(View { pose, q, expected });
                }
                Err(e) => why = format!("unreachable: {e}"),
            }
        }
        let mut views = views.into_iter();
        match views.next() {
            Some(first) => Ok((first, views.next())),
            None => Err(why),
        }
    }

    /// The target after its second look: `seen` are the measurements of the capture from its view
    /// (flange and joints at that capture). The nearest within the target's radius is compared and
    /// fused with the scan's estimate ([`crate::remeasure`]), and the approach planned again to the
    /// fused point from where the arm is. Also returns what comes next ([`AfterLook`]): the target
    /// must be skipped where the estimates disagree (beyond [`DISCREPANCY_SIGMA`]) by more than the
    /// policy's limit, or the fused point cannot be approached. A difference the two estimates' own
    /// uncertainty explains is noise, and the fused point the best estimate there is, however far
    /// apart they are; one they cannot explain means one look is wrong, and going in could hit the
    /// plant. A target not seen again is looked at from its other view where it has one; not seen
    /// from either, it keeps the scan's estimate and approach.
    pub fn remeasure(
        &self,
        t: &PlannedTarget,
        seen: &[Target3d],
        flange_at_capture: &Isometry3<f64>,
        from: &Joints,
    ) -> (PlannedTarget, AfterLook) {
        let mut out = t.clone();
        let Some(policy) = &self.remeasure else {
            return (out, AfterLook::Approach);
        };
        let to_base = self.camera_to_base(flange_at_capture);
        let estimates: Vec<Estimate> = seen
            .iter()
            .map(|m| Estimate {
                point: to_base.apply(&Point::from_point(m.centre)),
                covariance: to_base.apply_covariance(&m.covariance),
            })
            .collect();
        let first = Estimate {
            point: t.measured,
            covariance: t.covariance,
        };
        let gate = t.radius.max(2.0 * policy.skip_beyond);
        let comparison = nearest(&t.measured, gate, &estimates)
            .ok_or("not seen from the standoff")
            .and_then(|k| {
                policy
                    .compare(&first, &estimates[k])
                    .ok_or("a covariance is not finite")
            });
        let c = match comparison {
            Ok(c) => c,
            Err(why) => {
                if let Some(other) = out.other_view.take() {
                    out.view = Some(other);
                    return (out, AfterLook::LookAgain);
                }
                out.remeasured = Some(Remeasured::Unavailable(why.into()));
                return (out, AfterLook::Approach);
            }
        };
        let difference = c.difference.norm();
        out.remeasured = Some(Remeasured::Fused {
            scan: t.measured,
            correction: c.fused.point.coords() - t.measured.coords(),
            difference,
            sigma: c.sigma,
        });
        if c.sigma > DISCREPANCY_SIGMA && difference > policy.skip_beyond {
            let why = format!(
                "re-measure: the scan and the standoff differ by {:.1} mm ({:.1} sigma), beyond {:.1} mm",
                difference * 1e3,
                c.sigma,
                policy.skip_beyond * 1e3
            );
            return (out, AfterLook::Skip(why));
        }
        let in_camera = to_base.inverse().apply(&c.fused.point);
        match self.checked_approach(&c.fused.point, &in_camera, from) {
            Ok((target_pose, pre_pose, q_pre)) => {
                out.measured = c.fused.point;
                out.covariance = c.fused.covariance;
                out.target_pose = target_pose;
                out.pre_pose = pre_pose;
                out.q_pre = q_pre;
                (out, AfterLook::Approach)
            }
            Err(why) => (out, AfterLook::Skip(format!("re-measured: {why}"))),
        }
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
            hand_eye: Mount::EyeToHand(Transform::identity()),
            standoff: 0.08,
            approach: Vector3::x(),
            order,
            supervisor: None,
            remeasure: None,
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

    const POLICY: Policy = Policy {
        skip_beyond: 0.005,
        pose_sigma: 0.0005,
        view_turn: 0.35,
    };

    /// A planner for a camera 100 mm below and behind the flange, believed at `mount`.
    fn eye_in_hand(mount: Isometry3<f64>) -> Planner {
        Planner {
            hand_eye: Mount::EyeInHand(Transform::from_isometry(mount)),
            remeasure: Some(POLICY),
            ..planner(Order::TopDown)
        }
    }

    const TRUE_MOUNT: [f64; 3] = [0.0, 0.1, -0.1];

    /// What the camera, truly at [`TRUE_MOUNT`], measures of `p` with the flange at `flange`.
    fn measured_from(flange: &Isometry3<f64>, p: &Vector3<f64>) -> Target3d {
        let camera = flange * Isometry3::translation(TRUE_MOUNT[0], TRUE_MOUNT[1], TRUE_MOUNT[2]);
        let c = camera.inverse() * nalgebra::Point3::from(*p);
        test_measurement([c.x, c.y, c.z])
    }

    fn scan(p: &Planner) -> (Joints, Isometry3<f64>) {
        let pose = p.tool_pose_at(&Vector3::new(0.3, 0.0, 0.56));
        let q = p.model.inverse(&pose, &p.model.home).unwrap();
        (q, p.model.forward_flange(&q))
    }

    #[test]
    fn a_turned_view_has_a_mirror_on_the_far_side_and_an_unturned_one_none() {
        let [x, y, z] = TRUE_MOUNT;
        let p = eye_in_hand(Isometry3::translation(x, y, z));
        let (q, flange) = scan(&p);
        let truth = Vector3::new(0.55, -0.05, 0.45);
        let (plan, _) = p.plan(&[measured_from(&flange, &truth)], &flange, &q);
        let t = &plan[0];
        let (first, other) = (t.view.unwrap(), t.other_view.unwrap());
        let turn = |v: &View| (v.pose.rotation * t.pre_pose.rotation.inverse()).scaled_axis();
        assert!((turn(&first) + turn(&other)).norm() < 1e-12);
        assert!((turn(&first).norm() - POLICY.view_turn).abs() < 1e-12);
        let straight = Policy {
            view_turn: 0.0,
            ..POLICY
        };
        let (_, none) = p
            .views_for(&t.measured, &t.pre_pose, &t.q_pre, &straight)
            .unwrap();
        assert_eq!(none, None);
    }

    #[test]
    fn the_view_orbits_the_target_with_the_camera_level_with_it_at_its_distance() {
        let [x, y, z] = TRUE_MOUNT;
        let p = eye_in_hand(Isometry3::translation(x, y, z));
        let (q, flange) = scan(&p);
        for truth in [
            Vector3::new(0.55, 0.05, 0.45),
            Vector3::new(0.55, -0.12, 0.38),
        ] {
            let (plan, skipped) = p.plan(&[measured_from(&flange, &truth)], &flange, &q);
            assert!(skipped.is_empty(), "{skipped:?}");
            let t = &plan[0];
            let view = t.view.expect("a view");
            let camera = |tcp: &Isometry3<f64>| p.camera_to_base(&(tcp * p.model.tool.inverse()));
            let (at_pre, at_view) = (camera(&t.pre_pose), camera(&view.pose));
            let centre = |c: &Transform<Camera, Base>| c.apply(&Point::new(0.0, 0.0, 0.0)).coords();
            let (c_pre, c_view) = (centre(&at_pre), centre(&at_view));
            let target = t.measured.coords();
            let horizontal = |v: Vector3<f64>| Vector3::new(v.x, v.y, 0.0).norm();
            assert!((horizontal(c_view - target) - horizontal(c_pre - target)).abs() < 1e-12);
            assert!(
                (c_view.z - target.z).abs() < 1e-12,
                "the camera is level with the target"
            );
            // Level, the target on the optical axis (this bracket looks along the tool).
            assert!(at_view.apply_vector(&Vector3::x()).z.abs() < 1e-12);
            let seen = at_view.inverse().apply(&t.measured).coords();
            assert!(seen.x.abs() < 1e-9 && seen.y.abs() < 1e-9, "{seen}");
            assert!((view.expected.coords() - seen).norm() < 1e-12);
            // Turned by the policy's angle about the vertical, towards the arm's mid-plane.
            let turn = view.pose.rotation * t.pre_pose.rotation.inverse();
            assert!((turn.angle() - POLICY.view_turn).abs() < 1e-12);
            let axis = turn.axis().unwrap().into_inner();
            assert!((axis.z.abs() - 1.0).abs() < 1e-12);
            assert!((c_view.y - c_pre.y) * truth.y < 0.0, "{c_view} {c_pre}");
            let reached = p.model.forward(&view.q);
            assert!((reached.translation.vector - view.pose.translation.vector).norm() < 1e-9);
        }
        let fixed = planner(Order::TopDown);
        let t = Point::new(0.55, 0.0, 0.4);
        let pre = fixed.tool_pose_at(&Vector3::new(0.47, 0.0, 0.4));
        assert!(
            fixed
                .views_for(&t, &pre, &fixed.model.home, &POLICY)
                .is_err()
        );
    }

    #[test]
    fn a_hand_eye_translation_error_shows_between_the_two_looks_except_along_the_turn_axis() {
        let truth = Vector3::new(0.55, 0.05, 0.45);
        for (axis, shows) in [(0, true), (1, false), (2, true)] {
            let mut believed = Vector3::from(TRUE_MOUNT);
            believed[axis] += 0.020;
            let p = eye_in_hand(Isometry3::translation(believed.x, believed.y, believed.z));
            let (q, flange) = scan(&p);
            let (plan, _) = p.plan(&[measured_from(&flange, &truth)], &flange, &q);
            let t = &plan[0];
            let view = t.view.unwrap();
            let at_view = view.pose * p.model.tool.inverse();
            let (after, skip) =
                p.remeasure(t, &[measured_from(&at_view, &truth)], &at_view, &view.q);
            let Some(Remeasured::Fused { difference, .. }) = after.remeasured else {
                panic!("{:?}", after.remeasured)
            };
            // The two estimates are off by R d, each with its own flange rotation R.
            let mut d = Vector3::zeros();
            d[axis] = 0.020;
            let expected = (at_view.rotation * d - flange.rotation * d).norm();
            assert!(
                (difference - expected).abs() < 1e-9,
                "axis {axis}: {difference} vs {expected}"
            );
            if shows {
                assert!(difference > 0.005, "axis {axis}: {difference}");
                assert!(matches!(skip, AfterLook::Skip(w) if w.starts_with("re-measure: ")));
            } else {
                // The view turns about the vertical, the flange's y axis: an error along it moves
                // both estimates alike.
                assert!(difference < 1e-9, "axis {axis}: {difference}");
                assert_eq!(skip, AfterLook::Approach);
            }
        }
    }
}
