//! The real app model and views driven without a terminal: TestBackend buffers at 80x24 and 160x48,
//! compared with insta snapshots, from a real engine on the simulator.

use super::keymap::{Binding, KeyMap};
use super::model::{Tab, UiModel};
use super::{apply_binding, prompt_key, render_to_buffer};
use crate::setup::{build_engine, DeviceArgs, Pace};
use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use softgrasp_engine::engine::Monitor;
use softgrasp_engine::summary::{GraspStage, JobView};
use softgrasp_engine::Command;

fn text(buf: &ratatui::buffer::Buffer) -> String {
    let mut out = String::new();
    for y in 0..buf.area.height {
        for x in 0..buf.area.width {
            out.push_str(buf[(x, y)].symbol());
        }
        out.push('\n');
    }
    out
}

/// A model fed by a real simulated engine after a few commands.
fn live_model(commands: &[&str]) -> UiModel {
    live_model_until(commands, None, |_| true)
}

/// [`live_model`], then `last` started and run until `until` holds for the engine's state (the model
/// sees it mid-job, as the app does).
fn live_model_until(
    commands: &[&str],
    last: Option<&str>,
    until: impl Fn(&softgrasp_engine::EngineState) -> bool,
) -> UiModel {
    let args = DeviceArgs {
        robot: "sim".into(),
        seed: 7,
        ..Default::default()
    };
    let mut engine = build_engine(&args, Pace::AsFastAsPossible).unwrap();
    engine.set_monitor(Some(Monitor::new(0.1, 0.05)));
    // What the app sets on the simulator (app::run): the speed and the shipped models' load line.
    let mut m = UiModel {
        sim_speed: Some(1.0),
        shipped_models: Some("load sessions/grasp".into()),
        ..UiModel::default()
    };
    for c in commands {
        let _ = engine.submit(c.parse::<Command>().unwrap());
        let _ = engine.run_until_idle(3600.0);
    }
    match last {
        Some(c) => {
            engine.submit(c.parse::<Command>().unwrap()).unwrap();
            let mut ticks = 0;
            while !until(&engine.state()) {
                engine.tick().unwrap();
                ticks += 1;
                assert!(ticks < 1_000_000, "{c}: never got there");
            }
        }
        None => {
            for _ in 0..3 {
                engine.tick().unwrap();
            }
        }
    }
    for e in engine.drain_events() {
        m.apply_event(&e);
    }
    m.apply_state(engine.state());
    // Log times differ with the machine's speed only for wall clocks; this is a SimClock, so they are fixed.
    m
}

/// The shipped example models (`sessions/grasp`), as a newcomer loads them.
const SHIPPED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../sessions/grasp");

fn key(c: char) -> KeyEvent {
    KeyEvent::new(KeyCode::Char(c), KeyModifiers::NONE)
}

#[test]
fn every_screen_at_80x24_and_160x48() {
    let keys = KeyMap::default();
    let mut m = live_model(&["move 0.3,-0.2,0.5,0.8,0 speed=0.5"]);
    for tab in Tab::ALL {
        m.tab = tab;
        for (w, h) in [(80, 24), (160, 48)] {
            let buf = render_to_buffer(&m, &keys, w, h).unwrap();
            insta::assert_snapshot!(format!("{}_{w}x{h}", tab.title().to_lowercase()), text(&buf));
        }
    }
}

#[test]
fn estop_shows_latched_in_the_header_on_every_screen() {
    let keys = KeyMap::default();
    let mut m = live_model(&["estop test"]);
    for tab in Tab::ALL {
        m.tab = tab;
        let s = text(&render_to_buffer(&m, &keys, 80, 24).unwrap());
        assert!(s.contains("E-STOP LATCHED"), "{tab:?}:\n{s}");
    }
}

#[test]
fn tiny_terminals_get_a_message_not_a_panic() {
    let keys = KeyMap::default();
    let m = live_model(&[]);
    for (w, h) in [(40, 12), (1, 1), (59, 30), (200, 15), (0, 0)] {
        let buf = render_to_buffer(&m, &keys, w, h).unwrap();
        if w > 20 && h > 3 {
            assert!(text(&buf).contains("terminal too small"), "{w}x{h}");
        }
    }
}

#[test]
fn keys_drive_the_model_and_send_commands() {
    let keys = KeyMap::default();
    let mut m = live_model(&[]);
    let mut sent = Vec::new();
    for c in ['3', '?', ' ', 'g'] {
        let b: &Binding = keys.lookup(&key(c)).unwrap();
        assert!(!apply_binding(b, &mut m, &mut |cmd| sent.push(cmd)));
    }
    assert_eq!(m.tab, Tab::Camera);
    assert!(m.help);
    assert_eq!(sent.len(), 2);
    assert!(matches!(sent[0], Command::Estop { .. }));
    assert_eq!(
        sent[1],
        Command::Grasp {
            target: None,
            step: false
        }
    );
    assert!(apply_binding(
        keys.lookup(&key('q')).unwrap(),
        &mut m,
        &mut |_| {}
    ));
}

fn press(code: KeyCode, mods: KeyModifiers) -> KeyEvent {
    KeyEvent::new(code, mods)
}

