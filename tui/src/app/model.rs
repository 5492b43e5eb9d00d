//! What the UI knows: the latest engine snapshot plus what it accumulates from events (loss curves, joint
//! traces, the log), and UI-only state (screen, selection, help). Pure data: the view draws it, tests
//! build it by hand.

use softgrasp_engine::command::BabbleKind;
use softgrasp_engine::event::BabbleSampleData;
use softgrasp_engine::jobs::grasp::Planned;
use softgrasp_engine::joints::LEARNED_JOINTS;
use softgrasp_engine::summary::{JobSummary, PhaseSeconds};
use softgrasp_engine::{EngineState, Event};
use std::collections::{BTreeMap, VecDeque};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tab {
    Babble,
    Train,
    Camera,
    Tactile,
    Task,
    Replay,
}

impl Tab {
    pub const ALL: [Tab; 6] = [
        Tab::Babble,
        Tab::Train,
        Tab::Camera,
        Tab::Tactile,
        Tab::Task,
        Tab::Replay,
    ];
    pub fn title(self) -> &'static str {
        match self {
            Tab::Babble => "Babbling",
            Tab::Train => "Training",
            Tab::Camera => "Camera",
            Tab::Tactile => "Tactile",
            Tab::Task => "Task",
            Tab::Replay => "Replay",
        }
    }
    pub fn index(self) -> usize {
        Tab::ALL.iter().position(|t| *t == self).unwrap_or(0)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Epoch {
    pub epoch: usize,
    pub train: f64,
    pub test: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub enum LogLevel {
    Info,
    Warn,
    Error,
}

#[derive(Debug, Clone)]
pub struct LogLine {
    pub time: f64,
    pub level: LogLevel,
    pub text: String,
}

/// What the babbling jobs told through their events, for the Babbling screen: which babble runs (or ran
/// last), the samples it kept per learned joint and the last one.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BabbleTrack {
    pub kind: Option<BabbleKind>,
    /// Modulation babbling: samples kept per learned joint (chain order) since the babble started.
    pub kept: [u64; 4],
    /// IK babbling: the lowest and highest angle of each learned joint among the samples kept, rad.
    pub span: [Option<(f64, f64)>; 4],
    pub last: Option<BabbleSampleData>,
}

impl BabbleTrack {
    fn sample(&mut self, sample: &BabbleSampleData) {
        match *sample {
            BabbleSampleData::Modulation(s) => {
                if let Some(i) = LEARNED_JOINTS.iter().position(|j| *j == s.joint) {
                    self.kept[i] += 1;
                }
                self.last = Some(BabbleSampleData::Modulation(s));
            }
            BabbleSampleData::Ik(s) => {
                for (span, a) in self.span.iter_mut().zip(s.joints) {
                    *span = Some(span.map_or((a, a), |(lo, hi)| (lo.min(a), hi.max(a))));
                }
                self.last = Some(BabbleSampleData::Ik(s));
            }
        }
    }
}

/// Numbers written with more than four decimals (a pose printed with `{:?}`: `0.30000000000000004`)
/// shortened to four significant digits (`0.3000`), so a log line stays readable; everything else is
/// left as it is.
pub fn tidy_numbers(text: &str) -> String {
    let b = text.as_bytes();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    let mut copied = 0;
    while i < b.len() {
        let starts = (b[i].is_ascii_digit()
            || (b[i] == b'-' && b.get(i + 1).is_some_and(u8::is_ascii_digit)))
            && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'.' || b[i - 1] == b'_'));
        if !starts {
            i += 1;
            continue;
        }
        let start = i;
        if b[i] == b'-' {
            i += 1;
        }
        while i < b.len() && b[i].is_ascii_digit() {
            i += 1;
        }
        if i + 1 < b.len() && b[i] == b'.' && b[i + 1].is_ascii_digit() {
            let point = i;
            i += 1;
            while i < b.len() && b[i].is_ascii_digit() {
                i += 1;
            }
            let decimals = i - point - 1;
            // A version or an address (`1.2.3`, `10.0.0.7`) goes on with another dot and digits.
            let dotted = i + 1 < b.len() && b[i] == b'.' && b[i + 1].is_ascii_digit();
            if decimals > 4 && !dotted {
                // The token is ASCII digits, '-' and '.': always a valid f64 literal.
                if let Ok(x) = text[start..i].parse::<f64>() {
                    out.push_str(&text[copied..start]);
                    out.push_str(&significant(x, 4));
                    copied = i;
                }
            }
        }
    }
    out.push_str(&text[copied..]);
    out
}

