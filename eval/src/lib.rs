//! The paper's experiments on the embedded simulator, with its figures beside ours: reaching (Sec. V.A),
//! the line and square trajectories (V.B, Figs. 6-7), the modulation error (II.B), the grasp and the
//! tactile servo ([`grasp`]: V.C-D, Fig. 8).
//!
//! The learner is the engine, which sees only the arm's encoders and the camera; the evaluator alone
//! holds the simulator's ground truth (`SimHandle`, the body's kinematics), to draw reachable targets and
//! to measure where the hand really went. That is why this is a crate of its own: the engine does not
//! depend on the simulator or the kinematics, so no learner can reach them.

pub mod camera;
pub mod grasp;

pub use softgrasp_engine::stats::{histogram, joint_error, stats, Histogram, JointError};

use serde::{Deserialize, Serialize};
use softgrasp_hal::joints::{Joint, LEARNED_JOINTS};
use softgrasp_hal::pose::Pose;

/// Paper, section V.A: 30 reaching trials in simulation.
pub const PAPER_REACH_MEAN_CM: f64 = 0.43;
pub const PAPER_REACH_MAX_CM: f64 = 2.13;
/// Paper, section V.B: end-point error of the 15 cm line, per axis Y / X / Z (cm).
pub const PAPER_LINE_A_CM: [f64; 3] = [2.0, 2.5, 5.5];
pub const PAPER_LINE_B_CM: [f64; 3] = [0.3, 0.1, 1.5];
/// Paper, section II.B: average modulation error.
pub const PAPER_MODULATION_RAD: f64 = 0.0003;

