//! Sessions through the real `softgrasp` binary: `--record` on a headless script, the written file read
//! by an independent reader (PyPI `mcap`, tests/mcap_check.py), `sessions list/inspect`, `replay
//! --headless [--rerun]`, and a recording process killed with SIGKILL mid-run whose file is replayed.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{bin, text};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The venv's Python with the PyPI `mcap` package. Missing: the test fails and says how to fix it.
fn python() -> PathBuf {
    let py = repo().join(".venv/bin/python");
    let ok = Command::new(&py)
        .args(["-c", "import mcap.reader"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "{} cannot import the PyPI `mcap` package: run `{}/.venv/bin/pip install mcap` \
         (or scripts/install-deps.sh)",
        py.display(),
        repo().display()
    );
    py
}

/// Run tests/mcap_check.py on `file`; returns its JSON report and exit status.
fn mcap_check(file: &Path, allow_truncated: bool) -> (serde_json::Value, Output) {
    let mut c = Command::new(python());
    c.arg(repo().join("tests/mcap_check.py")).arg(file);
    if allow_truncated {
        c.arg("--allow-truncated");
    }
    let o = c.output().unwrap();
    let v = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}\n{}", text(&o)));
    (v, o)
}

const SCRIPT: &str = "\
stiffness 1
move 0.5,-0.3,1.0,0.8,0.2 speed=0.3
wait 0.5
move 0.2,-0.5,0.5,1.0,-0.3
wait 1.5
move 0.3,-0.6,1.2,0.6,0.0 speed=0.5
";

fn record(dir: &Path, name: &str, script: &str) -> Output {
    let s = dir.join(format!("{name}.txt"));
    std::fs::write(&s, script).unwrap();
    bin()
        .args(["--seed", "5", "--record", name, "--sessions-dir"])
        .arg(dir)
        .arg("run")
        .arg(&s)
        .output()
        .unwrap()
}

