//! Speed caps: the limits a move actually gets. A request above a cap is lowered to it, not refused:
//! the move still happens, slower, and the caller learns which cap applied.
//!
//! **Linear moves** carry a TCP speed (m/s along the path, rotation counted as 0.1 m per radian by the
//! controller, so the TCP's translation speed is at most the requested speed): capped at
//! `max_tcp_speed_mm_s`, and in reduced speed mode at `reduced_tcp_speed_mm_s` (ISO 10218-1:2011, 5.6:
//! at most 250 mm/s at the TCP).
//!
//! **Joint moves** carry a joint speed (rad/s, every joint). It is capped at `max_joint_speed_deg_s`,
//! and so that the TCP stays under the same Cartesian cap as linear moves. The bound: the controller's
//! synchronised profile moves every joint as `q(t) = q0 + s(t) (q1 - q0)` with the leading joint (the
//! largest change `L`) at most at the requested speed `v`, so `ds/dt <= v / L` and the TCP speed is
//! `|dp/ds| ds/dt <= G v` with `G = max |dp/ds| / L`, metres of TCP per radian of the leading joint.
//! `G` is estimated from the sampled path of the envelope check ([`JointPath`]): the largest chord
//! length over parameter step of its segments (each at most 5 mm and 0.01 rad long), that is the mean
//! of `|dp/ds|` over a segment; the peak within a segment exceeds it only by a term of second order
//! in that segment's joint step. The joint speed is then capped at `cap / G`.

use super::envelope::JointPath;
use drivers::arm::MotionLimits;
use std::fmt;

/// The caps, SI units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpeedCaps {
    /// TCP speed cap, m/s.
    pub max_tcp: f64,
    /// Joint speed cap, rad/s.
    pub max_joint: f64,
    /// The reduced TCP speed, m/s, when reduced speed mode is on.
    pub reduced: Option<f64>,
}

/// Which cap lowered a move's speed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CapRule {
    JointSpeed,
    TcpSpeed,
    ReducedSpeed,
}

impl fmt::Display for CapRule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            CapRule::JointSpeed => "max_joint_speed_deg_s",
            CapRule::TcpSpeed => "max_tcp_speed_mm_s",
            CapRule::ReducedSpeed => "reduced_tcp_speed_mm_s (reduced speed mode)",
        })
    }
}

/// The limits a move was asked for and those it gets.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Capped {
    pub requested: MotionLimits,
    pub allowed: MotionLimits,
    /// The cap that lowered the speed; `None` if the request was within every cap.
    pub rule: Option<CapRule>,
}

impl Capped {
    fn new(requested: MotionLimits, candidates: &[(f64, CapRule)]) -> Self {
        let lowest = candidates
            .iter()
            .copied()
            .filter(|(v, _)| *v < requested.velocity)
            .min_by(|a, b| a.0.total_cmp(&b.0));
        match lowest {
            Some((velocity, rule)) => Self {
                requested,
                allowed: MotionLimits {
                    velocity,
                    ..requested
                },
                rule: Some(rule),
            },
            None => Self {
                requested,
                allowed: requested,
                rule: None,
            },
        }
    }
}

impl SpeedCaps {
    /// The Cartesian cap now in force, m/s, and its rule.
    pub fn tcp_cap(&self) -> (f64, CapRule) {
        match self.reduced {
            Some(r) if r < self.max_tcp => (r, CapRule::ReducedSpeed),
            _ => (self.max_tcp, CapRule::TcpSpeed),
        }
    }

    /// A linear move: `requested.velocity` is the TCP speed, m/s.
    pub fn cap_linear(&self, requested: MotionLimits) -> Capped {
        Capped::new(requested, &[self.tcp_cap()])
    }

    /// A joint move along `path` (the envelope check's samples): `requested.velocity` is the joint
    /// speed, rad/s.
    pub fn cap_joint(&self, path: &JointPath, requested: MotionLimits) -> Capped {
        let (cap, rule) = self.tcp_cap();
        let gain = tcp_gain(path);
        let mut candidates = vec![(self.max_joint, CapRule::JointSpeed)];
        if gain > 0.0 {
            candidates.push((cap / gain, rule));
        }
        Capped::new(requested, &candidates)
    }
}

