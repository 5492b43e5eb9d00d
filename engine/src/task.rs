//! The grasp task (paper Sec. V.D) as one [`Job`]: reach -> tactile servo -> grasp (inflate, wait for
//! the inflation) -> holding; `release` deflates.
//!
//! Every arm action is one CPG plateau on the four learned joints, planned with the learned models only
//! ([`crate::reach::plan`]) and executed by [`crate::babble::CpgMotion`]. Before each action the task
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

use crate::babble::CpgMotion;
use crate::command::Command;
use crate::devices::{CameraObservation, GripperCommand, PumpState, HAND_CUBE_ID};
use crate::engine::{EngineError, FrameRequest, Job, JobCtx, JobStatus};
use crate::event::Event;
use crate::joints::{Joint, JointAngles, LEARNED_JOINTS};
use crate::learned::Learned;
use crate::pose::Pose;
use crate::reach::{corrected_goal, mean_pose, next_after, plan, ReachPlan};
use crate::servo::{Alignment, ServoDecision};
use crate::tactile::{ProcessedFrame, SensorLayout, Stimulation, TactileProcessor};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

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

static LAYOUT_OVERRIDE: Mutex<Option<PathBuf>> = Mutex::new(None);

/// Make every later grasp task read its gripper layout from `path` (the CLI's `--layout`).
pub fn set_layout_path(path: Option<PathBuf>) {
    if let Ok(mut p) = LAYOUT_OVERRIDE.lock() {
        *p = path;
    }
}

/// The gripper layout a task uses: the file set by [`set_layout_path`], else `config/gripper_layout.toml`
/// in the working directory when it exists (the operator's edited copy), else the built-in default.
pub fn current_layout() -> Result<SensorLayout, EngineError> {
    let chosen = LAYOUT_OVERRIDE.lock().ok().and_then(|p| p.clone());
    let path = match chosen {
        Some(p) => Some(p),
        None => Some(PathBuf::from(crate::tactile::DEFAULT_LAYOUT_PATH)).filter(|p| p.is_file()),
    };
    match path {
        Some(p) => load_layout(&p),
        None => Ok(SensorLayout::default_layout()),
    }
}

fn load_layout(p: &Path) -> Result<SensorLayout, EngineError> {
    SensorLayout::load(p).map_err(|e| EngineError::File {
        what: "gripper layout",
        path: p.display().to_string(),
        reason: e.to_string(),
    })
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
#[derive(Debug, Clone, PartialEq, Serialize)]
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
    fn action(&self) -> &'static str {
        match self {
            Planned::Reach { .. } => "reach",
            Planned::Servo { .. } => "servo",
            Planned::Inflate { .. } => "inflate",
        }
    }
}

/// Δθ and α per learned joint (chain order), with θ before and after, radians.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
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
    finished: Option<serde_json::Value>,
    /// Set when `step` itself ends the job (servo-only runs): returned as Done by the next step.
    finished_now: Option<serde_json::Value>,
    started_at: Option<f64>,
}