/// `x` with `digits` significant digits, at most `digits - 1` decimals for |x| >= 1.
fn significant(x: f64, digits: i32) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let magnitude = x.abs().log10().floor() as i32;
    let decimals = (digits - 1 - magnitude).clamp(0, 12) as usize;
    format!("{x:.decimals$}")
}

/// Seconds of joint history kept for the traces.
const TRACE_SECONDS: f64 = 20.0;
const LOG_LINES: usize = 200;
/// Camera images are taken in at most 5 a second.
pub const FRAME_PERIOD: std::time::Duration = std::time::Duration::from_millis(200);

pub struct UiModel {
    pub state: Option<EngineState>,
    pub tab: Tab,
    pub help: bool,
    pub selected_cube: usize,
    pub loss: BTreeMap<String, Vec<Epoch>>,
    /// (time, measured angles) for the traces.
    pub joints: VecDeque<(f64, [f64; 5])>,
    pub log: VecDeque<LogLine>,
    pub status: String,
    pub engine_alive: bool,
    /// The `:` command line while it is open: any [`softgrasp_engine::Command`] text line.
    pub prompt: Option<String>,
    /// Command lines run from the prompt, oldest first (up/down recall them).
    pub history: Vec<String>,
    /// Which history entry the prompt shows (None: the line being typed).
    pub history_pos: Option<usize>,
    /// The grasp task as its events told it: the phases entered (latest task only) and the reach errors
    /// the camera measured, so the task screen still shows how the last task went after it ended.
    pub task_phases: Vec<String>,
    /// When the task entered each of `task_phases` (engine clock), and when it started.
    pub task_phase_times: Vec<f64>,
    pub task_started: Option<f64>,
    /// When the task ended (finished, failed or cancelled): its last phase's time stops there.
    pub task_ended: Option<f64>,
    /// The finished task's time in each phase, from its summary.
    pub task_seconds: Option<PhaseSeconds>,
    pub reach_errors_cm: Vec<Option<f64>>,
    /// The latest plan the task published before acting: (step, action, plan).
    pub task_plan: Option<(usize, String, Planned)>,
    /// How the latest task ended (`holding ...`, `failed: ...`).
    pub task_outcome: Option<String>,
    /// The last job that finished (its summary is the state's `last`).
    pub last_job: Option<String>,
    /// The babble running or run last, as its events told it.
    pub babble: BabbleTrack,
    /// The simulator's speed (`--sim-speed`) when the app drives the simulator, for the babbling time
    /// estimate; None on a robot or a replay.
    pub sim_speed: Option<f64>,
    /// The command line that loads the shipped example models (`load sessions/grasp`), when they are
    /// there: a newcomer can grasp at once.
    pub shipped_models: Option<String>,
    /// The camera image shown, taken from the engine's snapshots at most [`FRAME_PERIOD`] apart so a
    /// terminal over SSH is not flooded: (when taken in, camera time, frame).
    pub frame: Option<(std::time::Instant, f64, softgrasp_engine::devices::Frame)>,
    /// Least time between two camera images taken in ([`FRAME_PERIOD`]; the app makes it longer over SSH).
    pub frame_period: std::time::Duration,
    /// The running job's first progress seen (name, wall time, done), for the time-left estimate.
    pub job_start: Option<(String, std::time::Instant, u64)>,
    /// Where the 12 electrodes sit, for the tactile map and the centre of stimulation (eq. 9).
    pub layout: softgrasp_engine::tactile::SensorLayout,
    /// The replay's position, speed and marks (None on a live session).
    pub replay: Option<super::replay::ReplayStatus>,
    /// Replay controls the keys asked for, for the UI loop to send to the engine thread.
    pub replay_requests: Vec<super::replay::ReplayControl>,
    /// The joint the jog keys move (index into [`softgrasp_engine::joints::Joint::ALL`]).
    pub jog_joint: usize,
    /// The jog key held down (its name in the key map) and when it last sent `jog`: its release
    /// sends `jog stop`.
    pub jog_key: Option<(String, std::time::Instant)>,
    /// The terminal reports key releases (crossterm's keyboard enhancement): a release ends a jog at
    /// once. Without it the jog ends when the key's auto-repeats stop and the engine's lease runs out.
    pub key_release: bool,
    /// The camera frame's graphics encoder (kitty, sixel, iTerm2) when the terminal has one; None draws
    /// halfblocks. A cell because drawing (a view of `&UiModel`) keeps the latest encoding in it.
    pub camera_image: std::cell::RefCell<Option<super::image::CameraImage>>,
}

