//! Foxglove through the real binary (issue #21), checked by readers that share no code with ours:
//! a recorded session decoded by the PyPI `mcap` reader with its protobuf decoder and Foxglove's
//! published schemas (tests/foxglove_check.py), whose transforms must put the hand cube where the
//! detections say; `--foxglove` served to a client speaking Foxglove's WebSocket protocol
//! (tests/foxglove_ws_client.py, PyPI `websockets`) during a headless babble, next to a client sending
//! garbage; loopback only unless asked; `replay SESSION --foxglove`.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{bin, text};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The venv's Python with the Foxglove checkers' packages; missing ones fail the test with the fix.
fn python() -> PathBuf {
    let py = repo().join(".venv/bin/python");
    let ok = Command::new(&py)
        .args([
            "-c",
            "import mcap.reader, mcap_protobuf.decoder, foxglove_schemas_protobuf, websockets",
        ])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "{} lacks mcap / mcap-protobuf-support / foxglove-schemas-protobuf / websockets: run \
         scripts/install-deps.sh",
        py.display()
    );
    py
}

fn checker(script: &str, args: &[&str]) -> (serde_json::Value, Output) {
    let o = Command::new(python())
        .arg(repo().join("tests").join(script))
        .args(args)
        .output()
        .unwrap();
    let v = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{script}: {e}\n{}", text(&o)));
    (v, o)
}

const BABBLE: &str =
    "stiffness 1\nbabble ik samples=50 seed=3\ntrain ik epochs=20\nmove 0.3,-0.6,1.2,0.6,0.0 speed=0.5\n";

fn record(dir: &Path, name: &str, script: &str) -> PathBuf {
    let s = dir.join(format!("{name}.txt"));
    std::fs::write(&s, script).unwrap();
    let o = bin()
        .args([
            "--camera",
            "sim-render",
            "--seed",
            "5",
            "--record",
            name,
            "--sessions-dir",
        ])
        .arg(dir)
        .arg("run")
        .arg(&s)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    dir.join(name).join("session.mcap")
}

#[test]
fn a_recorded_session_decodes_with_foxglove_schemas_and_its_transforms_match_the_detections() {
    let dir = tempfile::tempdir().unwrap();
    let file = record(dir.path(), "fox", BABBLE);
    let f = file.to_str().unwrap();
    // Every channel, JSON and protobuf, through the general reader check.
    let (general, o) = checker("mcap_check.py", &[f]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(general["finished"], true);
    let layout = repo().join("docs/foxglove-layout.json");
    let (report, o) = checker(
        "foxglove_check.py",
        &[f, "--images", "--layout", layout.to_str().unwrap()],
    );
    assert!(o.status.success(), "{}", text(&o));
    // The shipped layout draws this session: all it names but the tactile board, which a babble never
    // reads.
    assert_eq!(
        report["layout_topics_absent"],
        serde_json::json!(["tactile"]),
        "{report}"
    );
    let ch = &report["channels"];
    for (topic, schema) in [
        ("/tf", "foxglove.FrameTransforms"),
        ("/scene", "foxglove.SceneUpdate"),
        ("/camera/image", "foxglove.CompressedImage"),
        ("/camera/annotations", "foxglove.ImageAnnotations"),
        ("/camera/calibration", "foxglove.CameraCalibration"),
        ("log", "foxglove.Log"),
        ("joint_readings", "softgrasp.JointReading"),
    ] {
        assert_eq!(ch[topic]["schema"], schema, "{topic}: {report}");
    }
    // 50 samples: the hand cube was placed through the arm's links most of the times it was seen.
    let e = &report["hand_cube_error_m"];
    assert!(e["n"].as_u64().unwrap() >= 20, "{report}");
    assert!(e["median"].as_f64().unwrap() < 0.01, "{report}");
    assert!(
        report["cube_transforms_matched"].as_u64().unwrap() >= 40,
        "{report}"
    );
    // The check can fail: a hand cube mounted 10 cm elsewhere on the hand does not match the camera.
    let (wrong, o) = checker("foxglove_check.py", &[f, "--cube-offset", "0.1,0.05,0.0"]);
    assert!(!o.status.success(), "{wrong}");
    assert!(
        wrong["problems"]
            .to_string()
            .contains("disagree on the hand cube"),
        "{wrong}"
    );
    // Replay still reads the streams it always read.
    let o = bin().arg("replay").arg(&file).arg("--headless").output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
}

/// Start `softgrasp ARGS`, wait for its `foxglove: serving ws://ADDR` line on stderr, return the child
/// and the URL.
fn serve(args: &[&str]) -> (Child, String) {
    let mut child = bin()
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(rest) = line.strip_prefix("foxglove: serving ") {
                let _ = tx.send(rest.split_whitespace().next().unwrap_or("").to_string());
            }
        }
    });
    let url = rx
        .recv_timeout(Duration::from_secs(60))
        .unwrap_or_else(|_| panic!("softgrasp {args:?} never said where it serves"));
    (child, url)
}

