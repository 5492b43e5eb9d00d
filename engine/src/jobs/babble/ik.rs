//! Inverse-model babbling: random configurations, one CPG plateau each, the camera's view of the hand
//! cube once the arm has settled.

use super::{progress_event, refused, start_warning};
use crate::dataset::IkSample;
use crate::devices::{Arm, DeviceError, HAND_CUBE_ID};
use crate::error::EngineError;
use crate::event::{BabbleSampleData, Event, SampleKind};
use crate::job::{FrameRequest, Job, JobCtx, JobStatus};
use crate::joints::{Joint, LEARNED_JOINTS};
use crate::learned::{AmbiguousSamples, LearningConfig};
use crate::motion::{theta_init, CpgMotion, Settled};
use crate::pose::Pose;
use crate::summary::{IkBabbleSummary, IkBabbleView, JobSummary, JobView};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Inverse-model babbling: `samples` kept samples (moves without a detection do not count).
pub struct IkBabble {
    samples: usize,
    kept: usize,
    moves: usize,
    undetected: usize,
    /// Settled moves whose detection was ambiguous, and how many of those the neighbours resolved to
    /// the detector's other pose.
    ambiguous: usize,
    resolved_to_other: usize,
    rng: ChaCha8Rng,
    motion: Option<CpgMotion>,
    /// A move that has settled, waiting for an image taken after it did.
    looking: Option<(Settled, FrameRequest)>,
    started: bool,
    refused: usize,
    /// The newest sample kept, for the front ends.
    last: Option<IkSample>,
}

impl IkBabble {
    pub fn new(samples: usize, seed: u64) -> IkBabble {
        IkBabble {
            samples,
            kept: 0,
            moves: 0,
            undetected: 0,
            ambiguous: 0,
            resolved_to_other: 0,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x696b),
            motion: None,
            looking: None,
            started: false,
            refused: 0,
            last: None,
        }
    }
}

impl Job for IkBabble {
    fn name(&self) -> String {
        "babble ik".into()
    }
    fn moves_arm(&self) -> bool {
        true
    }
    fn needs_camera(&self) -> bool {
        true
    }
    fn progress(&self) -> (u64, u64) {
        (self.kept as u64, self.samples as u64)
    }
    fn snapshot(&self) -> JobView {
        JobView::IkBabble(IkBabbleView {
            ambiguous: self.ambiguous,
            kept: self.kept,
            last: self.last,
            moves: self.moves,
            refused: self.refused,
            resolved_to_other: self.resolved_to_other,
            undetected: self.undetected,
        })
    }
    fn cpg_state(&self) -> Option<crate::cpg::CpgState> {
        self.motion.as_ref().map(CpgMotion::cpg_state)
    }
    fn step(&mut self, ctx: &mut JobCtx<'_>) -> Result<JobStatus, EngineError> {
        if !self.started {
            self.started = true;
            start_warning(ctx);
        }
        let config = ctx.learned.config.clone();
        if let Some((settled, request)) = self.looking.take() {
            // Hold the settled arm while the camera looks (a live camera delivers within a frame or two).
            ctx.devices.arm.command(&settled.commanded)?;
            return self.look_at(ctx, &config, settled, request);
        }
        if self.motion.is_none() {
            if self.kept >= self.samples {
                return Ok(JobStatus::Done(JobSummary::IkBabble(IkBabbleSummary {
                    ambiguous: self.ambiguous,
                    ik_samples: ctx.learned.ik_data.len(),
                    kept: self.kept,
                    moves: self.moves,
                    refused: self.refused,
                    resolved_to_other: self.resolved_to_other,
                    undetected: self.undetected,
                })));
            }
            // Guard against a camera that never sees the hand: give up after many fruitless moves.
            if self.moves >= 20 * self.samples.max(10) {
                return Err(EngineError::Invalid(format!(
                    "babble ik: only {} of {} moves gave a sample ({} without a hand-cube detection, \
                     {} ambiguous, {} refused)",
                    self.kept, self.moves, self.undetected, self.ambiguous, self.refused
                )));
            }
            let state = ctx.devices.arm.read()?;
            let mut start = theta_init(&state, config.settle_tolerance);
            start[Joint::RWristYaw] = config.wrist_yaw;
            let mut alpha = [0.0; 4];
            for (i, j) in LEARNED_JOINTS.iter().enumerate() {
                let (lo, hi) = config.ranges[i];
                let target: f64 = self.rng.random_range(lo..hi);
                alpha[i] = ctx.learned.alpha_for(i, target - start[*j]);
            }
            self.motion = Some(CpgMotion::new(start, alpha, &config.cpg));
        }
        let Some(motion) = self.motion.as_mut() else {
            return Ok(JobStatus::Running);
        };
        let settled = match motion.step(&mut *ctx.devices.arm, &config) {
            Ok(Some(s)) => s,
            Ok(None) => return Ok(JobStatus::Running),
            Err(e @ DeviceError::Refused { .. }) => {
                self.motion = None;
                self.moves += 1;
                refused(ctx, &mut self.refused, &e);
                return Ok(JobStatus::Running);
            }
            Err(e) => return Err(e.into()),
        };
        self.motion = None;
        self.moves += 1;
        // The image must be taken from this control period on, the arm settled: an older one shows the
        // hand where it was before (a frozen camera, a stream's queued frames), which would pair these
        // joints with the wrong pose.
        let settled_by = ctx.now() - ctx.devices.arm.control_period();
        self.look_at(ctx, &config, settled, FrameRequest::after(settled_by))
    }
}

