//! What the engine tells its front ends. Every event is serde-tagged by `event`, so `--json` prints one
//! object per line and a recording stores them as they are.

use crate::dataset::{IkSample, ModulationSample};
use crate::devices::{ArmState, CubeDetection, GripperState, TactileFrame};
use crate::jobs::grasp::{Phase, Planned};
use crate::summary::{FailureKind, JobSummary};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// A command was accepted (its canonical line).
    Command {
        time: f64,
        line: String,
    },
    JobStarted {
        time: f64,
        job: String,
    },
    JobProgress {
        time: f64,
        job: String,
        done: u64,
        total: u64,
    },
    JobPaused {
        time: f64,
        job: String,
        /// Why, when the engine paused it (a lost camera); none for an operator's `pause`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        reason: Option<String>,
    },
    JobResumed {
        time: f64,
        job: String,
    },
    /// A job ended; `detail` is its own summary (samples kept, final loss, reach error ...).
    JobFinished {
        time: f64,
        job: String,
        detail: JobSummary,
    },
    JobCancelled {
        time: f64,
        job: String,
    },
    JobFailed {
        time: f64,
        job: String,
        reason: String,
        /// What kind of failure (recordings from before it was typed read as `other`).
        #[serde(default)]
        kind: FailureKind,
    },
    /// One training epoch (RMSE, eq. 7) on the train and test splits.
    TrainingEpoch {
        time: f64,
        net: String,
        epoch: usize,
        train_rmse: f64,
        test_rmse: f64,
    },
    EStop {
        time: f64,
        reason: String,
    },
    EStopReset {
        time: f64,
    },
    ExpectPassed {
        time: f64,
        path: String,
        actual: serde_json::Value,
    },
    Arm {
        state: ArmState,
    },
    Detections {
        time: f64,
        cubes: Vec<CubeDetection>,
    },
    Gripper {
        state: GripperState,
    },
    /// A tactile frame as read from the board (raw counts; processing adds its own events).
    Tactile {
        frame: TactileFrame,
    },
    DeviceFault {
        time: f64,
        device: String,
        reason: String,
    },
    Warning {
        time: f64,
        message: String,
    },
    Info {
        time: f64,
        message: String,
    },
    /// One babbling sample kept (`kind` modulation or ik). Modulation: `joint`, `alpha`, `delta`; IK: the
    /// four learned joints' measured angles and the hand cube's observed pose.
    BabbleSample {
        time: f64,
        kind: SampleKind,
        index: u64,
        sample: BabbleSampleData,
    },
    /// A reach plan, emitted before the arm moves: the goal pose given to the IK net, θ_desired, Δθ and α
    /// per learned joint (chain order), and the goal's distance to the nearest training sample.
    ReachPlanned {
        time: f64,
        iteration: usize,
        goal: crate::pose::Pose,
        theta_desired: [f64; 4],
        delta: [f64; 4],
        alpha: [f64; 4],
        nearest_sample: f64,
    },
    /// Where the camera saw the hand cube after a reach move (None: not detected).
    ReachResult {
        time: f64,
        iteration: usize,
        target: crate::pose::Pose,
        observed: Option<crate::pose::Pose>,
        error_cm: Option<f64>,
    },
    /// The grasp task entered a phase (`reach`, `servo`, `grasp`, `holding`, `released`, `aborted` ...).
    TaskPhase {
        time: f64,
        phase: Phase,
        detail: serde_json::Value,
    },
    /// The grasp task's next action, emitted BEFORE it executes (in step mode it waits for `step`):
    /// `action` is `reach`, `servo` or `inflate`; `plan` holds Δθ and α per learned joint for CPG actions.
    TaskPlanned {
        time: f64,
        step: usize,
        phase: Phase,
        action: String,
        plan: Planned,
    },
}

/// Which babbling a sample came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SampleKind {
    Modulation,
    Ik,
}

/// A babbling sample as recorded (the two kinds have different fields, so untagged is exact).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum BabbleSampleData {
    Modulation(ModulationSample),
    Ik(IkSample),
}

impl Event {
    /// The stream a recording files this event under.
    pub fn stream(&self) -> &'static str {
        match self {
            Event::Command { .. } => "operator_commands",
            Event::TrainingEpoch { .. } => "training",
            Event::Arm { .. } => "joint_readings",
            Event::Detections { .. } => "detections",
            Event::Gripper { .. } => "pump",
            Event::Tactile { .. } => "tactile",
            _ => "task_events",
        }
    }
}
