//! The MCAP session recorder: one channel per stream (JSON schema, JSON messages), zstd chunks, log times
//! in nanoseconds of the engine clock. The file is written in place as the run goes: a chunk is closed
//! and flushed to the OS as soon as it holds [`CHUNK_SECONDS`] of clock time (or [`CHUNK_MESSAGES`]
//! messages), so a crash or `kill -9` loses at most the open chunk; [`McapRecorder::finish`] writes the
//! summary (chunk indexes, statistics) that makes seeking fast.

use super::schemas::schema_for;
use super::{to_ns, SessionError, SessionSettings, CHUNK_SECONDS, METADATA_NAME, SESSION_FILE};
use crate::session::Recorder;
use serde_json::Value;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// A chunk is also closed after this many messages, whatever the clock says.
pub const CHUNK_MESSAGES: usize = 20_000;

/// Version of the message shapes this recorder writes, in the metadata record (`format`). Sessions
/// without it are format 1. Format 2 (the size work of issue #5): the `cpg` stream holds the CPG's state
/// only (no PF output, no Δθ, no target: see [`cpg_message`]) and only when it changes; tactile
/// `normalised` is rounded to 4 decimals; arm readings are at 0.1 mrad (see
/// [`super::tap::ENCODER_STEP`]). Format 3: joint targets on that grid too (what the arm is sent while
/// recording, [`super::tap::quantize_target`]) and camera poses at 10 µm / 10 µrad
/// ([`super::tap::quantize_observation`]). Readers accept all: no reader needs the fields format 2
/// dropped, and a rerun rounds as the session's format did ([`super::tap::Tap::set_format`]).
pub const FORMAT_VERSION: u32 = 3;

/// The format of a recording from its `softgrasp` metadata record (1 when it does not say).
pub fn format_of(metadata: &BTreeMap<String, BTreeMap<String, String>>) -> u32 {
    metadata
        .get(METADATA_NAME)
        .and_then(|m| m.get("format"))
        .and_then(|f| f.parse().ok())
        .unwrap_or(1)
}

/// Significant digits of the `cpg` stream's numbers. The stream is for plots and diagnosis (a replay
/// recomputes the CPG), and full f64 digits would make it the largest stream of a session.
pub const CPG_DIGITS: usize = 4;

/// The `cpg` message of a running action at clock time `now`: the action's time and phase, and per
/// learned joint its parameters (θ_init, α, K) and the state of both RG neurons (`v`, `q`) with their
/// motor-neuron output `mn`, at [`CPG_DIGITS`] significant digits. Dropped, because they repeat what
/// is there: the PF output (PF(α, v), a function of the fields kept), Δθ = K (mn_E - mn_F), and the
/// joint target θ_init + Δθ (exactly on `joint_commands`).
pub fn cpg_message(now: f64, state: &crate::cpg::CpgState) -> Value {
    let mut cpg = serde_json::to_value(state).unwrap_or_default();
    if let Some(joints) = cpg.get_mut("joints").and_then(|j| j.as_array_mut()) {
        for j in joints.iter_mut().filter_map(|j| j.as_object_mut()) {
            j.remove("delta_theta");
            j.remove("target");
            for side in ["extensor", "flexor"] {
                if let Some(n) = j.get_mut(side).and_then(|n| n.as_object_mut()) {
                    n.remove("pf");
                }
            }
        }
    }
    round_significant(&mut cpg, CPG_DIGITS);
    serde_json::json!({"time": now, "cpg": cpg})
}

/// Round every non-integer number in `v` to `digits` significant digits.
pub fn round_significant(v: &mut Value, digits: usize) {
    match v {
        Value::Number(n) if n.is_f64() => {
            if let Some(x) = n.as_f64() {
                let rounded = format!("{:.*e}", digits.saturating_sub(1), x)
                    .parse::<f64>()
                    .ok()
                    .and_then(serde_json::Number::from_f64);
                if let Some(r) = rounded {
                    *n = r;
                }
            }
        }
        Value::Array(a) => a.iter_mut().for_each(|x| round_significant(x, digits)),
        Value::Object(o) => o.values_mut().for_each(|x| round_significant(x, digits)),
        _ => {}
    }
}