/// One reaching trial. Positions in the camera frame; errors from the simulator's true poses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReachTrial {
    pub trial: usize,
    pub target: Pose,
    /// True pose of the hand cube after the reach.
    pub reached: Pose,
    /// Distance between the hand-cube and target centres, cm.
    pub error_cm: f64,
    /// Angle between the two orientations, degrees.
    pub orientation_error_deg: f64,
    /// What the learner itself saw (camera) as its remaining error, cm; None without a detection.
    pub observed_error_cm: Option<f64>,
    /// Distance of the target to the nearest training sample in the IK net's normalised input space.
    pub nearest_sample: f64,
    /// Closed-loop corrections made after the first move.
    pub refinements: usize,
    /// Set when the arm's safety refused the move (the error is then measured where the arm stopped).
    pub refused: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReachSummary {
    pub trials: usize,
    pub mean_cm: f64,
    pub median_cm: f64,
    pub max_cm: f64,
    pub min_cm: f64,
    pub paper_mean_cm: f64,
    pub paper_max_cm: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReachReport {
    pub refine: bool,
    pub seed: u64,
    pub summary: ReachSummary,
    pub trials: Vec<ReachTrial>,
}

pub fn reach_report(refine: bool, seed: u64, trials: Vec<ReachTrial>) -> ReachReport {
    let errors: Vec<f64> = trials.iter().map(|t| t.error_cm).collect();
    let (mean_cm, median_cm, max_cm, min_cm) = stats(&errors);
    ReachReport {
        refine,
        seed,
        summary: ReachSummary {
            trials: trials.len(),
            mean_cm,
            median_cm,
            max_cm,
            min_cm,
            paper_mean_cm: PAPER_REACH_MEAN_CM,
            paper_max_cm: PAPER_REACH_MAX_CM,
        },
        trials,
    }
}

/// One point of a trajectory, in the torso frame (x forward, y left, z up) where the paper states its
/// axes; metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryPoint {
    pub step: usize,
    pub desired: [f64; 3],
    pub reached: [f64; 3],
    /// |reached - desired| per axis, cm, in the paper's order Y, X, Z.
    pub error_yxz_cm: [f64; 3],
    /// Distance of the way-point's goal to the nearest IK training sample (normalised input space).
    #[serde(default)]
    pub nearest_sample: f64,
    /// The goal lay outside the trained workspace (reached anyway, with a warning: a trajectory is
    /// judged over all its points, and run A's fixed orientation is not one a 4-joint arm can keep).
    #[serde(default)]
    pub outside_workspace: bool,
    /// Why the safety decorators refused the move to this point, if they did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refused: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryRun {
    /// `A` keeps the start orientation as the target; `B` updates it to the observed one after each step.
    pub variant: String,
    pub points: Vec<TrajectoryPoint>,
    /// End-point error per axis Y, X, Z (cm).
    pub end_error_yxz_cm: [f64; 3],
    /// Mean over all points of the 3-D distance, cm.
    pub mean_error_cm: f64,
    /// The paper's end-point figure for this variant, when it gives one.
    pub paper_end_error_yxz_cm: Option<[f64; 3]>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryReport {
    pub shape: String,
    pub seed: u64,
    pub start_joints_deg: [f64; 5],
    pub runs: Vec<TrajectoryRun>,
}

fn yxz_abs_cm(desired: &[f64; 3], reached: &[f64; 3]) -> [f64; 3] {
    let d = |i: usize| (reached[i] - desired[i]).abs() * 100.0;
    [d(1), d(0), d(2)]
}

pub fn trajectory_point(step: usize, desired: [f64; 3], reached: [f64; 3]) -> TrajectoryPoint {
    TrajectoryPoint {
        step,
        desired,
        reached,
        error_yxz_cm: yxz_abs_cm(&desired, &reached),
        nearest_sample: f64::NAN,
        outside_workspace: false,
        refused: None,
    }
}

pub fn trajectory_run(variant: &str, points: Vec<TrajectoryPoint>, paper: Option<[f64; 3]>) -> TrajectoryRun {
    let end = points.last().map(|p| p.error_yxz_cm).unwrap_or([0.0; 3]);
    let dists: Vec<f64> = points
        .iter()
        .map(|p| {
            (0..3)
                .map(|i| (p.reached[i] - p.desired[i]).powi(2))
                .sum::<f64>()
                .sqrt()
                * 100.0
        })
        .collect();
    TrajectoryRun {
        variant: variant.to_string(),
        end_error_yxz_cm: end,
        mean_error_cm: stats(&dists).0,
        points,
        paper_end_error_yxz_cm: paper,
    }
}

/// The way-points of the paper's trajectories, as offsets from the start position in the torso frame
/// (metres). The start itself is not included: step k is the k-th move.
pub fn line_offsets() -> Vec<[f64; 3]> {
    // 15 cm along -Y in 1 cm steps.
    (1..=15).map(|k| [0.0, -0.01 * k as f64, 0.0]).collect()
}

/// 4 cm x 4 cm in the X-Y plane, 1 cm a step, turning every 4 steps: left, forward, right, backward.
pub fn square_offsets() -> Vec<[f64; 3]> {
    let dirs = [
        [0.0, 0.01, 0.0],
        [0.01, 0.0, 0.0],
        [0.0, -0.01, 0.0],
        [-0.01, 0.0, 0.0],
    ];
    let mut p = [0.0; 3];
    let mut out = Vec::with_capacity(16);
    for d in dirs {
        for _ in 0..4 {
            for i in 0..3 {
                p[i] += d[i];
            }
            out.push(p);
        }
    }
    out
}

/// `softgrasp eval modulation`: how far a commanded Δθ lands from the wanted one, per joint, and the IK
/// net's error per joint on its test split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModulationReport {
    pub seed: u64,
    /// Wanted Δθ vs measured Δθ after one CPG action with α from the modulation net.
    pub modulation: Vec<JointError>,
    pub modulation_mean_abs_rad: f64,
    pub paper_modulation_rad: f64,
    /// θ_desired from the IK net vs the recorded angles, on the IK test split.
    pub ik: Vec<JointError>,
}

pub fn modulation_report(
    seed: u64,
    modulation_errors: &[Vec<f64>; 4],
    ik_errors: Option<&[Vec<f64>; 4]>,
    bins: usize,
) -> ModulationReport {
    let modulation: Vec<JointError> = LEARNED_JOINTS
        .iter()
        .zip(modulation_errors)
        .map(|(j, e)| joint_error(*j, e, bins))
        .collect();
    let mean = stats(&modulation.iter().map(|m| m.mean_abs_rad).collect::<Vec<_>>()).0;
    let ik = match ik_errors {
        Some(errs) => LEARNED_JOINTS
            .iter()
            .zip(errs)
            .map(|(j, e)| joint_error(*j, e, bins))
            .collect(),
        None => Vec::new(),
    };
    ModulationReport {
        seed,
        modulation,
        modulation_mean_abs_rad: mean,
        paper_modulation_rad: PAPER_MODULATION_RAD,
        ik,
    }
}

