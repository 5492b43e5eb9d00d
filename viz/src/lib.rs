//! Foxglove views of a run (issue #21): the engine's recorded streams as Foxglove's well-known schemas
//! (foxglove.FrameTransforms, SceneUpdate, CompressedImage, ImageAnnotations, CameraCalibration),
//! written into the session beside the streams replay reads ([`store::FoxgloveStore`]) and served live
//! over Foxglove's WebSocket protocol ([`live::LiveServer`]).
//!
//! This crate is display only. It draws the arm from the measured joint angles with NAO's published
//! link lengths ([`softgrasp_body`]) and places the camera in the torso frame with a least-squares fit;
//! nothing that controls the arm reads either (the engine does not depend on this crate or on `body`,
//! `tests/crate_graph.rs` holds it).

pub mod convert;
pub mod frames;
pub mod image;
pub mod live;
pub mod scene;
pub mod store;

pub use convert::{Converter, VizConfig};
pub use image::CameraIntrinsics;
pub use live::{LiveOptions, LiveServer};
pub use store::FoxgloveStore;

#[derive(Debug, thiserror::Error)]
pub enum VizError {
    #[error("{stream} message: {reason}")]
    BadMessage { stream: String, reason: String },
    #[error("--foxglove {addr}: {reason}")]
    Server { addr: String, reason: String },
}
