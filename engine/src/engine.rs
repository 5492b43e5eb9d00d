//! The engine: owns the devices (arm behind the safety decorators), the learned models and the running
//! job, and advances everything one control period per [`Engine::tick`]. Both front ends drive it the same
//! way: [`Engine::submit`] a [`Command`], tick while [`Engine::is_busy`], drain [`Event`]s, draw
//! [`Engine::state`].
//!
//! Long operations (babbling, training, reaching, the grasp task) are [`Job`]s that advance by one control
//! period (or one training epoch) per step, so the e-stop, pause and the deadman act within one period and
//! a UI thread is never blocked.

use crate::clock::Clock;
use crate::command::{Command, CompareOp};
use crate::devices::{
    ArmState, CameraStatus, CubeDetection, DeviceError, Devices, GripperState, Sighting, TactileFrame,
};
use crate::event::Event;
use crate::joints::JointAngles;
use crate::safety::EStop;
use serde::Serialize;
pub use softgrasp_hal::scene::SceneControl;
use std::sync::Arc;

#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error("`{command}` refused: job `{job}` is running (pause, cancel or wait for it)")]
    Busy { job: String, command: String },
    #[error(transparent)]
    Device(#[from] DeviceError),
    #[error("`{command}` needs the simulator (no simulated scene with real devices)")]
    NoSimulator { command: String },
    #[error("e-stop is latched ({reason}); `reset` it first")]
    EStopLatched { reason: String },
    #[error("expect {path} {op} {expected}: actual value is {actual}")]
    ExpectFailed {
        path: String,
        op: &'static str,
        expected: String,
        actual: String,
    },
    #[error("expect: no state field {path:?} (known top-level fields: {known})")]
    UnknownPath { path: String, known: String },
    #[error("{0}")]
    NotReady(String),
    #[error("{0}")]
    Invalid(String),
    #[error("{what} {path}: {reason}")]
    File {
        what: &'static str,
        path: String,
        reason: String,
    },
    #[error("job `{job}` failed: {reason}")]
    JobFailed { job: String, reason: String },
    /// A job that needs a device this engine does not have (a real arm given no camera or no tactile
    /// board), refused before anything moved.
    #[error("`{command}` refused: no {device}: {reason}")]
    DeviceMissing {
        command: String,
        device: &'static str,
        reason: String,
    },
    /// The camera's link is down (a stream that died, a device unplugged): the job that looked is paused,
    /// not failed, and goes on when the camera is back.
    #[error("{0}")]
    CameraLost(DeviceError),
}

/// What a job reports after one step.
pub enum JobStatus {
    Running,
    /// Finished, with its summary for the `job_finished` event.
    Done(serde_json::Value),
}

/// Everything a job may touch during one step.
pub struct JobCtx<'a> {
    pub clock: &'a dyn Clock,
    pub devices: &'a mut Devices,
    pub learned: &'a mut crate::learned::Learned,
    pub events: &'a mut Vec<Event>,
    pub scene: Option<&'a mut (dyn SceneControl + 'static)>,
}

/// How long, in wall-clock seconds, a job waits for an image taken after it asked (after the arm
/// settled) before it calls the camera frozen. A live camera delivers one within a frame period or two
/// (5 frames at 5 fps); the simulator's and a file's answer at once. On a clock with no wall rate
/// (simulated time) it is this many simulated seconds.
pub const FRAME_WAIT: f64 = 1.0;

/// A job's request for a camera image taken at or after `not_before` (clock seconds): kept by the job
/// across control periods until [`JobCtx::look`] answers it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameRequest {
    pub not_before: f64,
    /// When the wait ends; set by the first look, and again after the camera's link came back.
    deadline: Option<f64>,
}

impl FrameRequest {
    pub fn after(not_before: f64) -> FrameRequest {
        FrameRequest {
            not_before,
            deadline: None,
        }
    }
}

impl JobCtx<'_> {
    pub fn now(&self) -> f64 {
        self.clock.now()
    }

    /// The camera's observation of an image taken at or after `request.not_before` (e.g. when the arm
    /// settled), or None while no such image has come: the job holds the arm and looks again next control
    /// period. A stale image is never handed out, so no pose pairs the joints with where the hand was
    /// before. After [`FRAME_WAIT`] without one the camera looks frozen: bad data, the job fails. A
    /// camera whose link is down gives [`EngineError::CameraLost`]: the engine pauses the job until the
    /// camera is back.
    pub fn look(
        &mut self,
        request: &mut FrameRequest,
    ) -> Result<Option<crate::devices::CameraObservation>, EngineError> {
        let now = self.clock.now();
        let wait = FRAME_WAIT * self.clock.wall_rate().unwrap_or(1.0);
        let deadline = *request.deadline.get_or_insert(now + wait);
        match self.devices.camera.observe_since(request.not_before) {
            Ok(Sighting::Seen(obs)) => Ok(Some(obs)),
            Ok(Sighting::NotYet { .. }) if now <= deadline => Ok(None),
            Ok(Sighting::NotYet { newest }) => {
                let newest = match newest {
                    Some(t) => format!("the newest was taken at {t:.3} s, {:.2} s before now", now - t),
                    None => "it has none".to_string(),
                };
                Err(EngineError::Device(DeviceError::BadData {
                    device: self.devices.camera.describe(),
                    reason: format!(
                        "no image taken after {:.3} s came within {wait:.1} s ({newest}): the camera looks \
                         frozen, its poses are not used",
                        request.not_before,
                    ),
                }))
            }
            Err(e) if e.is_link_loss() => {
                // The wait starts again once the link is back.
                request.deadline = None;
                Err(EngineError::CameraLost(e))
            }
            Err(e) => Err(e.into()),
        }
    }

    pub fn emit(&mut self, e: Event) {
        self.events.push(e);
    }
}

