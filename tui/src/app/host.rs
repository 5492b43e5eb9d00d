//! The engine in its own thread: the UI sends [`Request`]s and receives [`Snapshot`]s, so drawing never
//! waits on a device or a training epoch. The host also runs the deadman: when the front end stops
//! sending heartbeats while the arm moves, it latches the e-stop.

use super::replay::{ReplayControl, ReplayDriver, ReplayStatus};
use softgrasp_engine::engine::Monitor;
use softgrasp_engine::{Command, Engine, EngineState, Event};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A deliberate panic for the end-to-end test that proves the terminal is restored before a panic
/// prints: `SOFTGRASP_TEST_PANIC=ui` panics the UI thread after its first frame, `=engine` the engine
/// thread (below). Read only in debug builds (what `cargo test` builds); a release build has no
/// such switch.
pub fn test_panic(thread: &str) -> bool {
    cfg!(debug_assertions) && std::env::var("SOFTGRASP_TEST_PANIC").is_ok_and(|v| v == thread)
}

/// A heartbeat older than this stops motion. The issue asks for a stop within 200 ms of the front end's
/// last heartbeat; the engine sees a heartbeat up to one control period after it was sent and stops at
/// the deadline (`cargo run --release -p softgrasp-eval --example safety_bench`), so the limit is a
/// period and some scheduling slack inside 200 ms.
pub const DEADMAN_TIMEOUT: Duration = Duration::from_millis(180);
/// How often snapshots are published at most.
const SNAPSHOT_PERIOD: Duration = Duration::from_millis(30);

pub enum Request {
    Submit(Command),
    Heartbeat,
    Quit,
    /// Play/pause, speed, step, seek (a replay only).
    Replay(ReplayControl),
}

/// Camera and tactile polled for display: what the screens show live, and what a watched replay reads.
pub fn display_monitor() -> Monitor {
    Monitor::new(0.1, 0.05)
}

pub struct Snapshot {
    pub state: EngineState,
    pub events: Vec<Event>,
    /// Errors from commands this front end submitted (already also in `events` as warnings).
    pub errors: Vec<String>,
    /// Set when the engine plays a recording.
    pub replay: Option<ReplayStatus>,
    /// The replay moved back (or jumped): what the UI accumulated from events (loss curves, phases,
    /// joint traces) no longer matches and must be dropped before `events` are applied.
    pub reset: bool,
}

pub struct EngineHost {
    pub tx: Sender<Request>,
    pub rx: Receiver<Snapshot>,
    thread: Option<JoinHandle<()>>,
    /// Disconnects when the engine thread ends (its sender lives in that thread).
    done: Option<Receiver<()>>,
}

impl EngineHost {
    pub fn spawn(mut engine: Engine) -> EngineHost {
        engine.set_monitor(Some(display_monitor()));
        EngineHost::start(engine, None)
    }

    /// The engine of a replay, driven by its source instead of plain ticks. Watching, the monitor reads
    /// the replayed camera and tactile board for the screens (a watched replay answers any number of
    /// reads); a rerun has none, since every extra read would take a recorded answer meant for a job.
    pub fn spawn_replay(mut engine: Engine, replay: ReplayDriver) -> EngineHost {
        if replay.source().mode() == softgrasp_engine::session::replay::ReplayMode::Watch {
            engine.set_monitor(Some(display_monitor()));
        }
        EngineHost::start(engine, Some(replay))
    }

    fn start(engine: Engine, replay: Option<ReplayDriver>) -> EngineHost {
        let (tx, req_rx) = mpsc::channel::<Request>();
        let (snap_tx, rx) = mpsc::channel::<Snapshot>();
        let (done_tx, done) = mpsc::channel::<()>();
        let thread = std::thread::Builder::new()
            .name("engine".into())
            .spawn(move || {
                crate::setup::promote_engine_thread();
                host_loop(engine, req_rx, snap_tx, replay);
                drop(done_tx);
            })
            .ok();
        EngineHost {
            tx,
            rx,
            thread,
            done: Some(done),
        }
    }