fn type_line(line: &str, keys: &KeyMap, m: &mut UiModel, sent: &mut Vec<Command>) -> bool {
    for c in line.chars() {
        assert!(!prompt_key(&key(c), keys, m, &mut |cmd| sent.push(cmd)));
    }
    prompt_key(&press(KeyCode::Enter, KeyModifiers::NONE), keys, m, &mut |cmd| {
        sent.push(cmd)
    })
}

#[test]
fn command_line_sends_any_command_and_keeps_bad_lines_open() {
    let keys = KeyMap::default();
    let mut m = live_model(&[]);
    let mut sent = Vec::new();
    apply_binding(keys.lookup(&key(':')).unwrap(), &mut m, &mut |c| sent.push(c));
    assert_eq!(m.prompt.as_deref(), Some(""));
    // Space types a space here, it does not stop the arm.
    assert!(!type_line("babble ik samples=25", &keys, &mut m, &mut sent));
    assert_eq!(m.prompt, None);
    assert_eq!(
        sent,
        vec![Command::Babble {
            kind: softgrasp_engine::command::BabbleKind::Ik,
            samples: Some(25),
            seed: None
        }]
    );
    // A bad line stays open, the parser's reason in the status line and the log.
    apply_binding(keys.lookup(&key(':')).unwrap(), &mut m, &mut |c| sent.push(c));
    type_line("babble sideways", &keys, &mut m, &mut sent);
    assert_eq!(m.prompt.as_deref(), Some("babble sideways"));
    assert!(m.status.starts_with(":babble sideways: "), "{}", m.status);
    let s = text(&render_to_buffer(&m, &keys, 80, 24).unwrap());
    assert!(s.contains(":babble sideways█"), "{s}");
    // ctrl-space still latches the e-stop while the line is open; esc closes it.
    let ctrl_space = press(KeyCode::Char(' '), KeyModifiers::CONTROL);
    prompt_key(&ctrl_space, &keys, &mut m, &mut |c| sent.push(c));
    assert!(matches!(sent.last(), Some(Command::Estop { .. })), "{sent:?}");
    prompt_key(
        &press(KeyCode::Esc, KeyModifiers::NONE),
        &keys,
        &mut m,
        &mut |c| sent.push(c),
    );
    assert_eq!(m.prompt, None);
    // Up recalls the last line run; `quit` leaves.
    apply_binding(keys.lookup(&key(':')).unwrap(), &mut m, &mut |c| sent.push(c));
    prompt_key(&press(KeyCode::Up, KeyModifiers::NONE), &keys, &mut m, &mut |c| {
        sent.push(c)
    });
    assert_eq!(m.prompt.as_deref(), Some("babble ik samples=25"));
    for _ in 0.."babble ik samples=25".len() {
        prompt_key(
            &press(KeyCode::Backspace, KeyModifiers::NONE),
            &keys,
            &mut m,
            &mut |c| sent.push(c),
        );
    }
    assert!(type_line("quit", &keys, &mut m, &mut sent));
}

#[test]
fn training_screen_shows_the_engines_histograms_and_modulation_curves() {
    let keys = KeyMap::default();
    let mut m = live_model(&[
        "babble modulation samples=12",
        "train modulation epochs=50",
        "babble ik samples=300",
        "train ik epochs=20",
    ]);
    m.tab = Tab::Train;
    let l = &m.state.as_ref().unwrap().learned;
    assert_eq!(l.modulation.len(), 4);
    let ik = l.ik.as_ref().expect("trained IK summary");
    for size in [(80, 24), (160, 48)] {
        let s = text(&render_to_buffer(&m, &keys, size.0, size.1).unwrap());
        assert!(s.contains("(Fig. 3)") && s.contains("(Fig. 2)"), "{size:?}\n{s}");
        assert!(
            s.contains("ik #20") && s.contains("modulation #"),
            "{size:?}\n{s}"
        );
    }
    let s = text(&render_to_buffer(&m, &keys, 160, 48).unwrap());
    // Each joint's histogram is titled with its range, which the engine computed (3 RMSE).
    let half = ik.joints[0].histogram.hi.to_degrees();
    assert!(s.contains(&format!("ShoulderPitch ±{half:.1}°")), "{s}");
    assert!(s.contains("ElbowRoll"), "{s}");
}

#[test]
fn tactile_map_marks_the_centre_of_stimulation() {
    let keys = KeyMap::default();
    // A fingertip on the inner finger (+y in the gripper frame).
    let mut m = live_model(&["poke 0.05,0.03,0.0", "wait 0.3"]);
    m.tab = Tab::Tactile;
    let s = text(&render_to_buffer(&m, &keys, 160, 48).unwrap());
    assert!(s.contains("centre y +"), "{s}");
    assert!(s.contains("✚"), "{s}");
    let m = live_model(&["wait 0.3"]);
    let mut m2 = m;
    m2.tab = Tab::Tactile;
    let s = text(&render_to_buffer(&m2, &keys, 160, 48).unwrap());
    assert!(s.contains("gripper: no contact"), "{s}");
}

