//! Motor babbling (paper, sections II.B and III.A) and training, as engine jobs.
//!
//! * [`ModulationBabble`]: each action gives every learned joint its own random α and runs one CPG
//!   plateau from where the arm stands; once the arm has settled, each joint's measured Δθ is one
//!   sample (α, Δθ). α is redrawn until the target stays inside the babbling range, so the arm never
//!   leaves it; a joint that still ends near a published limit is dropped (the paper's rule).
//! * [`IkBabble`]: random configurations of the four learned joints inside the babbling ranges
//!   (RWristYaw fixed), each reached with one CPG plateau (α from the modulation nets once trained, from
//!   the CPG's own plateau curve before), then one camera reading: the hand cube's pose and the measured
//!   angles are one sample; no detection, no sample.
//! * [`TrainJob`]: one training epoch per step, a `training_epoch` event each.
//!
//! Every kept sample is appended to the attached data folder at once (see [`crate::dataset`]).

use crate::cpg::{CpgAction, CpgParams};
use crate::dataset::{IkSample, ModulationSample};
use crate::devices::{Arm, ArmState, DeviceError, HAND_CUBE_ID};
use crate::engine::{EngineError, FrameRequest, Job, JobCtx, JobStatus};
use crate::event::Event;
use crate::joints::{Joint, JointAngles, LEARNED_JOINTS, RIGHT_ARM};
use crate::learned::{
    AmbiguousSamples, CurvePoint, IkNetSummary, Learned, LearningConfig, ModulationNetSummary,
};
use crate::mlp::{ModelShape, TrainConfig, Trainer};
use crate::pose::Pose;
use crate::stats::joint_error;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Safety margin the arm's joint-limit decorator keeps (its default); commands are kept inside it so
/// the decorator never has to clamp a CPG target.
const COMMAND_MARGIN: f64 = 0.035;

/// Share of modulation-babbling moves (per joint) that go to the far end of the babbling range. A
/// quarter covered the range as well but made more moves collide, and the few hundred actions of a
/// quick session then trained worse nets (tests/camera_cli.rs's reach test failed with it); a tenth
/// keeps both (measured, docs/PERFORMANCE.md "Learning and reaching, round 3").
const FAR_MOVE_SHARE: f64 = 0.1;

/// Keep a command inside the published limits less the decorator's margin. Returns whether it clamped.
pub fn clamp_command(q: &mut JointAngles) -> bool {
    let mut clamped = false;
    for s in RIGHT_ARM {
        let v = q[s.joint];
        let c = v.clamp(s.min + COMMAND_MARGIN, s.max - COMMAND_MARGIN);
        if c != v {
            clamped = true;
            q[s.joint] = c;
        }
    }
    clamped
}

/// How a [`CpgMotion`] ended.
#[derive(Debug, Clone, Copy)]
pub struct Settled {
    /// Mean of the encoder readings taken once settled.
    pub measured: JointAngles,
    /// The final command (θ_init of the next action).
    pub commanded: JointAngles,
    /// False when the arm did not settle within the timeout (sample is suspect).
    pub settled: bool,
    /// Seconds from the action's start to the end of settling.
    pub seconds: f64,
}

/// One CPG plateau action on the four learned joints, streamed to the arm once per control period,
/// then held until the encoders settle on the final command.
pub struct CpgMotion {
    action: CpgAction,
    start: JointAngles,
    /// Once the CPG's targets are final: holding them until the arm settles.
    settling: Option<Settling>,
    elapsed: f64,
    clamped: bool,
}

/// A final command held until the encoders settle on it: every joint within `settle_tolerance` for
/// `settle_readings` readings in a row (averaged, as the encoders are noisy), or `settle_timeout` passed.
pub struct Settling {
    hold: JointAngles,
    since: f64,
    readings: Vec<JointAngles>,
}

impl Settling {
    /// Hold `hold` from clock `since` (seconds of the caller's own count).
    pub fn new(hold: JointAngles, since: f64) -> Settling {
        Settling {
            hold,
            since,
            readings: Vec::new(),
        }
    }

