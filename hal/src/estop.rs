//! The e-stop latch: shared by every front end, the engine and the safety decorators. Latching it is
//! safe from any thread (a signal watcher, the TUI); whoever moves the arm checks it every period.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// The e-stop latch shared by every front end and decorator. Cloning shares the latch.
#[derive(Debug, Clone, Default)]
pub struct EStop {
    latched: Arc<AtomicBool>,
    reason: Arc<Mutex<Option<String>>>,
    /// Wakes a control loop sleeping to its next period when the latch closes, so the hold goes out at
    /// once rather than at the period's end.
    wake: Arc<(Mutex<()>, std::sync::Condvar)>,
}

impl EStop {
    pub fn new() -> EStop {
        EStop::default()
    }
    /// Latch the e-stop. Safe to call from a signal-watching thread.
    pub fn trigger(&self, reason: &str) {
        if let Ok(mut r) = self.reason.lock() {
            if r.is_none() {
                *r = Some(reason.to_string());
            }
        }
        self.latched.store(true, Ordering::SeqCst);
        // Taking the lock orders this notify after a sleeper's check of the latch (no lost wake-up).
        let (lock, cv) = &*self.wake;
        let _guard = lock.lock();
        cv.notify_all();
    }

    /// Sleep up to `limit`, returning early (true) when the e-stop latches.
    pub fn sleep_unless_latched(&self, limit: std::time::Duration) -> bool {
        let deadline = std::time::Instant::now() + limit;
        let (lock, cv) = &*self.wake;
        let mut guard = lock.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            if self.is_latched() {
                return true;
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return false;
            }
            guard = match cv.wait_timeout(guard, left) {
                Ok((g, _)) => g,
                Err(p) => p.into_inner().0,
            };
        }
    }
    pub fn reset(&self) {
        if let Ok(mut r) = self.reason.lock() {
            *r = None;
        }
        self.latched.store(false, Ordering::SeqCst);
    }
    pub fn is_latched(&self) -> bool {
        self.latched.load(Ordering::SeqCst)
    }
    pub fn reason(&self) -> Option<String> {
        self.reason.lock().ok().and_then(|r| r.clone())
    }
}
