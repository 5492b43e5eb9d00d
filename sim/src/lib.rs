//! The embedded NAO simulator: the default whenever no device is named.
//!
//! One [`World`] (arm servos, pump, cubes, the poking fingertip) sits behind a mutex; the simulated
//! devices of [`SimParts`] all share it, and it advances lazily to the injected clock's `now()` in fixed
//! steps whenever any of them is touched. Same seed, same clock, same calls: the same run, bit for bit.
//!
//! - Arm: forward kinematics from the published geometry ([`kinematics`]), joint limits as hard stops,
//!   per-joint speed limits (NAO's published max speeds), a first-order servo lag, seeded encoder noise,
//!   stiffness scaling the servo's speed (0 = the arm stays put).
//! - Camera: 80 cm in front of the robot, 40 cm above the ground, looking back at it; reports the hand
//!   cube (id 0) and the target cubes (ids >= 1) in its OpenCV frame with seeded noise; a cube out of the
//!   image, too close, or showing no marked face gives no pose.
//! - Tactile: 12 MPR121-like channels, 3 on each of 4 fingers ([`world::FINGER_DIRECTIONS`]); a
//!   conductive object near a sensor lowers its count by `touch_amplitude · exp(-distance / falloff)`.
//! - Pump: inflates and deflates over configured times; a cube whose centre lies within the grasp radius
//!   of the gripper centre when inflation reaches 1 is grasped and moves with the hand until deflating
//!   releases it.
//!
//! [`SimHandle`] is the ground truth, for evaluation and test setup only: never hand it to a learner.

pub mod config;
pub use softgrasp_body::kinematics;
pub mod world;

pub use config::{
    ArmConfig, CameraConfig, CubePlacement, GripperConfig, HandConfig, ImageModel, SceneConfig, SimConfig,
    SimConfigError, TactileConfig,
};
pub use world::World;

use nalgebra::{Isometry3, Point3};
use softgrasp_body::kinematics::ArmPoses;
use softgrasp_hal::clock::Clock;
use softgrasp_hal::devices::{
    Arm, ArmState, CameraObservation, CameraStatus, DeviceError, Gripper, GripperCommand, GripperState,
    LinkState, Tactile, TactileFrame, TargetCamera, HAND_CUBE_ID, TACTILE_CHANNELS,
};
use softgrasp_hal::joints::JointAngles;
use softgrasp_hal::pose::Pose;
use softgrasp_hal::scene::SceneControl;
use softgrasp_hal::scene::SimFault;
use std::sync::{Arc, Mutex, MutexGuard};

/// The simulator: owns the shared world, hands out devices and the ground-truth handle.
pub struct Simulator {
    world: Arc<Mutex<World>>,
}

/// The simulated devices, all on one world.
pub struct SimParts {
    pub arm: Box<dyn Arm>,
    pub camera: Box<dyn TargetCamera>,
    pub tactile: Box<dyn Tactile>,
    pub gripper: Box<dyn Gripper>,
    pub scene: Box<dyn SceneControl>,
}

/// Ground truth of the simulated world, for evaluation and test setup ONLY: it knows where the camera
/// is and where the hand really is, which no learner may.
#[derive(Clone)]
pub struct SimHandle(Arc<Mutex<World>>);

/// Lock the world, synchronised to the clock. A poisoned lock (a panic while holding it) leaves the world
/// in a consistent state between steps, so it is safe to go on using it.
fn lock(world: &Mutex<World>) -> MutexGuard<'_, World> {
    let mut w = world.lock().unwrap_or_else(|p| p.into_inner());
    w.sync();
    w.apply_due_faults();
    w
}

impl Simulator {
    pub fn new(config: SimConfig, seed: u64, clock: Arc<dyn Clock>) -> Simulator {
        Simulator {
            world: Arc::new(Mutex::new(World::new(config, seed, clock))),
        }
    }