/// A long-running operation, advanced one control period (or one epoch) per step.
pub trait Job: Send {
    fn name(&self) -> String;
    fn step(&mut self, ctx: &mut JobCtx<'_>) -> Result<JobStatus, EngineError>;
    /// (done, total) for progress gauges; total 0 when unknown.
    fn progress(&self) -> (u64, u64) {
        (0, 0)
    }
    /// True for jobs that move the arm: they pace the clock to the control period and stop on e-stop.
    fn moves_arm(&self) -> bool;
    /// True for jobs that look at the hand cube (IK babbling, reach, grasp): refused before they start
    /// when the camera does not watch the arm ([`crate::devices::NoCamera`]).
    fn needs_camera(&self) -> bool {
        false
    }
    /// True for jobs that read the tactile board and drive the pump (the grasp task): refused before
    /// they start when there is none ([`crate::devices::NoTactile`]).
    fn needs_tactile(&self) -> bool {
        false
    }
    /// A command addressed to the running job (`step`, `run`, `abort` ...). Return false when the job
    /// does not take it.
    fn handle(&mut self, _cmd: &Command, _ctx: &mut JobCtx<'_>) -> Result<bool, EngineError> {
        Ok(false)
    }
    /// A JSON snapshot of the job for the state (plans, phases ...).
    fn snapshot(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
    /// The CPG action the job is running, if any: recorded on the `cpg` stream every control period.
    fn cpg_state(&self) -> Option<crate::cpg::CpgState> {
        None
    }
    /// True while the job waits for the operator (a step-by-step task showing its next plan): the
    /// engine counts it as idle, so a script's line ends there and the next line can be `step`.
    fn awaiting_operator(&self) -> bool {
        false
    }
    /// A job that ended inside [`Job::handle`] (`abort`, `release`) returns its summary here once; the
    /// engine then finishes it even while it is paused or held by the e-stop.
    fn take_finished(&mut self) -> Option<serde_json::Value> {
        None
    }
}

/// Where a front end sends what should be recorded. Implemented by the session recorder.
pub trait Recorder: Send {
    /// Record one message on `stream` at clock time `time`.
    fn record(&mut self, stream: &str, time: f64, message: &serde_json::Value);
    /// Close the recording cleanly.
    fn finish(&mut self) -> Result<(), String>;
    fn name(&self) -> String;
}

#[derive(Debug, Clone, Serialize)]
pub struct JobInfo {
    pub name: String,
    pub paused: bool,
    pub done: u64,
    pub total: u64,
    pub detail: serde_json::Value,
}

#[derive(Debug, Clone, Serialize)]
pub struct DeviceSummary {
    pub arm: String,
    pub arm_link: crate::devices::LinkState,
    pub camera: String,
    /// Link, frame rate, dropped frames and age of the frame in use.
    pub camera_status: CameraStatus,
    /// False when no camera watches the arm (a real arm given no `--camera`): IK babbling, reach and
    /// grasp are refused.
    pub camera_watches_arm: bool,
    pub tactile: String,
    pub gripper: String,
}

/// A snapshot for drawing and for script `expect`s.
#[derive(Debug, Clone, Serialize)]
pub struct EngineState {
    pub time: f64,
    pub devices: DeviceSummary,
    pub arm: Option<ArmState>,
    pub gripper: Option<GripperState>,
    pub estop: bool,
    pub estop_reason: Option<String>,
    pub job: Option<JobInfo>,
    pub recording: Option<String>,
    pub selected_target: Option<u32>,
    pub learned: crate::learned::LearnedSummary,
    /// The last finished job's summary, for `expect last.xxx`.
    pub last: serde_json::Value,
    /// Latest tactile frame, when monitoring (TUI) or a job read one.
    pub tactile: Option<TactileFrame>,
    /// Latest camera detections (time, cubes), when monitoring or a job looked.
    pub cubes: Option<(f64, Vec<CubeDetection>)>,
    /// Latest camera image (time, frame) the monitor saw, for front ends that show it (the pixels are
    /// shared, not copied; not serialised).
    #[serde(skip)]
    pub frame: Option<(f64, crate::devices::Frame)>,
}

pub struct Engine {
    clock: Arc<dyn Clock>,
    devices: Devices,
    estop: EStop,
    estop_seen: bool,
    learned: crate::learned::Learned,
    job: Option<Box<dyn Job>>,
    paused: bool,
    wait_until: Option<f64>,
    next_period: f64,
    events: Vec<Event>,
    scene: Option<Box<dyn SceneControl>>,
    recorder: Option<Box<dyn Recorder>>,
    /// The device taps feeding the recording (installed by whoever built the devices), and where
    /// `record NAME` puts sessions.
    tap: Option<crate::session::tap::Tap>,
    session_settings: crate::session::SessionSettings,
    selected_target: Option<u32>,
    last_arm: Option<ArmState>,
    last_gripper: Option<GripperState>,
    last_summary: serde_json::Value,
    monitor: Option<Monitor>,
    last_tactile: Option<TactileFrame>,
    last_cubes: Option<(f64, Vec<CubeDetection>)>,
    last_frame: Option<(f64, crate::devices::Frame)>,
    deadman: Option<Deadman>,
    /// The running job is paused because the camera's link went down (since when, why): it goes on when
    /// the camera is back, and fails after `camera_outage_limit`.
    camera_wait: Option<(f64, String)>,
    camera_outage_limit: f64,
    /// When the camera's status was last recorded (`camera_status` stream, once a second).
    camera_status_recorded: f64,
    /// What the devices need alive as long as the engine (a stream server the camera watches).
    kept_alive: Vec<Box<dyn std::any::Any + Send>>,
}

/// How long, in wall-clock seconds, a job waits for a lost camera to come back before it fails.
pub const CAMERA_OUTAGE_LIMIT: f64 = 120.0;

/// The deadman: a front end in another thread (the TUI) must send heartbeats while the arm moves; when
/// they stop for `timeout` seconds of the engine's clock, the e-stop latches.
#[derive(Debug, Clone, Copy)]
struct Deadman {
    timeout: f64,
    last_heartbeat: f64,
    fired: bool,
}

/// How often a front end wants the sensors polled while nothing else reads them.
#[derive(Debug, Clone, Copy)]
pub struct Monitor {
    pub camera_period: f64,
    pub tactile_period: f64,
    next_camera: f64,
    next_tactile: f64,
}

impl Monitor {
    pub fn new(camera_period: f64, tactile_period: f64) -> Monitor {
        Monitor {
            camera_period,
            tactile_period,
            next_camera: 0.0,
            next_tactile: 0.0,
        }
    }
}

pub use softgrasp_hal::joints::REST_POSE;

impl Engine {
    /// `devices.arm` must already be wrapped by [`crate::safety::safe_arm`] with the same `estop`.
    pub fn new(
        clock: Arc<dyn Clock>,
        devices: Devices,
        estop: EStop,
        scene: Option<Box<dyn SceneControl>>,
    ) -> Engine {
        let next_period = clock.now();
        Engine {
            clock,
            devices,
            estop,
            estop_seen: false,
            learned: crate::learned::Learned::default(),
            job: None,
            paused: false,
            wait_until: None,
            next_period,
            events: Vec::new(),
            scene,
            recorder: None,
            tap: None,
            session_settings: crate::session::SessionSettings::default(),
            selected_target: None,
            last_arm: None,
            last_gripper: None,
            last_summary: serde_json::Value::Null,
            monitor: None,
            last_tactile: None,
            last_cubes: None,
            last_frame: None,
            deadman: None,
            camera_wait: None,
            camera_outage_limit: CAMERA_OUTAGE_LIMIT,
            camera_status_recorded: f64::NEG_INFINITY,
            kept_alive: Vec::new(),
        }
    }

    /// Keep `thing` alive as long as the engine: something its devices depend on, such as the server of
    /// a stream its camera watches.
    pub fn keep_alive(&mut self, thing: Box<dyn std::any::Any + Send>) {
        self.kept_alive.push(thing);
    }

    /// How long (wall-clock seconds, converted to the engine's clock) a job paused by a lost camera waits
    /// for it before failing; [`CAMERA_OUTAGE_LIMIT`] unless set.
    pub fn set_camera_outage_limit(&mut self, wall_seconds: f64) {
        self.camera_outage_limit = wall_seconds;
    }

    /// Arm the deadman (`Some(timeout)`, seconds of the engine's clock) or disarm it. Armed, the engine
    /// latches the e-stop when no [`Engine::heartbeat`] came for `timeout` while a job moves the arm.
    pub fn set_deadman(&mut self, timeout: Option<f64>) {
        let now = self.clock.now();
        self.deadman = timeout.map(|timeout| Deadman {
            timeout,
            last_heartbeat: now,
            fired: false,
        });
    }

    /// Arm the deadman with a timeout in wall-clock seconds, converted to the engine's clock (a sped-up
    /// simulator counts it faster). On a clock with no wall rate (simulated time, a replay) nothing physical
    /// moves in wall time and the deadman stays off. Returns whether it was armed.
    pub fn set_wall_deadman(&mut self, wall_timeout: f64) -> bool {
        match self.clock.wall_rate() {
            Some(rate) => {
                self.set_deadman(Some(wall_timeout * rate));
                true
            }
            None => {
                self.set_deadman(None);
                false
            }
        }
    }

    /// The front end is alive.
    pub fn heartbeat(&mut self) {
        let now = self.clock.now();
        if let Some(d) = self.deadman.as_mut() {
            d.last_heartbeat = now;
            d.fired = false;
        }
    }

    /// Latch the e-stop when the armed deadman's heartbeat is overdue while the arm moves.
    fn check_deadman(&mut self) {
        let now = self.clock.now();
        let moving = self.state_moving();
        let Some(d) = self.deadman.as_mut() else { return };
        let silent = now - d.last_heartbeat;
        if moving && !d.fired && silent > d.timeout {
            d.fired = true;
            let reason = format!(
                "deadman: no heartbeat from the front end for {:.0} ms (limit {:.0} ms)",
                silent * 1e3,
                d.timeout * 1e3
            );
            self.trigger_estop(&reason);
        }
    }

    /// Poll camera and tactile board at these periods for display (the TUI). Off by default, so headless
    /// runs read sensors only when a job does and a seeded run stays the same with or without a screen.
    pub fn set_monitor(&mut self, monitor: Option<Monitor>) {
        self.monitor = monitor;
    }

    fn poll_monitor(&mut self) {
        let Some(mut m) = self.monitor else { return };
        let now = self.clock.now();
        if now >= m.next_tactile && self.devices.tactile.present() {
            m.next_tactile = now + m.tactile_period;
            match self.devices.tactile.read() {
                Ok(frame) => self.emit(Event::Tactile { frame }),
                Err(e) => self.emit(Event::DeviceFault {
                    time: now,
                    device: "tactile".into(),
                    reason: e.to_string(),
                }),
            }
        }
        if now >= m.next_camera && self.devices.camera.watches_arm() {
            m.next_camera = now + m.camera_period;
            match self.devices.camera.observe() {
                Ok(o) => {
                    if let Some(frame) = o.frame {
                        self.last_frame = Some((o.time, frame));
                    }
                    self.emit(Event::Detections {
                        time: o.time,
                        cubes: o.cubes,
                    })
                }
                Err(e) => self.emit(Event::DeviceFault {
                    time: now,
                    device: "camera".into(),
                    reason: e.to_string(),
                }),
            }
        }
        self.monitor = Some(m);
    }

    pub fn clock(&self) -> &Arc<dyn Clock> {
        &self.clock
    }
    pub fn estop_handle(&self) -> EStop {
        self.estop.clone()
    }
    pub fn learned(&self) -> &crate::learned::Learned {
        &self.learned
    }
    pub fn learned_mut(&mut self) -> &mut crate::learned::Learned {
        &mut self.learned
    }
    pub fn devices_mut(&mut self) -> &mut Devices {
        &mut self.devices
    }
    pub fn set_recorder(&mut self, recorder: Option<Box<dyn Recorder>>) -> Option<Box<dyn Recorder>> {
        if let Some(tap) = &self.tap {
            tap.set_active(recorder.is_some());
        }
        std::mem::replace(&mut self.recorder, recorder)
    }

    /// The taps around the devices (see [`crate::session::tap`]): with them a recording holds every
    /// device answer, and replays reproduce runs exactly.
    pub fn set_device_tap(&mut self, tap: crate::session::tap::Tap) {
        tap.set_active(self.recorder.is_some());
        self.tap = Some(tap);
    }

    /// Where `record NAME` writes and what it puts in the file's metadata.
    pub fn set_session_settings(&mut self, settings: crate::session::SessionSettings) {
        self.session_settings = settings;
    }

    /// Start recording to `<sessions root>/<name>/` (the `record NAME` command).
    pub fn start_recording(&mut self, name: &str) -> Result<(), EngineError> {
        if let Some(r) = &self.recorder {
            return Err(EngineError::Invalid(format!(
                "record {name}: already recording session {:?}; `record stop` first",
                r.name()
            )));
        }
        let dir = self.session_settings.root.join(name);
        let d = &self.devices;
        let devices = [
            ("arm", d.arm.describe()),
            ("camera", d.camera.describe()),
            ("tactile", d.tactile.describe()),
            ("gripper", d.gripper.describe()),
            ("arm_control_period", d.arm.control_period().to_string()),
        ]
        .map(|(k, v)| (k.to_string(), v));
        let clock = if self.clock.is_simulated() {
            "simulated"
        } else {
            "wall"
        };
        // What was learned before the recording starts goes into the session too (metadata says so):
        // a rerun of the session starts from it, as the run did.
        let learned = self.learned.summary();
        let learned_before = learned.ik_trained
            || learned.modulation_trained
            || learned.ik_samples > 0
            || learned.modulation_samples > 0;
        let mut settings = self.session_settings.clone();
        if learned_before {
            settings.extra.push((
                crate::session::replay::LEARNED_AT_START_KEY.to_string(),
                crate::session::replay::LEARNED_AT_START_DIR.to_string(),
            ));
        }
        let rec =
            crate::session::record::McapRecorder::create(&dir, &settings, &devices, clock).map_err(|e| {
                EngineError::File {
                    what: "session",
                    path: dir.display().to_string(),
                    reason: e.to_string(),
                }
            })?;
        if learned_before {
            if let Err(e) = self
                .learned
                .save_copy(&dir.join(crate::session::replay::LEARNED_AT_START_DIR))
            {
                let mut rec = rec;
                let _ = rec.finish();
                return Err(e);
            }
        }
        self.set_recorder(Some(Box::new(rec)));
        Ok(())
    }

    /// Finish the recording (the `record stop` command); the learned models go into the session folder.
    pub fn stop_recording(&mut self) -> Result<(), EngineError> {
        self.flush_taps();
        let Some(mut r) = self.set_recorder(None) else {
            return Err(EngineError::Invalid(
                "record stop: nothing is being recorded".into(),
            ));
        };
        let name = r.name();
        r.finish().map_err(|e| EngineError::File {
            what: "session",
            path: name.clone(),
            reason: e,
        })?;
        let dir = self.session_settings.root.join(&name);
        let learned = self.learned.summary();
        let anything = learned.modulation_samples > 0 || learned.ik_samples > 0;
        if dir.is_dir() && anything {
            self.learned.save(&dir)?;
            // Nothing learned during the recording: the copy taken at its start is the same files.
            crate::session::replay::drop_learned_at_start_if_same(&dir).map_err(|e| EngineError::File {
                what: "session",
                path: dir.display().to_string(),
                reason: e.to_string(),
            })?;
        }
        Ok(())
    }

    fn flush_taps(&mut self) {
        if let (Some(tap), Some(rec)) = (&self.tap, self.recorder.as_mut()) {
            for e in tap.drain() {
                rec.record(e.stream, e.time, &e.message);
            }
        }
    }

    fn emit(&mut self, e: Event) {
        self.events.push(e);
    }

    /// Events since the last drain, oldest first. They have already been recorded.
    pub fn drain_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.events)
    }

