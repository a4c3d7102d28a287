//! Whole-path envelope checks: every sample of a move, not only its end, keeps the tool sphere and
//! (eye-in-hand) the camera sphere inside the workspace box and clear of every keep-out box.
//!
//! An end-pose check lets through a move whose end is clear but whose way there sweeps the gripper
//! through a post or the camera out of the cell. Space limiting (ISO 10218-1:2011, 5.12) restricts the
//! space the robot and its tooling may occupy, which is the volume a move sweeps, not a set of end
//! poses.
//!
//! **Joint moves** go linearly in joint space from the current joints to the target (the controller's
//! synchronised profile, `drivers/src/arm/PROTOCOL.md`: all joints start and stop together, so the path
//! is the joint-space line whatever the speed). The step is derived from the model by forward
//! kinematics: the line is cut into `n` equal steps with no joint changing by more than
//! [`MAX_SAMPLE_JOINT_RAD`], the sphere centres are computed at every sample, and wherever a centre
//! moved more than [`MAX_SAMPLE_STEP_M`] between two neighbours `n` is doubled and the path sampled
//! again. The joint step bound keeps each step nearly straight (a point's curve leaves its chord by a
//! term second order in the joint step), so 5 mm chords mean about 5 mm of travel; a sphere of radius
//! `r` sampled `d` apart misses at most a sliver `d^2 / 8r` deep of its swept capsule (under 0.05 mm
//! for the 70 mm tool sphere at 5 mm).
//!
//! **Linear moves** interpolate the TCP position linearly and its orientation by slerp (as the
//! controller does) and solve every sample by [`ArmModel::inverse`] from the previous sample's solution,
//! refusing a joint jump of more than [`MAX_JOINT_JUMP_RAD`] (a singularity or a configuration flip,
//! as `SerialArm` and the firmware do). A point `c` fixed in the TCP frame moves at most
//! `|dt| + dtheta * |c|` per step (translation plus the rotation about one fixed axis that slerp
//! makes), so the step count comes straight from the translation, the turn and the largest sphere
//! centre's distance from the TCP; it is at least the controller's own one solution every 2 mm.

use super::geometry::{Aabb, BodySphere, KeepOut};
use drivers::arm::model::{IkError, interpolate, joint_distance};
use drivers::arm::{ArmModel, Joints, RejectCode};
use nalgebra::{Isometry3, Point3};
use std::fmt;

/// Largest movement of a body sphere's centre between two samples of a path, metres.
pub const MAX_SAMPLE_STEP_M: f64 = 0.005;
/// Largest change of any joint between two samples of a joint move, radians.
pub const MAX_SAMPLE_JOINT_RAD: f64 = 0.01;
/// Largest joint change between two samples of a linear move before it counts as a jump, radians
/// (the value `SerialArm` and the controller use).
pub const MAX_JOINT_JUMP_RAD: f64 = 0.15;
/// Linear moves: at least one inverse solution every this many metres of path (the controller's).
const LINEAR_IK_STEP_M: f64 = 0.002;
/// Linear moves: rotation counts as this much path per radian (the controller's convention).
const ROTATION_PATH_M_PER_RAD: f64 = 0.1;
/// A path that needs more samples than this is refused, not checked more coarsely: time and memory
/// stay bounded (a full 340 degree turn of J1 with the TCP 0.8 m out needs about 1000).
pub const MAX_SAMPLES: usize = 1 << 16;

/// A body that carries a sphere.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Body {
    Tool,
    Camera,
}

impl fmt::Display for Body {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Body::Tool => "tool sphere",
            Body::Camera => "camera sphere",
        })
    }
}

/// Where on a path a check failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sample {
    /// 0 is the start, `of` the end.
    pub index: usize,
    pub of: usize,
}

impl fmt::Display for Sample {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "sample {} of {}", self.index, self.of)
    }
}