    pub fn parts(&self) -> SimParts {
        SimParts {
            arm: Box::new(SimArm(self.world.clone())),
            camera: Box::new(SimCamera(self.world.clone())),
            tactile: Box::new(SimTactile(self.world.clone())),
            gripper: Box::new(SimGripper(self.world.clone())),
            scene: Box::new(SimScene(self.world.clone())),
        }
    }

    pub fn handle(&self) -> SimHandle {
        SimHandle(self.world.clone())
    }
}

impl SimHandle {
    /// True when both handles are of the same simulated world.
    pub fn same_world(&self, other: &SimHandle) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
    /// Clock time, seconds.
    pub fn now(&self) -> f64 {
        lock(&self.0).now()
    }
    pub fn config(&self) -> SimConfig {
        lock(&self.0).config.clone()
    }
    /// True joint angles (no encoder noise).
    pub fn joints(&self) -> JointAngles {
        lock(&self.0).true_joints()
    }
    /// Teleport the arm (clamped to the joint limits) and hold it there: for evaluation setup.
    pub fn set_joints(&self, q: &JointAngles) {
        lock(&self.0).set_joints(q)
    }
    /// Every arm frame, torso frame.
    pub fn arm_poses(&self) -> ArmPoses {
        lock(&self.0).arm_poses()
    }
    /// The hand frame in the torso frame.
    pub fn hand_pose(&self) -> Isometry3<f64> {
        self.arm_poses().hand
    }
    /// The camera's pose in the torso frame (hidden from learners).
    pub fn torso_from_camera(&self) -> Isometry3<f64> {
        lock(&self.0).torso_from_camera
    }
    /// True pose of the hand cube in the camera frame.
    pub fn hand_cube_in_camera(&self) -> Pose {
        let w = lock(&self.0);
        // The hand cube always exists: cube_in_camera(HAND_CUBE_ID) is Some.
        Pose::from_isometry(&(w.torso_from_camera.inverse() * w.arm_poses().hand_cube))
    }
    /// True pose of a cube (0 = hand cube) in the camera frame.
    pub fn cube_in_camera(&self, id: u32) -> Option<Pose> {
        lock(&self.0).cube_in_camera(id).map(|p| Pose::from_isometry(&p))
    }
    /// True poses of every target cube in the camera frame, by id.
    pub fn target_cubes(&self) -> Vec<(u32, Pose)> {
        let w = lock(&self.0);
        w.cube_ids()
            .into_iter()
            .filter_map(|id| w.cube_in_camera(id).map(|p| (id, Pose::from_isometry(&p))))
            .collect()
    }
    /// Would the camera see this cube now (ignoring noise)?
    pub fn cube_visible(&self, id: u32) -> bool {
        lock(&self.0).cube_visible(id)
    }
    /// Would the camera see the hand cube with the arm at `q` (ignoring noise)? The world is not
    /// changed: the joints are swapped in and back under one lock, so no tick sees them.
    pub fn hand_cube_visible_at(&self, q: &JointAngles) -> bool {
        let mut w = lock(&self.0);
        let (saved_q, saved_command) = (w.true_joints(), w.commanded());
        w.set_joints(q);
        let seen = w.cube_visible(HAND_CUBE_ID);
        w.restore_joints(saved_q, saved_command);
        seen
    }
    /// The gripper centre in the camera frame, metres.
    pub fn gripper_centre_in_camera(&self) -> [f64; 3] {
        let w = lock(&self.0);
        let p = w.torso_from_camera.inverse() * w.arm_poses().gripper_centre;
        [p.x, p.y, p.z]
    }
    /// The gripper centre in the torso frame, metres.
    /// Where a cube must sit (camera frame) to lie centred in the gripper, faces along the fingers, with
    /// the arm at `q` (the world itself is not touched).
    pub fn grasp_pose_at(&self, q: &JointAngles) -> Pose {
        let config = self.config();
        let poses = softgrasp_body::kinematics::forward_with(q, &config.hand_mount());
        let camera_from_torso = self.torso_from_camera().inverse();
        let p = camera_from_torso * poses.gripper_centre;
        let r = (camera_from_torso.rotation * poses.hand.rotation).scaled_axis();
        Pose::new([p.x, p.y, p.z], [r.x, r.y, r.z])
    }
    /// The offset of cube `id`'s centre from the gripper centre, in the hand frame, metres.
    pub fn offset_in_hand(&self, id: u32) -> Option<nalgebra::Vector3<f64>> {
        let cube = self.cube_in_camera(id)?;
        let cube_torso = self.camera_to_torso(cube.position);
        let centre = self.gripper_centre_in_torso();
        let hand = self.hand_pose();
        Some(
            hand.rotation.inverse() * (nalgebra::Vector3::from(cube_torso) - nalgebra::Vector3::from(centre)),
        )
    }
    pub fn gripper_centre_in_torso(&self) -> [f64; 3] {
        let p = self.arm_poses().gripper_centre;
        [p.x, p.y, p.z]
    }
    /// A camera-frame point in the torso frame.
    pub fn camera_to_torso(&self, p: [f64; 3]) -> [f64; 3] {
        let q = self.torso_from_camera() * Point3::from(p);
        [q.x, q.y, q.z]
    }
    /// A torso-frame point in the camera frame.
    pub fn torso_to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let q = self.torso_from_camera().inverse() * Point3::from(p);
        [q.x, q.y, q.z]
    }
    /// Which cube the gripper holds.
    pub fn grasped(&self) -> Option<u32> {
        lock(&self.0).grasped()
    }
    /// Gripper inflation 0..1 (true).
    pub fn inflation(&self) -> f64 {
        lock(&self.0).inflation()
    }
    /// True sensor positions in the hand frame now (they move in as the gripper inflates), channel order.
    pub fn tactile_sensor_positions(&self) -> [[f64; 3]; TACTILE_CHANNELS] {
        let w = lock(&self.0);
        w.sensor_positions(w.inflation()).map(|p| [p.x, p.y, p.z])
    }
    /// The poking fingertip, hand frame.
    pub fn poke_position(&self) -> Option<[f64; 3]> {
        lock(&self.0).poke_position()
    }
}