impl Default for UiModel {
    fn default() -> Self {
        UiModel {
            state: None,
            tab: Tab::Babble,
            help: false,
            selected_cube: 0,
            loss: BTreeMap::new(),
            joints: VecDeque::new(),
            log: VecDeque::new(),
            status: "starting the engine".into(),
            engine_alive: true,
            prompt: None,
            history: Vec::new(),
            history_pos: None,
            task_phases: Vec::new(),
            task_phase_times: Vec::new(),
            task_started: None,
            task_ended: None,
            task_seconds: None,
            last_job: None,
            babble: BabbleTrack::default(),
            sim_speed: None,
            shipped_models: None,
            reach_errors_cm: Vec::new(),
            task_plan: None,
            task_outcome: None,
            layout: softgrasp_engine::tactile::SensorLayout::default_layout(),
            job_start: None,
            frame: None,
            frame_period: FRAME_PERIOD,
            replay: None,
            replay_requests: Vec::new(),
            // The elbow: a jog there swings the forearm in front of the robot, away from its body.
            jog_joint: softgrasp_engine::joints::Joint::RElbowRoll.index(),
            jog_key: None,
            key_release: false,
            camera_image: std::cell::RefCell::new(None),
        }
    }
}

impl UiModel {
    pub fn push_log(&mut self, time: f64, level: LogLevel, text: String) {
        if level != LogLevel::Info {
            self.status = text.clone();
        }
        let text = tidy_numbers(&text);
        self.log.push_back(LogLine { time, level, text });
        while self.log.len() > LOG_LINES {
            self.log.pop_front();
        }
    }

    /// A replay moved back or jumped: drop what was accumulated from the events before (loss curves,
    /// joint traces, task phases and results); the log keeps its lines, with a note.
    pub fn reset_history(&mut self, time: f64) {
        self.loss.clear();
        self.joints.clear();
        self.clear_task();
        self.babble = BabbleTrack::default();
        self.job_start = None;
        self.push_log(time, LogLevel::Info, format!("replay moved to {time:.2} s"));
    }

    pub fn apply_state(&mut self, state: EngineState) {
        if let Some(a) = &state.arm {
            let t = a.time;
            if self.joints.back().is_none_or(|(last, _)| t > *last) {
                self.joints.push_back((t, a.measured.0));
            }
            while self.joints.front().is_some_and(|(t0, _)| t - t0 > TRACE_SECONDS) {
                self.joints.pop_front();
            }
        }
        if let Some((t, frame)) = &state.frame {
            let due = self
                .frame
                .as_ref()
                .is_none_or(|(at, seen, _)| *t > *seen && at.elapsed() >= self.frame_period);
            if due {
                self.frame = Some((std::time::Instant::now(), *t, frame.clone()));
            }
        }
        match &state.job {
            Some(j)
                if self
                    .job_start
                    .as_ref()
                    .is_none_or(|(n, _, d)| *n != j.name || j.done < *d) =>
            {
                self.job_start = Some((j.name.clone(), std::time::Instant::now(), j.done));
            }
            None => self.job_start = None,
            _ => {}
        }
        if self.status == "starting the engine" {
            self.status = "ready".into();
        }
        self.state = Some(state);
    }

