//! The device seams: one small trait per device, each with a simulated implementation in softgrasp-sim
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

/// Boxed arms compose too (the safety decorators wrap any arm, boxed or not).
impl Arm for Box<dyn Arm> {
    fn read(&mut self) -> Result<ArmState, DeviceError> {
        (**self).read()
    }
    fn command(&mut self, target: &JointAngles) -> Result<(), DeviceError> {
        (**self).command(target)
    }
    fn set_stiffness(&mut self, stiffness: f64) -> Result<(), DeviceError> {
        (**self).set_stiffness(stiffness)
    }
    fn control_period(&self) -> f64 {
        (**self).control_period()
    }
    fn describe(&self) -> String {
        (**self).describe()
    }
    fn link(&self) -> LinkState {
        (**self).link()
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

/// What [`TargetCamera::observe_since`] found.
#[derive(Debug, Clone, PartialEq)]
pub enum Sighting {
    /// An observation of an image taken late enough.
    Seen(CameraObservation),
    /// No such image yet; `newest` is when the newest image the camera has was taken, if it has one.
    NotYet { newest: Option<f64> },
}

/// How a camera is doing, for the header and the session: whether its link is up, and for a live
/// source (a device or a stream, which keeps producing frames whether or not anybody reads) its measured
/// frame rate, the frames it lost and the age of the frame last used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraStatus {
    pub link: LinkState,
    /// A source that keeps producing frames (device, stream); false for one that answers each request
    /// (the simulator, a video file, an image sequence).
    pub live: bool,
    /// Frames per second measured from their arrivals (live sources).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fps: Option<f64>,
    /// Frames grabbed since the camera opened.
    pub frames: u64,
    /// Frames the source sent that never arrived, from gaps in the arrivals (live sources).
    pub dropped: u64,
    /// Times the link was lost and opened again.
    pub reconnects: u64,
    /// Age of the last frame a consumer used, at the moment it was used (clock seconds).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub age_in_use: Option<f64>,
    /// Why the link is down, while it is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl Default for CameraStatus {
    /// A camera that answers on request and is there.
    fn default() -> CameraStatus {
        CameraStatus {
            link: LinkState::Connected,
            live: false,
            fps: None,
            frames: 0,
            dropped: 0,
            reconnects: 0,
            age_in_use: None,
            error: None,
        }
    }
}

/// A camera that reports cube poses in its own frame.
pub trait TargetCamera: Send {
    /// The newest observation the camera has, whatever its age (for display).
    fn observe(&mut self) -> Result<CameraObservation, DeviceError>;
    /// An observation of an image taken at or after `not_before` (clock seconds), or
    /// [`Sighting::NotYet`] while the camera has none: the caller asks again in a later control period, and gives up after a
    /// bounded wait (the engine's `JobCtx::look`). A live camera answers from the newest frame its
    /// capture thread holds, without detecting anything in older ones. The default suits a camera that
    /// takes its image when asked.
    fn observe_since(&mut self, not_before: f64) -> Result<Sighting, DeviceError> {
        let o = self.observe()?;
        Ok(if o.time >= not_before {
            Sighting::Seen(o)
        } else {
            Sighting::NotYet { newest: Some(o.time) }
        })
    }
    /// Link, frame rate, dropped frames and the age of the frame in use.
    fn status(&self) -> CameraStatus {
        CameraStatus::default()
    }
    /// Whether this camera watches the arm the engine moves. False for [`NoCamera`]: a real arm must never
    /// be paired with the simulator's camera, which watches a simulated arm that nothing moves.
    fn watches_arm(&self) -> bool {
        true
    }
    fn describe(&self) -> String;
}

/// The camera slot of a real arm given no camera: every observation is refused with the reason, and the
/// jobs that need the hand cube (IK babbling, reach, grasp) are refused before they start.
pub struct NoCamera {
    /// Why there is none and what to name instead, e.g. "--robot nao://...: name its camera with
    /// --camera SOURCE --intrinsics FILE".
    pub reason: String,
}

impl TargetCamera for NoCamera {
    fn observe(&mut self) -> Result<CameraObservation, DeviceError> {
        Err(DeviceError::Refused {
            device: "camera".into(),
            reason: self.reason.clone(),
        })
    }
    fn status(&self) -> CameraStatus {
        CameraStatus {
            link: LinkState::Lost,
            error: Some(self.reason.clone()),
            ..CameraStatus::default()
        }
    }
    fn watches_arm(&self) -> bool {
        false
    }
    fn describe(&self) -> String {
        "none".into()
    }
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
    /// False for [`NoTactile`], the slot of a real arm given no tactile board.
    fn present(&self) -> bool {
        true
    }
}

/// The tactile slot of a real arm given no board (`--tactile PATH`): the simulator's sensors would feel a
/// simulated hand that nothing moves. Reads are refused with the reason; the grasp is refused before it
/// starts.
pub struct NoTactile {
    pub reason: String,
}

impl Tactile for NoTactile {
    fn read(&mut self) -> Result<TactileFrame, DeviceError> {
        Err(DeviceError::Refused {
            device: "tactile".into(),
            reason: self.reason.clone(),
        })
    }
    fn describe(&self) -> String {
        "none".into()
    }
    fn present(&self) -> bool {
        false
    }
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
    /// False for [`NoGripper`].
    fn present(&self) -> bool {
        true
    }
}

/// The pump slot of a real arm given no tactile board (which drives the pump).
pub struct NoGripper {
    pub reason: String,
}

impl Gripper for NoGripper {
    fn command(&mut self, _cmd: GripperCommand) -> Result<(), DeviceError> {
        Err(DeviceError::Refused {
            device: "gripper".into(),
            reason: self.reason.clone(),
        })
    }
    fn state(&mut self) -> Result<GripperState, DeviceError> {
        Err(DeviceError::Refused {
            device: "gripper".into(),
            reason: self.reason.clone(),
        })
    }
    fn describe(&self) -> String {
        "none".into()
    }
    fn present(&self) -> bool {
        false
    }
}

/// The devices an engine drives. The arm is always wrapped in the safety decorators before it lands here.
pub struct Devices {
    pub arm: Box<dyn Arm>,
    pub camera: Box<dyn TargetCamera>,
    pub tactile: Box<dyn Tactile>,
    pub gripper: Box<dyn Gripper>,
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