    fn flush_to_recorder(&mut self, from: usize) {
        // Sensor events a job emitted also feed the display state.
        for e in &self.events[from..] {
            match e {
                Event::Tactile { frame } => self.last_tactile = Some(frame.clone()),
                Event::Detections { time, cubes } => self.last_cubes = Some((*time, cubes.clone())),
                _ => {}
            }
        }
        self.flush_taps();
        let tapped = self.tap.is_some();
        if let Some(rec) = self.recorder.as_mut() {
            for e in &self.events[from..] {
                // The taps already recorded what the devices answered; these events are views of it.
                if tapped && crate::session::tap::TAP_STREAMS.contains(&e.stream()) {
                    continue;
                }
                if let Ok(v) = serde_json::to_value(e) {
                    let t = v
                        .get("time")
                        .and_then(|t| t.as_f64())
                        .unwrap_or_else(|| self.clock.now());
                    rec.record(e.stream(), t, &v);
                }
            }
        }
    }

    /// True while a job runs (even paused) or a `wait` has time left.
    pub fn is_busy(&self) -> bool {
        self.job.as_ref().is_some_and(|j| !j.awaiting_operator()) || self.wait_until.is_some()
    }

    /// True while a job that moves the arm runs (paused or not).
    pub fn state_moving(&self) -> bool {
        self.job.as_ref().is_some_and(|j| j.moves_arm()) && !self.paused
    }