impl GraspTask {
    pub fn new(learned: &Learned, target: Option<u32>, step_mode: bool) -> Result<GraspTask, EngineError> {
        GraspTask::with_layout(
            learned,
            target,
            step_mode,
            current_layout()?,
            TaskConfig::default(),
        )
    }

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
                phase: phase.name().into(),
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
            phase: self.phase.name().into(),
            action: planned.action().into(),
            plan: serde_json::to_value(&planned).unwrap_or(serde_json::Value::Null),
        });
        self.stage = Stage::Ready(planned);
    }

    /// θ_init for the next action: the last command when the arm sits on it, else the measured angles
    /// (RWristYaw held where learning holds it).
    fn start_angles(ctx: &mut JobCtx<'_>) -> Result<JointAngles, EngineError> {
        let state = ctx.devices.arm.read()?;
        let tol = ctx.learned.config.settle_tolerance;
        let on_command = (0..5).all(|i| (state.measured.0[i] - state.commanded.0[i]).abs() < tol);
        let mut start = if on_command {
            state.commanded
        } else {
            state.measured
        };
        start[Joint::RWristYaw] = ctx.learned.config.wrist_yaw;
        Ok(start)
    }

    fn joint_plan(p: &ReachPlan, start: &JointAngles) -> JointPlan {
        let mut jp = JointPlan {
            theta_init: [0.0; 4],
            theta_desired: [0.0; 4],
            delta: p.delta,
            alpha: p.alpha,
            nearest_sample: p.nearest_sample,
        };
        for (i, j) in LEARNED_JOINTS.iter().enumerate() {
            jp.theta_init[i] = start[*j];
            jp.theta_desired[i] = start[*j] + p.delta[i];
        }
        jp
    }

    /// Plan a reach toward `goal` (hand cube pose, camera frame) from where the arm is.
    fn plan_reach(&mut self, ctx: &mut JobCtx<'_>, goal: Pose) -> Result<(), EngineError> {
        let start = Self::start_angles(ctx)?;
        let p = plan(ctx.learned, &goal, &start, self.reaches + self.corrections)?;
        if let Some(msg) = crate::reach::workspace_check(ctx.learned, &p, "grasp: the reach goal")? {
            self.warn(ctx, msg);
        }
        self.goal = Some(goal);
        let plan = Self::joint_plan(&p, &start);
        self.publish(ctx, Planned::Reach { plan, goal });
        Ok(())
    }

    /// Plan one servo action: Δθ = IK(goal) - IK(observed hand), so the inverse model's own bias cancels.
    fn plan_servo(
        &mut self,
        ctx: &mut JobCtx<'_>,
        hand: &Pose,
        decision: ServoDecision,
    ) -> Result<(), EngineError> {
        let ServoDecision::Move {
            alignment,
            translation_gripper,
            translation_camera,
            goal,
        } = decision
        else {
            return Err(EngineError::Invalid(
                "grasp: internal: servo plan without a move".into(),
            ));
        };
        let start = Self::start_angles(ctx)?;
        let here = plan(ctx.learned, hand, &start, 0)?;
        let mut virtual_start = start;
        for (i, j) in LEARNED_JOINTS.iter().enumerate() {
            virtual_start[*j] = here.theta_desired[i];
        }
        // The orientation the arm can hold at the stepped position (see reach::consistent_goal): the
        // tactile step keeps the camera's orientation, which sideways is rarely a pose the arm can take.
        let goal = crate::reach::consistent_goal(ctx.learned, hand, goal.position).unwrap_or(goal);
        let p = plan(ctx.learned, &goal, &virtual_start, self.servo_steps + 1)?;
        let plan = Self::joint_plan(&p, &start);
        self.publish(
            ctx,
            Planned::Servo {
                plan,
                goal,
                alignment,
                translation_gripper,
                translation_camera,
            },
        );
        Ok(())
    }

    fn execute(&mut self, ctx: &mut JobCtx<'_>, planned: Planned) -> Result<(), EngineError> {
        self.actions += 1;
        self.history
            .push(serde_json::to_value(&planned).unwrap_or(serde_json::Value::Null));
        match planned {
            Planned::Reach { plan, goal } | Planned::Servo { plan, goal, .. } => {
                self.moving_to = Some(goal);
                self.sent_to = None;
                let servo = matches!(planned, Planned::Servo { .. });
                if servo {
                    self.servo_steps += 1;
                }
                let start = Self::start_angles(ctx)?;
                self.stage = Stage::Moving {
                    motion: Box::new(CpgMotion::new(start, plan.alpha, &ctx.learned.config.cpg)),
                    last_cmd: None,
                    servo,
                };
            }
            Planned::Inflate { .. } => {
                self.set_phase(ctx, Phase::Grasp);
                ctx.devices.gripper.command(GripperCommand::Inflate)?;
                self.stage = Stage::Inflating { since: ctx.now() };
            }
        }
        Ok(())
    }

    fn read_tactile(&mut self, ctx: &mut JobCtx<'_>) -> Result<Option<ProcessedFrame>, EngineError> {
        let frame = ctx.devices.tactile.read()?;
        match self.processor.process(&frame) {
            Ok(p) => Ok(Some(p)),
            Err(e) => {
                self.warn(ctx, format!("grasp: tactile frame excluded: {e}"));
                Ok(None)
            }
        }
    }

    /// A look that failed: when the camera was lost, the job is paused and will step again in this
    /// stage (the images gathered so far kept), so the stage is put back first.
    fn keep_stage_on_error<T>(
        &mut self,
        looked: Result<T, EngineError>,
        stage: impl FnOnce() -> Stage,
    ) -> Result<T, EngineError> {
        looked.inspect_err(|e| {
            if matches!(e, EngineError::CameraLost(_)) {
                self.stage = stage();
            }
        })
    }

    /// The hand cube as the camera sees it now. An ambiguous detection (one face seen) resolves to the
    /// pose nearer where the last finished action sent the hand (`sent_to`), else the reach goal: the
    /// learned reach misses by a few degrees, the mirror solution by tens.
    fn observe_hand(&self, obs: &CameraObservation) -> Option<Pose> {
        let expected = self.sent_to.or(self.goal);
        obs.cube(HAND_CUBE_ID)
            .map(|c| expected.map_or(c.pose, |e| c.pose_nearest(&e)))
            .filter(|p| p.is_finite())
    }

    /// Which cube to grasp: the one named, else the first target cube the camera sees.
    fn target_view(&mut self, obs: &CameraObservation) -> Option<Pose> {
        if self.target_id.is_none() {
            self.target_id = obs
                .cubes
                .iter()
                .map(|c| c.id)
                .filter(|id| *id != HAND_CUBE_ID)
                .min();
        }
        self.target_id
            .and_then(|id| obs.cube(id))
            .map(|c| c.pose)
            .filter(|p| p.is_finite())
    }

    /// The hand cube pose that grasps a target cube seen at `target`: the gripper centre on the cube's
    /// centre and the gripper's axes along the cube's faces. A cube looks the same in 24 orientations;
    /// the arm (four joints) can hold only a one-parameter family of hand orientations at a given place,
    /// and the training data says which. So each of the 24 goals is measured against the trained
    /// workspace (its distance to the nearest training sample, the inverse model's own input metric) and
    /// the nearest is taken. Without an inverse model: the orientation nearest the training sample
    /// closest by position.
    fn reach_goal(&self, learned: &Learned, target: &Pose) -> Pose {
        let mount = &self.layout.mount;
        let gripper_from_cube = mount.cube_from_gripper().inverse();
        let r_target = target.rotation();
        let goal_for = |r: nalgebra::UnitQuaternion<f64>| {
            let rv = r.scaled_axis();
            mount.hand_goal_for(&target.position, &[rv.x, rv.y, rv.z])
        };
        let candidates: Vec<_> = cube_symmetries()
            .into_iter()
            .map(|s| r_target * s * gripper_from_cube)
            .collect();
        if let Some(ik) = learned.ik_net.as_ref().filter(|_| !learned.workspace.is_empty()) {
            let best = candidates
                .iter()
                .map(|r| goal_for(*r))
                .map(|g| (learned.workspace.nearest(ik, &g.features()).0, g))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            if let Some((_, goal)) = best {
                return goal;
            }
        }
        let reference = learned
            .ik_data
            .iter()
            .min_by(|a, b| {
                let da = (mount.gripper_centre_in_camera(&a.pose) - target.position_vec()).norm();
                let db = (mount.gripper_centre_in_camera(&b.pose) - target.position_vec()).norm();
                da.total_cmp(&db)
            })
            .map(|s| s.pose.rotation());
        let best = candidates
            .into_iter()
            .min_by(|a, b| match reference {
                Some(r) => a.angle_to(&r).total_cmp(&b.angle_to(&r)),
                None => std::cmp::Ordering::Equal,
            })
            .unwrap_or(r_target * gripper_from_cube);
        goal_for(best)
    }

    fn summary(&self, ctx: &JobCtx<'_>) -> serde_json::Value {
        serde_json::json!({
            "phase": self.phase.name(),
            "target_id": self.target_id,
            "target": self.target,
            "reaches": self.reaches,
            "corrections": self.corrections,
            "servo_steps": self.servo_steps,
            "actions": self.actions,
            "aligned": self.aligned,
            "alignment": self.alignment,
            "alignment_cm": self.alignment.map(|a| 100.0 * a.y_c.hypot(a.z_c)),
            "seconds": {
                "reach": self.phase_seconds[0],
                "servo": self.phase_seconds[1],
                "grasp": self.phase_seconds[2],
                "total": self.started_at.map(|t| ctx.now() - t),
            },
            "history": self.history,
            "warnings": self.warnings,
        })
    }

    fn finish(&mut self, ctx: &mut JobCtx<'_>, phase: Phase) -> serde_json::Value {
        self.set_phase(ctx, phase);
        self.stage = Stage::Done;
        self.summary(ctx)
    }

    /// The servo's decision after a move (or a new reach when the contact is lost).
    fn decide(
        &mut self,
        ctx: &mut JobCtx<'_>,
        frame: &ProcessedFrame,
        hand: Option<Pose>,
    ) -> Result<(), EngineError> {
        self.last_centre = Some(frame.stimulation);
        let hand = match hand {
            Some(h) => {
                self.unseen_hand_in_row = 0;
                h
            }
            None => {
                self.untrusted_in_row += 1;
                if self.untrusted_in_row < self.config.untrusted_limit {
                    self.warn(ctx, "grasp: hand cube not seen; sensing again".into());
                    self.stage = Stage::sensing(false);
                    return Ok(());
                }
                // Still unseen: the hand is where the last finished action sent it, to within the learned
                // reach's error (a few millimetres, against a servo step of up to a centimetre). A tactile
                // step is relative to the hand, so that is good enough for a step or two; never more
                // than `unseen_hand_limit` in a row, and never after an action was cut short.
                match self
                    .sent_to
                    .filter(|_| self.unseen_hand_in_row < self.config.unseen_hand_limit)
                {
                    Some(goal) => {
                        self.unseen_hand_in_row += 1;
                        self.warn(
                            ctx,
                            "grasp: the camera does not see the hand cube; taking the hand to be where the \
                             last action sent it"
                                .into(),
                        );
                        goal
                    }
                    None => return Err(EngineError::Invalid(
                        "grasp: the camera does not see the hand cube; cannot turn the tactile step into \
                             a pose"
                            .into(),
                    )),
                }
            }
        };
        let d = crate::servo::decide(frame, &self.layout, &hand, &self.layout.mount, &self.layout.servo);
        if !matches!(d, ServoDecision::Untrusted { .. }) {
            let centre = match frame.stimulation {
                Stimulation::Contact(c) => Some(c),
                Stimulation::NoContact => None,
            };
            self.adapt.observe(&hand, centre.as_ref());
        }
        let d = self.adapt.adapt(d, &hand, &self.layout.mount);
        if let Some(n) = self.servo_only {
            let end = match &d {
                ServoDecision::NoContact => true,
                ServoDecision::Aligned { alignment } => {
                    self.alignment = Some(*alignment);
                    self.aligned = true;
                    true
                }
                ServoDecision::Move { alignment, .. } => {
                    self.alignment = Some(*alignment);
                    self.servo_steps >= n
                }
                ServoDecision::Untrusted { .. } => false,
            };
            if end {
                let s = self.summary(ctx);
                self.stage = Stage::Done;
                self.finished_now = Some(s);
                return Ok(());
            }
        }
        match d {
            ServoDecision::Untrusted { reason } => {
                self.untrusted_in_row += 1;
                if self.untrusted_in_row >= self.config.untrusted_limit {
                    return Err(EngineError::Invalid(format!(
                        "grasp: {} tactile decisions in a row could not be trusted: {reason}",
                        self.untrusted_in_row
                    )));
                }
                self.warn(
                    ctx,
                    format!("grasp: not moving on an untrusted tactile frame: {reason}"),
                );
                self.stage = Stage::sensing(false);
                Ok(())
            }
            ServoDecision::NoContact => {
                self.untrusted_in_row = 0;
                if self.reaches >= self.config.max_reaches {
                    return Err(EngineError::Invalid(format!(
                        "grasp: no tactile contact after {} reaches",
                        self.reaches
                    )));
                }
                self.warn(
                    ctx,
                    "grasp: no tactile contact; reaching again from the camera's view".into(),
                );
                self.set_phase(ctx, Phase::Reach);
                self.stage = Stage::looking();
                Ok(())
            }
            ServoDecision::Aligned { alignment } => {
                self.untrusted_in_row = 0;
                self.alignment = Some(alignment);
                self.aligned = true;
                self.set_phase(ctx, Phase::Servo);
                self.publish(
                    ctx,
                    Planned::Inflate {
                        alignment: Some(alignment),
                    },
                );
                Ok(())
            }
            ServoDecision::Move { alignment, .. } => {
                self.untrusted_in_row = 0;
                self.alignment = Some(alignment);
                self.set_phase(ctx, Phase::Servo);
                if self.servo_steps >= self.layout.servo.max_steps {
                    let msg = format!(
                        "grasp: not aligned after {} servo steps (y_c {:.1} mm, z_c {:.1} mm)",
                        self.servo_steps,
                        alignment.y_c * 1000.0,
                        alignment.z_c * 1000.0
                    );
                    if !self.config.grasp_when_step_limit {
                        return Err(EngineError::Invalid(msg));
                    }
                    self.warn(ctx, format!("{msg}; grasping anyway"));
                    self.publish(
                        ctx,
                        Planned::Inflate {
                            alignment: Some(alignment),
                        },
                    );
                    return Ok(());
                }
                self.plan_servo(ctx, &hand, d)
            }
        }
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

impl Job for GraspTask {
    fn name(&self) -> String {
        if self.servo_only.is_some() {
            "servo".into()
        } else {
            "grasp".into()
        }
    }
    fn moves_arm(&self) -> bool {
        true
    }
    fn needs_camera(&self) -> bool {
        true
    }
    fn needs_tactile(&self) -> bool {
        true
    }
    fn awaiting_operator(&self) -> bool {
        self.step_mode && !self.go_once && matches!(self.stage, Stage::Ready(_))
    }
    fn take_finished(&mut self) -> Option<serde_json::Value> {
        self.finished.take()
    }
    fn progress(&self) -> (u64, u64) {
        (self.actions as u64, 0)
    }
    fn cpg_state(&self) -> Option<crate::cpg::CpgState> {
        match &self.stage {
            Stage::Moving { motion, .. } => Some(motion.cpg_state()),
            _ => None,
        }
    }
    fn snapshot(&self) -> serde_json::Value {
        let plan = match &self.stage {
            Stage::Ready(p) => serde_json::to_value(p).ok(),
            _ => None,
        };
        let stage = match &self.stage {
            Stage::Start { .. } => "starting",
            Stage::Ready(_) if self.awaiting_operator() => "waiting_for_step",
            Stage::Ready(_) => "planned",
            Stage::Moving { .. } => "moving",
            Stage::Sensing { .. } => "sensing",
            Stage::Looking { .. } => "looking",
            Stage::Inflating { .. } => "inflating",
            Stage::Done => "done",
        };
        let cpg = self.cpg_state();
        serde_json::json!({
            "phase": self.phase.name(),
            "stage": stage,
            "step_mode": self.step_mode,
            "target_id": self.target_id,
            "steps": self.actions,
            "servo_steps": self.servo_steps,
            "reaches": self.reaches,
            "alignment": self.alignment,
            "aligned": self.aligned,
            "centre": self.last_centre,
            "servo_adapt": self.adapt,
            "plan": plan,
            "cpg": cpg,
        })
    }

    fn handle(&mut self, cmd: &Command, ctx: &mut JobCtx<'_>) -> Result<bool, EngineError> {
        match cmd {
            Command::Step => {
                if !self.step_mode {
                    return Err(EngineError::Invalid(
                        "step: the grasp runs straight through (`grasp step` to step)".into(),
                    ));
                }
                match self.stage {
                    Stage::Ready(_) => {
                        self.go_once = true;
                        Ok(true)
                    }
                    _ => Err(EngineError::Invalid(
                        "step: the task is busy (moving or sensing); wait for the next plan".into(),
                    )),
                }
            }
            Command::Run => {
                self.step_mode = false;
                Ok(true)
            }
            Command::Abort => {
                // Stop streaming and hold the arm where it is; the gripper is left exactly as it is.
                if let Ok(s) = ctx.devices.arm.read() {
                    let _ = ctx.devices.arm.command(&s.measured);
                }
                let s = self.finish(ctx, Phase::Aborted);
                self.finished = Some(s);
                Ok(true)
            }
            Command::Release => {
                ctx.devices.gripper.command(GripperCommand::Deflate)?;
                if let Ok(s) = ctx.devices.arm.read() {
                    let _ = ctx.devices.arm.command(&s.measured);
                }
                let s = self.finish(ctx, Phase::Released);
                self.finished = Some(s);
                Ok(true)
            }
            _ => Ok(false),
        }
    }

    fn step(&mut self, ctx: &mut JobCtx<'_>) -> Result<JobStatus, EngineError> {
        let period = ctx.devices.arm.control_period();
        if self.started_at.is_none() {
            self.started_at = Some(ctx.now());
        }
        if let Some(i) = self.phase_index() {
            if !self.awaiting_operator() {
                self.phase_seconds[i] += period;
            }
        }
        let stage = std::mem::replace(&mut self.stage, Stage::Done);
        match stage {
            Stage::Start {
                mut frames,
                mut target_views,
                mut camera,
            } => {
                // Keep the processor's baselines fed while the gripper is still free.
                self.read_tactile(ctx)?;
                frames += 1;
                if self.servo_only.is_none() {
                    // The target as seen from when the grasp was asked for, never an older image.
                    let looked = camera.next(ctx);
                    let obs = self.keep_stage_on_error(looked, || Stage::Start {
                        frames,
                        target_views: target_views.clone(),
                        camera,
                    })?;
                    if let Some(p) = obs.and_then(|o| self.target_view(&o)) {
                        target_views.push(p);
                    }
                }
                if self.servo_only.is_some() {
                    if frames < self.config.warmup_frames {
                        self.stage = Stage::Start {
                            frames,
                            target_views,
                            camera,
                        };
                    } else {
                        self.stage = Stage::sensing(false);
                    }
                    return Ok(JobStatus::Running);
                }
                let enough = target_views.len() >= self.config.camera_frames;
                if frames < self.config.warmup_frames.max(self.config.camera_frames) || !enough {
                    // Counted in images, not periods: a live camera answers every few periods.
                    if camera.images > 10 * self.config.camera_frames.max(self.config.warmup_frames) {
                        return Err(EngineError::Invalid(match self.target_id {
                            Some(id) => format!("grasp: the camera does not see target cube {id}"),
                            None => "grasp: the camera sees no target cube".into(),
                        }));
                    }
                    self.stage = Stage::Start {
                        frames,
                        target_views,
                        camera,
                    };
                    return Ok(JobStatus::Running);
                }
                let target = mean_pose(&target_views)
                    .ok_or_else(|| EngineError::Invalid("grasp: no target".into()))?;
                self.target = Some(target);
                self.reaches = 1;
                let goal = self.reach_goal(ctx.learned, &target);
                let time = ctx.now();
                ctx.emit(Event::TaskPhase {
                    time,
                    phase: Phase::Reach.name().into(),
                    detail: serde_json::json!({"target_id": self.target_id, "target": target}),
                });
                self.plan_reach(ctx, goal)?;
                Ok(JobStatus::Running)
            }
            Stage::Ready(planned) => {
                if self.step_mode && !self.go_once {
                    self.stage = Stage::Ready(planned);
                    return Ok(JobStatus::Running);
                }
                self.go_once = false;
                self.execute(ctx, planned)?;
                Ok(JobStatus::Running)
            }
            Stage::Moving {
                mut motion,
                last_cmd,
                servo,
            } => {
                // Cut short by the e-stop (the latch replaced our command by a hold): drop the rest of
                // this action and sense again from where the arm is.
                let state = ctx.devices.arm.read()?;
                let interrupted =
                    last_cmd.is_some_and(|c| (0..5).any(|i| (c.0[i] - state.commanded.0[i]).abs() > 1e-9));
                if interrupted {
                    self.moving_to = None;
                    self.warn(
                        ctx,
                        "grasp: the action was interrupted; sensing and planning again".into(),
                    );
                    self.stage = Stage::sensing(!servo);
                    return Ok(JobStatus::Running);
                }
                let config = ctx.learned.config.clone();
                let settled = motion.step(&mut *ctx.devices.arm, &config)?;
                // Keep the baselines of still-free channels tracking while the arm moves.
                self.read_tactile(ctx)?;
                match settled {
                    Some(_) => {
                        self.sent_to = self.moving_to.take();
                        self.stage = Stage::sensing(!servo);
                    }
                    None => {
                        let cmd = ctx.devices.arm.read()?.commanded;
                        self.stage = Stage::Moving {
                            motion,
                            last_cmd: Some(cmd),
                            servo,
                        };
                    }
                }
                Ok(JobStatus::Running)
            }
            Stage::Sensing {
                mut tactile,
                mut hand,
                mut tries,
                after_reach,
                mut camera,
            } => {
                tries += 1;
                if let Some(f) = self.read_tactile(ctx)? {
                    tactile.push(f);
                }
                let need_t = self.layout.servo.frames_per_decision;
                let need_c = self.config.camera_frames;
                let limit = 3 * need_t.max(need_c);
                let looked = camera.next(ctx);
                let obs = self.keep_stage_on_error(looked, || Stage::Sensing {
                    tactile: tactile.clone(),
                    hand: hand.clone(),
                    tries,
                    after_reach,
                    camera,
                })?;
                if let Some(p) = obs.and_then(|o| self.observe_hand(&o)) {
                    hand.push(p);
                }
                // Tactile frames come every period, images as the camera delivers them (a live camera
                // every few periods): while the hand's images are short they have a bound of their own,
                // the same as the periods' when the camera answers every period.
                let hand_short = hand.len() < need_c;
                let more_time = tries < limit || (hand_short && camera.images < limit);
                if (tactile.len() < need_t || hand_short) && more_time {
                    self.stage = Stage::Sensing {
                        tactile,
                        hand,
                        tries,
                        after_reach,
                        camera,
                    };
                    return Ok(JobStatus::Running);
                }
                let hand_pose = mean_pose(&hand);
                // Camera-only correction of the reach (the reach planner's refine), before servoing.
                if after_reach && self.corrections < self.config.reach_corrections {
                    if let (Some(h), Some(target), Some(goal)) = (hand_pose, self.target, self.goal) {
                        let centre = self.layout.mount.gripper_centre_in_camera(&h);
                        let miss = (centre - target.position_vec()).norm();
                        if miss > self.config.reach_tolerance {
                            self.corrections += 1;
                            let desired = self.reach_goal(ctx.learned, &target);
                            let next = corrected_goal(&goal, &desired, &h);
                            self.plan_reach(ctx, next)?;
                            return Ok(JobStatus::Running);
                        }
                    }
                }
                let Some(frame) = crate::servo::average_frames(&tactile, &self.layout) else {
                    self.untrusted_in_row += 1;
                    if self.untrusted_in_row >= self.config.untrusted_limit {
                        return Err(EngineError::Invalid("grasp: no usable tactile frame".into()));
                    }
                    self.stage = Stage::sensing(false);
                    return Ok(JobStatus::Running);
                };
                self.decide(ctx, &frame, hand_pose)?;
                if let Some(s) = self.finished_now.take() {
                    return Ok(JobStatus::Done(s));
                }
                Ok(JobStatus::Running)
            }
            Stage::Looking {
                mut views,
                mut tries,
                mut camera,
            } => {
                tries += 1;
                self.read_tactile(ctx)?;
                let looked = camera.next(ctx);
                let obs = self.keep_stage_on_error(looked, || Stage::Looking {
                    views: views.clone(),
                    tries,
                    camera,
                })?;
                if let Some(p) = obs.and_then(|o| self.target_view(&o)) {
                    views.push(p);
                }
                if views.len() < self.config.camera_frames {
                    if camera.images > 10 * self.config.camera_frames {
                        return Err(EngineError::Invalid(
                            "grasp: lost contact and the camera no longer sees the target".into(),
                        ));
                    }
                    self.stage = Stage::Looking { views, tries, camera };
                    return Ok(JobStatus::Running);
                }
                let target =
                    mean_pose(&views).ok_or_else(|| EngineError::Invalid("grasp: no target".into()))?;
                self.target = Some(target);
                self.reaches += 1;
                self.corrections = 0;
                let goal = self.reach_goal(ctx.learned, &target);
                self.plan_reach(ctx, goal)?;
                Ok(JobStatus::Running)
            }
            Stage::Inflating { since } => {
                let g = ctx.devices.gripper.state()?;
                if g.inflation >= self.config.inflated_at - 1e-9 || g.pump == PumpState::Holding {
                    return Ok(JobStatus::Done(self.finish(ctx, Phase::Holding)));
                }
                if ctx.now() - since > self.config.inflate_timeout {
                    return Err(EngineError::Invalid(format!(
                        "grasp: the gripper reached only {:.0} % inflation in {} s",
                        g.inflation * 100.0,
                        self.config.inflate_timeout
                    )));
                }
                self.stage = Stage::Inflating { since };
                Ok(JobStatus::Running)
            }
            Stage::Done => match self.finished_now.take() {
                Some(s) => Ok(JobStatus::Done(s)),
                None => Ok(JobStatus::Done(self.summary(ctx))),
            },
        }
    }
}

/// The 24 rotations that map a cube onto itself (signed permutation matrices with determinant +1).
pub fn cube_symmetries() -> Vec<nalgebra::UnitQuaternion<f64>> {
    let mut out = Vec::with_capacity(24);
    let perms = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
    for p in perms {
        for signs in 0..8 {
            let mut m = nalgebra::Matrix3::zeros();
            for (row, &col) in p.iter().enumerate() {
                m[(row, col)] = if signs & (1 << row) != 0 { -1.0 } else { 1.0 };
            }
            if m.determinant() > 0.0 {
                let r = nalgebra::Rotation3::from_matrix_unchecked(m);
                out.push(nalgebra::UnitQuaternion::from_rotation_matrix(&r));
            }
        }
    }
    out
}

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
            return Ok(JobStatus::Done(serde_json::json!({
                "phase": "released", "inflation": g.inflation, "seconds": now - started,
            })));
        }
        // Not an arm job, so the engine does not pace it: advance simulated time a little per step.
        ctx.clock.sleep_until(now + 0.01);
        Ok(JobStatus::Running)
    }
}

