//! Fault injection on the simulator, through the real binary: the simulator's `fault ...` command breaks
//! one of its own devices at a chosen clock time, in the middle of a motion, and the test checks that the
//! arm stops and the operator is told why (issue #10 point 4). The same faults on the real drivers' peers
//! are tested with those drivers: a NAO that vanishes or stalls (tests/arm_nao_cli.rs), a tactile board
//! whose link carries garbage bytes or goes silent (tests/tactile_cli.rs). A board whose frames pass the
//! CRC but carry garbage readings is the simulator's `fault tactile garbage`, here.

use serde_json::Value;
use std::path::{Path, PathBuf};

mod common;
use common::{bin, text};

/// Run `lines` as a script with `--json`; (exit success, events, stderr).
fn run_script(lines: &str) -> (bool, Vec<Value>, String) {
    let dir = tempfile::tempdir().unwrap();
    let script = dir.path().join("faults.txt");
    std::fs::write(&script, lines).unwrap();
    let o = bin()
        .arg("--sessions-dir")
        .arg(dir.path())
        .arg("run")
        .arg(&script)
        .arg("--json")
        .output()
        .unwrap();
    let events = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}\n{}", text(&o))))
        .collect();
    (o.status.success(), events, text(&o))
}

fn of<'a>(events: &'a [Value], kind: &str) -> Vec<&'a Value> {
    events.iter().filter(|e| e["event"] == kind).collect()
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn arm_link_lost_mid_move_latches_the_estop_and_says_why() {
    let (ok, events, out) = run_script("fault arm lose after=0.3\nmove 0.5,-0.3,1.0,0.8,0 speed=0.2\n");
    assert!(!ok, "the script must fail: {out}");
    // The move was under way (a 0.2-speed move of this size takes seconds), then the link went.
    let estops = of(&events, "e_stop");
    assert_eq!(estops.len(), 1, "{out}");
    let reason = estops[0]["reason"].as_str().unwrap();
    assert!(
        reason.contains("arm lost") && reason.contains("link lost"),
        "{reason}"
    );
    let t = estops[0]["time"].as_f64().unwrap();
    assert!(
        (0.3..0.35).contains(&t),
        "e-stop at {t} s of clock time, fault at 0.3 s: {out}"
    );
    // The move never finished, and the script's failure names the e-stop and its cause.
    assert!(of(&events, "job_finished").is_empty(), "{out}");
    let failed = of(&events, "script_failed");
    let why = failed[0]["reason"].as_str().unwrap();
    assert!(
        why.contains("e-stop is latched") && why.contains("link lost"),
        "{why}"
    );
}

