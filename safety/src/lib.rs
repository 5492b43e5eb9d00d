//! Safety as decorators around any [`Arm`], in the manner of openrr's `arci` limiters: nothing reaches a
//! device without passing them, whatever front end or job produced the command. [`safe_arm`] stacks them:
//!
//! `EStopLatch( JointLimitClamp( SpeedLimit( SelfCollisionGuard( device ) ) ) )`
//!
//! The limit check comes before the speed limit so that a target outside the limits is refused whole
//! rather than approached step by step; the collision check sees the very steps the device will get.
//!
//! - [`JointLimitClamp`] refuses non-finite targets and targets outside NAO's published limits, and clamps
//!   targets that fall in the margin band just inside the limits (default 2°) back to the margin.
//! - [`SpeedLimit`] bounds the change of target per control period to `speed_fraction × max speed × period`
//!   for each joint, so a far target becomes a ramp, never a jump.
//! - [`SelfCollisionGuard`] refuses a step whose straight joint-space path would bring an arm link into
//!   the torso, head or thighs ([`softgrasp_body::collision`]).
//! - [`EStopLatch`] refuses every command while the shared [`EStop`] is latched; the first command after it
//!   latches is replaced by a hold at the arm's *measured* position, so the arm stops where it is.

use serde::{Deserialize, Serialize};
use softgrasp_hal::devices::{Arm, ArmState, DeviceError, LinkState};
use softgrasp_hal::joints::{JointAngles, RIGHT_ARM};
pub use softgrasp_hal::EStop;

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

/// Refuses a command whose path from the last accepted one would hit the body.
pub struct SelfCollisionGuard<A: Arm> {
    inner: A,
    last: Option<JointAngles>,
}

impl<A: Arm> SelfCollisionGuard<A> {
    pub fn new(inner: A) -> Self {
        SelfCollisionGuard { inner, last: None }
    }
}

