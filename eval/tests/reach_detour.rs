//! The reach's detour (`reach::Phase::Detour`): a reach whose one-plateau move the arm's self-collision
//! check refuses goes once through the middle of the babbling ranges and retries the goal from there; a
//! second refusal ends the reach instead of detouring again: the arm stays at the last command the safety
//! accepted and the reach reports it stopped short.
//!
//! Real parts throughout: the simulator behind the same safety decorators every arm gets (`safe_arm`),
//! models babbled and trained on it by the engine's own commands (small sample counts, shared by the
//! tests), the `reach` command. Test code only uses the simulator's ground truth (to pose targets and to
//! score where the hand ended); the reach itself sees only the camera and its nets.

use softgrasp_body::collision::clearance;
use softgrasp_engine::command::ReachTarget;
use softgrasp_engine::{Command, Engine, EngineError, Event, JointAngles};
use softgrasp_eval::{self as eval, run_command, TrainPlan};
use softgrasp_sim::{SimConfig, SimHandle};
use std::path::PathBuf;
use std::sync::OnceLock;

const SEED: u64 = 3;
/// The warning the detour emits (reach.rs `start_detour`).
const DETOUR_WARNING: &str = "going round through the middle of the workspace";
/// The warning a refusal after the detour emits (reach.rs `stop_short`).
const STOP_WARNING: &str = "stopping at the last position the safety accepted";
/// Clock time any one command here may take, s: a reach is a few seconds; a detour loop would not end.
const COMMAND_LIMIT_S: f64 = 120.0;

/// Models babbled and trained once on the simulator, saved to a folder each test loads.
fn session() -> &'static PathBuf {
    static S: OnceLock<PathBuf> = OnceLock::new();
    S.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap().keep().join("models");
        let (mut engine, _) = eval::sim_engine(&SimConfig::default(), SEED);
        {
            // Fewer IK epochs than the default 4,000 keep the debug build fast; the nets are still well
            // within a centimetre over most of the workspace.
            let c = &mut engine.learned_mut().config;
            c.ik_training.max_epochs = 2500;
        }
        let plan = TrainPlan {
            modulation_actions: 150,
            ik_samples: 2000,
            seed: SEED,
        };
        eval::babble_and_train(&mut engine, &plan, &mut |_| {}).unwrap();
        run_command(
            &mut engine,
            Command::Save {
                dir: dir.display().to_string(),
            },
            &mut |_| {},
        )
        .unwrap();
        dir
    })
}

fn trained_engine() -> (Engine, SimHandle) {
    let (mut engine, handle) = eval::sim_engine(&SimConfig::default(), SEED);
    run_command(
        &mut engine,
        Command::Load {
            dir: session().display().to_string(),
        },
        &mut |_| {},
    )
    .unwrap();
    (engine, handle)
}

fn move_to(engine: &mut Engine, q: JointAngles) {
    run_command(
        engine,
        Command::Move {
            joints: q,
            speed: Some(0.3),
        },
        &mut |_| {},
    )
    .unwrap_or_else(|e| panic!("moving to {:?}: {e}", q.0));
}

/// Everything one reach did, tick by tick.
struct ReachRun {
    result: Result<(), EngineError>,
    events: Vec<Event>,
    /// True joint angles after every tick.
    path: Vec<JointAngles>,
}

impl ReachRun {
    fn warnings(&self, text: &str) -> usize {
        self.events
            .iter()
            .filter(|e| matches!(e, Event::Warning { message, .. } if message.contains(text)))
            .count()
    }
    fn detour_warnings(&self) -> usize {
        self.warnings(DETOUR_WARNING)
    }
    /// The summary of the finished reach.
    fn summary(&self) -> Option<&softgrasp_engine::summary::ReachSummary> {
        self.events.iter().find_map(|e| match e {
            Event::JobFinished { job, detail, .. } if job == "reach" => detail.as_reach(),
            _ => None,
        })
    }
    /// θ_init (= θ_desired - Δθ) of every planned move.
    fn plan_starts(&self) -> Vec<[f64; 4]> {
        self.events
            .iter()
            .filter_map(|e| match e {
                Event::ReachPlanned {
                    theta_desired, delta, ..
                } => Some(std::array::from_fn(|i| theta_desired[i] - delta[i])),
                _ => None,
            })
            .collect()
    }
    fn refused(&self) -> bool {
        matches!(
            &self.result,
            Err(EngineError::JobFailed {
                kind: softgrasp_engine::summary::FailureKind::Refused,
                ..
            })
        )
    }
}

