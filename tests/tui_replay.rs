//! End-to-end test of `softgrasp replay SESSION` in the TUI: the real binary in a real pseudo-terminal
//! (tmux) on the shipped grasp session, driven by keys and the `:` command line, screen read back.

#[path = "common/tmux.rs"]
mod tmux;

use std::time::Duration;
use tmux::Tmux;

/// Generous: the engine thread answers within a frame, but a loaded CI machine can stall either side.
const T: Duration = Duration::from_secs(30);

fn grasp_session() -> String {
    format!("{}/../sessions/grasp", env!("CARGO_MANIFEST_DIR"))
}

/// The replay time and the recording's length the header shows (`⏸ paused 2.50/8.29 s ...`): both as
/// printed. The length is read off the screen so that a regenerated session keeps the test true.
fn shown_times(screen: &str) -> (String, String) {
    let line = screen
        .lines()
        .find(|l| l.contains("paused") && l.contains(" s "))
        .unwrap_or_else(|| panic!("no replay time on screen:\n{screen}"));
    let slash = line
        .find('/')
        .unwrap_or_else(|| panic!("no time/length in {line:?}"));
    let now = line[..slash].rsplit(' ').next().unwrap_or_default().to_string();
    let length = line[slash + 1..]
        .split(' ')
        .next()
        .unwrap_or_default()
        .to_string();
    (now, length)
}

fn shown_time(screen: &str) -> f64 {
    let (now, _) = shown_times(screen);
    now.parse().unwrap_or_else(|e| panic!("{now:?}: {e}\n{screen}"))
}

#[test]
fn replay_grasp_session_timeline_pause_seek_step_speed_task_quit() {
    let t = Tmux::start(
        "replay",
        100,
        30,
        &format!("replay --speed 0.25 {}", grasp_session()),
    );
    // The header says whose recording this is instead of live devices.
    t.wait_for_all(&["REPLAY grasp", "watch only: nothing moves", "e-stop ready"], T);
    t.keys(&["6"]);
    let s = t.wait_for_all(
        &["replay · grasp (watch)", "recorded events (6)", "phase servo"],
        T,
    );
    assert!(s.contains("●─") && s.contains("0.00 s"), "no timeline:\n{s}");

    // Pause: the time shown stops. (Played at a quarter speed, so even a stalled machine pauses it
    // before its end; paused at the end would do as well.)
    t.wait_for("▶ playing", T);
    t.keys(&["P"]);
    let s = t.wait_for("paused", T);
    let paused_at = shown_time(&s);
    let (_, len) = shown_times(&s);
    let length: f64 = len
        .parse()
        .unwrap_or_else(|e| panic!("recording length {len:?}: {e}"));
    assert!(
        length > 3.6,
        "the seeks below need a recording over 3.6 s, this one is {len} s"
    );
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(
        shown_time(&t.settled()),
        paused_at,
        "the replay moved while paused"
    );

    // Seek with the command line, step one control period, seek by keys.
    t.command("seek 2.5");
    t.wait_for(&format!("⏸ paused 2.50/{len} s"), T);
    t.keys(&["."]);
    t.wait_for(&format!("⏸ paused 2.51/{len} s"), T);
    t.keys(&["Right"]);
    t.wait_for(&format!("⏸ paused 3.51/{len} s"), T);
    t.keys(&["Left", "Left"]);
    t.wait_for(&format!("⏸ paused 1.51/{len} s"), T);
    t.keys(&[">"]);
    t.wait_for(&format!("■ end (paused) {len}/{len} s"), T);
    t.keys(&["Home"]);
    // Back at the start the events recorded at 0 s are shown again (the history was replayed).
    t.wait_for_all(
        &[&format!("⏸ paused 0.00/{len} s"), "job grasp", "grasp started"],
        T,
    );
    // A time outside the recording is refused with the reason.
    t.command("seek 99");
    t.wait_for("seek 99: outside the recording", T);

    // Speed: it started at 0.25x (--speed); one step up, then down past the slowest.
    t.keys(&["]"]);
    t.wait_for("speed 0.5x", T);
    t.keys(&["[", "["]);
    t.wait_for("speed 0.25x", T);

    // The e-stop works in a replay; engine commands that would fight the recording are refused.
    t.keys(&["Space"]);
    t.wait_for("E-STOP LATCHED", T);
    t.keys(&["R"]);
    t.wait_for("e-stop ready", T);
    t.keys(&["g"]);
    t.wait_for("not during a replay", T);

    // Play to the end fast, then the Task screen shows the recorded phases and outcome.
    t.command("speed 16");
    t.wait_for("speed 16x", T);
    t.keys(&["P"]);
    t.wait_for(&format!("■ end {len}/{len} s"), T);
    t.keys(&["5"]);
    t.wait_for_all(
        &["phases reach → servo → grasp → holding", "task finished: holding"],
        T,
    );
    // The other screens are fed too: the tactile bars and the cube table from the recording.
    t.keys(&["4"]);
    t.wait_for_all(&["tactile #", "palm  6"], T);
    t.keys(&["3"]);
    t.wait_for("1 target", T);

    // Quit restores the terminal: the app's screen is gone and tmux is out of the alternate screen.
    t.keys(&["q"]);
    t.wait_gone("REPLAY grasp", T);
    let alt = t.tmux(&["display-message", "-p", "-t", &t.session, "#{alternate_on}"]);
    assert_eq!(String::from_utf8_lossy(&alt.stdout).trim(), "0");
}

/// A panic on the UI thread restores the terminal (alternate screen left, raw mode and mouse reporting
/// off) before the message prints, so the message is on the normal screen. The debug-build-only switch
/// `SOFTGRASP_TEST_PANIC` (tui/src/app/mod.rs `test_panic`) makes the panic.
#[test]
fn a_panic_on_the_ui_thread_restores_the_terminal_before_it_prints() {
    let t = Tmux::start_with_env(
        "panic-ui",
        100,
        30,
        "SOFTGRASP_TEST_PANIC=ui",
        &format!("replay {}", grasp_session()),
    );
    let s = t.wait_for("test panic on the UI thread", T);
    assert!(!s.contains("REPLAY grasp"), "the app's screen is still up:\n{s}");
    let alt = t.tmux(&["display-message", "-p", "-t", &t.session, "#{alternate_on}"]);
    assert_eq!(String::from_utf8_lossy(&alt.stdout).trim(), "0");
}

/// A panic on the engine thread leaves the screen whole: the UI says the engine stopped (the message is
/// not written over the frame), and prints it once it has quit and restored the terminal.
#[test]
fn a_panic_on_the_engine_thread_keeps_the_screen_and_prints_after_quit() {
    let t = Tmux::start_with_env(
        "panic-engine",
        100,
        30,
        "SOFTGRASP_TEST_PANIC=engine",
        &format!("replay {}", grasp_session()),
    );
    let s = t.wait_for("ENGINE STOPPED", T);
    assert!(
        !s.contains("panicked"),
        "the panic message was written over the UI:\n{s}"
    );
    let alt = t.tmux(&["display-message", "-p", "-t", &t.session, "#{alternate_on}"]);
    assert_eq!(String::from_utf8_lossy(&alt.stdout).trim(), "1");
    t.keys(&["q"]);
    let s = t.wait_for("thread engine panicked", T);
    assert!(s.contains("test panic on the engine thread"), "{s}");
    assert!(!s.contains("ENGINE STOPPED"), "{s}");
}
