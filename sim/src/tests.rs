//! Tests of the simulator as a whole (the kinematics' hand derivations are in kinematics.rs).

use super::*;
use nalgebra::Vector3;
use softgrasp_hal::clock::SimClock;
use softgrasp_hal::devices::{GripperCommand, PumpState};
use softgrasp_hal::joints::{Joint, RIGHT_ARM};

fn sim(config: SimConfig, seed: u64) -> (Simulator, Arc<SimClock>) {
    let clock = Arc::new(SimClock::new());
    (Simulator::new(config, seed, clock.clone()), clock)
}

/// A quiet simulator: no sensor noise, so tests can check exact physics.
fn quiet() -> SimConfig {
    let mut c = SimConfig::default();
    c.arm.encoder_noise = 0.0;
    c.camera.position_noise = 0.0;
    c.camera.orientation_noise = 0.0;
    c.tactile.noise = 0.0;
    c
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (Vector3::from(a) - Vector3::from(b)).norm()
}

#[test]
fn hand_cube_rotation_vector_stays_away_from_the_wrap_over_the_trained_workspace() {
    let cfg = SimConfig::default();
    let camera_from_torso = cfg.camera.torso_from_camera().inverse();
    let mount = cfg.hand_mount();
    let centre = kinematics::forward_with(&kinematics::workspace_centre(), &mount);
    assert!(
        (camera_from_torso * centre.hand_cube).rotation.angle() < 1e-12,
        "at the workspace centre the camera sees the identity"
    );
    // A grid of 11 values per learned joint (14641 poses) including every corner of the box.
    let n = 10;
    let value = |k: usize, i: usize| {
        let (lo, hi) = kinematics::TRAINED_WORKSPACE[k];
        lo + (hi - lo) * i as f64 / n as f64
    };
    let mut worst = (0.0f64, JointAngles::ZERO);
    for a in 0..=n {
        for b in 0..=n {
            for c in 0..=n {
                for d in 0..=n {
                    let q = JointAngles([value(0, a), value(1, b), value(2, c), value(3, d), 0.0]);
                    let cube = camera_from_torso * kinematics::forward_with(&q, &mount).hand_cube;
                    let norm = Pose::from_isometry(&cube).rotation().angle();
                    if norm > worst.0 {
                        worst = (norm, q);
                    }
                }
            }
        }
    }
    assert!(worst.0 < 2.6, "rotvec norm {} at {:?}", worst.0, worst.1);
    // The figure is a real property of the chosen frame, not a vacuous bound: the plain hand frame
    // (no offset rotation) comes much closer to π somewhere in the same workspace or at its centre.
    let plain = kinematics::HandMount::new(
        kinematics::DEFAULT_CUBE_OFFSET,
        nalgebra::UnitQuaternion::identity(),
        kinematics::DEFAULT_GRIPPER_CENTRE,
    );
    let plain_centre =
        camera_from_torso * kinematics::forward_with(&kinematics::workspace_centre(), &plain).hand_cube;
    assert!(
        plain_centre.rotation.angle() > 2.0,
        "{}",
        plain_centre.rotation.angle()
    );
}

#[test]
fn default_target_cube_sits_at_the_gripper_centre_of_the_workspace_middle_and_is_seen() {
    let (s, _clock) = sim(quiet(), 1);
    let h = s.handle();
    h.set_joints(&kinematics::workspace_centre());
    let cube = h.cube_in_camera(1).expect("default scene has cube 1");
    assert!(dist(cube.position, config::DEFAULT_TARGET_POSITION) < 1e-12);
    let gripper = h.gripper_centre_in_camera();
    assert!(dist(cube.position, gripper) < 0.001, "{cube:?} vs {gripper:?}");
    assert!(h.cube_visible(1) && h.cube_visible(0));
    let obs = s.parts().camera.observe().unwrap();
    assert_eq!(obs.cubes.iter().map(|c| c.id).collect::<Vec<_>>(), vec![0, 1]);
}