impl<A: Arm> Arm for SelfCollisionGuard<A> {
    fn read(&mut self) -> Result<ArmState, DeviceError> {
        self.inner.read()
    }
    fn command(&mut self, target: &JointAngles) -> Result<(), DeviceError> {
        let from = match self.last {
            Some(l) => l,
            None => self.inner.read()?.measured,
        };
        if let Err(c) = softgrasp_body::collision::check_path(&from, target) {
            tracing::warn!(%c, "self-collision decorator refused a command");
            self.last = None;
            return Err(DeviceError::Refused {
                device: self.inner.describe(),
                reason: c.to_string(),
            });
        }
        self.inner.command(target)?;
        self.last = Some(*target);
        Ok(())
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

/// Wrap a device arm in every safety decorator. This is the only way an arm enters the engine.
pub fn safe_arm(device: Box<dyn Arm>, config: &SafetyConfig, estop: EStop) -> Box<dyn Arm> {
    Box::new(EStopLatch::new(
        JointLimitClamp::new(
            SpeedLimit::new(SelfCollisionGuard::new(device), config.speed_fraction),
            config.margin,
        ),
        estop,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::sync::{Arc, Mutex};

    /// A fake arm (the one place a stand-in is needed: there is no robot here) that tracks perfectly and
    /// remembers every command that reached it.
    struct FakeArm {
        seen: Arc<Mutex<Vec<JointAngles>>>,
        at: JointAngles,
    }

    impl Arm for FakeArm {
        fn read(&mut self) -> Result<ArmState, DeviceError> {
            Ok(ArmState {
                time: 0.0,
                measured: self.at,
                commanded: self.at,
                stiffness: 1.0,
            })
        }
        fn command(&mut self, target: &JointAngles) -> Result<(), DeviceError> {
            self.seen.lock().unwrap().push(*target);
            self.at = *target;
            Ok(())
        }
        fn set_stiffness(&mut self, _: f64) -> Result<(), DeviceError> {
            Ok(())
        }
        fn control_period(&self) -> f64 {
            0.01
        }
        fn describe(&self) -> String {
            "fake".into()
        }
    }

    fn stack(start: JointAngles) -> (Box<dyn Arm>, Arc<Mutex<Vec<JointAngles>>>, EStop) {
        let seen = Arc::new(Mutex::new(Vec::new()));
        let estop = EStop::new();
        let arm = safe_arm(
            Box::new(FakeArm {
                seen: seen.clone(),
                at: start,
            }),
            &SafetyConfig::default(),
            estop.clone(),
        );
        (arm, seen, estop)
    }

    const START: JointAngles = JointAngles([0.2, -0.3, 0.5, 0.6, 0.0]);

    #[test]
    fn far_target_becomes_a_ramp_within_the_speed_limit() {
        let (mut arm, seen, _) = stack(START);
        let target = JointAngles([1.0, -0.3, 0.5, 0.6, 0.0]);
        for _ in 0..200 {
            arm.command(&target).unwrap();
        }
        let seen = seen.lock().unwrap();
        let step = RIGHT_ARM[0].max_speed * SafetyConfig::default().speed_fraction * 0.01;
        assert!((seen[0].0[0] - START.0[0] - step).abs() < 1e-12);
        assert!((seen.last().unwrap().0[0] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn non_finite_and_out_of_limit_commands_are_refused_with_the_joint_named() {
        let (mut arm, seen, _) = stack(START);
        let mut bad = START;
        bad.0[1] = f64::NAN;
        let e = arm.command(&bad).unwrap_err().to_string();
        assert!(e.contains("RShoulderRoll") && e.contains("finite"), "{e}");
        bad.0[1] = 0.5;
        let e = arm.command(&bad).unwrap_err().to_string();
        assert!(e.contains("RShoulderRoll") && e.contains("outside"), "{e}");
        assert!(seen.lock().unwrap().is_empty());
    }

    #[test]
    fn margin_band_is_clamped() {
        let (mut arm, seen, _) = stack(JointAngles([0.2, -0.3, 0.5, 0.04, 0.0]));
        // ElbowRoll 0.036 rad is inside the published limit (0.0349) but inside the 2° margin.
        arm.command(&JointAngles([0.2, -0.3, 0.5, 0.036, 0.0])).unwrap();
        let got = seen.lock().unwrap()[0].0[3];
        assert!(
            (got - (RIGHT_ARM[3].min + 2f64.to_radians())).abs() < 1e-12,
            "{got}"
        );
    }

    #[test]
    fn estop_holds_at_the_measured_position_then_refuses_until_reset() {
        let (mut arm, seen, estop) = stack(START);
        arm.command(&JointAngles([0.3, -0.3, 0.5, 0.6, 0.0])).unwrap();
        let held_at = *seen.lock().unwrap().last().unwrap();
        estop.trigger("test");
        let e = arm.command(&JointAngles([0.5, -0.3, 0.5, 0.6, 0.0])).unwrap_err();
        assert!(matches!(e, DeviceError::EStopLatched { .. }));
        assert_eq!(
            *seen.lock().unwrap().last().unwrap(),
            held_at,
            "the hold is at the measured angles"
        );
        let n = seen.lock().unwrap().len();
        assert!(arm.command(&START).is_err());
        assert_eq!(
            seen.lock().unwrap().len(),
            n,
            "nothing reaches the arm while latched"
        );
        estop.reset();
        arm.command(&START).unwrap();
    }

    #[test]
    fn a_step_into_the_body_is_refused() {
        let start = JointAngles([1.5, -0.2, 0.0, 0.04, 0.0]);
        let (mut arm, seen, _) = stack(start);
        let into_thigh = JointAngles([1.5, 0.31, 0.0, 0.04, 0.0]);
        let mut refused = false;
        for _ in 0..100 {
            if let Err(e) = arm.command(&into_thigh) {
                assert!(e.to_string().contains("would hit"), "{e}");
                refused = true;
                break;
            }
        }
        assert!(
            refused,
            "the arm was driven into its own thigh: {:?}",
            seen.lock().unwrap().last()
        );
        for q in seen.lock().unwrap().iter() {
            softgrasp_body::collision::check_pose(q).unwrap();
        }
    }

    fn any_command() -> impl Strategy<Value = JointAngles> {
        // Mostly plausible targets, sometimes wild ones (outside limits, non-finite).
        let joint = prop_oneof![
            8 => -2.5f64..2.5,
            1 => prop::num::f64::ANY,
        ];
        [joint.clone(), joint.clone(), joint.clone(), joint.clone(), joint].prop_map(JointAngles)
    }

    proptest! {
        // 1000 cases of 1000 commands: 10^6 random commands through the decorators.
        #![proptest_config(ProptestConfig { cases: 1000, ..ProptestConfig::default() })]
        #[test]
        fn nothing_leaving_the_decorators_breaks_a_limit(cmds in prop::collection::vec(any_command(), 1000)) {
            let (mut arm, seen, _) = stack(START);
            for c in &cmds {
                let _ = arm.command(c);
            }
            let cfg = SafetyConfig::default();
            let mut prev = START;
            for q in seen.lock().unwrap().iter() {
                for s in RIGHT_ARM {
                    let v = q[s.joint];
                    prop_assert!(v.is_finite());
                    prop_assert!(v >= s.min + cfg.margin - 1e-12 && v <= s.max - cfg.margin + 1e-12, "{} = {v}", s.joint);
                    let step = (v - prev[s.joint]).abs();
                    prop_assert!(step <= s.max_speed * cfg.speed_fraction * 0.01 + 1e-9, "{} jumped {step}", s.joint);
                }
                prev = *q;
            }
        }
    }
}
