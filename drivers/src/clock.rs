//! Time as an injected dependency.
//!
//! The picking sequence, the virtual arm and the emulated tools never read the wall clock directly: they
//! ask a [`Clock`]. A simulation shares one [`SimClock`] between all of them and advances it explicitly,
//! so the same seed gives the same run regardless of how fast the host machine is.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// A monotonic time source, in seconds since an arbitrary origin.
pub trait Clock: Send + Sync {
    fn now(&self) -> f64;
}

/// Simulated time, shared by cloning; advanced only by [`SimClock::advance`].
#[derive(Clone, Default, Debug)]
pub struct SimClock {
    nanos: Arc<AtomicU64>,
}

impl SimClock {
    pub fn new() -> Self {
        Self::default()
    }

    /// Moves simulated time forward by `seconds` (negative or non-finite steps are ignored).
    pub fn advance(&self, seconds: f64) {
        if seconds.is_finite() && seconds > 0.0 {
            self.nanos
                .fetch_add((seconds * 1e9).round() as u64, Ordering::SeqCst);
        }
    }
}

impl Clock for SimClock {
    fn now(&self) -> f64 {
        self.nanos.load(Ordering::SeqCst) as f64 * 1e-9
    }
}

/// The host's monotonic clock, for real hardware.
#[derive(Debug)]
pub struct SystemClock {
    origin: Instant,
}

impl Default for SystemClock {
    fn default() -> Self {
        Self {
            origin: Instant::now(),
        }
    }
}

impl Clock for SystemClock {
    fn now(&self) -> f64 {
        self.origin.elapsed().as_secs_f64()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_is_shared_and_only_moves_forward() {
        let a = SimClock::new();
        let b = a.clone();
        a.advance(1.5);
        a.advance(-3.0);
        a.advance(f64::NAN);
        assert!((b.now() - 1.5).abs() < 1e-12);
    }
}
