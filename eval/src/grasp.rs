//! Evaluation of the grasp task and of tactile servoing on the simulator (`softgrasp eval grasp` and
//! `softgrasp eval servo`). The simulator's ground truth ([`SimHandle`]) is used here only to place the
//! cube, to poke the gripper and to judge the outcome; the task itself sees only the camera, the tactile
//! board and the learned models.
//!
//! - `eval grasp`: per trial a fresh simulator (seeded from the run's seed and the trial's index) and a
//!   cube placed at a random reachable pose: the gripper centre's position at a random configuration
//!   inside the trained workspace (15 % in from every edge), the cube's faces along the gripper's axes
//!   there. The whole task runs; success = the simulator says the cube is held after the inflation.
//!   Alignment = the true distance between the cube's centre and the gripper centre when the pump starts.
//! - `eval servo` (paper Fig. 8): the arm at a random configuration, a fingertip poking the gripper from
//!   above (+z of the hand), from the right (-y) or from the left (+y), two servo actions; the hand must
//!   move toward the stimulus: the gripper centre's displacement along the stimulus direction at least
//!   2 mm, and within 60° of it.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use softgrasp_engine::command::Command;
use softgrasp_engine::engine::{Engine, EngineError};
use softgrasp_engine::event::Event;
use softgrasp_engine::jobs::grasp::{GraspTask, Phase, TaskConfig};
use softgrasp_engine::learned::Learned;
use softgrasp_engine::summary::{FailureKind, JobSummary};
use softgrasp_engine::tactile::SensorLayout;
use softgrasp_hal::joints::{JointAngles, LEARNED_JOINTS};
use softgrasp_hal::pose::Pose;
use softgrasp_sim::{SimConfig, SimHandle};

/// Id the evaluation gives its target cube.
pub const TARGET_ID: u32 = 1;

/// The evaluation engine on a fresh simulated world (babble's helper, shared by every eval).
pub use crate::sim_engine;

/// A random configuration inside the trained workspace, `inset` (fraction) in from every edge.
pub fn random_configuration(learned: &Learned, rng: &mut ChaCha8Rng, inset: f64) -> JointAngles {
    let mut q = JointAngles([0.0, 0.0, 0.0, 0.0, learned.config.wrist_yaw]);
    for (j, (lo, hi)) in LEARNED_JOINTS.iter().zip(learned.config.ranges) {
        let span = hi - lo;
        q[*j] = rng.random_range((lo + inset * span)..=(hi - inset * span));
    }
    q
}

/// A random configuration (as [`random_configuration`]) where the camera sees the hand cube: the task
/// turns every tactile step into a pose through the camera's view of the hand, as in the paper's setup,
/// so a trial the camera cannot follow tests the camera's placement, not the grasp. Gives up after 100
/// draws and keeps the last.
pub fn visible_configuration(
    learned: &Learned,
    handle: &SimHandle,
    rng: &mut ChaCha8Rng,
    inset: f64,
) -> JointAngles {
    crate::draw_visible(handle, || random_configuration(learned, rng, inset))
}

