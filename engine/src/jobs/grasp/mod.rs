//! The grasp task (paper Sec. V.D) as one [`Job`]: reach -> tactile servo -> grasp (inflate, wait for
//! the inflation) -> holding; `release` deflates.
//!
//! Every arm action is one CPG plateau on the four learned joints, planned with the learned models only
//! ([`crate::reach::plan`]) and executed by [`crate::motion::CpgMotion`]. Before each action the task
//! publishes its plan (Δθ and α per joint) in [`Job::snapshot`] and a [`Event::TaskPlanned`] event; in
//! step mode (`grasp step`) it then waits for `step`, so the operator sees every action before it moves;
//! `run` lets it go on straight through, `abort` ends it leaving the gripper as it is, `release`
//! deflates the gripper and ends it.
//!
//! The e-stop: the engine pauses the job and holds the arm at once, whatever the phase. On `reset` +
//! `resume` the task notices that its CPG action was cut short (the arm's last command is no longer the
//! one the action sent), drops the rest of that action and senses and plans again from where the arm
//! is, so it never jumps to finish an old plan. The e-stop commands nothing to the pump: an inflation in
//! progress completes (the gripper is soft; deflating would drop a held cube), a held cube stays held.
//!
//! After the servo converges (|y_c|, |z_c| within 1 cm, the paper's criterion) the pump inflates. When
//! the tactile frames cannot be trusted (an excluded channel) the task does not move and, after
//! `untrusted_limit` decisions in a row, fails naming the channel. When nothing touches after a move it
//! reaches again from the camera's current view of the object (paper, Sec. V.C).

mod decide;
mod plan;
mod step;
#[cfg(test)]
mod tests;

pub use plan::cube_symmetries;

use crate::command::Command;
use crate::devices::{CameraObservation, GripperCommand, PumpState, HAND_CUBE_ID};
use crate::error::EngineError;
use crate::event::Event;
use crate::job::{FrameRequest, Job, JobCtx, JobStatus};
use crate::joints::{Joint, JointAngles, LEARNED_JOINTS};
use crate::learned::Learned;
use crate::motion::CpgMotion;
use crate::pose::Pose;
use crate::reach::{corrected_goal, mean_pose, next_after, plan, ReachPlan};
use crate::servo::{Alignment, ServoDecision};
use crate::summary::{GraspSummary, JobSummary, PhaseSeconds};
use crate::tactile::{ProcessedFrame, SensorLayout, Stimulation, TactileProcessor};
use serde::{Deserialize, Serialize};

/// Task tunables not tied to the gripper (those live in the layout file).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TaskConfig {
    /// Reaches allowed in all (the first, plus new reaches after losing contact).
    pub max_reaches: usize,
    /// Camera-only corrections of a reach before servoing (the reach planner's `refine`: the goal is
    /// shifted by the hand cube's observed error). 0 = the paper's single reach.
    pub reach_corrections: usize,
    /// A reach correction is made only when the camera says the gripper centre misses the target by more
    /// than this, metres.
    pub reach_tolerance: f64,
    /// Camera frames averaged for every observation (the detector's noise is ~1 mm a frame).
    pub camera_frames: usize,
    /// Tactile frames read before the first reach so every baseline starts on a free gripper.
    pub warmup_frames: usize,
    /// Untrusted servo decisions in a row before the task fails.
    pub untrusted_limit: usize,
    /// Servo decisions in a row that may take the hand to be where the last action sent it, when the
    /// camera has not seen the hand cube for `untrusted_limit` tries.
    pub unseen_hand_limit: usize,
    /// Inflation (0..1) at which the gripper counts as closed (the simulated pump grasps at full
    /// inflation, so the default waits for it).
    pub inflated_at: f64,
    /// Longest wait for the inflation, seconds.
    pub inflate_timeout: f64,
    /// Grasp anyway when the servo step limit is reached without alignment (else fail).
    pub grasp_when_step_limit: bool,
}

impl Default for TaskConfig {
    fn default() -> Self {
        TaskConfig {
            max_reaches: 3,
            reach_corrections: 1,
            reach_tolerance: 0.005,
            camera_frames: 10,
            warmup_frames: 20,
            untrusted_limit: 20,
            unseen_hand_limit: 2,
            inflated_at: 1.0,
            inflate_timeout: 5.0,
            grasp_when_step_limit: true,
        }
    }
}

/// The phases the operator sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    Reach,
    Servo,
    Grasp,
    Holding,
    Released,
    Aborted,
}

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Phase::Reach => "reach",
            Phase::Servo => "servo",
            Phase::Grasp => "grasp",
            Phase::Holding => "holding",
            Phase::Released => "released",
            Phase::Aborted => "aborted",
        }
    }
}