#[test]
fn camera_sits_80_cm_in_front_40_cm_above_ground_looking_back() {
    let cam = CameraConfig::default().torso_from_camera();
    let p = cam.translation.vector;
    assert!((p - Vector3::new(0.80, 0.0, 0.40 - 0.33)).norm() < 1e-12);
    // Optical axis (camera z) points back towards the robot (-x); image x points to the robot's left.
    let z = cam.rotation * Vector3::z();
    assert!(z.x < -0.9, "{z:?}");
    let x = cam.rotation * Vector3::x();
    assert!(x.y > 0.9, "{x:?}");
    let y = cam.rotation * Vector3::y();
    assert!(y.z < -0.9, "image y points down: {y:?}");
}

#[test]
fn arm_tracks_commands_with_first_order_lag() {
    let (s, clock) = sim(quiet(), 1);
    let mut parts = s.parts();
    let h = s.handle();
    let start = h.joints();
    let mut target = start;
    // A 0.01 rad step is far below the speed limit, so only the lag shapes the response.
    target[Joint::RElbowYaw] += 0.01;
    parts.arm.command(&target).unwrap();
    let tau = SimConfig::default().arm.servo_time_constant;
    clock.advance(tau);
    let moved = h.joints()[Joint::RElbowYaw] - start[Joint::RElbowYaw];
    let expected = 0.01 * (1.0 - (-1.0f64).exp());
    assert!(
        (moved - expected).abs() < 1e-9,
        "after one time constant: {moved} vs {expected}"
    );
    clock.advance(10.0 * tau);
    let moved = h.joints()[Joint::RElbowYaw] - start[Joint::RElbowYaw];
    assert!((moved - 0.01).abs() < 1e-5);
    // Other joints did not move.
    assert_eq!(h.joints()[Joint::RShoulderPitch], start[Joint::RShoulderPitch]);
    let read = parts.arm.read().unwrap();
    assert_eq!(read.time, clock.now());
    assert_eq!(read.commanded, target);
    assert_eq!(parts.arm.control_period(), 0.01);
}

#[test]
fn speed_limit_caps_a_big_step_at_the_published_max_speed() {
    let (s, clock) = sim(quiet(), 1);
    let mut parts = s.parts();
    let h = s.handle();
    h.set_joints(&JointAngles([0.0, -0.5, 0.0, 0.5, -1.5]));
    let mut target = h.joints();
    target[Joint::RWristYaw] = 1.5;
    target[Joint::RShoulderPitch] = 1.0;
    parts.arm.command(&target).unwrap();
    clock.advance(0.05);
    let q = h.joints();
    // Early on, the lag asks for more than the servo can give: each joint moves at its max speed.
    let wrist = Joint::RWristYaw.spec().max_speed * 0.05;
    let pitch = Joint::RShoulderPitch.spec().max_speed * 0.05;
    assert!(
        (q[Joint::RWristYaw] - (-1.5 + wrist)).abs() < 1e-9,
        "{}",
        q[Joint::RWristYaw]
    );
    assert!(
        (q[Joint::RShoulderPitch] - pitch).abs() < 1e-9,
        "{}",
        q[Joint::RShoulderPitch]
    );
    // Halving the speed scale halves the distance.
    let mut cfg = quiet();
    cfg.arm.speed_scale = 0.5;
    let (s2, clock2) = sim(cfg, 1);
    s2.handle().set_joints(&JointAngles([0.0, -0.5, 0.0, 0.5, -1.5]));
    s2.parts().arm.command(&target).unwrap();
    clock2.advance(0.05);
    assert!((s2.handle().joints()[Joint::RWristYaw] - (-1.5 + wrist / 2.0)).abs() < 1e-9);
}