/// The job for `grasp` and for `release` when no task runs (called from [`crate::learned::job_for`]).
pub fn job_for(
    cmd: &Command,
    selected: Option<u32>,
    learned: &Learned,
) -> Result<Option<Box<dyn Job>>, EngineError> {
    match cmd {
        Command::Grasp { target, step } => Ok(Some(Box::new(GraspTask::new(
            learned,
            target.or(selected),
            *step,
        )?))),
        Command::Release => Ok(Some(Box::new(ReleaseJob::new()))),
        _ => Ok(None),
    }
}

#[cfg(test)]
pub(crate) mod tests_support {
    pub use super::*;
    use crate::command::{BabbleKind, NetKind};
    use crate::test_support::sim_engine;
    use softgrasp_sim::{SimConfig, SimHandle};

    /// Id the tests give their target cube.
    pub const TARGET_ID: u32 = 1;
    pub use crate::Engine;
    use std::sync::OnceLock;

    /// The default simulator with the arm starting in front of the robot, in the trained workspace.
    pub fn ready_arm() -> SimConfig {
        let mut sim = SimConfig::default();
        sim.arm.initial_joints = softgrasp_body::kinematics::workspace_centre().0;
        sim
    }

    /// Small models, trained once for all tests of this module (babbling on the simulator, as an
    /// operator would), saved to a temporary folder that every test loads.
    pub fn models() -> &'static Path {
        static DIR: OnceLock<PathBuf> = OnceLock::new();
        DIR.get_or_init(|| {
            let dir = tempfile::tempdir().unwrap().keep();
            let (mut e, _h) = sim_engine(&ready_arm(), 11);
            for cmd in [
                Command::Babble {
                    kind: BabbleKind::Modulation,
                    samples: Some(80),
                    seed: Some(11),
                },
                Command::Train {
                    net: NetKind::Modulation,
                    epochs: None,
                },
                Command::Babble {
                    kind: BabbleKind::Ik,
                    samples: Some(1500),
                    seed: Some(11),
                },
                Command::Train {
                    net: NetKind::Ik,
                    epochs: None,
                },
            ] {
                e.submit(cmd.clone()).unwrap();
                e.run_until_idle(1e6).unwrap_or_else(|err| panic!("{cmd}: {err}"));
            }
            e.learned_mut().save(&dir).unwrap();
            dir
        })
    }

    /// A random configuration inside the trained workspace, `inset` (fraction) in from every edge.
    pub fn random_configuration(
        learned: &Learned,
        rng: &mut rand_chacha::ChaCha8Rng,
        inset: f64,
    ) -> JointAngles {
        use rand::Rng;
        let mut q = JointAngles([0.0, 0.0, 0.0, 0.0, learned.config.wrist_yaw]);
        for (j, (lo, hi)) in LEARNED_JOINTS.iter().zip(learned.config.ranges) {
            let span = hi - lo;
            q[*j] = rng.random_range((lo + inset * span)..=(hi - inset * span));
        }
        q
    }

    /// A fresh simulated world with the test models and one cube at a reachable pose near the middle of
    /// the workspace, gripper at rest.
    pub fn setup(seed: u64) -> (Engine, SimHandle) {
        setup_with_camera(seed, |camera| camera)
    }

    /// [`setup`] with the simulator's camera seen through `wrap`.
    pub fn setup_with_camera(
        seed: u64,
        wrap: impl FnOnce(Box<dyn crate::TargetCamera>) -> Box<dyn crate::TargetCamera>,
    ) -> (Engine, SimHandle) {
        let mut sim = ready_arm();
        sim.scene.cubes.clear();
        let (mut e, h) = crate::test_support::sim_engine_with(&sim, seed, wrap);
        e.learned_mut().load(models()).unwrap();
        let mut q = softgrasp_body::kinematics::workspace_centre();
        q[Joint::RShoulderPitch] += 0.1;
        q[Joint::RElbowRoll] -= 0.1;
        let cube = h.grasp_pose_at(&q);
        e.submit(Command::Place {
            id: TARGET_ID,
            pose: cube,
        })
        .unwrap();
        (e, h)
    }
}