/// `G` of the module doc: the TCP's largest speed along `path` per unit speed of its leading joint,
/// m/rad. 0 for a move that does not move.
pub fn tcp_gain(path: &JointPath) -> f64 {
    let segments = path.tcp.len().saturating_sub(1);
    if segments == 0 || path.lead_rad <= 0.0 {
        return 0.0;
    }
    let ds = 1.0 / segments as f64;
    let dp_ds = path
        .tcp
        .windows(2)
        .map(|w| (w[1] - w[0]).norm() / ds)
        .fold(0.0, f64::max);
    dp_ds / path.lead_rad
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::supervisor::testing::{example, joints_at, supervisor, tool_pose};
    use crate::supervisor::{SafetyConfig, Supervisor};
    use drivers::arm::Joints;
    use handeye::Mode;
    use nalgebra::Point3;

    fn limits(velocity: f64) -> MotionLimits {
        MotionLimits {
            velocity,
            acceleration: 4.0,
        }
    }

    /// 1.4 rad of J1 with the TCP about 0.55 m from the J1 axis.
    fn sweep() -> (Joints, Joints) {
        let from = joints_at(&tool_pose([0.3, 0.45, 0.5]));
        let mut to = from;
        to[0] -= 1.4;
        (from, to)
    }

    fn joint_cap(cfg: &SafetyConfig, from: &Joints, to: &Joints, v: f64) -> (Supervisor, Capped) {
        let sup = supervisor(cfg, Mode::EyeInHand);
        let path = sup.envelope().check_joint_move(from, to).unwrap();
        let c = sup.speed().cap_joint(&path, limits(v));
        (sup, c)
    }

    /// The TCP's peak speed on the controller's synchronised profile at joint speed `v`: its cruise,
    /// where `ds/dt = v / L`, with `|dp/ds|` by central differences of the forward kinematics at 4000
    /// points (not the chords the cap was computed from).
    fn peak_tcp_speed(sup: &Supervisor, from: &Joints, to: &Joints, v: f64) -> f64 {
        let model = sup.envelope().model();
        let lead = drivers::arm::model::joint_distance(from, to);
        let at = |s: f64| {
            let q: Joints = std::array::from_fn(|j| from[j] + (to[j] - from[j]) * s);
            model.forward(&q) * Point3::origin()
        };
        let h = 1e-6;
        (0..=4000)
            .map(|k| {
                let s = k as f64 / 4000.0;
                (at(s + h) - at(s - h)).norm() / (2.0 * h)
            })
            .fold(0.0, f64::max)
            * v
            / lead
    }

    #[test]
    fn a_too_fast_joint_move_is_lowered_to_the_tcp_cap_and_a_slow_one_left_alone() {
        let (from, to) = sweep();
        let cfg = example();
        // 2 rad/s is under the 120 deg/s joint cap but would take the TCP past 1000 mm/s.
        let (sup, c) = joint_cap(&cfg, &from, &to, 2.0);
        assert!(
            peak_tcp_speed(&sup, &from, &to, 2.0) > 1.05,
            "the request is too fast"
        );
        assert_eq!(c.rule, Some(CapRule::TcpSpeed));
        assert!(c.allowed.velocity < 2.0);
        assert_eq!(c.allowed.acceleration, 4.0);
        let peak = peak_tcp_speed(&sup, &from, &to, c.allowed.velocity);
        assert!(
            peak <= 1.0 * 1.001 && peak > 0.99,
            "capped TCP peak {peak} m/s"
        );
        let (_, slow) = joint_cap(&cfg, &from, &to, 0.5);
        assert_eq!(slow.rule, None);
        assert_eq!(slow.allowed, limits(0.5));
    }

    #[test]
    fn a_wrist_turn_is_capped_by_the_joint_speed_cap_alone() {
        let from = joints_at(&tool_pose([0.45, 0.0, 0.5]));
        let mut to = from;
        to[5] += 1.0;
        let cfg = example();
        let (_, c) = joint_cap(&cfg, &from, &to, 3.0);
        assert_eq!(c.rule, Some(CapRule::JointSpeed));
        assert!((c.allowed.velocity - 120f64.to_radians()).abs() < 1e-12);
        let (_, c) = joint_cap(&cfg, &from, &to, 1.0);
        assert_eq!((c.rule, c.allowed.velocity), (None, 1.0));
    }

    #[test]
    fn reduced_speed_mode_holds_joint_moves_to_250_mm_s_at_the_tcp() {
        let (from, to) = sweep();
        let mut cfg = example();
        cfg.reduced_speed = true;
        let (sup, c) = joint_cap(&cfg, &from, &to, 1.5);
        assert_eq!(c.rule, Some(CapRule::ReducedSpeed));
        let peak = peak_tcp_speed(&sup, &from, &to, c.allowed.velocity);
        assert!(
            peak <= 0.25 * 1.001 && peak > 0.249,
            "reduced TCP peak {peak} m/s"
        );
    }

    #[test]
    fn linear_moves_are_capped_at_the_tcp_cap_and_at_250_mm_s_in_reduced_mode() {
        let mut cfg = example();
        let caps = *supervisor(&cfg, Mode::EyeInHand).speed();
        let c = caps.cap_linear(limits(1.5));
        assert_eq!((c.rule, c.allowed.velocity), (Some(CapRule::TcpSpeed), 1.0));
        let c = caps.cap_linear(limits(0.1));
        assert_eq!((c.rule, c.allowed), (None, limits(0.1)));
        cfg.reduced_speed = true;
        let reduced = *supervisor(&cfg, Mode::EyeInHand).speed();
        let c = reduced.cap_linear(limits(0.4));
        assert_eq!(c.rule, Some(CapRule::ReducedSpeed));
        assert!((c.allowed.velocity - 0.25).abs() < 1e-12);
        assert_eq!(reduced.cap_linear(limits(0.1)).rule, None);
        // A TCP cap below the reduced speed is the one that holds.
        cfg.max_tcp_speed_mm_s = 200.0;
        let lower = *supervisor(&cfg, Mode::EyeInHand).speed();
        let c = lower.cap_linear(limits(0.4));
        assert_eq!(c.rule, Some(CapRule::TcpSpeed));
        assert!((c.allowed.velocity - 0.2).abs() < 1e-12);
    }
}