    /// True when ticking would make progress (not paused, not held by the e-stop). A job paused by a
    /// lost camera counts: ticking is how it notices the camera is back.
    pub fn can_progress(&self) -> bool {
        self.wait_until.is_some()
            || (self.job.is_some()
                && (!self.paused || self.camera_wait.is_some())
                && !self.estop.is_latched())
    }

    /// The running job's camera went away: pause it (the arm holds its last command), say why.
    fn pause_for_camera(&mut self, lost: DeviceError) {
        let now = self.clock.now();
        let reason = lost.to_string();
        let first = self.camera_wait.is_none();
        if first {
            self.camera_wait = Some((now, reason.clone()));
        }
        self.emit(Event::DeviceFault {
            time: now,
            device: "camera".into(),
            reason: reason.clone(),
        });
        if !self.paused {
            self.paused = true;
            let job = self.job.as_ref().map(|j| j.name()).unwrap_or_default();
            self.emit(Event::JobPaused {
                time: now,
                job,
                reason: Some(format!("{reason}; it goes on when the camera is back")),
            });
        }
    }

    /// A job paused by a lost camera: resume it once the camera's link is up again, fail it when the
    /// camera stayed away longer than the outage limit.
    fn check_camera_wait(&mut self) -> Result<(), EngineError> {
        let Some((since, reason)) = self.camera_wait.clone() else {
            return Ok(());
        };
        let now = self.clock.now();
        let status = self.devices.camera.status();
        if status.link == crate::devices::LinkState::Connected {
            self.camera_wait = None;
            if self.paused {
                self.paused = false;
                self.next_period = now;
                let job = self.job.as_ref().map(|j| j.name()).unwrap_or_default();
                self.emit(Event::JobResumed { time: now, job });
            }
            return Ok(());
        }
        let limit = self.camera_outage_limit * self.clock.wall_rate().unwrap_or(1.0);
        if now - since > limit {
            self.camera_wait = None;
            self.paused = false;
            if let Some(job) = self.job.take() {
                let reason = format!(
                    "the camera ({}) was lost for {:.0} s (limit {:.0} s): {reason}",
                    self.devices.camera.describe(),
                    now - since,
                    limit
                );
                self.emit(Event::JobFailed {
                    time: now,
                    job: job.name(),
                    reason: reason.clone(),
                });
                if job.moves_arm() {
                    self.hold_measured();
                }
                return Err(EngineError::JobFailed {
                    job: job.name(),
                    reason,
                });
            }
        }
        Ok(())
    }

