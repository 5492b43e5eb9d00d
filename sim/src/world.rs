//! The simulated world all the simulated devices share: the arm's servos, the pump, the cubes, the
//! poking fingertip, and one seeded noise stream per sensor. It advances lazily: whenever a device or the
//! [`super::SimHandle`] touches it, it first integrates in whole fixed steps up to the injected clock's
//! `now()`, so a run on a [`softgrasp_hal::SimClock`] is the same, bit for bit, for the same seed and calls.

use super::config::SimConfig;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use softgrasp_body::kinematics::{self, ArmPoses, HandMount};
use softgrasp_hal::clock::Clock;
use softgrasp_hal::devices::{GripperCommand, PumpState, TACTILE_CHANNELS};
use softgrasp_hal::joints::{JointAngles, RIGHT_ARM};
use softgrasp_hal::pose::Pose;
use std::collections::BTreeMap;
use std::sync::Arc;

/// Independent noise streams (ChaCha stream numbers), so that adding a read of one device never shifts
/// another device's noise.
mod stream {
    pub const ENCODER: u64 = 1;
    pub const CAMERA: u64 = 2;
    pub const TACTILE_NOISE: u64 = 3;
    pub const TACTILE_BASELINE: u64 = 4;
}

fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

fn gauss(rng: &mut ChaCha8Rng, sigma: f64) -> f64 {
    let z: f64 = rng.sample(StandardNormal);
    z * sigma
}

/// The fingers of the soft gripper, in channel order. Each finger is a direction from the gripper's
/// axis (the hand's x through the gripper centre), in the hand frame.
///
/// Channel layout (the simulated physical truth): channel `3 * finger + k`, with finger 0 on the back
/// of the hand (+z), 1 on the inner side (+y), 2 on the palm side (-z), 3 on the outer side (-y), and
/// k = 0 proximal (nearest the hand), 1 middle (level with the gripper centre), 2 distal (the tip).
pub const FINGER_DIRECTIONS: [[f64; 3]; 4] = [
    [0.0, 0.0, 1.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, -1.0],
    [0.0, -1.0, 0.0],
];

/// A cube in the scene (target cubes only; the hand cube follows the arm).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Cube {
    /// Where it is, torso frame (ignored while grasped).
    torso_pose: Isometry3<f64>,
}

pub struct World {
    pub(super) config: SimConfig,
    pub(super) mount: HandMount,
    pub(super) torso_from_camera: Isometry3<f64>,
    clock: Arc<dyn Clock>,
    step: f64,
    /// Whole steps integrated so far; the world's time is `steps * step`.
    steps: u64,
    /// True joint angles.
    q: JointAngles,
    commanded: JointAngles,
    stiffness: f64,
    inflation: f64,
    pump: PumpState,
    cubes: BTreeMap<u32, Cube>,
    /// The grasped cube and its pose in the hand frame.
    grasped: Option<(u32, Isometry3<f64>)>,
    /// The poking fingertip, hand frame.
    poke: Option<Point3<f64>>,
    tactile_baseline: [f64; TACTILE_CHANNELS],
    tactile_seq: u64,
    encoder_rng: ChaCha8Rng,
    camera_rng: ChaCha8Rng,
    tactile_rng: ChaCha8Rng,
    /// Device faults injected with `fault ...` (all off at start).
    pub(super) faults: Faults,
}

/// The simulator's injected device faults.
#[derive(Debug, Default)]
pub(super) struct Faults {
    /// The image a frozen camera keeps answering with (what it saw when it froze), `None` while it works.
    pub frozen_observation: Option<softgrasp_hal::devices::CameraObservation>,
    /// The arm's link is gone.
    pub arm_lost: bool,
    /// The camera's link is down (`fault camera lose`).
    pub camera_lost: bool,
    /// The tactile board sends garbage frames.
    pub tactile_garbage: bool,
    /// Faults to inject once the world's time reaches theirs.
    pub scheduled: Vec<(f64, softgrasp_hal::scene::SimFault)>,
}

