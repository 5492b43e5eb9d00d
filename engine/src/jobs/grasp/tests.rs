//! The task on the simulator, with small models trained once for all tests.

use super::*;

pub(crate) mod tests_support {
    use super::*;
    use crate::command::{BabbleKind, NetKind};
    use crate::test_support::sim_engine;
    use softgrasp_sim::{SimConfig, SimHandle};

    /// Id the tests give their target cube.
    pub const TARGET_ID: u32 = 1;
    pub use crate::Engine;
    use std::path::{Path, PathBuf};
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

mod cases {
    use super::tests_support::*;
    use super::*;
    use crate::devices::{Tactile, TactileFrame};
    use crate::test_cameras::WrongBranchHand;
    use softgrasp_sim::SimHandle;

    fn events(e: &mut Engine) -> Vec<Event> {
        e.drain_events()
    }

    fn job_detail(e: &mut Engine) -> serde_json::Value {
        e.state()
            .job
            .map(|j| serde_json::to_value(j.detail).unwrap())
            .unwrap_or(serde_json::Value::Null)
    }

    #[test]
    fn the_reach_goal_is_the_cube_orientation_the_arm_can_take_whichever_face_the_camera_names() {
        let (e, h) = setup(25);
        let learned = e.learned();
        let config = crate::jobs::EngineConfig::default();
        let task = GraspTask::with_layout(
            learned,
            Some(TARGET_ID),
            false,
            config.gripper_layout,
            config.task,
        )
        .unwrap();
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
        let last = serde_json::to_value(e.state().last).unwrap();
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
        assert_eq!(serde_json::to_value(e.state().last).unwrap()["phase"], "holding");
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
        assert_eq!(serde_json::to_value(e.state().last).unwrap()["phase"], "aborted");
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
        assert_eq!(
            serde_json::to_value(e.state().last).unwrap()["phase"],
            "holding",
            "{:#}",
            serde_json::to_value(e.state().last).unwrap()
        );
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
        assert_eq!(serde_json::to_value(e.state().last).unwrap()["phase"], "aborted");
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

mod diagnose {
    use super::tests_support::*;
    use super::*;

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
                            let plan = serde_json::to_value(&plan).unwrap();
                            let d = h.offset_in_hand(TARGET_ID).unwrap() * 1000.0;
                            println!(
                                "seed {seed} step {step} {action}: true offset (mm, hand) [{:+.1} {:+.1} {:+.1}] alignment {} move {}",
                                d.x, d.y, d.z, plan["alignment"], plan["translation_gripper"]
                            );
                        }
                        Event::JobFinished { detail, .. } => {
                            println!("seed {seed} done: {}", detail.to_json())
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