/// Events that also go to a foxglove.Log channel, with their Foxglove log level.
fn log_level(event: &str) -> Option<u8> {
    match event {
        "info" => Some(2),
        "warning" => Some(3),
        "device_fault" | "job_failed" => Some(4),
        "e_stop" => Some(5),
        _ => None,
    }
}

/// The foxglove.Log message (JSON) of an event that goes to the `log` channel: infos, warnings, device
/// faults, failed jobs and e-stops; None for the others.
pub fn log_message(time: f64, message: &Value) -> Option<Value> {
    let event = message.get("event").and_then(|e| e.as_str())?;
    let level = log_level(event)?;
    let text = message
        .get("message")
        .or_else(|| message.get("reason"))
        .and_then(|m| m.as_str())
        .map(|m| m.to_string())
        .unwrap_or_else(|| message.to_string());
    Some(serde_json::json!({
        "timestamp": super::schemas::foxglove_stamp(time), "level": level,
        "message": text, "name": event, "file": "", "line": 0,
    }))
}

pub struct McapRecorder {
    name: String,
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    channels: HashMap<String, u16>,
    sequences: HashMap<u16, u32>,
    /// Log time of the first message in the open chunk.
    chunk_start: Option<u64>,
    chunk_messages: usize,
    /// The first write error; recording stops there and `finish` reports it.
    error: Option<String>,
    counts: BTreeMap<String, u64>,
    buf: Vec<u8>,
    /// The last `cpg` message's `cpg` part without its time: an unchanged state is not written again
    /// (between moves the CPG idles at rest), the latest message at or before a time tells the state.
    last_cpg: Option<Value>,
    /// `cpg` messages not written because the state had not changed.
    cpg_unchanged: u64,
    /// Channels derived from the streams (Foxglove's well-known schemas), when the front end gave one.
    deriver: Option<Box<dyn Deriver>>,
    derived: Vec<DerivedMessage>,
}

impl McapRecorder {
    /// Start `dir/session.mcap` (the folder is created; an existing recording is never overwritten).
    /// `devices` and `clock` go into the metadata record with the seed and the softgrasp version.
    pub fn create(
        dir: &Path,
        settings: &SessionSettings,
        devices: &[(String, String)],
        clock: &str,
    ) -> Result<McapRecorder, SessionError> {
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_else(|| dir.display().to_string());
        let path = dir.join(SESSION_FILE);
        if path.exists() {
            return Err(SessionError::Invalid {
                name,
                reason: format!(
                    "{} already exists; pick another name or remove the old session",
                    path.display()
                ),
            });
        }
        std::fs::create_dir_all(dir).map_err(|e| SessionError::io(dir, e))?;
        let file = File::create(&path).map_err(|e| SessionError::io(&path, e))?;
        let write_err = |e: mcap::McapError| SessionError::Write {
            path: path.display().to_string(),
            reason: e.to_string(),
        };
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            // Level 9 (default 3): a third smaller sessions (measured on the example sessions) for a
            // compression cost still far below the 2 % recording budget, see docs/PERFORMANCE.md.
            .compression_level(9)
            // Compress on the engine's thread: worker threads would compete with the control loop.
            .compression_threads(0)
            .profile("")
            .create(BufWriter::with_capacity(1 << 16, file))
            .map_err(write_err)?;
        let mut meta = BTreeMap::new();
        meta.insert("session".to_string(), name.clone());
        meta.insert(
            "softgrasp_version".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        );
        meta.insert("clock".to_string(), clock.to_string());
        meta.insert("chunk_seconds".to_string(), CHUNK_SECONDS.to_string());
        meta.insert("format".to_string(), FORMAT_VERSION.to_string());
        if let Some(seed) = settings.seed {
            meta.insert("seed".to_string(), seed.to_string());
        }
        for (k, v) in devices {
            meta.insert(format!("device.{k}"), v.clone());
        }
        for (k, v) in &settings.extra {
            meta.insert(k.clone(), v.clone());
        }
        writer
            .write_metadata(&mcap::records::Metadata {
                name: METADATA_NAME.to_string(),
                metadata: meta,
            })
            .map_err(write_err)?;
        // Header and metadata reach the file at once: a run killed in its first second still leaves a
        // file that says what it is.
        writer.flush().map_err(write_err)?;
        Ok(McapRecorder {
            name,
            path,
            writer: Some(writer),
            channels: HashMap::new(),
            sequences: HashMap::new(),
            chunk_start: None,
            chunk_messages: 0,
            error: None,
            counts: BTreeMap::new(),
            buf: Vec::with_capacity(512),
            last_cpg: None,
            cpg_unchanged: 0,
            deriver: None,
            derived: Vec::new(),
        })
    }

