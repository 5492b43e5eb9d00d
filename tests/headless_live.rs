//! Live headless output through the real binary (issue 17 point 3): `run --json` read line by line over a
//! pipe while it runs, the progress bar on stderr when stderr is a terminal (tmux) and nothing extra when
//! it is a pipe, and `--keep-going`.

#[path = "common/tmux.rs"]
mod tmux;

mod common;
use common::{bin, text};

use serde_json::Value;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::process::{ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Lines long enough to watch in a debug build: 400 CPG actions (1.6 s on an idle machine), then
/// training their nets (4.5 s).
const LONG: &str =
    "babble modulation samples=400 seed=1\ntrain modulation\nexpect learned.modulation_trained == true\n";

fn script(dir: &Path, lines: &str) -> String {
    let p = dir.join("live.txt");
    std::fs::write(&p, lines).unwrap();
    p.display().to_string()
}

/// What a reader of the pipe saw: each stdout line with the time it arrived, when stdout closed, the exit
/// status and stderr.
struct Timed {
    lines: Vec<(Duration, Value)>,
    closed: Duration,
    status: ExitStatus,
    stderr: String,
}

impl Timed {
    fn events(&self) -> Vec<&Value> {
        self.lines.iter().map(|(_, v)| v).collect()
    }

    /// Arrival of the first line of kind `event` (and job or net `name`) that `also` accepts.
    fn first(&self, event: &str, name: &str, also: impl Fn(&Value) -> bool) -> Option<Duration> {
        self.lines
            .iter()
            .find(|(_, v)| v["event"] == event && (v["job"] == name || v["net"] == name) && also(v))
            .map(|(t, _)| *t)
    }

    fn report(&self) -> String {
        let lines: Vec<String> = self
            .lines
            .iter()
            .filter(|(_, v)| v["event"] != "babble_sample" && v["event"] != "training_epoch")
            .map(|(t, v)| format!("{:8.3} s  {v}", t.as_secs_f64()))
            .collect();
        format!(
            "status {:?}, stdout closed at {:.3} s; lines but samples and epochs:\n{}\n--- stderr\n{}",
            self.status,
            self.closed.as_secs_f64(),
            lines.join("\n"),
            self.stderr
        )
    }
}

/// `softgrasp run SCRIPT --json ARGS` with stdout and stderr pipes, stdout read line by line as it comes.
fn run_timed(script: &str, args: &[&str]) -> Timed {
    let start = Instant::now();
    let mut child = bin()
        .args(["run", script, "--json"])
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = child.stderr.take().unwrap();
    let stderr = std::thread::spawn(move || {
        let mut s = String::new();
        err.read_to_string(&mut s).unwrap();
        s
    });
    let mut lines = Vec::new();
    for line in BufReader::new(child.stdout.take().unwrap()).lines() {
        let line = line.unwrap();
        let at = start.elapsed();
        let v: Value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("not JSON ({e}): {line:?}"));
        lines.push((at, v));
    }
    let closed = start.elapsed();
    let status = child.wait().unwrap();
    Timed {
        lines,
        closed,
        status,
        stderr: stderr.join().unwrap(),
    }
}

/// `lines` as the script live.txt through [`run_timed`]: what the reader saw, and its report.
fn run_script(lines: &str, args: &[&str]) -> (Timed, String) {
    let dir = tempfile::tempdir().unwrap();
    let t = run_timed(&script(dir.path(), lines), args);
    let r = t.report();
    (t, r)
}

/// Long enough apart that they were not written in one go at the end of the line.
const APART: Duration = Duration::from_millis(300);