/// One planned action, shown before it runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "action", rename_all = "snake_case")]
pub enum Planned {
    /// A CPG action toward the target (a reach or a reach correction).
    Reach { plan: JointPlan, goal: Pose },
    /// A CPG action of the servo.
    Servo {
        plan: JointPlan,
        goal: Pose,
        alignment: Alignment,
        translation_gripper: [f64; 3],
        translation_camera: [f64; 3],
    },
    /// Inflate the gripper.
    Inflate { alignment: Option<Alignment> },
}

impl Planned {
    pub fn action(&self) -> &'static str {
        match self {
            Planned::Reach { .. } => "reach",
            Planned::Servo { .. } => "servo",
            Planned::Inflate { .. } => "inflate",
        }
    }
}

/// Δθ and α per learned joint (chain order), with θ before and after, radians.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JointPlan {
    pub theta_init: [f64; 4],
    pub theta_desired: [f64; 4],
    pub delta: [f64; 4],
    pub alpha: [f64; 4],
    pub nearest_sample: f64,
}

// One Stage lives per task: its size does not matter, boxing would only add noise.
#[allow(clippy::large_enum_variant)]
enum Stage {
    /// Warm the tactile baselines, look at the target.
    Start {
        frames: usize,
        target_views: Vec<Pose>,
        camera: Looking,
    },
    /// A plan is published; it runs at the next step (at once, or after `step` in step mode).
    Ready(Planned),
    Moving {
        motion: Box<CpgMotion>,
        last_cmd: Option<JointAngles>,
        servo: bool,
    },
    /// After a move: read tactile and camera frames, then decide.
    Sensing {
        tactile: Vec<ProcessedFrame>,
        hand: Vec<Pose>,
        tries: usize,
        after_reach: bool,
        camera: Looking,
    },
    /// A new reach: look at the object again.
    Looking {
        views: Vec<Pose>,
        tries: usize,
        camera: Looking,
    },
    Inflating {
        since: f64,
    },
    Done,
}

impl Stage {
    /// After a move (or to sense again): tactile and camera frames from now on.
    fn sensing(after_reach: bool) -> Stage {
        Stage::Sensing {
            tactile: Vec::new(),
            hand: Vec::new(),
            tries: 0,
            after_reach,
            camera: Looking::default(),
        }
    }

    /// Look at the object again for a new reach.
    fn looking() -> Stage {
        Stage::Looking {
            views: Vec::new(),
            tries: 0,
            camera: Looking::default(),
        }
    }
}

/// A stage's camera images: each one taken after the stage began (the arm settled there), then each
/// newer than the last one used, so a live camera's image of the arm on its way, or the same image
/// twice, never enters a decision.
#[derive(Debug, Clone, Copy, Default)]
struct Looking {
    /// Set at the stage's first control period.
    request: Option<FrameRequest>,
    /// Images the camera answered with so far.
    images: usize,
}

impl Looking {
    /// The next image, None while none came. The first request takes images from this control period on.
    fn next(&mut self, ctx: &mut JobCtx<'_>) -> Result<Option<CameraObservation>, EngineError> {
        let since = ctx.now() - ctx.devices.arm.control_period();
        let request = self.request.get_or_insert(FrameRequest::after(since));
        let Some(obs) = ctx.look(request)? else {
            return Ok(None);
        };
        *request = FrameRequest::after(next_after(obs.time));
        self.images += 1;
        Ok(Some(obs))
    }
}

pub struct GraspTask {
    /// `Some(n)`: servo only (no reach, no grasp), at most n actions: `eval servo`'s Fig. 8 runs.
    servo_only: Option<usize>,
    target_id: Option<u32>,
    step_mode: bool,
    /// `step` was given: run the published plan once.
    go_once: bool,
    config: TaskConfig,
    layout: SensorLayout,
    processor: TactileProcessor,
    stage: Stage,
    phase: Phase,
    target: Option<Pose>,
    goal: Option<Pose>,
    /// The goal of the action now moving, and of the last one that finished (settled, not cut short):
    /// where the learned reach sent the hand. Stands in for the hand cube's pose when the camera loses
    /// it (the hand itself, or the target cube, can hide its markers), see `decide`.
    moving_to: Option<Pose>,
    sent_to: Option<Pose>,
    /// Servo decisions in a row made on `sent_to` instead of a seen hand.
    unseen_hand_in_row: usize,
    reaches: usize,
    corrections: usize,
    servo_steps: usize,
    actions: usize,
    untrusted_in_row: usize,
    alignment: Option<Alignment>,
    adapt: crate::servo::ServoAdapt,
    last_centre: Option<Stimulation>,
    aligned: bool,
    history: Vec<serde_json::Value>,
    phase_seconds: [f64; 3],
    warnings: Vec<String>,
    finished: Option<JobSummary>,
    /// Set when `step` itself ends the job (servo-only runs): returned as Done by the next step.
    finished_now: Option<JobSummary>,
    started_at: Option<f64>,
}

