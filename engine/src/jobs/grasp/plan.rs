//! Planning the task's CPG actions: where to reach for a cube (the 24 faces it may show), a reach or a
//! servo step as Δθ and α per learned joint, and executing a published plan.

use super::*;

impl GraspTask {
    /// θ_init for the next action: the last command when the arm sits on it, else the measured angles
    /// (RWristYaw held where learning holds it).
    pub(super) fn start_angles(ctx: &mut JobCtx<'_>) -> Result<JointAngles, EngineError> {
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

    pub(super) fn joint_plan(p: &ReachPlan, start: &JointAngles) -> JointPlan {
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
    pub(super) fn plan_reach(&mut self, ctx: &mut JobCtx<'_>, goal: Pose) -> Result<(), EngineError> {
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
    pub(super) fn plan_servo(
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

    pub(super) fn execute(&mut self, ctx: &mut JobCtx<'_>, planned: Planned) -> Result<(), EngineError> {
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

    pub(super) fn read_tactile(
        &mut self,
        ctx: &mut JobCtx<'_>,
    ) -> Result<Option<ProcessedFrame>, EngineError> {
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
    pub(super) fn keep_stage_on_error<T>(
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
    pub(super) fn observe_hand(&self, obs: &CameraObservation) -> Option<Pose> {
        let expected = self.sent_to.or(self.goal);
        obs.cube(HAND_CUBE_ID)
            .map(|c| expected.map_or(c.pose, |e| c.pose_nearest(&e)))
            .filter(|p| p.is_finite())
    }

    /// Which cube to grasp: the one named, else the first target cube the camera sees.
    pub(super) fn target_view(&mut self, obs: &CameraObservation) -> Option<Pose> {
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
    pub(super) fn reach_goal(&self, learned: &Learned, target: &Pose) -> Pose {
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