#[test]
fn joint_limits_are_hard_stops() {
    let (s, clock) = sim(quiet(), 1);
    let mut parts = s.parts();
    // The raw simulated arm (no safety decorator) is told to go far beyond every limit.
    parts
        .arm
        .command(&JointAngles([3.0, 3.0, 3.0, 3.0, 3.0]))
        .unwrap();
    clock.advance(2.0);
    let q = s.handle().joints();
    for spec in RIGHT_ARM {
        assert_eq!(q[spec.joint], spec.max, "{} stops at its max", spec.joint);
    }
    parts.arm.command(&JointAngles([-3.0; 5])).unwrap();
    for _ in 0..200 {
        clock.advance(0.01);
        let q = parts.arm.read().unwrap().measured;
        for spec in RIGHT_ARM {
            assert!(q[spec.joint] >= spec.min && q[spec.joint] <= spec.max);
        }
    }
    let q = s.handle().joints();
    for spec in RIGHT_ARM {
        assert_eq!(q[spec.joint], spec.min, "{} stops at its min", spec.joint);
    }
    // Non-finite targets and stiffness outside 0..1 are refused with the device named.
    let e = parts
        .arm
        .command(&JointAngles([f64::NAN, 0.0, 0.0, 0.5, 0.0]))
        .unwrap_err();
    assert!(e.to_string().contains("simulator arm"), "{e}");
    assert!(parts.arm.set_stiffness(1.5).is_err());
}

#[test]
fn zero_stiffness_arm_does_not_track() {
    let (s, clock) = sim(quiet(), 1);
    let mut parts = s.parts();
    let start = s.handle().joints();
    parts.arm.set_stiffness(0.0).unwrap();
    parts
        .arm
        .command(&JointAngles([0.0, 0.0, 0.0, 0.5, 0.0]))
        .unwrap();
    clock.advance(1.0);
    assert_eq!(s.handle().joints(), start);
    assert_eq!(parts.arm.read().unwrap().stiffness, 0.0);
    parts.arm.set_stiffness(1.0).unwrap();
    clock.advance(1.0);
    assert!((s.handle().joints()[Joint::RShoulderPitch]).abs() < 1e-6);
}

#[test]
fn encoder_noise_is_small_and_seeded() {
    let (s, _clock) = sim(SimConfig::default(), 7);
    let mut arm = s.parts().arm;
    let truth = s.handle().joints();
    let errors: Vec<f64> = (0..2000)
        .map(|_| arm.read().unwrap().measured[Joint::RElbowRoll] - truth[Joint::RElbowRoll])
        .collect();
    let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    assert!((0.0009..0.0011).contains(&rms), "encoder noise rms {rms}");
}

/// One scripted run: commands, clock steps and reads of every device; everything read, as JSON text
/// (serde_json prints f64 round-trip exactly, so equal text means equal bits).
fn scripted_run(seed: u64, extra_camera_reads: bool) -> (Vec<String>, Vec<String>) {
    let (s, clock) = sim(SimConfig::default(), seed);
    let mut p = s.parts();
    let mut arm_log = Vec::new();
    let mut other = Vec::new();
    for i in 0..400 {
        let t = i as f64 * 0.01;
        let q = JointAngles([0.3 + 0.5 * t.sin(), -0.4, 0.9 + 0.3 * (2.0 * t).sin(), 0.85, 0.0]);
        p.arm.command(&q).unwrap();
        if i == 100 {
            p.gripper.command(GripperCommand::Inflate).unwrap();
        }
        if i == 300 {
            p.scene.poke([0.05, 0.0, 0.03]).unwrap();
        }
        clock.advance(0.01);
        arm_log.push(serde_json::to_string(&p.arm.read().unwrap()).unwrap());
        if i % 3 == 0 || extra_camera_reads {
            let obs = p.camera.observe().unwrap();
            other.push(format!(
                "{} {}",
                obs.time,
                serde_json::to_string(&obs.cubes).unwrap()
            ));
        }
        if i % 5 == 0 {
            other.push(serde_json::to_string(&p.tactile.read().unwrap()).unwrap());
            other.push(serde_json::to_string(&p.gripper.state().unwrap()).unwrap());
        }
    }
    other.push(format!("{:?}", s.handle().grasped()));
    (arm_log, other)
}