    /// One control period, `elapsed` on the caller's count: command the hold, read the arm; `Some` once
    /// it has settled (or the timeout passed).
    pub fn step(
        &mut self,
        arm: &mut dyn Arm,
        config: &LearningConfig,
        elapsed: f64,
    ) -> Result<Option<Settled>, DeviceError> {
        let fin = self.hold;
        arm.command(&fin)?;
        let state: ArmState = arm.read()?;
        let close = (0..5).all(|i| (state.measured.0[i] - fin.0[i]).abs() < config.settle_tolerance);
        if close {
            self.readings.push(state.measured);
        } else {
            self.readings.clear();
        }
        let timed_out = elapsed - self.since > config.settle_timeout;
        if self.readings.len() >= config.settle_readings || timed_out {
            let readings = if self.readings.is_empty() {
                vec![state.measured]
            } else {
                std::mem::take(&mut self.readings)
            };
            let mut mean = JointAngles::ZERO;
            for r in &readings {
                for i in 0..5 {
                    mean.0[i] += r.0[i] / readings.len() as f64;
                }
            }
            return Ok(Some(Settled {
                measured: mean,
                commanded: fin,
                settled: !timed_out,
                seconds: elapsed,
            }));
        }
        Ok(None)
    }
}

impl CpgMotion {
    /// `start` is θ_init for all five joints (RWristYaw is held at its value); `alpha` per learned joint.
    pub fn new(start: JointAngles, alpha: [f64; 4], params: &CpgParams) -> CpgMotion {
        let theta: Vec<f64> = LEARNED_JOINTS.iter().map(|j| start[*j]).collect();
        CpgMotion {
            action: CpgAction::new(&theta, &alpha, params),
            start,
            settling: None,
            elapsed: 0.0,
            clamped: false,
        }
    }

    /// True when some command had to be clamped to the safety margin.
    pub fn clamped(&self) -> bool {
        self.clamped
    }

    pub fn cpg_state(&self) -> crate::cpg::CpgState {
        self.action.state()
    }

    fn command_from(&self, targets: &[f64]) -> JointAngles {
        let mut q = self.start;
        for (j, t) in LEARNED_JOINTS.iter().zip(targets) {
            q[*j] = *t;
        }
        q
    }

    /// Advance one control period. `Some` once the arm has settled (or the timeout passed).
    pub fn step(
        &mut self,
        arm: &mut dyn Arm,
        config: &LearningConfig,
    ) -> Result<Option<Settled>, DeviceError> {
        let period = arm.control_period();
        self.elapsed += period;
        if let Some(settling) = self.settling.as_mut() {
            return settling.step(arm, config, self.elapsed);
        }
        let targets = self.action.advance(period).to_vec();
        let mut q = self.command_from(&targets);
        self.clamped |= clamp_command(&mut q);
        arm.command(&q)?;
        // The release phase that follows only returns the CPG to rest with the joint held, so the
        // motion is over for the arm once the targets are final.
        if self.action.motion_done() {
            self.settling = Some(Settling::new(q, self.elapsed));
        }
        Ok(None)
    }
}

/// θ_init for the next action: the last command when the arm sits on it (so encoder noise does not
/// enter the command), else the measured angles.
fn theta_init(state: &ArmState, tolerance: f64) -> JointAngles {
    let on_command = (0..5).all(|i| (state.measured.0[i] - state.commanded.0[i]).abs() < tolerance);
    if on_command {
        state.commanded
    } else {
        state.measured
    }
}

fn near_limit(q: &JointAngles, joint: Joint, guard: f64) -> bool {
    let s = joint.spec();
    q[joint] < s.min + guard || q[joint] > s.max - guard
}

/// Count a refused move; tell the operator about the first and then every hundredth.
fn refused(ctx: &mut JobCtx<'_>, count: &mut usize, e: &DeviceError) {
    *count += 1;
    if *count == 1 || *count % 100 == 0 {
        let time = ctx.now();
        ctx.emit(Event::Warning {
            time,
            message: format!("babbling: move {count} refused by the arm's safety, skipped: {e}"),
        });
    }
}