impl IkBabble {
    /// Ask the camera for an image of the settled move; until one comes (or while the camera is lost,
    /// which pauses the job), the move waits in `looking`, so no move is lost or taken twice.
    fn look_at(
        &mut self,
        ctx: &mut JobCtx<'_>,
        config: &LearningConfig,
        settled: Settled,
        mut request: FrameRequest,
    ) -> Result<JobStatus, EngineError> {
        match ctx.look(&mut request) {
            Ok(Some(obs)) => self.take_sample(ctx, config, &settled, &obs),
            Ok(None) => {
                self.looking = Some((settled, request));
                Ok(JobStatus::Running)
            }
            Err(e) => {
                self.looking = Some((settled, request));
                Err(e)
            }
        }
    }

    /// One settled move and the camera's image of it: a sample when the hand cube was seen.
    fn take_sample(
        &mut self,
        ctx: &mut JobCtx<'_>,
        config: &LearningConfig,
        settled: &Settled,
        obs: &crate::devices::CameraObservation,
    ) -> Result<JobStatus, EngineError> {
        let Some(cube) = obs.cube(HAND_CUBE_ID).filter(|c| c.pose.is_finite()) else {
            self.undetected += 1;
            return Ok(JobStatus::Running);
        };
        if !settled.settled {
            return Ok(JobStatus::Running);
        }
        let m = settled.measured;
        let joints = [
            m[Joint::RShoulderPitch],
            m[Joint::RShoulderRoll],
            m[Joint::RElbowYaw],
            m[Joint::RElbowRoll],
        ];
        let mut pose = cube.pose;
        if let Some(other) = cube.alternative.filter(|a| a.is_finite()) {
            self.ambiguous += 1;
            match config.ambiguous_samples {
                AmbiguousSamples::Drop => return Ok(JobStatus::Running),
                AmbiguousSamples::Keep => {}
                AmbiguousSamples::Resolve => {
                    if let Some(p) = resolve_by_neighbours(&ctx.learned.ik_data, &joints, [pose, other]) {
                        self.resolved_to_other += usize::from(p == other);
                        pose = p;
                    }
                }
            }
        }
        let s = IkSample { pose, joints };
        ctx.learned.add_ik_sample(s)?;
        self.kept += 1;
        self.last = Some(s);
        let time = ctx.now();
        ctx.emit(Event::BabbleSample {
            time,
            kind: SampleKind::Ik,
            index: ctx.learned.ik_data.len() as u64,
            sample: BabbleSampleData::Ik(s),
        });
        if self.kept.is_multiple_of(config.progress_every.max(1)) || self.kept == self.samples {
            progress_event(ctx, &self.name(), self.kept as u64, self.samples as u64);
        }
        Ok(JobStatus::Running)
    }
}

/// Samples a data set needs before its neighbours resolve an ambiguous view: with fewer, the nearest
/// samples in the 4-D joint box are so far away that their orientations say little.
pub const RESOLVE_MIN_SAMPLES: usize = 200;
/// Neighbours that vote.
const RESOLVE_NEIGHBOURS: usize = 8;