#[test]
fn same_seed_same_run_bit_for_bit() {
    let (arm_a, other_a) = scripted_run(42, false);
    let (arm_b, other_b) = scripted_run(42, false);
    assert_eq!(arm_a, arm_b);
    assert_eq!(other_a, other_b);
    let (arm_c, _) = scripted_run(43, false);
    assert_ne!(arm_a, arm_c, "another seed gives other noise");
    // More camera reads do not shift the encoder noise: one stream per noise source.
    let (arm_d, _) = scripted_run(42, true);
    assert_eq!(arm_a, arm_d);
}

#[test]
fn camera_detection_noise_has_the_configured_size() {
    let (s, _clock) = sim(SimConfig::default(), 3);
    let mut cam = s.parts().camera;
    let truth = s.handle().cube_in_camera(1).unwrap();
    let mut sq_pos = 0.0;
    let mut sq_ang = 0.0;
    let n = 1000;
    for _ in 0..n {
        let obs = cam.observe().unwrap();
        let c = obs.cube(1).expect("cube 1 is in view");
        sq_pos += (c.pose.position_vec() - truth.position_vec()).norm_squared();
        sq_ang += c.pose.angle_to(&truth).powi(2);
    }
    // Three axes of 1 mm each: rms 3-D error √3 mm. Three axes of 0.5°: rms angle √3 · 0.5°.
    let rms_pos = (sq_pos / n as f64).sqrt();
    let rms_ang = (sq_ang / n as f64).sqrt().to_degrees();
    assert!((0.0016..0.0019).contains(&rms_pos), "{rms_pos}");
    assert!((0.78..0.95).contains(&rms_ang), "{rms_ang}");
}

#[test]
fn cubes_out_of_view_or_facing_away_are_not_detected() {
    let (s, _clock) = sim(quiet(), 1);
    let mut p = s.parts();
    // In front of the camera, in view; to the far right (projects off the image); behind the camera.
    p.scene
        .place_cube(2, Pose::new([0.0, 0.0, 0.6], [0.0; 3]))
        .unwrap();
    p.scene
        .place_cube(3, Pose::new([1.0, 0.0, 0.5], [0.0; 3]))
        .unwrap();
    p.scene
        .place_cube(4, Pose::new([0.0, 0.0, -0.5], [0.0; 3]))
        .unwrap();
    p.scene
        .place_cube(5, Pose::new([0.0, 0.0, 0.05], [0.0; 3]))
        .unwrap();
    let ids: Vec<u32> = p.camera.observe().unwrap().cubes.iter().map(|c| c.id).collect();
    assert!(ids.contains(&2), "{ids:?}");
    assert!(
        !ids.contains(&3) && !ids.contains(&4),
        "out of the field of view: {ids:?}"
    );
    assert!(!ids.contains(&5), "closer than the minimum distance: {ids:?}");
    // The hand cube's face against the hand carries no marker: turned so that only that face looks
    // at the camera, it is not detected; turned a little, it is.
    let h = s.handle();
    let w = h.0.lock().unwrap();
    let face = w
        .hand_cube_mount_face()
        .expect("the cube is offset from the hand");
    let towards_camera = -Vector3::z(); // from a cube on the optical axis back to the camera
    let facing = nalgebra::UnitQuaternion::rotation_between(&face, &towards_camera).unwrap();
    let pose = Isometry3::from_parts(nalgebra::Translation3::new(0.0, 0.0, 0.6), facing);
    assert!(!w.visible(&pose, Some(face)));
    assert!(w.visible(&pose, None), "a cube marked on all faces is seen");
    let tilted = Isometry3::from_parts(
        pose.translation,
        nalgebra::UnitQuaternion::from_scaled_axis(Vector3::x() * 0.3) * facing,
    );
    assert!(w.visible(&tilted, Some(face)), "a side face comes within 80°");
}

