//! `save DIR` and `load DIR`: the learned models and data to or from a session folder.

use crate::error::EngineError;
use crate::job::{Job, JobCtx, JobStatus};
use crate::summary::{JobSummary, LoadedSummary};
use std::path::PathBuf;

/// Saves or loads a session folder: one step, no motion.
pub struct FolderJob {
    pub save: bool,
    pub dir: PathBuf,
}

impl Job for FolderJob {
    fn name(&self) -> String {
        if self.save { "save" } else { "load" }.into()
    }
    fn moves_arm(&self) -> bool {
        false
    }
    fn step(&mut self, ctx: &mut JobCtx<'_>) -> Result<JobStatus, EngineError> {
        let warnings = if self.save {
            ctx.learned.save(&self.dir)?
        } else {
            ctx.learned.load(&self.dir)?
        };
        let now = ctx.now();
        for w in &warnings {
            ctx.emit(crate::event::Event::Warning {
                time: now,
                message: w.clone(),
            });
        }
        let s = ctx.learned.summary();
        Ok(JobStatus::Done(JobSummary::Loaded(LoadedSummary {
            dir: self.dir.display().to_string(),
            modulation_samples: s.modulation_samples,
            ik_samples: s.ik_samples,
            modulation_trained: s.modulation_trained,
            ik_trained: s.ik_trained,
            warnings,
        })))
    }
}
