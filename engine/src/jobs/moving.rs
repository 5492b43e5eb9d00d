//! `move JOINTS [speed=F]` and `rest`: a straight joint-space line to a pose.

use crate::error::EngineError;
use crate::job::{Job, JobCtx, JobStatus};
use crate::joints::JointAngles;
use crate::summary::{JobSummary, MoveSummary};

/// Move to joint angles on a straight joint-space line at a fraction of each joint's max speed, then
/// wait until the encoders settle.
pub struct MoveJob {
    target: JointAngles,
    speed: f64,
    from: Option<JointAngles>,
    elapsed: f64,
    duration: f64,
    limp_after: bool,
}

impl MoveJob {
    pub fn new(target: JointAngles, speed: f64) -> MoveJob {
        MoveJob {
            target,
            speed,
            from: None,
            elapsed: 0.0,
            duration: 0.0,
            limp_after: false,
        }
    }
    pub fn then_limp(mut self) -> MoveJob {
        self.limp_after = true;
        self
    }
}

impl Job for MoveJob {
    fn name(&self) -> String {
        if self.limp_after {
            "rest".into()
        } else {
            "move".into()
        }
    }
    fn moves_arm(&self) -> bool {
        true
    }
    fn step(&mut self, ctx: &mut JobCtx<'_>) -> Result<JobStatus, EngineError> {
        let period = ctx.devices.arm.control_period();
        let from = match self.from {
            Some(f) => f,
            None => {
                let m = ctx.devices.arm.read()?.measured;
                // All joints start and end together: the slowest joint sets the duration.
                self.duration = crate::joints::RIGHT_ARM
                    .iter()
                    .map(|s| (self.target[s.joint] - m[s.joint]).abs() / (s.max_speed * self.speed))
                    .fold(0.0, f64::max);
                self.from = Some(m);
                m
            }
        };
        self.elapsed += period;
        let s = if self.duration <= 0.0 {
            1.0
        } else {
            (self.elapsed / self.duration).min(1.0)
        };
        // Smoothstep: zero speed at both ends.
        let s = s * s * (3.0 - 2.0 * s);
        let mut cmd = from;
        for i in 0..5 {
            cmd.0[i] = from.0[i] + (self.target.0[i] - from.0[i]) * s;
        }
        ctx.devices.arm.command(&cmd)?;
        let measured = ctx.devices.arm.read()?.measured;
        let err = (0..5)
            .map(|i| (measured.0[i] - self.target.0[i]).abs())
            .fold(0.0, f64::max);
        let settle_timeout = self.duration + 2.0;
        if (s >= 1.0 && err < 0.01) || self.elapsed > settle_timeout {
            if self.limp_after {
                ctx.devices.arm.set_stiffness(0.0)?;
            }
            return Ok(JobStatus::Done(JobSummary::Move(MoveSummary {
                target: self.target,
                measured,
                max_error_rad: err,
                settled: err < 0.01,
                seconds: self.elapsed,
            })));
        }
        Ok(JobStatus::Running)
    }
    fn progress(&self) -> (u64, u64) {
        ((self.elapsed * 1000.0) as u64, (self.duration * 1000.0) as u64)
    }
}