impl GraspTask {
    pub fn with_layout(
        learned: &Learned,
        target: Option<u32>,
        step_mode: bool,
        layout: SensorLayout,
        config: TaskConfig,
    ) -> Result<GraspTask, EngineError> {
        learned.require_models("grasp")?;
        if layout.sensors.len() != crate::devices::TACTILE_CHANNELS {
            return Err(EngineError::Invalid(
                "grasp: the gripper layout has no sensors".into(),
            ));
        }
        Ok(GraspTask {
            servo_only: None,
            target_id: target,
            step_mode,
            go_once: false,
            config,
            processor: TactileProcessor::new(layout.clone()),
            layout,
            stage: Stage::Start {
                frames: 0,
                target_views: Vec::new(),
                camera: Looking::default(),
            },
            phase: Phase::Reach,
            target: None,
            goal: None,
            moving_to: None,
            sent_to: None,
            unseen_hand_in_row: 0,
            reaches: 0,
            corrections: 0,
            servo_steps: 0,
            actions: 0,
            untrusted_in_row: 0,
            alignment: None,
            adapt: Default::default(),
            last_centre: None,
            aligned: false,
            history: Vec::new(),
            phase_seconds: [0.0; 3],
            warnings: Vec::new(),
            finished: None,
            finished_now: None,
            started_at: None,
        })
    }

    /// A task that only servoes on whatever touches the gripper, for at most `actions` CPG actions, and
    /// stops when nothing touches or the object is aligned: the paper's Fig. 8.
    pub fn servo_only(
        learned: &Learned,
        layout: SensorLayout,
        config: TaskConfig,
        actions: usize,
    ) -> Result<GraspTask, EngineError> {
        let mut t = GraspTask::with_layout(learned, None, false, layout, config)?;
        t.servo_only = Some(actions);
        t.phase = Phase::Servo;
        Ok(t)
    }

    fn set_phase(&mut self, ctx: &mut JobCtx<'_>, phase: Phase) {
        if self.phase != phase {
            self.phase = phase;
            let time = ctx.now();
            ctx.emit(Event::TaskPhase {
                time,
                phase,
                detail: serde_json::json!({"servo_steps": self.servo_steps, "reaches": self.reaches}),
            });
        }
    }

    fn warn(&mut self, ctx: &mut JobCtx<'_>, message: String) {
        let time = ctx.now();
        ctx.emit(Event::Warning {
            time,
            message: message.clone(),
        });
        if self.warnings.len() < 20 {
            self.warnings.push(message);
        }
    }

    fn publish(&mut self, ctx: &mut JobCtx<'_>, planned: Planned) {
        let time = ctx.now();
        ctx.emit(Event::TaskPlanned {
            time,
            step: self.actions + 1,
            phase: self.phase,
            action: planned.action().into(),
            plan: planned.clone(),
        });
        self.stage = Stage::Ready(planned);
    }

    fn summary(&self, ctx: &JobCtx<'_>) -> JobSummary {
        JobSummary::Grasp(GraspSummary {
            phase: self.phase,
            target_id: self.target_id,
            target: self.target,
            reaches: self.reaches,
            corrections: self.corrections,
            servo_steps: self.servo_steps,
            actions: self.actions,
            aligned: self.aligned,
            alignment: self.alignment,
            alignment_cm: self.alignment.map(|a| 100.0 * a.y_c.hypot(a.z_c)),
            seconds: PhaseSeconds {
                reach: self.phase_seconds[0],
                servo: self.phase_seconds[1],
                grasp: self.phase_seconds[2],
                total: self.started_at.map(|t| ctx.now() - t),
            },
            history: self.history.clone(),
            warnings: self.warnings.clone(),
        })
    }

    fn finish(&mut self, ctx: &mut JobCtx<'_>, phase: Phase) -> JobSummary {
        self.set_phase(ctx, phase);
        self.stage = Stage::Done;
        self.summary(ctx)
    }

    fn phase_index(&self) -> Option<usize> {
        match self.phase {
            Phase::Reach => Some(0),
            Phase::Servo => Some(1),
            Phase::Grasp => Some(2),
            _ => None,
        }
    }
}
