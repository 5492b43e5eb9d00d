//! The servo's decision after a move: grasp, servo again, reach again, or wait for trustworthy frames.

use super::*;

impl GraspTask {
    /// The servo's decision after a move (or a new reach when the contact is lost).
    pub(super) fn decide(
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
}