    fn ctx(&mut self) -> JobCtx<'_> {
        JobCtx {
            clock: &*self.clock,
            devices: &mut self.devices,
            learned: &mut self.learned,
            events: &mut self.events,
            scene: self.scene.as_deref_mut(),
        }
    }

    /// Take one operator command.
    pub fn submit(&mut self, cmd: Command) -> Result<(), EngineError> {
        let mark = self.events.len();
        let now = self.clock.now();
        self.emit(Event::Command {
            time: now,
            line: cmd.to_string(),
        });
        let r = self.dispatch(cmd);
        if let Err(e) = &r {
            self.emit(Event::Warning {
                time: now,
                message: e.to_string(),
            });
        }
        self.flush_to_recorder(mark);
        r
    }

    /// Start a job that no command names (evaluation drivers: the servo-only run of `eval servo`). The
    /// same checks as a command's job: refused while another job runs or while the e-stop is latched.
    pub fn start_job(&mut self, job: Box<dyn Job>) -> Result<(), EngineError> {
        let name = job.name();
        self.start(job, &name)
    }

    fn start(&mut self, job: Box<dyn Job>, line: &str) -> Result<(), EngineError> {
        if let Some(j) = &self.job {
            return Err(EngineError::Busy {
                job: j.name(),
                command: line.to_string(),
            });
        }
        if job.moves_arm() && self.estop.is_latched() {
            return Err(EngineError::EStopLatched {
                reason: self.estop.reason().unwrap_or_default(),
            });
        }
        if job.needs_camera() && !self.devices.camera.watches_arm() {
            return Err(EngineError::DeviceMissing {
                command: line.to_string(),
                device: "camera",
                reason: self.devices.camera.status().error.unwrap_or_default(),
            });
        }
        if job.needs_tactile() && !(self.devices.tactile.present() && self.devices.gripper.present()) {
            return Err(EngineError::DeviceMissing {
                command: line.to_string(),
                device: "tactile board",
                reason: format!(
                    "the grasp feels with the gripper's sensors and closes it with the pump: \
                     {} (tactile {}, pump {})",
                    "name the board with --tactile PATH",
                    self.devices.tactile.describe(),
                    self.devices.gripper.describe()
                ),
            });
        }
        let now = self.clock.now();
        self.emit(Event::JobStarted {
            time: now,
            job: job.name(),
        });
        self.job = Some(job);
        self.paused = false;
        self.next_period = now;
        Ok(())
    }

    fn dispatch(&mut self, cmd: Command) -> Result<(), EngineError> {
        let now = self.clock.now();
        let line = cmd.to_string();
        // Commands addressed to the running job go to it first.
        if matches!(
            cmd,
            Command::Step
                | Command::Run
                | Command::Abort
                | Command::Release
                | Command::Jog { .. }
                | Command::JogStop
        ) {
            if let Some(mut job) = self.job.take() {
                let taken = {
                    let mut ctx = self.ctx();
                    job.handle(&cmd, &mut ctx)
                };
                if let Some(detail) = job.take_finished() {
                    self.last_summary = detail.clone();
                    self.paused = false;
                    self.emit(Event::JobFinished {
                        time: now,
                        job: job.name(),
                        detail,
                    });
                    taken?;
                    return Ok(());
                }
                self.job = Some(job);
                if taken? {
                    return Ok(());
                }
            }
        }
        match cmd {
            Command::Estop { reason } => {
                let reason = reason.unwrap_or_else(|| "operator".to_string());
                self.trigger_estop(&reason);
                Ok(())
            }
            Command::Reset => {
                if self.estop.is_latched() {
                    self.estop.reset();
                    self.estop_seen = false;
                    self.emit(Event::EStopReset { time: now });
                }
                Ok(())
            }
            Command::Pause => match &self.job {
                Some(j) if !self.paused => {
                    self.paused = true;
                    let job = j.name();
                    self.emit(Event::JobPaused {
                        time: now,
                        job,
                        reason: None,
                    });
                    Ok(())
                }
                Some(_) => Ok(()),
                None => Err(EngineError::Invalid("pause: no job is running".into())),
            },
            Command::Resume => match &self.job {
                Some(j) => {
                    if self.estop.is_latched() && j.moves_arm() {
                        return Err(EngineError::EStopLatched {
                            reason: self.estop.reason().unwrap_or_default(),
                        });
                    }
                    if self.paused {
                        self.paused = false;
                        self.camera_wait = None;
                        self.next_period = self.clock.now();
                        let job = j.name();
                        self.emit(Event::JobResumed { time: now, job });
                    }
                    Ok(())
                }
                None => Err(EngineError::Invalid("resume: no job is paused".into())),
            },
            Command::Cancel => {
                self.camera_wait = None;
                if let Some(j) = self.job.take() {
                    self.emit(Event::JobCancelled {
                        time: now,
                        job: j.name(),
                    });
                    self.hold_measured();
                }
                self.wait_until = None;
                Ok(())
            }
            Command::Stiffness { value } => {
                self.devices.arm.set_stiffness(value)?;
                Ok(())
            }
            Command::Move { joints, speed } => {
                joints
                    .check_limits(0.0)
                    .map_err(|e| EngineError::Invalid(format!("move: {e}")))?;
                self.start(Box::new(MoveJob::new(joints, speed.unwrap_or(0.2))), &line)
            }
            Command::Rest => self.start(Box::new(MoveJob::new(REST_POSE, 0.2).then_limp()), &line),
            // A jog that no running jog took starts one; a stop with no jog running has nothing to do.
            Command::Jog {
                joint,
                direction,
                speed,
            } => {
                let job = JogJob::new(joint, direction, speed, now + JOG_LEASE);
                self.start(Box::new(job), &line)
            }
            Command::JogStop => Ok(()),
            Command::Select { id } => {
                self.selected_target = Some(id);
                Ok(())
            }
            Command::Place { id, pose } => self.scene_op(&line, |s| s.place_cube(id, pose)),
            Command::Remove { id } => self.scene_op(&line, |s| s.remove_cube(id)),
            Command::Poke { position } => self.scene_op(&line, |s| s.poke(position)),
            Command::Unpoke => self.scene_op(&line, |s| s.unpoke()),
            Command::Fault { fault, after } => {
                let at = now + after.unwrap_or(0.0);
                self.scene_op(&line, |s| s.fault(fault, at))
            }
            Command::Wait { seconds } => {
                if self.wait_until.is_some() {
                    return Err(EngineError::Busy {
                        job: "wait".into(),
                        command: line,
                    });
                }
                self.wait_until = Some(now + seconds);
                self.next_period = now;
                Ok(())
            }
            Command::Expect { path, op, value } => self.expect(&path, op, &value),
            Command::Record { name } => self.start_recording(&name),
            Command::StopRecording => self.stop_recording(),
            Command::Quit => Ok(()),
            other => {
                let job = crate::learned::job_for(&other, self.selected_target, &self.learned)?;
                match job {
                    Some(job) => self.start(job, &line),
                    None => Err(EngineError::Invalid(format!(
                        "`{line}` is not available here yet"
                    ))),
                }
            }
        }
    }

    fn scene_op(
        &mut self,
        line: &str,
        f: impl FnOnce(&mut dyn SceneControl) -> Result<(), String>,
    ) -> Result<(), EngineError> {
        match self.scene.as_deref_mut() {
            Some(s) => f(s).map_err(|e| EngineError::Invalid(format!("{line}: {e}"))),
            None => Err(EngineError::NoSimulator {
                command: line.to_string(),
            }),
        }
    }

    /// Latch the e-stop and hold the arm where it is now.
    pub fn trigger_estop(&mut self, reason: &str) {
        self.estop.trigger(reason);
        self.observe_estop();
    }

    fn observe_estop(&mut self) {
        if self.estop.is_latched() && !self.estop_seen {
            self.estop_seen = true;
            let reason = self.estop.reason().unwrap_or_else(|| "unknown".into());
            // The latch decorator turns this command into a hold at the measured angles and refuses it.
            self.hold_measured();
            self.paused = self.job.as_ref().is_some_and(|j| j.moves_arm());
            self.emit(Event::EStop {
                time: self.clock.now(),
                reason,
            });
        }
    }

    fn hold_measured(&mut self) {
        if let Ok(s) = self.devices.arm.read() {
            let _ = self.devices.arm.command(&s.measured);
        }
    }

    /// Advance one control period (or one training epoch).
    pub fn tick(&mut self) -> Result<(), EngineError> {
        let mark = self.events.len();
        self.check_deadman();
        // An e-stop latched from elsewhere (a signal, the TUI thread) is noticed here.
        self.observe_estop();
        let r = self.check_camera_wait().and_then(|_| self.tick_inner());
        self.poll_monitor();
        self.record_camera_status();
        self.flush_to_recorder(mark);
        r
    }

    /// Once a second while recording, a live camera's status (frame rate, dropped frames, age of the
    /// frame in use, link), or any camera's while its link is down, on the `camera_status` stream.
    fn record_camera_status(&mut self) {
        let Some(rec) = self.recorder.as_mut() else {
            return;
        };
        let now = self.clock.now();
        if now - self.camera_status_recorded < 1.0 {
            return;
        }
        self.camera_status_recorded = now;
        let status = self.devices.camera.status();
        // A camera that answers when asked (the simulator's, a file) has nothing to say beyond its link.
        if !status.live && status.link == crate::devices::LinkState::Connected {
            return;
        }
        if let Ok(v) = serde_json::to_value(&status) {
            let mut v = v;
            v["time"] = now.into();
            rec.record("camera_status", now, &v);
        }
    }

    fn tick_inner(&mut self) -> Result<(), EngineError> {
        let moving = self.job.as_ref().is_some_and(|j| j.moves_arm());
        let pace = moving || self.wait_until.is_some();
        if pace {
            let period = self.devices.arm.control_period();
            self.next_period += period;
            match self.clock.wall_rate() {
                // In wall time a new e-stop cuts the sleep short: its hold goes out at once, not at the
                // period's end (the job does not step in a period the e-stop latched in). So does the
                // deadman's deadline: the stop goes out when the heartbeat is overdue. An e-stop already
                // seen does not, or a `wait` under a latched e-stop would spin.
                Some(rate) if rate > 0.0 && !self.estop_seen => {
                    let overdue = self
                        .deadman
                        .filter(|d| !d.fired)
                        .map_or(f64::INFINITY, |d| d.last_heartbeat + d.timeout);
                    let wake = self.next_period.min(overdue + 1e-6);
                    let wall = ((wake - self.clock.now()) / rate).max(0.0);
                    self.estop
                        .sleep_unless_latched(std::time::Duration::from_secs_f64(wall));
                    // Woken at the deadline, the deadman latches here; otherwise sleep out the period.
                    self.check_deadman();
                    if !self.estop.is_latched() {
                        self.clock.sleep_until(self.next_period);
                    }
                }
                _ => {
                    self.clock.sleep_until(self.next_period);
                    self.check_deadman();
                }
            }
            // What happened during the sleep counts before this period's command goes out.
            self.observe_estop();
        }
        let now = self.clock.now();
        match self.devices.arm.read() {
            Ok(state) => {
                self.last_arm = Some(state);
                if let (Some(rec), None) = (self.recorder.as_mut(), &self.tap) {
                    if let Ok(v) = serde_json::to_value(state) {
                        rec.record("joint_readings", state.time, &v);
                    }
                }
            }
            Err(e) => {
                // Losing a device stops motion first and reports second.
                if e.is_link_loss() && moving {
                    self.estop.trigger(&format!("arm lost: {e}"));
                    self.observe_estop();
                }
                self.emit(Event::DeviceFault {
                    time: now,
                    device: "arm".into(),
                    reason: e.to_string(),
                });
            }
        }
        if let Some(t) = self.wait_until {
            if now >= t - 1e-9 {
                self.wait_until = None;
            }
        }
        if self.paused || (moving && self.estop.is_latched()) {
            return Ok(());
        }
        let Some(mut job) = self.job.take() else {
            return Ok(());
        };
        let result = {
            let mut ctx = self.ctx();
            job.step(&mut ctx)
        };
        if let Some(rec) = self.recorder.as_mut() {
            if let Some(state) = job.cpg_state() {
                let now = self.clock.now();
                // The CPG's state at 4 significant digits (see `cpg_message`); the recorder leaves out
                // a state that has not changed.
                rec.record("cpg", now, &crate::session::record::cpg_message(now, &state));
            }
        }
        match result {
            Ok(JobStatus::Running) => {
                self.job = Some(job);
                Ok(())
            }
            Ok(JobStatus::Done(detail)) => {
                self.last_summary = detail.clone();
                self.emit(Event::JobFinished {
                    time: self.clock.now(),
                    job: job.name(),
                    detail,
                });
                Ok(())
            }
            Err(EngineError::Device(DeviceError::EStopLatched { .. })) => {
                // The job ran into the latch: keep it, paused, so the operator can resume or abort.
                self.job = Some(job);
                self.observe_estop();
                Ok(())
            }
            Err(EngineError::CameraLost(lost)) => {
                // Nothing it has done is lost: the job waits, paused, for the camera to come back.
                self.job = Some(job);
                self.pause_for_camera(lost);
                Ok(())
            }
            Err(e) => {
                let reason = e.to_string();
                // A moving job that lost its arm (its command or read found the link gone before the
                // engine's own read did) latches the e-stop, as the engine's read would have: losing a
                // device stops motion first and reports second.
                if job.moves_arm() {
                    if let EngineError::Device(d) = &e {
                        if d.is_link_loss() {
                            self.estop.trigger(&format!("arm lost: {d}"));
                            self.observe_estop();
                        }
                    }
                }
                self.emit(Event::JobFailed {
                    time: self.clock.now(),
                    job: job.name(),
                    reason: reason.clone(),
                });
                if job.moves_arm() {
                    self.hold_measured();
                }
                Err(EngineError::JobFailed {
                    job: job.name(),
                    reason,
                })
            }
        }
    }

    /// Tick until idle (or until `max_seconds` of clock time pass). Returns an error when a job fails or
    /// when progress is impossible (paused or e-stopped with a job left). The events wait for
    /// [`Engine::drain_events`]; [`Engine::run_until_idle_with`] hands them out as they happen.
    pub fn run_until_idle(&mut self, max_seconds: f64) -> Result<(), EngineError> {
        let mut held = Vec::new();
        let r = self.run_until_idle_with(max_seconds, &mut |events, _| held.extend(events));
        held.append(&mut self.events);
        self.events = held;
        r
    }

    /// [`Engine::run_until_idle`] that hands the events out while it runs (a front end streaming them to
    /// a supervisor): after every tick, `sink` gets the events since the last drain, oldest first (often
    /// none), and the job still running, if any, for its name and [`Job::progress`]. The events of a
    /// failing tick are handed out before the error is returned.
    // The sink's type is spelled here, where it is used, rather than in an alias elsewhere in the file.
    #[allow(clippy::type_complexity)]
    pub fn run_until_idle_with(
        &mut self,
        max_seconds: f64,
        sink: &mut dyn FnMut(Vec<Event>, Option<&dyn Job>),
    ) -> Result<(), EngineError> {
        let start = self.clock.now();
        while self.is_busy() {
            if !self.can_progress() {
                let why = if self.estop.is_latched() {
                    format!(
                        "the e-stop is latched ({})",
                        self.estop.reason().unwrap_or_else(|| "no reason given".into())
                    )
                } else {
                    "the job is paused".to_string()
                };
                return Err(EngineError::NotReady(format!(
                    "job `{}` cannot go on: {why}",
                    self.job.as_ref().map(|j| j.name()).unwrap_or_default()
                )));
            }
            let r = self.tick();
            sink(std::mem::take(&mut self.events), self.job.as_deref());
            r?;
            if self.clock.now() - start > max_seconds {
                return Err(EngineError::NotReady(format!(
                    "still busy after {max_seconds} s of clock time"
                )));
            }
        }
        Ok(())
    }

    pub fn state(&mut self) -> EngineState {
        if let Ok(g) = self.devices.gripper.state() {
            self.last_gripper = Some(g);
        }
        let job = self.job.as_ref().map(|j| {
            let (done, total) = j.progress();
            JobInfo {
                name: j.name(),
                paused: self.paused,
                done,
                total,
                detail: j.snapshot(),
            }
        });
        EngineState {
            time: self.clock.now(),
            devices: DeviceSummary {
                arm: self.devices.arm.describe(),
                arm_link: self.devices.arm.link(),
                camera: self.devices.camera.describe(),
                camera_status: self.devices.camera.status(),
                camera_watches_arm: self.devices.camera.watches_arm(),
                tactile: self.devices.tactile.describe(),
                gripper: self.devices.gripper.describe(),
            },
            arm: self.last_arm.or_else(|| self.devices.arm.read().ok()),
            gripper: self.last_gripper,
            estop: self.estop.is_latched(),
            estop_reason: self.estop.reason(),
            job,
            recording: self.recorder.as_ref().map(|r| r.name()),
            selected_target: self.selected_target,
            learned: self.learned.summary(),
            last: self.last_summary.clone(),
            tactile: self.last_tactile.clone(),
            cubes: self.last_cubes.clone(),
            frame: self.last_frame.clone(),
        }
    }

    fn expect(&mut self, path: &str, op: CompareOp, expected: &str) -> Result<(), EngineError> {
        let state = serde_json::to_value(self.state()).map_err(|e| EngineError::Invalid(e.to_string()))?;
        let mut cur = &state;
        for part in path.split('.') {
            let next = match cur {
                serde_json::Value::Object(m) => m.get(part),
                serde_json::Value::Array(a) => part.parse::<usize>().ok().and_then(|i| a.get(i)),
                _ => None,
            };
            cur = match next {
                Some(n) => n,
                None => {
                    let known = match &state {
                        serde_json::Value::Object(m) => m.keys().cloned().collect::<Vec<_>>().join(", "),
                        _ => String::new(),
                    };
                    return Err(EngineError::UnknownPath {
                        path: path.to_string(),
                        known,
                    });
                }
            };
        }
        let actual_text = match cur {
            serde_json::Value::String(s) => s.clone(),
            other => other.to_string(),
        };
        let ok = match (cur.as_f64(), expected.parse::<f64>()) {
            (Some(a), Ok(b)) => match op {
                CompareOp::Eq => a == b,
                CompareOp::Ne => a != b,
                CompareOp::Lt => a < b,
                CompareOp::Le => a <= b,
                CompareOp::Gt => a > b,
                CompareOp::Ge => a >= b,
            },
            _ => match op {
                CompareOp::Eq => actual_text == expected,
                CompareOp::Ne => actual_text != expected,
                _ => false,
            },
        };
        if ok {
            let actual = cur.clone();
            self.emit(Event::ExpectPassed {
                time: self.clock.now(),
                path: path.to_string(),
                actual,
            });
            Ok(())
        } else {
            Err(EngineError::ExpectFailed {
                path: path.to_string(),
                op: op.symbol(),
                expected: expected.to_string(),
                actual: actual_text,
            })
        }
    }

    /// Finish the recording, if any, cleanly.
    pub fn shutdown(&mut self) -> Result<(), EngineError> {
        if self.job.as_ref().is_some_and(|j| j.moves_arm()) {
            self.hold_measured();
        }
        if self.recorder.is_some() {
            self.stop_recording()?;
        }
        Ok(())
    }
}

