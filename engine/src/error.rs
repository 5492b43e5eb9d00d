//! The engine's errors.

use crate::devices::DeviceError;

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
    JobFailed {
        job: String,
        reason: String,
        /// What kind of failure, for readers that decide on it (never the reason's words).
        kind: crate::summary::FailureKind,
    },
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
