//! Sessions: every run can be recorded to `sessions/<name>/session.mcap` (one JSON-schema channel per
//! stream, zstd chunks closed at least once a second of clock time so a crash loses at most the last
//! one), read back with a recovery path for truncated or damaged files, summarised, and replayed through
//! the engine's device traits.
//!
//! - [`record`]: the [`record::McapRecorder`] behind [`Recorder`].
//! - [`tap`]: decorators around the devices that record every read and command, so a replay can serve
//!   exactly what the devices answered.
//! - [`reader`]: opening a recording (summary and chunk indexes; a linear scan when the file is not
//!   finished), seeking, iterating.
//! - [`replay`]: replayed devices, a settable clock and the [`replay::ReplaySource`] a front end drives
//!   (play at a speed, pause, step, seek), plus re-running the recorded commands through an engine.
//! - [`inspect`]: what `softgrasp sessions list/inspect` print.

/// Length checks in front of the mcap crate's record parser (hostile length fields, docs/FUZZING.md).
mod bounded;
pub mod inspect;
pub mod reader;
pub mod record;
pub mod replay;
pub mod schemas;
pub mod tap;

use std::path::{Path, PathBuf};

/// The recording inside a session folder.
pub const SESSION_FILE: &str = "session.mcap";

/// Name of the MCAP metadata record the recorder writes first.
pub const METADATA_NAME: &str = "softgrasp";

/// How long (clock time) a chunk may stay open before it is closed and flushed to the file.
pub const CHUNK_SECONDS: f64 = 1.0;

#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error("{path}: {reason}")]
    Io { path: String, reason: String },
    #[error("{path}: not an MCAP file ({reason})")]
    NotMcap { path: String, reason: String },
    #[error("{path}: {reason}")]
    Corrupt { path: String, reason: String },
    #[error("session {name:?}: {reason}")]
    Invalid { name: String, reason: String },
    #[error("{path}: writing the recording failed: {reason}")]
    Write { path: String, reason: String },
}

impl SessionError {
    pub(crate) fn io(path: &Path, e: impl std::fmt::Display) -> SessionError {
        SessionError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        }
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

/// Makes the recorder of `record NAME`: the engine starts every recording through this, so a front end
/// (or a test) decides where and how sessions are written. [`McapStore`] unless told otherwise.
pub trait SessionStore: Send {
    /// A recorder writing the session folder `dir`, whose metadata names `devices` and the `clock`.
    fn create(
        &self,
        dir: &Path,
        settings: &SessionSettings,
        devices: &[(String, String)],
        clock: &str,
    ) -> Result<Box<dyn Recorder>, SessionError>;
}

/// Sessions as MCAP files ([`record::McapRecorder`]).
#[derive(Debug, Clone, Copy, Default)]
pub struct McapStore;

impl SessionStore for McapStore {
    fn create(
        &self,
        dir: &Path,
        settings: &SessionSettings,
        devices: &[(String, String)],
        clock: &str,
    ) -> Result<Box<dyn Recorder>, SessionError> {
        Ok(Box::new(record::McapRecorder::create(
            dir, settings, devices, clock,
        )?))
    }
}

/// What the engine needs to start a recording on `record NAME`: where sessions live and what to write
/// in the file's metadata record.
#[derive(Debug, Clone)]
pub struct SessionSettings {
    /// The sessions folder (default `./sessions`).
    pub root: PathBuf,
    /// Seed of the simulator, when the run is simulated.
    pub seed: Option<u64>,
    /// Extra metadata (command line, config files ...), written as they are.
    pub extra: Vec<(String, String)>,
}

impl Default for SessionSettings {
    fn default() -> Self {
        SessionSettings {
            root: PathBuf::from("sessions"),
            seed: None,
            extra: Vec::new(),
        }
    }
}

/// The folder and file of session `name` under `root`. `name` may also be a path to a session folder
/// or to an `.mcap` file, so `softgrasp replay sessions/grasp` and `replay grasp` both work.
pub fn resolve(root: &Path, name: &str) -> PathBuf {
    let p = Path::new(name);
    if p.extension().is_some_and(|e| e == "mcap") && p.is_file() {
        return p.to_path_buf();
    }
    if p.join(SESSION_FILE).is_file() {
        return p.join(SESSION_FILE);
    }
    root.join(name).join(SESSION_FILE)
}

/// Seconds of clock time to MCAP log time (nanoseconds). Negative and non-finite times clamp to 0.
pub fn to_ns(seconds: f64) -> u64 {
    if seconds.is_finite() && seconds > 0.0 {
        (seconds * 1e9).round() as u64
    } else {
        0
    }
}

pub fn to_seconds(ns: u64) -> f64 {
    ns as f64 / 1e9
}

#[cfg(test)]
mod tests;
