//! End-to-end tests of `softgrasp sim fk` and `softgrasp sim observe`: the real binary, its real output.

use std::process::{Command, Output};

fn softgrasp(args: &[&str]) -> Output {
    let log_dir = std::env::temp_dir().join("softgrasp-sim-cli-test-logs");
    Command::new(env!("CARGO_BIN_EXE_softgrasp"))
        .args(args)
        .env("SOFTGRASP_LOG_DIR", log_dir)
        .output()
        .expect("the softgrasp binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn json(o: &Output) -> serde_json::Value {
    assert!(o.status.success(), "exit {:?}, stderr: {}", o.status, stderr(o));
    serde_json::from_str(stdout(o).trim()).unwrap_or_else(|e| panic!("not JSON ({e}): {}", stdout(o)))
}

fn vec3(v: &serde_json::Value) -> [f64; 3] {
    let a = v.as_array().unwrap_or_else(|| panic!("not an array: {v}"));
    assert_eq!(a.len(), 3, "{v}");
    [0, 1, 2].map(|i| a[i].as_f64().unwrap())
}

#[test]
fn fk_zero_pose_json_puts_the_hand_at_the_published_offsets() {
    // RElbowRoll 0 lies below its limit (2°): the zero pose is geometry only, behind a flag.
    let o = softgrasp(&["sim", "fk", "--joints", "0,0,0,0,0", "--json"]);
    assert!(
        !o.status.success() && stderr(&o).contains("RElbowRoll"),
        "{}",
        stderr(&o)
    );
    let v = json(&softgrasp(&[
        "sim",
        "fk",
        "--joints",
        "0,0,0,0,0",
        "--json",
        "--allow-outside-limits",
    ]));
    // Zero pose: (0.105 + 0.05595 + 0.05775, -0.098 - 0.015, 0.100 - 0.01231), hand parallel to torso.
    let p = vec3(&v["hand"]["position"]);
    let want = [0.2187, -0.113, 0.08769];
    for i in 0..3 {
        assert!(
            (p[i] - want[i]).abs() < 1e-9,
            "hand position {p:?}, want {want:?}"
        );
    }
    let r = vec3(&v["hand"]["rotvec"]);
    assert!(r.iter().all(|x| x.abs() < 1e-12), "{r:?}");
    // The hand cube in the camera frame: in front of the camera (z > 0), within a metre.
    let c = vec3(&v["hand_cube"]["position"]);
    assert!(c[2] > 0.3 && c[2] < 1.0, "{c:?}");
    let cr = vec3(&v["hand_cube"]["rotvec"]);
    assert!(cr.iter().map(|x| x * x).sum::<f64>().sqrt() <= std::f64::consts::PI + 1e-9);

    // The nearest legal pose, RElbowRoll at its limit e = 0.0349066: the forearm and hand offsets
    // (0.05595 + 0.05775, 0, -0.01231) turn about the elbow's z: x = 0.105 + 0.1137 cos e,
    // y = -0.113 + 0.1137 sin e, z = 0.08769.
    let e = 0.0349066f64;
    let v = json(&softgrasp(&[
        "sim",
        "fk",
        "--joints",
        "0,0,0,0.0349066,0",
        "--json",
    ]));
    let p = vec3(&v["hand"]["position"]);
    let want = [0.105 + 0.1137 * e.cos(), -0.113 + 0.1137 * e.sin(), 0.08769];
    for i in 0..3 {
        assert!(
            (p[i] - want[i]).abs() < 1e-9,
            "hand position {p:?}, want {want:?}"
        );
    }
    let r = vec3(&v["hand"]["rotvec"]);
    assert!(
        (r[2] - e).abs() < 1e-12 && r[0].abs() < 1e-12 && r[1].abs() < 1e-12,
        "{r:?}"
    );
}

#[test]
fn fk_arm_down_and_text_table() {
    // ShoulderPitch = π/2 (1.5707963): the arm points down; hand at (-0.01231, -0.113, 0.100 - 0.2187).
    let half_pi = std::f64::consts::FRAC_PI_2.to_string();
    let joints = format!("{half_pi},0,0,0.0349066,0");
    let v = json(&softgrasp(&["sim", "fk", "--joints", &joints, "--json"]));
    let p = vec3(&v["hand"]["position"]);
    // ElbowRoll at its lower limit 0.0349066 bends the forearm slightly; allow for it (< 5 mm).
    assert!(
        (p[0] + 0.01231).abs() < 0.005 && (p[2] - (0.100 - 0.2187)).abs() < 0.005,
        "{p:?}"
    );
    let o = softgrasp(&["sim", "fk", "--joints", "0,0,0,0,0", "--allow-outside-limits"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(
        text.contains("hand frame in the torso frame") && text.contains("21.87"),
        "{text}"
    );
    assert!(text.contains("hand cube in the camera frame"), "{text}");
}

#[test]
fn fk_malformed_joints_fail_with_a_clear_message() {
    let o = softgrasp(&["sim", "fk", "--joints", "0,0,0"]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("expected 5") && e.contains("got 3"), "{e}");
    let o = softgrasp(&["sim", "fk", "--joints", "0,abc,0,0.5,0"]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("RShoulderRoll") && e.contains("abc"), "{e}");
    assert!(!e.contains("panicked"), "{e}");
}

#[test]
fn fk_out_of_limit_angle_names_joint_value_and_limit() {
    let o = softgrasp(&["sim", "fk", "--joints", "0,0,0,1.7,0", "--json"]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("RElbowRoll") && e.contains("1.7000") && e.contains("1.5446"),
        "{e}"
    );
    assert!(stdout(&o).is_empty(), "no JSON on failure: {}", stdout(&o));
    // Negative values work (clap must not take them for flags) and are checked too.
    let o = softgrasp(&["sim", "fk", "--joints", "-2.5,0,0,0.5,0"]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("RShoulderPitch") && e.contains("-2.5000") && e.contains("-2.0857"),
        "{e}"
    );
}

#[test]
fn observe_json_reports_cubes_tactile_and_gripper_and_is_seeded() {
    let v = json(&softgrasp(&["sim", "observe", "--seed", "3", "--json"]));
    assert_eq!(v["seed"], 3);
    let cubes = v["camera"]["cubes"].as_array().expect("camera.cubes");
    let ids: Vec<u64> = cubes.iter().map(|c| c["id"].as_u64().unwrap()).collect();
    assert!(
        ids.contains(&1),
        "the default scene's target cube is seen: {ids:?}"
    );
    for c in cubes {
        let p = vec3(&c["pose"]["position"]);
        assert!(p[2] > 0.0, "in front of the camera: {c}");
        vec3(&c["pose"]["rotvec"]);
    }
    let filtered = v["tactile"]["filtered"].as_array().expect("tactile.filtered");
    let baseline = v["tactile"]["baseline"].as_array().expect("tactile.baseline");
    assert_eq!((filtered.len(), baseline.len()), (12, 12));
    for f in filtered {
        let f = f.as_f64().unwrap();
        assert!(
            (590.0..=760.0).contains(&f),
            "untouched channel near its baseline: {f}"
        );
    }
    assert_eq!(v["gripper"]["pump"], "idle");
    assert_eq!(v["gripper"]["inflation"], 0.0);
    // Same seed, same output; another seed, other noise.
    let again = json(&softgrasp(&["sim", "observe", "--seed", "3", "--json"]));
    assert_eq!(v, again);
    let other = json(&softgrasp(&["sim", "observe", "--seed", "4", "--json"]));
    assert_ne!(v["tactile"], other["tactile"]);
}

#[test]
fn observe_with_the_arm_at_the_cube_shows_the_touch_and_text_mode_reads() {
    // The default target cube sits at the gripper centre when the arm is at the middle of the trained
    // workspace (0.3, -0.4, 0.9, 0.85, 0): the sensors around it read well below their baselines.
    let v = json(&softgrasp(&[
        "sim",
        "observe",
        "--joints",
        "0.3,-0.4,0.9,0.85,0",
        "--json",
    ]));
    let f: Vec<f64> = v["tactile"]["filtered"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let b: Vec<f64> = v["tactile"]["baseline"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let total_drop: f64 = b.iter().zip(&f).map(|(b, f)| b - f).sum();
    assert!(total_drop > 100.0, "drops {total_drop}: {f:?} vs {b:?}");
    let o = softgrasp(&["sim", "observe"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(
        text.contains("camera:") && text.contains("tactile") && text.contains("gripper: pump"),
        "{text}"
    );
    let o = softgrasp(&["sim", "observe", "--joints", "9,0,0,0,0"]);
    assert!(
        !o.status.success() && stderr(&o).contains("RShoulderPitch"),
        "{}",
        stderr(&o)
    );
}
