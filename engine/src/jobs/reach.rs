//! The reach job (paper, section V.A): target pose -> IK net -> θ_desired -> Δθ = θ_desired - θ_init ->
//! per-joint modulation nets -> α -> one CPG plateau on all four learned joints (they start and end
//! together) -> arm.
//!
//! Beyond the paper, `refine=true` closes the loop with the same learned models only: after the move the
//! camera's view of the hand cube (averaged over several frames, the detector is noisy) gives the
//! remaining error, and the goal handed to the IK net is shifted by it, `goal += target - observed`
//! (position; the orientation is corrected the same way by composing rotations), for up to
//! `refine_iterations` more moves. No kinematics, no ground truth: only the camera and the nets.
//!
//! A move the arm's safety refuses (its path would bring an arm link into the body) goes round once
//! through the middle of the babbling ranges and is retried from there (`Phase::Detour`); a refusal
//! of the retry ends the reach at the last command the safety accepted (`ReachJob::stop_short`).
//!
//! A target far from every training sample (distance in the IK net's normalised input space above
//! the radius `WorkspaceIndex::radius` gives) is outside the trained workspace: refused with an error naming the distance, or
//! reached with a warning, as [`crate::learned::OutOfWorkspace`] says.

use crate::command::ReachTarget;
use crate::dataset::IkSample;
use crate::devices::{DeviceError, HAND_CUBE_ID};
use crate::error::EngineError;
use crate::event::Event;
use crate::job::{FrameRequest, Job, JobCtx, JobStatus};
use crate::joints::{Joint, JointAngles, LEARNED_JOINTS};
use crate::learned::Learned;
use crate::motion::{CpgMotion, Settling};
use crate::pose::Pose;
use crate::reach::{
    corrected_goal, mean_pose, next_after, plan, position_standard_error, workspace_check, ReachPlan,
    RESULT_FRAMES,
};
use crate::summary::{JobSummary, JobView, ReachSummary, ReachView};

/// Looking at the result of a move that settled with the encoders at `measured`: images from this
/// control period on.
fn observing(ctx: &JobCtx<'_>, measured: JointAngles) -> Phase {
    let settled_by = ctx.now() - ctx.devices.arm.control_period();
    Phase::Observing {
        frames: Vec::new(),
        tries: 0,
        measured,
        request: FrameRequest::after(settled_by),
    }
}

enum Phase {
    Start,
    Moving(Box<CpgMotion>),
    /// A move the arm's safety refused (its one-plateau path would cut through the body): first one
    /// plateau to the middle of the babbling ranges, then the same goal again from there.
    Detour(Box<CpgMotion>),
    /// The move from the middle was refused too: hold the last command the safety accepted until the
    /// encoders settle on it, then observe the result there (see [`ReachJob::stop_short`]).
    StoppedShort(Settling),
    Observing {
        frames: Vec<Pose>,
        tries: usize,
        measured: JointAngles,
        /// The next image wanted: taken after the arm settled, then each after the last one used, so no
        /// image counts twice in the mean.
        request: FrameRequest,
    },
}

pub struct ReachJob {
    target_spec: ReachTarget,
    refine: bool,
    target: Option<Pose>,
    goal: Option<Pose>,
    phase: Phase,
    iteration: usize,
    plans: Vec<ReachPlan>,
    last_observed: Option<Pose>,
    last_error: Option<f64>,
    warnings: Vec<String>,
    /// The target lay outside the trained workspace (reached anyway under the `warn` policy).
    outside_workspace: bool,
    elapsed: f64,
    /// Whether this reach has made its one detour (see [`Phase::Detour`]).
    detoured: bool,
    /// Why the safety stopped the move after the detour, when it did.
    stopped_short: Option<String>,
    /// The refinement's best move so far: (observed error m, its goal, its iteration).
    best: Option<(f64, Pose, usize)>,
    /// The last correction made the observed error worse: the arm is going back to `best`'s goal, and
    /// the reach ends after that move.
    returning: bool,
    /// A cube target: the image it is taken from must be from after the reach was asked for.
    target_request: Option<FrameRequest>,
}

