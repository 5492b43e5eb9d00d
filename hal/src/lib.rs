//! softgrasp's hardware seams, shared by the engine, the simulator, the drivers and the front ends: the
//! injected clock, poses and joint angles with their units, one small trait per device (arm, camera,
//! tactile board, pump), the e-stop latch, and the scene control only a simulator offers.
//!
//! Nothing here knows the robot's kinematics or any device's protocol. SI units throughout (metres,
//! radians, seconds); the camera frame is OpenCV's (x right, y down, z forward), the torso frame NAO's
//! (x forward, y left, z up).

pub mod clock;
pub mod devices;
pub mod estop;
pub mod joints;
pub mod pose;
pub mod scene;

pub use clock::{Clock, ScaledClock, SimClock, WallClock};
pub use devices::{Arm, ArmState, DeviceError, Gripper, Tactile, TargetCamera};
pub use estop::EStop;
pub use joints::{Joint, JointAngles, JointSpec, RIGHT_ARM};
pub use pose::Pose;
pub use scene::{SceneControl, SimFault};
