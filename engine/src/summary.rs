//! What jobs report, as types: the summary a finished job leaves ([`JobSummary`], the `job_finished`
//! event's `detail` and the state's `last`), the view of a running job ([`JobView`], the state's
//! `job.detail`), and why a job failed ([`FailureKind`]). Front ends, the evaluation and the session read
//! these fields; none of them reads a message's text.
//!
//! The JSON is the one `--json`, recordings and `expect last.*` have always used: every variant is
//! untagged and its fields are declared in alphabetical order, the order serde_json's sorted maps gave the
//! hand-built objects before. Reading a recording back, each summary type accepts exactly its own fields
//! (`deny_unknown_fields`), so the variants cannot be mistaken for one another; a summary written by
//! another build lands in [`JobSummary::Other`] as raw JSON instead of failing the whole recording.

use crate::cpg::CpgState;
use crate::dataset::{IkSample, ModulationSample};
use crate::jobs::grasp::{Phase, Planned};
use crate::joints::{Joint, JointAngles};
use crate::pose::Pose;
use crate::reach::ReachPlan;
use crate::servo::{Alignment, ServoAdapt};
use crate::tactile::Stimulation;
use serde::{Deserialize, Serialize};

/// A finished job's summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum JobSummary {
    Reach(ReachSummary),
    Grasp(GraspSummary),
    ModulationBabble(ModulationBabbleSummary),
    IkBabble(IkBabbleSummary),
    ModulationTraining(ModulationTrainingSummary),
    IkTraining(IkTrainingSummary),
    Move(MoveSummary),
    Jog(JogSummary),
    Release(ReleaseSummary),
    Loaded(LoadedSummary),
    /// A summary this build does not know (a recording from another version), kept as it was.
    Other(serde_json::Value),
}

impl JobSummary {
    pub fn as_reach(&self) -> Option<&ReachSummary> {
        match self {
            JobSummary::Reach(r) => Some(r),
            _ => None,
        }
    }
    pub fn as_grasp(&self) -> Option<&GraspSummary> {
        match self {
            JobSummary::Grasp(g) => Some(g),
            _ => None,
        }
    }
    /// The summary as JSON (for `expect` paths and generic front ends).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }
}

/// The summary's JSON, compact (as log lines and `--json` show it).
impl std::fmt::Display for JobSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.to_json())
    }
}

/// `reach`: where the camera saw the hand after the last move and how far that is from the target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReachSummary {
    /// Camera-measured miss of the kept move, cm (None: the hand cube was not seen).
    pub error_cm: Option<f64>,
    /// The goal given to the IK net for the kept move (the target, or the refinement's corrected goal).
    pub goal: Option<Pose>,
    /// Moves made (1 + refinements).
    pub iterations: usize,
    /// The refinement's move whose result was kept (it goes back to the best when a correction hurt).
    pub kept_iteration: Option<usize>,
    /// Encoder angles where the arm stopped, rad.
    pub measured: JointAngles,
    /// The first goal's distance to the nearest training sample (normalised IK input space).
    pub nearest_sample: Option<f64>,
    pub nearest_sample_cm: Option<f64>,
    pub observed: Option<Pose>,
    /// A goal lay outside the trained workspace (allowed by the `warn` policy; `warnings` says which).
    #[serde(default)]
    pub outside_workspace: bool,
    pub plans: Vec<ReachPlan>,
    pub refine: bool,
    pub seconds: f64,
    /// Why the safety layer stopped the move short after its detour, when it did.
    pub stopped_short: Option<String>,
    pub target: Option<Pose>,
    pub warnings: Vec<String>,
}

/// Seconds the grasp task spent in each phase.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseSeconds {
    pub grasp: f64,
    pub reach: f64,
    pub servo: f64,
    pub total: Option<f64>,
}