#[cfg(test)]
mod tests {
    use super::tests_support::*;
    use crate::devices::{Tactile, TactileFrame};
    use crate::test_cameras::WrongBranchHand;
    use softgrasp_sim::SimHandle;

    fn events(e: &mut Engine) -> Vec<Event> {
        e.drain_events()
    }

    fn job_detail(e: &mut Engine) -> serde_json::Value {
        e.state().job.map(|j| j.detail).unwrap_or(serde_json::Value::Null)
    }

    #[test]
    fn the_reach_goal_is_the_cube_orientation_the_arm_can_take_whichever_face_the_camera_names() {
        let (e, h) = setup(25);
        let learned = e.learned();
        let task = GraspTask::new(learned, Some(TARGET_ID), false).unwrap();
        let ik = learned.ik_net.as_ref().unwrap();
        let radius = learned.workspace.radius(&learned.config);
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(25);
        for _ in 0..20 {
            let q = random_configuration(learned, &mut rng, 0.15);
            let cube = h.grasp_pose_at(&q);
            let goal = task.reach_goal(learned, &cube);
            let (nearest, _) = learned.workspace.nearest(ik, &goal.features());
            assert!(
                nearest <= radius,
                "goal {goal:?} is {nearest:.3} from the data (radius {radius:.3})"
            );
            // The cube looks the same turned by any of its symmetries: the goal must not change.
            for sym in cube_symmetries() {
                let r = (cube.rotation() * sym).scaled_axis();
                let turned = Pose::new(cube.position, [r.x, r.y, r.z]);
                let g = task.reach_goal(learned, &turned);
                assert!(
                    g.distance_to(&goal) < 1e-6 && g.angle_to(&goal) < 1e-6,
                    "{g:?} vs {goal:?}"
                );
            }
        }
    }