// ---------------------------------------------------------------------------------------------------
// Runs on the simulator. The learner (the engine's jobs) sees only the arm's encoders and the camera;
// the evaluator uses the simulator's ground truth (SimHandle) to pick reachable targets and to measure.
// ---------------------------------------------------------------------------------------------------

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use softgrasp_engine::command::{BabbleKind, Command, NetKind, ReachTarget};
use softgrasp_engine::engine::{Engine, EngineError};
use softgrasp_engine::event::Event;
use softgrasp_engine::learned::Learned;
use softgrasp_engine::summary::{FailureKind, JobSummary, ReachSummary as ReachJobSummary};
use softgrasp_hal::clock::{Clock, SimClock};
use softgrasp_hal::devices::Devices;
use softgrasp_hal::joints::JointAngles;
use softgrasp_safety::{safe_arm, EStop, SafetyConfig};
use softgrasp_sim::{SimConfig, SimHandle, Simulator};
use std::sync::Arc;

/// Longest clock time one evaluation command may take (simulated seconds).
const MAX_COMMAND_SECONDS: f64 = 24.0 * 3600.0;

/// An engine on a fresh simulated world (simulated clock, safety decorators as always) and the world's
/// ground truth.
pub fn sim_engine(config: &SimConfig, seed: u64) -> (Engine, SimHandle) {
    sim_engine_with_camera(config, seed, None)
}

/// Makes the camera of an evaluation's simulated world from its ground truth and the world's seed, in
/// place of the simulator's ideal one: e.g. the world rendered as images and detected with OpenCV
/// (`--camera sim-render`, drivers/camera). A camera that cannot be built fails its observations.
#[derive(Clone)]
pub struct CameraFactory {
    pub make: Arc<dyn Fn(SimHandle, u64) -> Box<dyn softgrasp_hal::TargetCamera> + Send + Sync>,
    /// A live camera (a stream of the world) delivers in wall time and stamps its frames on its own
    /// clock: the worlds then run on that clock (the wall clock, or one sped up), all of them, so that
    /// the stamps and the worlds' times agree, instead of as fast as they can.
    pub clock: Option<Arc<dyn Clock>>,
}

impl CameraFactory {
    /// A camera that answers when asked (rendered images): the worlds keep simulated time.
    pub fn on_demand(
        make: impl Fn(SimHandle, u64) -> Box<dyn softgrasp_hal::TargetCamera> + Send + Sync + 'static,
    ) -> CameraFactory {
        CameraFactory {
            make: Arc::new(make),
            clock: None,
        }
    }
}

impl std::fmt::Debug for CameraFactory {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("CameraFactory")
    }
}

/// [`sim_engine`] with the camera `camera` makes (None: the simulator's ideal camera).
pub fn sim_engine_with_camera(
    config: &SimConfig,
    seed: u64,
    camera: Option<&CameraFactory>,
) -> (Engine, SimHandle) {
    let clock: Arc<dyn Clock> = match camera.and_then(|c| c.clock.clone()) {
        Some(shared) => shared,
        None => Arc::new(SimClock::new()),
    };
    sim_engine_on(config, seed, clock, |handle, ideal| match camera {
        Some(factory) => (factory.make)(handle, seed),
        None => ideal,
    })
}

/// [`sim_engine`] whose camera is what `camera` makes of the world's handle and the simulator's ideal
/// camera (which it may wrap, e.g. to test how the engine copes with a detector's faults).
pub fn sim_engine_with(
    config: &SimConfig,
    seed: u64,
    camera: impl FnOnce(SimHandle, Box<dyn softgrasp_hal::TargetCamera>) -> Box<dyn softgrasp_hal::TargetCamera>,
) -> (Engine, SimHandle) {
    sim_engine_on(config, seed, Arc::new(SimClock::new()), camera)
}

/// [`sim_engine_with`] on `clock`.
fn sim_engine_on(
    config: &SimConfig,
    seed: u64,
    clock: Arc<dyn Clock>,
    camera: impl FnOnce(SimHandle, Box<dyn softgrasp_hal::TargetCamera>) -> Box<dyn softgrasp_hal::TargetCamera>,
) -> (Engine, SimHandle) {
    let estop = EStop::new();
    let sim = Simulator::new(config.clone(), seed, clock.clone());
    let parts = sim.parts();
    let devices = Devices {
        arm: safe_arm(parts.arm, &SafetyConfig::default(), estop.clone()),
        camera: camera(sim.handle(), parts.camera),
        tactile: parts.tactile,
        gripper: parts.gripper,
    };
    (
        Engine::new(clock, devices, estop, Some(parts.scene)),
        sim.handle(),
    )
}

