//! Replay: a recording fed back through the engine's device traits.
//!
//! [`ReplaySource`] opens a session and hands out replayed devices ([`ReplaySource::devices`]) that
//! answer from the recording at the time of a [`ReplayClock`] the source controls, and an engine built
//! on them ([`ReplaySource::build_engine`]). A front end drives it: [`ReplaySource::advance`] by wall
//! time at a speed, [`ReplaySource::pause`], [`ReplaySource::step`], [`ReplaySource::seek`]. Two modes:
//!
//! - [`ReplayMode::Watch`]: the engine only reads the replayed devices (its state shows the recorded arm,
//!   cubes, tactile frames, pump); the recorded events come back from `advance` for the log. Seeking
//!   anywhere is cheap (chunk indexes: see [`super::reader`]).
//! - [`ReplayMode::Rerun`]: the recorded operator commands are submitted again at their recorded times,
//!   and the engine's jobs run against the replayed devices. The devices answer every call with the
//!   recorded answer of the same call, so a simulated session reruns exactly; the rerun's joint commands
//!   are compared with the recorded ones ([`ReplaySource::comparison`]). Seeking forward runs the engine
//!   there; seeking back restarts the rerun (jobs cannot be rebuilt mid-way).

use super::reader::{RecordedMessage, SessionReader};
use super::tap::{error_from_json, Tap};
use super::{to_ns, to_seconds, SessionError};
use crate::clock::Clock;
use crate::command::Command;
use crate::devices::{
    Arm, ArmState, CameraObservation, CubeDetection, DeviceError, Devices, Gripper, GripperCommand,
    GripperState, LinkState, Sighting, Tactile, TactileFrame, TargetCamera,
};
use crate::engine::{Engine, Recorder, SceneControl};
use crate::error::EngineError;
use crate::joints::JointAngles;
use crate::pose::Pose;
use crate::safety::{safe_arm, EStop, SafetyConfig};
use serde_json::Value;
use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

/// Two times closer than this (half the MCAP log-time resolution) are the same time.
const SAME_TIME: f64 = 0.5e-9;

/// Simulated time the replay sets: `sleep_until` jumps forward at once (like [`crate::SimClock`]), and
/// [`ReplayClock::set`] may move it back for a seek.
#[derive(Debug, Default)]
pub struct ReplayClock {
    bits: AtomicU64,
}

impl ReplayClock {
    pub fn new(t: f64) -> ReplayClock {
        ReplayClock {
            bits: AtomicU64::new(t.to_bits()),
        }
    }
    pub fn set(&self, t: f64) {
        self.bits.store(t.to_bits(), Ordering::Release);
    }
}