    /// Run a whole grasp of the test cube; it must end holding it within 8 servo steps.
    fn grasp_to_holding(e: &mut Engine, h: &SimHandle) {
        e.submit(Command::Grasp {
            target: Some(TARGET_ID),
            step: false,
        })
        .unwrap();
        e.run_until_idle(120.0).unwrap();
        let last = e.state().last;
        assert_eq!(last["phase"], "holding", "{last:#}");
        assert_eq!(h.grasped(), Some(TARGET_ID), "{last:#}");
        assert!(last["servo_steps"].as_u64().unwrap() <= 8, "{last:#}");
    }

    #[test]
    fn grasps_a_cube_straight_through() {
        let (mut e, h) = setup(21);
        grasp_to_holding(&mut e, &h);
        // Release deflates and lets go.
        e.submit(Command::Release).unwrap();
        e.run_until_idle(10.0).unwrap();
        assert!(h.inflation() < 0.05);
        assert_eq!(h.grasped(), None);
    }

    #[test]
    fn the_hand_seen_on_the_wrong_ambiguous_branch_is_resolved_by_where_it_was_sent() {
        // Every frame from the first.
        let (mut e, h) = setup_with_camera(21, |camera| Box::new(WrongBranchHand::new(camera, 0, 1)));
        grasp_to_holding(&mut e, &h);
    }

