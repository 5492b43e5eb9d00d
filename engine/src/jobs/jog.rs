//! Hold-to-move teleoperation of one joint (`jog JOINT +|-`).

use crate::command::Command;
use crate::error::EngineError;
use crate::job::{Job, JobCtx, JobStatus};
use crate::joints::JointAngles;
use crate::summary::{JobSummary, JobView, JogSummary, JogView};

/// How long one `jog` command keeps the joint moving, seconds of the engine's clock. A terminal that
/// reports key releases ends a jog at once (`jog stop`); one that does not repeats the key every 30-50 ms
/// after an initial delay of 250-600 ms, so the lease bridges that delay and the arm stops this long
/// after the key is let go.
pub const JOG_LEASE: f64 = 0.5;
/// Default jog speed, fraction of the joint's maximum speed (about 0.8 rad/s for the shoulder).
pub const JOG_SPEED: f64 = 0.1;

/// Hold-to-move teleoperation of one joint: each control period moves the joint's target by
/// `direction · speed · max_speed · period` while the lease lasts (the safety decorators still clamp and
/// limit every command); the job ends when the lease runs out or on `jog stop`.
pub struct JogJob {
    joint: crate::joints::Joint,
    direction: f64,
    speed: f64,
    lease_until: f64,
    target: Option<JointAngles>,
    finished: Option<JobSummary>,
    elapsed: f64,
}

impl JogJob {
    /// `speed` defaults to [`JOG_SPEED`].
    pub fn new(joint: crate::joints::Joint, direction: i8, speed: Option<f64>, lease_until: f64) -> JogJob {
        let mut job = JogJob {
            joint,
            direction: 0.0,
            speed: 0.0,
            lease_until,
            target: None,
            finished: None,
            elapsed: 0.0,
        };
        job.aim(joint, direction, speed, lease_until);
        job
    }

    /// What a `jog` command sets: at start, and on each repeat (which may change joint or direction).
    fn aim(&mut self, joint: crate::joints::Joint, direction: i8, speed: Option<f64>, lease_until: f64) {
        self.joint = joint;
        self.direction = f64::from(direction.signum());
        self.speed = speed.unwrap_or(JOG_SPEED).clamp(0.0, 1.0);
        self.lease_until = lease_until;
    }

    fn summary(&self, why: &str) -> JobSummary {
        JobSummary::Jog(JogSummary {
            joint: self.joint,
            ended: why.to_string(),
            seconds: self.elapsed,
            target: self.target,
        })
    }
}

impl Job for JogJob {
    fn name(&self) -> String {
        "jog".into()
    }
    fn moves_arm(&self) -> bool {
        true
    }
    /// What a front end shows while the key is held: which joint, which way, until when.
    fn snapshot(&self) -> JobView {
        JobView::Jog(JogView {
            joint: self.joint,
            direction: if self.direction < 0.0 { "-" } else { "+" }.into(),
            speed: self.speed,
            lease_until: self.lease_until,
        })
    }
    fn handle(&mut self, cmd: &Command, ctx: &mut JobCtx<'_>) -> Result<bool, EngineError> {
        match cmd {
            Command::Jog {
                joint,
                direction,
                speed,
            } => {
                self.aim(*joint, *direction, *speed, ctx.now() + JOG_LEASE);
                Ok(true)
            }
            Command::JogStop => {
                self.finished = Some(self.summary("released"));
                Ok(true)
            }
            _ => Ok(false),
        }
    }
    fn take_finished(&mut self) -> Option<JobSummary> {
        self.finished.take()
    }
    fn step(&mut self, ctx: &mut JobCtx<'_>) -> Result<JobStatus, EngineError> {
        if ctx.now() > self.lease_until {
            return Ok(JobStatus::Done(self.summary("lease ran out")));
        }
        let period = ctx.devices.arm.control_period();
        self.elapsed += period;
        let mut target = match self.target {
            Some(t) => t,
            None => ctx.devices.arm.read()?.commanded,
        };
        let spec = self.joint.spec();
        // Stop at the safety margin instead of pressing a clamped command against it.
        let margin = crate::safety::SafetyConfig::default().margin;
        let step = self.direction * self.speed * spec.max_speed * period;
        target[self.joint] = (target[self.joint] + step).clamp(spec.min + margin, spec.max - margin);
        self.target = Some(target);
        ctx.devices.arm.command(&target)?;
        Ok(JobStatus::Running)
    }
}