/// `grasp` (and `servo`): the phase it ended in, what it took, the tactile alignment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraspSummary {
    pub actions: usize,
    pub aligned: bool,
    pub alignment: Option<Alignment>,
    /// |(y_c, z_c)| of the last alignment, cm.
    pub alignment_cm: Option<f64>,
    pub corrections: usize,
    /// Every action and decision, in order (the task's log, as the session records it).
    pub history: Vec<serde_json::Value>,
    pub phase: Phase,
    pub reaches: usize,
    pub seconds: PhaseSeconds,
    pub servo_steps: usize,
    pub target: Option<Pose>,
    pub target_id: Option<u32>,
    pub warnings: Vec<String>,
}

/// `babble modulation`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModulationBabbleSummary {
    pub actions: usize,
    /// Per-joint samples not kept (the action did not settle, was clamped, or ended near a limit).
    pub dropped: usize,
    pub kept: usize,
    /// Samples in the data set now.
    pub modulation_samples: usize,
    /// Actions the safety decorators refused.
    pub refused: usize,
}

/// `babble ik`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IkBabbleSummary {
    pub ambiguous: usize,
    pub ik_samples: usize,
    pub kept: usize,
    pub moves: usize,
    pub refused: usize,
    pub resolved_to_other: usize,
    pub undetected: usize,
}

/// One modulation net's training result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModulationNetTraining {
    pub delta_mean_abs_rad: f64,
    pub epochs: usize,
    pub joint: Joint,
    pub samples: usize,
    pub test_rmse_alpha: f64,
}

/// `train modulation`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModulationTrainingSummary {
    pub delta_mean_abs_rad: f64,
    pub joints: Vec<ModulationNetTraining>,
    /// Always "modulation".
    pub net: String,
}

/// `train ik`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IkTrainingSummary {
    pub epochs: usize,
    /// Per learned joint (chain order), rad.
    pub joint_rmse: Vec<f64>,
    /// Always "ik".
    pub net: String,
    pub samples: usize,
    pub test_rmse: f64,
}

/// `move`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MoveSummary {
    pub max_error_rad: f64,
    pub measured: JointAngles,
    pub seconds: f64,
    pub settled: bool,
    pub target: JointAngles,
}

/// `jog`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JogSummary {
    /// "released" or "lease ran out".
    pub ended: String,
    pub joint: Joint,
    pub seconds: f64,
    pub target: Option<JointAngles>,
}

/// `release`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReleaseSummary {
    pub inflation: f64,
    pub phase: Phase,
    pub seconds: f64,
}

/// `load` / `folder`: what the data folder held.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoadedSummary {
    pub dir: String,
    pub ik_samples: usize,
    pub ik_trained: bool,
    pub modulation_samples: usize,
    pub modulation_trained: bool,
    pub warnings: Vec<String>,
}

/// A running job as front ends draw it (the state's `job.detail`).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum JobView {
    ModulationBabble(ModulationBabbleView),
    IkBabble(IkBabbleView),
    Training(Vec<NetTrainingView>),
    Reach(ReachView),
    Grasp(Box<GraspView>),
    Jog(JogView),
    /// A job with nothing to show beyond its progress (`move`, `release`, `load`).
    None,
}

impl JobView {
    pub fn is_none(&self) -> bool {
        matches!(self, JobView::None)
    }
}

/// `babble modulation` while it runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModulationBabbleView {
    /// The CPG action under way.
    pub cpg: Option<CpgState>,
    pub dropped: usize,
    pub kept: usize,
    /// The newest sample kept.
    pub last: Option<ModulationSample>,
    /// Samples kept so far per learned joint (chain order).
    pub per_joint: [usize; 4],
    pub refused: usize,
}

/// `babble ik` while it runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IkBabbleView {
    pub ambiguous: usize,
    pub kept: usize,
    /// The newest sample kept.
    pub last: Option<IkSample>,
    pub moves: usize,
    pub refused: usize,
    pub resolved_to_other: usize,
    pub undetected: usize,
}