    #[test]
    fn step_mode_shows_each_plan_before_it_moves() {
        let (mut e, h) = setup(22);
        e.submit(Command::Grasp {
            target: Some(TARGET_ID),
            step: true,
        })
        .unwrap();
        // The script-style wait returns once the task waits for the operator.
        e.run_until_idle(60.0).unwrap();
        let ev = events(&mut e);
        let planned: Vec<&Event> = ev
            .iter()
            .filter(|x| matches!(x, Event::TaskPlanned { .. }))
            .collect();
        assert_eq!(planned.len(), 1, "{ev:?}");
        let detail = job_detail(&mut e);
        assert_eq!(detail["stage"], "waiting_for_step", "{detail:#}");
        assert_eq!(detail["plan"]["action"], "reach");
        assert_eq!(detail["plan"]["plan"]["alpha"].as_array().unwrap().len(), 4);
        // Nothing moved while the plan waits, however long the operator looks at it.
        let before = h.joints();
        for _ in 0..50 {
            e.tick().unwrap();
        }
        let after = h.joints();
        assert!(
            (0..5).all(|i| (before.0[i] - after.0[i]).abs() < 1e-6),
            "{before:?} -> {after:?}"
        );
        // `step` runs exactly that action, then the next plan waits.
        e.submit(Command::Step).unwrap();
        e.run_until_idle(60.0).unwrap();
        let moved = h.joints();
        assert!((0..5).any(|i| (moved.0[i] - before.0[i]).abs() > 0.05));
        let detail = job_detail(&mut e);
        assert_eq!(detail["stage"], "waiting_for_step", "{detail:#}");
        assert_eq!(detail["steps"], 1);
        // `run` goes straight through from there.
        e.submit(Command::Run).unwrap();
        e.run_until_idle(120.0).unwrap();
        assert_eq!(e.state().last["phase"], "holding");
        assert_eq!(h.grasped(), Some(TARGET_ID));
    }