#[test]
fn a_recorded_run_reads_back_in_the_pypi_mcap_reader_and_reruns_identically() {
    let dir = tempfile::tempdir().unwrap();
    let o = record(dir.path(), "moves", SCRIPT);
    assert!(o.status.success(), "{}", text(&o));
    let file = dir.path().join("moves/session.mcap");
    let (report, out) = mcap_check(&file, false);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(report["finished"], true);
    let ch = &report["channels"];
    for (topic, schema) in [
        ("joint_readings", "softgrasp.JointReading"),
        ("joint_commands", "softgrasp.JointCommand"),
        ("operator_commands", "softgrasp.OperatorCommand"),
        ("task_events", "softgrasp.task_events"),
    ] {
        assert_eq!(ch[topic]["schema"], schema, "{topic}: {report}");
        assert_eq!(ch[topic]["schema_encoding"], "jsonschema");
        assert_eq!(ch[topic]["message_encoding"], "json");
    }
    // Six script lines, each one command message, after the `record moves` that --record submits.
    assert_eq!(ch["operator_commands"]["count"], 7, "{report}");
    // Every move runs at 100 Hz for at least 0.2 s and the arm is read every period.
    assert!(ch["joint_commands"]["count"].as_u64().unwrap() > 50, "{report}");
    assert!(
        ch["joint_readings"]["count"].as_u64().unwrap() > ch["joint_commands"]["count"].as_u64().unwrap()
    );
    // 3 move jobs: started and finished, in task_events.
    let meta = &report["metadata"]["softgrasp"];
    assert_eq!(meta["seed"], "5");
    assert_eq!(meta["clock"], "simulated");

    // sessions list / inspect agree with the independent reader.
    let o = bin()
        .args(["sessions", "list", "--sessions-dir"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let listing = String::from_utf8_lossy(&o.stdout);
    assert!(
        listing.contains("moves") && listing.contains("finished"),
        "{listing}"
    );
    let o = bin()
        .args(["sessions", "inspect", "moves", "--json", "--sessions-dir"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for st in s["streams"].as_array().unwrap() {
        let topic = st["stream"].as_str().unwrap();
        assert_eq!(st["messages"], ch[topic]["count"], "{topic}");
    }
    let jobs: Vec<&str> = s["jobs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| j["job"].as_str().unwrap())
        .collect();
    assert_eq!(jobs, ["move", "move", "move"], "{s}");
    assert!(s["duration_s"].as_f64().unwrap() > 2.0);

    // Rerun through the engine on the replayed devices: the same joint commands, bit for bit.
    let o = bin()
        .args([
            "replay",
            "moves",
            "--headless",
            "--rerun",
            "--json",
            "--sessions-dir",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    let last: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    let c = &last["comparison"];
    assert_eq!(c["recorded"], ch["joint_commands"]["count"], "{last}");
    assert_eq!(c["replayed"], c["recorded"], "{last}");
    assert_eq!(c["first_mismatch"], serde_json::Value::Null, "{last}");
}

#[test]
fn a_file_that_is_not_a_recording_gets_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("junk")).unwrap();
    std::fs::write(
        dir.path().join("junk/session.mcap"),
        b"PK\x03\x04 a zip, not a recording",
    )
    .unwrap();
    let o = bin()
        .args(["sessions", "inspect", "junk", "--sessions-dir"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("not an MCAP file") && err.contains("junk/session.mcap"),
        "{}",
        text(&o)
    );
    let o = bin()
        .args(["replay", "junk", "--headless", "--sessions-dir"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("not an MCAP file"),
        "{}",
        text(&o)
    );
    let o = bin()
        .args(["sessions", "list", "--sessions-dir"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("unreadable"),
        "{}",
        text(&o)
    );
}

#[test]
fn a_recording_killed_mid_run_keeps_what_it_had_written_and_replays_it() {
    let dir = tempfile::tempdir().unwrap();
    // Long in simulated time: the engine ticks (and records) every 10 ms of it as fast as it can.
    let script = dir.path().join("long.txt");
    std::fs::write(&script, "stiffness 1\nmove 0.5,-0.3,1.0,0.8,0.2\nwait 3000\n").unwrap();
    let mut child = bin()
        .args(["--record", "killed", "--sessions-dir"])
        .arg(dir.path())
        .arg("run")
        .arg(&script)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let file = dir.path().join("killed/session.mcap");
    // Wait until a few chunks are on disk, then kill -9.
    let start = Instant::now();
    while std::fs::metadata(&file).map(|m| m.len()).unwrap_or(0) < 200_000 {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the recording did not grow"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before it was killed"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL on Unix
    let status = child.wait().unwrap();
    assert!(!status.success());
    let (report, out) = mcap_check(&file, true);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(report["finished"], false, "{report}");
    let readings = report["channels"]["joint_readings"]["count"].as_u64().unwrap();
    assert!(readings > 1000, "{report}");
    // Our reader recovers the same prefix, says what was lost, and a replay plays it to its end.
    let o = bin()
        .args(["sessions", "inspect", "killed", "--json", "--sessions-dir"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(s["finished"], false);
    let w = s["warning"].as_str().unwrap();
    assert!(w.contains("lost") && w.contains("bytes"), "{w}");
    let ours = s["streams"]
        .as_array()
        .unwrap()
        .iter()
        .find(|st| st["stream"] == "joint_readings")
        .unwrap()["messages"]
        .as_u64()
        .unwrap();
    assert!(ours >= readings, "ours {ours}, python {readings}");
    let o = bin()
        .args(["replay", "killed", "--headless", "--json", "--sessions-dir"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("\"line\":\"wait 3000\""), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("lost"),
        "{}",
        text(&o)
    );
}

/// The two example sessions shipped in sessions/ (scripts/make-example-sessions.sh) read back in the
/// independent reader with every stream their runs produce, stay small, and replay to their end.
#[test]
fn the_shipped_example_sessions_read_back_and_replay() {
    let sessions = repo().join("sessions");
    for (name, streams) in [
        (
            "babble-train",
            &[
                "joint_commands",
                "joint_readings",
                "cpg",
                "training",
                "detections",
                "operator_commands",
            ][..],
        ),
        (
            "grasp",
            &[
                "joint_commands",
                "joint_readings",
                "cpg",
                "tactile",
                "pump",
                "detections",
                "task_events",
            ][..],
        ),
    ] {
        let file = sessions.join(name).join("session.mcap");
        let size = std::fs::metadata(&file).unwrap().len();
        assert!(
            size < 6 << 20,
            "{name}: {size} bytes is not small enough for the repo"
        );
        let (report, out) = mcap_check(&file, false);
        assert!(out.status.success(), "{name}: {}", text(&out));
        for s in streams {
            let n = report["channels"][s]["count"].as_u64().unwrap_or(0);
            assert!(n > 0, "{name}: no {s} messages: {report}");
        }
        assert!(
            sessions.join(name).join("models/ik.json").is_file(),
            "{name}: no models"
        );
        let o = bin()
            .args(["replay", name, "--headless", "--json", "--sessions-dir"])
            .arg(&sessions)
            .output()
            .unwrap();
        assert!(o.status.success(), "{name}: {}", text(&o));
        // Rerun: the recorded commands through the engine on the replayed devices, from what was
        // learned before the recording (grasp: the models it was started with), must give the
        // recorded joint commands exactly, and leave the session's files as they were.
        let files_before = session_files(&sessions.join(name));
        let o = bin()
            .args([
                "replay",
                name,
                "--headless",
                "--rerun",
                "--json",
                "--sessions-dir",
            ])
            .arg(&sessions)
            .output()
            .unwrap();
        assert!(o.status.success(), "{name} rerun: {}", text(&o));
        let stdout = String::from_utf8_lossy(&o.stdout);
        let last = stdout.lines().last().unwrap_or_default();
        let c: serde_json::Value =
            serde_json::from_str(last).unwrap_or_else(|e| panic!("{name}: {e}: {last}"));
        let c = &c["comparison"];
        let recorded = c["recorded"].as_u64().unwrap_or(0);
        assert!(recorded > 100, "{name}: {c}");
        assert_eq!(c["replayed"].as_u64(), Some(recorded), "{name}: {c}");
        assert_eq!(c["matching"].as_u64(), Some(recorded), "{name}: {c}");
        assert!(c["first_mismatch"].is_null(), "{name}: {c}");
        assert!(
            !String::from_utf8_lossy(&o.stderr).contains("warning"),
            "{name} rerun: {}",
            text(&o)
        );
        assert!(
            files_before == session_files(&sessions.join(name)),
            "{name}: the rerun changed its files"
        );
    }
}

/// Every file under `dir` with its bytes, sorted by path.
fn session_files(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                todo.push(p);
            } else {
                let bytes = std::fs::read(&p).unwrap();
                out.push((p, bytes));
            }
        }
    }
    out.sort();
    out
}