#[test]
fn camera_frames_are_drawn_in_halfblocks_at_most_five_a_second() {
    use softgrasp_engine::devices::Frame;
    let keys = KeyMap::default();
    let mut m = live_model(&[]);
    m.tab = Tab::Camera;
    let image = |r: u8, g: u8| Frame {
        width: 64,
        height: 48,
        // Top half one colour, bottom half blue, so both halves of a cell are checked.
        rgb: std::sync::Arc::new(
            (0..64 * 48)
                .flat_map(|i| if i < 64 * 24 { [r, g, 0] } else { [0, 0, 255] })
                .collect(),
        ),
    };
    let mut state = m.state.clone().unwrap();
    state.frame = Some((1.0, image(255, 0)));
    m.apply_state(state.clone());
    let buf = render_to_buffer(&m, &keys, 80, 24).unwrap();
    let s = text(&buf);
    assert!(s.contains("camera frame 64x48"), "{s}");
    let cells: Vec<_> = buf.content().iter().filter(|c| c.symbol() == "▀").collect();
    assert!(
        cells
            .iter()
            .any(|c| c.fg == ratatui::style::Color::Rgb(255, 0, 0)),
        "no red pixels"
    );
    assert!(
        cells
            .iter()
            .any(|c| c.bg == ratatui::style::Color::Rgb(0, 0, 255)),
        "no blue pixels"
    );
    // A newer frame within the period is not taken in (rate limit); a broken one is never read past its
    // end. The period is set for the test so wall time between two calls cannot decide it.
    m.frame_period = std::time::Duration::from_secs(3600);
    state.frame = Some((1.05, image(0, 255)));
    m.apply_state(state.clone());
    assert_eq!(m.frame.as_ref().unwrap().1, 1.0);
    m.frame_period = std::time::Duration::ZERO;
    state.frame = Some((
        1.3,
        Frame {
            width: 640,
            height: 480,
            rgb: std::sync::Arc::new(vec![0; 10]),
        },
    ));
    m.apply_state(state);
    assert_eq!(m.frame.as_ref().unwrap().1, 1.3);
    let _ = render_to_buffer(&m, &keys, 80, 24).unwrap();
}