/// Move to joint angles on a straight joint-space line at a fraction of each joint's max speed, then
/// wait until the encoders settle.
/// How long one `jog` command keeps the joint moving, seconds of the engine's clock. A terminal that
/// reports key releases ends a jog at once (`jog stop`); one that does not repeats the key every 30-50 ms
/// after an initial delay of 250-600 ms, so the lease bridges that delay and the arm stops this long
/// after the key is let go.
pub const JOG_LEASE: f64 = 0.5;
/// Default jog speed, fraction of the joint's maximum speed (about 0.8 rad/s for the shoulder).
pub const JOG_SPEED: f64 = 0.1;

/// Hold-to-move teleoperation of one joint: each control period moves the joint's target by
/// `direction · speed · max_speed · period` while the lease lasts (the safety decorators still clamp and
/// limit every command); the job ends when the lease runs out or on `jog stop`.
pub struct JogJob {
    joint: crate::joints::Joint,
    direction: f64,
    speed: f64,
    lease_until: f64,
    target: Option<JointAngles>,
    finished: Option<serde_json::Value>,
    elapsed: f64,
}

impl JogJob {
    /// `speed` defaults to [`JOG_SPEED`].
    pub fn new(joint: crate::joints::Joint, direction: i8, speed: Option<f64>, lease_until: f64) -> JogJob {
        let mut job = JogJob {
            joint,
            direction: 0.0,
            speed: 0.0,
            lease_until,
            target: None,
            finished: None,
            elapsed: 0.0,
        };
        job.aim(joint, direction, speed, lease_until);
        job
    }

