//! Injected time. The simulator and `eval` run on a [`SimClock`] that jumps forward instantly when asked
//! to wait, so a seeded run is deterministic and far faster than real time; hardware runs on a
//! [`WallClock`]. Times are seconds since the clock started (f64: microsecond resolution for centuries).

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

pub trait Clock: Send + Sync {
    /// Seconds since the clock started.
    fn now(&self) -> f64;
    /// Wait until `t` (seconds since start); returns at once when `t` has passed.
    fn sleep_until(&self, t: f64);
    /// True when waiting costs no wall time (simulated time).
    fn is_simulated(&self) -> bool;
    /// Seconds of this clock per wall-clock second, for clocks tied to the wall (1 for the wall itself);
    /// `None` when there is no fixed rate (simulated time, a replay). A front end's wall-time limits (the
    /// deadman's 200 ms) are converted with it.
    fn wall_rate(&self) -> Option<f64> {
        None
    }
}

/// Real time, for hardware and the interactive simulator.
#[derive(Debug, Clone)]
pub struct WallClock {
    start: Instant,
}

impl WallClock {
    pub fn new() -> WallClock {
        WallClock {
            start: Instant::now(),
        }
    }
}

impl Default for WallClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for WallClock {
    fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
    fn sleep_until(&self, t: f64) {
        let dt = t - self.now();
        if dt > 0.0 {
            std::thread::sleep(Duration::from_secs_f64(dt));
        }
    }
    fn is_simulated(&self) -> bool {
        false
    }
    fn wall_rate(&self) -> Option<f64> {
        Some(1.0)
    }
}

/// Wall time sped up by a constant factor, for watching the simulator babble faster than real time in
/// the TUI: `now()` runs `scale` times faster than the wall, and `sleep_until` sleeps accordingly.
#[derive(Debug, Clone)]
pub struct ScaledClock {
    start: Instant,
    scale: f64,
}

impl ScaledClock {
    /// `scale` is clamped to 0.01..=1000.
    pub fn new(scale: f64) -> ScaledClock {
        let scale = if scale.is_finite() {
            scale.clamp(0.01, 1000.0)
        } else {
            1.0
        };
        ScaledClock {
            start: Instant::now(),
            scale,
        }
    }
}

impl Clock for ScaledClock {
    fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64() * self.scale
    }
    fn sleep_until(&self, t: f64) {
        let dt = (t - self.now()) / self.scale;
        if dt > 0.0 {
            std::thread::sleep(Duration::from_secs_f64(dt));
        }
    }
    fn is_simulated(&self) -> bool {
        false
    }
    fn wall_rate(&self) -> Option<f64> {
        Some(self.scale)
    }
}

/// Simulated time: `sleep_until` moves time forward at once. Stored as f64 bits so the clock can be
/// shared between the engine and the simulated devices without a lock.
#[derive(Debug, Default)]
pub struct SimClock {
    bits: AtomicU64,
}

impl SimClock {
    pub fn new() -> SimClock {
        SimClock {
            bits: AtomicU64::new(0f64.to_bits()),
        }
    }

    /// Move time forward by `dt` seconds (negative values are ignored: time never runs back).
    pub fn advance(&self, dt: f64) {
        self.sleep_until(self.now() + dt);
    }
}

impl Clock for SimClock {
    fn now(&self) -> f64 {
        f64::from_bits(self.bits.load(Ordering::Acquire))
    }
    fn sleep_until(&self, t: f64) {
        // fetch_update keeps the clock monotonic even if two threads race to move it.
        let _ = self.bits.fetch_update(Ordering::AcqRel, Ordering::Acquire, |b| {
            (t > f64::from_bits(b)).then_some(t.to_bits())
        });
    }
    fn is_simulated(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_jumps_and_never_runs_back() {
        let c = SimClock::new();
        c.sleep_until(2.5);
        assert_eq!(c.now(), 2.5);
        c.sleep_until(1.0);
        assert_eq!(c.now(), 2.5);
        c.advance(0.5);
        assert_eq!(c.now(), 3.0);
    }

    #[test]
    fn scaled_clock_runs_faster_than_the_wall() {
        let c = ScaledClock::new(50.0);
        let wall = Instant::now();
        c.sleep_until(0.5);
        let waited = wall.elapsed().as_secs_f64();
        assert!(c.now() >= 0.5, "clock at {}", c.now());
        // 0.5 s of scaled time is 10 ms of wall time: not less, and far less than the 0.5 s an unscaled
        // clock would take, with plenty of slack for a loaded machine.
        assert!((0.009..2.0).contains(&waited), "waited {waited} s of wall time");
    }
}
