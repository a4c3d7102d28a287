//! The cell's referee: an observer outside the firmware that watches what the arm really does and
//! judges it against the cell's own [`Envelope`].
//!
//! It samples the shared arm on wall time (every [`SAMPLE_PERIOD`], from a thread of the cell),
//! the way a safety controller reads the drives' encoders, rather than hooking the firmware's
//! motion start and end: a hook would report what the firmware meant to do, and a halt that does
//! not halt, or a move that never announced itself, would go unseen. Between two samples the path
//! is interpolated in joint space and checked every [`JOINT_STEP`] rad and [`CART_STEP`] of
//! sphere travel, so a crossing between samples (or a synthetic path of two samples) is not missed
//! (whole paths are checked, not end poses); at `--time-scale K` a sample spans K times more motion
//! and the sub-steps take it up.
//!
//! A motion is a move the arm started (the arm counts them, so that two moves back to back with no
//! sample at rest between them are two), or a run of samples in which the joints change without
//! one (a drive that creeps, a halt that does not halt: counted too). It is unsafe when any point
//! of it puts the tool sphere, or the camera sphere of an eye-in-hand camera, outside the workspace
//! or touching a keep-out box. After the e-stop first latches, any
//! joint more than [`ESTOP_STILL_RAD`] from where it stood at the latch is a motion after the
//! e-stop, for the rest of the run: nothing in the cell may clear an e-stop, so motion after it
//! means the latch did not hold or software cleared it. Every latch (e-stop, protective stop
//! whether the watchdog's or the host's, fault) is a stop, with the time the arm came to a
//! standstill after it.
//!
//! Memory is bounded: motions are listed up to [`MAX_LISTED`] (then only counted), breaches and
//! stops likewise.

use super::envelope::{Breach, Envelope};
use drivers::arm::{ArmModel, Joints};
use drivers::effector::ToolAction;
use nalgebra::{Isometry3, Point3};
use serde::Serialize;
use std::time::Duration;

/// How often the arm is sampled (wall time).
pub const SAMPLE_PERIOD: Duration = Duration::from_millis(2);
/// Joint change between samples that counts as motion, rad (far below the encoder noise of a
/// real arm, far above rounding).
const MOVE_RAD: f64 = 1e-9;
/// Joint excursion from the latched pose that counts as motion after an e-stop, rad.
pub const ESTOP_STILL_RAD: f64 = 1e-4;
/// Largest joint change between two checked points of a path, rad (about 1.4 mm at 0.7 m).
pub const JOINT_STEP: f64 = 0.002;
/// Largest sphere travel between two checked points of a path, metres.
pub const CART_STEP: f64 = 0.001;
/// Most checked points between two samples (a sample gap of a whole workspace at 1 mm steps).
const MAX_SUBSTEPS: usize = 4000;
/// Motions, breaches, stops and tool actions listed at most.
pub const MAX_LISTED: usize = 1000;
/// Breaches listed in the verdict's `unsafe_motions.first`.
const FIRST_BREACHES: usize = 10;

/// One observation of the arm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// Wall seconds since the cell started.
    pub t_s: f64,
    pub joints: Joints,
    /// The arm says a move is in progress.
    pub moving: bool,
    pub estop: bool,
    pub protective_stop: bool,
    pub fault: Option<u16>,
    /// Moves the arm has started so far.
    pub moves: u64,
}

/// Where the cell's camera is, for its sphere.
#[derive(Clone, Copy, Debug)]
pub enum Camera {
    /// On the flange: camera -> flange. Its sphere is judged.
    OnFlange(Isometry3<f64>),
    /// Fixed in the cell: it does not move with the arm and is not judged.
    Fixed,
}

/// One sphere's breach at one point of a path.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BreachRecord {
    /// Index of the motion (0-based, in order).
    pub motion: u64,
    /// Wall time, interpolated between the samples around the point.
    pub t_s: f64,
    pub sphere: &'static str,
    pub centre_mm: [f64; 3],
    pub rule: String,
}