/// Submit a command, run until idle, hand the events to `sink`; the finished job's summary.
pub fn run_command(
    engine: &mut Engine,
    cmd: Command,
    sink: &mut dyn FnMut(&Event),
) -> Result<Option<JobSummary>, EngineError> {
    let r = engine
        .submit(cmd)
        .and_then(|_| engine.run_until_idle(MAX_COMMAND_SECONDS));
    for e in engine.drain_events() {
        sink(&e);
    }
    r?;
    Ok(engine.state().last)
}

/// How many samples to babble when an evaluation trains its own models.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrainPlan {
    pub modulation_actions: usize,
    pub ik_samples: usize,
    pub seed: u64,
}

/// Babble and train both kinds of network on `engine`, as an operator would: `babble modulation`,
/// `train modulation`, `babble ik`, `train ik`.
pub fn babble_and_train(
    engine: &mut Engine,
    plan: &TrainPlan,
    sink: &mut dyn FnMut(&Event),
) -> Result<(), EngineError> {
    for cmd in [
        Command::Babble {
            kind: BabbleKind::Modulation,
            samples: Some(plan.modulation_actions),
            seed: Some(plan.seed),
        },
        Command::Train {
            net: NetKind::Modulation,
            epochs: None,
        },
        Command::Babble {
            kind: BabbleKind::Ik,
            samples: Some(plan.ik_samples),
            seed: Some(plan.seed),
        },
        Command::Train {
            net: NetKind::Ik,
            epochs: None,
        },
    ] {
        run_command(engine, cmd, sink)?;
    }
    Ok(())
}

/// How far (metres) an `eval reach` target's arm must be from the self-collision body model. A target
/// closer than the open-loop goal's largest error (1 cm) is one the safety may rightly refuse to reach:
/// the IK answer for it can land inside the model (seed 3's trial 9, 0.8 mm out, stopped short at
/// 0.89 cm), so it is not a "reachable" target in the paper's sense.
pub const TARGET_CLEARANCE: f64 = 0.01;

/// A random configuration inside the babbling ranges, `inset` (fraction of each range) from the edges,
/// with the arm at least `clearance` metres from the self-collision body model; RWristYaw at its fixed
/// value. Gives up after 1000 draws and keeps the last.
pub fn random_joints(learned: &Learned, rng: &mut ChaCha8Rng, inset: f64, clearance: f64) -> JointAngles {
    let mut q = JointAngles::ZERO;
    q[Joint::RWristYaw] = learned.config.wrist_yaw;
    // Only configurations the arm's self-collision check accepts (the body's boxes cut into the
    // babbling ranges near the torso and thighs).
    for _ in 0..1000 {
        for (j, (lo, hi)) in LEARNED_JOINTS.iter().zip(learned.config.ranges) {
            let m = inset * (hi - lo);
            q[*j] = rng.random_range((lo + m)..(hi - m));
        }
        if softgrasp_body::collision::clearance(&q).0 >= clearance {
            break;
        }
    }
    q
}

/// The first of up to 101 configurations from `draw` at which the camera sees the hand cube (the last
/// drawn when none is seen): evaluations pose the arm only where the camera can follow it, as in the
/// paper's setup.
pub fn draw_visible(handle: &SimHandle, mut draw: impl FnMut() -> JointAngles) -> JointAngles {
    let mut q = draw();
    for _ in 0..100 {
        if handle.hand_cube_visible_at(&q) {
            break;
        }
        q = draw();
    }
    q
}

/// The middle of the babbling ranges.
pub fn workspace_centre(learned: &Learned) -> JointAngles {
    let mut q = JointAngles::ZERO;
    q[Joint::RWristYaw] = learned.config.wrist_yaw;
    for (j, (lo, hi)) in LEARNED_JOINTS.iter().zip(learned.config.ranges) {
        q[*j] = 0.5 * (lo + hi);
    }
    q
}

/// Ground truth: the hand cube's pose in the camera frame with the arm at `q` (no motion).
pub fn hand_cube_at(handle: &SimHandle, q: &JointAngles) -> Pose {
    let config = handle.config();
    let poses = softgrasp_body::kinematics::forward_with(q, &config.hand_mount());
    Pose::from_isometry(&(handle.torso_from_camera().inverse() * poses.hand_cube))
}

