//! One CPG plateau action streamed to the arm ([`CpgMotion`]), and holding a final command until the
//! encoders settle on it ([`Settling`]): how babbling, the reach and the grasp task move the arm.

use crate::cpg::{CpgAction, CpgParams};
use crate::devices::{Arm, ArmState, DeviceError};
use crate::joints::{JointAngles, LEARNED_JOINTS, RIGHT_ARM};
use crate::learned::LearningConfig;

/// Safety margin the arm's joint-limit decorator keeps (its default); commands are kept inside it so
/// the decorator never has to clamp a CPG target.
const COMMAND_MARGIN: f64 = 0.035;

/// Keep a command inside the published limits less the decorator's margin. Returns whether it clamped.
pub fn clamp_command(q: &mut JointAngles) -> bool {
    let mut clamped = false;
    for s in RIGHT_ARM {
        let v = q[s.joint];
        let c = v.clamp(s.min + COMMAND_MARGIN, s.max - COMMAND_MARGIN);
        if c != v {
            clamped = true;
            q[s.joint] = c;
        }
    }
    clamped
}

/// How a [`CpgMotion`] ended.
#[derive(Debug, Clone, Copy)]
pub struct Settled {
    /// Mean of the encoder readings taken once settled.
    pub measured: JointAngles,
    /// The final command (θ_init of the next action).
    pub commanded: JointAngles,
    /// False when the arm did not settle within the timeout (sample is suspect).
    pub settled: bool,
    /// Seconds from the action's start to the end of settling.
    pub seconds: f64,
}

/// One CPG plateau action on the four learned joints, streamed to the arm once per control period,
/// then held until the encoders settle on the final command.
pub struct CpgMotion {
    action: CpgAction,
    start: JointAngles,
    /// Once the CPG's targets are final: holding them until the arm settles.
    settling: Option<Settling>,
    elapsed: f64,
    clamped: bool,
}

/// A final command held until the encoders settle on it: every joint within `settle_tolerance` for
/// `settle_readings` readings in a row (averaged, as the encoders are noisy), or `settle_timeout` passed.
pub struct Settling {
    hold: JointAngles,
    since: f64,
    readings: Vec<JointAngles>,
}

impl Settling {
    /// Hold `hold` from clock `since` (seconds of the caller's own count).
    pub fn new(hold: JointAngles, since: f64) -> Settling {
        Settling {
            hold,
            since,
            readings: Vec::new(),
        }
    }

    /// One control period, `elapsed` on the caller's count: command the hold, read the arm; `Some` once
    /// it has settled (or the timeout passed).
    pub fn step(
        &mut self,
        arm: &mut dyn Arm,
        config: &LearningConfig,
        elapsed: f64,
    ) -> Result<Option<Settled>, DeviceError> {
        let fin = self.hold;
        arm.command(&fin)?;
        let state: ArmState = arm.read()?;
        let close = (0..5).all(|i| (state.measured.0[i] - fin.0[i]).abs() < config.settle_tolerance);
        if close {
            self.readings.push(state.measured);
        } else {
            self.readings.clear();
        }
        let timed_out = elapsed - self.since > config.settle_timeout;
        if self.readings.len() >= config.settle_readings || timed_out {
            let readings = if self.readings.is_empty() {
                vec![state.measured]
            } else {
                std::mem::take(&mut self.readings)
            };
            let mut mean = JointAngles::ZERO;
            for r in &readings {
                for i in 0..5 {
                    mean.0[i] += r.0[i] / readings.len() as f64;
                }
            }
            return Ok(Some(Settled {
                measured: mean,
                commanded: fin,
                settled: !timed_out,
                seconds: elapsed,
            }));
        }
        Ok(None)
    }
}

impl CpgMotion {
    /// `start` is θ_init for all five joints (RWristYaw is held at its value); `alpha` per learned joint.
    pub fn new(start: JointAngles, alpha: [f64; 4], params: &CpgParams) -> CpgMotion {
        let theta: Vec<f64> = LEARNED_JOINTS.iter().map(|j| start[*j]).collect();
        CpgMotion {
            action: CpgAction::new(&theta, &alpha, params),
            start,
            settling: None,
            elapsed: 0.0,
            clamped: false,
        }
    }

    /// True when some command had to be clamped to the safety margin.
    pub fn clamped(&self) -> bool {
        self.clamped
    }

    pub fn cpg_state(&self) -> crate::cpg::CpgState {
        self.action.state()
    }

    fn command_from(&self, targets: &[f64]) -> JointAngles {
        let mut q = self.start;
        for (j, t) in LEARNED_JOINTS.iter().zip(targets) {
            q[*j] = *t;
        }
        q
    }

    /// Advance one control period. `Some` once the arm has settled (or the timeout passed).
    pub fn step(
        &mut self,
        arm: &mut dyn Arm,
        config: &LearningConfig,
    ) -> Result<Option<Settled>, DeviceError> {
        let period = arm.control_period();
        self.elapsed += period;
        if let Some(settling) = self.settling.as_mut() {
            return settling.step(arm, config, self.elapsed);
        }
        let targets = self.action.advance(period).to_vec();
        let mut q = self.command_from(&targets);
        self.clamped |= clamp_command(&mut q);
        arm.command(&q)?;
        // The release phase that follows only returns the CPG to rest with the joint held, so the
        // motion is over for the arm once the targets are final.
        if self.action.motion_done() {
            self.settling = Some(Settling::new(q, self.elapsed));
        }
        Ok(None)
    }
}

/// θ_init for the next action: the last command when the arm sits on it (so encoder noise does not
/// enter the command), else the measured angles.
pub fn theta_init(state: &ArmState, tolerance: f64) -> JointAngles {
    let on_command = (0..5).all(|i| (state.measured.0[i] - state.commanded.0[i]).abs() < tolerance);
    if on_command {
        state.commanded
    } else {
        state.measured
    }
}