    #[test]
    fn abort_leaves_the_gripper_as_it_is() {
        let (mut e, h) = setup(23);
        e.submit(Command::Grasp {
            target: Some(TARGET_ID),
            step: true,
        })
        .unwrap();
        e.run_until_idle(60.0).unwrap();
        e.submit(Command::Abort).unwrap();
        assert!(e.state().job.is_none());
        assert_eq!(e.state().last["phase"], "aborted");
        assert_eq!(h.inflation(), 0.0);
    }

    #[test]
    fn estop_interrupts_and_the_task_resumes() {
        let (mut e, h) = setup(24);
        e.submit(Command::Grasp {
            target: Some(TARGET_ID),
            step: false,
        })
        .unwrap();
        // Run into the reach's motion, then e-stop.
        let mut moving = false;
        for _ in 0..2000 {
            e.tick().unwrap();
            if job_detail(&mut e)["stage"] == "moving" {
                moving = true;
                for _ in 0..20 {
                    e.tick().unwrap();
                }
                break;
            }
        }
        assert!(moving);
        e.submit(Command::Estop {
            reason: Some("test".into()),
        })
        .unwrap();
        let held = h.joints();
        for _ in 0..100 {
            e.tick().unwrap();
        }
        let still = h.joints();
        assert!(
            (0..5).all(|i| (held.0[i] - still.0[i]).abs() < 0.01),
            "{held:?} -> {still:?}"
        );
        assert!(e.state().job.as_ref().is_some_and(|j| j.paused));
        assert!(e.submit(Command::Resume).is_err(), "resume must wait for reset");
        e.submit(Command::Reset).unwrap();
        e.submit(Command::Resume).unwrap();
        e.run_until_idle(120.0).unwrap();
        assert_eq!(e.state().last["phase"], "holding", "{:#}", e.state().last);
        assert_eq!(h.grasped(), Some(TARGET_ID));
    }

