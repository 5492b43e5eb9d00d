//! Modulation babbling: random α per learned joint, one CPG plateau, the measured Δθ.

use super::{near_limit, progress_event, refused, start_warning};
use crate::dataset::ModulationSample;
use crate::devices::{Arm, DeviceError};
use crate::error::EngineError;
use crate::event::{BabbleSampleData, Event, SampleKind};
use crate::job::{Job, JobCtx, JobStatus};
use crate::joints::{Joint, JointAngles, LEARNED_JOINTS};
use crate::learned::Learned;
use crate::motion::{theta_init, CpgMotion};
use crate::summary::{JobSummary, JobView, ModulationBabbleSummary, ModulationBabbleView};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Share of modulation-babbling moves (per joint) that go to the far end of the babbling range. A
/// quarter covered the range as well but made more moves collide, and the few hundred actions of a
/// quick session then trained worse nets (tests/camera_cli.rs's reach test failed with it); a tenth
/// keeps both (measured, docs/PERFORMANCE.md "Learning and reaching, round 3").
const FAR_MOVE_SHARE: f64 = 0.1;

/// Modulation babbling: `actions` CPG actions, one (α, Δθ) sample per learned joint each.
pub struct ModulationBabble {
    actions: usize,
    done: usize,
    kept: usize,
    dropped: usize,
    rng: ChaCha8Rng,
    motion: Option<(CpgMotion, JointAngles, [f64; 4])>,
    before: Option<JointAngles>,
    started: bool,
    refused: usize,
    /// Samples kept per learned joint, and the newest one, for the front ends.
    per_joint: [usize; 4],
    last: Option<ModulationSample>,
}

impl ModulationBabble {
    pub fn new(actions: usize, seed: u64) -> ModulationBabble {
        ModulationBabble {
            actions,
            done: 0,
            kept: 0,
            dropped: 0,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x6d6f_6475),
            motion: None,
            before: None,
            started: false,
            refused: 0,
            per_joint: [0; 4],
            last: None,
        }
    }

    fn summary(&self, learned: &Learned) -> JobSummary {
        JobSummary::ModulationBabble(ModulationBabbleSummary {
            actions: self.done,
            kept: self.kept,
            dropped: self.dropped,
            refused: self.refused,
            modulation_samples: learned.modulation_data.len(),
        })
    }
}

impl Job for ModulationBabble {
    fn name(&self) -> String {
        "babble modulation".into()
    }
    fn moves_arm(&self) -> bool {
        true
    }
    fn progress(&self) -> (u64, u64) {
        (self.done as u64, self.actions as u64)
    }
    fn snapshot(&self) -> JobView {
        JobView::ModulationBabble(ModulationBabbleView {
            cpg: self.cpg_state(),
            dropped: self.dropped,
            kept: self.kept,
            last: self.last,
            per_joint: self.per_joint,
            refused: self.refused,
        })
    }
    fn cpg_state(&self) -> Option<crate::cpg::CpgState> {
        self.motion.as_ref().map(|m| m.0.cpg_state())
    }
    fn step(&mut self, ctx: &mut JobCtx<'_>) -> Result<JobStatus, EngineError> {
        if !self.started {
            self.started = true;
            start_warning(ctx);
        }
        let config = ctx.learned.config.clone();
        if self.motion.is_none() {
            if self.done >= self.actions {
                return Ok(JobStatus::Done(self.summary(ctx.learned)));
            }
            let state = ctx.devices.arm.read()?;
            let mut start = theta_init(&state, config.settle_tolerance);
            start[Joint::RWristYaw] = config.wrist_yaw;
            let mut alpha = [0.0; 4];
            for (i, j) in LEARNED_JOINTS.iter().enumerate() {
                let (lo, hi) = config.ranges[i];
                let theta = start[*j];
                // Some moves go to the far end of the range (the last tenth of it): a reach may ask for a
                // move across the whole range, which uniform α from a random start almost never
                // babbles, and a net asked for a Δθ beyond its data extrapolates badly (measured: with
                // uniform α RShoulderPitch was babbled only up to +1.50 of its 1.8 rad span, and 2 of 100
                // eval moves were 0.02 rad off, 4x its mean error over the others). α for it from the
                // CPG's own settled curve, which is all the babbler knows before the nets exist.
                if (lo..=hi).contains(&theta) && self.rng.random_bool(FAR_MOVE_SHARE) {
                    let inset = self.rng.random_range(0.0..0.1) * (hi - lo);
                    let target = if theta - lo > hi - theta {
                        lo + inset
                    } else {
                        hi - inset
                    };
                    alpha[i] = crate::learned::invert_plateau(target - theta, i, &config.cpg);
                    continue;
                }
                // Random α, redrawn until the plateau's target stays inside the babbling range; α = 0
                // (no motion) always fits, so the last resort never leaves the range.
                alpha[i] = 0.0;
                for _ in 0..64 {
                    let a: f64 = self
                        .rng
                        .random_range(-crate::cpg::ALPHA_RANGE..crate::cpg::ALPHA_RANGE);
                    let target = theta + crate::cpg::plateau_delta_joint(a, i, &config.cpg);
                    let inside = (lo..=hi).contains(&target);
                    // Starting outside the range (the rest pose), any move towards it is fine.
                    let towards = !(lo..=hi).contains(&theta)
                        && (target - theta).signum() == (0.5 * (lo + hi) - theta).signum();
                    if inside || towards {
                        alpha[i] = a;
                        break;
                    }
                }
            }
            let before = self.before.unwrap_or(state.measured);
            self.motion = Some((CpgMotion::new(start, alpha, &config.cpg), before, alpha));
        }
        let Some((motion, before, alpha)) = self.motion.as_mut() else {
            return Ok(JobStatus::Running);
        };
        let settled = match motion.step(&mut *ctx.devices.arm, &config) {
            Ok(Some(s)) => s,
            Ok(None) => return Ok(JobStatus::Running),
            Err(e @ DeviceError::Refused { .. }) => {
                // The safety decorators refused this move (e.g. a self-collision): drop it and babble on
                // from where the arm is.
                self.motion = None;
                self.done += 1;
                self.dropped += 4;
                self.before = None;
                refused(ctx, &mut self.refused, &e);
                return Ok(JobStatus::Running);
            }
            Err(e) => return Err(e.into()),
        };
        let (before, alpha, clamped) = (*before, *alpha, motion.clamped());
        self.motion = None;
        self.done += 1;
        for (i, j) in LEARNED_JOINTS.iter().enumerate() {
            let keep = settled.settled
                && !clamped
                && !near_limit(&settled.measured, *j, config.limit_guard)
                && !near_limit(&before, *j, config.limit_guard);
            if !keep {
                self.dropped += 1;
                continue;
            }
            let s = ModulationSample {
                joint: *j,
                alpha: alpha[i],
                delta: settled.measured[*j] - before[*j],
                theta_init: before[*j],
            };
            ctx.learned.add_modulation_sample(s)?;
            self.kept += 1;
            self.per_joint[i] += 1;
            self.last = Some(s);
            let time = ctx.now();
            ctx.emit(Event::BabbleSample {
                time,
                kind: SampleKind::Modulation,
                index: ctx.learned.modulation_data.len() as u64,
                sample: BabbleSampleData::Modulation(s),
            });
        }
        self.before = Some(settled.measured);
        if self.done.is_multiple_of(config.progress_every.max(1)) || self.done == self.actions {
            progress_event(ctx, &self.name(), self.done as u64, self.actions as u64);
        }
        Ok(JobStatus::Running)
    }
}
