//! The device seams: one small trait per device, each with a simulated implementation in [`crate::sim`]
//! and a real one in the driver crates. A recording replays through the same traits.

use crate::joints::JointAngles;
use crate::pose::Pose;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Number of capacitive channels on the soft gripper (3 per finger, 4 fingers; MPR121 electrodes 0..11).
pub const TACTILE_CHANNELS: usize = 12;

/// Cube id of the cube fixed to the hand (the one babbling observes). Target cubes use other ids.
pub const HAND_CUBE_ID: u32 = 0;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DeviceError {
    #[error("{device}: not connected: {reason}")]
    Disconnected { device: String, reason: String },
    #[error("{device}: no answer within {after_ms} ms")]
    Timeout { device: String, after_ms: u64 },
    #[error("{device}: command refused: {reason}")]
    Refused { device: String, reason: String },
    #[error("{device}: bad data: {reason}")]
    BadData { device: String, reason: String },
    #[error("{device}: e-stop is latched; reset it before moving")]
    EStopLatched { device: String },
    #[error("{device}: {reason}")]
    Failed { device: String, reason: String },
}

impl DeviceError {
    /// True when the device is gone (motion must stop first, report second).
    pub fn is_link_loss(&self) -> bool {
        matches!(
            self,
            DeviceError::Disconnected { .. } | DeviceError::Timeout { .. }
        )
    }
}

/// Link state shown in the TUI header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkState {
    Connecting,
    Connected,
    Lost,
    Reconnecting,
}

/// One reading of the arm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ArmState {
    /// Clock time of the reading, seconds.
    pub time: f64,
    /// Encoder readings, radians.
    pub measured: JointAngles,
    /// Last command the arm accepted, radians.
    pub commanded: JointAngles,
    /// Stiffness 0..1 (NAO's torque limit; 0 = limp).
    pub stiffness: f64,
}

/// NAO's right arm (or anything that moves like it). Position targets are streamed once per
/// [`Arm::control_period`]; the arm tracks them within its own speed and servo limits.
pub trait Arm: Send {
    /// Read encoders, last command and stiffness.
    fn read(&mut self) -> Result<ArmState, DeviceError>;
    /// Send one position target for all five joints (radians, chain order).
    fn command(&mut self, target: &JointAngles) -> Result<(), DeviceError>;
    /// Set the stiffness of the arm's joints, 0..1. Real drivers ramp it; they never jump.
    fn set_stiffness(&mut self, stiffness: f64) -> Result<(), DeviceError>;
    /// Period at which targets should be streamed, seconds (sim 10 ms; NAO 20 ms before NAOqi 2.8).
    fn control_period(&self) -> f64;
    /// Where the arm is: `simulator`, `nao://host:9559`, `replay:...`.
    fn describe(&self) -> String;
    /// Link state, for the header.
    fn link(&self) -> LinkState {
        LinkState::Connected
    }
}

/// One cube seen by the camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CubeDetection {
    pub id: u32,
    /// Pose of the cube's frame in the camera frame (OpenCV: x right, y down, z forward).
    pub pose: Pose,
    /// RMS reprojection error of the corners used, pixels (0 for the simulator's ideal detector).
    pub reprojection_px: f64,
    /// Where the cube's markers lie in the image it was found in: the box around their corners, pixels
    /// `[x_min, y_min, x_max, y_max]`. None for a detector that sees no pixels (the simulator's ideal
    /// camera). Only for display: the TUI outlines the cube on the camera frame with it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_box: Option<[f64; 4]>,
    /// When the pose is ambiguous (one face seen, and the mirror solution of the planar pose problem fits
    /// the image almost as well): that other pose. Its orientation is typically tens of degrees from
    /// `pose`, and which of the two is right can flip from one frame to the next, so a consumer that
    /// knows roughly where the cube should be picks with [`CubeDetection::pose_nearest`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alternative: Option<Pose>,
}

impl CubeDetection {
    /// `pose`, or its ambiguous [`alternative`](Self::alternative) when that one's orientation is nearer
    /// `expected`'s (e.g. the goal the arm was just sent to: a reach misses by a few degrees, the mirror
    /// solution by tens).
    pub fn pose_nearest(&self, expected: &Pose) -> Pose {
        match self.alternative.filter(|a| a.is_finite()) {
            Some(a) if a.angle_to(expected) < self.pose.angle_to(expected) => a,
            _ => self.pose,
        }
    }
}

/// An RGB8 image, row-major, 3 bytes a pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    pub rgb: Arc<Vec<u8>>,
}

/// What the camera saw at one moment.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraObservation {
    /// Clock time at which the image was taken, seconds: a pose carries its age through this.
    pub time: f64,
    pub cubes: Vec<CubeDetection>,
    pub frame: Option<Frame>,
}

impl CameraObservation {
    pub fn cube(&self, id: u32) -> Option<&CubeDetection> {
        self.cubes.iter().find(|c| c.id == id)
    }
}

