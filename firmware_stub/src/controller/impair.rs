//! The wire between the controller and the host, made worse on request: dropped frames, flipped bits,
//! latency and jitter on everything the controller sends.
//!
//! Every decision is drawn from one seeded generator, so a run with the same seed and the same traffic
//! damages the same frames. Frames keep their order (a serial line does not reorder): jitter delays a
//! frame, and every frame after it, never overtakes.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// Added delay of outgoing frames: `base` plus a uniform draw in `[0, jitter]`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Latency {
    pub base: Duration,
    pub jitter: Duration,
}

impl std::str::FromStr for Latency {
    type Err = String;

    /// `MS` or `MS:JITTER_MS`.
    fn from_str(s: &str) -> Result<Self, String> {
        let ms = |v: &str| match v.trim().parse::<f64>() {
            Ok(x) if x.is_finite() && (0.0..=10_000.0).contains(&x) => {
                Ok(Duration::from_secs_f64(x / 1e3))
            }
            _ => Err(format!("{v:?}: expected milliseconds in 0..=10000")),
        };
        let (base, jitter) = s.split_once(':').unwrap_or((s, "0"));
        Ok(Self {
            base: ms(base)?,
            jitter: ms(jitter)?,
        })
    }
}

/// Outgoing frames waiting for their release time.
pub struct Impairment {
    corrupt: f64,
    drop: f64,
    latency: Latency,
    rng: ChaCha8Rng,
    queue: VecDeque<(Instant, Vec<u8>)>,
}

impl Impairment {
    /// `corrupt` and `drop` are per-frame probabilities in [0, 1].
    pub fn new(corrupt: f64, drop: f64, latency: Latency, seed: u64) -> Self {
        Self {
            corrupt,
            drop,
            latency,
            rng: ChaCha8Rng::seed_from_u64(seed),
            queue: VecDeque::new(),
        }
    }

    /// Queues one encoded frame: maybe dropped, maybe with one bit flipped, released after the latency.
    pub fn send(&mut self, mut frame: Vec<u8>, now: Instant) {
        if self.drop > 0.0 && self.rng.random_bool(self.drop) {
            return;
        }
        if self.corrupt > 0.0 && self.rng.random_bool(self.corrupt) && !frame.is_empty() {
            let bit = self.rng.random_range(0..frame.len() * 8);
            frame[bit / 8] ^= 1 << (bit % 8);
        }
        let jitter = if self.latency.jitter.is_zero() {
            Duration::ZERO
        } else {
            self.latency
                .jitter
                .mul_f64(self.rng.random_range(0.0..=1.0))
        };
        let mut release = now + self.latency.base + jitter;
        if let Some((last, _)) = self.queue.back() {
            release = release.max(*last);
        }
        self.queue.push_back((release, frame));
    }

    /// The next frame whose release time has come.
    pub fn due(&mut self, now: Instant) -> Option<Vec<u8>> {
        match self.queue.front() {
            Some((at, _)) if *at <= now => self.queue.pop_front().map(|(_, f)| f),
            _ => None,
        }
    }

    /// When the next queued frame is released.
    pub fn next_release(&self) -> Option<Instant> {
        self.queue.front().map(|(at, _)| *at)
    }

    /// Forgets everything queued (the line went down).
    pub fn clear(&mut self) {
        self.queue.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_parses_with_and_without_jitter_and_rejects_nonsense() {
        assert_eq!(
            "5".parse::<Latency>().unwrap().base,
            Duration::from_millis(5)
        );
        let l: Latency = "2.5:1".parse().unwrap();
        assert_eq!(l.jitter, Duration::from_millis(1));
        assert!("x".parse::<Latency>().is_err());
        assert!("-1".parse::<Latency>().is_err());
        assert!("1:NaN".parse::<Latency>().is_err());
    }

    #[test]
    fn same_seed_damages_the_same_frames_and_order_is_kept() {
        let run = |seed| {
            let mut imp = Impairment::new(0.3, 0.3, "1:5".parse().unwrap(), seed);
            let t = Instant::now();
            for i in 0..200u8 {
                imp.send(vec![i; 8], t);
            }
            let mut out = Vec::new();
            while let Some(f) = imp.due(t + Duration::from_secs(1)) {
                out.push(f);
            }
            out
        };
        let a = run(7);
        assert_eq!(a, run(7));
        assert_ne!(a, run(8));
        assert!(a.len() > 100 && a.len() < 180, "{} kept", a.len());
        // A flipped bit changes one byte of eight: the middle of the sorted bytes is the frame's index.
        let firsts: Vec<_> = a
            .iter()
            .map(|f| {
                let mut b = f.clone();
                b.sort();
                b[4]
            })
            .collect();
        assert!(firsts.windows(2).all(|w| w[0] <= w[1]));
    }
}