/// One net being trained (a restart of a modulation net, or the IK net).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NetTrainingView {
    pub best_test_rmse: f64,
    pub epoch: usize,
    pub last: Option<crate::mlp::EpochReport>,
    pub net: String,
}

/// `reach` while it runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReachView {
    pub cpg: Option<CpgState>,
    pub error_cm: Option<f64>,
    pub iteration: usize,
    pub plan: Option<ReachPlan>,
    pub target: Option<Pose>,
}

/// What the grasp task is doing inside its phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GraspStage {
    Starting,
    /// A plan is shown and waits for `step` (step mode).
    WaitingForStep,
    Planned,
    Moving,
    Sensing,
    Looking,
    Inflating,
    Done,
}

/// `grasp` while it runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GraspView {
    pub aligned: bool,
    pub alignment: Option<Alignment>,
    /// The last centre of stimulation (eq. 9).
    pub centre: Option<Stimulation>,
    pub cpg: Option<CpgState>,
    pub phase: Phase,
    /// The next action, shown before it runs.
    pub plan: Option<Planned>,
    pub reaches: usize,
    pub servo_adapt: ServoAdapt,
    pub servo_steps: usize,
    pub stage: GraspStage,
    pub step_mode: bool,
    pub steps: usize,
    pub target_id: Option<u32>,
}

/// `jog` while the key is held.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JogView {
    /// "+" or "-".
    pub direction: String,
    pub joint: Joint,
    pub lease_until: f64,
    pub speed: f64,
}

/// Why a job failed, for readers that decide on it (the evaluation counts a refused reach as a failed
/// trial, not as an error of the run).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureKind {
    /// A device or the safety layer refused a command (a self-collision, a joint limit, a speed cap).
    Refused,
    /// A device's link went down (or the camera stayed lost past its limit).
    LinkLost,
    /// A device delivered data that cannot be used (a frozen camera, a saturated channel).
    BadData,
    /// The job's own input made it impossible (no models, a target outside the trained workspace ...).
    Invalid,
    /// Anything else (and failures recorded by a build that did not say).
    #[default]
    Other,
}

