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
    ArmState, CameraStatus, CubeDetection, DeviceError, Devices, GripperState, TactileFrame,
};
pub use crate::error::EngineError;
use crate::event::Event;
use crate::job::{Job, JobCtx, JobStatus};
use crate::jobs::{JogJob, MoveJob, JOG_LEASE};
use crate::safety::EStop;
use serde::Serialize;
pub use softgrasp_hal::joints::REST_POSE;
pub use softgrasp_hal::scene::SceneControl;
use std::sync::Arc;

mod recording;
mod state;
mod supervision;
#[cfg(test)]
mod tests;

pub use crate::session::Recorder;
pub use state::{DeviceSummary, EngineState, JobInfo};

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
    /// A live view (the Foxglove server of `--foxglove`): fed everything the recorder is fed, whether or
    /// not a session is being recorded. It must not block (see [`Engine::set_live_view`]).
    live: Option<Box<dyn Recorder>>,
    /// The device taps feeding the recording (installed by whoever built the devices), and where
    /// `record NAME` puts sessions.
    tap: Option<crate::session::tap::Tap>,
    session_settings: crate::session::SessionSettings,
    session_store: Box<dyn crate::session::SessionStore>,
    /// What the front end configured the jobs with (gripper layout, task limits).
    config: crate::jobs::EngineConfig,
    selected_target: Option<u32>,
    last_arm: Option<ArmState>,
    last_gripper: Option<GripperState>,
    last_summary: Option<crate::summary::JobSummary>,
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
            live: None,
            tap: None,
            session_settings: crate::session::SessionSettings::default(),
            session_store: Box::new(crate::session::McapStore),
            config: crate::jobs::EngineConfig::default(),
            selected_target: None,
            last_arm: None,
            last_gripper: None,
            last_summary: None,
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

    /// What the jobs started from now on are configured with (the front end reads the files).
    pub fn set_config(&mut self, config: crate::jobs::EngineConfig) {
        self.config = config;
    }

    pub fn config(&self) -> &crate::jobs::EngineConfig {
        &self.config
    }

    /// Keep `thing` alive as long as the engine: something its devices depend on, such as the server of
    /// a stream its camera watches.
    pub fn keep_alive(&mut self, thing: Box<dyn std::any::Any + Send>) {
        self.kept_alive.push(thing);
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

    fn emit(&mut self, e: Event) {
        self.events.push(e);
    }

    /// Events since the last drain, oldest first. They have already been recorded.
    pub fn drain_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.events)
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
                    self.last_summary = Some(detail.clone());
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
                let job =
                    crate::jobs::for_command(&other, self.selected_target, &self.learned, &self.config)?;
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
                if self.tap.is_none() && self.is_observed() {
                    if let Ok(v) = serde_json::to_value(state) {
                        self.record_all("joint_readings", state.time, &v);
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
        if self.is_observed() {
            if let Some(state) = job.cpg_state() {
                let now = self.clock.now();
                // The CPG's state at 4 significant digits (see `cpg_message`); the recorder leaves out
                // a state that has not changed.
                self.record_all("cpg", now, &crate::session::record::cpg_message(now, &state));
            }
        }
        match result {
            Ok(JobStatus::Running) => {
                self.job = Some(job);
                Ok(())
            }
            Ok(JobStatus::Done(detail)) => {
                self.last_summary = Some(detail.clone());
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
                let kind = crate::summary::FailureKind::of(&e);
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
                    kind,
                });
                if job.moves_arm() {
                    self.hold_measured();
                }
                Err(EngineError::JobFailed {
                    job: job.name(),
                    reason,
                    kind,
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

    /// Finish the recording, if any, cleanly.
    pub fn shutdown(&mut self) -> Result<(), EngineError> {
        if self.job.as_ref().is_some_and(|j| j.moves_arm()) {
            self.hold_measured();
        }
        if self.recorder.is_some() {
            self.stop_recording()?;
        }
        if let Some(mut live) = self.live.take() {
            let _ = live.finish();
        }
        Ok(())
    }
}
