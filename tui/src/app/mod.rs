//! The ratatui operator app. The engine runs in its own thread ([`host`]); this loop only turns keys and
//! mouse clicks into [`Command`]s or UI actions, drains the engine's snapshots and redraws at a capped
//! rate, so a slow device or a training epoch never freezes the screen.

pub mod host;
pub mod image;
pub mod jog;
pub mod keymap;
pub mod model;
pub mod replay;
pub mod screens;
pub mod view;

use crate::setup::{build_engine, DeviceArgs, Pace};
use anyhow::{Context, Result};
use crossterm::event::{
    self, Event as TermEvent, KeyCode, KeyEvent, KeyEventKind, KeyModifiers, MouseButton, MouseEventKind,
};
use host::{EngineHost, Request};
use keymap::{Binding, KeyMap, UiAction};
use model::{LogLevel, Tab, UiModel};
use softgrasp_engine::Command;
use std::time::{Duration, Instant};

/// Options of the interactive app.
#[derive(clap::Args, Debug, Clone)]
pub struct AppArgs {
    /// Key map file (TOML, `[keys]` table of key = command line or ui:action).
    #[arg(long)]
    pub keys: Option<std::path::PathBuf>,
    /// Redraws per second at most (default 30, 15 over SSH).
    #[arg(long)]
    pub fps: Option<u32>,
    /// How the camera frame is drawn: `auto` asks the terminal for kitty, sixel or iTerm2 graphics
    /// (halfblocks when it has none or does not answer within 0.8 s).
    #[arg(long, value_enum, default_value_t = image::ImageProtocol::Auto)]
    pub image_protocol: image::ImageProtocol,
}

pub fn run(devices: &DeviceArgs, app: &AppArgs) -> Result<()> {
    let keys = match &app.keys {
        Some(p) => KeyMap::load(p).map_err(anyhow::Error::msg)?,
        None => KeyMap::default(),
    };
    let pace = if (devices.sim_speed - 1.0).abs() < f64::EPSILON {
        Pace::WallTime
    } else {
        Pace::Scaled(devices.sim_speed)
    };
    let engine = build_engine(devices, pace).context("starting the engine")?;
    let quit = crate::setup::watch_signals(engine.estop_handle())?;
    let intro = (devices.robot == "sim").then(|| Intro {
        sim_speed: devices.sim_speed,
        shipped_models: shipped_models(&devices.sessions_dir),
    });
    run_host(EngineHost::spawn(engine), app, &keys, &quit, intro)
}

/// What the Babbling screen tells a newcomer on the simulator: how to grasp at once and how long
/// babbling takes at this speed.
struct Intro {
    sim_speed: f64,
    shipped_models: Option<String>,
}

/// `load DIR` of the example session whose models grasp (`sessions/grasp`, shipped with the
/// repository), when it is under the sessions folder.
fn shipped_models(sessions_dir: &std::path::Path) -> Option<String> {
    let dir = sessions_dir.join("grasp");
    dir.join("models")
        .is_dir()
        .then(|| format!("load {}", dir.display()))
}

/// `softgrasp replay SESSION` in the TUI: the engine thread plays `source` (see [`replay`]); every
/// screen shows the replayed data and the Replay screen drives it. `speed` > 0 and `from` as in
/// `replay --speed/--from`.
pub fn run_replay(
    source: softgrasp_engine::session::replay::ReplaySource,
    app: &AppArgs,
    speed: f64,
    from: Option<f64>,
) -> Result<()> {
    use softgrasp_engine::session::replay::ReplayMode;
    let keys = match &app.keys {
        Some(p) => KeyMap::load(p).map_err(anyhow::Error::msg)?,
        None => KeyMap::default(),
    };
    let mut source = source;
    // Watching shows the session's saved models (the Training figures); a rerun trains its own.
    let load_models = source.mode() == ReplayMode::Watch;
    let mut engine = source
        .build_engine(load_models)
        .context("building the replay engine")?;
    crate::setup::configure(&mut engine)?;
    if speed > 0.0 {
        source.set_speed(speed)?;
    }
    if let Some(t) = from {
        source.seek(&mut engine, t)?;
    }
    let quit = crate::setup::watch_signals(engine.estop_handle())?;
    let host = EngineHost::spawn_replay(engine, replay::ReplayDriver::new(source));
    run_host(host, app, &keys, &quit, None)
}