#[test]
fn run_json_streams_progress_and_epochs_while_the_line_runs() {
    let (t, r) = run_script(LONG, &[]);
    assert!(t.status.success(), "{r}");
    let started = t.first("job_started", "babble modulation", |_| true).expect(&r);
    let finished = t.first("job_finished", "babble modulation", |_| true).expect(&r);
    assert!(
        t.closed > started + 4 * APART,
        "the run is too short to tell: {r}"
    );
    // Progress under way (not the last one, 400/400) arrives while the babble runs, well before it ends.
    let progress = t
        .first("job_progress", "babble modulation", |v| v["done"] != v["total"])
        .unwrap_or_else(|| panic!("no job_progress before the end of babbling: {r}"));
    assert!(
        progress + APART < finished,
        "progress came with the line's end: {r}"
    );
    assert!(
        progress + 2 * APART < t.closed,
        "progress came at the process's end: {r}"
    );
    // The training's epochs stream too, before its job_finished.
    let epoch = t
        .first("training_epoch", "modulation.RShoulderPitch", |_| true)
        .expect(&r);
    let trained = t.first("job_finished", "train modulation", |_| true).expect(&r);
    assert!(
        epoch + APART < trained,
        "epochs came with the training's end: {r}"
    );

    // job_progress keeps its keys and counts up.
    let progress: Vec<&(Duration, Value)> = t
        .lines
        .iter()
        .filter(|(_, v)| v["event"] == "job_progress")
        .collect();
    for (_, p) in &progress {
        let mut keys: Vec<&str> = p.as_object().unwrap().keys().map(String::as_str).collect();
        keys.sort();
        assert_eq!(keys, ["done", "event", "job", "time", "total"], "{p}");
    }
    for job in ["babble modulation", "train modulation"] {
        let done: Vec<u64> = progress
            .iter()
            .filter(|(_, p)| p["job"] == job)
            .map(|(_, p)| p["done"].as_u64().unwrap())
            .collect();
        assert!(done.windows(2).all(|w| w[0] < w[1]), "{job}: {done:?}");
    }
    // At a readable rate: besides the babble's own (every 100 samples, and the last), about one a second.
    let paced = progress
        .iter()
        .filter(|(_, p)| !(p["job"] == "babble modulation" && p["done"].as_u64().unwrap() % 100 == 0))
        .count();
    assert!(
        paced as f64 <= t.closed.as_secs_f64() + 1.0,
        "{paced} paced progress events in {:.1} s: {r}",
        t.closed.as_secs_f64()
    );
    // Training has no job_progress of its own: the paced ones say how far it is (epochs done of the
    // most it may take), while it runs.
    let train_progress = t
        .first("job_progress", "train modulation", |v| {
            v["total"].as_u64() > Some(0)
        })
        .unwrap_or_else(|| panic!("no job_progress during the training: {r}"));
    assert!(train_progress + APART < trained, "{r}");
    assert!(t.stderr.is_empty(), "stderr is a pipe: nothing on it: {r}");
}

/// The bar: a pane of its own whose pseudo-terminal is the command's stderr (stdout goes to a file).
#[test]
fn a_bar_is_drawn_on_a_terminal_stderr_and_never_into_stdout() {
    let dir = tempfile::tempdir().unwrap();
    let s = script(dir.path(), LONG);
    let out = dir.path().join("out.jsonl");
    let t = tmux::Tmux::start(
        "bar",
        120,
        10,
        &format!("run {s} --json > {}; echo exited $?", out.display()),
    );
    // The line's job with its count of the total, drawn while it runs.
    let screen = t.wait_until(Duration::from_secs(60), "the babble's bar", |screen| {
        screen.contains("live.txt:1 babble modulation [") && screen.contains("/400 (")
    });
    assert!(!screen.contains("\"event\""), "JSON on the terminal: {screen}");
    let screen = t.wait_for("exited 0", Duration::from_secs(120));
    // Taken off the terminal at the end.
    assert!(!screen.contains(" ["), "the bar was left behind:\n{screen}");
    let stdout = std::fs::read_to_string(&out).unwrap();
    for line in stdout.lines() {
        assert!(
            serde_json::from_str::<Value>(line).is_ok() && !line.contains('\u{1b}'),
            "not a clean JSON line in stdout: {line:?}"
        );
    }
    assert!(stdout.contains("\"job_finished\""), "{stdout}");
}

/// An evaluation that babbles and trains small sets first (12 s in a debug build).
const SMALL_EVAL: &str = "eval reach --trials 3 --modulation-actions 40 --ik-samples 300";