impl World {
    pub fn new(config: SimConfig, seed: u64, clock: Arc<dyn Clock>) -> World {
        let mount = config.hand_mount();
        let torso_from_camera = config.camera.torso_from_camera();
        let mut baseline_rng = rng(seed, stream::TACTILE_BASELINE);
        let (lo, hi) = (config.tactile.baseline_min, config.tactile.baseline_max);
        let tactile_baseline = std::array::from_fn(|_| {
            let u: f64 = baseline_rng.random();
            (lo + u * (hi - lo)).round()
        });
        // Guard against a zero or negative step from a config that skipped validation: the integration
        // loop would never end.
        let step = if config.arm.step.is_finite() && config.arm.step > 0.0 {
            config.arm.step
        } else {
            0.001
        };
        let q = JointAngles(config.arm.initial_joints);
        let mut world = World {
            mount,
            torso_from_camera,
            step,
            steps: (clock.now().max(0.0) / step).floor() as u64,
            q,
            commanded: q,
            stiffness: config.arm.initial_stiffness.clamp(0.0, 1.0),
            inflation: 0.0,
            pump: PumpState::Idle,
            cubes: BTreeMap::new(),
            grasped: None,
            poke: None,
            tactile_baseline,
            tactile_seq: 0,
            encoder_rng: rng(seed, stream::ENCODER),
            camera_rng: rng(seed, stream::CAMERA),
            tactile_rng: rng(seed, stream::TACTILE_NOISE),
            faults: Faults::default(),
            clock,
            config,
        };
        let placements = world.config.scene.cubes.clone();
        for c in placements {
            // Validation refuses id 0 and non-finite values; an unvalidated config just loses them.
            let _ = world.place_cube(c.id, Pose::new(c.position, c.rotvec));
        }
        world
    }

    /// Clock time, seconds.
    pub fn now(&self) -> f64 {
        self.clock.now()
    }

    /// Inject the scheduled faults now due, in the order they were asked for.
    pub fn apply_due_faults(&mut self) {
        use softgrasp_hal::scene::SimFault;
        if self.faults.scheduled.is_empty() {
            return;
        }
        let now = self.now();
        let (due, later): (Vec<_>, Vec<_>) = self.faults.scheduled.drain(..).partition(|(t, _)| *t <= now);
        self.faults.scheduled = later;
        for (_, fault) in due {
            match fault {
                // The driver hangs on the image it has now; a second freeze keeps the first image.
                SimFault::CameraFreeze => {
                    if self.faults.frozen_observation.is_none() {
                        self.faults.frozen_observation = Some(self.camera_observation());
                    }
                }
                SimFault::CameraThaw => self.faults.frozen_observation = None,
                SimFault::CameraLose => self.faults.camera_lost = true,
                SimFault::CameraRestore => self.faults.camera_lost = false,
                SimFault::ArmLose => self.faults.arm_lost = true,
                // The servos held their last command while the link was down: the arm is where it was.
                SimFault::ArmRestore => self.faults.arm_lost = false,
                SimFault::TactileGarbage => self.faults.tactile_garbage = true,
                SimFault::TactileClear => self.faults.tactile_garbage = false,
            }
        }
    }

    /// What the simulated camera sees now: the hand cube and the target cubes in view, with detection
    /// noise, stamped with the clock time.
    pub fn camera_observation(&mut self) -> softgrasp_hal::devices::CameraObservation {
        use softgrasp_hal::devices::{CubeDetection, HAND_CUBE_ID};
        let mut cubes = Vec::new();
        let ids = std::iter::once(HAND_CUBE_ID).chain(self.cube_ids());
        let hand_face = self.hand_cube_mount_face();
        for id in ids {
            let Some(true_pose) = self.cube_in_camera(id) else {
                continue;
            };
            let unmarked = if id == HAND_CUBE_ID { hand_face } else { None };
            if self.visible(&true_pose, unmarked) {
                let pose = self.noisy(&true_pose);
                cubes.push(CubeDetection {
                    id,
                    pose,
                    reprojection_px: 0.0,
                    image_box: None,
                    alternative: None,
                });
            }
        }
        softgrasp_hal::devices::CameraObservation {
            time: self.now(),
            cubes,
            frame: None,
        }
    }