impl ReachJob {
    pub fn new(learned: &Learned, target: ReachTarget, refine: bool) -> Result<ReachJob, EngineError> {
        learned.require_models("reach")?;
        if let ReachTarget::Pose(p) = &target {
            if !p.is_finite() {
                return Err(EngineError::Invalid("reach: target pose is not finite".into()));
            }
        }
        Ok(ReachJob {
            target_spec: target,
            refine,
            target: None,
            goal: None,
            phase: Phase::Start,
            iteration: 0,
            plans: Vec::new(),
            last_observed: None,
            last_error: None,
            warnings: Vec::new(),
            outside_workspace: false,
            elapsed: 0.0,
            best: None,
            returning: false,
            detoured: false,
            stopped_short: None,
            target_request: None,
        })
    }

    /// The refused move's way round: one CPG plateau (α from the modulation nets, so no kinematics) from
    /// where the arm stands to the middle of the babbling ranges, which lies in front of the body.
    fn start_detour(&mut self, ctx: &mut JobCtx<'_>, why: &str) -> Result<(), EngineError> {
        self.detoured = true;
        let state = ctx.devices.arm.read()?;
        let mut start = state.commanded;
        start[Joint::RWristYaw] = ctx.learned.config.wrist_yaw;
        let mut alpha = [0.0; 4];
        for (i, j) in LEARNED_JOINTS.iter().enumerate() {
            let (lo, hi) = ctx.learned.config.ranges[i];
            alpha[i] = ctx.learned.alpha_for(i, 0.5 * (lo + hi) - start[*j]);
        }
        let msg = format!("reach: move refused ({why}); going round through the middle of the workspace");
        let time = ctx.now();
        ctx.emit(Event::Warning {
            time,
            message: msg.clone(),
        });
        self.warnings.push(msg);
        self.phase = Phase::Detour(Box::new(CpgMotion::new(start, alpha, &ctx.learned.config.cpg)));
        Ok(())
    }

    /// A refusal after the detour. Typically the goal itself is what the safety refuses: a target at the
    /// body model's surface, which the nets' millimetres of error put just inside it (seed 3's worst
    /// eval trial, docs/PERFORMANCE.md). Going round again would meet the same refusal, so the arm stays
    /// at the last command the safety accepted, as far along the move as it let the arm go, and the
    /// reach ends there with a warning and the refusal in its summary (`stopped_short`); the camera's
    /// view of the result is reported as after any move. Before, the reach failed and the engine held
    /// the arm where its encoders were when the refusal came, which lag the command by up to a tenth of
    /// a radian mid-move (2.0 cm from the target on that trial, 0.89 cm now). No kinematics: the hold is
    /// a command the arm already took. A refusal while holding fails the reach.
    fn stop_short(&mut self, ctx: &mut JobCtx<'_>, why: &str) -> Result<(), EngineError> {
        let state = ctx.devices.arm.read()?;
        let msg =
            format!("reach: move refused again ({why}); stopping at the last position the safety accepted");
        let time = ctx.now();
        ctx.emit(Event::Warning {
            time,
            message: msg.clone(),
        });
        self.warnings.push(msg);
        self.stopped_short = Some(why.to_string());
        self.phase = Phase::StoppedShort(Settling::new(state.commanded, self.elapsed));
        Ok(())
    }

    fn start_move(&mut self, ctx: &mut JobCtx<'_>, goal: Pose) -> Result<(), EngineError> {
        let state = ctx.devices.arm.read()?;
        let tol = ctx.learned.config.settle_tolerance;
        let on_command = (0..5).all(|i| (state.measured.0[i] - state.commanded.0[i]).abs() < tol);
        let mut start = if on_command {
            state.commanded
        } else {
            state.measured
        };
        start[Joint::RWristYaw] = ctx.learned.config.wrist_yaw;
        let p = plan(ctx.learned, &goal, &start, self.iteration)?;
        if self.iteration == 0 {
            if let Some(msg) = workspace_check(ctx.learned, &p, "reach: target")? {
                self.outside_workspace = true;
                let time = ctx.now();
                ctx.emit(Event::Warning {
                    time,
                    message: msg.clone(),
                });
                self.warnings.push(msg);
            }
        }
        let time = ctx.now();
        ctx.emit(Event::ReachPlanned {
            time,
            iteration: p.iteration,
            goal: p.goal,
            theta_desired: p.theta_desired,
            delta: p.delta,
            alpha: p.alpha,
            nearest_sample: p.nearest_sample,
        });
        self.plans.push(p);
        self.goal = Some(goal);
        self.phase = Phase::Moving(Box::new(CpgMotion::new(start, p.alpha, &ctx.learned.config.cpg)));
        Ok(())
    }

