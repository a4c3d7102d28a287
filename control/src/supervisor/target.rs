//! Target plausibility: a measurement the arm is about to go for must be where a fruit can be seen
//! from, and its approach must stay inside the envelope.
//!
//! A stereo match far outside the depth the rig resolves, or far off the optical axis where the
//! field of view and the depth error both run out, is more likely a mismatch than a fruit; a NaN from
//! a degenerate fit must never become a move. The target and pre-approach poses are checked against
//! the same envelope as every move (the straight approach between them is checked again, whole, when
//! it is commanded). A refusal is a reason string for the report's skipped target
//! ([`crate::planner::SkippedTarget`]).

use super::envelope::Envelope;
use handeye::{Camera, Point};
use nalgebra::Isometry3;

/// The plausible target volume in the camera frame: a depth range inside a cone about the optical
/// axis (camera frame: z forward).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetVolume {
    /// Depth (optical z) range, metres.
    pub near: f64,
    pub far: f64,
    /// Largest angle between the optical axis and the ray to the target, radians.
    pub max_off_axis: f64,
}

impl TargetVolume {
    /// Checks one measurement: `in_camera` as measured, and the TCP poses the planner made of it at
    /// the target and at the pre-approach point (base frame, `PlannedTarget::target_pose` and
    /// `pre_pose`).
    pub fn check(
        &self,
        envelope: &Envelope,
        in_camera: &Point<Camera>,
        target_pose: &Isometry3<f64>,
        pre_pose: &Isometry3<f64>,
    ) -> Result<(), String> {
        let p = in_camera.coords();
        if !p.iter().all(|v| v.is_finite()) {
            return Err(format!(
                "implausible: the measurement {in_camera:?} is not finite"
            ));
        }
        if !(self.near..=self.far).contains(&p.z) {
            return Err(format!(
                "implausible: depth {:.0} mm outside the plausible {:.0}-{:.0} mm (safety.target_depth_mm)",
                p.z * 1e3,
                self.near * 1e3,
                self.far * 1e3
            ));
        }
        let off_axis = p.xy().norm().atan2(p.z);
        if off_axis > self.max_off_axis {
            return Err(format!(
                "implausible: {:.1} deg off the optical axis, more than {:.1} (safety.target_max_off_axis_deg)",
                off_axis.to_degrees(),
                self.max_off_axis.to_degrees()
            ));
        }
        envelope
            .check_pose(target_pose)
            .map_err(|v| format!("unsafe at the target: {v}"))?;
        envelope
            .check_pose(pre_pose)
            .map_err(|v| format!("unsafe at the pre-approach: {v}"))
    }
}

#[cfg(test)]
mod tests {
    use crate::config::Order;
    use crate::planner::Planner;
    use crate::supervisor::testing::{example, supervisor, tool_pose, with_keep_out};
    use crate::supervisor::{SafetyConfig, Supervisor};
    use drivers::arm::ArmModel;
    use handeye::Mode;
    use handeye::Mount;
    use handeye::{Camera, Point, Transform};
    use nalgebra::Vector3;

    /// The planner's poses for a measurement taken from the scan pose, and the check of them.
    fn check(sup: &Supervisor, cfg: &SafetyConfig, camera: [f64; 3]) -> Result<(), String> {
        let model = ArmModel::default_700mm();
        let planner = Planner {
            model: model.clone(),
            hand_eye: Mount::EyeInHand(Transform::from_isometry(cfg.hand_eye.nominal.isometry())),
            standoff: 0.08,
            approach: Vector3::x(),
            order: Order::TopDown,
            supervisor: None,
            remeasure: None,
        };
        let scan = model
            .inverse(&tool_pose([0.3, 0.0, 0.56]), &model.home)
            .unwrap();
        let in_camera = Point::<Camera>::new(camera[0], camera[1], camera[2]);
        let measured = planner
            .camera_to_base(&model.forward_flange(&scan))
            .apply(&in_camera)
            .coords();
        let target = planner.tool_pose_at(&measured);
        let pre = planner.tool_pose_at(&(measured - planner.approach * planner.standoff));
        sup.check_target(&in_camera, &target, &pre)
    }

    #[test]
    fn a_fruit_in_front_of_the_camera_in_reach_is_plausible() {
        let cfg = example();
        let sup = supervisor(&cfg, Mode::EyeInHand);
        assert_eq!(check(&sup, &cfg, [0.05, 0.0, 0.45]), Ok(()));
        assert_eq!(check(&sup, &cfg, [-0.2, 0.1, 0.5]), Ok(()));
    }

    #[test]
    fn non_finite_too_near_too_far_and_off_axis_measurements_are_refused() {
        let cfg = example();
        let sup = supervisor(&cfg, Mode::EyeInHand);
        let e = check(&sup, &cfg, [0.0, f64::NAN, 0.45]).unwrap_err();
        assert!(e.contains("not finite"), "{e}");
        let e = check(&sup, &cfg, [0.0, 0.0, f64::INFINITY]).unwrap_err();
        assert!(e.contains("not finite"), "{e}");
        let e = check(&sup, &cfg, [0.0, 0.0, 0.1]).unwrap_err();
        assert!(e.contains("depth 100 mm") && e.contains("150-900"), "{e}");
        let e = check(&sup, &cfg, [0.0, 0.0, 0.95]).unwrap_err();
        assert!(e.contains("depth 950 mm"), "{e}");
        // 0.4 m to the side at 0.3 m depth: 53 degrees off the axis.
        let e = check(&sup, &cfg, [0.4, 0.0, 0.3]).unwrap_err();
        assert!(e.contains("53.1 deg off the optical axis"), "{e}");
    }

    #[test]
    fn a_target_whose_pre_approach_is_in_a_keep_out_box_is_refused_naming_the_box() {
        // Behind the pre-approach pose of a target at (550, 0, 460) mm (the camera looks at it from
        // the scan pose): the pre-approach's tool sphere reaches x 400 mm, the target's does not.
        let cfg = with_keep_out(
            example(),
            "vine wire",
            [360.0, -20.0, 455.0],
            [400.0, 20.0, 475.0],
        );
        let sup = supervisor(&cfg, Mode::EyeInHand);
        let camera = [0.0, 0.0, 0.47];
        let e = check(&sup, &cfg, camera).unwrap_err();
        assert!(
            e.starts_with("unsafe at the pre-approach") && e.contains("`vine wire`"),
            "{e}"
        );
        assert_eq!(
            check(&supervisor(&example(), Mode::EyeInHand), &example(), camera),
            Ok(())
        );
    }

    #[test]
    fn a_target_beyond_the_workspace_is_refused() {
        let cfg = example();
        let sup = supervisor(&cfg, Mode::EyeInHand);
        // 0.8 m deep: plausible to the camera, but the tool would be past the wall's margin.
        let e = check(&sup, &cfg, [0.0, 0.0, 0.8]).unwrap_err();
        assert!(
            e.starts_with("unsafe at the target") && e.contains("rule `workspace`"),
            "{e}"
        );
    }
}