/// Of an ambiguous detection's two poses, the one whose orientation is nearer, summed over the
/// [`RESOLVE_NEIGHBOURS`] samples nearest in joint space, to those samples' orientations: nearby
/// configurations hold the hand in nearby orientations, while the mirror pose is tens of degrees off.
/// None while the data set is smaller than [`RESOLVE_MIN_SAMPLES`].
pub fn resolve_by_neighbours(data: &[IkSample], joints: &[f64; 4], poses: [Pose; 2]) -> Option<Pose> {
    if data.len() < RESOLVE_MIN_SAMPLES {
        return None;
    }
    let d2 = |s: &IkSample| -> f64 { s.joints.iter().zip(joints).map(|(a, b)| (a - b) * (a - b)).sum() };
    let mut nearest: Vec<(f64, &IkSample)> = data.iter().map(|s| (d2(s), s)).collect();
    // data.len() >= RESOLVE_MIN_SAMPLES > 0, so k >= 1.
    let k = RESOLVE_NEIGHBOURS.min(nearest.len());
    nearest.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
    let score = |p: &Pose| -> f64 { nearest[..k].iter().map(|(_, s)| p.angle_to(&s.pose)).sum() };
    let [pick, other] = poses;
    Some(if score(&other) < score(&pick) { other } else { pick })
}

#[cfg(test)]
mod tests {
    use super::RESOLVE_MIN_SAMPLES;
    use crate::command::{BabbleKind, Command};
    use crate::learned::AmbiguousSamples;
    use crate::pose::Pose;
    use crate::test_cameras::WrongBranchHand;
    use crate::test_support::{run_command, sim_engine_with};
    use softgrasp_sim::SimConfig;

    /// Frames the test camera passes through untouched: enough for the data set to pass
    /// `RESOLVE_MIN_SAMPLES` (about a fifth of the moves leave the hand unseen or unsettled).
    const CLEAN_FRAMES: usize = 2 * RESOLVE_MIN_SAMPLES;

    /// Babble IK samples through a camera that, after `CLEAN_FRAMES`, reports every other frame's hand
    /// cube on the wrong ambiguous branch; (samples' poses, (wrong, true) pairs, summary).
    fn babble_through_ambiguity(
        policy: AmbiguousSamples,
    ) -> (Vec<Pose>, Vec<(Pose, Pose)>, serde_json::Value) {
        let mut marked = None;
        let (mut engine, _) = sim_engine_with(&SimConfig::default(), 5, |ideal| {
            let camera = WrongBranchHand::new(ideal, CLEAN_FRAMES, 2);
            marked = Some(camera.marked.clone());
            Box::new(camera)
        });
        engine.learned_mut().config.ambiguous_samples = policy;
        let cmd = Command::Babble {
            kind: BabbleKind::Ik,
            samples: Some(CLEAN_FRAMES + 100),
            seed: Some(5),
        };
        let summary = run_command(&mut engine, cmd, &mut |_| {}).unwrap();
        let kept = engine.learned().ik_data.iter().map(|s| s.pose).collect();
        let marked = marked.expect("the camera was made").lock().unwrap().clone();
        (kept, marked, summary)
    }

    #[test]
    fn ik_babbling_resolves_ambiguous_views_by_the_samples_near_in_joint_space() {
        let (kept, marked, summary) = babble_through_ambiguity(AmbiguousSamples::Resolve);
        let ambiguous = summary["ambiguous"].as_u64().unwrap() as usize;
        assert!(ambiguous >= 40, "{summary}");
        let wrong = kept
            .iter()
            .filter(|p| marked.iter().any(|(w, _)| w == *p))
            .count();
        let righted = kept
            .iter()
            .filter(|p| marked.iter().any(|(_, t)| t == *p))
            .count();
        assert_eq!(wrong + righted, ambiguous, "{summary}");
        // Nearby configurations hold nearby orientations: nearly every wrong pick is put right.
        assert!(
            righted as f64 >= 0.95 * ambiguous as f64,
            "{righted} of {ambiguous} put right"
        );
        assert_eq!(summary["resolved_to_other"].as_u64().unwrap() as usize, righted);
    }

    #[test]
    fn ik_babbling_keeps_or_drops_ambiguous_views_when_told() {
        let (kept, marked, summary) = babble_through_ambiguity(AmbiguousSamples::Keep);
        assert!(summary["ambiguous"].as_u64().unwrap() > 0, "{summary}");
        assert!(
            kept.iter().all(|p| !marked.iter().any(|(_, t)| t == p)),
            "Keep took the alternative"
        );
        assert!(
            kept.iter().any(|p| marked.iter().any(|(w, _)| w == p)),
            "Keep kept none"
        );

        let (kept, marked, summary) = babble_through_ambiguity(AmbiguousSamples::Drop);
        assert!(summary["ambiguous"].as_u64().unwrap() > 0, "{summary}");
        assert!(
            kept.iter().all(|p| !marked.iter().any(|(w, t)| w == p || t == p)),
            "Drop kept an ambiguous view"
        );
        assert_eq!(kept.len(), CLEAN_FRAMES + 100);
    }
}