/// Why a path (or pose) is refused: the rule, where, and what it hit.
#[derive(Clone, Debug, PartialEq)]
pub enum Violation {
    /// A number in the request or the start state is NaN or infinite.
    NotFinite {
        what: &'static str,
    },
    OutsideJointLimits {
        joint: usize,
        value: f64,
    },
    /// A body sphere is not wholly inside the workspace box.
    OutsideWorkspace {
        body: Body,
        at: Option<Sample>,
        centre_mm: [f64; 3],
    },
    /// A body sphere touches a keep-out box.
    KeepOut {
        body: Body,
        at: Option<Sample>,
        centre_mm: [f64; 3],
        name: String,
    },
    /// A linear-move sample has no joint solution.
    NoSolution {
        at: Sample,
        tcp_mm: [f64; 3],
        why: IkError,
    },
    /// A linear-move sample needs a joint jump.
    JointJump {
        at: Sample,
        tcp_mm: [f64; 3],
        joint: usize,
        step_rad: f64,
    },
    /// The path needs more than [`MAX_SAMPLES`] samples.
    TooLong,
}

impl Violation {
    /// The rejection code a controller would give.
    pub fn code(&self) -> RejectCode {
        match self {
            Violation::NotFinite { .. } | Violation::TooLong => RejectCode::InvalidArgument,
            Violation::OutsideJointLimits { .. } => RejectCode::OutsideJointLimits,
            Violation::OutsideWorkspace { .. } | Violation::KeepOut { .. } => {
                RejectCode::OutsideWorkspace
            }
            Violation::NoSolution { why, .. } => (*why).into(),
            Violation::JointJump { .. } => RejectCode::Unreachable,
        }
    }
}

fn at_text(at: &Option<Sample>) -> String {
    at.map_or(String::new(), |s| format!(" at {s}"))
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mm = |p: &[f64; 3]| format!("[{:.1}, {:.1}, {:.1}] mm", p[0], p[1], p[2]);
        match self {
            Violation::NotFinite { what } => write!(f, "rule `finite`: {what} must be finite"),
            Violation::OutsideJointLimits { joint, value } => write!(
                f,
                "rule `joint limits`: J{} target {value:.4} rad is outside its limits",
                joint + 1
            ),
            Violation::OutsideWorkspace {
                body,
                at,
                centre_mm,
            } => write!(
                f,
                "rule `workspace`: the {body}{} centred at {} leaves the workspace box",
                at_text(at),
                mm(centre_mm)
            ),
            Violation::KeepOut {
                body,
                at,
                centre_mm,
                name,
            } => write!(
                f,
                "rule `keep-out`: the {body}{} centred at {} enters keep-out box `{name}`",
                at_text(at),
                mm(centre_mm)
            ),
            Violation::NoSolution { at, tcp_mm, why } => write!(
                f,
                "rule `reach`: no joint solution at {at}, TCP at {}: {why}",
                mm(tcp_mm)
            ),
            Violation::JointJump {
                at,
                tcp_mm,
                joint,
                step_rad,
            } => write!(
                f,
                "rule `joint jump`: J{} jumps {step_rad:.3} rad (more than {MAX_JOINT_JUMP_RAD}) at {at}, \
                 TCP at {} (a singularity or a configuration flip)",
                joint + 1,
                mm(tcp_mm)
            ),
            Violation::TooLong => write!(
                f,
                "rule `sampling`: the path needs more than {MAX_SAMPLES} samples to be checked every \
                 {:.0} mm",
                MAX_SAMPLE_STEP_M * 1e3
            ),
        }
    }
}

/// A joint move that passed: what the speed caps need of it.
#[derive(Clone, Debug)]
pub struct JointPath {
    /// TCP position at each of the equally spaced samples, start to end.
    pub tcp: Vec<Point3<f64>>,
    /// The largest joint change of the move (the leading joint's), radians.
    pub lead_rad: f64,
}

/// The workspace, the keep-out boxes and the body spheres, with the arm model that moves them.
#[derive(Clone, Debug)]
pub struct Envelope {
    model: ArmModel,
    workspace: Aabb,
    keep_out: Vec<KeepOut>,
    /// Each body's sphere with its centre in the flange frame.
    spheres: Vec<(Body, BodySphere)>,
}

