//! End-to-end tests of the TUI: the real binary in a real pseudo-terminal (tmux), driven by keys, with
//! the screen read back through `capture-pane`.

#[path = "common/tmux.rs"]
mod tmux;

use std::process::Command;
use std::time::{Duration, Instant};
use tmux::Tmux;

const T: Duration = Duration::from_secs(20);

#[test]
fn starts_on_the_simulator_estops_resets_and_quits_cleanly() {
    let t = Tmux::start("basic", 100, 30, "");
    // The header shows the devices once the engine's first snapshot arrives.
    t.wait_for_all(&["arm simulator", "e-stop ready"], T);
    // Space latches the e-stop from any screen.
    t.keys(&["3"]);
    t.wait_for("camera view", T);
    t.keys(&["Space"]);
    t.wait_for_all(&["E-STOP LATCHED", "E-STOP: operator pressed space"], T);
    t.keys(&["R"]);
    t.wait_for("e-stop ready", T);
    t.keys(&["?"]);
    t.wait_for("keys (? or esc closes)", T);
    t.keys(&["?"]);
    t.wait_gone("keys (? or esc closes)", T);
    // Esc closes the help as well (and any other overlay: the command line closes on it too).
    t.keys(&["?"]);
    t.wait_for("keys (? or esc closes)", T);
    t.keys(&["Escape"]);
    t.wait_gone("keys (? or esc closes)", T);
    t.keys(&["q"]);
    // The app is gone and the shell's `sleep` runs: the screen is restored (no header left).
    t.wait_gone("e-stop ready", T);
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
    t.wait_for_all(&["babble modulation done", "last modulation babble"], SLOW);
    t.command("train modulation");
    t.wait_for("train modulation done", SLOW);
    t.command("babble ik samples=600");
    t.wait_for_all(&["babble ik done", "last IK babble"], SLOW);
    t.command("train ik epochs=300");
    t.wait_for("train ik done", SLOW);

    // Training screen: loss curves per net, the IK error histograms and the modulation curves.
    t.keys(&["2"]);
    t.wait_for_all(
        &[
            "IK error per joint",
            "(Fig. 3)",
            "(Fig. 2)",
            "ShoulderPitch ±",
            "rmse ",
            // ScaledClock: early stopping (patience 150) may end before epoch 300, so any epoch.
            "ik #",
        ],
        T,
    );

    // Camera screen: the target cube is listed with its pose; enter picks it.
    t.keys(&["3"]);
    t.wait_for_all(&["1 target", "0 hand"], T);
    t.keys(&["Enter"]);
    t.wait_for("> select 1", T);
    t.wait_for("★ 1 target", T);

    // Task screen: grasp straight through; the phases appear as the task enters them.
    t.keys(&["5", "g"]);
    t.wait_for("grasp started", T);
    t.wait_for("phases reach", SLOW);
    let s = t.wait_until(SLOW, "the grasp's end", |s| {
        s.contains("task finished") || s.contains("task failed")
    });
    // At --sim-speed 200 (ScaledClock) babbling, training and so the grasp vary between runs: whether it
    // holds is the seeded headless tests' business. This one checks the screen tells the end either way:
    // the phases it went through (at least the reach), and a reason when it failed.
    assert!(s.contains("phases reach"), "no phases line:\n{s}");
    if s.contains("task finished") {
        assert!(
            s.contains("task finished: holding"),
            "finished without holding the cube:\n{s}"
        );
        assert!(s.contains("reach → servo → grasp → holding"), "{s}");
        assert!(s.contains("pump simulator pump holding"), "{s}");
    } else {
        let reason = s
            .split_once("task failed: ")
            .map(|(_, r)| r.lines().next().unwrap_or("").trim())
            .unwrap_or("");
        assert!(!reason.is_empty(), "a failed grasp must say why:\n{s}");
        eprintln!("grasp failed (allowed at --sim-speed 200): {reason}");
    }
    t.keys(&["q"]);
    t.wait_gone("e-stop ready", T);
}

