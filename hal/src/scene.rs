//! What only a simulator offers: placing cubes, poking the gripper, and breaking its own devices on
//! purpose so that the engine's reaction to a failing device can be tested. The engine reaches the
//! simulator only through this trait and the device traits.

use crate::pose::Pose;
use serde::{Deserialize, Serialize};

/// A fault the simulator injects into its own devices, so that the engine's reaction to a failing device
/// can be tested (and shown) on the simulator: `fault camera freeze`, `fault arm lose` ...
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SimFault {
    /// The camera keeps answering with the last image it took (a hung capture driver, a frozen stream).
    CameraFreeze,
    /// The camera takes new images again.
    CameraThaw,
    /// The camera's link is gone (a stream that died, a webcam unplugged): every observation fails as a
    /// disconnected device.
    CameraLose,
    /// The camera's link is back.
    CameraRestore,
    /// The arm's link is gone: every read and command fails as a disconnected device.
    ArmLose,
    /// The arm answers again (where it stood when the link went).
    ArmRestore,
    /// The tactile board sends garbage: frames with the wrong channel count, non-finite readings, or
    /// readings past the 10-bit scale, in turn (what a board with a broken ADC or a bad firmware
    /// build hands over after its frames passed the CRC).
    TactileGarbage,
    /// The tactile board sends good frames again.
    TactileClear,
}

impl SimFault {
    /// Every fault with the words that name it in a `fault ...` command line.
    pub const ALL: [(SimFault, &'static str); 8] = [
        (SimFault::CameraFreeze, "camera freeze"),
        (SimFault::CameraThaw, "camera thaw"),
        (SimFault::CameraLose, "camera lose"),
        (SimFault::CameraRestore, "camera restore"),
        (SimFault::ArmLose, "arm lose"),
        (SimFault::ArmRestore, "arm restore"),
        (SimFault::TactileGarbage, "tactile garbage"),
        (SimFault::TactileClear, "tactile clear"),
    ];

    pub fn text(self) -> &'static str {
        // Every variant is in ALL (the round-trip test parses each line back).
        Self::ALL.iter().find(|(f, _)| *f == self).map_or("", |(_, t)| t)
    }
}

/// Scene control that only a simulator offers (placing cubes, poking the gripper).
pub trait SceneControl: Send {
    fn place_cube(&mut self, id: u32, pose: Pose) -> Result<(), String>;
    fn remove_cube(&mut self, id: u32) -> Result<(), String>;
    fn poke(&mut self, position_in_hand: [f64; 3]) -> Result<(), String>;
    fn unpoke(&mut self) -> Result<(), String>;
    /// Inject a device fault, or end one (`fault camera freeze` ...), at clock time `at`.
    fn fault(&mut self, fault: SimFault, at: f64) -> Result<(), String>;
}