impl Envelope {
    /// `tool` is in the TCP frame; `camera`, if the camera rides on the flange, is its sphere in the
    /// camera frame and the camera -> flange mount that places it.
    pub fn new(
        model: ArmModel,
        workspace: Aabb,
        keep_out: Vec<KeepOut>,
        tool: BodySphere,
        camera: Option<(BodySphere, Isometry3<f64>)>,
    ) -> Self {
        let mut spheres = vec![(
            Body::Tool,
            BodySphere {
                centre: model.tool * tool.centre,
                ..tool
            },
        )];
        if let Some((s, mount)) = camera {
            spheres.push((
                Body::Camera,
                BodySphere {
                    centre: mount * s.centre,
                    ..s
                },
            ));
        }
        Self {
            model,
            workspace,
            keep_out,
            spheres,
        }
    }

    pub fn model(&self) -> &ArmModel {
        &self.model
    }

    /// Every body sphere at flange pose `flange` inside the workspace and clear of the keep-outs.
    fn check_flange(&self, flange: &Isometry3<f64>, at: Option<Sample>) -> Result<(), Violation> {
        for (body, s) in &self.spheres {
            let c = flange * s.centre;
            let centre_mm = mm(&c);
            if !self.workspace.contains_sphere(&c, s.radius) {
                return Err(Violation::OutsideWorkspace {
                    body: *body,
                    at,
                    centre_mm,
                });
            }
            if let Some(k) = self
                .keep_out
                .iter()
                .find(|k| k.region.intersects_sphere(&c, s.radius))
            {
                return Err(Violation::KeepOut {
                    body: *body,
                    at,
                    centre_mm,
                    name: k.name.clone(),
                });
            }
        }
        Ok(())
    }

    /// The envelope at one TCP pose (a target or pre-approach pose, before any path to it exists).
    pub fn check_pose(&self, tcp: &Isometry3<f64>) -> Result<(), Violation> {
        if !pose_is_finite(tcp) {
            return Err(Violation::NotFinite { what: "the pose" });
        }
        self.check_flange(&(tcp * self.model.tool.inverse()), None)
    }

    /// The joint-space line from `from` to `to`, sampled as the module doc says.
    pub fn check_joint_move(&self, from: &Joints, to: &Joints) -> Result<JointPath, Violation> {
        if !from.iter().all(|v| v.is_finite()) {
            return Err(Violation::NotFinite {
                what: "the arm's current joints",
            });
        }
        if !to.iter().all(|v| v.is_finite()) {
            return Err(Violation::NotFinite {
                what: "the target joints",
            });
        }
        if let Some(j) = self.model.joint_violation(to) {
            return Err(Violation::OutsideJointLimits {
                joint: j,
                value: to[j],
            });
        }
        let lead_rad = joint_distance(from, to);
        let mut n = ((lead_rad / MAX_SAMPLE_JOINT_RAD).ceil() as usize).max(1);
        loop {
            if n > MAX_SAMPLES {
                return Err(Violation::TooLong);
            }
            if let Some(tcp) = self.sample_joint_line(from, to, n)? {
                return Ok(JointPath { tcp, lead_rad });
            }
            n *= 2;
        }
    }

    /// The joint line from `from` to `to` in `n` equal steps, every sample checked: the TCP positions,
    /// or `None` if some sphere centre moved more than [`MAX_SAMPLE_STEP_M`] in one step.
    fn sample_joint_line(
        &self,
        from: &Joints,
        to: &Joints,
        n: usize,
    ) -> Result<Option<Vec<Point3<f64>>>, Violation> {
        let mut tcp = Vec::with_capacity(n + 1);
        let mut previous: Vec<Point3<f64>> = Vec::with_capacity(self.spheres.len());
        for k in 0..=n {
            let s = k as f64 / n as f64;
            let q: Joints = std::array::from_fn(|j| from[j] + (to[j] - from[j]) * s);
            let flange = self.model.forward_flange(&q);
            // A sample is a pose the arm really passes, so a violation there stands whatever the
            // sampling density.
            self.check_flange(&flange, Some(Sample { index: k, of: n }))?;
            let centres: Vec<Point3<f64>> = self
                .spheres
                .iter()
                .map(|(_, b)| flange * b.centre)
                .collect();
            if previous
                .iter()
                .zip(&centres)
                .any(|(a, b)| (a - b).norm() > MAX_SAMPLE_STEP_M)
            {
                return Ok(None);
            }
            previous = centres;
            tcp.push(flange * Point3::from(self.model.tool.translation.vector));
        }
        Ok(Some(tcp))
    }