fn device_name(what: &str) -> String {
    format!("simulator {what}")
}

struct SimArm(Arc<Mutex<World>>);

/// The error every arm call gets while `fault arm lose` is in force.
fn arm_lost() -> DeviceError {
    DeviceError::Disconnected {
        device: device_name("arm"),
        reason: "link lost (injected: `fault arm lose`)".into(),
    }
}

impl Arm for SimArm {
    fn read(&mut self) -> Result<ArmState, DeviceError> {
        let mut w = lock(&self.0);
        if w.faults.arm_lost {
            return Err(arm_lost());
        }
        Ok(ArmState {
            time: w.now(),
            measured: w.measured_joints(),
            commanded: w.commanded(),
            stiffness: w.stiffness(),
        })
    }
    fn command(&mut self, target: &JointAngles) -> Result<(), DeviceError> {
        if !target.0.iter().all(|v| v.is_finite()) {
            return Err(DeviceError::Refused {
                device: device_name("arm"),
                reason: format!("target {:?} is not finite", target.0),
            });
        }
        let mut w = lock(&self.0);
        if w.faults.arm_lost {
            return Err(arm_lost());
        }
        w.command(*target);
        Ok(())
    }
    fn set_stiffness(&mut self, stiffness: f64) -> Result<(), DeviceError> {
        if !(0.0..=1.0).contains(&stiffness) {
            return Err(DeviceError::Refused {
                device: device_name("arm"),
                reason: format!("stiffness {stiffness} is outside 0..1"),
            });
        }
        let mut w = lock(&self.0);
        if w.faults.arm_lost {
            return Err(arm_lost());
        }
        w.set_stiffness(stiffness);
        Ok(())
    }
    fn control_period(&self) -> f64 {
        self.0
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .config
            .arm
            .control_period
    }
    fn describe(&self) -> String {
        "simulator".into()
    }
    fn link(&self) -> LinkState {
        if lock(&self.0).faults.arm_lost {
            LinkState::Lost
        } else {
            LinkState::Connected
        }
    }
}