/// A camera that reports cube poses in its own frame.
pub trait TargetCamera: Send {
    fn observe(&mut self) -> Result<CameraObservation, DeviceError>;
    fn describe(&self) -> String;
}

/// One frame of the tactile board: MPR121 filtered data and baselines, in counts (10-bit). A touch lowers
/// the filtered count below the baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TactileFrame {
    pub time: f64,
    /// Sequence number from the board (gaps mean dropped frames).
    pub seq: u64,
    pub filtered: Vec<f64>,
    /// The board's own baseline per channel, when it reports one.
    pub baseline: Option<Vec<f64>>,
}

pub trait Tactile: Send {
    fn read(&mut self) -> Result<TactileFrame, DeviceError>;
    fn describe(&self) -> String;
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GripperCommand {
    Inflate,
    Deflate,
    Hold,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PumpState {
    Idle,
    Inflating,
    Deflating,
    Holding,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GripperState {
    pub time: f64,
    pub pump: PumpState,
    /// 0 = deflated (open), 1 = fully inflated (closed), as far as the device knows.
    pub inflation: f64,
}

/// The soft gripper's pump.
pub trait Gripper: Send {
    fn command(&mut self, cmd: GripperCommand) -> Result<(), DeviceError>;
    fn state(&mut self) -> Result<GripperState, DeviceError>;
    fn describe(&self) -> String;
}

/// The devices an engine drives. The arm is always wrapped in the safety decorators before it lands here.
pub struct Devices {
    pub arm: Box<dyn Arm>,
    pub camera: Box<dyn TargetCamera>,
    pub tactile: Box<dyn Tactile>,
    pub gripper: Box<dyn Gripper>,
}

/// Cameras for tests of how the engine copes with a detector's faults.
#[cfg(test)]
pub(crate) mod test_cameras {
    use super::*;
    use std::sync::Mutex;

    /// A camera (the simulator's, in the tests) whose hand cube, on every `every`-th frame after the
    /// first `after`, is reported on the wrong branch of an ambiguous single-face fit, the way the OpenCV
    /// detector can: the pose it reports is turned 0.7 rad away and the true one is the alternative.
    /// `marked` logs each (reported, true) pair.
    pub struct WrongBranchHand {
        inner: Box<dyn TargetCamera>,
        after: usize,
        every: usize,
        frames: usize,
        pub marked: Arc<Mutex<Vec<(Pose, Pose)>>>,
    }

    impl WrongBranchHand {
        pub fn new(inner: Box<dyn TargetCamera>, after: usize, every: usize) -> WrongBranchHand {
            WrongBranchHand {
                inner,
                after,
                every: every.max(1),
                frames: 0,
                marked: Arc::default(),
            }
        }
    }

    impl TargetCamera for WrongBranchHand {
        fn observe(&mut self) -> Result<CameraObservation, DeviceError> {
            let mut obs = self.inner.observe()?;
            self.frames += 1;
            if self.frames > self.after && self.frames % self.every == 0 {
                for c in obs.cubes.iter_mut().filter(|c| c.id == HAND_CUBE_ID) {
                    let truth = c.pose;
                    c.pose.rotvec[0] += 0.7;
                    c.alternative = Some(truth);
                    self.marked.lock().unwrap().push((c.pose, truth));
                }
            }
            Ok(obs)
        }
        fn describe(&self) -> String {
            "test camera: the hand cube on the wrong ambiguous branch".into()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_ambiguous_detection_gives_the_pose_nearer_the_expected_one() {
        let seen = Pose::new([0.0, 0.0, 0.7], [0.0, 0.0, 0.0]);
        let mirror = Pose::new([0.0, 0.0, 0.7], [0.7, 0.0, 0.0]);
        let mut c = CubeDetection {
            id: HAND_CUBE_ID,
            pose: seen,
            reprojection_px: 0.4,
            image_box: None,
            alternative: Some(mirror),
        };
        assert_eq!(
            c.pose_nearest(&Pose::new([0.0, 0.0, 0.7], [0.6, 0.05, 0.0])),
            mirror
        );
        assert_eq!(c.pose_nearest(&Pose::new([0.0, 0.0, 0.7], [0.1, 0.0, 0.0])), seen);
        // No alternative, or a broken one: the pose as detected.
        c.alternative = Some(Pose::new([f64::NAN; 3], [0.7, 0.0, 0.0]));
        assert_eq!(c.pose_nearest(&mirror), seen);
        c.alternative = None;
        assert_eq!(c.pose_nearest(&mirror), seen);
        // Old recordings have no `alternative` key.
        let old: CubeDetection = serde_json::from_str(
            r#"{"id":0,"pose":{"position":[0,0,0.7],"rotvec":[0,0,0]},"reprojection_px":0.4}"#,
        )
        .expect("old detection");
        assert_eq!(old.alternative, None);
    }
}
