//! Liveness: an arm whose state stream has gone stale, or a camera that does not deliver, means the
//! controller is acting on a picture of the world that is no longer true. Either calls for a
//! protective stop (ISO 10218-1:2011, 5.5.3; the stop function's reliability per ISO 13849-1), not for
//! waiting: the robot halts and stays latched until someone resets it.
//!
//! Pure and deterministic: the runner feeds in what it read and when (`now`, seconds on its injected
//! clock, [`drivers::clock::Clock`]), and asks for a verdict at a given `now`. Nothing here reads a
//! clock.

/// An arm state older than this many state periods is stale (at 125 Hz: 24 ms). One late sample is
/// jitter; three in a row missing is a link or a controller that has stopped.
pub const STALE_STATE_PERIODS: f64 = 3.0;

/// What the runner must do.
#[derive(Clone, Debug, PartialEq)]
pub enum Verdict {
    Live,
    /// Command a protective stop, and report the reason.
    ProtectiveStop(String),
}

/// Watches the arm's state stream and the camera's frames.
#[derive(Clone, Debug)]
pub struct Liveness {
    state_period_s: f64,
    capture_timeout_s: f64,
    /// When watching began: the reference before the first state sample.
    started_s: f64,
    /// The newest arm state stamp (controller time) and when it was first seen (runner time).
    last_state: Option<(f64, f64)>,
    /// When the frame now awaited was asked for.
    frame_due_since: Option<f64>,
}

impl Liveness {
    /// `state_period_s`: the arm's state-stream period (1 / the announced rate);
    /// `capture_timeout_s`: how long a frame may take (`sequence.timeouts_s.capture`); `now`: when
    /// watching begins.
    pub fn new(state_period_s: f64, capture_timeout_s: f64, now: f64) -> Self {
        Self {
            state_period_s,
            capture_timeout_s,
            started_s: now,
            last_state: None,
            frame_due_since: None,
        }
    }

    /// An arm state with controller stamp `stamp_s` was read at `now`. Only a stamp newer than the
    /// newest seen counts as fresh: a stream that repeats its last sample (a frozen controller, a
    /// driver handing out its cached state) or whose clock runs backwards (a rebooted controller) is
    /// not live. Stamps are compared with stamps and runner times with runner times, so the two
    /// clocks need not agree.
    pub fn arm_state(&mut self, stamp_s: f64, now: f64) {
        let newer = stamp_s.is_finite() && self.last_state.is_none_or(|(s, _)| stamp_s > s);
        if newer {
            self.last_state = Some((stamp_s, now));
        }
    }

    /// A frame was asked for at `now` (a capture command, or for a streaming camera the moment the
    /// previous frame arrived). A frame already awaited keeps its older deadline.
    pub fn frame_requested(&mut self, now: f64) {
        self.frame_due_since.get_or_insert(now);
    }

    /// The awaited frame arrived.
    pub fn frame_received(&mut self) {
        self.frame_due_since = None;
    }

    /// The verdict at `now`.
    pub fn verdict(&self, now: f64) -> Verdict {
        let limit = STALE_STATE_PERIODS * self.state_period_s;
        let (fresh_at, what) = match self.last_state {
            Some((stamp, at)) => (at, format!("the newest (stamp {stamp:.3} s) was read")),
            None => (
                self.started_s,
                "none has been read since watching began".to_string(),
            ),
        };
        let age = now - fresh_at;
        if age.is_nan() || age > limit {
            return Verdict::ProtectiveStop(format!(
                "arm state stale: {what} {:.1} ms ago, more than {STALE_STATE_PERIODS} state periods \
                 ({:.1} ms)",
                age * 1e3,
                limit * 1e3
            ));
        }
        if let Some(since) = self.frame_due_since {
            let waited = now - since;
            if waited.is_nan() || waited > self.capture_timeout_s {
                return Verdict::ProtectiveStop(format!(
                    "camera silent: no frame {waited:.3} s after it was asked for, more than the \
                     capture timeout ({:.3} s)",
                    self.capture_timeout_s
                ));
            }
        }
        Verdict::Live
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 125 Hz state stream, 2 s capture timeout, watching from t = 10 s.
    fn watch() -> Liveness {
        Liveness::new(0.008, 2.0, 10.0)
    }

    fn stopped(v: &Verdict, what: &str) -> bool {
        matches!(v, Verdict::ProtectiveStop(why) if why.contains(what))
    }

    #[test]
    fn arm_state_older_than_three_periods_stops_and_two_periods_does_not() {
        let mut l = watch();
        l.arm_state(3.0, 10.1);
        assert_eq!(l.verdict(10.1 + 2.0 * 0.008), Verdict::Live);
        assert_eq!(l.verdict(10.1 + 2.9 * 0.008), Verdict::Live);
        let v = l.verdict(10.1 + 3.1 * 0.008);
        assert!(stopped(&v, "arm state stale"), "{v:?}");
        assert!(
            stopped(&v, "24.8 ms ago") && stopped(&v, "24.0 ms"),
            "{v:?}"
        );
        // A fresh sample makes it live again.
        l.arm_state(3.03, 10.13);
        assert_eq!(l.verdict(10.14), Verdict::Live);
    }

    #[test]
    fn a_repeated_or_backwards_stamp_is_not_fresh() {
        let mut l = watch();
        l.arm_state(3.0, 10.0);
        l.arm_state(3.0, 10.02);
        l.arm_state(2.5, 10.02);
        l.arm_state(f64::NAN, 10.02);
        assert!(stopped(&l.verdict(10.03), "stamp 3.000"));
        l.arm_state(3.02, 10.02);
        assert_eq!(l.verdict(10.03), Verdict::Live);
    }

    #[test]
    fn no_arm_state_at_all_stops_three_periods_after_watching_began() {
        let l = watch();
        assert_eq!(l.verdict(10.016), Verdict::Live);
        assert!(stopped(&l.verdict(10.025), "none has been read"));
    }

    #[test]
    fn a_frame_not_delivered_within_the_capture_timeout_stops() {
        let mut l = watch();
        let mut now = 10.0;
        let mut tick = |l: &mut Liveness, until: f64| {
            while now < until {
                now += 0.008;
                l.arm_state(now - 9.0, now);
            }
            l.verdict(now)
        };
        assert_eq!(tick(&mut l, 11.0), Verdict::Live, "no frame is due");
        l.frame_requested(11.0);
        l.frame_requested(12.0);
        assert_eq!(tick(&mut l, 12.9), Verdict::Live);
        let v = tick(&mut l, 13.1);
        assert!(stopped(&v, "camera silent"), "{v:?}");
        l.frame_received();
        assert_eq!(tick(&mut l, 13.2), Verdict::Live);
    }
}