impl FailureKind {
    pub fn of(e: &crate::error::EngineError) -> FailureKind {
        use crate::devices::DeviceError as D;
        use crate::error::EngineError as E;
        match e {
            E::Device(D::Refused { .. }) | E::DeviceMissing { .. } | E::EStopLatched { .. } => {
                FailureKind::Refused
            }
            E::Device(D::EStopLatched { .. }) => FailureKind::Refused,
            E::Device(d) if d.is_link_loss() => FailureKind::LinkLost,
            E::CameraLost(_) => FailureKind::LinkLost,
            E::Device(D::BadData { .. }) => FailureKind::BadData,
            E::Invalid(_) | E::NotReady(_) | E::NoSimulator { .. } => FailureKind::Invalid,
            E::JobFailed { kind, .. } => *kind,
            _ => FailureKind::Other,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reach() -> JobSummary {
        JobSummary::Reach(ReachSummary {
            error_cm: Some(0.4),
            goal: Some(Pose::new([0.1, 0.0, 0.4], [0.0, 0.1, 0.0])),
            iterations: 2,
            kept_iteration: Some(1),
            measured: JointAngles([0.1, -0.2, 0.3, 0.4, 0.0]),
            nearest_sample: Some(0.02),
            nearest_sample_cm: Some(0.5),
            observed: None,
            outside_workspace: false,
            plans: Vec::new(),
            refine: true,
            seconds: 3.5,
            stopped_short: None,
            target: None,
            warnings: vec!["w".into()],
        })
    }

    #[test]
    fn every_summary_reads_back_as_its_own_kind() {
        let summaries = [
            reach(),
            JobSummary::ModulationBabble(ModulationBabbleSummary {
                actions: 3,
                dropped: 1,
                kept: 11,
                modulation_samples: 11,
                refused: 0,
            }),
            JobSummary::IkBabble(IkBabbleSummary {
                ambiguous: 1,
                ik_samples: 5,
                kept: 5,
                moves: 7,
                refused: 1,
                resolved_to_other: 0,
                undetected: 1,
            }),
            JobSummary::IkTraining(IkTrainingSummary {
                epochs: 10,
                joint_rmse: vec![0.01; 4],
                net: "ik".into(),
                samples: 100,
                test_rmse: 0.02,
            }),
            JobSummary::Move(MoveSummary {
                max_error_rad: 0.001,
                measured: JointAngles::default(),
                seconds: 1.0,
                settled: true,
                target: JointAngles::default(),
            }),
            JobSummary::Jog(JogSummary {
                ended: "released".into(),
                joint: Joint::RElbowRoll,
                seconds: 0.5,
                target: None,
            }),
            JobSummary::Release(ReleaseSummary {
                inflation: 0.0,
                phase: Phase::Released,
                seconds: 1.2,
            }),
            JobSummary::Loaded(LoadedSummary {
                dir: "d".into(),
                ik_samples: 1,
                ik_trained: false,
                modulation_samples: 2,
                modulation_trained: true,
                warnings: Vec::new(),
            }),
        ];
        for s in summaries {
            let text = serde_json::to_string(&s).unwrap();
            let back: JobSummary = serde_json::from_str(&text).unwrap();
            assert_eq!(back, s, "{text}");
        }
    }

    #[test]
    fn a_summary_from_another_build_is_kept_as_raw_json() {
        // A reach summary with a field this build does not know, and one without a field it needs.
        let mut v = reach().to_json();
        v["new_field"] = serde_json::json!(1);
        let back: JobSummary = serde_json::from_value(v.clone()).unwrap();
        assert_eq!(back, JobSummary::Other(v));
        let mut v = reach().to_json();
        v.as_object_mut().unwrap().remove("iterations");
        assert!(matches!(serde_json::from_value(v).unwrap(), JobSummary::Other(_)));
    }

    #[test]
    fn the_json_keys_are_the_ones_readers_know() {
        let v = reach().to_json();
        let keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        assert_eq!(
            keys,
            [
                "error_cm",
                "goal",
                "iterations",
                "kept_iteration",
                "measured",
                "nearest_sample",
                "nearest_sample_cm",
                "observed",
                "outside_workspace",
                "plans",
                "refine",
                "seconds",
                "stopped_short",
                "target",
                "warnings"
            ]
        );
        // Top-level keys print in the same order too (fields are declared alphabetically, as serde_json's
        // sorted map printed the hand-built objects); nested structs print in their declared order.
        let text = serde_json::to_string(&reach()).unwrap();
        assert_eq!(text, v.to_string());
    }

    #[test]
    fn failure_kinds_come_from_the_error_not_its_words() {
        use crate::devices::DeviceError;
        use crate::error::EngineError;
        let refused = EngineError::Device(DeviceError::Refused {
            device: "arm".into(),
            reason: "nothing to do with the word".into(),
        });
        assert_eq!(FailureKind::of(&refused), FailureKind::Refused);
        let lost = EngineError::Device(DeviceError::Timeout {
            device: "arm".into(),
            after_ms: 5,
        });
        assert_eq!(FailureKind::of(&lost), FailureKind::LinkLost);
        let invalid = EngineError::Invalid("refused".into());
        assert_eq!(FailureKind::of(&invalid), FailureKind::Invalid);
        // Recorded failures from before `kind` existed read as `other`.
        let e: crate::event::Event =
            serde_json::from_str(r#"{"event":"job_failed","time":1.0,"job":"reach","reason":"x"}"#).unwrap();
        assert!(matches!(
            e,
            crate::event::Event::JobFailed {
                kind: FailureKind::Other,
                ..
            }
        ));
    }
}
