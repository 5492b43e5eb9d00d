//! `release` with no task running.

use crate::devices::GripperCommand;
use crate::error::EngineError;
use crate::job::{Job, JobCtx, JobStatus};
use crate::summary::{JobSummary, ReleaseSummary};

/// `release` with no task running: deflate the gripper and wait until it is open.
pub struct ReleaseJob {
    started: Option<f64>,
}

impl ReleaseJob {
    pub fn new() -> ReleaseJob {
        ReleaseJob { started: None }
    }
}

impl Default for ReleaseJob {
    fn default() -> Self {
        ReleaseJob::new()
    }
}

impl Job for ReleaseJob {
    fn name(&self) -> String {
        "release".into()
    }
    fn moves_arm(&self) -> bool {
        false
    }
    fn step(&mut self, ctx: &mut JobCtx<'_>) -> Result<JobStatus, EngineError> {
        let now = ctx.now();
        let started = match self.started {
            Some(t) => t,
            None => {
                ctx.devices.gripper.command(GripperCommand::Deflate)?;
                self.started = Some(now);
                now
            }
        };
        let g = ctx.devices.gripper.state()?;
        if g.inflation <= 0.01 || now - started > 10.0 {
            return Ok(JobStatus::Done(JobSummary::Release(ReleaseSummary {
                phase: crate::jobs::grasp::Phase::Released,
                inflation: g.inflation,
                seconds: now - started,
            })));
        }
        // Not an arm job, so the engine does not pace it: advance simulated time a little per step.
        ctx.clock.sleep_until(now + 0.01);
        Ok(JobStatus::Running)
    }
}