    /// Also write what `deriver` makes of every recorded message, on its own channels of this file.
    pub fn with_deriver(mut self, deriver: Box<dyn Deriver>) -> McapRecorder {
        self.deriver = Some(deriver);
        self
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Messages written so far, per stream.
    pub fn counts(&self) -> &BTreeMap<String, u64> {
        &self.counts
    }

    /// `cpg` messages left out so far because the CPG state had not changed.
    pub fn cpg_unchanged(&self) -> u64 {
        self.cpg_unchanged
    }

    /// True when `message` on the `cpg` stream holds the same state as the last one written (its
    /// action time aside); otherwise it becomes the last one.
    fn cpg_repeats(&mut self, message: &Value) -> bool {
        let mut state = message.get("cpg").cloned().unwrap_or(Value::Null);
        if let Some(o) = state.as_object_mut() {
            o.remove("time");
        }
        if self.last_cpg.as_ref() == Some(&state) {
            return true;
        }
        self.last_cpg = Some(state);
        false
    }

    fn channel(&mut self, stream: &str) -> Result<u16, mcap::McapError> {
        if let Some(id) = self.channels.get(stream) {
            return Ok(*id);
        }
        let Some(w) = self.writer.as_mut() else {
            return Err(mcap::McapError::UnexpectedEof);
        };
        let (schema_name, schema) = schema_for(stream);
        let data = serde_json::to_vec(&schema).unwrap_or_default();
        let schema_id = w.add_schema(&schema_name, "jsonschema", &data)?;
        let id = w.add_channel(schema_id, stream, "json", &BTreeMap::new())?;
        self.channels.insert(stream.to_string(), id);
        Ok(id)
    }

    fn write(&mut self, stream: &str, time: f64, message: &Value) -> Result<(), mcap::McapError> {
        let channel_id = self.channel(stream)?;
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        let r = serde_json::to_writer(&mut buf, message)
            .map_err(|e| mcap::McapError::Io(e.into()))
            .and_then(|_| self.write_bytes(channel_id, time, &buf));
        self.buf = buf;
        r?;
        *self.counts.entry(stream.to_string()).or_insert(0) += 1;
        Ok(())
    }

    /// One encoded message on channel `channel_id` at clock time `time`, closing the open chunk first
    /// when it holds [`CHUNK_SECONDS`] of clock time or [`CHUNK_MESSAGES`] messages.
    fn write_bytes(&mut self, channel_id: u16, time: f64, data: &[u8]) -> Result<(), mcap::McapError> {
        let log_time = to_ns(time);
        if let Some(start) = self.chunk_start {
            if log_time.saturating_sub(start) >= to_ns(CHUNK_SECONDS) || self.chunk_messages >= CHUNK_MESSAGES
            {
                if let Some(w) = self.writer.as_mut() {
                    // Closes the chunk and flushes the buffered file: from here on it survives a crash.
                    w.flush()?;
                }
                self.chunk_start = None;
                self.chunk_messages = 0;
            }
        }
        let seq = self.sequences.entry(channel_id).or_insert(0);
        *seq = seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: *seq,
            log_time,
            publish_time: log_time,
        };
        let Some(w) = self.writer.as_mut() else {
            return Err(mcap::McapError::UnexpectedEof);
        };
        w.write_to_known_channel(&header, data)?;
        self.chunk_start.get_or_insert(log_time);
        self.chunk_messages += 1;
        Ok(())
    }