    fn summary(&self, measured: &JointAngles) -> JobSummary {
        JobSummary::Reach(ReachSummary {
            target: self.target,
            goal: self.goal,
            observed: self.last_observed,
            error_cm: self.last_error.map(|e| e * 100.0),
            iterations: self.iteration + 1,
            refine: self.refine,
            nearest_sample: self.plans.first().map(|p| p.nearest_sample),
            nearest_sample_cm: self.plans.first().map(|p| p.nearest_sample_m * 100.0),
            outside_workspace: self.outside_workspace,
            plans: self.plans.clone(),
            measured: *measured,
            seconds: self.elapsed,
            warnings: self.warnings.clone(),
            stopped_short: self.stopped_short.clone(),
            kept_iteration: self.best.map(|b| b.2),
        })
    }
}

impl Job for ReachJob {
    fn name(&self) -> String {
        "reach".into()
    }
    fn moves_arm(&self) -> bool {
        true
    }
    fn needs_camera(&self) -> bool {
        true
    }
    fn cpg_state(&self) -> Option<crate::cpg::CpgState> {
        match &self.phase {
            Phase::Moving(m) | Phase::Detour(m) => Some(m.cpg_state()),
            _ => None,
        }
    }
    fn snapshot(&self) -> JobView {
        JobView::Reach(ReachView {
            cpg: self.cpg_state(),
            error_cm: self.last_error.map(|e| e * 100.0),
            iteration: self.iteration,
            plan: self.plans.last().copied(),
            target: self.target,
        })
    }
    fn step(&mut self, ctx: &mut JobCtx<'_>) -> Result<JobStatus, EngineError> {
        self.elapsed += ctx.devices.arm.control_period();
        match &mut self.phase {
            Phase::Start => {
                let target = match &self.target_spec {
                    ReachTarget::Pose(p) => *p,
                    ReachTarget::Cube(id) => {
                        let now = ctx.now();
                        let request = self.target_request.get_or_insert(FrameRequest::after(now));
                        let Some(obs) = ctx.look(request)? else {
                            return Ok(JobStatus::Running);
                        };
                        match obs.cube(*id) {
                            Some(c) if c.pose.is_finite() => c.pose,
                            _ => {
                                return Err(EngineError::Invalid(format!(
                                    "reach: the camera does not see cube {id}"
                                )))
                            }
                        }
                    }
                };
                self.target = Some(target);
                self.start_move(ctx, target)?;
                Ok(JobStatus::Running)
            }
            Phase::Moving(motion) => {
                let config = ctx.learned.config.clone();
                match motion.step(&mut *ctx.devices.arm, &config) {
                    Ok(Some(settled)) => {
                        self.phase = observing(ctx, settled.measured);
                    }
                    Ok(None) => {}
                    Err(DeviceError::Refused { reason, .. }) if !self.detoured => {
                        self.start_detour(ctx, &reason)?;
                    }
                    Err(DeviceError::Refused { reason, .. }) if self.stopped_short.is_none() => {
                        self.stop_short(ctx, &reason)?;
                    }
                    Err(e) => return Err(e.into()),
                }
                Ok(JobStatus::Running)
            }
            Phase::Detour(motion) => {
                let config = ctx.learned.config.clone();
                if motion.step(&mut *ctx.devices.arm, &config)?.is_some() {
                    let Some(goal) = self.goal else {
                        return Err(EngineError::Invalid("reach: lost its goal".into()));
                    };
                    self.start_move(ctx, goal)?;
                }
                Ok(JobStatus::Running)
            }
            Phase::StoppedShort(settling) => {
                // Settled as a CPG motion settles (motion::CpgMotion::step), on the held command.
                if let Some(settled) =
                    settling.step(&mut *ctx.devices.arm, &ctx.learned.config, self.elapsed)?
                {
                    self.phase = observing(ctx, settled.measured);
                }
                Ok(JobStatus::Running)
            }
            Phase::Observing {
                frames,
                tries,
                measured,
                request,
            } => {
                // Hold the arm where it settled while the camera looks; an image from before it settled
                // would show the hand on its way.
                let Some(obs) = ctx.look(request)? else {
                    return Ok(JobStatus::Running);
                };
                *tries += 1;
                // The next image must be a newer one (a live camera hands out each frame once).
                *request = FrameRequest::after(next_after(obs.time));
                if let Some(c) = obs.cube(HAND_CUBE_ID).filter(|c| c.pose.is_finite()) {
                    // An ambiguous view's two poses can swap between frames; the arm was sent to the
                    // goal, so the one nearer it is the hand's (averaging both would be neither).
                    frames.push(self.goal.map_or(c.pose, |g| c.pose_nearest(&g)));
                }
                if frames.len() < RESULT_FRAMES && *tries < 2 * RESULT_FRAMES {
                    return Ok(JobStatus::Running);
                }
                let measured = *measured;
                let observed = mean_pose(frames);
                let noise = position_standard_error(frames);
                let Some(target) = self.target else {
                    return Err(EngineError::Invalid("reach: lost its target".into()));
                };
                self.last_observed = observed;
                self.last_error = observed.map(|o| o.distance_to(&target));
                let time = ctx.now();
                ctx.emit(Event::ReachResult {
                    time,
                    iteration: self.iteration,
                    target,
                    observed,
                    error_cm: self.last_error.map(|e| e * 100.0),
                });
                if let (true, Some(o)) = (ctx.learned.config.keep_learning, observed) {
                    ctx.learned.add_ik_sample(IkSample {
                        pose: o,
                        joints: [
                            measured[Joint::RShoulderPitch],
                            measured[Joint::RShoulderRoll],
                            measured[Joint::RElbowYaw],
                            measured[Joint::RElbowRoll],
                        ],
                    })?;
                }
                let config = &ctx.learned.config;
                // A correction is only as good as the view it comes from. A detector's pose of one face
                // can be off by millimetres, and its error changes with the pose (the simulator's
                // rendered camera: depth +-15 mm frame to frame at 0.7 m). So a correction that made
                // the observed error worse is taken back (the arm returns to the best move's goal and
                // the reach ends), and the refinement stops once the error is within twice the standard
                // error of the frames' mean, where the next correction would mostly chase noise.
                if let (true, Some(e), Some(goal)) = (self.refine, self.last_error, self.goal) {
                    match self.best {
                        Some((best, best_goal, _)) if e > best && !self.returning => {
                            self.returning = true;
                            self.iteration += 1;
                            self.start_move(ctx, best_goal)?;
                            return Ok(JobStatus::Running);
                        }
                        Some(_) if self.returning => {}
                        _ => self.best = Some((e, goal, self.iteration)),
                    }
                }
                // Stopped short, the safety has refused the goal's neighbourhood: a correction would
                // only push into it again.
                let more = self.refine
                    && !self.returning
                    && self.stopped_short.is_none()
                    && self.iteration < config.refine_iterations
                    && self
                        .last_error
                        .is_some_and(|e| e > config.refine_tolerance.max(2.0 * noise));
                match (more, observed, self.goal) {
                    (true, Some(o), Some(goal)) => {
                        self.iteration += 1;
                        let next = corrected_goal(&goal, &target, &o);
                        self.start_move(ctx, next)?;
                        Ok(JobStatus::Running)
                    }
                    _ => {
                        if observed.is_none() {
                            let msg =
                                "reach: the camera did not see the hand cube after the move".to_string();
                            let time = ctx.now();
                            ctx.emit(Event::Warning {
                                time,
                                message: msg.clone(),
                            });
                            self.warnings.push(msg);
                        }
                        Ok(JobStatus::Done(self.summary(&measured)))
                    }
                }
            }
        }
    }
}