fn hand_cube_in_torso(handle: &SimHandle) -> [f64; 3] {
    let t = handle.arm_poses().hand_cube.translation.vector;
    [t.x, t.y, t.z]
}

fn reach_observed(summary: Option<&ReachJobSummary>) -> Option<(Pose, f64)> {
    let s = summary?;
    Some((s.observed?, s.error_cm?))
}

/// One evaluation reach to `target`: its summary (None when it failed) and, when the safety decorators
/// refused a move (self-collision on the way), why. Such a reach is a failed trial or point, measured
/// where the arm stopped: it stopped short after its detour (a summary naming `stopped_short`) or
/// failed with the refusal. Any other error ends the evaluation.
fn reach_measured(
    engine: &mut Engine,
    target: Pose,
    refine: bool,
    sink: &mut dyn FnMut(&Event),
) -> Result<(Option<ReachJobSummary>, Option<String>), EngineError> {
    let cmd = Command::Reach {
        target: ReachTarget::Pose(target),
        refine,
    };
    match run_command(engine, cmd, sink) {
        Ok(s) => {
            let s = s.and_then(|s| s.as_reach().cloned());
            let stopped = s.as_ref().and_then(|s| s.stopped_short.clone());
            Ok((s, stopped))
        }
        Err(EngineError::JobFailed {
            reason,
            kind: FailureKind::Refused,
            ..
        }) => Ok((None, Some(reason))),
        Err(e) => Err(e),
    }
}

/// What `eval reach` does.
#[derive(Debug, Clone, PartialEq)]
pub struct ReachSpec {
    /// Random targets to reach (ignored when `targets` is given).
    pub trials: usize,
    pub seed: u64,
    /// Given targets (camera frame) instead of random ones.
    pub targets: Option<Vec<Pose>>,
    pub refine: bool,
}

/// `eval reach`: `trials` reaches, each to a random reachable pose (the hand cube's true pose at random
/// joints inside the workspace, 5 % in from its edges, [`TARGET_CLEARANCE`] from the body model, where
/// the camera sees it) or to the given targets; the arm starts at the
/// workspace centre and goes from target to target.
pub fn eval_reach(
    engine: &mut Engine,
    handle: &SimHandle,
    spec: &ReachSpec,
    sink: &mut dyn FnMut(&Event),
    progress: &mut dyn FnMut(&ReachTrial),
) -> Result<ReachReport, EngineError> {
    let (trials, seed, refine) = (spec.trials, spec.seed, spec.refine);
    let targets = spec.targets.as_deref();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7265_6163);
    let centre = workspace_centre(engine.learned());
    run_command(
        engine,
        Command::Move {
            joints: centre,
            speed: Some(0.3),
        },
        sink,
    )?;
    let n = targets.map_or(trials, |t| t.len());
    let mut out = Vec::with_capacity(n);
    for trial in 0..n {
        let target = match targets {
            Some(t) => t[trial],
            None => {
                // A target the camera can see: the paper's targets are cubes in the camera's view, and
                // a hand cube the camera cannot see at the goal leaves nothing to refine on.
                let q = draw_visible(handle, || {
                    random_joints(engine.learned(), &mut rng, 0.05, TARGET_CLEARANCE)
                });
                hand_cube_at(handle, &q)
            }
        };
        let (summary, refused) = reach_measured(engine, target, refine, sink)?;
        let reached = handle.hand_cube_in_camera();
        let t = ReachTrial {
            trial,
            target,
            reached,
            error_cm: reached.distance_to(&target) * 100.0,
            orientation_error_deg: reached.angle_to(&target).to_degrees(),
            observed_error_cm: reach_observed(summary.as_ref()).map(|(_, e)| e),
            nearest_sample: summary
                .as_ref()
                .and_then(|s| s.nearest_sample)
                .unwrap_or(f64::NAN),
            refinements: summary.as_ref().map_or(0, |s| s.iterations.saturating_sub(1)),
            refused,
        };
        progress(&t);
        out.push(t);
    }
    Ok(reach_report(refine, seed, out))
}

/// Which trajectory of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    /// 15 cm along -Y, 1 cm steps (Fig. 6); start SP 15°, SR 0°, EY 0°, ER 45°, WY 0°.
    Line,
    /// 4 cm × 4 cm square in the X-Y plane, 16 points (Fig. 7); start SP 45°, SR 0°, EY 100°, ER 45°.
    Square,
}