fn run_host(
    mut host: EngineHost,
    app: &AppArgs,
    keys: &KeyMap,
    quit: &std::sync::Arc<std::sync::atomic::AtomicBool>,
    intro: Option<Intro>,
) -> Result<()> {
    let over_ssh = std::env::var_os("SSH_CONNECTION").is_some();
    let fps = app.fps.unwrap_or(if over_ssh { 15 } else { 30 }).clamp(1, 60);
    if let Some((stop, done)) = host.take_stopper() {
        spawn_hangup_watchdog(quit.clone(), stop, done);
    }
    let mut terminal = ratatui::init();
    // At once: the engine thread already runs, and its panic must find our hook.
    install_panic_hook();
    // Before the UI reads keys: the terminal's answer to the graphics query comes on stdin. Inside the
    // alternate screen, so whatever a terminal echoes of the query is gone with the first frame.
    let (camera_image, image_note) = image::CameraImage::pick(app.image_protocol, over_ssh);
    let _ = crossterm::execute!(std::io::stdout(), crossterm::event::EnableMouseCapture);
    let key_release = push_key_release_reporting();
    let mut m = UiModel {
        key_release,
        camera_image: std::cell::RefCell::new(camera_image),
        sim_speed: intro.as_ref().map(|i| i.sim_speed),
        shipped_models: intro.and_then(|i| i.shipped_models),
        ..UiModel::default()
    };
    m.push_log(0.0, LogLevel::Info, image_note);
    let how = jog::release_hint(&m);
    m.push_log(0.0, LogLevel::Info, format!("jog keys: {how}"));
    m.status = "starting the engine".into();
    let result = ui_loop(&mut terminal, &host, keys, fps, quit, m);
    pop_key_release_reporting();
    let _ = crossterm::execute!(std::io::stdout(), crossterm::event::DisableMouseCapture);
    ratatui::restore();
    host.shutdown();
    if let Some(p) = other_thread_panic() {
        eprintln!("softgrasp: {p}");
    }
    result
}