#[derive(Debug, Clone, Serialize)]
pub struct PhaseSeconds {
    pub reach: f64,
    pub servo: f64,
    pub grasp: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct GraspTrial {
    pub index: usize,
    pub seed: u64,
    /// The cube's true pose, camera frame.
    pub cube: Pose,
    pub success: bool,
    /// Phase the task ended in (`holding`, ... or `failed`).
    pub phase: String,
    pub reaches: usize,
    pub servo_steps: usize,
    /// True distance cube centre - gripper centre when the pump started, cm (None: never inflated).
    pub alignment_cm: Option<f64>,
    /// Its part across the gripper (hand y, z), cm.
    pub lateral_cm: Option<f64>,
    /// Its part along the fingers (hand x), cm.
    pub depth_cm: Option<f64>,
    /// What the tactile centre said at the end (|(y_c, z_c)|), cm.
    pub tactile_cm: Option<f64>,
    /// Simulated seconds per phase.
    pub seconds: PhaseSeconds,
    pub error: Option<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct GraspSummary {
    pub trials: usize,
    pub successes: usize,
    /// 0..1.
    pub success_rate: f64,
    /// Mean over trials that inflated.
    pub alignment_cm_mean: f64,
    pub alignment_cm_max: f64,
    pub lateral_cm_mean: f64,
    pub servo_steps_median: f64,
    pub servo_steps_mean: f64,
    pub servo_steps_max: usize,
    pub reaches_mean: f64,
    /// Mean simulated seconds per phase.
    pub seconds_mean: PhaseSeconds,
    /// Wall-clock seconds the whole evaluation took.
    pub wall_seconds: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct GraspReport {
    pub seed: u64,
    pub summary: GraspSummary,
    pub trials: Vec<GraspTrial>,
}

/// Evaluation settings.
#[derive(Debug, Clone)]
pub struct GraspEval {
    pub trials: usize,
    pub seed: u64,
    pub sim: SimConfig,
    pub layout: SensorLayout,
    pub task: TaskConfig,
    /// Give up a trial after this much simulated time, seconds.
    pub max_seconds: f64,
    /// Fraction of each babbling range kept clear at both ends when placing cubes.
    pub inset: f64,
    /// The camera of each trial's world (None: the simulator's ideal camera).
    pub camera: Option<crate::CameraFactory>,
}

impl GraspEval {
    pub fn new(trials: usize, seed: u64) -> GraspEval {
        GraspEval {
            trials,
            seed,
            sim: SimConfig::default(),
            layout: SensorLayout::default_layout(),
            task: TaskConfig::default(),
            max_seconds: 60.0,
            inset: 0.15,
            camera: None,
        }
    }
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

fn trial_seed(seed: u64, index: usize) -> u64 {
    seed.wrapping_mul(1_000_003).wrapping_add(index as u64 + 1)
}

/// Run one grasp trial on a fresh world. `learned` is lent to the trial's engine and given back.
pub fn grasp_trial(learned: &mut Learned, eval: &GraspEval, index: usize) -> GraspTrial {
    let seed = trial_seed(eval.seed, index);
    let mut sim = eval.sim.clone();
    sim.scene.cubes.clear();
    let (mut engine, handle) = crate::sim_engine_with_camera(&sim, seed, eval.camera.as_ref());
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let q = visible_configuration(learned, &handle, &mut rng, eval.inset);
    let cube = handle.grasp_pose_at(&q);
    std::mem::swap(engine.learned_mut(), learned);
    let mut trial = GraspTrial {
        index,
        seed,
        cube,
        success: false,
        phase: "failed".into(),
        reaches: 0,
        servo_steps: 0,
        alignment_cm: None,
        lateral_cm: None,
        depth_cm: None,
        tactile_cm: None,
        seconds: PhaseSeconds {
            reach: 0.0,
            servo: 0.0,
            grasp: 0.0,
        },
        error: None,
    };
    let result = run_grasp(&mut engine, &handle, eval, cube, &mut trial);
    if let Err(e) = result {
        trial.error = Some(e.to_string());
    }
    trial.success = trial.phase == "holding" && handle.grasped() == Some(TARGET_ID);
    std::mem::swap(engine.learned_mut(), learned);
    trial
}

fn run_grasp(
    engine: &mut Engine,
    handle: &SimHandle,
    eval: &GraspEval,
    cube: Pose,
    trial: &mut GraspTrial,
) -> Result<(), EngineError> {
    engine.submit(Command::Place {
        id: TARGET_ID,
        pose: cube,
    })?;
    let job = GraspTask::with_layout(
        engine.learned(),
        Some(TARGET_ID),
        false,
        eval.layout.clone(),
        eval.task,
    )?;
    engine.start_job(Box::new(job))?;
    let start = engine.clock().now();
    let mut failure = None;
    while engine.is_busy() {
        if let Err(e) = engine.tick() {
            failure = Some((e.to_string(), FailureKind::of(&e)));
        }
        for e in engine.drain_events() {
            match e {
                Event::TaskPhase {
                    phase: Phase::Grasp, ..
                } => {
                    if let Some(d) = handle.offset_in_hand(TARGET_ID) {
                        trial.alignment_cm = Some(100.0 * d.norm());
                        trial.lateral_cm = Some(100.0 * d.y.hypot(d.z));
                        trial.depth_cm = Some(100.0 * d.x);
                    }
                }
                Event::JobFinished { detail, .. } => read_summary(&detail, trial),
                Event::JobFailed { reason, kind, .. } => failure = Some((reason, kind)),
                _ => {}
            }
        }
        if engine.clock().now() - start > eval.max_seconds {
            failure = Some((
                format!("still running after {} s", eval.max_seconds),
                FailureKind::Other,
            ));
            break;
        }
    }
    match failure {
        Some((reason, kind)) => Err(EngineError::JobFailed {
            job: "grasp".into(),
            reason,
            kind,
        }),
        None => Ok(()),
    }
}

fn read_summary(detail: &JobSummary, trial: &mut GraspTrial) {
    let Some(g) = detail.as_grasp() else {
        trial.phase = "unknown".into();
        return;
    };
    trial.phase = g.phase.name().to_string();
    trial.reaches = g.reaches;
    trial.servo_steps = g.servo_steps;
    trial.tactile_cm = g.alignment_cm;
    trial.seconds = PhaseSeconds {
        reach: g.seconds.reach,
        servo: g.seconds.servo,
        grasp: g.seconds.grasp,
    };
}

/// Run the whole grasp evaluation. `progress` is called after each trial.
pub fn eval_grasp(
    learned: &mut Learned,
    eval: &GraspEval,
    mut progress: impl FnMut(&GraspTrial),
) -> GraspReport {
    let wall = std::time::Instant::now();
    let mut trials = Vec::with_capacity(eval.trials);
    for i in 0..eval.trials {
        let t = grasp_trial(learned, eval, i);
        progress(&t);
        trials.push(t);
    }
    let successes = trials.iter().filter(|t| t.success).count();
    let align: Vec<f64> = trials.iter().filter_map(|t| t.alignment_cm).collect();
    let lateral: Vec<f64> = trials.iter().filter_map(|t| t.lateral_cm).collect();
    let mut steps: Vec<f64> = trials.iter().map(|t| t.servo_steps as f64).collect();
    let summary = GraspSummary {
        trials: trials.len(),
        successes,
        success_rate: if trials.is_empty() {
            0.0
        } else {
            successes as f64 / trials.len() as f64
        },
        alignment_cm_mean: mean(&align),
        alignment_cm_max: align.iter().copied().fold(f64::NAN, f64::max),
        lateral_cm_mean: mean(&lateral),
        servo_steps_median: median(&mut steps),
        servo_steps_mean: mean(&steps),
        servo_steps_max: trials.iter().map(|t| t.servo_steps).max().unwrap_or(0),
        reaches_mean: mean(&trials.iter().map(|t| t.reaches as f64).collect::<Vec<_>>()),
        seconds_mean: PhaseSeconds {
            reach: mean(&trials.iter().map(|t| t.seconds.reach).collect::<Vec<_>>()),
            servo: mean(&trials.iter().map(|t| t.seconds.servo).collect::<Vec<_>>()),
            grasp: mean(&trials.iter().map(|t| t.seconds.grasp).collect::<Vec<_>>()),
        },
        wall_seconds: wall.elapsed().as_secs_f64(),
    };
    GraspReport {
        seed: eval.seed,
        summary,
        trials,
    }
}

/// The three stimulations of Fig. 8, as directions in the hand frame.
pub const STIMULI: [(&str, [f64; 3]); 3] = [
    ("above", [0.0, 0.0, 1.0]),
    ("right", [0.0, -1.0, 0.0]),
    ("left", [0.0, 1.0, 0.0]),
];

#[derive(Debug, Clone, Serialize)]
pub struct ServoRun {
    pub direction: String,
    pub run: usize,
    pub seed: u64,
    pub servo_steps: usize,
    /// Displacement of the gripper centre along the stimulus direction, mm.
    pub toward_mm: f64,
    /// Cosine between the displacement and the stimulus direction.
    pub cosine: f64,
    pub moved_toward: bool,
    pub error: Option<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ServoDirectionSummary {
    pub direction: String,
    pub runs: usize,
    pub moved_toward: usize,
    pub toward_mm_mean: f64,
    pub toward_mm_min: f64,
    pub cosine_min: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ServoReport {
    pub seed: u64,
    pub summary: Vec<ServoDirectionSummary>,
    pub runs: Vec<ServoRun>,
}

/// One Fig. 8 run: arm at a random configuration, a fingertip `distance` from the gripper's axis in
/// direction `dir` (hand frame), `actions` servo actions.
pub fn servo_run(
    learned: &mut Learned,
    sim: &SimConfig,
    layout: &SensorLayout,
    (name, dir): (&str, [f64; 3]),
    run: usize,
    seed: u64,
    actions: usize,
) -> ServoRun {
    let seed = trial_seed(seed, run) ^ (name.len() as u64) << 40;
    let mut sim = sim.clone();
    sim.scene.cubes.clear();
    let (mut engine, handle) = sim_engine(&sim, seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let q = visible_configuration(learned, &handle, &mut rng, 0.2);
    handle.set_joints(&q);
    let mut out = ServoRun {
        direction: name.into(),
        run,
        seed,
        servo_steps: 0,
        toward_mm: 0.0,
        cosine: 0.0,
        moved_toward: false,
        error: None,
    };
    let centre = Vector3::from(handle.config().hand.gripper_centre);
    let d = Vector3::from(dir);
    // The fingertip just inside the fingers, 2 cm from the axis, level with the middle sensors.
    let tip = centre + d * 0.02;
    let start_centre = Vector3::from(handle.gripper_centre_in_torso());
    let dir_torso = handle.hand_pose().rotation * d;
    std::mem::swap(engine.learned_mut(), learned);
    let result = (|| -> Result<usize, EngineError> {
        engine.submit(Command::Poke {
            position: [tip.x, tip.y, tip.z],
        })?;
        let job = GraspTask::servo_only(engine.learned(), layout.clone(), TaskConfig::default(), actions)?;
        engine.start_job(Box::new(job))?;
        let mut steps = 0;
        let start = engine.clock().now();
        while engine.is_busy() {
            engine.tick()?;
            for e in engine.drain_events() {
                if let Event::JobFinished { detail, .. } = e {
                    steps = detail.as_grasp().map_or(0, |g| g.servo_steps);
                }
            }
            if engine.clock().now() - start > 30.0 {
                return Err(EngineError::NotReady("servo run still busy after 30 s".into()));
            }
        }
        Ok(steps)
    })();
    std::mem::swap(engine.learned_mut(), learned);
    match result {
        Ok(steps) => out.servo_steps = steps,
        Err(e) => out.error = Some(e.to_string()),
    }
    let moved = Vector3::from(handle.gripper_centre_in_torso()) - start_centre;
    out.toward_mm = 1000.0 * moved.dot(&dir_torso);
    out.cosine = if moved.norm() > 1e-9 {
        moved.dot(&dir_torso) / moved.norm()
    } else {
        0.0
    };
    out.moved_toward = out.error.is_none() && out.toward_mm >= 2.0 && out.cosine >= 0.5;
    out
}

/// Fig. 8: `runs` seeded runs per direction.
pub fn eval_servo(
    learned: &mut Learned,
    sim: &SimConfig,
    layout: &SensorLayout,
    runs: usize,
    seed: u64,
    mut progress: impl FnMut(&ServoRun),
) -> ServoReport {
    let mut all = Vec::new();
    let mut summary = Vec::new();
    for stim in STIMULI {
        let mut these = Vec::new();
        for r in 0..runs {
            let run = servo_run(learned, sim, layout, stim, r, seed, 2);
            progress(&run);
            these.push(run);
        }
        let toward: Vec<f64> = these.iter().map(|r| r.toward_mm).collect();
        summary.push(ServoDirectionSummary {
            direction: stim.0.into(),
            runs: these.len(),
            moved_toward: these.iter().filter(|r| r.moved_toward).count(),
            toward_mm_mean: mean(&toward),
            toward_mm_min: toward.iter().copied().fold(f64::INFINITY, f64::min),
            cosine_min: these.iter().map(|r| r.cosine).fold(f64::INFINITY, f64::min),
        });
        all.extend(these);
    }
    ServoReport {
        seed,
        summary,
        runs: all,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The evaluations on small models (80 modulation actions, 1500 IK samples, as the task's tests
    /// train), the arm starting in the trained workspace. Prints the reports;
    /// `cargo test -p softgrasp-eval --lib measure_small -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn measure_small() {
        let mut sim = SimConfig::default();
        sim.arm.initial_joints = softgrasp_body::kinematics::workspace_centre().0;
        let (mut engine, _) = sim_engine(&sim, 11);
        let plan = crate::TrainPlan {
            modulation_actions: 80,
            ik_samples: 1500,
            seed: 11,
        };
        crate::babble_and_train(&mut engine, &plan, &mut |_| {}).unwrap();
        let mut learned = std::mem::take(engine.learned_mut());
        let trials: usize = std::env::var("GRASP_TRIALS")
            .ok()
            .and_then(|t| t.parse().ok())
            .unwrap_or(20);
        let mut eval = GraspEval::new(trials, 1);
        eval.sim = sim;
        let r = eval_grasp(&mut learned, &eval, |t| {
            println!(
                "trial {} ok {} phase {} steps {} reaches {} align {:?} lateral {:?} tactile {:?} err {:?}",
                t.index,
                t.success,
                t.phase,
                t.servo_steps,
                t.reaches,
                t.alignment_cm,
                t.lateral_cm,
                t.tactile_cm,
                t.error
            )
        });
        println!("GRASP SUMMARY {}", serde_json::to_string(&r.summary).unwrap());
        let s = eval_servo(&mut learned, &eval.sim, &eval.layout, 20, 1, |r| {
            println!(
                "{} run {} toward {:.1} mm cos {:.2} ok {} {:?}",
                r.direction, r.run, r.toward_mm, r.cosine, r.moved_toward, r.error
            )
        });
        println!("SERVO SUMMARY {}", serde_json::to_string(&s.summary).unwrap());
    }
}
