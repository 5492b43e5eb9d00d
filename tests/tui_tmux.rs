//! End-to-end tests of the TUI: the real binary in a real pseudo-terminal (tmux), driven by keys, with
//! the screen read back through `capture-pane`.

use std::process::Command;
use std::time::{Duration, Instant};

struct Tmux {
    session: String,
    _logs: tempfile::TempDir,
}

fn tmux(args: &[&str]) -> std::process::Output {
    Command::new("tmux")
        .args(args)
        .output()
        .expect("tmux must be installed (scripts/install-deps.sh)")
}

impl Tmux {
    fn start(name: &str, width: u16, height: u16, extra: &str) -> Tmux {
        let logs = tempfile::tempdir().unwrap();
        let session = format!("sg-{name}-{}", std::process::id());
        let cmd = format!(
            "SOFTGRASP_LOG_DIR={} {} {extra}; sleep 30",
            logs.path().display(),
            env!("CARGO_BIN_EXE_softgrasp")
        );
        let out = tmux(&[
            "new-session",
            "-d",
            "-s",
            &session,
            "-x",
            &width.to_string(),
            "-y",
            &height.to_string(),
            &cmd,
        ]);
        assert!(
            out.status.success(),
            "tmux new-session: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Tmux { session, _logs: logs }
    }

    fn screen(&self) -> String {
        String::from_utf8_lossy(&tmux(&["capture-pane", "-p", "-t", &self.session]).stdout).into_owned()
    }

    /// Type a `:` command line and run it.
    fn command(&self, line: &str) {
        self.keys(&[":"]);
        // -l: literal text, so words like `Enter` or `Space` in the line are typed, not pressed.
        assert!(tmux(&["send-keys", "-t", &self.session, "-l", line])
            .status
            .success());
        self.keys(&["Enter"]);
    }

    fn keys(&self, keys: &[&str]) {
        let mut args = vec!["send-keys", "-t", &self.session];
        args.extend_from_slice(keys);
        assert!(tmux(&args).status.success());
    }

    /// Wait until the screen shows `text`, or fail with what it shows.
    fn wait_for(&self, text: &str, timeout: Duration) -> String {
        let start = Instant::now();
        loop {
            let s = self.screen();
            if s.contains(text) {
                return s;
            }
            if start.elapsed() > timeout {
                panic!("screen never showed {text:?} within {timeout:?}; it shows:\n{s}");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn resize(&self, w: u16, h: u16) {
        assert!(tmux(&[
            "resize-window",
            "-t",
            &self.session,
            "-x",
            &w.to_string(),
            "-y",
            &h.to_string()
        ])
        .status
        .success());
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = tmux(&["kill-session", "-t", &self.session]);
    }
}

const T: Duration = Duration::from_secs(20);

#[test]
fn starts_on_the_simulator_estops_resets_and_quits_cleanly() {
    let t = Tmux::start("basic", 100, 30, "");
    // The header shows the devices once the engine's first snapshot arrives.
    let s = t.wait_for("arm simulator", T);
    assert!(s.contains("e-stop ready"), "{s}");
    // Space latches the e-stop from any screen.
    t.keys(&["3"]);
    t.wait_for("camera view", T);
    t.keys(&["Space"]);
    let s = t.wait_for("E-STOP LATCHED", T);
    assert!(s.contains("E-STOP: operator pressed space"), "{s}");
    t.keys(&["R"]);
    t.wait_for("e-stop ready", T);
    t.keys(&["?"]);
    t.wait_for("keys (? closes)", T);
    t.keys(&["?"]);
    t.keys(&["q"]);
    // The app is gone and the shell's `sleep` runs: the screen is restored (no header left).
    let start = Instant::now();
    while t.screen().contains("e-stop ready") {
        assert!(start.elapsed() < T, "the app did not quit on q:\n{}", t.screen());
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn resizing_to_40x12_says_too_small_and_recovers() {
    let t = Tmux::start("resize", 100, 30, "");
    t.wait_for("e-stop ready", T);
    t.resize(40, 12);
    t.wait_for("terminal too small", T);
    t.resize(100, 30);
    t.wait_for("e-stop ready", T);
    t.keys(&["q"]);
}

/// Long steps (babbling, training) on a loaded 2-core CI machine.
const SLOW: Duration = Duration::from_secs(90);

/// The whole job as an operator does it, from the keyboard only: babble a small set, train both kinds of
/// network, look at the training figures, pick the target cube on the camera screen, grasp, quit.
#[test]
fn whole_job_babble_train_pick_grasp_quit() {
    let t = Tmux::start("job", 160, 48, "--sim-speed 200");
    t.wait_for("arm simulator", T);
    // A line that is not a command is refused with the parser's reason, and the prompt stays open.
    t.command("babble sideways");
    t.wait_for("babble sideways: ", T);
    t.keys(&["Escape"]);

    t.command("babble modulation samples=30");
    t.wait_for("babble modulation started", T);
    let s = t.wait_for("babble modulation done", SLOW);
    assert!(s.contains("modulation_samples: "), "{s}");
    t.command("train modulation");
    t.wait_for("train modulation done", SLOW);
    t.command("babble ik samples=600");
    t.wait_for("babble ik done", SLOW);
    let s = t.screen();
    assert!(s.contains("ik_samples: "), "{s}");
    t.command("train ik epochs=300");
    t.wait_for("train ik done", SLOW);

    // Training screen: loss curves per net, the IK error histograms and the modulation curves.
    t.keys(&["2"]);
    let s = t.wait_for("IK error per joint", T);
    assert!(s.contains("(Fig. 3)") && s.contains("(Fig. 2)"), "{s}");
    assert!(s.contains("ShoulderPitch ±") && s.contains("rmse "), "{s}");
    assert!(s.contains("ik #300"), "{s}");

    // Camera screen: the target cube is listed with its pose; enter picks it.
    t.keys(&["3"]);
    let s = t.wait_for("1 target", T);
    assert!(s.contains("0 hand"), "{s}");
    t.keys(&["Enter"]);
    t.wait_for("> select 1", T);
    t.wait_for("★ 1 target", T);

    // Task screen: grasp straight through; the phases appear as the task enters them.
    t.keys(&["5", "g"]);
    t.wait_for("grasp started", T);
    t.wait_for("phases reach", SLOW);
    let start = Instant::now();
    let s = loop {
        let s = t.screen();
        if s.contains("task finished") || s.contains("task failed") {
            break s;
        }
        assert!(start.elapsed() < SLOW, "the grasp never ended:\n{s}");
        std::thread::sleep(Duration::from_millis(100));
    };
    // With this small data set the grasp usually ends holding the cube; when it does not, the reason is
    // on the screen (and the test shows it).
    assert!(
        s.contains("task finished: holding"),
        "grasp did not hold the cube:\n{s}"
    );
    assert!(s.contains("reach → servo → grasp → holding"), "{s}");
    assert!(s.contains("pump simulator pump holding"), "{s}");
    t.keys(&["q"]);
    let start = Instant::now();
    while t.screen().contains("e-stop ready") {
        assert!(start.elapsed() < T, "the app did not quit on q:\n{}", t.screen());
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Closing the terminal under the app (an SSH drop, a closed tmux pane) hangs the tty up: the app must
/// latch the e-stop and exit rather than spin on the dead terminal.
#[test]
fn a_closed_terminal_ends_the_app() {
    let t = Tmux::start("hangup", 100, 30, "");
    t.wait_for("e-stop ready", T);
    let shell = String::from_utf8_lossy(&tmux(&["list-panes", "-t", &t.session, "-F", "#{pane_pid}"]).stdout)
        .trim()
        .to_string();
    let children = Command::new("pgrep")
        .args(["-P", &shell])
        .output()
        .expect("pgrep");
    let app: u32 = String::from_utf8_lossy(&children.stdout)
        .lines()
        .next()
        .and_then(|l| l.trim().parse().ok())
        .expect("the app runs under the pane's shell");
    let _ = tmux(&["kill-session", "-t", &t.session]);
    let start = Instant::now();
    while std::path::Path::new(&format!("/proc/{app}")).exists() {
        let stat = std::fs::read_to_string(format!("/proc/{app}/stat")).unwrap_or_default();
        if stat.split_whitespace().nth(2) == Some("Z") {
            break; // exited, waiting to be reaped by init
        }
        assert!(
            start.elapsed() < Duration::from_secs(15),
            "the app {app} still runs after its terminal closed"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}