#[test]
fn hand_cube_leaves_the_view_when_the_arm_points_far_away() {
    let (s, _clock) = sim(quiet(), 1);
    let h = s.handle();
    let mut cam = s.parts().camera;
    h.set_joints(&kinematics::workspace_centre());
    assert!(cam.observe().unwrap().cube(0).is_some());
    // Arm straight up (pitch -2.0) and swung out (roll -1.3): the hand is high and to the far right.
    h.set_joints(&JointAngles([-2.0, -1.3, 0.0, 0.1, 0.0]));
    assert!(!h.cube_visible(0));
    assert!(cam.observe().unwrap().cube(0).is_none());
}

#[test]
fn tactile_drop_falls_off_with_the_distance_to_the_fingertip() {
    let cfg = quiet();
    let t = cfg.tactile.clone();
    let (s, _clock) = sim(cfg, 5);
    let mut p = s.parts();
    let h = s.handle();
    // Far from everything: the arm at rest, the default cube at the workspace middle.
    let idle = p.tactile.read().unwrap();
    let baseline_read = idle.baseline.clone().unwrap();
    assert_eq!(idle.filtered.len(), 12);
    for (ch, f) in idle.filtered.iter().enumerate() {
        assert!((600.0..=750.0).contains(f), "channel {ch} at {f}");
        // The reported baseline is the 10-bit value with its 2 low bits dropped.
        assert!(*f - baseline_read[ch] >= 0.0 && *f - baseline_read[ch] < 4.0);
    }
    // Channel 1 (finger 0, middle sensor, on the back of the hand). Poke from outside along +z.
    let sensor = h.tactile_sensor_positions()[1];
    let mut drops = Vec::new();
    for d in [0.0, 0.002, 0.005, 0.01, 0.02, 0.05] {
        p.scene
            .poke([sensor[0], sensor[1], sensor[2] + t.poke_radius + d])
            .unwrap();
        let r = p.tactile.read().unwrap();
        let drop = idle.filtered[1] - r.filtered[1];
        let expected = (t.touch_amplitude * (-d / t.falloff).exp()).round();
        assert!(
            (drop - expected).abs() <= 1.0,
            "d = {d}: drop {drop}, expected {expected}"
        );
        drops.push(drop);
    }
    assert!(drops.windows(2).all(|w| w[0] > w[1] || w[1] == 0.0), "{drops:?}");
    // Channel 7 (finger 2, on the palm side, 6 cm away) does not feel it.
    let r = p.tactile.read().unwrap();
    assert_eq!(r.filtered[7], idle.filtered[7]);
    p.scene.unpoke().unwrap();
    let r = p.tactile.read().unwrap();
    assert_eq!(r.filtered, idle.filtered);
    assert!(r.seq > idle.seq);
    // Noise is seeded per channel and of the configured size.
    let (s2, _c2) = sim(SimConfig::default(), 5);
    let mut tac = s2.parts().tactile;
    let first = tac.read().unwrap();
    let base = first.baseline.unwrap();
    let mut sq = 0.0;
    for _ in 0..500 {
        let r = tac.read().unwrap();
        sq += r
            .filtered
            .iter()
            .zip(&idle.filtered)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>();
        assert_eq!(r.baseline.as_ref().unwrap(), &base);
    }
    let rms = (sq / (500.0 * 12.0)).sqrt();
    assert!(
        (1.2..1.9).contains(&rms),
        "tactile noise rms {rms} counts (rounding adds ~0.3)"
    );
}