    /// Integrate up to the clock's now, in whole steps.
    pub fn sync(&mut self) {
        let target = (self.clock.now().max(0.0) / self.step).floor() as u64;
        while self.steps < target {
            if self.is_quiescent() {
                // Nothing moves any more: skip ahead. A stiff arm is within 1e-12 rad of its target
                // and would creep there anyway; a limp one stays where it is.
                if self.stiffness > 0.0 {
                    self.q = self.servo_target();
                }
                self.steps = target;
                break;
            }
            self.step_once();
            self.steps += 1;
        }
    }

    fn servo_target(&self) -> JointAngles {
        let mut t = self.commanded;
        for spec in RIGHT_ARM {
            t[spec.joint] = t[spec.joint].clamp(spec.min, spec.max);
        }
        t
    }

    fn is_quiescent(&self) -> bool {
        let pump_still = matches!(self.pump, PumpState::Idle | PumpState::Holding);
        let target = self.servo_target();
        let arm_still = self.stiffness <= 0.0 || (0..5).all(|i| (target.0[i] - self.q.0[i]).abs() < 1e-12);
        pump_still && arm_still
    }

    fn step_once(&mut self) {
        let dt = self.step;
        // Servo: exact first-order response over one step, capped by the speed limit (which scales with
        // the stiffness), then the hard stops.
        let target = self.servo_target();
        let alpha = 1.0 - (-dt / self.config.arm.servo_time_constant).exp();
        let speed = self.config.arm.speed_scale * self.stiffness;
        for spec in RIGHT_ARM {
            let j = spec.joint;
            let max_step = spec.max_speed * speed * dt;
            let delta = ((target[j] - self.q[j]) * alpha).clamp(-max_step, max_step);
            self.q[j] = (self.q[j] + delta).clamp(spec.min, spec.max);
        }
        match self.pump {
            PumpState::Inflating => {
                self.inflation += dt / self.config.gripper.inflate_time;
                if self.inflation >= 1.0 {
                    self.inflation = 1.0;
                    self.pump = PumpState::Holding;
                    self.try_grasp();
                }
            }
            PumpState::Deflating => {
                self.inflation -= dt / self.config.gripper.deflate_time;
                if self.inflation < self.config.gripper.release_below {
                    self.release();
                }
                if self.inflation <= 0.0 {
                    self.inflation = 0.0;
                    self.pump = PumpState::Idle;
                }
            }
            PumpState::Idle | PumpState::Holding => {}
        }
    }

    /// At full inflation: grasp the cube nearest the gripper centre if it lies within the grasp radius.
    fn try_grasp(&mut self) {
        if self.grasped.is_some() {
            return;
        }
        let poses = self.arm_poses();
        let centre = poses.gripper_centre;
        let nearest = self
            .cubes
            .iter()
            .map(|(id, c)| (*id, (c.torso_pose.translation.vector - centre.coords).norm(), c))
            .filter(|(_, d, _)| *d <= self.config.gripper.grasp_radius)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((id, distance, cube)) = nearest {
            tracing::debug!(id, distance, "simulated gripper grasped a cube");
            self.grasped = Some((id, poses.hand.inverse() * cube.torso_pose));
        }
    }

    fn release(&mut self) {
        if let Some((id, in_hand)) = self.grasped.take() {
            // The cube stays where the hand left it (no gravity, no table).
            let pose = self.arm_poses().hand * in_hand;
            if let Some(c) = self.cubes.get_mut(&id) {
                c.torso_pose = pose;
            }
        }
    }

    // ----- arm -----