    /// The MCAP channel of a derived topic, registered with its schema the first time.
    fn derived_channel(&mut self, c: &DerivedChannel) -> Result<u16, mcap::McapError> {
        if let Some(id) = self.channels.get(&c.topic) {
            return Ok(*id);
        }
        let Some(w) = self.writer.as_mut() else {
            return Err(mcap::McapError::UnexpectedEof);
        };
        let schema_id = w.add_schema(&c.schema_name, &c.schema_encoding, &c.schema_data)?;
        let id = w.add_channel(schema_id, &c.topic, &c.message_encoding, &BTreeMap::new())?;
        self.channels.insert(c.topic.clone(), id);
        Ok(id)
    }

    /// What the deriver makes of one recorded message, written on its own channels.
    fn write_derived(&mut self, stream: &str, time: f64, message: &Value) -> Result<(), mcap::McapError> {
        let Some(d) = self.deriver.as_mut() else {
            return Ok(());
        };
        let mut out = std::mem::take(&mut self.derived);
        out.clear();
        d.derive(stream, time, message, &mut out);
        let mut r = Ok(());
        for m in &out {
            r = self
                .derived_channel(&m.channel)
                .and_then(|id| self.write_bytes(id, m.time, &m.data));
            if r.is_err() {
                break;
            }
            match self.counts.get_mut(&m.channel.topic) {
                Some(n) => *n += 1,
                None => {
                    self.counts.insert(m.channel.topic.clone(), 1);
                }
            }
        }
        out.clear();
        self.derived = out;
        r
    }
}

/// A channel another layer derives from the recorded streams (Foxglove's well-known schemas, written by
/// the front end's `viz` crate): its topic and schema as MCAP's records want them. The engine knows no
/// Foxglove type; it writes the bytes in the same file, chunks and crash-safety as its own streams.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DerivedChannel {
    /// Never a stream name: derived topics start with `/`.
    pub topic: String,
    pub schema_name: String,
    /// `protobuf`, `jsonschema` ...
    pub schema_encoding: String,
    pub schema_data: Vec<u8>,
    pub message_encoding: String,
}

/// One encoded message on a derived channel, at clock time `time` (seconds).
#[derive(Debug, Clone)]
pub struct DerivedMessage {
    pub channel: std::sync::Arc<DerivedChannel>,
    pub time: f64,
    pub data: Vec<u8>,
}

/// Makes derived messages from the recorded ones, on the recorder's (the engine's) thread: it must be
/// cheap per message. Called once per message written, in recording order, after the message itself.
pub trait Deriver: Send {
    fn derive(&mut self, stream: &str, time: f64, message: &Value, out: &mut Vec<DerivedMessage>);
}

impl Recorder for McapRecorder {
    fn record(&mut self, stream: &str, time: f64, message: &Value) {
        if self.error.is_some() || self.writer.is_none() {
            return;
        }
        if stream == "cpg" && self.cpg_repeats(message) {
            self.cpg_unchanged += 1;
            return;
        }
        let mut r = self.write(stream, time, message);
        if r.is_ok() {
            if let Some(log) = log_message(time, message) {
                r = self.write("log", time, &log);
            }
        }
        if r.is_ok() {
            r = self.write_derived(stream, time, message);
        }
        if let Err(e) = r {
            tracing::error!(session = %self.name, error = %e, "recording stopped");
            self.error = Some(e.to_string());
        }
    }

    fn finish(&mut self) -> Result<(), String> {
        if let Some(mut w) = self.writer.take() {
            let r = w.finish().map(|_| ());
            // into_inner hands back the BufWriter; dropping it flushes, but flush explicitly to see errors.
            let mut inner = w.into_inner();
            r.map_err(|e| format!("{}: {e}", self.path.display()))?;
            std::io::Write::flush(&mut inner).map_err(|e| format!("{}: {e}", self.path.display()))?;
            inner
                .get_ref()
                .sync_all()
                .map_err(|e| format!("{}: {e}", self.path.display()))?;
        }
        match &self.error {
            Some(e) => Err(format!("{}: recording stopped early: {e}", self.path.display())),
            None => Ok(()),
        }
    }

    fn name(&self) -> String {
        self.name.clone()
    }
}

impl Drop for McapRecorder {
    fn drop(&mut self) {
        // An engine dropped without shutdown still leaves a finished file.
        if self.writer.is_some() {
            let _ = self.finish();
        }
    }
}