/// Set while the terminal reports key releases, so every way out (normal exit, UI panic, hang-up
/// watchdog) turns it off again: a shell left in kitty's keyboard mode reads keys as escape codes.
static KEY_RELEASE_PUSHED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Ask the terminal to report key releases (crossterm's keyboard enhancement) for hold-to-move: true when
/// it does. The query is answered at once by terminals that know it and, thanks to the primary device
/// attributes query sent with it, by those that do not (tmux, xterm); crossterm gives up after 2 s on
/// one that answers nothing. A dumb terminal is not asked.
fn push_key_release_reporting() -> bool {
    use crossterm::event::{KeyboardEnhancementFlags as Flags, PushKeyboardEnhancementFlags};
    if std::env::var("TERM").map_or(true, |t| t.is_empty() || t == "dumb") {
        return false;
    }
    if !matches!(crossterm::terminal::supports_keyboard_enhancement(), Ok(true)) {
        return false;
    }
    let flags = Flags::DISAMBIGUATE_ESCAPE_CODES | Flags::REPORT_EVENT_TYPES;
    let pushed = crossterm::execute!(
        std::io::stdout(),
        PushKeyboardEnhancementFlags(flags),
        crossterm::event::EnableFocusChange
    )
    .is_ok();
    KEY_RELEASE_PUSHED.store(pushed, std::sync::atomic::Ordering::SeqCst);
    pushed
}

fn pop_key_release_reporting() {
    if KEY_RELEASE_PUSHED.swap(false, std::sync::atomic::Ordering::SeqCst) {
        let _ = crossterm::execute!(
            std::io::stdout(),
            crossterm::event::PopKeyboardEnhancementFlags,
            crossterm::event::DisableFocusChange
        );
    }
}

/// A panic message of a thread other than the UI's, printed once the terminal is restored.
static OTHER_PANIC: std::sync::Mutex<Option<String>> = std::sync::Mutex::new(None);

fn other_thread_panic() -> Option<String> {
    match OTHER_PANIC.lock() {
        Ok(mut p) => p.take(),
        Err(p) => p.into_inner().take(),
    }
}

/// ratatui::init's hook restores the terminal before the default hook prints, but on every thread and
/// without turning mouse reporting off. Here a panic on the UI thread turns mouse reporting off too and
/// then runs that hook (terminal restored, then the message printed on the normal screen); a panic on
/// another thread (the engine's) leaves the screen alone: the message goes to the log file, the UI
/// shows "ENGINE STOPPED" and the message is printed after quitting.
fn install_panic_hook() {
    let ratatui_hook = std::panic::take_hook();
    let ui_thread = std::thread::current().id();
    std::panic::set_hook(Box::new(move |info| {
        if std::thread::current().id() == ui_thread {
            pop_key_release_reporting();
            let _ = crossterm::execute!(std::io::stdout(), crossterm::event::DisableMouseCapture);
            ratatui_hook(info);
            return;
        }
        let name = std::thread::current().name().unwrap_or("unnamed").to_string();
        let msg = format!("thread {name} panicked: {info}");
        tracing::error!("{msg}");
        match OTHER_PANIC.lock() {
            Ok(mut p) => *p = Some(msg),
            Err(p) => *p.into_inner() = Some(msg),
        }
    }));
}

/// After SIGHUP/SIGTERM/SIGINT the UI loop normally sees the quit flag and leaves within a frame. When
/// the terminal is gone (an SSH drop, a closed tmux pane), crossterm's poll can spin forever reading
/// the closed tty and never return to the loop (seen on crossterm 0.29), so this thread finishes the
/// job: it stops the engine (the e-stop is already latched, the recording gets closed), restores what
/// it can of the terminal and exits.
fn spawn_hangup_watchdog(
    quit: std::sync::Arc<std::sync::atomic::AtomicBool>,
    stop: std::sync::mpsc::Sender<Request>,
    done: std::sync::mpsc::Receiver<()>,
) {
    let _ = std::thread::Builder::new().name("hangup".into()).spawn(move || {
        while !quit.load(std::sync::atomic::Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(100));
        }
        // Grace for the normal path, which ends the process before this wakes up.
        std::thread::sleep(Duration::from_secs(2));
        tracing::warn!("the UI did not leave after a signal; stopping the engine from the watchdog");
        let _ = stop.send(Request::Quit);
        let _ = done.recv_timeout(Duration::from_secs(5));
        pop_key_release_reporting();
        // try_restore, not restore: the terminal is gone, and restore's eprintln of the failure would
        // panic on the dead stderr (EIO) and end this thread before it exits the process.
        let _ = ratatui::try_restore();
        std::process::exit(1);
    });
}

