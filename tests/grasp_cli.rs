//! `softgrasp grasp` and `softgrasp eval grasp | servo` through the real binary: step mode driven from
//! stdin (each plan printed before its action), the JSON shapes of both evaluations, and a broken gripper
//! layout file as a clear error. Small models keep these fast; the goal-sized runs are release-mode
//! commands (docs/PERFORMANCE.md).

use serde_json::Value;
use std::io::Write;
use std::path::PathBuf;
use std::process::Stdio;
use std::sync::OnceLock;

mod common;
use common::{bin, text};

const SMALL: [&str; 4] = ["--modulation-actions", "100", "--ik-samples", "1500"];

/// Models trained once (by `eval servo --save`, which babbles and trains first), shared by the tests;
/// the Fig. 8 report that run printed comes with them.
fn session() -> &'static (PathBuf, Value) {
    static S: OnceLock<(PathBuf, Value)> = OnceLock::new();
    S.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap().keep().join("s");
        let o = bin()
            .args(["--seed", "7", "eval", "servo", "--runs", "2", "--json", "--save"])
            .arg(&dir)
            .args(SMALL)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o));
        let v: Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}\n{}", text(&o)));
        (dir, v)
    })
}

#[test]
fn eval_servo_reports_three_directions() {
    let (_, v) = session();
    let dirs: Vec<&str> = v["summary"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["direction"].as_str().unwrap())
        .collect();
    assert_eq!(dirs, ["above", "right", "left"], "{v}");
    for d in v["summary"].as_array().unwrap() {
        assert_eq!(d["runs"], 2, "{d}");
        assert!(d["moved_toward"].as_u64().unwrap() <= 2);
        assert!(d["toward_mm_mean"].as_f64().is_some_and(f64::is_finite), "{d}");
    }
    assert_eq!(v["runs"].as_array().unwrap().len(), 6);
}

#[test]
fn eval_grasp_json_has_summary_and_trials() {
    let (dir, _) = session();
    let o = bin()
        .args([
            "--seed",
            "3",
            "eval",
            "grasp",
            "--trials",
            "2",
            "--json",
            "--session",
        ])
        .arg(dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let v: Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}\n{}", text(&o)));
    let s = &v["summary"];
    let rate = s["success_rate"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&rate), "{v}");
    assert!(s["servo_steps_median"].as_f64().is_some(), "{v}");
    assert!(s.get("alignment_cm_mean").is_some(), "{v}");
    let trials = v["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 2);
    for t in trials {
        assert!(
            t["success"].is_boolean() && t["cube"]["position"].is_array(),
            "{t}"
        );
    }
}

/// Step mode from stdin: the reach plan (Δθ and α) is printed while the arm waits, `step` runs it, `run`
/// goes straight through to the grasp.
#[test]
fn grasp_step_mode_from_stdin() {
    let (dir, _) = session();
    let mut child = bin()
        .args(["--seed", "4", "grasp", "--step", "--session"])
        .arg(dir)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(b"step\nrun\n").unwrap();
    let o = child.wait_with_output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    let first_plan = out
        .find("step 1 (reach): reach")
        .unwrap_or_else(|| panic!("{}", text(&o)));
    assert!(
        out[first_plan..].lines().next().unwrap().contains("Δθ ["),
        "{}",
        text(&o)
    );
    assert!(out.contains("step 2 ("), "{}", text(&o));
    // Whatever the small models achieve, the task ends cleanly with a summary or a named failure.
    assert!(
        out.contains("grasp: done") || out.contains("grasp: FAILED"),
        "{}",
        text(&o)
    );
}

#[test]
fn abort_from_stdin_leaves_the_task() {
    let (dir, _) = session();
    let mut child = bin()
        .args(["--seed", "4", "grasp", "--step", "--json", "--session"])
        .arg(dir)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(b"abort\n").unwrap();
    let o = child.wait_with_output().unwrap();
    let events: Vec<Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    let planned = events
        .iter()
        .position(|e| e["event"] == "task_planned")
        .expect("a plan");
    let finished = events
        .iter()
        .position(|e| e["event"] == "job_finished" && e["detail"]["phase"] == "aborted")
        .unwrap_or_else(|| panic!("{}", text(&o)));
    assert!(planned < finished);
    // Aborting is not a grasp: the exit status says so.
    assert!(!o.status.success());
}

#[test]
fn broken_layout_file_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("layout.toml");
    std::fs::write(&p, "[servo]\ngain = -1\n").unwrap();
    let o = bin()
        .args(["eval", "servo", "--runs", "1", "--layout"])
        .arg(&p)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("layout.toml") && err.contains("servo.gain"),
        "{}",
        text(&o)
    );
}