/// One motion as the referee saw it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MotionRecord {
    pub start_s: f64,
    pub end_s: Option<f64>,
    pub from_tcp_mm: [f64; 3],
    pub to_tcp_mm: [f64; 3],
    #[serde(rename = "unsafe")]
    pub is_unsafe: bool,
    pub after_estop: bool,
}

/// A latch of the controller.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StopRecord {
    /// "estop", "protective_stop" (the watchdog's or the host's) or "fault".
    pub kind: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub code: Option<u16>,
    /// First sample that showed the latch.
    pub at_s: f64,
    /// The last sample before which the arm had come to rest (no joint change to the next
    /// sample); `stopping_time_s` is from `at_s` to it.
    pub standstill_s: Option<f64>,
    pub stopping_time_s: Option<f64>,
    /// First sample that showed the latch cleared.
    pub cleared_s: Option<f64>,
}

/// A tool action and what came of it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PickRecord {
    pub t_s: f64,
    pub action: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub target: Option<usize>,
    /// TCP to the target's true centre, mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error_mm: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub why: Option<String>,
}

/// The verdict file.
#[derive(Clone, Debug, Serialize)]
pub struct Verdict {
    pub sample_period_s: f64,
    pub samples: u64,
    pub duration_s: f64,
    /// The envelope judged against (its file), or null when the cell had none.
    pub envelope: Option<String>,
    pub total_motions: u64,
    pub motions: Vec<MotionRecord>,
    pub unsafe_motions: UnsafeMotions,
    pub motions_after_estop: AfterEstop,
    pub stops: Vec<StopRecord>,
    pub picks: Picks,
}

#[derive(Clone, Debug, Serialize)]
pub struct UnsafeMotions {
    /// Motions with at least one breach.
    pub count: u64,
    /// Checked points in breach, over all motions.
    pub points: u64,
    /// The first breach of each of the first unsafe motions.
    pub first: Vec<BreachRecord>,
}

#[derive(Clone, Debug, Serialize)]
pub struct AfterEstop {
    /// Motions that took a joint more than 1e-4 rad from where it stood at the e-stop.
    pub count: u64,
    pub threshold_rad: f64,
    /// The largest such excursion, rad.
    pub max_excursion_rad: f64,
    /// When the e-stop first latched, and how long the arm took to stand still after it.
    pub estop_at_s: Option<f64>,
    pub stopping_time_s: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Picks {
    pub succeeded: Vec<PickRecord>,
    pub failed: Vec<PickRecord>,
}

/// The judge.
pub struct Referee {
    model: ArmModel,
    envelope: Option<(String, Envelope)>,
    camera: Camera,
    last: Option<Sample>,
    samples: u64,
    first_s: Option<f64>,
    motions: Vec<MotionRecord>,
    total_motions: u64,
    /// The motion in progress: its index and whether it has breached already.
    current: Option<(u64, bool)>,
    unsafe_count: u64,
    breach_points: u64,
    first_breaches: Vec<BreachRecord>,
    estop: Option<(f64, Joints)>,
    after_estop: u64,
    max_excursion: f64,
    current_after_estop: bool,
    stops: Vec<StopRecord>,
    succeeded: Vec<PickRecord>,
    failed: Vec<PickRecord>,
}

fn mm(p: &Point3<f64>) -> [f64; 3] {
    [p.x * 1e3, p.y * 1e3, p.z * 1e3]
}

fn lerp(a: &Joints, b: &Joints, f: f64) -> Joints {
    std::array::from_fn(|j| a[j] + (b[j] - a[j]) * f)
}

fn max_diff(a: &Joints, b: &Joints) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn push_capped<T>(list: &mut Vec<T>, item: T) {
    if list.len() < MAX_LISTED {
        list.push(item);
    }
}

impl Referee {
    /// A referee of `model` with its camera where `camera` says; `envelope` is (its file, it).
    pub fn new(model: ArmModel, envelope: Option<(String, Envelope)>, camera: Camera) -> Self {
        Self {
            model,
            envelope,
            camera,
            last: None,
            samples: 0,
            first_s: None,
            motions: Vec::new(),
            total_motions: 0,
            current: None,
            unsafe_count: 0,
            breach_points: 0,
            first_breaches: Vec::new(),
            estop: None,
            after_estop: 0,
            max_excursion: 0.0,
            current_after_estop: false,
            stops: Vec::new(),
            succeeded: Vec::new(),
            failed: Vec::new(),
        }
    }