#[test]
fn tactile_feels_a_cube_between_the_fingers_more_when_closed() {
    let (s, clock) = sim(quiet(), 5);
    let mut p = s.parts();
    let h = s.handle();
    let idle = p.tactile.read().unwrap();
    h.set_joints(&kinematics::workspace_centre());
    let open = p.tactile.read().unwrap();
    // The 4 cm cube sits at the gripper centre; the open fingers are 30 mm from the axis: the cube's
    // faces are about 1 cm from the sensors; closed (15 mm) the sensors press into it.
    let open_drop: f64 = idle.filtered.iter().zip(&open.filtered).map(|(a, b)| a - b).sum();
    assert!(open_drop > 12.0 * 5.0, "{open_drop}");
    p.gripper.command(GripperCommand::Inflate).unwrap();
    clock.advance(2.0);
    let closed = p.tactile.read().unwrap();
    for ch in 0..12 {
        let drop = idle.filtered[ch] - closed.filtered[ch];
        assert!(drop >= 119.0, "channel {ch}: {drop}");
    }
}

#[test]
fn pump_inflates_and_deflates_over_the_configured_times() {
    let (s, clock) = sim(quiet(), 1);
    let mut g = s.parts().gripper;
    assert_eq!(g.state().unwrap().pump, PumpState::Idle);
    g.command(GripperCommand::Inflate).unwrap();
    clock.advance(0.75);
    let st = g.state().unwrap();
    assert_eq!(st.pump, PumpState::Inflating);
    assert!((st.inflation - 0.5).abs() < 1e-9, "{}", st.inflation);
    clock.advance(0.80);
    let st = g.state().unwrap();
    assert_eq!((st.pump, st.inflation), (PumpState::Holding, 1.0));
    g.command(GripperCommand::Deflate).unwrap();
    clock.advance(0.5);
    assert!((g.state().unwrap().inflation - 0.5).abs() < 1e-9);
    g.command(GripperCommand::Hold).unwrap();
    clock.advance(5.0);
    let st = g.state().unwrap();
    assert_eq!(st.pump, PumpState::Holding);
    assert!((st.inflation - 0.5).abs() < 1e-9);
    g.command(GripperCommand::Deflate).unwrap();
    clock.advance(0.6);
    assert_eq!(g.state().unwrap().inflation, 0.0);
    assert_eq!(g.state().unwrap().pump, PumpState::Idle);
}

#[test]
fn pump_grasps_only_a_cube_within_the_gripper_and_it_moves_with_the_hand() {
    let (s, clock) = sim(quiet(), 1);
    let mut p = s.parts();
    let h = s.handle();
    // Near miss: the gripper centre 2.5 cm from cube 1.
    let mut miss = kinematics::workspace_centre();
    miss[Joint::RShoulderRoll] += 0.12;
    h.set_joints(&miss);
    let d = dist(
        h.gripper_centre_in_camera(),
        h.cube_in_camera(1).unwrap().position,
    );
    assert!(d > 0.02, "{d}");
    p.gripper.command(GripperCommand::Inflate).unwrap();
    clock.advance(2.0);
    assert_eq!(h.grasped(), None);
    p.gripper.command(GripperCommand::Deflate).unwrap();
    clock.advance(1.5);
    // On target: the cube centre at the gripper centre.
    h.set_joints(&kinematics::workspace_centre());
    p.gripper.command(GripperCommand::Inflate).unwrap();
    clock.advance(1.4);
    assert_eq!(h.grasped(), None, "not grasped before full inflation");
    clock.advance(0.2);
    assert_eq!(h.grasped(), Some(1));
    // Carry it: the cube keeps its place relative to the gripper centre.
    let before = dist(
        h.gripper_centre_in_camera(),
        h.cube_in_camera(1).unwrap().position,
    );
    let mut carry = kinematics::workspace_centre();
    carry[Joint::RShoulderPitch] -= 0.4;
    p.arm.command(&carry).unwrap();
    clock.advance(1.0);
    let moved_to = h.cube_in_camera(1).unwrap().position;
    let after = dist(h.gripper_centre_in_camera(), moved_to);
    assert!((after - before).abs() < 1e-9);
    assert!(dist(moved_to, config::DEFAULT_TARGET_POSITION) > 0.05);
    // Deflating releases it where it is; the arm then moves away without it.
    p.gripper.command(GripperCommand::Deflate).unwrap();
    clock.advance(1.2);
    assert_eq!(h.grasped(), None);
    p.arm.command(&kinematics::workspace_centre()).unwrap();
    clock.advance(1.0);
    assert!(dist(h.cube_in_camera(1).unwrap().position, moved_to) < 1e-9);
}

