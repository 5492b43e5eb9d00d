//! `softgrasp eval reach | trajectory | modulation` through the real binary: the JSON shapes, and bad
//! input (a broken targets file, a session folder without models) as clear errors. Small sample counts
//! keep these fast; the paper-sized goal runs are release-mode commands (docs/PERFORMANCE.md).

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

mod common;
use common::{bin, text};

fn json_of(o: &Output) -> Value {
    assert!(o.status.success(), "{}", text(o));
    serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|e| panic!("stdout is not one JSON object: {e}\n{}", text(o)))
}

const SMALL: [&str; 4] = ["--modulation-actions", "150", "--ik-samples", "1500"];

/// A session trained by `eval reach --save` (which babbles and trains first), shared by the tests.
fn session() -> &'static (PathBuf, Value) {
    static S: OnceLock<(PathBuf, Value)> = OnceLock::new();
    S.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap().keep().join("s");
        let o = bin()
            .args([
                "--seed", "5", "eval", "reach", "--trials", "3", "--json", "--save",
            ])
            .arg(&dir)
            .args(SMALL)
            .output()
            .unwrap();
        let v = json_of(&o);
        (dir, v)
    })
}

#[test]
fn eval_reach_json_has_summary_and_one_object_per_trial() {
    let (dir, v) = session();
    let s = &v["summary"];
    for k in ["mean_cm", "median_cm", "max_cm"] {
        assert!(
            s[k].as_f64().is_some_and(|x| x.is_finite() && x >= 0.0),
            "{k}: {v}"
        );
    }
    assert_eq!(s["paper_mean_cm"].as_f64(), Some(0.43));
    assert_eq!(s["paper_max_cm"].as_f64(), Some(2.13));
    let trials = v["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 3);
    for t in trials {
        assert!(
            t["error_cm"].as_f64().is_some() && t["target"]["position"].is_array(),
            "{t}"
        );
    }
    let max = trials
        .iter()
        .map(|t| t["error_cm"].as_f64().unwrap())
        .fold(0.0, f64::max);
    assert!((max - s["max_cm"].as_f64().unwrap()).abs() < 1e-9);
    // Small training set, still a working reach (the paper's max was 2.13 cm).
    assert!(s["mean_cm"].as_f64().unwrap() < 3.0, "{v}");
    assert!(dir.join("models/ik.json").is_file());
}

#[test]
fn eval_reach_with_a_session_and_a_targets_file() {
    let (dir, first) = session();
    let tmp = tempfile::tempdir().unwrap();
    let targets = tmp.path().join("targets.json");
    // The targets of the first run: same models, same targets, so the same kind of error.
    let list: Vec<Value> = first["trials"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["target"].clone())
        .collect();
    std::fs::write(&targets, serde_json::to_string(&list).unwrap()).unwrap();
    let o = bin()
        .args(["eval", "reach", "--json", "--refine", "--session"])
        .arg(dir)
        .arg("--targets")
        .arg(&targets)
        .output()
        .unwrap();
    let v = json_of(&o);
    assert_eq!(v["refine"], Value::Bool(true));
    assert_eq!(v["trials"].as_array().unwrap().len(), 3);
    // Refinement with the camera brings the hand much closer than the small open-loop model does.
    assert!(v["summary"]["mean_cm"].as_f64().unwrap() < 0.5, "{v}");
}

#[test]
fn eval_trajectory_line_reports_runs_a_and_b_per_axis() {
    let (dir, _) = session();
    let o = bin()
        .args(["eval", "trajectory", "line", "--json", "--session"])
        .arg(dir)
        .output()
        .unwrap();
    let v = json_of(&o);
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    assert_eq!(runs[0]["variant"], "A");
    assert_eq!(runs[1]["variant"], "B");
    for r in runs {
        assert_eq!(r["points"].as_array().unwrap().len(), 15);
        assert_eq!(r["end_error_yxz_cm"].as_array().unwrap().len(), 3);
        assert!(r["paper_end_error_yxz_cm"].is_array());
    }
    let o = bin()
        .args(["eval", "trajectory", "square", "--json", "--session"])
        .arg(dir)
        .output()
        .unwrap();
    let v = json_of(&o);
    assert_eq!(v["runs"][0]["points"].as_array().unwrap().len(), 16);
}

#[test]
fn eval_modulation_reports_every_joint() {
    let (dir, _) = session();
    let o = bin()
        .args(["eval", "modulation", "--actions", "10", "--json", "--session"])
        .arg(dir)
        .output()
        .unwrap();
    let v = json_of(&o);
    let m = v["modulation"].as_array().unwrap();
    assert_eq!(m.len(), 4);
    for j in m {
        assert_eq!(j["samples"].as_u64(), Some(10));
        assert!(j["histogram"]["counts"].is_array());
    }
    assert_eq!(v["paper_modulation_rad"].as_f64(), Some(0.0003));
    // 150 actions of babbling already make the joints land within a few milliradians.
    assert!(v["modulation_mean_abs_rad"].as_f64().unwrap() < 0.005, "{v}");
}

#[test]
fn bad_inputs_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let targets = tmp.path().join("targets.json");
    std::fs::write(&targets, "[{\"position\": [0.1, 0.2]}]").unwrap();
    let o = bin()
        .args(["eval", "reach", "--targets"])
        .arg(&targets)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("targets.json") && err.contains("JSON list"),
        "{}",
        text(&o)
    );

    let empty = tmp.path().join("empty-session");
    std::fs::create_dir_all(&empty).unwrap();
    let o = bin()
        .args(["eval", "reach", "--session"])
        .arg(&empty)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("no trained models"), "{}", text(&o));

    let o = bin().args(["eval", "reach", "--trials", "0"]).output().unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--trials"),
        "{}",
        text(&o)
    );
}

/// `eval camera`: one frame's hand-cube error at random arm poses, through the ideal camera and through
/// rendered images (the shipped webcam model is worse than round 1's renderer: it must show).
#[test]
fn eval_camera_measures_one_frames_error_through_each_camera() {
    let run = |args: &[&str]| -> serde_json::Value {
        let o = bin()
            .args(args)
            .args(["eval", "camera", "--poses", "20", "--json"])
            .output()
            .expect("eval camera");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).expect("json")
    };
    let median = |r: &serde_json::Value| r["summary"]["position_median_mm"].as_f64().expect("median");
    let ideal = run(&[]);
    assert_eq!(ideal["summary"]["seen"], 20, "{ideal}");
    assert_eq!(ideal["trials"].as_array().expect("trials").len(), 20);
    assert!(median(&ideal) < 2.5, "{}", ideal["summary"]);
    let rendered = run(&["--camera", "sim-render"]);
    assert!(
        rendered["summary"]["seen"].as_u64().expect("seen") >= 17,
        "{}",
        rendered["summary"]
    );
    assert!(median(&rendered) < 4.0, "{}", rendered["summary"]);
    let webcam = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/webcam.toml");
    let webcam = run(&[
        "--camera",
        "sim-render",
        "--sim-config",
        webcam.to_str().expect("utf8"),
    ]);
    assert!(
        median(&webcam) > median(&rendered),
        "{} vs {}",
        webcam["summary"],
        rendered["summary"]
    );
}