struct SimCamera(Arc<Mutex<World>>);

impl TargetCamera for SimCamera {
    fn observe(&mut self) -> Result<CameraObservation, DeviceError> {
        let mut w = lock(&self.0);
        if w.faults.camera_lost {
            return Err(DeviceError::Disconnected {
                device: "simulator camera".into(),
                reason: "link lost (fault camera lose)".into(),
            });
        }
        if let Some(frozen) = &w.faults.frozen_observation {
            return Ok(frozen.clone());
        }
        Ok(w.camera_observation())
    }
    fn status(&self) -> CameraStatus {
        let w = lock(&self.0);
        if w.faults.camera_lost {
            CameraStatus {
                link: LinkState::Lost,
                error: Some("link lost (fault camera lose)".into()),
                ..CameraStatus::default()
            }
        } else {
            CameraStatus::default()
        }
    }
    fn describe(&self) -> String {
        let w = self.0.lock().unwrap_or_else(|p| p.into_inner());
        let c = &w.config.camera;
        format!(
            "simulator camera {}x{}, {:.0}° fov",
            c.width,
            c.height,
            c.horizontal_fov.to_degrees()
        )
    }
}

struct SimTactile(Arc<Mutex<World>>);

impl Tactile for SimTactile {
    fn read(&mut self) -> Result<TactileFrame, DeviceError> {
        let mut w = lock(&self.0);
        let (seq, mut filtered, baseline) = w.read_tactile();
        if w.faults.tactile_garbage {
            // Each kind of garbage in turn: a short frame, non-finite readings, readings past full scale.
            filtered = match seq % 3 {
                0 => filtered[..7].to_vec(),
                1 => vec![f64::NAN; filtered.len()],
                _ => filtered.iter().map(|v| v + 40_000.0).collect(),
            };
        }
        Ok(TactileFrame {
            time: w.now(),
            seq,
            filtered,
            baseline: Some(baseline),
        })
    }
    fn describe(&self) -> String {
        "simulator tactile (12 channels)".into()
    }
}

struct SimGripper(Arc<Mutex<World>>);

impl Gripper for SimGripper {
    fn command(&mut self, cmd: GripperCommand) -> Result<(), DeviceError> {
        lock(&self.0).gripper_command(cmd);
        Ok(())
    }
    fn state(&mut self) -> Result<GripperState, DeviceError> {
        let w = lock(&self.0);
        Ok(GripperState {
            time: w.now(),
            pump: w.pump(),
            inflation: w.inflation(),
        })
    }
    fn describe(&self) -> String {
        "simulator pump".into()
    }
}

struct SimScene(Arc<Mutex<World>>);

impl SceneControl for SimScene {
    fn place_cube(&mut self, id: u32, pose: Pose) -> Result<(), String> {
        lock(&self.0).place_cube(id, pose)
    }
    fn remove_cube(&mut self, id: u32) -> Result<(), String> {
        lock(&self.0).remove_cube(id)
    }
    fn poke(&mut self, position_in_hand: [f64; 3]) -> Result<(), String> {
        lock(&self.0).poke(position_in_hand)
    }
    fn unpoke(&mut self) -> Result<(), String> {
        lock(&self.0).unpoke();
        Ok(())
    }
    fn fault(&mut self, fault: SimFault, at: f64) -> Result<(), String> {
        let mut w = lock(&self.0);
        w.faults.scheduled.push((at, fault));
        w.apply_due_faults();
        Ok(())
    }
}

#[cfg(test)]
mod tests;
