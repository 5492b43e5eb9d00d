//! The jobs: one module each. [`for_command`] makes the job a command names.

pub mod babble;
pub mod folder;
pub mod grasp;
pub mod jog;
pub mod moving;
pub mod reach;
pub mod release;
pub mod train;

pub use babble::{IkBabble, ModulationBabble};
pub use folder::FolderJob;
pub use grasp::{GraspTask, TaskConfig};
pub use jog::{JogJob, JOG_LEASE, JOG_SPEED};
pub use moving::MoveJob;
pub use reach::ReachJob;
pub use release::ReleaseJob;
pub use train::TrainJob;

use crate::command::{BabbleKind, Command, NetKind};
use crate::error::EngineError;
use crate::job::Job;
use crate::learned::Learned;
use crate::tactile::SensorLayout;
use std::path::PathBuf;

/// What the engine was configured with, for the jobs it starts: given to [`crate::Engine`] by the front
/// end (which reads the files), never read from a file here.
#[derive(Debug, Clone)]
pub struct EngineConfig {
    /// The gripper's sensors, mount and servo gains (`config/gripper_layout.toml`, `--layout`).
    pub gripper_layout: SensorLayout,
    /// The grasp task's tolerances and limits.
    pub task: TaskConfig,
}

impl Default for EngineConfig {
    /// The layout compiled in from `config/gripper_layout.toml` and the task's defaults.
    fn default() -> EngineConfig {
        EngineConfig {
            gripper_layout: SensorLayout::default_layout(),
            task: TaskConfig::default(),
        }
    }
}

/// The job a learning, reaching or task command starts, or None when the command is not a job's (the
/// engine handles it itself).
pub fn for_command(
    cmd: &Command,
    selected_target: Option<u32>,
    learned: &Learned,
    config: &EngineConfig,
) -> Result<Option<Box<dyn Job>>, EngineError> {
    match cmd {
        Command::Babble { kind, samples, seed } => {
            learned.config.validate().map_err(EngineError::Invalid)?;
            let seed = seed.unwrap_or(1);
            Ok(Some(match kind {
                BabbleKind::Modulation => Box::new(ModulationBabble::new(
                    samples.unwrap_or(learned.config.modulation_samples),
                    seed,
                )),
                BabbleKind::Ik => Box::new(IkBabble::new(samples.unwrap_or(learned.config.ik_samples), seed)),
            }))
        }
        Command::Train { net, epochs } => Ok(Some(match net {
            NetKind::Modulation => Box::new(TrainJob::modulation(learned, *epochs)?),
            NetKind::Ik => Box::new(TrainJob::ik(learned, *epochs)?),
        })),
        Command::Reach { target, refine } => {
            Ok(Some(Box::new(ReachJob::new(learned, target.clone(), *refine)?)))
        }
        Command::Save { dir } => Ok(Some(Box::new(FolderJob {
            save: true,
            dir: PathBuf::from(dir),
        }))),
        Command::Load { dir } => Ok(Some(Box::new(FolderJob {
            save: false,
            dir: PathBuf::from(dir),
        }))),
        Command::Grasp { target, step } => Ok(Some(Box::new(GraspTask::with_layout(
            learned,
            target.or(selected_target),
            *step,
            config.gripper_layout.clone(),
            config.task,
        )?))),
        Command::Release => Ok(Some(Box::new(ReleaseJob::new()))),
        _ => Ok(None),
    }
}