/// Apply one binding to the model (UI actions) or forward it to the engine. Returns true to quit.
pub fn apply_binding(b: &Binding, m: &mut UiModel, send: &mut dyn FnMut(Command)) -> bool {
    match b {
        Binding::Engine(cmd) => send(cmd.clone()),
        Binding::Ui(a) => match a {
            UiAction::Quit => return true,
            UiAction::Help => m.help = !m.help,
            UiAction::NextTab => m.tab = Tab::ALL[(m.tab.index() + 1) % Tab::ALL.len()],
            UiAction::PrevTab => m.tab = Tab::ALL[(m.tab.index() + Tab::ALL.len() - 1) % Tab::ALL.len()],
            UiAction::Tab(n) => m.tab = Tab::ALL[*n],
            UiAction::SelectPrev => m.selected_cube = m.selected_cube.saturating_sub(1),
            UiAction::SelectNext => m.selected_cube += 1,
            UiAction::PickTarget => match m.highlighted_target() {
                Some(id) => send(Command::Select { id }),
                None => m.push_log(0.0, LogLevel::Warn, "no target cube in view to pick".into()),
            },
            UiAction::CommandLine => {
                m.prompt = Some(String::new());
                m.history_pos = None;
            }
            UiAction::Replay(c) => replay_request(m, *c),
            UiAction::JogJoint(step) => jog::select(m, *step),
            // A jog reached without its key event (see `handle_key` for held keys): one lease's move.
            UiAction::Jog { .. } => {
                if let Some(cmd) = b.jog_command(jog::jog_joint(m)) {
                    send(cmd);
                }
            }
        },
    }
    false
}

/// Queue a replay control for the engine thread, or say there is no replay.
fn replay_request(m: &mut UiModel, c: replay::ReplayControl) {
    if m.replay.is_some() {
        m.replay_requests.push(c);
    } else {
        let t = m.state.as_ref().map(|s| s.time).unwrap_or(0.0);
        m.push_log(
            t,
            LogLevel::Warn,
            "live session: nothing to replay (`softgrasp replay SESSION` opens a recording)".into(),
        );
    }
}

/// One key event from the terminal: a release may end a jog; with the `:` command line open the line
/// takes the key; otherwise the key map's binding runs (a jog key is held to move, see [`jog`]).
/// Returns true to quit.
pub fn handle_key(k: &KeyEvent, keys: &KeyMap, m: &mut UiModel, send: &mut dyn FnMut(Command)) -> bool {
    if k.kind == KeyEventKind::Release {
        jog::release(k, keys, m, send);
        return false;
    }
    if m.prompt.is_some() {
        return prompt_key(k, keys, m, send);
    }
    // Esc closes an overlay (the help; the command line closes itself in `prompt_key`), whatever the
    // key map binds it to.
    if k.code == KeyCode::Esc && m.help {
        m.help = false;
        return false;
    }
    match keys.lookup(k) {
        Some(b) if jog::press(k, b, m, send) => false,
        Some(b) => apply_binding(b, m, send),
        None => {
            if let Some(name) = keymap::key_name(k) {
                m.status = format!("key {name} is not bound (? lists the keys)");
            }
            false
        }
    }
}