/// What a logged pane was sent, escape sequences and all, once `done` shows in it (or after `timeout`).
fn pane_log(log: &Path, done: &str, timeout: Duration) -> String {
    let start = Instant::now();
    loop {
        let raw = String::from_utf8_lossy(&std::fs::read(log).unwrap_or_default()).into_owned();
        if raw.contains(done) || start.elapsed() > timeout {
            return raw;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The eval commands: the babbling and training phases, then the trials (over in a moment, so looked
/// for in what the pane was sent); the learning commands too, their text on stdout sharing the terminal.
#[test]
fn eval_reach_and_babble_show_their_phases_on_a_terminal() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("pane.log");
    let _t = tmux::Tmux::start_logged("evalbar", 120, 30, &format!("{SMALL_EVAL}; echo exited $?"), &log);
    let raw = pane_log(&log, "exited", Duration::from_secs(300));
    assert!(raw.contains("exited 0"), "{raw}");
    for phase in [
        "eval reach: babble modulation [",
        "eval reach: train modulation [",
        "eval reach: babble ik [",
        "eval reach: train ik [",
        "eval reach: trials [",
    ] {
        assert!(
            raw.contains(phase),
            "no {phase:?} in what the pane was sent:\n{raw}"
        );
    }
    assert!(
        raw.contains("] 3/3 ("),
        "the trials' bar never counted to 3:\n{raw}"
    );
    assert!(raw.contains("trial   2: error"), "{raw}");

    let session = dir.path().join("s");
    let b = tmux::Tmux::start(
        "babblebar",
        120,
        30,
        &format!(
            "babble modulation --samples 400 --session {}; echo exited $?",
            session.display()
        ),
    );
    b.wait_for("babble modulation [", Duration::from_secs(60));
    let screen = b.wait_for("exited 0", Duration::from_secs(120));
    assert!(screen.contains("babble modulation: done"), "{screen}");
    assert!(!screen.contains("/400 ("), "the bar was left behind:\n{screen}");
}

/// `softgrasp ARGS` with stdout and stderr pipes; its stderr, once it succeeded.
fn stderr_of(args: &[&str]) -> String {
    let o = bin().args(args).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn with_stderr_a_pipe_there_is_no_bar_and_nothing_extra() {
    let dir = tempfile::tempdir().unwrap();
    let session = dir.path().join("s").display().to_string();
    let s = session.as_str();
    let eval: Vec<&str> = SMALL_EVAL.split_whitespace().collect();
    let eval_json = [eval.as_slice(), &["--json"]].concat();
    for args in [
        [
            "babble",
            "modulation",
            "--samples",
            "40",
            "--json",
            "--session",
            s,
        ]
        .as_slice(),
        &["train", "modulation", "--json", "--session", s],
        &eval_json,
    ] {
        assert_eq!(stderr_of(args), "", "{args:?}");
    }
    // Text mode: stderr holds what it held before the bar, the job's own progress lines.
    let stderr = stderr_of(&["babble", "modulation", "--samples", "20", "--session", s]);
    assert_eq!(stderr.trim(), "babble modulation: 20/20");
    // An evaluation's phases say how far they are, in lines.
    let stderr = stderr_of(&eval);
    for line in [
        "  babble modulation: 40/40\n",
        "  babble ik: 100/300\n",
        "  babble ik: 300/300\n",
        "  trial   1: error",
    ] {
        assert!(stderr.contains(line), "no {line:?} in\n{stderr}");
    }
    assert!(!stderr.contains('\u{1b}'), "{stderr}");
}

const KEEP_GOING: &str = "wait 0.1\nexpect time < 0\nfrobnicate now\nwait 0.2\nexpect time > 0.25\n";

#[test]
fn keep_going_runs_the_lines_after_a_failure_and_still_fails() {
    let (t, r) = run_script(KEEP_GOING, &["--keep-going"]);
    assert!(!t.status.success(), "{r}");
    let events = t.events();
    let failed: Vec<u64> = events
        .iter()
        .filter(|v| v["event"] == "script_failed")
        .map(|v| v["line"].as_u64().unwrap())
        .collect();
    assert_eq!(failed, [2, 3], "{r}");
    // The lines after the failures ran.
    assert!(
        events
            .iter()
            .any(|v| v["event"] == "command" && v["line"] == "wait 0.2"),
        "{r}"
    );
    assert!(
        events
            .iter()
            .any(|v| v["event"] == "expect_passed" && v["path"] == "time"),
        "{r}"
    );
    let last = events.last().unwrap();
    assert_eq!(last["event"], "script_finished", "{r}");
    assert_eq!(
        (
            &last["lines"],
            &last["failed"],
            &last["failed_lines"],
            &last["complete"]
        ),
        (
            &Value::from(5),
            &Value::from(2),
            &serde_json::json!([2, 3]),
            &Value::from(true)
        ),
        "{r}"
    );
    // Each failure is named as without --keep-going, the bad line with the parser's reason.
    assert!(t.stderr.contains("live.txt:2: expect time < 0"), "{r}");
    assert!(
        t.stderr.contains("live.txt:3: unknown command \"frobnicate\"")
            && t.stderr.contains("in: frobnicate now"),
        "{r}"
    );
    assert!(t.stderr.contains("2 of 5 lines failed: 2, 3"), "{r}");

    // All lines good: success, and the summary says so.
    let (t, r) = run_script("wait 0.1\nexpect time > 0.05\n", &["--keep-going"]);
    assert!(t.status.success(), "{r}");
    assert_eq!(t.events().last().unwrap()["failed"], 0, "{r}");
}

#[test]
fn without_keep_going_the_script_stops_at_the_first_failure() {
    let (t, r) = run_script(KEEP_GOING, &[]);
    assert!(!t.status.success(), "{r}");
    let events = t.events();
    let last = events.last().unwrap();
    assert_eq!(
        (&last["event"], &last["line"]),
        (&Value::from("script_failed"), &Value::from(2)),
        "{r}"
    );
    assert!(
        !events
            .iter()
            .any(|v| v["event"] == "command" && v["line"] == "wait 0.2"),
        "{r}"
    );
    assert_eq!(
        events.iter().filter(|v| v["event"] == "script_failed").count(),
        1,
        "{r}"
    );
    assert!(t.stderr.contains("live.txt:2: expect time < 0"), "{r}");
    assert!(!t.stderr.contains("lines failed"), "{r}");
    // A misspelt flag is clap's error, naming it.
    let o = bin().args(["run", "live.txt", "--keep-goin"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("unexpected argument '--keep-goin'"),
        "{}",
        text(&o)
    );
}
