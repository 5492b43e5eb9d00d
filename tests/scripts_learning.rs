//! Headless scripts through the real `softgrasp run`: babbling, training, reaching, saving and loading
//! session folders, and the failures an operator can run into (corrupt or wrong-shaped model files, a
//! torn data file, a target outside the trained workspace).

use softgrasp_engine::joints::JointAngles;
use softgrasp_eval::{hand_cube_at, sim_engine};
use softgrasp_sim::SimConfig;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

mod common;
use common::{bin, copy_dir, text};

fn run_script(script: &str, dir: &Path) -> Output {
    let path = dir.join("script.txt");
    std::fs::write(&path, script).unwrap();
    bin().arg("run").arg(&path).output().unwrap()
}

/// A reachable target: the hand cube's true pose in the camera frame with the arm at `q` (ground truth
/// used only to pick a test target, as the evaluator does).
fn reachable_pose(q: [f64; 5]) -> String {
    let (_engine, handle) = sim_engine(&SimConfig::default(), 1);
    let p = hand_cube_at(&handle, &JointAngles(q));
    let v: Vec<String> = p
        .position
        .iter()
        .chain(&p.rotvec)
        .map(|v| format!("{v:.6}"))
        .collect();
    v.join(",")
}

/// One trained session shared by the tests of this file (babbling + training once).
fn trained_session() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap().keep();
        let session = dir.join("session");
        let target = reachable_pose([0.3, -0.4, 0.9, 0.8, 0.0]);
        let script = format!(
            "save {s}\n\
             babble modulation samples=200 seed=3\n\
             expect learned.modulation_samples >= 600\n\
             train modulation\n\
             expect learned.modulation_trained == true\n\
             babble ik samples=2000 seed=3\n\
             expect learned.ik_samples == 2000\n\
             train ik epochs=200\n\
             expect learned.ik_trained == true\n\
             reach pose={target}\n\
             expect last.error_cm < 2.0\n\
             reach pose={target} refine=true\n\
             expect last.error_cm < 0.5\n\
             save {s}\n",
            s = session.display()
        );
        let o = run_script(&script, &dir);
        assert!(o.status.success(), "{}", text(&o));
        session
    })
}

#[test]
fn babble_train_reach_and_save_a_session() {
    let s = trained_session();
    for f in [
        "models/ik.json",
        "models/modulation-RShoulderPitch.json",
        "models/modulation-RElbowRoll.json",
        "models/learning.json",
        "data/ik.jsonl",
        "data/modulation.jsonl",
    ] {
        assert!(s.join(f).is_file(), "{f} missing in {}", s.display());
    }
    // Every kept sample is on disk, one line each.
    let lines = std::fs::read_to_string(s.join("data/ik.jsonl"))
        .unwrap()
        .lines()
        .count();
    assert_eq!(lines, 2000);
}

#[test]
fn a_loaded_session_reaches_and_continues_babbling_into_the_same_data() {
    let src = trained_session();
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("copy");
    copy_dir(src, &copy);
    let target = reachable_pose([0.5, -0.2, 1.2, 0.6, 0.0]);
    let script = format!(
        "load {c}\n\
         expect learned.ik_samples == 2000\n\
         reach pose={target} refine=true\n\
         expect last.error_cm < 0.5\n\
         babble ik samples=30 seed=9\n\
         expect learned.ik_samples == 2030\n",
        c = copy.display()
    );
    let o = run_script(&script, dir.path());
    assert!(o.status.success(), "{}", text(&o));
    let lines = std::fs::read_to_string(copy.join("data/ik.jsonl"))
        .unwrap()
        .lines()
        .count();
    assert_eq!(lines, 2030, "babbling after `load` appends to the same file");
}

#[test]
fn a_torn_last_line_is_skipped_with_a_warning_and_cut_before_appending() {
    let src = trained_session();
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("copy");
    copy_dir(src, &copy);
    let data = copy.join("data/ik.jsonl");
    let mut text_before = std::fs::read_to_string(&data).unwrap();
    text_before.push_str("{\"pose\":{\"position\":[0.1,");
    std::fs::write(&data, text_before).unwrap();
    let script = format!(
        "load {c}\nexpect learned.ik_samples == 2000\nbabble ik samples=5\nexpect learned.ik_samples == 2005\n",
        c = copy.display()
    );
    let o = run_script(&script, dir.path());
    assert!(o.status.success(), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("incomplete"), "{}", text(&o));
    let reloaded = std::fs::read_to_string(&data).unwrap();
    assert_eq!(reloaded.lines().count(), 2005);
    assert!(reloaded.ends_with('\n'));
}

#[test]
fn corrupt_and_wrong_shaped_models_are_named_errors() {
    let src = trained_session();
    let dir = tempfile::tempdir().unwrap();
    // Corrupt JSON.
    let corrupt = dir.path().join("corrupt");
    copy_dir(src, &corrupt);
    std::fs::write(
        corrupt.join("models/ik.json"),
        "{\"format\": \"softgrasp-mlp\", \"vers",
    )
    .unwrap();
    let o = run_script(&format!("load {}\n", corrupt.display()), dir.path());
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("ik.json") && err.contains("not a valid model file"),
        "{}",
        text(&o)
    );
    // A modulation net (1 input) where the inverse model (6 inputs) belongs.
    let wrong = dir.path().join("wrong");
    copy_dir(src, &wrong);
    std::fs::copy(
        wrong.join("models/modulation-RShoulderPitch.json"),
        wrong.join("models/ik.json"),
    )
    .unwrap();
    let o = run_script(&format!("load {}\n", wrong.display()), dir.path());
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("ik.json") && err.contains("wrong shape"),
        "{}",
        text(&o)
    );
    // A model from another format version.
    let old = dir.path().join("old");
    copy_dir(src, &old);
    let m = std::fs::read_to_string(old.join("models/ik.json")).unwrap();
    let m = m.replacen("\"version\": 1", "\"version\": 0", 1);
    assert!(m.contains("\"version\": 0"));
    std::fs::write(old.join("models/ik.json"), m).unwrap();
    let o = run_script(&format!("load {}\n", old.display()), dir.path());
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("ik.json") && err.contains("version"), "{}", text(&o));
}

#[test]
fn a_target_outside_the_trained_workspace_is_refused_with_its_distance() {
    let src = trained_session();
    let dir = tempfile::tempdir().unwrap();
    let script = format!("load {}\nreach pose=0.5,0.5,0.3,0,0,0\n", src.display());
    let o = run_script(&script, dir.path());
    assert!(!o.status.success(), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("outside the trained workspace") && err.contains("nearest training sample"),
        "{}",
        text(&o)
    );
}

#[test]
fn reaching_without_models_says_what_to_do() {
    let dir = tempfile::tempdir().unwrap();
    let o = run_script("reach pose=0.1,0.1,0.7,0,0,0\n", dir.path());
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("train ik"), "{}", text(&o));
}