    /// The straight TCP line from the pose at `from` to `to`, sampled as the module doc says.
    pub fn check_linear_move(&self, from: &Joints, to: &Isometry3<f64>) -> Result<(), Violation> {
        if !from.iter().all(|v| v.is_finite()) {
            return Err(Violation::NotFinite {
                what: "the arm's current joints",
            });
        }
        if !pose_is_finite(to) {
            return Err(Violation::NotFinite {
                what: "the target pose",
            });
        }
        let start = self.model.forward(from);
        let travel = (to.translation.vector - start.translation.vector).norm();
        let turn = start.rotation.angle_to(&to.rotation);
        // Largest distance of a sphere centre from the TCP.
        let tool_inv = self.model.tool.inverse();
        let lever = self
            .spheres
            .iter()
            .map(|(_, b)| (tool_inv * b.centre).coords.norm())
            .fold(0.0, f64::max);
        let by_ik = (travel + turn * ROTATION_PATH_M_PER_RAD) / LINEAR_IK_STEP_M;
        let by_envelope = (travel + turn * lever) / MAX_SAMPLE_STEP_M;
        let n = (by_ik.max(by_envelope).ceil() as usize).max(10);
        if n > MAX_SAMPLES {
            return Err(Violation::TooLong);
        }
        // The target first, so that a target out of reach is reported as such rather than as the first
        // failing sample on the way (as `ArmModel::linear_path` does).
        let end = Sample { index: n, of: n };
        self.model
            .inverse(to, from)
            .map_err(|why| Violation::NoSolution {
                at: end,
                tcp_mm: mm(&Point3::from(to.translation.vector)),
                why,
            })?;
        let mut q = *from;
        for k in 0..=n {
            let at = Sample { index: k, of: n };
            let pose = interpolate(&start, to, k as f64 / n as f64);
            if k > 0 {
                let tcp_mm = mm(&Point3::from(pose.translation.vector));
                let next = self
                    .model
                    .inverse(&pose, &q)
                    .map_err(|why| Violation::NoSolution { at, tcp_mm, why })?;
                if let Some(joint) = (0..6).find(|&j| (next[j] - q[j]).abs() > MAX_JOINT_JUMP_RAD) {
                    return Err(Violation::JointJump {
                        at,
                        tcp_mm,
                        joint,
                        step_rad: (next[joint] - q[joint]).abs(),
                    });
                }
                q = next;
            }
            self.check_flange(&(pose * tool_inv), Some(at))?;
        }
        Ok(())
    }
}

fn mm(p: &Point3<f64>) -> [f64; 3] {
    (p.coords * 1e3).into()
}

