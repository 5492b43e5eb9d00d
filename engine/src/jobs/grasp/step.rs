//! The task as a job: the operator's commands (step, run, abort, release) and one control period's
//! step through the stages.

use super::*;
use crate::summary::{GraspStage, GraspView, JobView};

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
    fn take_finished(&mut self) -> Option<JobSummary> {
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
    fn snapshot(&self) -> JobView {
        let plan = match &self.stage {
            Stage::Ready(p) => Some(p.clone()),
            _ => None,
        };
        let stage = match &self.stage {
            Stage::Start { .. } => GraspStage::Starting,
            Stage::Ready(_) if self.awaiting_operator() => GraspStage::WaitingForStep,
            Stage::Ready(_) => GraspStage::Planned,
            Stage::Moving { .. } => GraspStage::Moving,
            Stage::Sensing { .. } => GraspStage::Sensing,
            Stage::Looking { .. } => GraspStage::Looking,
            Stage::Inflating { .. } => GraspStage::Inflating,
            Stage::Done => GraspStage::Done,
        };
        JobView::Grasp(Box::new(GraspView {
            phase: self.phase,
            stage,
            step_mode: self.step_mode,
            target_id: self.target_id,
            steps: self.actions,
            servo_steps: self.servo_steps,
            reaches: self.reaches,
            alignment: self.alignment,
            aligned: self.aligned,
            centre: self.last_centre,
            servo_adapt: self.adapt,
            plan,
            cpg: self.cpg_state(),
        }))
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
                    phase: Phase::Reach,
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
