//! End-to-end tests of the tactile board through the real `softgrasp` binary: a board emulator speaking the
//! protocol (drivers/tactile/tests/common) on one end of a real pseudo-terminal (a pty pair, or socat for
//! unplug/replug), the binary on the other: `tactile monitor` in JSON and text form, the TUI's Tactile
//! screen with `--tactile PATH` (in tmux), and a headless script that drives the pump.

#[path = "../drivers/tactile/tests/common/mod.rs"]
mod common;
#[path = "common/tmux.rs"]
mod tmux;

use common::{reading, wait_for, Behaviour, Emulator};
use softgrasp_tactile::protocol::{Message, PumpAction};
use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};
use tmux::Tmux;

const BIN: &str = env!("CARGO_BIN_EXE_softgrasp");

/// The binary with stdout read line by line on a thread, each line stamped when it arrived.
struct Running {
    child: Child,
    lines: Receiver<(Instant, String)>,
    stderr: std::thread::JoinHandle<String>,
}

impl Running {
    fn start(args: &[&str]) -> Running {
        let logs = std::env::temp_dir();
        let mut child = Command::new(BIN)
            .args(args)
            .env("SOFTGRASP_LOG_DIR", logs)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("softgrasp runs");
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send((Instant::now(), line)).is_err() {
                    break;
                }
            }
        });
        let mut err = child.stderr.take().unwrap();
        let stderr = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = err.read_to_string(&mut s);
            s
        });
        Running { child, lines, stderr }
    }

    /// The next line, or a failure naming what was awaited.
    fn line(&self, what: &str, timeout: Duration) -> (Instant, String) {
        match self.lines.recv_timeout(timeout) {
            Ok(l) => l,
            Err(RecvTimeoutError::Timeout) => {
                panic!("no output line within {timeout:?} while waiting for {what}")
            }
            Err(RecvTimeoutError::Disconnected) => panic!("softgrasp closed stdout while waiting for {what}"),
        }
    }

    /// Skip lines until one satisfies `f`; returns it and the lines skipped.
    fn until(
        &self,
        what: &str,
        timeout: Duration,
        mut f: impl FnMut(&str) -> bool,
    ) -> ((Instant, String), Vec<String>) {
        let end = Instant::now() + timeout;
        let mut skipped = Vec::new();
        loop {
            let left = end.saturating_duration_since(Instant::now());
            let (t, l) = self.line(what, left.max(Duration::from_millis(1)));
            if f(&l) {
                return ((t, l), skipped);
            }
            skipped.push(l);
        }
    }

    /// Wait for the process to end; its exit status, stderr, and the stdout lines not yet read.
    fn finish(mut self, timeout: Duration) -> (std::process::ExitStatus, String, Vec<String>) {
        let end = Instant::now() + timeout;
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if Instant::now() >= end {
                let _ = self.child.kill();
                panic!("softgrasp did not exit within {timeout:?}");
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let stderr = std::mem::replace(&mut self.stderr, std::thread::spawn(String::new));
        let stderr = stderr.join().unwrap();
        // The reader thread ends at EOF, which follows the exit.
        let rest = self.lines.iter().map(|(_, l)| l).collect();
        (status, stderr, rest)
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        // Our own child, by handle; a test that failed midway must not leave it running.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn json(line: &str) -> serde_json::Value {
    serde_json::from_str(line).unwrap_or_else(|e| panic!("not JSON ({e}): {line}"))
}

/// A `--json` frame object carries exactly the emulator's reading number `seq`.
fn assert_json_frame_is_reading(v: &serde_json::Value) {
    let seq = v["seq"].as_u64().unwrap_or_else(|| panic!("no seq: {v}"));
    let want = reading(seq);
    let filtered: Vec<f64> = want.filtered.iter().map(|&x| x as f64).collect();
    let baseline: Vec<f64> = want.baseline.iter().map(|&x| x as f64).collect();
    let got_f: Vec<f64> = v["filtered"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let got_b: Vec<f64> = v["baseline"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert_eq!(got_f, filtered, "frame {seq} filtered");
    assert_eq!(got_b, baseline, "frame {seq} baseline");
}

fn is_frame(v: &serde_json::Value) -> bool {
    v.get("seq").is_some()
}

#[test]
fn monitor_json_streams_exact_readings_reports_silence_and_recovers() {
    let emu = Emulator::pair(Behaviour::default());
    let run = Running::start(&[
        "tactile",
        "monitor",
        "--port",
        &emu.host_path,
        "--json",
        "--seconds",
        "6",
        "--on-link-loss",
        "hold",
        // Longer than the 150 ms default, so a loaded machine starving the monitor does not count as a
        // loss before the silence this test makes (it asserts exactly one); the silence is timed against it.
        "--tactile-link-timeout",
        "500",
    ]);
    // Live readings: 100 consecutive frames, each exactly what the board sent, nothing lost.
    let mut last_seq = None;
    for _ in 0..100 {
        let (_, l) = run.line("a frame", Duration::from_secs(5));
        let v = json(&l);
        assert!(is_frame(&v), "{l}");
        assert_json_frame_is_reading(&v);
        let seq = v["seq"].as_u64().unwrap();
        if let Some(last) = last_seq {
            assert_eq!(seq, last + 1, "consecutive frames");
        }
        last_seq = Some(seq);
        assert_eq!(
            (v["dropped"].as_u64(), v["corrupt"].as_u64()),
            (Some(0), Some(0)),
            "{l}"
        );
        assert_eq!(v["link"], "connected", "{l}");
    }

    // The board goes silent: the monitor says so after the link timeout (500 ms) plus the pipe.
    emu.set(|b| b.silent = true);
    let silent_at = Instant::now();
    let ((lost_at, lost), _) = run.until("the link-lost line", Duration::from_secs(5), |l| {
        !is_frame(&json(l))
    });
    let noticed = lost_at.duration_since(silent_at);
    let v = json(&lost);
    assert_eq!(v["link"], "lost", "{lost}");
    assert!(v["reason"].as_str().unwrap_or("").contains("silent"), "{lost}");
    eprintln!("monitor reported the silent board after {noticed:?}");
    // Not before the timeout (less one 10 ms frame period: the last frame may have left just before
    // `silent_at`); the upper bound only catches "never" (a loaded machine may delay the monitor a lot).
    assert!(
        noticed >= Duration::from_millis(490)
            && noticed < Duration::from_millis(500) + Duration::from_secs(2),
        "loss reported after {noticed:?}"
    );
    // The monitor told the (mute but maybe listening) board to hold, as asked, when it noticed.
    let hold_on_loss = wait_for(Duration::from_secs(4), || {
        emu.record(|r| {
            r.received
                .iter()
                .any(|(t, m)| {
                    *t >= silent_at && matches!(m, Message::Pump(c) if c.action == PumpAction::Hold)
                })
                .then_some(())
        })
    });
    assert!(hold_on_loss.is_some(), "hold sent on link loss");

    // It comes back: a connected line, then live readings again.
    emu.set(|b| b.silent = false);
    let ((_, back), between) = run.until("the reconnected line", Duration::from_secs(3), |l| {
        !is_frame(&json(l))
    });
    assert!(
        between.is_empty(),
        "no frames while the link is down: {between:?}"
    );
    let v = json(&back);
    assert_eq!(v["link"], "connected", "{back}");
    assert_eq!(
        (v["link_losses"].as_u64(), v["reconnects"].as_u64()),
        (Some(1), Some(1)),
        "{back}"
    );
    for _ in 0..20 {
        let (_, l) = run.line("a frame after the reconnect", Duration::from_secs(2));
        let v = json(&l);
        assert!(is_frame(&v), "{l}");
        assert_json_frame_is_reading(&v);
        assert_eq!(v["link"], "connected");
    }
    // After the new handshake the first pump command was the configured one again.
    let hellos = emu.record(|r| r.hellos) as usize;
    let after = emu.record(|r| r.pumps_after_hello(hellos));
    assert_eq!(
        after.first().map(|c| c.action),
        Some(PumpAction::Hold),
        "{after:?}"
    );
    let (status, stderr, _) = run.finish(Duration::from_secs(30));
    assert!(status.success(), "{stderr}");
    assert!(stderr.contains("1 link losses, 1 reconnects"), "{stderr}");
}

/// `seq N t T s dropped D corrupt C | v0 .. v11` -> (N, D, C, values).
fn parse_text_frame(l: &str) -> Option<(u64, u64, u64, Vec<f64>)> {
    let (head, values) = l.split_once(" | ")?;
    let w: Vec<&str> = head.split_whitespace().collect();
    if w.first() != Some(&"seq") || w.len() != 9 {
        return None;
    }
    let values = values
        .split_whitespace()
        .map(|x| x.parse().ok())
        .collect::<Option<Vec<f64>>>()?;
    Some((w[1].parse().ok()?, w[6].parse().ok()?, w[8].parse().ok()?, values))
}

#[test]
fn monitor_text_shows_dropped_and_corrupt_counts_and_only_intact_frames() {
    // Every 5th tactile frame with a wrong CRC, garbage before every 3rd frame of any type.
    let emu = Emulator::pair(Behaviour {
        corrupt_every: Some(5),
        garbage_every: Some(3),
        ..Behaviour::default()
    });
    let run = Running::start(&[
        "tactile",
        "monitor",
        "--port",
        &emu.host_path,
        "--seconds",
        "2",
        "--tactile-link-timeout",
        "1000",
    ]);
    let mut frames = Vec::new();
    loop {
        match run.lines.recv_timeout(Duration::from_secs(5)) {
            Ok((_, l)) => {
                let f = parse_text_frame(&l).unwrap_or_else(|| panic!("not a frame line: {l:?}"));
                frames.push(f);
            }
            Err(RecvTimeoutError::Disconnected) => break,
            Err(RecvTimeoutError::Timeout) => panic!("monitor stalled after {} frames", frames.len()),
        }
    }
    let (status, stderr, _) = run.finish(Duration::from_secs(30));
    assert!(status.success(), "{stderr}");
    // About 2 s x 100 Hz less the corrupted fifth; a loaded machine may start the stream late.
    assert!(frames.len() > 40, "{} frames in 2 s", frames.len());
    for (seq, _, _, values) in &frames {
        // The emulator corrupts its 5th, 10th, ... tactile frame, i.e. seq 4, 9, 14, ...
        assert_ne!(seq % 5, 4, "corrupted frame {seq} was shown");
        let want: Vec<f64> = reading(*seq).filtered.iter().map(|&x| x as f64).collect();
        assert_eq!(values, &want, "frame {seq}");
    }
    // The counters the operator sees grow with the damage, and never go backwards.
    assert!(frames.windows(2).all(|w| w[1].1 >= w[0].1 && w[1].2 >= w[0].2));
    let (first, last) = (&frames[0], &frames[frames.len() - 1]);
    let span = last.0 - first.0 + 1;
    let missing = span - frames.len() as u64;
    assert!(missing >= span / 5 - 1, "missing {missing} of {span}");
    assert!(
        last.1 - first.1 >= missing - 1,
        "dropped {} -> {}, missing {missing}",
        first.1,
        last.1
    );
    assert!(last.2 >= span / 5, "corrupt count {} for {span} frames", last.2);
    let summary = stderr
        .lines()
        .find(|l| l.contains("frames shown"))
        .unwrap_or_else(|| panic!("{stderr}"));
    assert!(
        summary.contains(&format!("{} frames shown", frames.len())),
        "{summary}"
    );
    assert!(
        !summary.contains(" 0 corrupt") && !summary.contains(" 0 garbage bytes"),
        "{summary}"
    );
}

struct Socat {
    child: Child,
}

impl Socat {
    fn start(host: &Path, board: &Path) -> Socat {
        let child = Command::new("socat")
            .arg(format!("pty,link={},raw,echo=0", host.display()))
            .arg(format!("pty,link={},raw,echo=0", board.display()))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("socat is installed (apt-get install socat)");
        assert!(
            wait_for(Duration::from_secs(3), || (host.exists() && board.exists())
                .then_some(()))
            .is_some(),
            "socat made its links"
        );
        Socat { child }
    }

    /// SIGTERM to our own child, by its pid: socat removes its links as a vanished device node would.
    fn unplug(mut self) {
        let status = Command::new("kill")
            .arg("-TERM")
            .arg(self.child.id().to_string())
            .status()
            .unwrap();
        assert!(status.success());
        self.child.wait().unwrap();
    }
}

impl Drop for Socat {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn monitor_reports_unplug_and_resumes_after_replug() {
    let dir = tempfile::tempdir().unwrap();
    let host = dir.path().join("ttyHOST");
    let board = dir.path().join("ttyBOARD");
    let socat = Socat::start(&host, &board);
    let emu = Emulator::on_path(&board, &host, Behaviour::default());
    // A 1 s link timeout: this test asserts exactly one reconnect, so no spurious loss from load.
    let run = Running::start(&[
        "tactile",
        "monitor",
        "--port",
        &emu.host_path,
        "--seconds",
        "12",
        "--tactile-link-timeout",
        "1000",
    ]);
    for _ in 0..30 {
        let (_, l) = run.line("a frame", Duration::from_secs(5));
        let (seq, dropped, corrupt, values) = parse_text_frame(&l).unwrap_or_else(|| panic!("{l:?}"));
        let want: Vec<f64> = reading(seq).filtered.iter().map(|&x| x as f64).collect();
        assert_eq!(values, want);
        assert_eq!((dropped, corrupt), (0, 0), "{l}");
    }

    socat.unplug();
    // Timed from when socat is gone, as drivers/tactile/tests/link.rs does (the monitor may even have
    // spoken already: saturating). The bound only catches "noticed by the silence timeout, or never".
    let unplugged = Instant::now();
    let ((at, lost), _) = run.until("the link-lost line", Duration::from_secs(5), |l| {
        l.starts_with("link ")
    });
    let noticed = at.saturating_duration_since(unplugged);
    eprintln!("monitor reported the unplug after {noticed:?}: {lost}");
    assert!(
        noticed < Duration::from_secs(2),
        "unplug reported after {noticed:?}"
    );
    assert!(lost.contains("waiting for the board to come back"), "{lost}");

    std::thread::sleep(Duration::from_millis(300));
    let _socat = Socat::start(&host, &board);
    let ((_, back), _) = run.until("the reconnected line", Duration::from_secs(8), |l| {
        l.starts_with("link Connected")
    });
    assert!(back.contains("reconnects 1"), "{back}");
    // The replugged board started from reset: its tactile count began again, values still exact.
    for _ in 0..20 {
        let (_, l) = run.line("a frame after the replug", Duration::from_secs(2));
        let (seq, _, _, values) = parse_text_frame(&l).unwrap_or_else(|| panic!("{l:?}"));
        let want: Vec<f64> = reading(seq).filtered.iter().map(|&x| x as f64).collect();
        assert_eq!(values, want);
    }
    // The first pump command the new board heard was the link-loss one (deflate by default).
    let hellos = emu.record(|r| r.hellos) as usize;
    let after = emu.record(|r| r.pumps_after_hello(hellos));
    assert_eq!(
        after.first().map(|c| c.action),
        Some(PumpAction::Deflate),
        "{after:?}"
    );
    // The monitor ends 12 s after it started (`--seconds 12`): most of that may still be ahead.
    let (status, stderr, _) = run.finish(Duration::from_secs(30));
    assert!(status.success(), "{stderr}");
}

#[test]
fn monitor_without_a_board_fails_with_the_port_named() {
    let run = Running::start(&["tactile", "monitor", "--port", "/nonexistent/ttyBOARD"]);
    let (status, stderr, _) = run.finish(Duration::from_secs(30));
    assert!(!status.success());
    assert!(stderr.contains("/nonexistent/ttyBOARD"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");

    let mute = Emulator::pair(Behaviour {
        silent: true,
        ..Behaviour::default()
    });
    let run = Running::start(&["tactile", "monitor", "--port", &mute.host_path]);
    let (status, stderr, _) = run.finish(Duration::from_secs(30));
    assert!(!status.success());
    assert!(stderr.contains("no version handshake"), "{stderr}");
}

#[test]
fn headless_script_drives_the_boards_pump() {
    let emu = Emulator::pair(Behaviour::default());
    let dir = tempfile::tempdir().unwrap();
    let script = dir.path().join("pump.txt");
    // `wait` runs on the engine's clock, which must be wall time with a real board (the pump inflates in
    // wall time): simulated time would let this script finish at once.
    std::fs::write(&script, "release\nexpect gripper.pump == deflating\nwait 1\n").unwrap();
    let started = Instant::now();
    let run = Running::start(&[
        "--tactile",
        &emu.host_path,
        "--tactile-on-loss",
        "hold",
        // It asserts one handshake: no spurious loss from a loaded machine.
        "--tactile-link-timeout",
        "1000",
        "--sessions-dir",
        dir.path().to_str().unwrap(),
        "run",
        script.to_str().unwrap(),
        "--json",
    ]);
    let (status, stderr, out) = run.finish(Duration::from_secs(40));
    let took = started.elapsed();
    assert!(status.success(), "{status}: {stderr}\n{out:?}");
    assert!(
        took >= Duration::from_secs(1),
        "script with `wait 1` took {took:?}: not wall time\n{stderr}\n{out:?}"
    );
    let events: Vec<serde_json::Value> = out.iter().map(|l| json(l)).collect();
    let released = events
        .iter()
        .find(|e| e["event"] == "job_finished")
        .unwrap_or_else(|| panic!("no job_finished in {out:?}\n{stderr}"));
    assert_eq!(released["detail"]["phase"], "released", "{released}");
    assert!(
        events
            .iter()
            .any(|e| e["event"] == "expect_passed" && e["actual"] == "deflating"),
        "{out:?}"
    );
    assert!(status.success(), "{stderr}");
    // The handshake's link-loss command as configured (hold), then the deflate `release` asked for.
    let pumps = emu.record(|r| r.pumps_after_hello(1));
    let actions: Vec<PumpAction> = pumps.iter().map(|c| c.action).collect();
    assert_eq!(actions.first(), Some(&PumpAction::Hold), "{pumps:?}");
    assert!(actions[1..].contains(&PumpAction::Deflate), "{pumps:?}");
    let hellos = emu.record(|r| {
        r.received
            .iter()
            .filter(|(_, m)| matches!(m, Message::Hello { .. }))
            .count()
    });
    assert_eq!(hellos, 1, "one handshake, no reconnects");
}

// ---- the TUI's Tactile screen, in tmux ----

/// The Tactile screen's frame number (`tactile seq N` or `tactile #N` in its title) and its 12 channel
/// rows in screen order, each ending `F/ B Δ D` (filtered / baseline counts, depth); the labels and bars
/// before them are the screen's business, not this test's.
fn parse_tactile_screen(s: &str) -> Option<(u64, Vec<(f64, f64)>)> {
    let after = s
        .split_once("tactile seq ")
        .or_else(|| s.split_once("tactile #"))?
        .1;
    let digits: String = after.chars().take_while(|c| c.is_ascii_digit()).collect();
    let seq: u64 = digits.parse().ok()?;
    let rows: Vec<(f64, f64)> = s
        .lines()
        .filter_map(|line| {
            // `… 697/ 700 Δ   3`: both numbers are padded to 4 columns.
            let (before, base) = line.rsplit_once('Δ')?.0.trim_end().rsplit_once('/')?;
            let filtered = before.split_whitespace().last()?;
            Some((filtered.parse().ok()?, base.trim().parse().ok()?))
        })
        .collect();
    (rows.len() == 12).then_some((seq, rows))
}

#[test]
fn tui_with_tactile_shows_the_boards_readings_and_link_counters() {
    // Every 7th tactile frame corrupted: the header's counters must show it, the screen must never.
    let emu = Emulator::pair(Behaviour {
        corrupt_every: Some(7),
        ..Behaviour::default()
    });
    let sessions = tempfile::tempdir().unwrap();
    // 4 redraws a second leave most captures whole; a 1 s link timeout keeps load from losing the link.
    let args = format!(
        "--tactile {} --tactile-link-timeout 1000 --fps 4 --sessions-dir {}",
        emu.host_path,
        sessions.path().display()
    );
    let t = Tmux::start("tactile", 200, 50, &args);
    // The header names the board the link handshook with.
    let on = format!("tactile board on {}", emu.host_path);
    t.wait_for_all(&["firmware 9.8.7", &on], Duration::from_secs(20));
    // Screen 4 is Tactile (Babbling, Training, Camera, Tactile, ...).
    t.keys(&["4"]);
    t.wait_until(Duration::from_secs(10), "tactile readings on screen 4", |s| {
        parse_tactile_screen(s).is_some()
    });
    // Several frames, each consistent: the rows are exactly the emulator's reading for the seq shown, and
    // the seq moves on (live, not a stale frame). A capture may be torn by a redraw, so each is a wait for
    // a whole matching frame; a screen that never shows the right values for its seq times out and fails.
    let matches_reading = |seq: u64, rows: &[(f64, f64)]| {
        let want = reading(seq);
        rows.iter()
            .enumerate()
            .all(|(ch, &(f, b))| (f, b) == (want.filtered[ch] as f64, want.baseline[ch] as f64))
    };
    let mut seqs: Vec<u64> = Vec::new();
    for _ in 0..4 {
        let after = seqs.last().copied();
        let s = t.wait_until(
            Duration::from_secs(20),
            &format!("a frame with the emulator's exact reading for its seq, after seq {after:?}"),
            |s| {
                parse_tactile_screen(s)
                    .is_some_and(|(seq, rows)| after.is_none_or(|a| seq > a) && matches_reading(seq, &rows))
            },
        );
        let (seq, _) = parse_tactile_screen(&s).expect("checked by the wait");
        seqs.push(seq);
    }
    // `tactile board on PATH (firmware 9.8.7, protocol 1, 100 Hz; D dropped, C corrupt)` in the header.
    let s = t.settled();
    let counters = s
        .split("100 Hz; ")
        .nth(1)
        .and_then(|r| r.split(')').next())
        .unwrap_or_else(|| panic!("no link counters in the header:\n{s}"));
    let nums: Vec<u64> = counters
        .split(", ")
        .map(|p| {
            p.split(' ')
                .next()
                .and_then(|n| n.parse().ok())
                .unwrap_or_else(|| panic!("{counters}"))
        })
        .collect();
    assert!(
        counters.contains(" dropped, ") && counters.ends_with(" corrupt"),
        "{counters}"
    );
    assert!(nums[1] > 0 && nums[0] >= nums[1] - 1, "{counters}");
    t.keys(&["q"]);
}

#[test]
fn monitor_on_a_terminal_redraws_and_replaces_a_stale_screen_on_link_loss() {
    let emu = Emulator::pair(Behaviour::default());
    let t = Tmux::start(
        "tmon",
        120,
        30,
        // A 1 s link timeout: the test expects exactly one reconnect, so no spurious loss from load.
        &format!(
            "tactile monitor --port {} --tactile-link-timeout 1000",
            emu.host_path
        ),
    );
    let s = t.wait_for_all(
        &["ch11", "Connected", "dropped 0   corrupt 0"],
        Duration::from_secs(10),
    );
    // `chNN filtered / baseline  bar  depth`: exact values of the reading shown.
    let seq: u64 = s
        .split("seq ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .unwrap()
        .parse()
        .unwrap();
    let row = s.lines().find(|l| l.starts_with("ch00")).unwrap();
    let nums: Vec<&str> = row.split_whitespace().collect();
    let want = reading(seq);
    // The screen is redrawn at 10 Hz from one frame, so its seq and rows agree.
    assert_eq!(nums[1], want.filtered[0].to_string(), "{row} at seq {seq}");
    assert_eq!(nums[3], want.baseline[0].to_string(), "{row} at seq {seq}");

    emu.set(|b| b.silent = true);
    // The stale readings are gone.
    t.wait_until(Duration::from_secs(5), "the link loss", |s| {
        s.contains("waiting for the board to come back") && s.contains("link Lost") && !s.contains("ch00")
    });
    emu.set(|b| b.silent = false);
    t.wait_for_all(&["reconnects 1", "Connected", "ch00"], Duration::from_secs(8));
}