impl Shape {
    pub fn start_deg(self) -> [f64; 5] {
        match self {
            Shape::Line => [15.0, 0.0, 0.0, 45.0, 0.0],
            Shape::Square => [45.0, 0.0, 100.0, 45.0, 0.0],
        }
    }
    pub fn offsets(self) -> Vec<[f64; 3]> {
        match self {
            Shape::Line => line_offsets(),
            Shape::Square => square_offsets(),
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Shape::Line => "line",
            Shape::Square => "square",
        }
    }
}

/// One run of a trajectory: `update_orientation` false is the paper's A (start orientation kept), true
/// its B (the goal takes the hand's orientation as the camera saw it after each step).
pub fn trajectory_run_on(
    engine: &mut Engine,
    handle: &SimHandle,
    shape: Shape,
    update_orientation: bool,
    refine: bool,
    sink: &mut dyn FnMut(&Event),
) -> Result<TrajectoryRun, EngineError> {
    let start = JointAngles(shape.start_deg().map(f64::to_radians));
    run_command(
        engine,
        Command::Move {
            joints: start,
            speed: Some(0.3),
        },
        sink,
    )?;
    let start_torso = hand_cube_in_torso(handle);
    // The evaluator states the path in the torso frame (the paper's axes) and hands the learner each
    // way-point in the camera frame, the only frame it knows.
    let mut orientation = handle.hand_cube_in_camera().rotvec;
    let mut last_seen: Option<Pose> = None;
    let mut points = Vec::new();
    // Way-points off the trained workspace are reached with a warning and marked in the report
    // (restored afterwards, whatever happens).
    let policy = engine.learned().config.out_of_workspace;
    engine.learned_mut().config.out_of_workspace = softgrasp_engine::learned::OutOfWorkspace::Warn;
    let result = (|| -> Result<(), EngineError> {
        for (k, off) in shape.offsets().iter().enumerate() {
            let desired = [
                start_torso[0] + off[0],
                start_torso[1] + off[1],
                start_torso[2] + off[2],
            ];
            let position = handle.torso_to_camera(desired);
            // Run B: the orientation the arm can hold at the next way-point, from the camera's last view
            // of the hand and the babbling data (reach::consistent_goal); A keeps the start orientation.
            let target = match (update_orientation, last_seen) {
                (true, Some(seen)) => {
                    softgrasp_engine::reach::consistent_goal(engine.learned(), &seen, position)
                        .unwrap_or(Pose::new(position, orientation))
                }
                _ => Pose::new(position, orientation),
            };
            let (summary, refused) = reach_measured(engine, target, refine, sink)?;
            if update_orientation {
                if let Some((observed, _)) = reach_observed(summary.as_ref()) {
                    orientation = observed.rotvec;
                    last_seen = Some(observed);
                }
            }
            let mut point = trajectory_point(k + 1, desired, hand_cube_in_torso(handle));
            point.refused = refused;
            point.nearest_sample = summary
                .as_ref()
                .and_then(|s| s.nearest_sample)
                .unwrap_or(f64::NAN);
            point.outside_workspace = summary.as_ref().is_some_and(|s| s.outside_workspace);
            points.push(point);
        }
        Ok(())
    })();
    engine.learned_mut().config.out_of_workspace = policy;
    result?;
    let (variant, paper) = match (shape, update_orientation) {
        (Shape::Line, false) => ("A", Some(PAPER_LINE_A_CM)),
        (Shape::Line, true) => ("B", Some(PAPER_LINE_B_CM)),
        (Shape::Square, false) => ("A", None),
        (Shape::Square, true) => ("B", None),
    };
    Ok(trajectory_run(variant, points, paper))
}