impl Clock for ReplayClock {
    fn now(&self) -> f64 {
        f64::from_bits(self.bits.load(Ordering::Acquire))
    }
    fn sleep_until(&self, t: f64) {
        let _ = self.bits.fetch_update(Ordering::AcqRel, Ordering::Acquire, |b| {
            (t > f64::from_bits(b)).then_some(t.to_bits())
        });
    }
    fn is_simulated(&self) -> bool {
        true
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
enum DeviceStream {
    Arm,
    Camera,
    Tactile,
    Gripper,
}

/// One recorded message that is not a device answer (operator commands, task and training events ...).
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayItem {
    pub time: f64,
    pub stream: String,
    pub message: Value,
}

#[derive(Default)]
struct Queue {
    upcoming: VecDeque<(f64, Value)>,
    latest: Option<(f64, Value)>,
    watch: bool,
}

impl Queue {
    /// The answer to a call at `now`: entries recorded at `now` are served one per call in recorded
    /// order; between recorded times the latest earlier answer is repeated.
    fn take(&mut self, now: f64) -> Option<Value> {
        if self.watch {
            // Watching: the latest answer at or before `now`, however many calls the engine makes.
            while self.upcoming.front().is_some_and(|(t, _)| *t <= now + SAME_TIME) {
                self.latest = self.upcoming.pop_front();
            }
            return self.latest.as_ref().map(|(_, v)| v.clone());
        }
        while let Some((t, _)) = self.upcoming.front() {
            if *t < now - SAME_TIME {
                self.latest = self.upcoming.pop_front();
            } else {
                break;
            }
        }
        if let Some((t, _)) = self.upcoming.front() {
            if (*t - now).abs() <= SAME_TIME {
                self.latest = self.upcoming.pop_front();
            }
        }
        self.latest.as_ref().map(|(_, v)| v.clone())
    }
}

/// The decoded part of the recording the replayed devices read from.
struct Core {
    reader: Arc<SessionReader>,
    streams: BTreeMap<u16, (String, Option<DeviceStream>)>,
    queues: BTreeMap<DeviceStream, Queue>,
    items: VecDeque<ReplayItem>,
    next_chunk: usize,
    /// Messages with log times up to here are decoded.
    loaded_ns: Option<u64>,
    /// Damage met while reading (a chunk that did not decode): replay stops there.
    warnings: Vec<String>,
    stopped_at_chunk: Option<usize>,
    watch: bool,
}

fn device_stream(topic: &str) -> Option<DeviceStream> {
    match topic {
        "joint_readings" => Some(DeviceStream::Arm),
        "detections" => Some(DeviceStream::Camera),
        "tactile" => Some(DeviceStream::Tactile),
        "pump" => Some(DeviceStream::Gripper),
        _ => None,
    }
}

fn message_time(m: &RecordedMessage, v: &Value) -> f64 {
    // The JSON time is the engine clock's f64 exactly; the log time is rounded to nanoseconds.
    v.get("time")
        .and_then(|t| t.as_f64())
        .unwrap_or_else(|| to_seconds(m.log_time))
}

impl Core {
    fn new(reader: Arc<SessionReader>, watch: bool) -> Core {
        let streams = reader
            .channels()
            .values()
            .map(|c| (c.id, (c.topic.clone(), device_stream(&c.topic))))
            .collect();
        Core {
            reader,
            streams,
            queues: BTreeMap::new(),
            items: VecDeque::new(),
            next_chunk: 0,
            loaded_ns: None,
            warnings: Vec::new(),
            stopped_at_chunk: None,
            watch,
        }
    }

    fn chunk_limit(&self) -> usize {
        self.stopped_at_chunk.unwrap_or(self.reader.chunks().len())
    }

    fn push(&mut self, m: &RecordedMessage) {
        let Some((topic, dev)) = self.streams.get(&m.channel).cloned() else {
            return;
        };
        let Ok(v) = m.json() else {
            self.warnings.push(format!(
                "{}: message {} on {topic} at {:.6} s is not JSON; skipped",
                self.reader.path().display(),
                m.sequence,
                to_seconds(m.log_time)
            ));
            return;
        };
        let t = message_time(m, &v);
        match dev {
            // Pump commands are the engine's to give again; only state answers are replayed.
            Some(DeviceStream::Gripper) if v.get("command").is_some() => {}
            Some(d) => {
                let watch = self.watch;
                self.queues
                    .entry(d)
                    .or_insert_with(|| Queue {
                        watch,
                        ..Queue::default()
                    })
                    .upcoming
                    .push_back((t, v))
            }
            None => self.items.push_back(ReplayItem {
                time: t,
                stream: topic,
                message: v,
            }),
        }
    }

    /// Decode chunks until every message with log time <= `t` is loaded.
    fn fill_until(&mut self, t: f64) {
        let t_ns = to_ns(t);
        if self.loaded_ns.is_some_and(|l| l >= t_ns) {
            return;
        }
        while self.next_chunk < self.chunk_limit() && self.reader.chunks()[self.next_chunk].start_ns <= t_ns {
            let i = self.next_chunk;
            self.next_chunk += 1;
            match self.reader.read_chunk(i) {
                Ok(msgs) => {
                    for m in &msgs {
                        self.push(m);
                    }
                }
                Err(e) => {
                    let lost_from = self.reader.chunks()[i].start_ns;
                    self.warnings.push(format!(
                        "{e}; replay stops at {:.3} s, the last good chunk",
                        to_seconds(lost_from)
                    ));
                    self.stopped_at_chunk = Some(i);
                }
            }
        }
        let upto = self
            .reader
            .chunks()
            .get(self.next_chunk)
            .map(|c| c.start_ns.saturating_sub(1))
            .unwrap_or(u64::MAX);
        self.loaded_ns = Some(upto.max(t_ns.min(upto)));
        if self.next_chunk >= self.chunk_limit() {
            self.loaded_ns = Some(u64::MAX);
        }
    }

    fn take(&mut self, d: DeviceStream, now: f64) -> Option<Value> {
        self.fill_until(now);
        let watch = self.watch;
        self.queues
            .entry(d)
            .or_insert_with(|| Queue {
                watch,
                ..Queue::default()
            })
            .take(now)
    }

    /// Recorded items up to `t`, oldest first.
    fn items_until(&mut self, t: f64) -> Vec<ReplayItem> {
        self.fill_until(t);
        let mut out = Vec::new();
        while self.items.front().is_some_and(|i| i.time <= t + SAME_TIME) {
            if let Some(i) = self.items.pop_front() {
                out.push(i);
            }
        }
        out
    }

    /// Jump to `t`: the devices answer with the latest recorded answers at or before `t`, and recorded
    /// items after `t` come next. Decodes one chunk per device stream plus the chunk at `t`.
    fn seek(&mut self, t: f64) -> Result<(), SessionError> {
        let t_ns = to_ns(t);
        self.queues.clear();
        self.items.clear();
        for (id, (_, dev)) in self.streams.clone() {
            let Some(d) = dev else { continue };
            let mut found = self.reader.latest_at_or_before(id, t_ns)?;
            // Pump commands are not answers: look further back for a state.
            while let Some(m) = &found {
                let is_cmd =
                    d == DeviceStream::Gripper && m.json().ok().is_some_and(|v| v.get("command").is_some());
                if !is_cmd || m.log_time == 0 {
                    break;
                }
                found = self.reader.latest_at_or_before(id, m.log_time - 1)?;
            }
            if let Some(m) = found {
                if let Ok(v) = m.json() {
                    if !(d == DeviceStream::Gripper && v.get("command").is_some()) {
                        let time = message_time(&m, &v);
                        let watch = self.watch;
                        self.queues
                            .entry(d)
                            .or_insert_with(|| Queue {
                                watch,
                                ..Queue::default()
                            })
                            .latest = Some((time, v));
                    }
                }
            }
        }
        self.next_chunk = self.reader.chunk_at(t_ns).min(self.chunk_limit());
        self.loaded_ns = None;
        self.fill_until(t);
        // What lies before `t` in the chunk just decoded is history now.
        for q in self.queues.values_mut() {
            while q.upcoming.front().is_some_and(|(mt, _)| *mt < t - SAME_TIME) {
                q.latest = q.upcoming.pop_front();
            }
        }
        while self.items.front().is_some_and(|i| i.time < t - SAME_TIME) {
            self.items.pop_front();
        }
        Ok(())
    }
}

fn lock(core: &Mutex<Core>) -> MutexGuard<'_, Core> {
    match core.lock() {
        Ok(c) => c,
        // The core's queues stay consistent under a panic (single pushes and pops).
        Err(p) => p.into_inner(),
    }
}

fn nothing_recorded(device: &str, what: &str, now: f64) -> DeviceError {
    DeviceError::Disconnected {
        device: format!("replay {device}"),
        reason: format!("no {what} recorded at or before {now:.3} s"),
    }
}

fn bad(device: &str, e: impl std::fmt::Display) -> DeviceError {
    DeviceError::BadData {
        device: format!("replay {device}"),
        reason: e.to_string(),
    }
}

/// The arm as recorded: `read` returns the recorded readings, commands are taken (the engine's own
/// taps record them for comparison).
pub struct ReplayArm {
    core: Arc<Mutex<Core>>,
    clock: Arc<ReplayClock>,
    period: f64,
    name: String,
}

impl Arm for ReplayArm {
    fn read(&mut self) -> Result<ArmState, DeviceError> {
        let now = self.clock.now();
        let v = lock(&self.core)
            .take(DeviceStream::Arm, now)
            .ok_or_else(|| nothing_recorded("arm", "arm reading", now))?;
        if let Some(e) = error_from_json(&v) {
            return Err(e);
        }
        serde_json::from_value(v.get("reading").cloned().unwrap_or(Value::Null)).map_err(|e| bad("arm", e))
    }
    fn command(&mut self, _target: &JointAngles) -> Result<(), DeviceError> {
        Ok(())
    }
    fn set_stiffness(&mut self, _stiffness: f64) -> Result<(), DeviceError> {
        Ok(())
    }
    fn control_period(&self) -> f64 {
        self.period
    }
    fn describe(&self) -> String {
        format!("replay:{}", self.name)
    }
    fn link(&self) -> LinkState {
        LinkState::Connected
    }
}

pub struct ReplayCamera {
    core: Arc<Mutex<Core>>,
    clock: Arc<ReplayClock>,
    name: String,
}

impl ReplayCamera {
    /// The next recorded camera answer: an observation, "no image taken late enough yet" (a live
    /// camera), or the recorded error.
    fn next_answer(&mut self) -> Result<Sighting, DeviceError> {
        let now = self.clock.now();
        let v = lock(&self.core)
            .take(DeviceStream::Camera, now)
            .ok_or_else(|| nothing_recorded("camera", "camera observation", now))?;
        if let Some(e) = error_from_json(&v) {
            return Err(e);
        }
        if v.get("not_yet").and_then(Value::as_bool) == Some(true) {
            let newest = v.get("newest_time").and_then(Value::as_f64);
            return Ok(Sighting::NotYet { newest });
        }
        let cubes: Vec<CubeDetection> =
            serde_json::from_value(v.get("cubes").cloned().unwrap_or(Value::Null))
                .map_err(|e| bad("camera", e))?;
        let time = v.get("observation_time").and_then(|t| t.as_f64()).unwrap_or(now);
        // Frames are recorded at most once a second (foxglove.RawImage on `camera`) and not replayed.
        Ok(Sighting::Seen(CameraObservation {
            time,
            cubes,
            frame: None,
        }))
    }
}

impl TargetCamera for ReplayCamera {
    fn observe(&mut self) -> Result<CameraObservation, DeviceError> {
        match self.next_answer()? {
            Sighting::Seen(o) => Ok(o),
            Sighting::NotYet { .. } => Err(DeviceError::BadData {
                device: format!("replay {}", self.name),
                reason: "the recording answers `no image yet` where the engine asked for the newest image \
                         (the rerun has left the recorded run)"
                    .into(),
            }),
        }
    }
    fn observe_since(&mut self, _not_before: f64) -> Result<Sighting, DeviceError> {
        // The recorded answer stands, whatever the rerun asks: it is what the camera said then.
        self.next_answer()
    }
    fn describe(&self) -> String {
        format!("replay:{}", self.name)
    }
}

pub struct ReplayTactile {
    core: Arc<Mutex<Core>>,
    clock: Arc<ReplayClock>,
    name: String,
}

impl Tactile for ReplayTactile {
    fn read(&mut self) -> Result<TactileFrame, DeviceError> {
        let now = self.clock.now();
        let v = lock(&self.core)
            .take(DeviceStream::Tactile, now)
            .ok_or_else(|| nothing_recorded("tactile", "tactile frame", now))?;
        if let Some(e) = error_from_json(&v) {
            return Err(e);
        }
        serde_json::from_value(v.get("frame").cloned().unwrap_or(Value::Null)).map_err(|e| bad("tactile", e))
    }
    fn describe(&self) -> String {
        format!("replay:{}", self.name)
    }
}

pub struct ReplayGripper {
    core: Arc<Mutex<Core>>,
    clock: Arc<ReplayClock>,
    name: String,
}

impl Gripper for ReplayGripper {
    fn command(&mut self, _cmd: GripperCommand) -> Result<(), DeviceError> {
        Ok(())
    }
    fn state(&mut self) -> Result<GripperState, DeviceError> {
        let now = self.clock.now();
        let v = lock(&self.core)
            .take(DeviceStream::Gripper, now)
            .ok_or_else(|| nothing_recorded("gripper", "pump state", now))?;
        if let Some(e) = error_from_json(&v) {
            return Err(e);
        }
        serde_json::from_value(v.get("state").cloned().unwrap_or(Value::Null)).map_err(|e| bad("gripper", e))
    }
    fn describe(&self) -> String {
        format!("replay:{}", self.name)
    }
}

/// Scene commands in a rerun: their effect is already in the recorded sensor answers.
struct ReplayScene;

impl SceneControl for ReplayScene {
    fn place_cube(&mut self, _id: u32, _pose: Pose) -> Result<(), String> {
        Ok(())
    }
    fn remove_cube(&mut self, _id: u32) -> Result<(), String> {
        Ok(())
    }
    fn poke(&mut self, _position_in_hand: [f64; 3]) -> Result<(), String> {
        Ok(())
    }
    fn unpoke(&mut self) -> Result<(), String> {
        Ok(())
    }
    fn fault(&mut self, _fault: crate::command::SimFault, _at: f64) -> Result<(), String> {
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplayMode {
    Watch,
    Rerun,
}

/// Keeps the rerun's joint commands (as the taps serialise them) for the comparison.
#[derive(Clone, Default)]
pub struct CommandLog {
    messages: Arc<Mutex<Vec<Vec<u8>>>>,
}

impl CommandLog {
    pub fn take(&self) -> Vec<Vec<u8>> {
        match self.messages.lock() {
            Ok(mut m) => std::mem::take(&mut *m),
            Err(p) => std::mem::take(&mut *p.into_inner()),
        }
    }
}

struct CommandRecorder {
    log: CommandLog,
}

impl Recorder for CommandRecorder {
    fn record(&mut self, stream: &str, _time: f64, message: &Value) {
        if stream == "joint_commands" {
            if let Ok(bytes) = serde_json::to_vec(message) {
                match self.log.messages.lock() {
                    Ok(mut m) => m.push(bytes),
                    Err(p) => p.into_inner().push(bytes),
                }
            }
        }
    }
    fn finish(&mut self) -> Result<(), String> {
        Ok(())
    }
    fn name(&self) -> String {
        "replay-comparison".into()
    }
}

/// Metadata key (in the `softgrasp` record) saying that models or data sets were learned before the
/// recording started; its value is the folder (in the session folder) holding a copy of them.
pub const LEARNED_AT_START_KEY: &str = "learned_at_start";
/// Where the recorder keeps what was learned before the recording started.
pub const LEARNED_AT_START_DIR: &str = "learned-at-start";

/// Job events that end a job: a recorded command given after one of them waited for that job.
const JOB_ENDS: [&str; 3] = ["job_finished", "job_cancelled", "job_failed"];

/// The files under `dir` (relative paths), sorted; none when `dir` does not exist.
fn files_under(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut todo = vec![PathBuf::new()];
    while let Some(rel) = todo.pop() {
        let here = dir.join(&rel);
        if !here.is_dir() {
            continue;
        }
        for e in std::fs::read_dir(&here)? {
            let e = e?;
            let r = rel.join(e.file_name());
            if e.file_type()?.is_dir() {
                todo.push(r);
            } else {
                out.push(r);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// After the models were saved into session folder `dir` at the end of a recording: when the copy
/// taken at its start ([`LEARNED_AT_START_DIR`]) holds the same files with the same bytes (the run
/// learned nothing), remove the copy; a rerun then starts from the session's own `models/` and
/// `data/`. Returns whether it was removed.
pub fn drop_learned_at_start_if_same(dir: &Path) -> std::io::Result<bool> {
    let start = dir.join(LEARNED_AT_START_DIR);
    if !start.is_dir() {
        return Ok(false);
    }
    let files = files_under(&start)?;
    let mut end: Vec<PathBuf> = files_under(&dir.join("models"))?
        .into_iter()
        .map(|f| Path::new("models").join(f))
        .chain(
            files_under(&dir.join("data"))?
                .into_iter()
                .map(|f| Path::new("data").join(f)),
        )
        .collect();
    end.sort();
    if files != end {
        return Ok(false);
    }
    for f in &files {
        if std::fs::read(start.join(f))? != std::fs::read(dir.join(f))? {
            return Ok(false);
        }
    }
    std::fs::remove_dir_all(&start)?;
    Ok(true)
}

/// How the rerun's joint commands compare with the recorded ones.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Comparison {
    pub recorded: usize,
    pub replayed: usize,
    /// Commands equal byte for byte (JSON of the same f64s), from the start.
    pub matching: usize,
    /// The first difference: (index, recorded, replayed); None when one is a prefix of the other.
    pub first_mismatch: Option<(usize, String, String)>,
}

impl Comparison {
    pub fn identical(&self) -> bool {
        self.first_mismatch.is_none() && self.recorded == self.replayed
    }
}

#[derive(Debug, Clone)]
struct RecordedCommand {
    time: f64,
    line: String,
    jobs_ended_before: usize,
}

/// A recording being replayed. See the module docs.
pub struct ReplaySource {
    reader: Arc<SessionReader>,
    core: Arc<Mutex<Core>>,
    clock: Arc<ReplayClock>,
    mode: ReplayMode,
    speed: f64,
    paused: bool,
    start: f64,
    end: f64,
    period: f64,
    name: String,
    dir: PathBuf,
    /// The recorded operator commands: time, line, and how many jobs had ended before it was given
    /// (a script line waits for the job before it, which may take no clock time: training).
    commands: Vec<RecordedCommand>,
    next_command: usize,
    /// Jobs the rerun's engine has ended so far.
    jobs_ended: usize,
    /// The rerun's events taken from the engine while it ran (to count job ends), for `advance_to`.
    rerun_events: Vec<crate::event::Event>,
    /// Folder of what was learned before the recording started (rerun), if the session says so.
    learned_at_start: Option<PathBuf>,
    command_log: CommandLog,
    replayed_commands: Vec<Vec<u8>>,
    errors: Vec<String>,
}

impl ReplaySource {
    /// Open `path` (a session.mcap). Damage is reported by [`ReplaySource::warnings`]; the replay plays
    /// what is readable.
    pub fn open(path: &Path, mode: ReplayMode) -> Result<ReplaySource, SessionError> {
        let reader = SessionReader::open(path)?;
        let (start_ns, end_ns) = reader.time_range_ns().unwrap_or((0, 0));
        let meta = reader
            .metadata()
            .get(super::METADATA_NAME)
            .cloned()
            .unwrap_or_default();
        let period = meta
            .get("device.arm_control_period")
            .and_then(|p| p.parse::<f64>().ok())
            .filter(|p| *p > 0.0)
            .unwrap_or(0.01);
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let name = meta.get("session").cloned().unwrap_or_else(|| {
            dir.file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_else(|| path.display().to_string())
        });
        let mut commands = Vec::new();
        // Only a rerun needs every command up front (and the job ends before each); watching decodes
        // chunks as it plays.
        let wanted = if mode == ReplayMode::Rerun {
            reader.channel_id("operator_commands")
        } else {
            None
        };
        if let Some(id) = wanted {
            let events = reader.channel_id("task_events");
            let mut jobs_ended = 0;
            for (i, c) in reader.chunks().iter().enumerate() {
                let has_events = events.is_some_and(|e| c.channels.contains(&e));
                if !c.channels.contains(&id) && !has_events {
                    continue;
                }
                // Log-time order, file order among equal times: a job's end comes before the command
                // given after it at the same clock time.
                for m in reader.read_chunk(i)? {
                    let Ok(v) = m.json() else { continue };
                    if Some(m.channel) == events {
                        let ended = v
                            .get("event")
                            .and_then(|e| e.as_str())
                            .is_some_and(|e| JOB_ENDS.contains(&e));
                        jobs_ended += usize::from(ended);
                    } else if m.channel == id {
                        if let Some(line) = v.get("line").and_then(|l| l.as_str()) {
                            commands.push(RecordedCommand {
                                time: message_time(&m, &v),
                                line: line.to_string(),
                                jobs_ended_before: jobs_ended,
                            });
                        }
                    }
                }
            }
        }
        let learned_at_start = meta.get(LEARNED_AT_START_KEY).map(|d| {
            let copy = dir.join(d);
            // No copy: it was the same as the models saved at the end (see
            // `drop_learned_at_start_if_same`), which are the session folder's own.
            if copy.is_dir() {
                copy
            } else {
                dir.clone()
            }
        });
        let start = to_seconds(start_ns);
        let core = Arc::new(Mutex::new(Core::new(reader.clone(), mode == ReplayMode::Watch)));
        Ok(ReplaySource {
            reader,
            core,
            clock: Arc::new(ReplayClock::new(start)),
            mode,
            speed: 1.0,
            paused: false,
            start,
            end: to_seconds(end_ns),
            period,
            name,
            dir,
            commands,
            next_command: 0,
            jobs_ended: 0,
            rerun_events: Vec::new(),
            learned_at_start,
            command_log: CommandLog::default(),
            replayed_commands: Vec::new(),
            errors: Vec::new(),
        })
    }

    pub fn reader(&self) -> &Arc<SessionReader> {
        &self.reader
    }
    pub fn mode(&self) -> ReplayMode {
        self.mode
    }
    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn clock(&self) -> Arc<ReplayClock> {
        self.clock.clone()
    }
    pub fn time(&self) -> f64 {
        self.clock.now()
    }
    /// First and last recorded times, seconds.
    pub fn span(&self) -> (f64, f64) {
        (self.start, self.end)
    }
    pub fn at_end(&self) -> bool {
        let commands_done = self.mode == ReplayMode::Watch || self.next_command >= self.commands.len();
        self.clock.now() >= self.end - SAME_TIME && commands_done
    }
    pub fn speed(&self) -> f64 {
        self.speed
    }
    /// Playback speed (1 = as recorded); refused unless finite and > 0.
    pub fn set_speed(&mut self, speed: f64) -> Result<(), SessionError> {
        if !(speed.is_finite() && speed > 0.0) {
            return Err(SessionError::Invalid {
                name: self.name.clone(),
                reason: format!("replay speed {speed} must be a positive number"),
            });
        }
        self.speed = speed;
        Ok(())
    }
    pub fn pause(&mut self) {
        self.paused = true;
    }
    pub fn resume(&mut self) {
        self.paused = false;
    }
    pub fn is_paused(&self) -> bool {
        self.paused
    }
    /// Damage found in the file and problems met while replaying (commands the rerun refused ...).
    pub fn warnings(&self) -> Vec<String> {
        let mut w: Vec<String> = self.reader.warning().into_iter().collect();
        w.extend(lock(&self.core).warnings.iter().cloned());
        w.extend(self.errors.iter().cloned());
        w
    }

    /// The replayed devices (not yet wrapped in taps or safety decorators).
    pub fn devices(&self) -> Devices {
        let n = self.name.clone();
        Devices {
            arm: Box::new(ReplayArm {
                core: self.core.clone(),
                clock: self.clock.clone(),
                period: self.period,
                name: n.clone(),
            }),
            camera: Box::new(ReplayCamera {
                core: self.core.clone(),
                clock: self.clock.clone(),
                name: n.clone(),
            }),
            tactile: Box::new(ReplayTactile {
                core: self.core.clone(),
                clock: self.clock.clone(),
                name: n.clone(),
            }),
            gripper: Box::new(ReplayGripper {
                core: self.core.clone(),
                clock: self.clock.clone(),
                name: n,
            }),
        }
    }

    /// An engine on the replayed devices, put together as `setup` puts a live one together (taps right
    /// around the devices, safety decorators around the arm). In rerun mode the engine's joint commands
    /// are kept for [`ReplaySource::comparison`] and what was learned before the recording started is
    /// loaded (`learned_at_start` in the metadata); watching with `load_models`, the session's models.
    pub fn build_engine(&self, load_models: bool) -> Result<Engine, EngineError> {
        let clock: Arc<dyn Clock> = self.clock.clone();
        let tap = Tap::new(clock.clone());
        // Older sessions rounded less (format 1 kept full-precision encoder angles, format 2 exact joint
        // targets): a rerun rounds as the session did.
        tap.set_format(super::record::format_of(self.reader.metadata()));
        let d = self.devices();
        let estop = EStop::new();
        let devices = Devices {
            arm: safe_arm(tap.arm(d.arm), &SafetyConfig::default(), estop.clone()),
            camera: tap.camera(d.camera),
            tactile: tap.tactile(d.tactile),
            gripper: tap.gripper(d.gripper),
        };
        let mut engine = Engine::new(clock, devices, estop, Some(Box::new(ReplayScene)));
        engine.set_device_tap(tap);
        if self.mode == ReplayMode::Rerun {
            engine.set_recorder(Some(Box::new(CommandRecorder {
                log: self.command_log.clone(),
            })));
        }
        // A rerun starts from what the run had learned before recording (a grasp needs its models);
        // watching shows the models saved at the end.
        let models = match self.mode {
            ReplayMode::Rerun => self.learned_at_start.clone(),
            ReplayMode::Watch => (load_models && self.dir.join("models").is_dir()).then(|| self.dir.clone()),
        };
        if let Some(dir) = models {
            engine.learned_mut().load(&dir)?;
            // New samples of the replay stay in memory: the session's data sets are not appended to.
            engine.learned_mut().detach_data_dir();
        }
        Ok(engine)
    }

    /// Play on by `wall_seconds` of wall time at the current speed (nothing while paused). Returns the
    /// recorded items (operator commands, task and training events ...) that passed.
    pub fn advance(&mut self, engine: &mut Engine, wall_seconds: f64) -> Vec<ReplayItem> {
        if self.paused {
            return Vec::new();
        }
        let target = (self.clock.now() + wall_seconds.max(0.0) * self.speed).min(self.end);
        self.advance_to(engine, target)
    }

    /// Step: to the next recorded item (a command, an event), or one control period when none is left.
    pub fn step(&mut self, engine: &mut Engine) -> Vec<ReplayItem> {
        let now = self.clock.now();
        let next = {
            let mut core = lock(&self.core);
            let mut t = now + self.period;
            // Look ahead chunk by chunk until an item after `now` is decoded (or the recording ends).
            loop {
                if let Some(i) = core.items.iter().find(|i| i.time > now + SAME_TIME) {
                    t = i.time;
                    break;
                }
                if core.next_chunk >= core.chunk_limit() {
                    break;
                }
                let upto = core.reader.chunks()[core.next_chunk].end_ns;
                core.fill_until(to_seconds(upto));
            }
            t
        };
        self.advance_to(engine, next.min(self.end.max(now)))
    }

    /// The recorded arm's control period, seconds (what [`ReplaySource::step_period`] steps).
    pub fn period(&self) -> f64 {
        self.period
    }

    /// Play on by exactly one control period (paused or not), for stepping a paused replay frame by
    /// frame.
    pub fn step_period(&mut self, engine: &mut Engine) -> Vec<ReplayItem> {
        let now = self.clock.now();
        self.advance_to(engine, (now + self.period).min(self.end.max(now)))
    }

    /// Play on to clock time `t` as fast as possible (clamped to the recording; nothing when `t` is not
    /// ahead), returning every recorded item on the way: unlike [`ReplaySource::seek`], a front end that
    /// accumulates history (loss curves, task phases) sees all of it.
    pub fn play_to(&mut self, engine: &mut Engine, t: f64) -> Vec<ReplayItem> {
        let now = self.clock.now();
        let t = t.min(self.end);
        if t <= now {
            return Vec::new();
        }
        self.advance_to(engine, t)
    }

    /// Recorded items at or before the current time not handed out yet: after a watching
    /// [`ReplaySource::seek`] to `t`, those recorded exactly at `t` (a front end that is paused there
    /// shows them at once instead of at the next advance).
    pub fn take_due(&mut self) -> Vec<ReplayItem> {
        let now = self.clock.now();
        lock(&self.core).items_until(now)
    }

    /// Play as fast as possible to the end.
    pub fn run_to_end(&mut self, engine: &mut Engine) -> Vec<ReplayItem> {
        let end = self.end;
        self.advance_to(engine, end)
    }

    /// Move the replay to `t` (clamped to the recording).
    pub fn seek(&mut self, engine: &mut Engine, t: f64) -> Result<Vec<ReplayItem>, SessionError> {
        let t = t.clamp(self.start, self.end);
        match self.mode {
            ReplayMode::Watch => {
                lock(&self.core).seek(t)?;
                self.clock.set(t);
                // One read so the engine's state shows the arm at `t`.
                let _ = engine.tick();
                Ok(Vec::new())
            }
            ReplayMode::Rerun => {
                if t < self.clock.now() {
                    self.restart()?;
                    *engine = self.build_engine(false).map_err(|e| SessionError::Invalid {
                        name: self.name.clone(),
                        reason: e.to_string(),
                    })?;
                }
                Ok(self.advance_to(engine, t))
            }
        }
    }

    fn restart(&mut self) -> Result<(), SessionError> {
        *lock(&self.core) = Core::new(self.reader.clone(), self.mode == ReplayMode::Watch);
        self.clock.set(self.start);
        self.next_command = 0;
        self.jobs_ended = 0;
        self.rerun_events.clear();
        self.command_log.take();
        self.replayed_commands.clear();
        Ok(())
    }

    fn advance_to(&mut self, engine: &mut Engine, target: f64) -> Vec<ReplayItem> {
        let mut items = Vec::new();
        match self.mode {
            ReplayMode::Watch => {
                if target > self.clock.now() {
                    self.clock.set(target);
                }
                let _ = engine.tick();
                engine.drain_events();
                items.extend(lock(&self.core).items_until(target));
            }
            ReplayMode::Rerun => {
                self.rerun_to(engine, target);
                // The rerun's own events are what a front end shows; the recorded ones it replaces.
                let mut core = lock(&self.core);
                core.items_until(target);
                let mut events = std::mem::take(&mut self.rerun_events);
                events.extend(engine.drain_events());
                for e in events {
                    if let Ok(v) = serde_json::to_value(&e) {
                        let time = v.get("time").and_then(|t| t.as_f64()).unwrap_or(target);
                        items.push(ReplayItem {
                            time,
                            stream: e.stream().to_string(),
                            message: v,
                        });
                    }
                }
            }
        }
        self.replayed_commands.extend(self.command_log.take());
        items
    }

    /// Take the rerun engine's events so far, counting the jobs that ended.
    fn collect_rerun_events(&mut self, engine: &mut Engine) {
        for e in engine.drain_events() {
            let ended = matches!(
                e,
                crate::event::Event::JobFinished { .. }
                    | crate::event::Event::JobCancelled { .. }
                    | crate::event::Event::JobFailed { .. }
            );
            self.jobs_ended += usize::from(ended);
            self.rerun_events.push(e);
        }
    }

    fn rerun_to(&mut self, engine: &mut Engine, target: f64) {
        loop {
            self.collect_rerun_events(engine);
            let now = self.clock.now();
            if let Some(c) = self.commands.get(self.next_command).cloned() {
                // The run gave this command after a job ended that the rerun still runs (a script line
                // waits for the job before it; training takes no clock time): that job goes first.
                let job_first =
                    self.jobs_ended < c.jobs_ended_before && engine.is_busy() && engine.can_progress();
                if now >= c.time - SAME_TIME && !job_first {
                    self.next_command += 1;
                    let (t, line) = (c.time, c.line);
                    match line.parse::<Command>() {
                        Ok(Command::Quit) => {}
                        // The rerun does not write a new session; its commands are compared instead.
                        Ok(Command::Record { .. } | Command::StopRecording) => {}
                        Ok(cmd) => {
                            if let Err(e) = engine.submit(cmd) {
                                self.errors.push(format!("at {t:.3} s `{line}`: {e}"));
                            }
                        }
                        Err(e) => self
                            .errors
                            .push(format!("at {t:.3} s `{line}` does not parse: {e}")),
                    }
                    continue;
                }
                if now >= c.time - SAME_TIME {
                    // job_first: tick it on, below.
                    let before = self.clock.now();
                    if let Err(e) = engine.tick() {
                        self.errors.push(format!("at {before:.3} s: {e}"));
                    }
                    continue;
                }
            }
            if now >= target - SAME_TIME {
                break;
            }
            if engine.is_busy() && engine.can_progress() {
                let before = self.clock.now();
                if let Err(e) = engine.tick() {
                    self.errors.push(format!("at {before:.3} s: {e}"));
                }
                continue;
            }
            // Idle (or held): time jumps to the next recorded command. No tick here: a script run did
            // not read the devices while idle, and an extra read would take a recorded answer meant for
            // the next job.
            let next = self
                .commands
                .get(self.next_command)
                .map(|c| c.time)
                .unwrap_or(f64::INFINITY)
                .min(target);
            self.clock.sleep_until(next);
        }
        self.collect_rerun_events(engine);
    }

    /// The rerun's joint commands against the recorded ones, so far (rerun mode).
    pub fn comparison(&mut self) -> Result<Comparison, SessionError> {
        self.replayed_commands.extend(self.command_log.take());
        let mut recorded = Vec::new();
        if let Some(id) = self.reader.channel_id("joint_commands") {
            for (i, c) in self.reader.chunks().iter().enumerate() {
                if c.channels.contains(&id) {
                    recorded.extend(self.reader.read_chunk(i)?.into_iter().filter(|m| m.channel == id));
                }
            }
        }
        // Both sides are serde_json's printing of the same message shape: equal bytes, equal f64 bits.
        let recorded: Vec<Vec<u8>> = recorded.into_iter().map(|m| m.data).collect();
        let replayed = &self.replayed_commands;
        let matching = recorded.iter().zip(replayed).take_while(|(a, b)| a == b).count();
        let first_mismatch = (matching < recorded.len().min(replayed.len())).then(|| {
            (
                matching,
                String::from_utf8_lossy(&recorded[matching]).to_string(),
                String::from_utf8_lossy(&replayed[matching]).to_string(),
            )
        });
        Ok(Comparison {
            recorded: recorded.len(),
            replayed: replayed.len(),
            matching,
            first_mismatch,
        })
    }
}