/// A key while the `:` command line is open. Printable keys edit the line (space types a space); enter
/// parses it as a [`Command`] and sends it, or leaves it open with the parse error in the status line;
/// esc closes it; up/down recall earlier lines. Keys with ctrl keep their bindings, so ctrl-space
/// still latches the e-stop. Returns true to quit (`:quit`).
pub fn prompt_key(k: &KeyEvent, keys: &KeyMap, m: &mut UiModel, send: &mut dyn FnMut(Command)) -> bool {
    let Some(line) = m.prompt.as_mut() else {
        return false;
    };
    if k.modifiers.contains(KeyModifiers::CONTROL) {
        if let Some(b) = keys.lookup(k) {
            return apply_binding(b, m, send);
        }
        return false;
    }
    match k.code {
        KeyCode::Esc => m.prompt = None,
        KeyCode::Backspace => {
            line.pop();
        }
        KeyCode::Char(c) => line.push(c),
        KeyCode::Up | KeyCode::Down if !m.history.is_empty() => {
            let last = m.history.len() - 1;
            let pos = match (k.code, m.history_pos) {
                (KeyCode::Up, None) => Some(last),
                (KeyCode::Up, Some(p)) => Some(p.saturating_sub(1)),
                (_, Some(p)) if p < last => Some(p + 1),
                _ => None,
            };
            m.history_pos = pos;
            *line = pos.map(|p| m.history[p].clone()).unwrap_or_default();
        }
        KeyCode::Enter => {
            let text = line.trim().to_string();
            if text.is_empty() {
                m.prompt = None;
                return false;
            }
            // Replay lines (`seek 3.5`, `speed 2`) drive the replay, not the engine.
            if let Some(parsed) = replay::ReplayControl::parse_line(&text) {
                match parsed {
                    Ok(c) => {
                        m.prompt = None;
                        m.history_pos = None;
                        if m.history.last() != Some(&text) {
                            m.history.push(text.clone());
                        }
                        m.status = format!("replay: {text}");
                        replay_request(m, c);
                    }
                    Err(e) => {
                        let t = m.state.as_ref().map(|s| s.time).unwrap_or(0.0);
                        m.push_log(t, LogLevel::Warn, format!(":{text}: {e}"));
                    }
                }
                return false;
            }
            match text.parse::<Command>() {
                Ok(cmd) => {
                    m.prompt = None;
                    m.history_pos = None;
                    if m.history.last() != Some(&text) {
                        m.history.push(text);
                    }
                    if cmd == Command::Quit {
                        return true;
                    }
                    m.status = format!("sent: {cmd}");
                    send(cmd);
                }
                Err(e) => {
                    let msg = format!(":{text}: {e}");
                    m.push_log(
                        m.state.as_ref().map(|s| s.time).unwrap_or(0.0),
                        LogLevel::Warn,
                        msg,
                    );
                }
            }
        }
        _ => {}
    }
    false
}

/// One frame inside a synchronized update (DEC mode 2026): a terminal that knows the mode shows the frame
/// whole, never half old and half new (over SSH a big frame spans several packets); one that does not
/// ignores the two sequences.
fn draw_synchronized(
    terminal: &mut ratatui::DefaultTerminal,
    render: impl FnOnce(&mut ratatui::Frame),
) -> Result<()> {
    use crossterm::terminal::{BeginSynchronizedUpdate, EndSynchronizedUpdate};
    crossterm::queue!(terminal.backend_mut(), BeginSynchronizedUpdate)?;
    terminal.draw(render)?;
    crossterm::execute!(terminal.backend_mut(), EndSynchronizedUpdate)?;
    Ok(())
}