    #[test]
    fn estop_while_holding_deflates_nothing_and_abort_ends_it() {
        let (mut e, h) = setup(25);
        e.submit(Command::Grasp {
            target: Some(TARGET_ID),
            step: true,
        })
        .unwrap();
        // Step until the inflate plan waits, run it, and e-stop during the inflation.
        for _ in 0..12 {
            e.run_until_idle(60.0).unwrap();
            if job_detail(&mut e)["plan"]["action"] == "inflate" {
                break;
            }
            e.submit(Command::Step).unwrap();
        }
        assert_eq!(job_detail(&mut e)["plan"]["action"], "inflate");
        e.submit(Command::Step).unwrap();
        for _ in 0..30 {
            e.tick().unwrap();
        }
        let inflating = h.inflation();
        assert!(inflating > 0.0);
        e.submit(Command::Estop { reason: None }).unwrap();
        for _ in 0..300 {
            e.tick().unwrap();
        }
        assert!(h.inflation() >= inflating, "the e-stop deflated the gripper");
        // Abort works under the e-stop and leaves the gripper as it is.
        e.submit(Command::Abort).unwrap();
        assert!(e.state().job.is_none());
        assert_eq!(e.state().last["phase"], "aborted");
        assert!(h.inflation() >= inflating);
    }

    /// A tactile board whose channel 4 reads NaN once the task is past its warm-up.
    struct Broken {
        inner: Box<dyn Tactile>,
        reads: usize,
        fault: fn(&mut TactileFrame),
    }
    impl Tactile for Broken {
        fn read(&mut self) -> Result<TactileFrame, crate::DeviceError> {
            let mut f = self.inner.read()?;
            self.reads += 1;
            if self.reads > 30 {
                (self.fault)(&mut f);
            }
            Ok(f)
        }
        fn describe(&self) -> String {
            "broken".into()
        }
    }

    struct Unplugged;
    impl Tactile for Unplugged {
        fn read(&mut self) -> Result<TactileFrame, crate::DeviceError> {
            Err(crate::DeviceError::Disconnected {
                device: "tactile".into(),
                reason: "test".into(),
            })
        }
        fn describe(&self) -> String {
            "unplugged".into()
        }
    }

    fn bad_frames_never_servo(fault: fn(&mut TactileFrame), want: &str) {
        let (mut e, h) = setup(26);
        let inner = std::mem::replace(&mut e.devices_mut().tactile, Box::new(Unplugged));
        e.devices_mut().tactile = Box::new(Broken {
            inner,
            reads: 0,
            fault,
        });
        e.submit(Command::Grasp {
            target: Some(TARGET_ID),
            step: false,
        })
        .unwrap();
        let r = e.run_until_idle(120.0);
        let ev = events(&mut e);
        let err = r.unwrap_err().to_string();
        assert!(err.contains(want), "{err}");
        // Only reach actions ran: no servo action and no inflation.
        assert!(
            !ev.iter()
                .any(|x| matches!(x, Event::TaskPlanned { action, .. } if action != "reach")),
            "{ev:?}"
        );
        assert_eq!(h.inflation(), 0.0);
    }

    #[test]
    fn nan_channel_stops_the_servo() {
        bad_frames_never_servo(|f| f.filtered[4] = f64::NAN, "channel 4");
    }

    #[test]
    fn saturated_channel_stops_the_servo() {
        bad_frames_never_servo(|f| f.filtered[7] = 1023.0, "saturated");
    }

    #[test]
    fn dead_channel_stops_the_servo() {
        bad_frames_never_servo(|f| f.filtered[1] = 650.0, "dead");
    }

    #[test]
    fn wrong_channel_count_stops_the_servo() {
        bad_frames_never_servo(|f| f.filtered.truncate(11), "no usable tactile frame");
    }

    #[test]
    fn cube_symmetries_are_24_distinct_rotations() {
        let s = cube_symmetries();
        assert_eq!(s.len(), 24);
        for (i, a) in s.iter().enumerate() {
            for b in &s[i + 1..] {
                assert!(a.angle_to(b) > 0.1);
            }
        }
    }
}

#[cfg(test)]
mod diagnose {
    use super::tests_support::TARGET_ID;
    use super::tests_support::*;

    /// Prints, for each planned action, what the task saw and the true offset of the cube from the
    /// gripper centre (hand frame). `cargo test -p softgrasp-engine --lib diagnose -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn diagnose_servo() {
        for seed in [21u64, 22, 23] {
            let (mut e, h) = setup(seed);
            e.submit(Command::Grasp {
                target: Some(TARGET_ID),
                step: false,
            })
            .unwrap();
            let mut n = 0;
            while e.is_busy() && n < 20000 {
                n += 1;
                let _ = e.tick();
                for ev in e.drain_events() {
                    match ev {
                        Event::TaskPlanned {
                            step, action, plan, ..
                        } => {
                            let d = h.offset_in_hand(TARGET_ID).unwrap() * 1000.0;
                            println!(
                                "seed {seed} step {step} {action}: true offset (mm, hand) [{:+.1} {:+.1} {:+.1}] alignment {} move {}",
                                d.x, d.y, d.z, plan["alignment"], plan["translation_gripper"]
                            );
                        }
                        Event::JobFinished { detail, .. } => {
                            println!("seed {seed} done: {} {}", detail["phase"], detail["servo_adapt"])
                        }
                        Event::JobFailed { reason, .. } => println!("seed {seed} failed: {reason}"),
                        Event::Warning { message, .. } => println!("seed {seed} warning: {message}"),
                        _ => {}
                    }
                }
            }
            println!("seed {seed}: grasped {:?}", h.grasped());
        }
    }
}