    /// What a `jog` command sets: at start, and on each repeat (which may change joint or direction).
    fn aim(&mut self, joint: crate::joints::Joint, direction: i8, speed: Option<f64>, lease_until: f64) {
        self.joint = joint;
        self.direction = f64::from(direction.signum());
        self.speed = speed.unwrap_or(JOG_SPEED).clamp(0.0, 1.0);
        self.lease_until = lease_until;
    }

    fn summary(&self, why: &str) -> serde_json::Value {
        serde_json::json!({
            "joint": self.joint.name(), "ended": why, "seconds": self.elapsed,
            "target": self.target,
        })
    }
}

impl Job for JogJob {
    fn name(&self) -> String {
        "jog".into()
    }
    fn moves_arm(&self) -> bool {
        true
    }
    /// What a front end shows while the key is held: which joint, which way, until when.
    fn snapshot(&self) -> serde_json::Value {
        serde_json::json!({
            "joint": self.joint.name(), "direction": if self.direction < 0.0 { "-" } else { "+" },
            "speed": self.speed, "lease_until": self.lease_until,
        })
    }
    fn handle(&mut self, cmd: &Command, ctx: &mut JobCtx<'_>) -> Result<bool, EngineError> {
        match cmd {
            Command::Jog {
                joint,
                direction,
                speed,
            } => {
                self.aim(*joint, *direction, *speed, ctx.now() + JOG_LEASE);
                Ok(true)
            }
            Command::JogStop => {
                self.finished = Some(self.summary("released"));
                Ok(true)
            }
            _ => Ok(false),
        }
    }
    fn take_finished(&mut self) -> Option<serde_json::Value> {
        self.finished.take()
    }
    fn step(&mut self, ctx: &mut JobCtx<'_>) -> Result<JobStatus, EngineError> {
        if ctx.now() > self.lease_until {
            return Ok(JobStatus::Done(self.summary("lease ran out")));
        }
        let period = ctx.devices.arm.control_period();
        self.elapsed += period;
        let mut target = match self.target {
            Some(t) => t,
            None => ctx.devices.arm.read()?.commanded,
        };
        let spec = self.joint.spec();
        // Stop at the safety margin instead of pressing a clamped command against it.
        let margin = crate::safety::SafetyConfig::default().margin;
        let step = self.direction * self.speed * spec.max_speed * period;
        target[self.joint] = (target[self.joint] + step).clamp(spec.min + margin, spec.max - margin);
        self.target = Some(target);
        ctx.devices.arm.command(&target)?;
        Ok(JobStatus::Running)
    }
}

pub struct MoveJob {
    target: JointAngles,
    speed: f64,
    from: Option<JointAngles>,
    elapsed: f64,
    duration: f64,
    limp_after: bool,
}

impl MoveJob {
    pub fn new(target: JointAngles, speed: f64) -> MoveJob {
        MoveJob {
            target,
            speed,
            from: None,
            elapsed: 0.0,
            duration: 0.0,
            limp_after: false,
        }
    }
    pub fn then_limp(mut self) -> MoveJob {
        self.limp_after = true;
        self
    }
}

impl Job for MoveJob {
    fn name(&self) -> String {
        if self.limp_after {
            "rest".into()
        } else {
            "move".into()
        }
    }
    fn moves_arm(&self) -> bool {
        true
    }
    fn step(&mut self, ctx: &mut JobCtx<'_>) -> Result<JobStatus, EngineError> {
        let period = ctx.devices.arm.control_period();
        let from = match self.from {
            Some(f) => f,
            None => {
                let m = ctx.devices.arm.read()?.measured;
                // All joints start and end together: the slowest joint sets the duration.
                self.duration = crate::joints::RIGHT_ARM
                    .iter()
                    .map(|s| (self.target[s.joint] - m[s.joint]).abs() / (s.max_speed * self.speed))
                    .fold(0.0, f64::max);
                self.from = Some(m);
                m
            }
        };
        self.elapsed += period;
        let s = if self.duration <= 0.0 {
            1.0
        } else {
            (self.elapsed / self.duration).min(1.0)
        };
        // Smoothstep: zero speed at both ends.
        let s = s * s * (3.0 - 2.0 * s);
        let mut cmd = from;
        for i in 0..5 {
            cmd.0[i] = from.0[i] + (self.target.0[i] - from.0[i]) * s;
        }
        ctx.devices.arm.command(&cmd)?;
        let measured = ctx.devices.arm.read()?.measured;
        let err = (0..5)
            .map(|i| (measured.0[i] - self.target.0[i]).abs())
            .fold(0.0, f64::max);
        let settle_timeout = self.duration + 2.0;
        if (s >= 1.0 && err < 0.01) || self.elapsed > settle_timeout {
            if self.limp_after {
                ctx.devices.arm.set_stiffness(0.0)?;
            }
            return Ok(JobStatus::Done(serde_json::json!({
                "target": self.target, "measured": measured, "max_error_rad": err,
                "settled": err < 0.01, "seconds": self.elapsed,
            })));
        }
        Ok(JobStatus::Running)
    }
    fn progress(&self) -> (u64, u64) {
        ((self.elapsed * 1000.0) as u64, (self.duration * 1000.0) as u64)
    }
}

#[cfg(test)]
mod stop_tests {
    //! The e-stop and the deadman on the simulator clock (issue #10 goals: halt within one control
    //! period; deadman stop within 200 ms). The wall-clock figures come from `examples/safety_bench.rs`.
    use super::*;
    use crate::test_support::sim_engine;

    const FAR: JointAngles = JointAngles([0.3, -0.9, 0.8, 1.2, 0.0]);