fn ui_loop(
    terminal: &mut ratatui::DefaultTerminal,
    host: &EngineHost,
    keys: &KeyMap,
    fps: u32,
    quit: &std::sync::atomic::AtomicBool,
    mut m: UiModel,
) -> Result<()> {
    if std::env::var_os("SSH_CONNECTION").is_some() {
        // A camera image is most of a screen of true-colour cells: one a second is enough over SSH.
        m.frame_period = Duration::from_secs(1);
    }
    let frame_time = Duration::from_secs_f64(1.0 / fps as f64);
    let mut last_draw = Instant::now() - frame_time;
    let mut dirty = true;
    let mut input = false;
    let mut size = terminal.size()?;
    loop {
        if quit.load(std::sync::atomic::Ordering::SeqCst) {
            // A signal latched the e-stop; leave cleanly so the engine holds the arm and closes files.
            return Ok(());
        }
        host.send(Request::Heartbeat);
        for c in m.replay_requests.drain(..) {
            host.send(Request::Replay(c));
        }
        // Drain every snapshot before drawing: the latest state wins, every event is kept.
        while let Ok(snap) = host.rx.try_recv() {
            if snap.reset {
                m.reset_history(snap.replay.as_ref().map(|r| r.time).unwrap_or(snap.state.time));
            }
            m.replay = snap.replay;
            for e in &snap.events {
                m.apply_event(e);
            }
            for err in snap.errors {
                m.push_log(snap.state.time, LogLevel::Warn, err);
            }
            m.apply_state(snap.state);
            dirty = true;
        }
        if !host.is_alive() && m.engine_alive {
            m.engine_alive = false;
            dirty = true;
        }
        // The camera image is encoded on a thread of its own: draw its encoding once it is back.
        if m.camera_image
            .borrow_mut()
            .as_mut()
            .is_some_and(|c| c.take_arrived())
        {
            dirty = true;
        }
        // The cap is for engine snapshots; what the operator typed is drawn at once (keys come at human
        // rate, and key-to-screen latency is what makes the UI feel responsive).
        if dirty && (input || last_draw.elapsed() >= frame_time) {
            draw_synchronized(terminal, |f| view::draw(f, &m, keys))?;
            if m.state.is_some() && host::test_panic("ui") {
                panic!("test panic on the UI thread (SOFTGRASP_TEST_PANIC=ui)");
            }
            last_draw = Instant::now();
            dirty = false;
            input = false;
        }
        let wait = frame_time
            .saturating_sub(last_draw.elapsed())
            .max(Duration::from_millis(5));
        if !event::poll(wait)? {
            continue;
        }
        let mut send = |c: Command| host.send(Request::Submit(c));
        input = true;
        match event::read()? {
            TermEvent::Key(k) => {
                if handle_key(&k, keys, &mut m, &mut send) {
                    return Ok(());
                }
                dirty = true;
            }
            // A terminal that reports releases may never report this one once it loses the focus.
            TermEvent::FocusLost if m.jog_key.is_some() && m.key_release => {
                m.jog_key = None;
                m.status = "jog stop: the terminal lost the focus".into();
                send(Command::JogStop);
                dirty = true;
            }
            // Row 2 holds the tabs: a click picks the tab under the pointer.
            TermEvent::Mouse(me) if me.kind == MouseEventKind::Down(MouseButton::Left) && me.row == 2 => {
                let mut x = 0u16;
                for (i, t) in Tab::ALL.iter().enumerate() {
                    let w = format!("{} {}", i + 1, t.title()).len() as u16 + 3;
                    if me.column < x + w {
                        m.tab = *t;
                        break;
                    }
                    x += w;
                }
                dirty = true;
            }
            // On the camera screen a click on a target cube's row highlights it; a second click picks it.
            TermEvent::Mouse(me)
                if me.kind == MouseEventKind::Down(MouseButton::Left) && m.tab == Tab::Camera =>
            {
                let area = ratatui::layout::Rect::new(0, 0, size.width, size.height);
                let table = screens::camera::camera_columns(view::main_rows(area)[2])[1];
                // Border and header row above the first cube.
                let first = table.y + 2;
                if me.column >= table.x && me.column < table.x + table.width && me.row >= first {
                    let cubes = m.cubes();
                    let per_cube = screens::camera::cube_row_height(table);
                    if let Some(c) = cubes.get(((me.row - first) / per_cube) as usize) {
                        let targets: Vec<u32> = cubes
                            .iter()
                            .filter(|c| c.id != softgrasp_engine::devices::HAND_CUBE_ID)
                            .map(|c| c.id)
                            .collect();
                        if let Some(i) = targets.iter().position(|id| *id == c.id) {
                            if m.selected_cube == i && m.highlighted_target() == Some(c.id) {
                                send(Command::Select { id: c.id });
                            }
                            m.selected_cube = i;
                        }
                    }
                }
                dirty = true;
            }
            TermEvent::Resize(w, h) => {
                size = ratatui::layout::Size { width: w, height: h };
                terminal.autoresize()?;
                dirty = true;
            }
            _ => {}
        }
    }
}

/// Used by the snapshot tests: draw a model into a TestBackend.
#[cfg(test)]
pub fn render_to_buffer(
    m: &UiModel,
    keys: &KeyMap,
    width: u16,
    height: u16,
) -> Result<ratatui::buffer::Buffer> {
    let mut t = ratatui::Terminal::new(ratatui::backend::TestBackend::new(width, height))?;
    t.draw(|f| view::draw(f, m, keys))?;
    Ok(t.backend().buffer().clone())
}

#[cfg(test)]
mod tests;