/// The grasp example session replayed (watching) to `t` and paused there, as the engine thread does it,
/// with every snapshot applied to a model as the UI loop applies them.
fn replay_model(t: f64) -> (UiModel, super::replay::ReplayDriver, softgrasp_engine::Engine) {
    use super::replay::{ReplayControl, ReplayDriver};
    use softgrasp_engine::session::replay::{ReplayMode, ReplaySource};
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../sessions/grasp/session.mcap");
    let src = ReplaySource::open(std::path::Path::new(path), ReplayMode::Watch).unwrap();
    let mut engine = src.build_engine(true).unwrap();
    engine.set_monitor(Some(super::host::display_monitor()));
    let mut driver = ReplayDriver::new(src);
    driver.control(&mut engine, ReplayControl::TogglePause).unwrap();
    driver.control(&mut engine, ReplayControl::SeekTo(t)).unwrap();
    let mut m = UiModel::default();
    // The timeline's marks come from a background scan: wait for them (no upper bound on its time).
    loop {
        publish_into(&mut m, &mut driver, &mut engine);
        if m.replay.as_ref().is_some_and(|r| r.markers.is_some()) {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    (m, driver, engine)
}

/// One snapshot of a replay applied to the model (what host.rs and ui_loop do).
fn publish_into(
    m: &mut UiModel,
    driver: &mut super::replay::ReplayDriver,
    engine: &mut softgrasp_engine::Engine,
) {
    let mut state = engine.state();
    let (mut events, reset, status) = driver.publish(&mut state.job);
    events.extend(engine.drain_events());
    if reset {
        m.reset_history(status.time);
    }
    m.replay = Some(status);
    for e in &events {
        m.apply_event(e);
    }
    m.apply_state(state);
}

#[test]
fn replay_screen_of_the_grasp_session_at_80x24_and_160x48() {
    let keys = KeyMap::default();
    let (mut m, _driver, _engine) = replay_model(3.0);
    m.tab = Tab::Replay;
    // The shipped session's length (it changes when scripts/make-example-sessions.sh regenerates it).
    let r = m.replay.clone().unwrap();
    let at = format!("3.00 s / {:.2} s", r.end - r.start);
    for (w, h) in [(80, 24), (160, 48)] {
        let s = text(&render_to_buffer(&m, &keys, w, h).unwrap());
        for want in ["REPLAY grasp", "⏸ paused", at.as_str(), "▸| ", "phase servo"] {
            assert!(s.contains(want), "{w}x{h} lacks {want:?}:\n{s}");
        }
        // The big screen has room for every recorded event, the small one for those around now.
        assert_eq!(s.contains("grasp finished"), h >= 48, "{w}x{h}:\n{s}");
        insta::assert_snapshot!(format!("replay_session_{w}x{h}"), s);
    }
    // The other screens show the replayed data: the recorded phases, arm, cubes and tactile frames.
    m.tab = Tab::Task;
    let s = text(&render_to_buffer(&m, &keys, 160, 48).unwrap());
    assert!(s.contains("phases reach → servo"), "{s}");
    let st = m.state.as_ref().unwrap();
    assert!(st.arm.is_some() && st.tactile.is_some() && st.cubes.is_some());
    assert_eq!(st.job.as_ref().map(|j| j.name.as_str()), Some("grasp"));
}

#[test]
fn replay_controls_step_seek_and_change_speed() {
    use super::replay::ReplayControl;
    let (mut m, mut driver, mut engine) = replay_model(3.0);
    let period = m.replay.as_ref().unwrap().period;
    driver.control(&mut engine, ReplayControl::Step).unwrap();
    publish_into(&mut m, &mut driver, &mut engine);
    let r = m.replay.clone().unwrap();
    assert!((r.time - (3.0 + period)).abs() < 1e-9, "{}", r.time);
    assert!(r.paused);
    driver.control(&mut engine, ReplayControl::Faster).unwrap();
    driver.control(&mut engine, ReplayControl::Faster).unwrap();
    publish_into(&mut m, &mut driver, &mut engine);
    assert_eq!(m.replay.as_ref().unwrap().speed, 4.0);
    // Back past the servo phase's start: the history is dropped and played again up to there.
    driver.control(&mut engine, ReplayControl::SeekBy(-2.0)).unwrap();
    publish_into(&mut m, &mut driver, &mut engine);
    assert!((m.replay.as_ref().unwrap().time - (1.0 + period)).abs() < 1e-9);
    assert_eq!(m.task_phases, vec!["reach".to_string()]);
    assert!(m.log.iter().any(|l| l.text.starts_with("replay moved to")));
    driver.control(&mut engine, ReplayControl::SeekEnd).unwrap();
    publish_into(&mut m, &mut driver, &mut engine);
    let r = m.replay.clone().unwrap();
    assert!(r.at_end && (r.time - r.end).abs() < 1e-9);
    assert_eq!(m.task_phases.last().map(String::as_str), Some("holding"));
    assert!(driver
        .control(&mut engine, ReplayControl::SeekTo(99.0))
        .unwrap_err()
        .contains("outside"));
    // Engine commands other than the e-stop are refused while replaying.
    assert!(driver
        .accepts(&Command::Grasp {
            target: None,
            step: false
        })
        .is_err());
    assert!(driver.accepts(&Command::Reset).is_ok());
}

#[test]
fn replay_keys_queue_controls_and_say_so_on_a_live_session() {
    use super::replay::ReplayControl;
    let keys = KeyMap::default();
    let mut live = live_model(&[]);
    let b = keys.lookup(&key('P')).unwrap();
    assert!(!apply_binding(b, &mut live, &mut |_| {}));
    assert!(live.replay_requests.is_empty());
    assert!(live.status.contains("nothing to replay"), "{}", live.status);
    let (mut m, _driver, _engine) = replay_model(1.0);
    let mut sent = Vec::new();
    for k in [
        key('P'),
        key('.'),
        press(KeyCode::Right, KeyModifiers::NONE),
        key('<'),
    ] {
        assert!(!apply_binding(keys.lookup(&k).unwrap(), &mut m, &mut |c| sent.push(c)));
    }
    assert!(!apply_binding(
        keys.lookup(&key(':')).unwrap(),
        &mut m,
        &mut |c| sent.push(c)
    ));
    assert!(!type_line("seek 2.5", &keys, &mut m, &mut sent));
    assert!(sent.is_empty(), "{sent:?}");
    assert_eq!(
        m.replay_requests,
        vec![
            ReplayControl::TogglePause,
            ReplayControl::Step,
            ReplayControl::SeekBy(1.0),
            ReplayControl::SeekBy(-10.0),
            ReplayControl::SeekTo(2.5),
        ]
    );
    // A bad replay line keeps the prompt open with the reason.
    assert!(!apply_binding(
        keys.lookup(&key(':')).unwrap(),
        &mut m,
        &mut |c| sent.push(c)
    ));
    assert!(!type_line("seek later", &keys, &mut m, &mut sent));
    assert!(
        m.prompt.is_some() && m.status.contains("seek later"),
        "{}",
        m.status
    );
}

/// The keyboard of the hold-to-move tests: key events go through the app's own key handler
/// (`handle_key`, what the UI loop calls), the commands it sends go to a real simulated engine, whose
/// state comes back into the model as the engine thread would publish it.
struct JogRig {
    keys: KeyMap,
    m: UiModel,
    engine: softgrasp_engine::Engine,
    sent: Vec<Command>,
}

impl JogRig {
    fn new(key_release: bool) -> JogRig {
        let args = DeviceArgs {
            robot: "sim".into(),
            seed: 7,
            ..Default::default()
        };
        let mut engine = build_engine(&args, Pace::AsFastAsPossible).unwrap();
        let mut m = UiModel {
            key_release,
            ..UiModel::default()
        };
        m.apply_state(engine.state());
        JogRig {
            keys: KeyMap::default(),
            m,
            engine,
            sent: Vec::new(),
        }
    }

    fn event(&mut self, k: KeyEvent) {
        let mut out = Vec::new();
        assert!(!super::handle_key(&k, &self.keys, &mut self.m, &mut |c| out.push(c)));
        for c in out {
            self.sent.push(c.clone());
            self.engine.submit(c).unwrap();
        }
    }

    fn kind(c: char, kind: crossterm::event::KeyEventKind) -> KeyEvent {
        KeyEvent::new_with_kind(KeyCode::Char(c), KeyModifiers::NONE, kind)
    }

    /// Engine periods until `seconds` of simulator time have passed or the engine is idle (an idle
    /// engine on the simulator clock does not advance it), publishing the state to the model.
    fn run(&mut self, seconds: f64) {
        let t0 = self.engine.clock().now();
        while self.engine.is_busy() && self.engine.clock().now() < t0 + seconds {
            self.engine.tick().unwrap();
        }
        self.m.apply_state(self.engine.state());
    }

    fn angle(&mut self, j: softgrasp_engine::joints::Joint) -> f64 {
        self.engine.state().arm.unwrap().commanded[j]
    }

    fn jogging(&mut self) -> bool {
        self.engine.state().job.is_some_and(|j| j.name == "jog")
    }
}

#[test]
fn a_jog_key_held_moves_the_joint_and_its_release_stops_it_at_once() {
    use crossterm::event::KeyEventKind::{Press, Release, Repeat};
    use softgrasp_engine::joints::Joint;
    let mut rig = JogRig::new(true);
    let before = rig.angle(Joint::RElbowRoll);
    rig.event(JogRig::kind('+', Press));
    rig.run(0.3);
    // Auto-repeats renew the lease well past it: the joint keeps moving while the key is held.
    for _ in 0..10 {
        rig.event(JogRig::kind('+', Repeat));
        rig.run(0.1);
    }
    assert!(rig.jogging(), "still held after 1.3 s");
    let held = rig.angle(Joint::RElbowRoll);
    assert!(held > before + 0.05, "RElbowRoll {before} -> {held}");
    // The header and the joints pane say a jog moves the arm.
    let s = text(&render_to_buffer(&rig.m, &rig.keys, 160, 48).unwrap());
    assert!(s.contains("JOG RElbowRoll +"), "{s}");
    assert!(s.contains("JOGGING RElbowRoll +"), "{s}");
    assert!(s.contains("hold to move: key release stops"), "{s}");
    // Releasing another key does nothing; releasing the jog key sends `jog stop` and the job ends in
    // the same call, before any further period.
    rig.event(JogRig::kind('m', Release));
    assert!(rig.jogging());
    rig.event(JogRig::kind('+', Release));
    assert_eq!(rig.sent.last(), Some(&Command::JogStop));
    assert!(!rig.jogging(), "jog stop ends the jog at once");
    let stopped = rig.angle(Joint::RElbowRoll);
    rig.run(0.5);
    assert_eq!(
        rig.angle(Joint::RElbowRoll),
        stopped,
        "no motion after the release"
    );
    let s = text(&render_to_buffer(&rig.m, &rig.keys, 160, 48).unwrap());
    assert!(!s.contains("JOG RElbowRoll"), "{s}");
    // Only presses and repeats sent jogs, then one stop.
    let jogs = rig
        .sent
        .iter()
        .filter(|c| matches!(c, Command::Jog { .. }))
        .count();
    assert_eq!((jogs, rig.sent.len()), (11, 12), "{:?}", rig.sent);
    // Shift let go first: `+` comes back released as `=`, also a jog key, and still stops the jog.
    rig.event(JogRig::kind('-', Press));
    rig.run(0.1);
    assert!(rig.angle(Joint::RElbowRoll) < stopped);
    rig.event(JogRig::kind('=', Release));
    assert!(!rig.jogging());
}

#[test]
fn without_key_releases_a_jog_stops_a_lease_after_the_last_repeat() {
    use softgrasp_engine::jobs::JOG_LEASE;
    use softgrasp_engine::joints::Joint;
    let mut rig = JogRig::new(false);
    // k twice: from the elbow roll up to the shoulder roll; j back down one: the elbow yaw.
    for c in ['k', 'k', 'j'] {
        rig.event(key(c));
    }
    assert_eq!(super::jog::jog_joint(&rig.m), Joint::RElbowYaw);
    let s = text(&render_to_buffer(&rig.m, &rig.keys, 80, 24).unwrap());
    assert!(s.contains("jog RElbowYaw  + / -  move  j / k  joint"), "{s}");
    assert!(s.contains("hold to move: release = repeat timeout"), "{s}");
    // At 80x24 the joints go by their short names, with the legend; at 160x48 by their full names.
    assert!(s.contains("▶EY") && s.contains("EY RElbowYaw"), "{s}");
    let wide = text(&render_to_buffer(&rig.m, &rig.keys, 160, 48).unwrap());
    assert!(
        wide.contains("▶RElbowYaw") && !wide.contains("EY RElbowYaw"),
        "{wide}"
    );
    // Up: down from the start pose the hand would hit the thigh (the engine refuses that jog).
    let before = rig.angle(Joint::RElbowYaw);
    // A terminal without enhancement: the held key arrives as presses, 25 a second after a first one.
    for _ in 0..25 {
        rig.event(key('+'));
        rig.run(0.04);
    }
    let moved = rig.angle(Joint::RElbowYaw);
    assert!(moved > before + 0.05, "RElbowYaw {before} -> {moved}");
    assert!(rig.jogging());
    assert!(
        rig.sent.iter().all(|c| matches!(
            c,
            Command::Jog {
                joint: Joint::RElbowYaw,
                direction: 1,
                ..
            }
        )),
        "{:?}",
        rig.sent
    );
    // The key is let go: no event at all. The arm still moves inside the lease, then stops.
    rig.run(JOG_LEASE * 0.5);
    assert!(rig.jogging(), "inside the lease");
    rig.run(JOG_LEASE * 0.5 + 0.05);
    assert!(!rig.jogging(), "one lease after the last repeat");
    let stopped = rig.angle(Joint::RElbowYaw);
    rig.run(0.5);
    assert_eq!(rig.angle(Joint::RElbowYaw), stopped);
    assert!(stopped > moved, "it moved on during the lease");
}

#[test]
fn jog_keys_type_into_the_command_line_and_a_key_file_can_bind_a_joint() {
    use softgrasp_engine::joints::Joint;
    let mut rig = JogRig::new(true);
    rig.event(key(':'));
    for c in "jog stop".chars() {
        rig.event(key(c));
    }
    assert_eq!(
        rig.m.prompt.as_deref(),
        Some("jog stop"),
        "j and k type, not select"
    );
    assert!(rig.sent.is_empty());
    rig.event(press(KeyCode::Esc, KeyModifiers::NONE));
    // A key file binds a joint of its own and a speed.
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("keys.toml");
    std::fs::write(
        &p,
        "[keys]\n\"ctrl-up\" = \"jog RShoulderPitch - speed=0.3\"\n\"J\" = \"ui:jog + speed=0.5\"\n",
    )
    .unwrap();
    rig.keys = KeyMap::load(&p).unwrap();
    rig.event(press(KeyCode::Up, KeyModifiers::CONTROL));
    assert_eq!(
        rig.sent.last(),
        Some(&Command::Jog {
            joint: Joint::RShoulderPitch,
            direction: -1,
            speed: Some(0.3)
        })
    );
    rig.event(KeyEvent::new_with_kind(
        KeyCode::Up,
        KeyModifiers::CONTROL,
        crossterm::event::KeyEventKind::Release,
    ));
    assert_eq!(rig.sent.last(), Some(&Command::JogStop));
    rig.event(key('J'));
    assert_eq!(
        rig.sent.last(),
        Some(&Command::Jog {
            joint: Joint::RElbowRoll,
            direction: 1,
            speed: Some(0.5)
        })
    );
    // Bad jog bindings are refused with the key and the reason.
    std::fs::write(&p, "[keys]\n\"J\" = \"ui:jog up\"\n").unwrap();
    let e = KeyMap::load(&p).unwrap_err();
    assert!(e.contains("\"J\"") && e.contains("expected + or -"), "{e}");
}

#[test]
fn help_lists_every_key_at_80x24_with_the_jog_keys() {
    let keys = KeyMap::default();
    let mut m = live_model(&[]);
    m.help = true;
    let s = text(&render_to_buffer(&m, &keys, 80, 24).unwrap());
    // The first and the last rows of both columns are on the screen, so every key between them is.
    for want in [
        "keys (? or esc closes)",
        "hold: jog joint +",
        "hold: jog joint -",
        "next jog joint",
        "previous jog joint",
        "123456",
        "screens by number",
        "estop operator pressed sp",
    ] {
        assert!(s.contains(want), "{want:?} missing:\n{s}");
    }
}

#[test]
fn detected_cubes_are_outlined_on_the_camera_image_in_their_colours() {
    use softgrasp_engine::devices::{CubeDetection, Frame};
    use softgrasp_engine::Pose;
    let grey = Frame {
        width: 64,
        height: 48,
        rgb: std::sync::Arc::new(vec![100; 64 * 48 * 3]),
    };
    let cube = |id, image_box| CubeDetection {
        id,
        pose: Pose::new([0.0, 0.0, 0.6], [0.0, 0.0, 0.0]),
        reprojection_px: 0.2,
        image_box,
        alternative: None,
    };
    let px = |f: &Frame, x: usize, y: usize| {
        let i = (y * 64 + x) * 3;
        [f.rgb[i], f.rgb[i + 1], f.rgb[i + 2]]
    };
    // Nothing placed in the image (the ideal camera): nothing to draw.
    assert!(
        super::screens::camera::outline_cubes(&grey, &[cube(0, None)], 64, |_| ratatui::style::Color::Cyan)
            .is_none()
    );
    let colour = |id| {
        if id == 0 {
            ratatui::style::Color::Cyan
        } else {
            ratatui::style::Color::Yellow
        }
    };
    let cubes = [
        cube(0, Some([10.0, 10.0, 20.0, 20.0])),
        cube(1, Some([40.0, 20.0, 50.0, 30.0])),
    ];
    let out = super::screens::camera::outline_cubes(&grey, &cubes, 64, colour).unwrap();
    // The box runs a line width (2 px here) outside the markers: edge coloured, inside and outside not.
    assert_eq!(px(&out, 8, 15), [0, 220, 255], "hand cube's left edge");
    assert_eq!(px(&out, 15, 15), [100, 100, 100], "inside the hand cube's box");
    assert_eq!(px(&out, 45, 18), [255, 220, 0], "target's top edge");
    assert_eq!(px(&out, 30, 40), [100, 100, 100], "outside every box");
    assert_eq!(
        px(&grey, 8, 15),
        [100, 100, 100],
        "the camera's own frame is not drawn on"
    );
    // Through the real camera screen: the half blocks show the outline's colours.
    let keys = KeyMap::default();
    let mut m = live_model(&[]);
    m.tab = Tab::Camera;
    let mut state = m.state.clone().unwrap();
    state.frame = Some((1.0, grey));
    state.cubes = Some((1.0, cubes.to_vec()));
    m.apply_state(state);
    let buf = render_to_buffer(&m, &keys, 80, 24).unwrap();
    let cyan = ratatui::style::Color::Rgb(0, 220, 255);
    assert!(
        buf.content()
            .iter()
            .any(|c| c.symbol() == "▀" && (c.fg == cyan || c.bg == cyan)),
        "the hand cube's outline is not on the screen"
    );
}

#[test]
fn the_header_shows_a_live_cameras_rate_age_and_drops_and_a_missing_or_lost_camera_in_red() {
    use ratatui::style::Color;
    use softgrasp_engine::devices::{CameraStatus, LinkState};
    let keys = KeyMap::default();
    let mut m = live_model(&[]);
    let row_with = |m: &UiModel, what: &str| -> (String, Option<Color>) {
        let buf = render_to_buffer(m, &keys, 160, 48).unwrap();
        for y in 0..buf.area.height {
            let line: String = (0..buf.area.width).map(|x| buf[(x, y)].symbol()).collect();
            if let Some(col) = line.find(what) {
                let x = line[..col].chars().count() as u16;
                return (line, buf[(x, y)].bg.into());
            }
        }
        panic!("no {what:?} on screen:\n{}", text(&buf));
    };
    let state = m.state.as_mut().unwrap();
    state.devices.camera_status = CameraStatus {
        live: true,
        fps: Some(19.9),
        frames: 400,
        dropped: 3,
        age_in_use: Some(0.042),
        ..CameraStatus::default()
    };
    let (line, _) = row_with(&m, "19.9 fps");
    assert!(line.contains("age 42 ms") && line.contains("3 dropped"), "{line}");
    let state = m.state.as_mut().unwrap();
    state.devices.camera_status.link = LinkState::Reconnecting;
    state.devices.camera_status.error = Some("stopped delivering frames".into());
    let (line, bg) = row_with(&m, "RECONNECTING");
    assert!(line.contains("stopped delivering frames"), "{line}");
    assert_eq!(bg, Some(Color::Red), "{line}");
    let state = m.state.as_mut().unwrap();
    state.devices.camera_watches_arm = false;
    let (line, bg) = row_with(&m, "NO CAMERA");
    assert!(line.contains("--camera"), "{line}");
    assert_eq!(bg, Some(Color::Red), "{line}");
}

#[test]
fn esc_closes_the_help_and_the_command_line() {
    let keys = KeyMap::default();
    let mut m = live_model(&[]);
    let esc = press(KeyCode::Esc, KeyModifiers::NONE);
    let mut sent = Vec::new();
    assert!(!super::handle_key(&key('?'), &keys, &mut m, &mut |c| sent.push(c)));
    assert!(m.help);
    assert!(!super::handle_key(&esc, &keys, &mut m, &mut |c| sent.push(c)));
    assert!(!m.help, "esc closes the help");
    let s = text(&render_to_buffer(&m, &keys, 80, 24).unwrap());
    assert!(!s.contains("keys (? or esc closes)"), "{s}");
    assert!(!super::handle_key(&key(':'), &keys, &mut m, &mut |c| sent.push(c)));
    assert!(m.prompt.is_some());
    assert!(!super::handle_key(&esc, &keys, &mut m, &mut |c| sent.push(c)));
    assert!(m.prompt.is_none(), "esc closes the command line");
    assert!(sent.is_empty(), "{sent:?}");
}

#[test]
fn log_lines_carry_no_sixteen_digit_numbers() {
    use super::model::tidy_numbers;
    assert_eq!(
        tidy_numbers("reach: target [0.30000000000000004, -0.123456789012, 12.345678] is outside"),
        "reach: target [0.3000, -0.1235, 12.35] is outside"
    );
    // Short numbers, versions, addresses and names stay as they are.
    for same in [
        "move 0.3,-0.2,0.5 speed=0.5",
        "v0.1.0 at 10.0.0.7:9559",
        "cube_12.345678x",
        "1.5e-7",
    ] {
        assert_eq!(tidy_numbers(same), same);
    }
    let mut m = UiModel::default();
    m.push_log(
        1.0,
        super::model::LogLevel::Warn,
        "goal [0.012345678901234567, 1.0] far".into(),
    );
    assert_eq!(m.log.back().unwrap().text, "goal [0.01235, 1.0] far");
}

#[test]
fn babbling_screen_shows_each_joints_samples_the_counts_and_the_last_sample() {
    let keys = KeyMap::default();
    let m = live_model_until(&[], Some("babble modulation samples=10"), |s| {
        s.job.as_ref().is_some_and(|j| j.done >= 4)
    });
    let s80 = text(&render_to_buffer(&m, &keys, 80, 24).unwrap());
    let s160 = text(&render_to_buffer(&m, &keys, 160, 48).unwrap());
    for (s, names) in [
        (&s80, ["SP", "SR", "EY", "ER"]),
        (
            &s160,
            ["RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll"],
        ),
    ] {
        assert!(s.contains("babble modulation: 4/10 actions"), "{s}");
        assert!(s.contains("kept ") && s.contains("dropped "), "{s}");
        for n in names {
            assert!(s.contains(&format!("│{n} ")), "{n}:\n{s}");
        }
        assert!(
            s.contains("last ") && s.contains("α ") && s.contains("Δθ "),
            "{s}"
        );
        // No JSON and no long floats anywhere.
        assert!(!s.contains('{') && !s.contains("cpg"), "{s}");
        assert!(!s.contains("0000"), "{s}");
    }
    insta::assert_snapshot!("babbling_modulation_running_80x24", s80);
    insta::assert_snapshot!("babbling_modulation_running_160x48", s160);
    // IK babbling: its own counters, each joint's babbled range and the hand's position in cm.
    let m = live_model_until(
        &["babble modulation samples=12", "train modulation epochs=50"],
        Some("babble ik samples=40"),
        |s| s.job.as_ref().is_some_and(|j| j.done >= 5),
    );
    let s = text(&render_to_buffer(&m, &keys, 160, 48).unwrap());
    for want in [
        "babble ik: 5/40 samples kept",
        "moves ",
        "unseen ",
        "ambiguous ",
        " .. ",
        "°",
        "hand at ",
        " cm",
    ] {
        assert!(s.contains(want), "{want:?}:\n{s}");
    }
    assert!(!s.contains('{'), "{s}");
}

#[test]
fn babbling_screen_tells_a_newcomer_how_to_grasp_at_once_and_how_long_babbling_takes() {
    let keys = KeyMap::default();
    let mut m = live_model(&[]);
    m.sim_speed = Some(200.0);
    for (w, h) in [(80, 24), (160, 48)] {
        let buf = render_to_buffer(&m, &keys, w, h).unwrap();
        let s = text(&buf);
        // The "data and models" pane's text, its wrapped lines joined (the pane is the left 45%).
        let pane: String = (0..h)
            .map(|y| {
                (1..w * 45 / 100 - 1)
                    .map(|x| buf[(x, y)].symbol())
                    .collect::<String>()
                    + " "
            })
            .collect();
        let flat = pane.split_whitespace().collect::<Vec<_>>().join(" ");
        assert!(flat.contains(":load sessions/grasp, then g."), "{w}x{h}:\n{s}");
        // 300 actions of 0.8 s and 10,000 samples of 1.03 s at 200x.
        assert!(
            flat.contains("m ≈ 1.2 s, then i ≈ 51.5 s at --sim-speed 200 (estimate"),
            "{w}x{h}:\n{s}"
        );
    }
    // Once something is learned it is what the screen shows.
    let m = live_model(&[&format!("load {SHIPPED}")]);
    let s = text(&render_to_buffer(&m, &keys, 160, 48).unwrap());
    assert!(
        !s.contains("shipped models") && s.contains("inverse model: trained"),
        "{s}"
    );
}

#[test]
fn task_screen_shows_phase_plan_alignment_and_timings_as_tables() {
    let keys = KeyMap::default();
    // Relative to the package (cargo runs tests there), so the log line in the snapshot is the same in
    // every checkout.
    let load = "load ../sessions/grasp".to_string();
    // Step mode: the task waits with its first plan published.
    let mut m = live_model_until(&[&load], Some("grasp step"), |s| {
        s.job
            .as_ref()
            .is_some_and(|j| matches!(&j.detail, JobView::Grasp(g) if g.stage == GraspStage::WaitingForStep))
    });
    m.tab = Tab::Task;
    let s80 = text(&render_to_buffer(&m, &keys, 80, 24).unwrap());
    let s160 = text(&render_to_buffer(&m, &keys, 160, 48).unwrap());
    for s in [&s80, &s160] {
        for want in [
            "grasp · phase reach · waiting for step",
            "#1 reach",
            "Δθ°",
            "θ → θ'°",
            "reach",
            "total",
        ] {
            assert!(s.contains(want), "{want:?}:\n{s}");
        }
        assert!(!s.contains('{') && !s.contains("0000"), "{s}");
    }
    assert!(s80.contains("│SP ") && s80.contains("SP RShoulderPitch"), "{s80}");
    assert!(s160.contains("│RShoulderPitch "), "{s160}");
    insta::assert_snapshot!("task_step_80x24", s80);
    insta::assert_snapshot!("task_step_160x48", s160);
    // Straight through to the end: the outcome, the phases and the engine's own timings.
    let mut m = live_model(&[&load, "grasp"]);
    m.tab = Tab::Task;
    let s = text(&render_to_buffer(&m, &keys, 160, 48).unwrap());
    let seconds = m.task_seconds.expect("the finished task's timings");
    assert!(s.contains("task finished: holding"), "{s}");
    assert!(
        s.contains(&super::screens::common::duration(seconds.reach)),
        "{s}"
    );
    assert!(s.contains("phases reach → servo"), "{s}");
    assert!(s.contains("alignment") && s.contains(" cm"), "{s}");
}