fn client(url: &str, seconds: &str, mode: &str) -> std::thread::JoinHandle<serde_json::Value> {
    let url = url.to_string();
    let (seconds, mode) = (seconds.to_string(), mode.to_string());
    std::thread::spawn(move || {
        let (v, o) = checker(
            "foxglove_ws_client.py",
            &[&url, "--seconds", &seconds, "--mode", &mode],
        );
        assert!(o.status.success(), "{}", text(&o));
        v
    })
}

fn rate(report: &serde_json::Value, topic: &str) -> f64 {
    report["topics"][topic]["rate_hz_clock"].as_f64().unwrap_or(0.0)
}

#[test]
fn the_live_server_serves_a_headless_babble_and_shrugs_off_a_garbage_client() {
    let dir = tempfile::tempdir().unwrap();
    let s = dir.path().join("long.txt");
    // Longer than the clients listen: the run is still babbling when they stop.
    std::fs::write(&s, "stiffness 1\nbabble ik samples=2000 seed=3\n").unwrap();
    let script = s.to_str().unwrap();
    let (mut child, url) = serve(&[
        "--camera",
        "sim-render",
        "--seed",
        "5",
        "run",
        script,
        "--foxglove",
        "127.0.0.1:0",
    ]);
    assert!(url.starts_with("ws://127.0.0.1:"), "{url}");
    let garbage = client(&url, "6", "garbage");
    let flood = client(&url, "6", "flood");
    let good = client(&url, "6", "subscribe");
    let (good, garbage, flood) = (
        good.join().unwrap(),
        garbage.join().unwrap(),
        flood.join().unwrap(),
    );
    let still_running = child.try_wait().unwrap().is_none();
    let _ = Command::new("kill").arg(child.id().to_string()).status();
    let status = child.wait().unwrap();
    assert!(
        still_running,
        "the run ended while the clients listened: {status:?}"
    );
    assert_eq!(good["subprotocol"], "foxglove.sdk.v1", "{good}");
    assert_eq!(good["errors"], serde_json::json!([]), "{good}");
    for (name, r) in [("subscribed", &good), ("garbage", &garbage)] {
        for t in ["/tf", "/scene", "/camera/image", "joint_readings", "detections"] {
            let topic = &r["topics"][t];
            assert!(
                topic["count"].as_u64().unwrap_or(0) > 0,
                "{name} client got no {t}: {r}"
            );
            assert_eq!(
                topic["count"], topic["decoded"],
                "{name}: {t} payloads that do not decode: {r}"
            );
        }
    }
    // Rates per second of the engine's clock: transforms at up to 30 Hz while the arm moves (1 Hz when
    // it is still), the scene at least once a second, a camera frame at most once a second while the
    // job looks, the arm read every 10 ms control period.
    let tf = rate(&good, "/tf");
    assert!((8.0..=45.0).contains(&tf), "/tf at {tf} Hz: {good}");
    let scene = rate(&good, "/scene");
    assert!((0.8..=12.0).contains(&scene), "/scene at {scene} Hz: {good}");
    let img = rate(&good, "/camera/image");
    assert!((0.2..=1.05).contains(&img), "/camera/image at {img} Hz: {good}");
    let arm = rate(&good, "joint_readings");
    assert!(
        (90.0..=250.0).contains(&arm),
        "joint_readings at {arm} Hz: {good}"
    );
    assert!(flood["sent_garbage"].as_u64().unwrap() > 100, "{flood}");
}

#[test]
fn the_server_binds_loopback_unless_told_otherwise() {
    let dir = tempfile::tempdir().unwrap();
    let s = dir.path().join("s.txt");
    std::fs::write(&s, "stiffness 1\n").unwrap();
    let o = bin()
        .arg("run")
        .arg(&s)
        .args(["--foxglove", "0.0.0.0:0"])
        .output()
        .unwrap();
    assert!(!o.status.success(), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--foxglove 0.0.0.0:0: not a loopback address")
            && err.contains("--foxglove-allow-remote"),
        "{err}"
    );
    let o = bin()
        .arg("run")
        .arg(&s)
        .args(["--foxglove", "0.0.0.0:0", "--foxglove-allow-remote"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("NOT loopback"),
        "{}",
        text(&o)
    );
    let o = bin()
        .arg("run")
        .arg(&s)
        .args(["--foxglove", "nowhere"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--foxglove nowhere: expected HOST:PORT"),
        "{}",
        text(&o)
    );
}

#[test]
fn replay_plays_a_recording_into_the_server() {
    let dir = tempfile::tempdir().unwrap();
    let file = record(dir.path(), "short", "stiffness 1\nbabble ik samples=6 seed=3\n");
    let f = file.to_str().unwrap();
    let start = Instant::now();
    let (mut child, url) = serve(&["replay", f, "--foxglove", "127.0.0.1:0", "--speed", "4"]);
    let r = client(&url, "4", "subscribe").join().unwrap();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "replay --foxglove never finished"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "{status:?}");
    for t in ["/tf", "/scene", "/camera/image", "joint_readings", "detections"] {
        assert!(r["topics"][t]["count"].as_u64().unwrap_or(0) > 0, "no {t}: {r}");
    }
}