fn progress_event(ctx: &mut JobCtx<'_>, job: &str, done: u64, total: u64) {
    let time = ctx.now();
    ctx.emit(Event::JobProgress {
        time,
        job: job.to_string(),
        done,
        total,
    });
}

/// Modulation babbling: `actions` CPG actions, one (α, Δθ) sample per learned joint each.
pub struct ModulationBabble {
    actions: usize,
    done: usize,
    kept: usize,
    dropped: usize,
    rng: ChaCha8Rng,
    motion: Option<(CpgMotion, JointAngles, [f64; 4])>,
    before: Option<JointAngles>,
    started: bool,
    refused: usize,
}

impl ModulationBabble {
    pub fn new(actions: usize, seed: u64) -> ModulationBabble {
        ModulationBabble {
            actions,
            done: 0,
            kept: 0,
            dropped: 0,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x6d6f_6475),
            motion: None,
            before: None,
            started: false,
            refused: 0,
        }
    }

    fn summary(&self, learned: &Learned) -> serde_json::Value {
        serde_json::json!({
            "actions": self.done,
            "kept": self.kept,
            "dropped": self.dropped,
            "refused": self.refused,
            "modulation_samples": learned.modulation_data.len(),
        })
    }
}

fn start_warning(ctx: &mut JobCtx<'_>) {
    if ctx.learned.data_dir().is_none() {
        let time = ctx.now();
        ctx.emit(Event::Warning {
            time,
            message: "no data folder attached: samples are kept in memory only (`save DIR` or `load DIR` \
                      first to write each sample as it is taken)"
                .into(),
        });
    }
}

