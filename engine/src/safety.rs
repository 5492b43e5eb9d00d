//! Safety as decorators around any [`Arm`], in the manner of openrr's `arci` limiters: nothing reaches a
//! device without passing them, whatever front end or job produced the command. [`safe_arm`] stacks them:
//!
//! `EStopLatch( SpeedLimit( JointLimitClamp( device ) ) )`
//!
//! - [`JointLimitClamp`] refuses non-finite targets and targets outside NAO's published limits, and clamps
//!   targets that fall in the margin band just inside the limits (default 2°) back to the margin.
//! - [`SpeedLimit`] bounds the change of target per control period to `speed_fraction × max speed × period`
//!   for each joint, so a far target becomes a ramp, never a jump.
//! - [`EStopLatch`] refuses every command while the shared [`EStop`] is latched; the first command after it
//!   latches is replaced by a hold at the arm's *measured* position, so the arm stops where it is.

use crate::devices::{Arm, ArmState, DeviceError, LinkState};
use crate::joints::{JointAngles, RIGHT_ARM};
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SafetyConfig {
    /// Margin inside each published joint limit, radians (default 2°).
    pub margin: f64,
    /// Fraction of each joint's published max speed that commands may ask for (0..1].
    pub speed_fraction: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig {
            margin: 2f64.to_radians(),
            speed_fraction: 0.5,
        }
    }
}

/// The e-stop latch shared by every front end and decorator. Cloning shares the latch.
#[derive(Debug, Clone, Default)]
pub struct EStop {
    latched: Arc<AtomicBool>,
    reason: Arc<Mutex<Option<String>>>,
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

/// Refuses non-finite or out-of-limit targets, clamps targets in the margin band.
pub struct JointLimitClamp<A: Arm> {
    inner: A,
    margin: f64,
}

impl<A: Arm> JointLimitClamp<A> {
    pub fn new(inner: A, margin: f64) -> Self {
        JointLimitClamp { inner, margin }
    }
}

impl<A: Arm> Arm for JointLimitClamp<A> {
    fn read(&mut self) -> Result<ArmState, DeviceError> {
        self.inner.read()
    }
    fn command(&mut self, target: &JointAngles) -> Result<(), DeviceError> {
        target.check_limits(0.0).map_err(|e| {
            tracing::warn!(%e, "joint-limit decorator refused a command");
            DeviceError::Refused {
                device: self.inner.describe(),
                reason: e.to_string(),
            }
        })?;
        let mut clamped = *target;
        for spec in RIGHT_ARM {
            let v = &mut clamped[spec.joint];
            *v = v.clamp(spec.min + self.margin, spec.max - self.margin);
        }
        self.inner.command(&clamped)
    }
    fn set_stiffness(&mut self, stiffness: f64) -> Result<(), DeviceError> {
        if !(0.0..=1.0).contains(&stiffness) {
            return Err(DeviceError::Refused {
                device: self.inner.describe(),
                reason: format!("stiffness {stiffness} is outside 0..1"),
            });
        }
        self.inner.set_stiffness(stiffness)
    }
    fn control_period(&self) -> f64 {
        self.inner.control_period()
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
    fn link(&self) -> LinkState {
        self.inner.link()
    }
}

/// Bounds each joint's change of target per control period.
pub struct SpeedLimit<A: Arm> {
    inner: A,
    max_step: [f64; 5],
    last: Option<JointAngles>,
}

impl<A: Arm> SpeedLimit<A> {
    pub fn new(inner: A, speed_fraction: f64) -> Self {
        let period = inner.control_period();
        let fraction = speed_fraction.clamp(0.0, 1.0);
        let max_step = RIGHT_ARM.map(|s| s.max_speed * fraction * period);
        SpeedLimit {
            inner,
            max_step,
            last: None,
        }
    }
}

impl<A: Arm> Arm for SpeedLimit<A> {
    fn read(&mut self) -> Result<ArmState, DeviceError> {
        self.inner.read()
    }
    fn command(&mut self, target: &JointAngles) -> Result<(), DeviceError> {
        // The first command after start (or after a refusal) ramps from the measured position.
        let from = match self.last {
            Some(l) => l,
            None => self.inner.read()?.measured,
        };
        let mut limited = *target;
        for i in 0..5 {
            let d = (target.0[i] - from.0[i]).clamp(-self.max_step[i], self.max_step[i]);
            limited.0[i] = from.0[i] + d;
        }
        match self.inner.command(&limited) {
            Ok(()) => {
                self.last = Some(limited);
                Ok(())
            }
            Err(e) => {
                self.last = None;
                Err(e)
            }
        }
    }
    fn set_stiffness(&mut self, stiffness: f64) -> Result<(), DeviceError> {
        self.inner.set_stiffness(stiffness)
    }
    fn control_period(&self) -> f64 {
        self.inner.control_period()
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
    fn link(&self) -> LinkState {
        self.inner.link()
    }
}

/// Refuses commands while the e-stop is latched, holding the arm at its measured position.
pub struct EStopLatch<A: Arm> {
    inner: A,
    estop: EStop,
    held: bool,
}

impl<A: Arm> EStopLatch<A> {
    pub fn new(inner: A, estop: EStop) -> Self {
        EStopLatch {
            inner,
            estop,
            held: false,
        }
    }
}

impl<A: Arm> Arm for EStopLatch<A> {
    fn read(&mut self) -> Result<ArmState, DeviceError> {
        self.inner.read()
    }
    fn command(&mut self, target: &JointAngles) -> Result<(), DeviceError> {
        if self.estop.is_latched() {
            if !self.held {
                // Hold where the arm *is*, not where it was told to go: the first command after the
                // latch becomes a hold at the measured angles.
                let measured = self.inner.read()?.measured;
                self.inner.command(&measured)?;
                self.held = true;
            }
            return Err(DeviceError::EStopLatched {
                device: self.inner.describe(),
            });
        }
        self.held = false;
        self.inner.command(target)
    }
    fn set_stiffness(&mut self, stiffness: f64) -> Result<(), DeviceError> {
        // Lowering stiffness is always allowed (it is one of the e-stop's own responses); raising is not.
        if self.estop.is_latched() && stiffness > self.inner.read()?.stiffness {
            return Err(DeviceError::EStopLatched {
                device: self.inner.describe(),
            });
        }
        self.inner.set_stiffness(stiffness)
    }
    fn control_period(&self) -> f64 {
        self.inner.control_period()
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
    fn link(&self) -> LinkState {
        self.inner.link()
    }
}

/// Boxed arms compose too.
impl Arm for Box<dyn Arm> {
    fn read(&mut self) -> Result<ArmState, DeviceError> {
        (**self).read()
    }
    fn command(&mut self, target: &JointAngles) -> Result<(), DeviceError> {
        (**self).command(target)
    }
    fn set_stiffness(&mut self, stiffness: f64) -> Result<(), DeviceError> {
        (**self).set_stiffness(stiffness)
    }
    fn control_period(&self) -> f64 {
        (**self).control_period()
    }
    fn describe(&self) -> String {
        (**self).describe()
    }
    fn link(&self) -> LinkState {
        (**self).link()
    }
}

/// Wrap a device arm in every safety decorator. This is the only way an arm enters the engine.
pub fn safe_arm(device: Box<dyn Arm>, config: &SafetyConfig, estop: EStop) -> Box<dyn Arm> {
    Box::new(EStopLatch::new(
        SpeedLimit::new(JointLimitClamp::new(device, config.margin), config.speed_fraction),
        estop,
    ))
}