#[test]
fn scene_control_places_removes_and_refuses_the_hand_cube() {
    let (s, _clock) = sim(quiet(), 1);
    let mut scene = s.parts().scene;
    let e = scene.place_cube(0, Pose::default()).unwrap_err();
    assert!(e.contains("hand cube"), "{e}");
    scene
        .place_cube(7, Pose::new([0.05, 0.02, 0.5], [0.0, 0.3, 0.0]))
        .unwrap();
    let got = s.handle().cube_in_camera(7).unwrap();
    assert!(dist(got.position, [0.05, 0.02, 0.5]) < 1e-12);
    assert!((Vector3::from(got.rotvec) - Vector3::new(0.0, 0.3, 0.0)).norm() < 1e-12);
    scene.remove_cube(7).unwrap();
    let e = scene.remove_cube(7).unwrap_err();
    assert!(e.contains("no cube 7") && e.contains("cubes: 1"), "{e}");
    assert!(scene.poke([f64::NAN, 0.0, 0.0]).is_err());
    assert!(scene
        .place_cube(2, Pose::new([f64::INFINITY, 0.0, 0.5], [0.0; 3]))
        .is_err());
}

#[test]
fn config_files_name_the_file_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sim.toml");
    std::fs::write(
        &path,
        "[arm]\nservo_time_constant = 0.03\n[[scene.cubes]]\nid = 2\nposition = [0.0, 0.1, 0.6]\n",
    )
    .unwrap();
    let c = SimConfig::load(&path).unwrap();
    assert_eq!(c.arm.servo_time_constant, 0.03);
    assert_eq!(c.arm.control_period, 0.01, "unset fields keep their defaults");
    assert_eq!(c.scene.cubes.len(), 1);
    assert_eq!(c.scene.cubes[0].id, 2);

    std::fs::write(&path, "[arm]\nservo_lag = 0.03\n").unwrap();
    let e = SimConfig::load(&path).unwrap_err().to_string();
    assert!(e.contains("sim.toml") && e.contains("servo_lag"), "{e}");

    std::fs::write(&path, "[gripper]\ninflate_time = -1.0\n").unwrap();
    let e = SimConfig::load(&path).unwrap_err().to_string();
    assert!(
        e.contains("sim.toml") && e.contains("gripper.inflate_time") && e.contains("-1"),
        "{e}"
    );

    std::fs::write(&path, "[[scene.cubes]]\nid = 0\nposition = [0.0, 0.1, 0.6]\n").unwrap();
    let e = SimConfig::load(&path).unwrap_err().to_string();
    assert!(e.contains("scene.cubes[0].id") && e.contains("hand cube"), "{e}");

    let e = SimConfig::load(&dir.path().join("missing.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing.toml") && e.contains("cannot read"), "{e}");

    // The defaults survive a round trip through TOML.
    let text = toml::to_string(&SimConfig::default()).unwrap();
    assert_eq!(
        SimConfig::parse(&text, "round trip").unwrap(),
        SimConfig::default()
    );
}

#[test]
fn world_catches_up_lazily_in_whole_steps() {
    let (s, clock) = sim(quiet(), 1);
    let mut arm = s.parts().arm;
    let h = s.handle();
    let mut q = h.joints();
    q[Joint::RElbowYaw] += 0.01;
    arm.command(&q).unwrap();
    // 0.4 ms is less than one 1 ms step: nothing has moved yet.
    clock.advance(0.0004);
    assert_eq!(h.joints()[Joint::RElbowYaw], q[Joint::RElbowYaw] - 0.01);
    clock.advance(0.0007);
    assert!(h.joints()[Joint::RElbowYaw] > q[Joint::RElbowYaw] - 0.01);
    // A long idle stretch costs nothing (the world skips ahead once still) and ends where it should.
    clock.advance(1.0e6);
    assert!((h.joints()[Joint::RElbowYaw] - q[Joint::RElbowYaw]).abs() < 1e-12);
}