#[test]
fn frozen_camera_stops_babbling_and_no_sample_pairs_joints_with_a_stale_pose() {
    let (ok, events, out) = run_script("fault camera freeze after=3\nbabble ik samples=40\n");
    assert!(!ok, "the script must fail: {out}");
    let failed = of(&events, "job_failed");
    assert_eq!(failed.len(), 1, "{out}");
    let reason = failed[0]["reason"].as_str().unwrap();
    assert!(reason.contains("its poses are not used"), "{reason}");
    // The camera froze on its first image at or after 3 s; every sample kept is from before that, and the
    // job stopped at the first stale image rather than babble on blind.
    let samples = of(&events, "babble_sample");
    assert!(!samples.is_empty(), "samples before the freeze are kept: {out}");
    let frozen_at: f64 = reason
        .split("taken at ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("the reason names the image's time: {reason}"));
    assert!(frozen_at >= 3.0, "{reason}");
    for s in &samples {
        let t = s["time"].as_f64().unwrap();
        assert!(
            t <= frozen_at + 1e-6,
            "sample at {t} s after the freeze at {frozen_at} s: {s}"
        );
    }
    assert!(
        of(&events, "e_stop").is_empty(),
        "a stale pose stops the job, not the robot: {out}"
    );
}

#[test]
fn a_camera_late_for_seconds_holds_babbling_with_a_warning_and_it_goes_on_without_a_stale_pose() {
    // A stream that falls behind on a loaded machine (no image for 3 s, then images again): the job
    // waits with a warning instead of failing, and the move in hand gets an image of its own.
    let (ok, events, out) =
        run_script("fault camera freeze after=3\nfault camera thaw after=6\nbabble ik samples=30\n");
    assert!(ok, "a late camera does not fail the job: {out}");
    assert_eq!(of(&events, "job_finished").len(), 1, "{out}");
    let late: Vec<&Value> = of(&events, "warning")
        .into_iter()
        .filter(|w| {
            w["message"]
                .as_str()
                .is_some_and(|m| m.contains("the arm holds and the job waits"))
        })
        .collect();
    assert_eq!(late.len(), 1, "one warning for the one late image: {out}");
    let warned_at = late[0]["time"].as_f64().unwrap();
    assert!((4.0..6.0).contains(&warned_at), "warned at {warned_at} s: {out}");
    let back: Vec<&Value> = of(&events, "info")
        .into_iter()
        .filter(|i| i["message"].as_str().is_some_and(|m| m.contains("going on")))
        .collect();
    assert_eq!(back.len(), 1, "{out}");
    let back_at = back[0]["time"].as_f64().unwrap();
    assert!(
        (6.0..6.2).contains(&back_at),
        "images again at {back_at} s: {out}"
    );
    // No sample was taken between the freeze and the thaw: the frozen image was never used.
    for s in of(&events, "babble_sample") {
        let t = s["time"].as_f64().unwrap();
        assert!(
            !(3.0 + 1e-6..6.0).contains(&t),
            "sample at {t} s while frozen: {s}"
        );
    }
    assert_eq!(of(&events, "babble_sample").len(), 30, "{out}");
}

#[test]
fn camera_frozen_during_a_reach_is_caught_when_the_hand_is_looked_at() {
    // A pose babbling saw (the first sample of the shipped grasp session), so the reach is one the models
    // know; the camera freezes while the arm is on its way.
    let models = repo().join("sessions/grasp");
    let script = format!(
        "load {}\nfault camera freeze after=0.05\n\
         reach pose=-0.0264,-0.0125,0.6156,0.4649,-0.1208,0.3966\n",
        models.display()
    );
    let (ok, events, out) = run_script(&script);
    assert!(!ok, "the script must fail: {out}");
    // The arm went (the plan was made and the move ran) ...
    assert_eq!(of(&events, "reach_planned").len(), 1, "{out}");
    // ... and the result was not measured on the frozen image.
    assert!(of(&events, "reach_result").is_empty(), "{out}");
    let failed = of(&events, "job_failed");
    assert_eq!(failed.len(), 1, "{out}");
    let reason = failed[0]["reason"].as_str().unwrap();
    assert!(reason.contains("its poses are not used"), "{reason}");
}

#[test]
fn frozen_camera_stops_a_grasp_before_the_arm_moves_to_a_stale_target() {
    // The camera froze long ago (its one image is from the start): the task refuses to aim at it.
    let models = repo().join("sessions/grasp");
    let script = format!(
        "load {}\nfault camera freeze\nwait 1\ngrasp target=1\n",
        models.display()
    );
    let (ok, events, out) = run_script(&script);
    assert!(!ok, "the script must fail: {out}");
    let failed = of(&events, "job_failed");
    assert_eq!(failed.len(), 1, "{out}");
    let reason = failed[0]["reason"].as_str().unwrap();
    assert!(reason.contains("the camera looks frozen"), "{reason}");
    assert!(
        of(&events, "task_planned").is_empty(),
        "nothing was planned, so nothing moved: {out}"
    );
}

#[test]
fn a_tactile_board_sending_garbage_never_moves_the_servo_nor_inflates_and_says_why() {
    // Garbage from the start: short frames, non-finite readings, readings past full scale, in turn. The
    // reach needs only the camera and goes; the servo must not take one step on such frames.
    let models = repo().join("sessions/grasp");
    let script = format!(
        "load {}\nfault tactile garbage\ngrasp target=1\n",
        models.display()
    );
    let (ok, events, out) = run_script(&script);
    assert!(!ok, "the script must fail: {out}");
    let planned: Vec<&str> = of(&events, "task_planned")
        .iter()
        .map(|e| e["action"].as_str().unwrap_or(""))
        .collect();
    assert!(
        planned.iter().all(|a| *a == "reach"),
        "only reaches, no servo step or inflation: {planned:?}"
    );
    let failed = of(&events, "job_failed");
    assert_eq!(failed.len(), 1, "{out}");
    let reason = failed[0]["reason"].as_str().unwrap();
    assert!(reason.contains("could not be trusted"), "{reason}");
    assert!(
        reason.contains("not a finite number") || reason.contains("saturated"),
        "{reason}"
    );
    // Every kind of garbage was reported as it came, each naming its frame.
    let warnings: Vec<&str> = of(&events, "warning")
        .iter()
        .filter_map(|e| e["message"].as_str())
        .collect();
    assert!(
        warnings.iter().any(|w| w.contains("7 channels, expected 12")),
        "{warnings:?}"
    );
    assert!(
        warnings
            .iter()
            .any(|w| w.contains("not moving on an untrusted tactile frame")),
        "{warnings:?}"
    );
}

#[test]
fn a_thawed_camera_and_a_restored_arm_work_again() {
    let (ok, events, out) = run_script(
        "fault tactile garbage\nfault tactile clear\n\
         fault camera freeze\nfault camera thaw\nfault arm lose\nfault arm restore\n\
         move 0.2,-0.2,1.0,0.6,0 speed=0.3\nexpect devices.arm_link == connected\n",
    );
    assert!(ok, "{out}");
    assert_eq!(of(&events, "job_finished").len(), 1, "{out}");
}

#[test]
fn bad_fault_lines_are_named_with_the_script_line() {
    let (ok, _, out) = run_script("fault camera melt\n");
    assert!(!ok);
    assert!(
        out.contains("faults.txt:1") && out.contains("unknown fault (known: camera freeze"),
        "{out}"
    );
    let (ok, _, out) = run_script("fault arm lose after=-1\n");
    assert!(!ok);
    assert!(out.contains("after=-1"), "{out}");
}

#[test]
fn a_camera_lost_mid_babble_pauses_it_and_it_goes_on_when_the_camera_is_back() {
    let (ok, events, out) =
        run_script("fault camera lose after=3\nfault camera restore after=6\nbabble ik samples=30\n");
    assert!(ok, "the babble survives the outage: {out}");
    let paused = of(&events, "job_paused");
    assert_eq!(paused.len(), 1, "{out}");
    let why = paused[0]["reason"].as_str().unwrap();
    assert!(
        why.contains("simulator camera") && why.contains("link lost"),
        "{why}"
    );
    let t_pause = paused[0]["time"].as_f64().unwrap();
    assert!(
        (3.0..3.5).contains(&t_pause),
        "paused at {t_pause} s, lost at 3 s: {out}"
    );
    let resumed = of(&events, "job_resumed");
    assert_eq!(resumed.len(), 1, "{out}");
    let t_resume = resumed[0]["time"].as_f64().unwrap();
    assert!(
        (6.0..6.1).contains(&t_resume),
        "resumed at {t_resume} s, back at 6 s: {out}"
    );
    assert!(
        of(&events, "device_fault")
            .iter()
            .any(|e| e["device"] == "camera" && e["reason"].as_str().unwrap().contains("link lost")),
        "{out}"
    );
    // Every sample is there once: indices 1..=30 in order, none taken while the camera was away.
    let samples = of(&events, "babble_sample");
    let idx: Vec<u64> = samples.iter().map(|s| s["index"].as_u64().unwrap()).collect();
    assert_eq!(idx, (1..=30).collect::<Vec<_>>(), "{out}");
    for s in &samples {
        let t = s["time"].as_f64().unwrap();
        assert!(
            !(t_pause..t_resume).contains(&t),
            "sample at {t} s while the camera was lost"
        );
    }
    let done = of(&events, "job_finished");
    assert_eq!(done[0]["detail"]["kept"], 30, "{out}");
    assert!(
        of(&events, "e_stop").is_empty(),
        "a lost camera pauses the job, not the robot: {out}"
    );
}
