//! Camera capture and ArUco cube pose with OpenCV: capture through videoio, intrinsics in OpenCV's
//! FileStorage format, ChArUco calibration, cube description files, marker and cube pose detection, a
//! [`softgrasp_hal::TargetCamera`] on top, a renderer of synthetic cube images so the whole pipeline runs
//! on real detection in tests, and a live MJPEG server ([`stream`]) for a rendered scene.

pub mod arrival;
pub mod calibrate;
pub mod camera;
pub mod capture;
pub mod cube;
pub mod detect;
pub mod dictionary;
pub mod error;
pub mod heap;
pub mod intrinsics;
pub mod native_log;
pub mod refine;
pub mod render;
pub mod sensor;
pub mod sheets;
pub mod stream;

pub use camera::{CubeCamera, RenderedCamera};
pub use capture::{Capture, CaptureConfig, Captured, Source};
pub use cube::{CubeSet, CubeSpec, Side};
pub use detect::{CubePose, DetectedMarker, Detection, Detector, MarkerPose};
pub use dictionary::ArucoDict;
pub use error::{CameraError, Result};
pub use intrinsics::Intrinsics;
pub use render::{render_cubes, RenderOptions, Renderer};