    pub fn apply_event(&mut self, e: &Event) {
        match e {
            Event::TrainingEpoch {
                net,
                epoch,
                train_rmse,
                test_rmse,
                ..
            } => {
                let curve = self.loss.entry(net.clone()).or_default();
                if *epoch <= curve.last().map(|c| c.epoch).unwrap_or(0) && *epoch <= 1 {
                    curve.clear(); // a new training run of the same net
                }
                curve.push(Epoch {
                    epoch: *epoch,
                    train: *train_rmse,
                    test: *test_rmse,
                });
            }
            Event::TaskPhase { time, phase, .. }
                if self.task_phases.last().map(String::as_str) != Some(phase.name()) =>
            {
                self.task_phases.push(phase.name().to_string());
                self.task_phase_times.push(*time);
            }
            Event::BabbleSample { sample, .. } => self.babble.sample(sample),
            Event::TaskPlanned {
                step, action, plan, ..
            } => self.task_plan = Some((*step, action.clone(), plan.clone())),
            Event::ReachResult { error_cm, .. } => self.reach_errors_cm.push(*error_cm),
            Event::Command { time, line } => self.push_log(*time, LogLevel::Info, format!("> {line}")),
            Event::JobStarted { time, job } => {
                if job == "grasp" {
                    self.clear_task();
                    self.task_started = Some(*time);
                }
                let kind = match job.as_str() {
                    "babble modulation" => Some(BabbleKind::Modulation),
                    "babble ik" => Some(BabbleKind::Ik),
                    _ => None,
                };
                // A load replaces the data sets: the last babble no longer says what they hold.
                if kind.is_some() || job == "load" {
                    self.babble = BabbleTrack {
                        kind,
                        ..BabbleTrack::default()
                    };
                }
                self.push_log(*time, LogLevel::Info, format!("{job} started"))
            }
            Event::JobFinished { time, job, detail } => {
                if job == "grasp" {
                    let last = self.task_phases.last().cloned().unwrap_or_else(|| "done".into());
                    self.task_outcome = Some(format!("finished: {last}"));
                    self.task_ended = Some(*time);
                    if let JobSummary::Grasp(g) = detail {
                        self.task_seconds = Some(g.seconds);
                    }
                }
                self.last_job = Some(job.clone());
                self.push_log(*time, LogLevel::Info, format!("{job} done"))
            }
            Event::JobCancelled { time, job } => {
                if job == "grasp" {
                    self.task_ended = Some(*time);
                }
                self.push_log(*time, LogLevel::Info, format!("{job} cancelled"))
            }
            Event::JobPaused { time, job, reason } => match reason {
                Some(why) => self.push_log(*time, LogLevel::Warn, format!("{job} paused: {why}")),
                None => self.push_log(*time, LogLevel::Info, format!("{job} paused")),
            },
            Event::JobResumed { time, job } => self.push_log(*time, LogLevel::Info, format!("{job} resumed")),
            Event::JobFailed {
                time, job, reason, ..
            } => {
                if job == "grasp" {
                    self.task_outcome = Some(format!("failed: {reason}"));
                    self.task_ended = Some(*time);
                }
                self.push_log(*time, LogLevel::Error, format!("{job} failed: {reason}"))
            }
            Event::EStop { time, reason } => {
                self.push_log(*time, LogLevel::Error, format!("E-STOP: {reason}"))
            }
            Event::EStopReset { time } => self.push_log(*time, LogLevel::Info, "e-stop reset".into()),
            Event::DeviceFault { time, device, reason } => {
                self.push_log(*time, LogLevel::Error, format!("{device}: {reason}"))
            }
            Event::Warning { time, message } => self.push_log(*time, LogLevel::Warn, message.clone()),
            Event::Info { time, message } => self.push_log(*time, LogLevel::Info, message.clone()),
            _ => {}
        }
    }

    /// Forget the last task (a new one starts, or a replay moved).
    fn clear_task(&mut self) {
        self.task_phases.clear();
        self.task_phase_times.clear();
        self.task_started = None;
        self.task_ended = None;
        self.task_seconds = None;
        self.reach_errors_cm.clear();
        self.task_plan = None;
        self.task_outcome = None;
    }

    /// Seconds the task spent in each phase it entered (the current one until `now`), from the phase
    /// events: (phase, seconds).
    pub fn task_timings(&self, now: f64) -> Vec<(&str, f64)> {
        let end = self.task_ended.unwrap_or(now);
        let ends = self.task_phase_times.iter().skip(1).copied().chain([end]);
        self.task_phases
            .iter()
            .zip(self.task_phase_times.iter().zip(ends))
            .map(|(p, (t0, t1))| (p.as_str(), (t1 - t0).max(0.0)))
            .collect()
    }

    /// The cubes the camera sees now, in id order, for selection.
    pub fn cubes(&self) -> Vec<softgrasp_engine::devices::CubeDetection> {
        let mut v = self
            .state
            .as_ref()
            .and_then(|s| s.cubes.as_ref())
            .map(|c| c.1.clone())
            .unwrap_or_default();
        v.sort_by_key(|c| c.id);
        v
    }

    pub fn highlighted_target(&self) -> Option<u32> {
        let targets: Vec<u32> = self
            .cubes()
            .into_iter()
            .filter(|c| c.id != softgrasp_engine::devices::HAND_CUBE_ID)
            .map(|c| c.id)
            .collect();
        targets
            .get(self.selected_cube.min(targets.len().saturating_sub(1)))
            .copied()
    }
}

impl UiModel {
    /// Wall seconds left in the running job at the rate seen since it started (None until it moved).
    pub fn job_seconds_left(&self) -> Option<f64> {
        let j = self.state.as_ref()?.job.as_ref()?;
        let (name, t0, d0) = self.job_start.as_ref()?;
        if *name != j.name || j.done <= *d0 || j.total <= j.done {
            return None;
        }
        let rate = (j.done - d0) as f64 / t0.elapsed().as_secs_f64().max(1e-3);
        Some((j.total - j.done) as f64 / rate)
    }
}