    /// A way to stop the engine from another thread and learn when it has finished: for the hang-up
    /// watchdog, which must not depend on the UI thread (that may be stuck reading a closed terminal).
    pub fn take_stopper(&mut self) -> Option<(Sender<Request>, Receiver<()>)> {
        self.done.take().map(|d| (self.tx.clone(), d))
    }

    pub fn send(&self, r: Request) {
        // A closed channel means the engine thread ended; the UI notices through `is_alive`.
        let _ = self.tx.send(r);
    }

    pub fn is_alive(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    pub fn shutdown(mut self) {
        let _ = self.tx.send(Request::Quit);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn host_loop(
    mut engine: Engine,
    rx: Receiver<Request>,
    tx: Sender<Snapshot>,
    mut replay: Option<ReplayDriver>,
) {
    let mut last_publish = Instant::now() - SNAPSHOT_PERIOD;
    let mut errors = Vec::new();
    // The engine runs the deadman on its own clock, checked before every control period's command.
    engine.set_wall_deadman(DEADMAN_TIMEOUT.as_secs_f64());
    loop {
        // Drain every request before ticking, so an e-stop is never queued behind work. When idle, wait
        // up to 10 ms for the UI instead of spinning, but never longer: the engine must keep ticking and
        // publishing however fast heartbeats arrive. A replay is paced by the wall clock: it always waits.
        let busy = engine.can_progress() && replay.is_none();
        let deadline = Instant::now() + Duration::from_millis(if busy { 0 } else { 10 });
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let req = match rx.recv_timeout(left) {
                Ok(r) => r,
                Err(RecvTimeoutError::Timeout) => break,
                Err(RecvTimeoutError::Disconnected) => {
                    finish(&mut engine);
                    return;
                }
            };
            match req {
                Request::Submit(cmd) => {
                    if cmd == Command::Quit {
                        finish(&mut engine);
                        return;
                    }
                    if let Some(Err(e)) = replay.as_ref().map(|r| r.accepts(&cmd)) {
                        errors.push(e);
                        continue;
                    }
                    if let Err(e) = engine.submit(cmd) {
                        errors.push(e.to_string());
                    }
                }
                Request::Heartbeat => engine.heartbeat(),
                Request::Quit => {
                    finish(&mut engine);
                    return;
                }
                Request::Replay(c) => match replay.as_mut() {
                    Some(r) => {
                        if let Err(e) = r.control(&mut engine, c) {
                            errors.push(e);
                        }
                    }
                    None => {
                        errors.push("not a replay: start `softgrasp replay SESSION` to review one".into())
                    }
                },
            }
        }
        // After the first snapshot, so the UI is up when the thread dies (see `test_panic`).
        if last_publish.elapsed() < SNAPSHOT_PERIOD && test_panic("engine") {
            panic!("test panic on the engine thread (SOFTGRASP_TEST_PANIC=engine)");
        }
        match replay.as_mut() {
            Some(r) => r.advance(&mut engine),
            None => {
                if let Err(e) = engine.tick() {
                    errors.push(e.to_string());
                }
            }
        }
        if last_publish.elapsed() >= SNAPSHOT_PERIOD {
            last_publish = Instant::now();
            let mut state = engine.state();
            let mut events = Vec::new();
            let mut reset = false;
            let mut status = None;
            if let Some(r) = replay.as_mut() {
                let (replayed, r_reset, s) = r.publish(&mut state.job);
                events = replayed;
                reset = r_reset;
                status = Some(s);
            }
            events.extend(engine.drain_events());
            let snap = Snapshot {
                state,
                events,
                errors: std::mem::take(&mut errors),
                replay: status,
                reset,
            };
            if tx.send(snap).is_err() {
                finish(&mut engine);
                return;
            }
        }
    }
}

fn finish(engine: &mut Engine) {
    if let Err(e) = engine.shutdown() {
        tracing::error!(%e, "engine shutdown");
    }
}