impl Job for ModulationBabble {
    fn name(&self) -> String {
        "babble modulation".into()
    }
    fn moves_arm(&self) -> bool {
        true
    }
    fn progress(&self) -> (u64, u64) {
        (self.done as u64, self.actions as u64)
    }
    fn snapshot(&self) -> serde_json::Value {
        serde_json::json!({"kept": self.kept, "dropped": self.dropped,
            "cpg": self.cpg_state()})
    }
    fn cpg_state(&self) -> Option<crate::cpg::CpgState> {
        self.motion.as_ref().map(|m| m.0.cpg_state())
    }
    fn step(&mut self, ctx: &mut JobCtx<'_>) -> Result<JobStatus, EngineError> {
        if !self.started {
            self.started = true;
            start_warning(ctx);
        }
        let config = ctx.learned.config.clone();
        if self.motion.is_none() {
            if self.done >= self.actions {
                return Ok(JobStatus::Done(self.summary(ctx.learned)));
            }
            let state = ctx.devices.arm.read()?;
            let mut start = theta_init(&state, config.settle_tolerance);
            start[Joint::RWristYaw] = config.wrist_yaw;
            let mut alpha = [0.0; 4];
            for (i, j) in LEARNED_JOINTS.iter().enumerate() {
                let (lo, hi) = config.ranges[i];
                let theta = start[*j];
                // Some moves go to the far end of the range (the last tenth of it): a reach may ask for a
                // move across the whole range, which uniform α from a random start almost never
                // babbles, and a net asked for a Δθ beyond its data extrapolates badly (measured: with
                // uniform α RShoulderPitch was babbled only up to +1.50 of its 1.8 rad span, and 2 of 100
                // eval moves were 0.02 rad off, 4x its mean error over the others). α for it from the
                // CPG's own settled curve, which is all the babbler knows before the nets exist.
                if (lo..=hi).contains(&theta) && self.rng.random_bool(FAR_MOVE_SHARE) {
                    let inset = self.rng.random_range(0.0..0.1) * (hi - lo);
                    let target = if theta - lo > hi - theta {
                        lo + inset
                    } else {
                        hi - inset
                    };
                    alpha[i] = crate::learned::invert_plateau(target - theta, i, &config.cpg);
                    continue;
                }
                // Random α, redrawn until the plateau's target stays inside the babbling range; α = 0
                // (no motion) always fits, so the last resort never leaves the range.
                alpha[i] = 0.0;
                for _ in 0..64 {
                    let a: f64 = self
                        .rng
                        .random_range(-crate::cpg::ALPHA_RANGE..crate::cpg::ALPHA_RANGE);
                    let target = theta + crate::cpg::plateau_delta_joint(a, i, &config.cpg);
                    let inside = (lo..=hi).contains(&target);
                    // Starting outside the range (the rest pose), any move towards it is fine.
                    let towards = !(lo..=hi).contains(&theta)
                        && (target - theta).signum() == (0.5 * (lo + hi) - theta).signum();
                    if inside || towards {
                        alpha[i] = a;
                        break;
                    }
                }
            }
            let before = self.before.unwrap_or(state.measured);
            self.motion = Some((CpgMotion::new(start, alpha, &config.cpg), before, alpha));
        }
        let Some((motion, before, alpha)) = self.motion.as_mut() else {
            return Ok(JobStatus::Running);
        };
        let settled = match motion.step(&mut *ctx.devices.arm, &config) {
            Ok(Some(s)) => s,
            Ok(None) => return Ok(JobStatus::Running),
            Err(e @ DeviceError::Refused { .. }) => {
                // The safety decorators refused this move (e.g. a self-collision): drop it and babble on
                // from where the arm is.
                self.motion = None;
                self.done += 1;
                self.dropped += 4;
                self.before = None;
                refused(ctx, &mut self.refused, &e);
                return Ok(JobStatus::Running);
            }
            Err(e) => return Err(e.into()),
        };
        let (before, alpha, clamped) = (*before, *alpha, motion.clamped());
        self.motion = None;
        self.done += 1;
        for (i, j) in LEARNED_JOINTS.iter().enumerate() {
            let keep = settled.settled
                && !clamped
                && !near_limit(&settled.measured, *j, config.limit_guard)
                && !near_limit(&before, *j, config.limit_guard);
            if !keep {
                self.dropped += 1;
                continue;
            }
            let s = ModulationSample {
                joint: *j,
                alpha: alpha[i],
                delta: settled.measured[*j] - before[*j],
                theta_init: before[*j],
            };
            ctx.learned.add_modulation_sample(s)?;
            self.kept += 1;
            let time = ctx.now();
            ctx.emit(Event::BabbleSample {
                time,
                kind: "modulation".into(),
                index: ctx.learned.modulation_data.len() as u64,
                sample: serde_json::to_value(s).unwrap_or_default(),
            });
        }
        self.before = Some(settled.measured);
        if self.done % config.progress_every.max(1) == 0 || self.done == self.actions {
            progress_event(ctx, &self.name(), self.done as u64, self.actions as u64);
        }
        Ok(JobStatus::Running)
    }
}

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
    fn snapshot(&self) -> serde_json::Value {
        serde_json::json!({
            "kept": self.kept, "moves": self.moves, "undetected": self.undetected,
            "ambiguous": self.ambiguous, "resolved_to_other": self.resolved_to_other,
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
                return Ok(JobStatus::Done(serde_json::json!({
                    "kept": self.kept, "moves": self.moves, "undetected": self.undetected,
                    "ambiguous": self.ambiguous, "resolved_to_other": self.resolved_to_other,
                    "refused": self.refused,
                    "ik_samples": ctx.learned.ik_data.len(),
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
        let time = ctx.now();
        ctx.emit(Event::BabbleSample {
            time,
            kind: "ik".into(),
            index: ctx.learned.ik_data.len() as u64,
            sample: serde_json::to_value(s).unwrap_or_default(),
        });
        if self.kept % config.progress_every.max(1) == 0 || self.kept == self.samples {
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

/// Training: one epoch per step for every net still training.
pub struct TrainJob {
    kind: crate::command::NetKind,
    /// One trainer (IK) or four times the restarts (modulation, chain order, joint-major).
    trainers: Vec<(String, Trainer, bool)>,
    samples: Vec<usize>,
}

fn train_config(base: &TrainConfig, epochs: Option<usize>) -> TrainConfig {
    let mut c = base.clone();
    if let Some(e) = epochs {
        c.max_epochs = e.max(1);
    }
    c
}

impl TrainJob {
    pub fn modulation(learned: &Learned, epochs: Option<usize>) -> Result<TrainJob, EngineError> {
        let mut trainers = Vec::new();
        let mut samples = Vec::new();
        for j in LEARNED_JOINTS {
            let data: Vec<&ModulationSample> =
                learned.modulation_data.iter().filter(|s| s.joint == j).collect();
            if data.len() < 10 {
                return Err(EngineError::NotReady(format!(
                    "train modulation: {j} has {} samples; babble modulation first (at least 10 per joint)",
                    data.len()
                )));
            }
            let inputs: Vec<[f64; 1]> = data.iter().map(|s| [s.delta]).collect();
            let targets: Vec<[f64; 1]> = data.iter().map(|s| [s.alpha]).collect();
            // Several restarts from other initial weights (the split stays the same, so their test
            // RMSEs compare); the best one is kept. A 1-25-1 net trains in milliseconds, and one
            // unlucky start can stall an optimiser at ten times the error of the others.
            let base = train_config(&learned.config.modulation_training, epochs);
            for r in 0..learned.config.modulation_restarts.max(1) {
                let mut config = base.clone();
                config.init_seed = Some(base.seed.wrapping_add(1 + r as u64));
                let t = Trainer::new(&ModelShape::modulation(), &inputs, &targets, config)
                    .map_err(|e| EngineError::Invalid(format!("train modulation {j}: {e}")))?;
                let name = match r {
                    0 => format!("modulation.{}", j.name()),
                    _ => format!("modulation.{}#{}", j.name(), r + 1),
                };
                trainers.push((name, t, false));
            }
            samples.push(data.len());
        }
        Ok(TrainJob {
            kind: crate::command::NetKind::Modulation,
            trainers,
            samples,
        })
    }

    pub fn ik(learned: &Learned, epochs: Option<usize>) -> Result<TrainJob, EngineError> {
        let n = learned.ik_data.len();
        if n < 50 {
            return Err(EngineError::NotReady(format!(
                "train ik: {n} samples; babble ik first (at least 50)"
            )));
        }
        let inputs: Vec<[f64; 6]> = learned.ik_data.iter().map(|s| s.pose.features()).collect();
        let targets: Vec<[f64; 4]> = learned.ik_data.iter().map(|s| s.joints).collect();
        let t = Trainer::new(
            &ModelShape::inverse_model(),
            &inputs,
            &targets,
            train_config(&learned.config.ik_training, epochs),
        )
        .map_err(|e| EngineError::Invalid(format!("train ik: {e}")))?;
        Ok(TrainJob {
            kind: crate::command::NetKind::Ik,
            trainers: vec![("ik".into(), t, false)],
            samples: vec![n],
        })
    }

    fn finish(&mut self, learned: &mut Learned) -> serde_json::Value {
        match self.kind {
            crate::command::NetKind::Modulation => {
                let mut summaries = Vec::new();
                let restarts = self.trainers.len() / self.samples.len().max(1);
                for (i, n) in self.samples.iter().enumerate() {
                    // The restart with the best test RMSE (the trainers are joint-major).
                    let Some((_, t, _)) = self.trainers[i * restarts..(i + 1) * restarts]
                        .iter()
                        .min_by(|a, b| a.1.best_test_rmse().total_cmp(&b.1.best_test_rmse()))
                    else {
                        continue;
                    };
                    let model = t.best_model();
                    let joint = LEARNED_JOINTS[i];
                    let data: Vec<&ModulationSample> = learned
                        .modulation_data
                        .iter()
                        .filter(|s| s.joint == joint)
                        .collect();
                    let (_, test_idx) = t.split_indices();
                    // Joint-space effect of the net's error: the Δθ the CPG makes with the net's α.
                    let delta_errors: Vec<f64> = test_idx
                        .iter()
                        .filter_map(|&k| data.get(k))
                        .map(|s| {
                            let a = model.predict(&[s.delta])[0].clamp(-1.0, 1.0);
                            crate::cpg::plateau_delta_joint(a, i, &learned.config.cpg) - s.delta
                        })
                        .collect();
                    let (lo, hi) = data.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), s| {
                        (l.min(s.delta), h.max(s.delta))
                    });
                    let curve = (0..=40)
                        .map(|k| {
                            let delta = lo + (hi - lo) * k as f64 / 40.0;
                            CurvePoint {
                                delta,
                                alpha: model.predict(&[delta])[0],
                            }
                        })
                        .collect();
                    summaries.push(ModulationNetSummary {
                        joint,
                        samples: *n,
                        epochs: t.epochs_done(),
                        test_rmse: t.best_test_rmse(),
                        delta_error: joint_error(joint, &delta_errors, 21),
                        curve,
                    });
                    learned.modulation_nets[i] = Some(model);
                }
                let out = serde_json::json!({
                    "net": "modulation",
                    "joints": summaries.iter().map(|s| serde_json::json!({
                        "joint": s.joint, "samples": s.samples, "epochs": s.epochs,
                        "test_rmse_alpha": s.test_rmse, "delta_mean_abs_rad": s.delta_error.mean_abs_rad,
                    })).collect::<Vec<_>>(),
                    "delta_mean_abs_rad": crate::stats::stats(
                        &summaries.iter().map(|s| s.delta_error.mean_abs_rad).collect::<Vec<_>>()).0,
                });
                learned.modulation_summaries = summaries;
                out
            }
            crate::command::NetKind::Ik => {
                let (_, t, _) = &self.trainers[0];
                let model = t.best_model();
                let errors = t.test_errors();
                let joints: Vec<_> = LEARNED_JOINTS
                    .iter()
                    .zip(&errors)
                    .map(|(j, e)| joint_error(*j, e, 21))
                    .collect();
                let last = t.last_report();
                let summary = IkNetSummary {
                    samples: self.samples[0],
                    epochs: t.epochs_done(),
                    train_rmse: last.map(|r| r.train_rmse).unwrap_or(f64::NAN),
                    test_rmse: t.best_test_rmse(),
                    joints,
                };
                let out = serde_json::json!({
                    "net": "ik", "samples": summary.samples, "epochs": summary.epochs,
                    "test_rmse": summary.test_rmse,
                    "joint_rmse": summary.joints.iter().map(|j| j.rmse_rad).collect::<Vec<_>>(),
                });
                learned.ik_summary = Some(summary);
                learned.set_ik_model(model);
                out
            }
        }
    }
}

impl Job for TrainJob {
    fn name(&self) -> String {
        match self.kind {
            crate::command::NetKind::Modulation => "train modulation".into(),
            crate::command::NetKind::Ik => "train ik".into(),
        }
    }
    fn moves_arm(&self) -> bool {
        false
    }
    fn progress(&self) -> (u64, u64) {
        let done = self.trainers.iter().map(|(_, t, _)| t.epochs_done() as u64).sum();
        let total = self
            .trainers
            .iter()
            .map(|(_, t, _)| t.config().max_epochs as u64)
            .sum();
        (done, total)
    }
    fn snapshot(&self) -> serde_json::Value {
        serde_json::json!(self
            .trainers
            .iter()
            .map(|(n, t, _)| serde_json::json!({"net": n, "epoch": t.epochs_done(),
                "best_test_rmse": t.best_test_rmse(), "last": t.last_report()}))
            .collect::<Vec<_>>())
    }
    fn step(&mut self, ctx: &mut JobCtx<'_>) -> Result<JobStatus, EngineError> {
        let mut all_done = true;
        for (name, t, finished) in self.trainers.iter_mut() {
            if *finished {
                continue;
            }
            if t.is_done() {
                *finished = true;
                continue;
            }
            let r = t.epoch();
            all_done = false;
            let time = ctx.now();
            ctx.emit(Event::TrainingEpoch {
                time,
                net: name.clone(),
                epoch: r.epoch,
                train_rmse: r.train_rmse,
                test_rmse: r.test_rmse,
            });
        }
        if all_done {
            return Ok(JobStatus::Done(self.finish(ctx.learned)));
        }
        Ok(JobStatus::Running)
    }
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