#[test]
fn hand_cube_is_seen_over_most_of_the_trained_workspace_and_hidden_by_the_arm_elsewhere() {
    let (s, _clock) = sim(quiet(), 1);
    let h = s.handle();
    // [visible, outside the image, hidden behind the forearm or hand, only the unmarked face towards
    // the camera] over a 7^4 grid of the trained workspace.
    let mut counts = [0usize; 4];
    let mut hidden_pose = None;
    let n = 6;
    let value = |k: usize, i: usize| {
        let (lo, hi) = kinematics::TRAINED_WORKSPACE[k];
        lo + (hi - lo) * i as f64 / n as f64
    };
    for a in 0..=n {
        for b in 0..=n {
            for c in 0..=n {
                for d in 0..=n {
                    h.set_joints(&JointAngles([
                        value(0, a),
                        value(1, b),
                        value(2, c),
                        value(3, d),
                        0.0,
                    ]));
                    let w = h.0.lock().unwrap();
                    let pose = w.cube_in_camera(HAND_CUBE_ID).unwrap();
                    let centre = nalgebra::Point3::from(pose.translation.vector);
                    let reason = if w.config.camera.project(&centre).is_none() {
                        1
                    } else if w.hidden_by_arm(&centre) {
                        2
                    } else if !w.visible(&pose, w.hand_cube_mount_face()) {
                        3
                    } else {
                        0
                    };
                    counts[reason] += 1;
                    if reason == 2 {
                        hidden_pose = Some(w.true_joints());
                    }
                }
            }
        }
    }
    println!(
        "hand cube over the workspace grid: visible, outside image, behind the arm, facing away: {counts:?}"
    );
    assert_eq!(counts[1], 0, "the camera frames the whole trained workspace");
    let total: usize = counts.iter().sum();
    assert!(counts[0] as f64 >= 0.7 * total as f64, "{counts:?}");
    assert!(
        counts[2] > 0,
        "some poses hide the cube behind the arm: {counts:?}"
    );
    // At a pose the grid found hidden, the camera device reports no hand cube.
    let mut cam = s.parts().camera;
    h.set_joints(&hidden_pose.expect("a hidden pose"));
    assert!(cam.observe().unwrap().cube(HAND_CUBE_ID).is_none());
}

/// The shipped webcam configuration is the model's typical webcam, and it parses.
#[test]
fn config_webcam_toml_is_the_typical_webcam() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/webcam.toml");
    let config = SimConfig::load(&path).expect("config/webcam.toml");
    assert_eq!(config.camera.image, crate::ImageModel::webcam());
    // Only the image model differs from the defaults.
    let mut rest = config.clone();
    rest.camera.image = crate::ImageModel::default();
    assert_eq!(rest, SimConfig::default());
}

#[test]
fn image_model_values_out_of_range_are_refused_by_name() {
    for (text, field) in [
        ("[camera.image]\nvignetting = 1.5\n", "camera.image.vignetting"),
        (
            "[camera.image]\njpeg_quality = 101\n",
            "camera.image.jpeg_quality",
        ),
        (
            "[camera.image]\ndistortion = [0.1, 9.0, 0.0, 0.0, 0.0]\n",
            "camera.image.distortion",
        ),
        ("[camera.image]\nnoise = -1.0\n", "camera.image.noise"),
    ] {
        let e = SimConfig::parse(text, "t.toml").expect_err(text).to_string();
        assert!(e.contains(field), "{text}: {e}");
    }
}