    pub fn true_joints(&self) -> JointAngles {
        self.q
    }

    pub fn measured_joints(&mut self) -> JointAngles {
        let sigma = self.config.arm.encoder_noise;
        let mut m = self.q;
        for v in m.0.iter_mut() {
            *v += gauss(&mut self.encoder_rng, sigma);
        }
        m
    }

    pub fn commanded(&self) -> JointAngles {
        self.commanded
    }

    pub fn command(&mut self, target: JointAngles) {
        self.commanded = target;
    }

    pub fn stiffness(&self) -> f64 {
        self.stiffness
    }

    pub fn set_stiffness(&mut self, s: f64) {
        self.stiffness = s.clamp(0.0, 1.0);
    }

    /// Teleport: set the true joints (clamped to the limits) and hold them there.
    pub fn set_joints(&mut self, q: &JointAngles) {
        let mut q = *q;
        for spec in RIGHT_ARM {
            q[spec.joint] = q[spec.joint].clamp(spec.min, spec.max);
        }
        self.q = q;
        self.commanded = q;
    }

    /// Put back joints and command saved from `true_joints` and `commanded` (no clamping: they were
    /// the world's own).
    pub fn restore_joints(&mut self, q: JointAngles, commanded: JointAngles) {
        self.q = q;
        self.commanded = commanded;
    }

    pub fn arm_poses(&self) -> ArmPoses {
        kinematics::forward_with(&self.q, &self.mount)
    }

    // ----- gripper -----

    pub fn gripper_command(&mut self, cmd: GripperCommand) {
        self.pump = match cmd {
            GripperCommand::Inflate if self.inflation >= 1.0 => PumpState::Holding,
            GripperCommand::Inflate => PumpState::Inflating,
            GripperCommand::Deflate if self.inflation <= 0.0 => PumpState::Idle,
            GripperCommand::Deflate => PumpState::Deflating,
            GripperCommand::Hold if self.inflation <= 0.0 => PumpState::Idle,
            GripperCommand::Hold => PumpState::Holding,
        };
    }

    pub fn pump(&self) -> PumpState {
        self.pump
    }

    pub fn inflation(&self) -> f64 {
        self.inflation
    }

    pub fn grasped(&self) -> Option<u32> {
        self.grasped.map(|(id, _)| id)
    }

    // ----- scene -----

    fn camera_pose_to_torso(&self, pose: &Pose) -> Isometry3<f64> {
        self.torso_from_camera * pose.to_isometry()
    }

    pub fn place_cube(&mut self, id: u32, pose: Pose) -> Result<(), String> {
        if id == softgrasp_hal::devices::HAND_CUBE_ID {
            return Err("cube id 0 is the hand cube, fixed to the hand; target cubes use ids >= 1".into());
        }
        if !pose.is_finite() {
            return Err(format!("cube {id}: pose {pose:?} is not finite"));
        }
        if self.grasped() == Some(id) {
            self.grasped = None;
        }
        let torso_pose = self.camera_pose_to_torso(&pose);
        self.cubes.insert(id, Cube { torso_pose });
        Ok(())
    }

    pub fn remove_cube(&mut self, id: u32) -> Result<(), String> {
        if self.cubes.remove(&id).is_none() {
            let known: Vec<String> = self.cubes.keys().map(|k| k.to_string()).collect();
            return Err(format!(
                "no cube {id} in the scene (cubes: {})",
                if known.is_empty() {
                    "none".to_string()
                } else {
                    known.join(", ")
                }
            ));
        }
        if self.grasped() == Some(id) {
            self.grasped = None;
        }
        Ok(())
    }

    pub fn poke(&mut self, position_in_hand: [f64; 3]) -> Result<(), String> {
        if !position_in_hand.iter().all(|v| v.is_finite()) {
            return Err(format!("poke position {position_in_hand:?} is not finite"));
        }
        self.poke = Some(Point3::from(position_in_hand));
        Ok(())
    }

