//! The softgrasp engine: the whole method of the paper (MLMP-CPG, modulation and inverse-model networks,
//! tactile servoing, the grasp task) and session recording, with no terminal and no device I/O. Front
//! ends (the TUI and the headless runner) speak to it only through [`Command`]s and read back [`Event`]s
//! and [`EngineState`] snapshots.
//!
//! Rule of the house: this crate never depends on ratatui, crossterm, opencv or serialport, nor on the
//! simulator or the arm's kinematics: it learns the arm from the camera and the encoders, through the
//! device traits of softgrasp-hal.

pub mod command;
pub mod dataset;
pub mod engine;
pub mod error;
pub mod event;
pub mod job;
pub mod jobs;
pub mod learned;
pub mod motion;
pub mod reach;
pub mod servo;
pub mod session;
pub mod stats;
pub mod summary;
pub mod tactile;

#[cfg(test)]
mod test_cameras;
#[cfg(test)]
mod test_support;

// The seams this crate speaks in, under their old paths.
pub use softgrasp_cpg as cpg;
pub use softgrasp_hal::{clock, devices, joints, pose};
pub use softgrasp_mlp as mlp;
pub use softgrasp_safety as safety;

pub use clock::{Clock, ScaledClock, SimClock, WallClock};
pub use command::{Command, CommandParseError};
pub use devices::{Arm, ArmState, DeviceError, Gripper, Tactile, TargetCamera};
pub use engine::{Engine, EngineState};
pub use error::EngineError;
pub use event::Event;
pub use joints::{Joint, JointAngles, JointSpec, RIGHT_ARM};
pub use pose::Pose;