/// `eval modulation`: `actions` CPG actions from the workspace centre to random configurations, each
/// joint's α from its modulation net for the wanted Δθ; the error is the true Δθ (simulator) minus the
/// wanted one. Also the IK net's per-joint errors on its test split, when it was trained in this run.
pub fn eval_modulation(
    engine: &mut Engine,
    handle: &SimHandle,
    actions: usize,
    seed: u64,
    sink: &mut dyn FnMut(&Event),
) -> Result<ModulationReport, EngineError> {
    use softgrasp_engine::motion::CpgMotion;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6d6f_6465);
    let centre = workspace_centre(engine.learned());
    run_command(
        engine,
        Command::Move {
            joints: centre,
            speed: Some(0.3),
        },
        sink,
    )?;
    let clock = engine.clock().clone();
    let mut errors: [Vec<f64>; 4] = Default::default();
    for _ in 0..actions {
        let goal = random_joints(engine.learned(), &mut rng, 0.0, 0.0);
        let state = engine.devices_mut().arm.read()?;
        let start = state.commanded;
        let mut alpha = [0.0; 4];
        let mut wanted = [0.0; 4];
        for (i, j) in LEARNED_JOINTS.iter().enumerate() {
            wanted[i] = goal[*j] - start[*j];
            alpha[i] = engine.learned().alpha_for(i, wanted[i]);
        }
        let config = engine.learned().config.clone();
        let mut motion = CpgMotion::new(start, alpha, &config.cpg);
        // Drive the motion directly at the control period on the simulated clock.
        let settled = loop {
            let period = engine.devices_mut().arm.control_period();
            clock.sleep_until(clock.now() + period);
            match motion.step(&mut *engine.devices_mut().arm, &config) {
                Ok(Some(s)) => break Some(s),
                Ok(None) => {}
                // The self-collision check refused the path: not a modulation error, skip the action.
                Err(softgrasp_hal::devices::DeviceError::Refused { .. }) => break None,
                Err(e) => return Err(e.into()),
            }
        };
        let Some(settled) = settled else {
            continue;
        };
        // Hold a little longer so the servo's last fraction of a milliradian is gone before measuring.
        for _ in 0..20 {
            let period = engine.devices_mut().arm.control_period();
            clock.sleep_until(clock.now() + period);
            engine.devices_mut().arm.command(&settled.commanded)?;
        }
        let after = handle.joints();
        for (i, j) in LEARNED_JOINTS.iter().enumerate() {
            // Relative to the command the action started from (the arm had settled on it).
            errors[i].push((after[*j] - start[*j]) - wanted[i]);
        }
    }
    let mut report = modulation_report(seed, &errors, None, 21);
    if let Some(s) = engine.learned().ik_summary.as_ref() {
        report.ik = s.joints.clone();
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_of_a_small_list() {
        assert_eq!(stats(&[3.0, 1.0, 2.0]), (2.0, 2.0, 3.0, 1.0));
        assert_eq!(stats(&[4.0, 1.0, 2.0, 3.0]).1, 2.5);
        assert_eq!(stats(&[]), (0.0, 0.0, 0.0, 0.0));
    }

    #[test]
    fn square_closes_and_line_ends_15_cm_along_minus_y() {
        let sq = square_offsets();
        assert_eq!(sq.len(), 16);
        assert!(sq[15].iter().all(|v| v.abs() < 1e-12));
        assert!((sq[3][1] - 0.04).abs() < 1e-12 && (sq[7][0] - 0.04).abs() < 1e-12);
        let line = line_offsets();
        assert_eq!(line.len(), 15);
        assert!((line[14][1] + 0.15).abs() < 1e-12);
    }

    #[test]
    fn histogram_counts_everything() {
        let h = histogram(&[-2.0, -0.5, 0.0, 0.49, 0.5, 3.0], -1.0, 1.0, 4);
        assert_eq!(h.counts, vec![0, 1, 2, 1]);
        assert_eq!((h.below, h.above), (1, 1));
    }

    #[test]
    fn reach_targets_keep_their_clearance_from_the_body_model() {
        let learned = Learned::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let near = |rng: &mut ChaCha8Rng, clearance| {
            (0..2000)
                .map(|_| {
                    softgrasp_body::collision::clearance(&random_joints(&learned, rng, 0.05, clearance)).0
                })
                .filter(|&c| c < TARGET_CLEARANCE)
                .count()
        };
        // The workspace does reach within a centimetre of the body (so the filter has work to do)...
        assert!(near(&mut rng, 0.0) > 20);
        // ...and the targets eval reach draws never do.
        assert_eq!(near(&mut rng, TARGET_CLEARANCE), 0);
    }

    #[test]
    fn trajectory_errors_are_per_axis_in_y_x_z_order() {
        let p = trajectory_point(1, [0.0, 0.0, 0.0], [0.01, -0.02, 0.03]);
        assert!((p.error_yxz_cm[0] - 2.0).abs() < 1e-9);
        assert!((p.error_yxz_cm[1] - 1.0).abs() < 1e-9);
        assert!((p.error_yxz_cm[2] - 3.0).abs() < 1e-9);
    }
}