    pub fn unpoke(&mut self) {
        self.poke = None;
    }

    pub fn poke_position(&self) -> Option<[f64; 3]> {
        self.poke.map(|p| [p.x, p.y, p.z])
    }

    /// True pose of a target cube in the torso frame.
    pub fn cube_torso_pose(&self, id: u32) -> Option<Isometry3<f64>> {
        match self.grasped {
            Some((g, in_hand)) if g == id => Some(self.arm_poses().hand * in_hand),
            _ => self.cubes.get(&id).map(|c| c.torso_pose),
        }
    }

    pub fn cube_ids(&self) -> Vec<u32> {
        self.cubes.keys().copied().collect()
    }

    /// True pose in the camera frame of a cube (0 = the hand cube).
    pub fn cube_in_camera(&self, id: u32) -> Option<Isometry3<f64>> {
        let torso = if id == softgrasp_hal::devices::HAND_CUBE_ID {
            Some(self.arm_poses().hand_cube)
        } else {
            self.cube_torso_pose(id)
        };
        torso.map(|t| self.torso_from_camera.inverse() * t)
    }

    // ----- camera -----

    /// Would the camera detect a cube at this camera-frame pose? Its centre must project inside the
    /// image, beyond the minimum distance, and some marked face must face the camera within the
    /// configured view angle. `unmarked` is the face (outward normal in the cube frame) that carries no
    /// marker, if any.
    pub fn visible(&self, in_camera: &Isometry3<f64>, unmarked: Option<Vector3<f64>>) -> bool {
        let centre = Point3::from(in_camera.translation.vector);
        if self.config.camera.project(&centre).is_none() || self.hidden_by_arm(&centre) {
            return false;
        }
        let to_camera = -centre.coords.normalize();
        let cos_max = self.config.camera.max_view_angle.cos();
        let faces = [
            Vector3::x(),
            -Vector3::x(),
            Vector3::y(),
            -Vector3::y(),
            Vector3::z(),
            -Vector3::z(),
        ];
        faces
            .iter()
            .filter(|n| unmarked.is_none_or(|u| (**n - u).norm() > 1e-9))
            .any(|n| (in_camera.rotation * n).dot(&to_camera) >= cos_max)
    }

    /// Would the camera see cube `id` (0 = the hand cube, whose face against the hand is unmarked) where
    /// it is now, ignoring noise?
    pub fn cube_visible(&self, id: u32) -> bool {
        let unmarked = if id == softgrasp_hal::devices::HAND_CUBE_ID {
            self.hand_cube_mount_face()
        } else {
            None
        };
        self.cube_in_camera(id)
            .is_some_and(|p| self.visible(&p, unmarked))
    }

    /// Does the forearm or the hand stand between the camera and this camera-frame point? The line of
    /// sight is sampled every few millimetres up to the cube's near side and checked against the two
    /// capsules elbow -> wrist and wrist -> hand frame.
    pub(super) fn hidden_by_arm(&self, centre: &Point3<f64>) -> bool {
        let radius = self.config.camera.arm_radius;
        if radius <= 0.0 {
            return false;
        }
        let camera_from_torso = self.torso_from_camera.inverse();
        let poses = self.arm_poses();
        let point = |iso: &Isometry3<f64>| camera_from_torso * Point3::from(iso.translation.vector);
        let (elbow, wrist, hand) = (point(&poses.elbow), point(&poses.wrist), point(&poses.hand));
        let length = centre.coords.norm();
        let visible_part = (length - 0.5 * self.config.camera.cube_edge).max(0.0) / length;
        const SAMPLES: usize = 400;
        (0..=SAMPLES).any(|i| {
            let p = Point3::from(centre.coords * (visible_part * i as f64 / SAMPLES as f64));
            segment_distance(&p, &elbow, &wrist) < radius || segment_distance(&p, &wrist, &hand) < radius
        })
    }