/// Closing the terminal under the app (an SSH drop, a closed tmux pane) hangs the tty up: the app must
/// latch the e-stop and exit rather than spin on the dead terminal.
#[test]
fn a_closed_terminal_ends_the_app() {
    let t = Tmux::start("hangup", 100, 30, "");
    t.wait_for("e-stop ready", T);
    let shell = String::from_utf8_lossy(
        &t.tmux(&["list-panes", "-t", &t.session, "-F", "#{pane_pid}"])
            .stdout,
    )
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
    let _ = t.tmux(&["kill-session", "-t", &t.session]);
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

/// The commanded angle of `joint` in the Babbling screen's joints table (`RElbowRoll  45.7  45.8 ...`).
fn commanded_deg(screen: &str, joint: &str) -> Option<f64> {
    // The table's row: the name followed by two numbers (the header's "JOG RElbowRoll +" is not).
    screen.lines().find_map(|line| {
        let rest = &line[line.find(joint)? + joint.len()..];
        let mut words = rest.split_whitespace();
        let _measured: f64 = words.next()?.parse().ok()?;
        words.next()?.parse().ok()
    })
}

/// Hold-to-move in a terminal that does not report key releases (tmux): the held key is a stream of
/// presses (sent here every 40 ms, as a keyboard's auto-repeat), the joint moves and the header says a
/// jog runs; when the presses stop the engine's lease runs out and the arm stops.
#[test]
fn a_held_jog_key_moves_the_joint_and_it_stops_when_the_repeats_stop() {
    let t = Tmux::start("jog", 160, 48, "");
    let s = t.wait_for_all(&["arm simulator", "RElbowRoll", "release = repeat timeout"], T);
    assert!(
        s.contains("▶RElbowRoll"),
        "the elbow roll is the jog joint at start:\n{s}"
    );
    let s = t.wait_until(T, "a commanded RElbowRoll angle", |s| {
        commanded_deg(s, "RElbowRoll").is_some()
    });
    let start = commanded_deg(&s, "RElbowRoll").unwrap();
    // Toward the middle of its range (2..89°), so the travel is not cut by the limit.
    let key = if start > 45.0 { "-" } else { "+" };
    let holding = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let repeat = {
        let holding = holding.clone();
        let session = t.session.clone();
        std::thread::spawn(move || {
            while holding.load(std::sync::atomic::Ordering::SeqCst) {
                let _ = Command::new("tmux")
                    .args(["-L", &session, "send-keys", "-t", &session, "-l", key])
                    .output();
                std::thread::sleep(Duration::from_millis(40));
            }
        })
    };
    t.wait_for(&format!("JOG RElbowRoll {key}"), T);
    let moved = t.wait_until(T, "RElbowRoll to move 5°", |s| {
        commanded_deg(s, "RElbowRoll").is_some_and(|a| (a - start).abs() >= 5.0)
    });
    let moved_deg = commanded_deg(&moved, "RElbowRoll").unwrap();
    assert_eq!(moved_deg > start, key == "+", "{start} -> {moved_deg} on {key}");
    holding.store(false, std::sync::atomic::Ordering::SeqCst);
    repeat.join().unwrap();
    // The presses stopped: the lease runs out, the jog ends and the joint stays where it stopped.
    let stopped = t.wait_until(T, "the jog to end", |s| {
        !s.contains("JOG RElbowRoll") && s.contains("jog done")
    });
    let at_stop = commanded_deg(&stopped, "RElbowRoll").unwrap();
    std::thread::sleep(Duration::from_secs(1));
    let later = commanded_deg(&t.settled(), "RElbowRoll").unwrap();
    assert!(
        (later - at_stop).abs() < 0.15,
        "moved on after the stop: {at_stop} -> {later}"
    );
    // The other joints did not move.
    for j in ["RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RWristYaw"] {
        let (a, b) = (commanded_deg(&s, j), commanded_deg(&stopped, j));
        assert!(a.is_some() && a == b, "{j}: {a:?} -> {b:?}");
    }
    // k picks the previous joint, shown at once.
    t.keys(&["k"]);
    t.wait_for("▶RElbowYaw", T);
    t.keys(&["q"]);
    t.wait_gone("e-stop ready", T);
}

/// The shipped example sessions (sessions/grasp holds models that grasp).
const SESSIONS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../sessions");

/// Text each screen (tabs 1-6) must show at `width`: its own title or figures, and the joints by their
/// short names with the legend at 80 columns, by their full names at 160.
fn screen_texts(width: u16, grasping: bool) -> Vec<(&'static str, Vec<&'static str>)> {
    let narrow = width < 100;
    let babbling = if grasping {
        vec!["data and models", "inverse model: trained"]
    } else {
        vec!["data and models", "babble modulation: ", "kept "]
    };
    let mut screens = vec![
        ("1", babbling),
        ("2", vec!["loss (RMSE per epoch)"]),
        // The hand cube may be out of view (where the grasp waits, it is); the target is not.
        ("3", vec!["cubes (age", "1 target"]),
        ("4", vec!["tactile #", "touch "]),
        (
            "5",
            if grasping {
                vec!["grasp · phase reach · waiting for step", "Δθ°", "reach", "total"]
            } else {
                vec!["no task (babble modulation running)"]
            },
        ),
        ("6", vec!["live session: no recording is being replayed"]),
    ];
    if narrow {
        screens[0]
            .1
            .extend(["▶ER", "SP RShoulderPitch  SR RShoulderRoll"]);
        screens[2].1.push("position cm / rotvec °");
        screens[4].1.push("SP RShoulderPitch");
        if grasping {
            screens[4].1.push("│SP ");
        }
    } else {
        screens[0].1.extend(["▶RElbowRoll", "│ RShoulderPitch "]);
        screens[2].1.push("rotvec °");
        if grasping {
            screens[4].1.push("│RShoulderPitch ");
        }
    }
    screens
}

/// Every screen at one size, first while a modulation babble runs, then while a grasp (of the shipped
/// models, in step mode so it waits on the screen) runs; then the grasp is run to its end.
fn every_screen_during_a_babble_and_a_grasp(name: &str, width: u16, height: u16) {
    let t = Tmux::start(
        name,
        width,
        height,
        &format!("--sim-speed 50 --sessions-dir {SESSIONS}"),
    );
    // A newcomer's first look: how to grasp at once, and how long babbling takes at this speed.
    let s = t.wait_for_all(&["arm simulator", "nothing learned yet.", "shipped models"], T);
    assert!(s.contains("--sim-speed 50") && s.contains("(estimate"), "{s}");
    // Long enough to visit every screen while it runs (16 s at full pace), cancelled after.
    t.command("babble modulation samples=1000");
    t.wait_for("babble modulation: ", T);
    for (tab, wants) in screen_texts(width, false) {
        t.keys(&[tab]);
        t.wait_for_all(&wants, T);
    }
    let s = t.settled();
    assert!(
        s.contains("babble modulation"),
        "the babble ended before the visit did:\n{s}"
    );
    t.keys(&["x"]);
    t.wait_for("babble modulation cancelled", T);
    // The shipped models, the target picked on the camera screen, a grasp one step at a time.
    t.command(&format!("load {SESSIONS}/grasp"));
    t.wait_for("load done", T);
    t.keys(&["3"]);
    t.wait_for("1 target", T);
    t.keys(&["Enter"]);
    t.wait_for("> select 1", T);
    t.keys(&["5", "G"]);
    t.wait_for("waiting for step", SLOW);
    for (tab, wants) in screen_texts(width, true) {
        t.keys(&[tab]);
        t.wait_for_all(&wants, T);
    }
    // Straight on to the end: the task screen says how it ended (at --sim-speed 50 the outcome is not
    // this test's business, see whole_job_babble_train_pick_grasp_quit).
    t.keys(&["5", "r"]);
    let s = t.wait_until(SLOW, "the grasp's end", |s| {
        s.contains("task finished") || s.contains("task failed")
    });
    assert!(s.contains("phases reach"), "{s}");
    t.keys(&["q"]);
    t.wait_gone("e-stop ready", T);
}

#[test]
fn every_screen_at_80x24_during_a_babble_and_a_grasp() {
    every_screen_during_a_babble_and_a_grasp("screens80", 80, 24);
}

#[test]
fn every_screen_at_160x48_during_a_babble_and_a_grasp() {
    every_screen_during_a_babble_and_a_grasp("screens160", 160, 48);
}
