//! What has been learned so far: the babbling data sets and the trained networks, and the commands that
//! start learning and reaching jobs. Filled in by the learning work.

use crate::command::Command;
use crate::engine::{EngineError, Job};
use serde::Serialize;

#[derive(Default)]
pub struct Learned {}

#[derive(Debug, Clone, Default, Serialize)]
pub struct LearnedSummary {}

impl Learned {
    pub fn summary(&self) -> LearnedSummary {
        LearnedSummary {}
    }
}

/// The job a learning, reaching or task command starts, or None when this build has no such job.
pub fn job_for(
    _cmd: &Command,
    _selected_target: Option<u32>,
    _learned: &Learned,
) -> Result<Option<Box<dyn Job>>, EngineError> {
    Ok(None)
}