    /// The hand cube's face that lies against the hand (no marker): the cube-frame direction pointing
    /// from the cube's centre back to the hand frame's origin, rounded to the nearest face.
    pub fn hand_cube_mount_face(&self) -> Option<Vector3<f64>> {
        let to_hand = self.mount.hand_from_cube.inverse() * Point3::origin();
        let v = to_hand.coords;
        if v.norm() < 1e-9 {
            return None;
        }
        let i = v.iamax();
        let mut n = Vector3::zeros();
        n[i] = v[i].signum();
        Some(n)
    }

    /// Detection noise drawn from the camera's stream.
    pub fn noisy(&mut self, pose: &Isometry3<f64>) -> Pose {
        let (sp, sr) = (
            self.config.camera.position_noise,
            self.config.camera.orientation_noise,
        );
        let r = &mut self.camera_rng;
        let dp = Vector3::new(gauss(r, sp), gauss(r, sp), gauss(r, sp));
        let dr = Vector3::new(gauss(r, sr), gauss(r, sr), gauss(r, sr));
        let noisy = Isometry3::from_parts(
            Translation3::from(pose.translation.vector + dp),
            UnitQuaternion::from_scaled_axis(dr) * pose.rotation,
        );
        Pose::from_isometry(&noisy)
    }

    // ----- tactile -----

    /// Sensor positions in the hand frame at an inflation (channel order, see [`FINGER_DIRECTIONS`]).
    pub fn sensor_positions(&self, inflation: f64) -> [Point3<f64>; TACTILE_CHANNELS] {
        let t = &self.config.tactile;
        let radius = t.finger_radius_open + (t.finger_radius_closed - t.finger_radius_open) * inflation;
        let c = self.mount.gripper_centre;
        std::array::from_fn(|ch| {
            let dir = Vector3::from(FINGER_DIRECTIONS[ch / 3]);
            let along = (ch % 3) as f64 - 1.0;
            c + dir * radius + Vector3::x() * (along * t.sensor_spacing)
        })
    }

    /// Distance from a hand-frame point to the nearest conductive surface (target cubes, fingertip).
    fn nearest_conductor(&self, p_hand: &Point3<f64>, hand: &Isometry3<f64>) -> f64 {
        let half = 0.5 * self.config.camera.cube_edge;
        let p_torso = hand * p_hand;
        let mut best = f64::INFINITY;
        for id in self.cubes.keys() {
            if let Some(pose) = self.cube_torso_pose(*id) {
                let local = pose.inverse() * p_torso;
                let outside = local.coords.map(|v| (v.abs() - half).max(0.0));
                best = best.min(outside.norm());
            }
        }
        if let Some(tip) = self.poke {
            best = best.min(((p_hand - tip).norm() - self.config.tactile.poke_radius).max(0.0));
        }
        best
    }

    /// One noisy tactile reading: (seq, filtered, baseline).
    pub fn read_tactile(&mut self) -> (u64, Vec<f64>, Vec<f64>) {
        let hand = self.arm_poses().hand;
        let sensors = self.sensor_positions(self.inflation);
        let t = self.config.tactile.clone();
        let mut filtered = Vec::with_capacity(TACTILE_CHANNELS);
        for (ch, p) in sensors.iter().enumerate() {
            let d = self.nearest_conductor(p, &hand);
            let drop = if d.is_finite() {
                t.touch_amplitude * (-d / t.falloff).exp()
            } else {
                0.0
            };
            let raw = self.tactile_baseline[ch] - drop + gauss(&mut self.tactile_rng, t.noise);
            filtered.push(raw.round().clamp(0.0, 1023.0));
        }
        self.tactile_seq += 1;
        // The MPR121 reports its baseline in the upper 8 of 10 bits.
        let baseline = self
            .tactile_baseline
            .iter()
            .map(|b| (b / 4.0).floor() * 4.0)
            .collect();
        (self.tactile_seq, filtered, baseline)
    }
}

/// Distance from a point to the segment a-b.
fn segment_distance(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * t)).norm()
}
