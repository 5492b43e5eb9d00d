//! The softgrasp engine: the whole method of the paper (MLMP-CPG, modulation and inverse-model networks,
//! tactile servoing, the grasp task), the embedded simulator and session recording, with no terminal and
//! no device I/O. Front ends (the TUI and the headless runner) speak to it only through [`Command`]s and
//! read back [`Event`]s and [`EngineState`] snapshots.
//!
//! Rule of the house: this crate never depends on ratatui, crossterm, opencv or serialport.

pub mod babble;
pub mod clock;
pub mod collision;
pub mod command;
pub mod cpg;
pub mod dataset;
pub mod devices;
pub mod engine;
pub mod eval;
pub mod eval_grasp;
pub mod event;
pub mod joints;
pub mod learned;
pub mod mlp;
pub mod pose;
pub mod reach;
pub mod safety;
pub mod servo;
pub mod session;
pub mod sim;
pub mod tactile;
pub mod task;

pub use clock::{Clock, ScaledClock, SimClock, WallClock};
pub use command::{Command, CommandParseError};
pub use devices::{Arm, ArmState, DeviceError, Gripper, Tactile, TargetCamera};
pub use engine::{Engine, EngineError, EngineState};
pub use event::Event;
pub use joints::{Joint, JointAngles, JointSpec, RIGHT_ARM};
pub use pose::Pose;