/// Reach `target` open loop, ticking the engine by hand to follow the arm, for at most
/// [`COMMAND_LIMIT_S`] of clock time.
fn reach(engine: &mut Engine, handle: &SimHandle, target: softgrasp_engine::Pose) -> ReachRun {
    engine
        .submit(Command::Reach {
            target: ReachTarget::Pose(target),
            refine: false,
        })
        .unwrap();
    let start = handle.now();
    let mut path = Vec::new();
    let mut result = Ok(());
    while engine.is_busy() {
        if let Err(e) = engine.tick() {
            result = Err(e);
            break;
        }
        path.push(handle.joints());
        assert!(
            handle.now() - start < COMMAND_LIMIT_S,
            "the reach was still running after {COMMAND_LIMIT_S} s of clock time (a detour loop?)"
        );
    }
    ReachRun {
        result,
        events: engine.drain_events(),
        path,
    }
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

/// Start and goal configurations (RShoulderPitch, RShoulderRoll, RElbowYaw, RElbowRoll, RWristYaw)
/// inside the babbling ranges, both clear of the body, where the straight joint-space path between them
/// cuts into the body (the hand into the head, the forearm into the torso) while the paths from the middle of the ranges to either stay clear (found by a
/// search over `collision::clearance`). The CPG's path is not quite straight and the nets err a little,
/// so whether the learned plan is actually refused depends on the nets: the first two are with the
/// models trained here (the others are refused on the straight path only and stand by in case the
/// nets change); the test takes the first pair that is refused.
const START_GOAL: [([f64; 5], [f64; 5]); 6] = [
    ([-0.4, -0.05, 1.75, 1.35, 0.0], [-0.5, -0.0, 0.55, 1.05, 0.0]),
    ([-0.5, -0.25, 1.45, 1.2, 0.0], [-0.5, -0.2, 0.3, 1.4, 0.0]),
    ([-0.45, 0.1, 1.7, 1.4, 0.0], [0.5, -0.3, 0.15, 1.25, 0.0]),
    ([-0.4, -0.05, 1.6, 1.35, 0.0], [-0.2, -0.15, 0.7, 1.3, 0.0]),
    ([-0.35, 0.05, 1.75, 1.4, 0.0], [-0.25, 0.0, 1.0, 1.25, 0.0]),
    ([-0.45, -0.15, 1.55, 1.4, 0.0], [-0.15, -0.15, 0.9, 1.3, 0.0]),
];

#[test]
fn a_refused_move_goes_round_through_the_middle_and_still_reaches_the_goal() {
    let (mut engine, handle) = trained_engine();
    let centre = eval::workspace_centre(engine.learned());
    let mut tried = Vec::new();
    for (start, goal) in START_GOAL {
        let (start, goal) = (JointAngles(start), JointAngles(goal));
        // The premises, from the safety's own body model.
        assert!(clearance(&start).0 > 0.0 && clearance(&goal).0 > 0.0);
        move_to(&mut engine, centre);
        move_to(&mut engine, start);
        let target = eval::hand_cube_at(&handle, &goal);
        let run = reach(&mut engine, &handle, target);
        let detours = run.detour_warnings();
        let stopped = run.warnings(STOP_WARNING) > 0;
        assert!(
            !((run.refused() || stopped) && detours == 0),
            "the reach from {:?} to {:?} was refused and ended without going round: {:?}",
            start.0,
            goal.0,
            run.result
        );
        eprintln!(
            "reach {:?} -> {:?}: detours {detours}, result {:?}, error {:.2} cm",
            start.0,
            goal.0,
            run.result,
            handle.hand_cube_in_camera().distance_to(&target) * 100.0
        );
        if detours == 0 {
            // Not refused with these nets: the next pair.
            tried.push(goal.0);
            continue;
        }
        assert_eq!(detours, 1, "one detour per reach");
        assert!(!stopped, "the retry from the middle was refused too");
        // It went through the middle: the arm came within 0.03 rad (every joint) of the middle of the
        // babbling ranges, and the retry was planned from there.
        let closest = run
            .path
            .iter()
            .map(|q| max_abs_diff(&q.0, &centre.0))
            .fold(f64::MAX, f64::min);
        assert!(
            closest < 0.03,
            "the arm came no closer than {closest:.3} rad to the middle"
        );
        let starts = run.plan_starts();
        assert_eq!(starts.len(), 2, "a first plan and the retry: {starts:?}");
        assert!(max_abs_diff(&starts[0], &start.0[..4]) < 0.02, "{starts:?}");
        assert!(
            max_abs_diff(&starts[1], &centre.0[..4]) < 0.02,
            "the retry did not start from the middle: {starts:?}"
        );
        // Never into the body on the way.
        for q in &run.path {
            assert!(clearance(q).0 > -0.002, "the arm entered the body at {:?}", q.0);
        }
        // And it ended at the goal: the job finished, with the detour in its summary, and the hand cube
        // is as close to the target as these small nets get anywhere (0.1-1.1 cm on these goals; the
        // middle is over 10 cm away) ...
        assert!(run.result.is_ok(), "the retry failed: {:?}", run.result);
        let finished = run.events.iter().any(|e| {
            matches!(e, Event::JobFinished { job, detail, .. }
                if job == "reach" && detail.as_reach().is_some_and(|r| r.warnings.iter().any(|w| w.contains(DETOUR_WARNING))))
        });
        assert!(finished, "the reach's summary does not list the detour");
        let error = handle.hand_cube_in_camera().distance_to(&target);
        let from_middle = eval::hand_cube_at(&handle, &centre).distance_to(&target);
        assert!(from_middle > 0.10, "{from_middle}");
        assert!(
            error < 0.02,
            "the hand ended {:.2} cm from the target",
            error * 100.0
        );
        // ... and exactly where the same reach planned from the middle in the first place ends.
        move_to(&mut engine, centre);
        let direct = reach(&mut engine, &handle, target);
        assert!(
            direct.result.is_ok() && direct.detour_warnings() == 0,
            "{:?}",
            direct.result
        );
        let direct_error = handle.hand_cube_in_camera().distance_to(&target);
        assert!(
            (error - direct_error).abs() < 0.002,
            "after the detour {:.2} cm, from the middle {:.2} cm",
            error * 100.0,
            direct_error * 100.0
        );
        return;
    }
    panic!(
        "premise: no candidate move was refused by the self-collision check with these nets (goals \
         tried: {tried:?}); pick pairs whose straight path cuts deeper into the body"
    );
}

#[test]
fn a_second_refusal_stops_the_reach_short_instead_of_detouring_again() {
    let (mut engine, handle) = trained_engine();
    let centre = eval::workspace_centre(engine.learned());
    // A goal a centimetre inside the body model (forearm into the torso: elbow bent, shoulder rolled
    // in, as on seed 3's worst eval trial): every path to it is refused, from the start and from the
    // middle alike.
    let goal = JointAngles([1.08, 0.12, 0.8, 1.4, 0.0]);
    assert!(clearance(&goal).0 < -0.008, "premise: {}", clearance(&goal).0);
    let start = JointAngles([0.94, -0.06, 1.04, 1.05, 0.0]);
    move_to(&mut engine, centre);
    move_to(&mut engine, start);
    let target = eval::hand_cube_at(&handle, &goal);
    let run = reach(&mut engine, &handle, target);
    // One detour, the retry from the middle, refused again: no second detour, the reach ends.
    assert_eq!(run.detour_warnings(), 1, "{:?}", run.result);
    let starts = run.plan_starts();
    assert_eq!(starts.len(), 2, "a first plan and one retry: {starts:?}");
    assert!(max_abs_diff(&starts[1], &centre.0[..4]) < 0.02, "{starts:?}");
    assert_eq!(run.warnings(STOP_WARNING), 1, "{:?}", run.result);
    assert!(
        run.result.is_ok(),
        "stopping short is not a failure: {:?}",
        run.result
    );
    let summary = run.summary().expect("the reach's summary");
    let why = summary.stopped_short.as_deref().unwrap_or_default();
    assert!(why.contains("would hit"), "{summary:?}");
    // The arm stays on the last command the safety accepted (clear of the body) and sits on it ...
    let state = engine.devices_mut().arm.read().unwrap();
    assert!(clearance(&state.commanded).0 >= 0.0, "{:?}", state.commanded.0);
    let off = max_abs_diff(&handle.joints().0, &state.commanded.0);
    assert!(off < 0.01, "the arm is {off:.3} rad off its last command");
    // ... which is on the way to the goal, not back in the middle: the hand got closer to the target
    // than it was there.
    let error = handle.hand_cube_in_camera().distance_to(&target);
    let from_middle = eval::hand_cube_at(&handle, &centre).distance_to(&target);
    assert!(
        error < 0.5 * from_middle,
        "the hand ended {:.2} cm from the target, the middle is {:.2} cm from it",
        error * 100.0,
        from_middle * 100.0
    );
    // The camera's view of where it stopped is in the summary too.
    assert!(summary.error_cm.is_some(), "{summary:?}");
    for q in &run.path {
        assert!(clearance(q).0 > -0.002, "the arm entered the body at {:?}", q.0);
    }
}