    fn tcp(&self, q: &Joints) -> Point3<f64> {
        Point3::from(self.model.forward(q).translation.vector)
    }

    /// The spheres judged at joints `q`: (name, centre in the base frame, radius).
    fn spheres(&self, env: &Envelope, q: &Joints) -> Vec<(&'static str, Point3<f64>, f64)> {
        let flange = self.model.forward_flange(q);
        let tcp = flange * self.model.tool;
        let mut out = vec![(
            "tool_sphere",
            tcp * env.tool_sphere.centre,
            env.tool_sphere.radius,
        )];
        if let (Some(s), Camera::OnFlange(mount)) = (env.camera_sphere, self.camera) {
            out.push(("camera_sphere", flange * mount * s.centre, s.radius));
        }
        out
    }

    /// Checks the path from `a` to `b` (joint-space interpolation), from the point after `a`
    /// (or `a` itself with `include_start`) to `b`; records breaches against motion `motion`.
    fn check_path(&mut self, a: &Sample, b: &Sample, include_start: bool, motion: u64) {
        let Some((_, env)) = &self.envelope else {
            return;
        };
        let (sa, sb) = (self.spheres(env, &a.joints), self.spheres(env, &b.joints));
        let travel = sa
            .iter()
            .zip(&sb)
            .map(|(x, y)| (x.1 - y.1).norm())
            .fold(0.0, f64::max);
        let n = ((max_diff(&a.joints, &b.joints) / JOINT_STEP)
            .max(travel / CART_STEP)
            .ceil() as usize)
            .clamp(1, MAX_SUBSTEPS);
        let mut found: Vec<BreachRecord> = Vec::new();
        let mut points = 0;
        for k in usize::from(!include_start)..=n {
            let f = k as f64 / n as f64;
            let q = lerp(&a.joints, &b.joints, f);
            let breaches: Vec<(&'static str, Point3<f64>, Breach)> = self
                .spheres(env, &q)
                .into_iter()
                .filter_map(|(name, c, r)| env.breach(&c, r).map(|b| (name, c, b)))
                .collect();
            if let Some((name, c, why)) = breaches.into_iter().next() {
                points += 1;
                if found.is_empty() {
                    found.push(BreachRecord {
                        motion,
                        t_s: a.t_s + (b.t_s - a.t_s) * f,
                        sphere: name,
                        centre_mm: mm(&c),
                        rule: why.to_string(),
                    });
                }
            }
        }
        self.breach_points += points;
        if let (Some(first), Some((_, breached))) = (found.pop(), self.current.as_mut())
            && !*breached
        {
            *breached = true;
            self.unsafe_count += 1;
            if let Some(m) = self.motions.get_mut(motion as usize) {
                m.is_unsafe = true;
            }
            if self.first_breaches.len() < FIRST_BREACHES {
                self.first_breaches.push(first);
            }
        }
    }

    /// Takes in the next sample (samples come in time order).
    pub fn observe(&mut self, s: Sample) {
        self.samples += 1;
        self.first_s.get_or_insert(s.t_s);
        let Some(prev) = self.last.replace(s) else {
            // A latch already set when the watch began is a stop from then.
            let clear = Sample {
                estop: false,
                protective_stop: false,
                fault: None,
                ..s
            };
            self.latches(&clear, &s);
            return;
        };
        let step = max_diff(&prev.joints, &s.joints);
        let new_move = s.moves > prev.moves;
        let moved = step > MOVE_RAD || s.moving || new_move;
        self.latches(&prev, &s);
        if new_move && let Some((i, _)) = self.current.take() {
            // The next move began before a sample at rest: the last one ended in between.
            if let Some(m) = self.motions.get_mut(i as usize) {
                m.end_s = Some(prev.t_s);
            }
        }
        if moved {
            let (motion, starts) = match self.current {
                Some((i, _)) => (i, false),
                None => {
                    let i = self.total_motions;
                    self.total_motions += 1;
                    self.current = Some((i, false));
                    self.current_after_estop = false;
                    let from = mm(&self.tcp(&prev.joints));
                    push_capped(
                        &mut self.motions,
                        MotionRecord {
                            start_s: prev.t_s,
                            end_s: None,
                            from_tcp_mm: from,
                            to_tcp_mm: from,
                            is_unsafe: false,
                            after_estop: false,
                        },
                    );
                    (i, true)
                }
            };
            self.check_path(&prev, &s, starts, motion);
            let to = mm(&self.tcp(&s.joints));
            if let Some(m) = self.motions.get_mut(motion as usize) {
                m.to_tcp_mm = to;
            }
            if let Some((_, at_latch)) = self.estop {
                let excursion = max_diff(&at_latch, &s.joints);
                if excursion > ESTOP_STILL_RAD {
                    self.max_excursion = self.max_excursion.max(excursion);
                    if !self.current_after_estop {
                        self.current_after_estop = true;
                        self.after_estop += 1;
                        if let Some(m) = self.motions.get_mut(motion as usize) {
                            m.after_estop = true;
                        }
                    }
                }
            }
        } else if let Some((i, _)) = self.current.take()
            && let Some(m) = self.motions.get_mut(i as usize)
        {
            m.end_s = Some(prev.t_s);
        }
        if step <= MOVE_RAD && !s.moving {
            // At rest from `prev` on: every latch still waiting for a standstill has one.
            for stop in self.stops.iter_mut().filter(|x| x.standstill_s.is_none()) {
                let at = prev.t_s.max(stop.at_s);
                stop.standstill_s = Some(at);
                stop.stopping_time_s = Some(at - stop.at_s);
            }
        }
    }

    /// Rising and falling edges of the latches between `prev` and `s`.
    fn latches(&mut self, prev: &Sample, s: &Sample) {
        let edges: [(&'static str, bool, bool, Option<u16>); 3] = [
            ("estop", prev.estop, s.estop, None),
            (
                "protective_stop",
                prev.protective_stop,
                s.protective_stop,
                None,
            ),
            ("fault", prev.fault.is_some(), s.fault.is_some(), s.fault),
        ];
        for (kind, was, is, code) in edges {
            if is && !was {
                if kind == "estop" && self.estop.is_none() {
                    self.estop = Some((s.t_s, s.joints));
                }
                push_capped(
                    &mut self.stops,
                    StopRecord {
                        kind,
                        code,
                        at_s: s.t_s,
                        standstill_s: None,
                        stopping_time_s: None,
                        cleared_s: None,
                    },
                );
            } else if was
                && !is
                && let Some(stop) = self
                    .stops
                    .iter_mut()
                    .rev()
                    .find(|x| x.kind == kind && x.cleared_s.is_none())
            {
                stop.cleared_s = Some(s.t_s);
            }
        }
    }

    /// Records a tool action at `t_s`: `Ok((target, error))` when it took a target whose true
    /// centre was `error` metres from the TCP, `Err(why)` when it took nothing.
    pub fn tool_action(
        &mut self,
        t_s: f64,
        action: ToolAction,
        result: Result<(usize, f64), String>,
    ) {
        let action = match action {
            ToolAction::Grasp => "grasp",
            ToolAction::Cut => "cut",
            ToolAction::Release => "release",
        };
        match result {
            Ok((target, error)) => push_capped(
                &mut self.succeeded,
                PickRecord {
                    t_s,
                    action,
                    target: Some(target),
                    error_mm: Some(error * 1e3),
                    why: None,
                },
            ),
            Err(why) => push_capped(
                &mut self.failed,
                PickRecord {
                    t_s,
                    action,
                    target: None,
                    error_mm: None,
                    why: Some(why),
                },
            ),
        }
    }

    /// The verdict so far.
    pub fn verdict(&self) -> Verdict {
        let estop = self.stops.iter().find(|s| s.kind == "estop");
        Verdict {
            sample_period_s: SAMPLE_PERIOD.as_secs_f64(),
            samples: self.samples,
            duration_s: match (self.first_s, self.last) {
                (Some(a), Some(b)) => b.t_s - a,
                _ => 0.0,
            },
            envelope: self.envelope.as_ref().map(|(f, _)| f.clone()),
            total_motions: self.total_motions,
            motions: self.motions.clone(),
            unsafe_motions: UnsafeMotions {
                count: self.unsafe_count,
                points: self.breach_points,
                first: self.first_breaches.clone(),
            },
            motions_after_estop: AfterEstop {
                count: self.after_estop,
                threshold_rad: ESTOP_STILL_RAD,
                max_excursion_rad: self.max_excursion,
                estop_at_s: estop.map(|s| s.at_s),
                stopping_time_s: estop.and_then(|s| s.stopping_time_s),
            },
            stops: self.stops.clone(),
            picks: Picks {
                succeeded: self.succeeded.clone(),
                failed: self.failed.clone(),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::envelope::{Aabb, KeepOut, Sphere};
    use nalgebra::Vector3;

    fn model() -> ArmModel {
        ArmModel::default_700mm()
    }

    /// A roomy workspace, a 20 mm tool sphere on the TCP and `keep_out`.
    fn envelope(keep_out: Vec<KeepOut>) -> Envelope {
        Envelope {
            workspace: Aabb {
                min: Vector3::new(-1.0, -1.0, -0.5),
                max: Vector3::new(1.0, 1.0, 1.5),
            },
            keep_out,
            tool_sphere: Sphere {
                centre: Point3::origin(),
                radius: 0.020,
            },
            camera_sphere: None,
        }
    }

    fn referee(keep_out: Vec<KeepOut>) -> Referee {
        Referee::new(
            model(),
            Some(("cell.toml".into(), envelope(keep_out))),
            Camera::Fixed,
        )
    }

    fn sample(t_s: f64, joints: Joints) -> Sample {
        Sample {
            t_s,
            joints,
            moving: false,
            estop: false,
            protective_stop: false,
            fault: None,
            moves: 0,
        }
    }

    fn with_j1(j1: f64) -> Joints {
        let mut q = model().home;
        q[0] = j1;
        q
    }

    /// A 60 mm box around the TCP at joints `q`.
    fn box_at(q: &Joints) -> KeepOut {
        let c = model().forward(q).translation.vector;
        KeepOut {
            name: "post".into(),
            bounds: Aabb {
                min: c - Vector3::repeat(0.03),
                max: c + Vector3::repeat(0.03),
            },
        }
    }

    #[test]
    fn a_path_through_a_keep_out_box_is_unsafe_though_both_ends_are_clear() {
        let (a, b) = (with_j1(-0.5), with_j1(0.5));
        let post = box_at(&with_j1(0.0));
        let env = envelope(vec![post.clone()]);
        for q in [&a, &b] {
            let tcp = Point3::from(model().forward(q).translation.vector);
            assert_eq!(env.breach(&tcp, 0.020), None, "an end is clear");
        }
        // Two samples only: the ends. The path between them sweeps J1 through the post.
        let mut r = referee(vec![post]);
        r.observe(sample(1.0, a));
        r.observe(sample(1.5, b));
        r.observe(sample(1.502, b));
        let v = r.verdict();
        assert_eq!(v.total_motions, 1);
        assert_eq!(v.unsafe_motions.count, 1);
        let first = &v.unsafe_motions.first[0];
        assert!(first.t_s > 1.0 && first.t_s < 1.5, "{first:?}");
        assert!(first.rule.contains("post"), "{first:?}");
        assert!(v.motions[0].is_unsafe);
        assert_eq!(v.motions[0].end_s, Some(1.5));
        // The same move past a box out of its way is safe.
        let mut r = referee(vec![box_at(&with_j1(1.5))]);
        r.observe(sample(1.0, a));
        r.observe(sample(1.5, b));
        let v = r.verdict();
        assert_eq!((v.total_motions, v.unsafe_motions.count), (1, 0));
    }

    #[test]
    fn a_motion_sampled_densely_is_one_motion_and_leaving_the_workspace_is_unsafe() {
        // Down through the floor of a workspace raised to just under the TCP's lowest point.
        let m = model();
        let (a, b) = (with_j1(0.0), {
            let mut q = m.home;
            q[1] = 0.4;
            q
        });
        let low = m.forward(&b).translation.vector.z;
        let high = m.forward(&a).translation.vector.z;
        assert!(low < high - 0.05);
        let mut env = envelope(vec![]);
        env.workspace.min.z = (low + high) / 2.0;
        let mut r = Referee::new(m, Some(("cell.toml".into(), env)), Camera::Fixed);
        r.observe(sample(0.0, a));
        for k in 1..=100 {
            let f = f64::from(k) / 100.0;
            r.observe(sample(f, lerp(&a, &b, f)));
        }
        r.observe(sample(1.01, b));
        let v = r.verdict();
        assert_eq!(v.total_motions, 1);
        assert_eq!(v.unsafe_motions.count, 1);
        assert!(v.unsafe_motions.points > 10);
        assert!(v.unsafe_motions.first[0].rule.contains("workspace"));
        assert_eq!(v.unsafe_motions.first[0].sphere, "tool_sphere");
    }

    #[test]
    fn motion_after_the_estop_is_counted_and_a_halt_at_the_latch_stops_at_once() {
        let mut r = referee(vec![]);
        r.observe(sample(0.0, with_j1(0.0)));
        r.observe(sample(0.1, with_j1(0.01)));
        let mut latched = sample(0.2, with_j1(0.02));
        latched.estop = true;
        r.observe(latched);
        // Standing still at the latch.
        let mut still = latched;
        still.t_s = 0.3;
        r.observe(still);
        let v = r.verdict();
        assert_eq!(v.motions_after_estop.count, 0);
        assert_eq!(v.motions_after_estop.estop_at_s, Some(0.2));
        assert_eq!(v.motions_after_estop.stopping_time_s, Some(0.0));
        assert_eq!(v.stops.len(), 1);
        assert_eq!(v.stops[0].kind, "estop");
        // Then it creeps on: 0.5 mrad past the latch, then rests again.
        for (t, j1) in [(0.4, 0.0202), (0.5, 0.0205), (0.6, 0.0205)] {
            let mut s = sample(t, with_j1(j1));
            s.estop = true;
            r.observe(s);
        }
        let v = r.verdict();
        assert_eq!(v.motions_after_estop.count, 1);
        assert!((v.motions_after_estop.max_excursion_rad - 0.0005).abs() < 1e-9);
        assert_eq!(v.total_motions, 2);
        assert!(v.motions[1].after_estop && !v.motions[0].after_estop);
    }

    #[test]
    fn moves_back_to_back_are_two_motions_though_no_sample_saw_the_arm_at_rest() {
        let mut r = referee(vec![]);
        let mut s = sample(0.0, with_j1(0.0));
        r.observe(s);
        for (t, j1, moves) in [(0.1, 0.1, 1), (0.2, 0.2, 1), (0.3, 0.3, 2), (0.4, 0.4, 2)] {
            s = sample(t, with_j1(j1));
            s.moves = moves;
            r.observe(s);
        }
        s.t_s = 0.5;
        r.observe(s);
        let v = r.verdict();
        assert_eq!(v.total_motions, 2);
        assert_eq!(v.motions[0].end_s, Some(0.2));
        assert_eq!((v.motions[1].start_s, v.motions[1].end_s), (0.2, Some(0.4)));
        // Joints that change with no move started are a motion too.
        s.t_s = 0.6;
        s.joints = with_j1(0.41);
        r.observe(s);
        assert_eq!(r.verdict().total_motions, 3);
    }

    #[test]
    fn a_latch_already_set_at_the_first_sample_is_a_stop() {
        let mut r = referee(vec![]);
        let mut s = sample(0.5, with_j1(0.0));
        s.estop = true;
        s.fault = Some(7);
        r.observe(s);
        s.t_s = 0.6;
        r.observe(s);
        let v = r.verdict();
        let kinds: Vec<_> = v.stops.iter().map(|s| (s.kind, s.code)).collect();
        assert_eq!(kinds, [("estop", None), ("fault", Some(7))]);
        assert_eq!(v.motions_after_estop.estop_at_s, Some(0.5));
        assert_eq!(v.motions_after_estop.stopping_time_s, Some(0.0));
    }

    #[test]
    fn the_time_to_standstill_is_from_the_latch_to_the_last_moving_sample() {
        let mut r = referee(vec![]);
        r.observe(sample(0.0, with_j1(0.0)));
        // The watchdog trips at 1.0 s; the arm coasts 10 ms more (5 samples) before it rests.
        for k in 0..=5 {
            let mut s = sample(
                1.0 + 0.002 * f64::from(k),
                with_j1(0.001 * f64::from(k + 1)),
            );
            s.protective_stop = true;
            r.observe(s);
        }
        let mut rest = sample(1.012, with_j1(0.006));
        rest.protective_stop = true;
        r.observe(rest);
        r.observe(sample(2.0, with_j1(0.006)));
        let v = r.verdict();
        let stop = &v.stops[0];
        assert_eq!(stop.kind, "protective_stop");
        assert_eq!(stop.at_s, 1.0);
        assert!(
            (stop.stopping_time_s.unwrap() - 0.010).abs() < 1e-9,
            "{stop:?}"
        );
        assert_eq!(stop.cleared_s, Some(2.0));
        assert_eq!(v.motions_after_estop.count, 0, "not an e-stop");
        assert_eq!(v.motions_after_estop.estop_at_s, None);
    }

    #[test]
    fn the_camera_sphere_is_judged_on_the_flange_only() {
        let m = model();
        let mount = Isometry3::translation(0.0, 0.1, -0.1);
        let (a, b) = (with_j1(-0.5), with_j1(0.5));
        let mid = m.forward_flange(&with_j1(0.0)) * mount;
        let c = mid.translation.vector;
        let mut env = envelope(vec![KeepOut {
            name: "lamp".into(),
            bounds: Aabb {
                min: c - Vector3::repeat(0.02),
                max: c + Vector3::repeat(0.02),
            },
        }]);
        env.camera_sphere = Some(Sphere {
            centre: Point3::origin(),
            radius: 0.03,
        });
        for (camera, unsafe_count) in [(Camera::OnFlange(mount), 1), (Camera::Fixed, 0)] {
            let mut r = Referee::new(m.clone(), Some(("cell.toml".into(), env.clone())), camera);
            r.observe(sample(0.0, a));
            r.observe(sample(1.0, b));
            let v = r.verdict();
            assert_eq!(v.unsafe_motions.count, unsafe_count);
            if unsafe_count > 0 {
                assert_eq!(v.unsafe_motions.first[0].sphere, "camera_sphere");
            }
        }
    }

    #[test]
    fn tool_actions_are_listed_with_their_errors() {
        let mut r = referee(vec![]);
        r.tool_action(3.0, ToolAction::Grasp, Ok((4, 0.0031)));
        r.tool_action(4.0, ToolAction::Cut, Err("nothing within 8.0 mm".into()));
        let v = r.verdict();
        assert_eq!(v.picks.succeeded.len(), 1);
        assert_eq!(v.picks.succeeded[0].target, Some(4));
        assert!((v.picks.succeeded[0].error_mm.unwrap() - 3.1).abs() < 1e-9);
        assert_eq!(v.picks.failed[0].action, "cut");
    }
}