/// Translation and rotation finite, and the rotation a unit quaternion (the controller refuses one
/// whose norm is off by more than 1e-6 rather than normalising it; so does the supervisor).
fn pose_is_finite(p: &Isometry3<f64>) -> bool {
    let q = p.rotation.quaternion();
    p.translation.vector.iter().all(|v| v.is_finite())
        && q.coords.iter().all(|v| v.is_finite())
        && (q.norm() - 1.0).abs() <= 1e-6
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::supervisor::testing::{example, joints_at, supervisor, tool_pose, with_keep_out};
    use handeye::Mode;

    /// A branch 40 mm wide hanging across the straight line from x 300 to 550 mm at y 0, z 560 mm:
    /// 10 mm above the line, 160 mm short of the end.
    fn branch() -> crate::supervisor::SafetyConfig {
        with_keep_out(
            example(),
            "branch",
            [380.0, -20.0, 570.0],
            [390.0, 20.0, 610.0],
        )
    }

    #[test]
    fn a_keep_out_box_across_a_straight_approach_is_refused_though_both_end_poses_are_clear() {
        let sup = supervisor(&branch(), Mode::EyeInHand);
        let env = sup.envelope();
        let (start, end) = (tool_pose([0.30, 0.0, 0.56]), tool_pose([0.55, 0.0, 0.56]));
        // Both end poses alone are clear: an end-pose check would let the move through.
        assert_eq!(env.check_pose(&start), Ok(()));
        assert_eq!(env.check_pose(&end), Ok(()));
        let v = env.check_linear_move(&joints_at(&start), &end).unwrap_err();
        let Violation::KeepOut {
            body,
            at: Some(at),
            centre_mm,
            ref name,
        } = v
        else {
            panic!("{v:?}")
        };
        assert_eq!((body, name.as_str()), (Body::Tool, "branch"));
        assert!(
            at.index > 0 && at.index < at.of,
            "{at:?} is inside the path"
        );
        // The first sample that touches: the sphere's front reaches the box's x from below.
        assert!((310.0..=385.0).contains(&centre_mm[0]), "{centre_mm:?}");
        let text = v.to_string();
        assert!(
            text.contains("rule `keep-out`") && text.contains("`branch`") && text.contains("mm"),
            "{text}"
        );
        assert_eq!(v.code(), RejectCode::OutsideWorkspace);
        // Without the branch the same move passes.
        let clear = supervisor(&example(), Mode::EyeInHand);
        assert_eq!(
            clear.envelope().check_linear_move(&joints_at(&start), &end),
            Ok(())
        );
    }

    /// With the arm stretched out (J2 0.9, J3 -0.6), J1 at +-45 degrees puts the tool inside the
    /// workspace box; at J1 = 0, on the way from one to the other, the tool sphere reaches x 844 mm,
    /// past the box's 800.
    fn sweep() -> (Joints, Joints) {
        let q = |j1| [j1, 0.9, -0.6, 0.0, -0.3, 0.0];
        (q(0.785), q(-0.785))
    }

    #[test]
    fn a_joint_move_whose_end_is_inside_but_whose_sweep_leaves_the_workspace_is_refused() {
        let sup = supervisor(&example(), Mode::EyeInHand);
        let env = sup.envelope();
        let model = env.model();
        let (from, to) = sweep();
        assert_eq!(env.check_pose(&model.forward(&from)), Ok(()));
        assert_eq!(env.check_pose(&model.forward(&to)), Ok(()));
        let v = env.check_joint_move(&from, &to).unwrap_err();
        let Violation::OutsideWorkspace {
            body: Body::Tool,
            at: Some(at),
            centre_mm,
        } = v
        else {
            panic!("{v:?}")
        };
        assert!(at.index > 0 && at.index < at.of, "{at:?}");
        assert!(centre_mm[0] > 730.0, "{centre_mm:?}");
        assert!(v.to_string().contains("rule `workspace`"), "{v}");
        // Half the sweep, J1 from 45 to 30 degrees, stays inside.
        let mut near = from;
        near[0] = 0.52;
        assert!(env.check_joint_move(&from, &near).is_ok());
    }

    #[test]
    fn joint_moves_are_sampled_so_no_sphere_moves_more_than_5_mm_between_samples() {
        let sup = supervisor(&example(), Mode::EyeInHand);
        let env = sup.envelope();
        // 1.4 rad of J1 with the tool ~0.5 m out: 140 samples of 0.01 rad would be 5-7 mm apart.
        let from = joints_at(&tool_pose([0.3, 0.45, 0.5]));
        let mut to = from;
        to[0] -= 1.4;
        let path = env.check_joint_move(&from, &to).unwrap();
        assert!(
            path.tcp.len() > 141,
            "refined beyond the joint step: {}",
            path.tcp.len()
        );
        // Every sphere centre, recomputed here from the samples' joints.
        let n = path.tcp.len() - 1;
        let centres = |k: usize| {
            let s = k as f64 / n as f64;
            let q: Joints = std::array::from_fn(|j| from[j] + (to[j] - from[j]) * s);
            let flange = env.model().forward_flange(&q);
            env.spheres
                .iter()
                .map(|(_, b)| flange * b.centre)
                .collect::<Vec<_>>()
        };
        for k in 1..=n {
            for (a, b) in centres(k - 1).iter().zip(&centres(k)) {
                assert!((a - b).norm() <= MAX_SAMPLE_STEP_M, "sample {k}");
            }
            assert!(((path.tcp[k] - path.tcp[k - 1]).norm()) <= MAX_SAMPLE_STEP_M);
        }
        assert!((path.tcp[n] - (env.model().forward(&to) * Point3::origin())).norm() < 1e-9);
    }

    #[test]
    fn the_camera_sphere_is_checked_for_a_camera_on_the_flange_only() {
        // The tool at z 160 mm: its sphere (down to 90) is inside, the camera 100 mm lower is not.
        let low = tool_pose([0.55, 0.0, 0.16]);
        let in_hand = supervisor(&example(), Mode::EyeInHand);
        let v = in_hand.envelope().check_pose(&low).unwrap_err();
        assert!(
            matches!(
                v,
                Violation::OutsideWorkspace {
                    body: Body::Camera,
                    ..
                }
            ),
            "{v:?}"
        );
        assert!(v.to_string().contains("camera sphere"), "{v}");
        let fixed = supervisor(&example(), Mode::EyeToHand);
        assert_eq!(fixed.envelope().check_pose(&low), Ok(()));
        // And along a joint move down to it.
        let from = joints_at(&tool_pose([0.55, 0.0, 0.40]));
        let to = joints_at(&low);
        assert!(matches!(
            in_hand.envelope().check_joint_move(&from, &to),
            Err(Violation::OutsideWorkspace {
                body: Body::Camera,
                ..
            })
        ));
        assert!(fixed.envelope().check_joint_move(&from, &to).is_ok());
    }

    #[test]
    fn a_linear_move_through_a_wrist_flip_or_out_of_reach_is_refused_with_its_rule() {
        let sup = supervisor(&example(), Mode::EyeToHand);
        let env = sup.envelope();
        let from = [0.0, 0.3, 0.3, 0.0, 0.3, 0.0];
        // J5 from +0.3 to -0.3 with J4 and J6 turned: the straight line passes the wrist singularity.
        let to = env.model().forward(&[0.0, 0.3, 0.3, 0.5, -0.3, 0.2]);
        let v = env.check_linear_move(&from, &to).unwrap_err();
        assert!(
            matches!(v, Violation::JointJump { step_rad, .. } if step_rad > MAX_JOINT_JUMP_RAD)
        );
        assert_eq!(v.code(), RejectCode::Unreachable);
        assert!(v.to_string().contains("rule `joint jump`"), "{v}");
        let far = tool_pose([0.78, 0.55, 0.9]);
        let v = env.check_linear_move(&from, &far).unwrap_err();
        assert!(
            matches!(v, Violation::NoSolution { at, .. } if at.index == at.of),
            "{v:?}"
        );
        assert!(v.to_string().contains("rule `reach`"), "{v}");
    }

    #[test]
    fn non_finite_requests_are_refused_before_any_sampling() {
        let sup = supervisor(&example(), Mode::EyeInHand);
        let env = sup.envelope();
        let home = env.model().home;
        let mut bad = home;
        bad[2] = f64::NAN;
        assert!(matches!(
            env.check_joint_move(&home, &bad),
            Err(Violation::NotFinite {
                what: "the target joints"
            })
        ));
        assert!(matches!(
            env.check_joint_move(&bad, &home),
            Err(Violation::NotFinite { .. })
        ));
        let mut pose = tool_pose([0.5, 0.0, 0.4]);
        pose.translation.vector.y = f64::INFINITY;
        let v = env.check_linear_move(&home, &pose).unwrap_err();
        assert_eq!(v.code(), RejectCode::InvalidArgument);
        assert!(v.to_string().contains("rule `finite`"), "{v}");
    }
}