    fn commanded(engine: &mut Engine) -> JointAngles {
        engine.state().arm.map(|a| a.commanded).unwrap()
    }

    /// The arm's command does not change over `seconds` of ticks (and the job makes no progress).
    fn assert_held(engine: &mut Engine, seconds: f64) {
        // The state's reading is from the start of the last tick; one more tick reads every command sent.
        let _ = engine.tick();
        let held = commanded(engine);
        let until = engine.clock.now() + seconds;
        while engine.clock.now() < until {
            let _ = engine.tick();
            engine.clock.sleep_until(engine.clock.now() + 0.01);
            assert_eq!(commanded(engine), held, "the arm moved after the stop");
        }
    }

    #[test]
    fn an_estop_from_another_thread_halts_the_move_within_one_control_period() {
        let (mut engine, sim) = sim_engine(&Default::default(), 1);
        let period = 0.01;
        engine
            .submit(Command::Move {
                joints: FAR,
                speed: Some(0.15),
            })
            .unwrap();
        for _ in 0..30 {
            engine.tick().unwrap();
        }
        let before = commanded(&mut engine);
        // Latched from outside the engine (as the TUI's key or a signal does), between two ticks.
        let t0 = engine.clock.now();
        engine.estop_handle().trigger("test");
        let _ = engine.tick();
        let after = commanded(&mut engine);
        assert!(engine.clock.now() - t0 <= period + 1e-9);
        // The hold is at the measured angles, not the last target, and not further along the path.
        let measured = sim.joints();
        for j in 0..5 {
            assert!(
                (after.0[j] - measured.0[j]).abs() < 0.01,
                "joint {j}: {after:?} vs {measured:?}"
            );
        }
        assert_ne!(after, before, "the command changed to the hold");
        assert_held(&mut engine, 1.0);
        let events = engine.drain_events();
        assert!(events
            .iter()
            .any(|e| matches!(e, Event::EStop { reason, .. } if reason == "test")));
    }

    #[test]
    fn silent_front_end_stops_the_arm_after_the_deadman_timeout() {
        let (mut engine, _sim) = sim_engine(&Default::default(), 1);
        engine.set_deadman(Some(0.2));
        engine
            .submit(Command::Move {
                joints: FAR,
                speed: Some(0.1),
            })
            .unwrap();
        // Heartbeats every 50 ms for half a second: the move goes on.
        let mut last_heartbeat = 0.0;
        while engine.clock.now() < 0.5 {
            if engine.clock.now() - last_heartbeat >= 0.05 {
                engine.heartbeat();
                last_heartbeat = engine.clock.now();
            }
            engine.tick().unwrap();
        }
        assert!(!engine.estop_handle().is_latched());
        // Then silence: the e-stop latches 200 ms after the last heartbeat, within one control period.
        while !engine.estop_handle().is_latched() {
            let _ = engine.tick();
            assert!(
                engine.clock.now() < last_heartbeat + 1.0,
                "the deadman never fired"
            );
        }
        let silent = engine.clock.now() - last_heartbeat;
        assert!(
            (0.2..=0.2 + 0.01 + 1e-9).contains(&silent),
            "stopped {silent} s after the last heartbeat"
        );
        let reason = engine.estop_handle().reason().unwrap();
        assert!(reason.starts_with("deadman: no heartbeat"), "{reason}");
        assert_held(&mut engine, 0.5);
    }

    fn jog(engine: &mut Engine, direction: i8) {
        engine
            .submit(Command::Jog {
                joint: crate::joints::Joint::RElbowYaw,
                direction,
                speed: Some(0.1),
            })
            .unwrap();
    }

    #[test]
    fn a_held_jog_moves_one_joint_and_stops_a_lease_after_the_last_repeat() {
        let (mut engine, _sim) = sim_engine(&Default::default(), 1);
        let start = engine.state().arm.unwrap().commanded;
        // Key repeats every 40 ms for one second.
        let t0 = engine.clock.now();
        let mut last_repeat = t0;
        jog(&mut engine, 1);
        while engine.clock.now() < t0 + 1.0 {
            if engine.clock.now() - last_repeat >= 0.04 {
                jog(&mut engine, 1);
                last_repeat = engine.clock.now();
            }
            engine.tick().unwrap();
        }
        let moved = commanded(&mut engine);
        let yaw = crate::joints::Joint::RElbowYaw;
        let spec = yaw.spec();
        let want = 0.1 * spec.max_speed * 1.0;
        assert!(
            (moved[yaw] - start[yaw] - want).abs() < 0.1 * want,
            "{moved:?} from {start:?}"
        );
        for j in crate::joints::Joint::ALL.into_iter().filter(|j| *j != yaw) {
            assert_eq!(moved[j], start[j], "{j} moved");
        }
        // The key is let go (no release event): the jog ends one lease after the last repeat.
        engine.run_until_idle(5.0).unwrap();
        let ended = engine.clock.now() - last_repeat;
        assert!(
            (JOG_LEASE..=JOG_LEASE + 0.011).contains(&ended),
            "ended {ended} s after the last repeat"
        );
        assert_held(&mut engine, 0.5);
    }

    #[test]
    fn jog_stop_ends_the_jog_at_once_and_a_jog_stops_at_the_safety_margin() {
        let (mut engine, _sim) = sim_engine(&Default::default(), 1);
        jog(&mut engine, -1);
        for _ in 0..10 {
            engine.tick().unwrap();
        }
        engine.submit(Command::JogStop).unwrap();
        assert!(!engine.is_busy(), "jog stop ends the job in the same call");
        assert_held(&mut engine, 0.3);
        // The wrist toward its limit for longer than the travel takes: the target stops at the margin.
        let wrist = crate::joints::Joint::RWristYaw;
        let margin = crate::safety::SafetyConfig::default().margin;
        let t0 = engine.clock.now();
        let wrist_jog = Command::Jog {
            joint: wrist,
            direction: 1,
            speed: Some(0.5),
        };
        while engine.clock.now() < t0 + 1.0 {
            engine.submit(wrist_jog.clone()).unwrap();
            engine.tick().unwrap();
        }
        let c = commanded(&mut engine);
        assert!((c[wrist] - (wrist.spec().max - margin)).abs() < 1e-9, "{c:?}");
        let yaw = crate::joints::Joint::RElbowYaw;
        // A jog while another job runs is refused, naming it.
        engine.submit(Command::JogStop).unwrap();
        engine
            .submit(Command::Move {
                joints: FAR,
                speed: Some(0.2),
            })
            .unwrap();
        let e = engine
            .submit(Command::Jog {
                joint: yaw,
                direction: 1,
                speed: None,
            })
            .unwrap_err();
        assert!(e.to_string().contains("job `move` is running"), "{e}");
    }

    #[test]
    fn deadman_leaves_an_idle_arm_and_a_disarmed_engine_alone() {
        let (mut engine, _sim) = sim_engine(&Default::default(), 1);
        engine.set_deadman(Some(0.2));
        // Idle, no heartbeats for a second: nothing moves, nothing latches.
        engine.submit(Command::Wait { seconds: 1.0 }).unwrap();
        engine.run_until_idle(5.0).unwrap();
        assert!(!engine.estop_handle().is_latched());
        // Disarmed, a move with no heartbeat at all runs to its end.
        engine.set_deadman(None);
        engine
            .submit(Command::Move {
                joints: FAR,
                speed: Some(0.5),
            })
            .unwrap();
        engine.run_until_idle(30.0).unwrap();
        assert!(!engine.estop_handle().is_latched());
    }
}
