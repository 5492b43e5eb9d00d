//! The crate's typed errors. Every variant names what was wrong and where (file, field, source).

use softgrasp_hal::DeviceError;

#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// A cube description file (TOML) that cannot be used.
    #[error("cube file {path}: {reason}")]
    CubeFile { path: String, reason: String },
    /// A camera calibration file (OpenCV FileStorage YAML/XML) that cannot be used.
    #[error("calibration file {path}: {reason}")]
    Intrinsics { path: String, reason: String },
    /// An image that cannot be read or has the wrong shape.
    #[error("image {path}: {reason}")]
    Image { path: String, reason: String },
    /// A capture source that cannot be opened or stopped delivering.
    #[error("camera {source_name}: {reason}")]
    Source { source_name: String, reason: String },
    /// Bad arguments to a computation (board geometry, image size, ...).
    #[error("{what}: {reason}")]
    Invalid { what: String, reason: String },
    /// A ChArUco calibration that did not come out.
    #[error("calibration: {0}")]
    Calibration(String),
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// An OpenCV call failed; `context` says which step.
    #[error("OpenCV, {context}: {source}")]
    OpenCv {
        context: String,
        #[source]
        source: opencv::Error,
    },
    #[error(transparent)]
    Device(#[from] DeviceError),
}

pub type Result<T, E = CameraError> = std::result::Result<T, E>;

/// Attach a step name to an OpenCV error.
pub(crate) trait CvContext<T> {
    fn cv(self, context: &str) -> Result<T>;
}

impl<T> CvContext<T> for std::result::Result<T, opencv::Error> {
    fn cv(self, context: &str) -> Result<T> {
        self.map_err(|source| CameraError::OpenCv {
            context: context.to_string(),
            source,
        })
    }
}
