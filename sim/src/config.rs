//! Every knob of the simulator, with documented defaults. A TOML file may set any subset of them
//! (`softgrasp --sim-config FILE`); unknown fields are refused with the field's name.
//!
//! ```toml
//! [arm]
//! servo_time_constant = 0.03
//! [camera]
//! position_noise = 0.002
//! [[scene.cubes]]
//! id = 2
//! position = [0.05, 0.10, 0.60]
//! ```

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use softgrasp_body::kinematics::{self, HandMount};
use softgrasp_hal::joints::JointAngles;
use softgrasp_hal::joints::REST_POSE;
use std::path::Path;

/// Why a simulator configuration was refused. Each variant names the file; parse errors carry the
/// TOML parser's message, which names the field and line.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimConfigError {
    #[error("sim config {path}: cannot read it: {reason}")]
    Read { path: String, reason: String },
    #[error("sim config {path}: {reason}")]
    Parse { path: String, reason: String },
    #[error("sim config {path}: `{field}` = {value}: {reason}")]
    Invalid {
        path: String,
        field: String,
        value: String,
        reason: String,
    },
}

/// The whole simulator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    pub arm: ArmConfig,
    pub hand: HandConfig,
    pub camera: CameraConfig,
    pub tactile: TactileConfig,
    pub gripper: GripperConfig,
    pub scene: SceneConfig,
}

/// The right arm's servos. Joint limits and max speeds are NAO's published ones
/// ([`softgrasp_hal::joints::RIGHT_ARM`]); the joints stop hard at the limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArmConfig {
    /// Internal integration step, seconds (default 1 ms). The world advances in whole steps.
    pub step: f64,
    /// Period at which the arm expects targets, seconds (default 10 ms).
    pub control_period: f64,
    /// First-order servo lag: time constant of each joint's response to a target step, seconds
    /// (default 25 ms).
    pub servo_time_constant: f64,
    /// Fraction of each joint's published max speed the servo reaches at stiffness 1 (default 1).
    pub speed_scale: f64,
    /// Standard deviation of the encoder noise added to each reading, radians (default 0.001).
    pub encoder_noise: f64,
    /// Joint angles at start, radians, chain order (default: the engine's rest pose; the arm down
    /// along the body).
    pub initial_joints: [f64; 5],
    /// Stiffness at start, 0..1 (default 1, so babbling works at once; the real NAO boots at 0). The
    /// servo's speed limit scales with the stiffness; at 0 the arm stays where it is (gravity is not
    /// simulated).
    pub initial_stiffness: f64,
}

impl Default for ArmConfig {
    fn default() -> Self {
        ArmConfig {
            step: 0.001,
            control_period: 0.01,
            servo_time_constant: 0.025,
            speed_scale: 1.0,
            encoder_noise: 0.001,
            initial_joints: REST_POSE.0,
            initial_stiffness: 1.0,
        }
    }
}

/// What sits on the hand, in the hand frame (x along the forearm, at the zero pose parallel to the
/// torso frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandConfig {
    /// Hand cube centre in the hand frame, metres (default: on the back of the hand, [-0.01, 0, 0.035]).
    pub cube_offset: [f64; 3],
    /// Hand cube orientation in the hand frame, rotation vector, radians. Default (absent): chosen so the
    /// camera sees the identity orientation at the middle of the trained workspace, which keeps the
    /// camera's rotation vectors away from their wrap at π (see
    /// [`HandMount::centre_aligned_rotation`]).
    pub cube_rotvec: Option<[f64; 3]>,
    /// Gripper centre (grasp point) in the hand frame, metres (default [0.05, 0, 0]).
    pub gripper_centre: [f64; 3],
}

impl Default for HandConfig {
    fn default() -> Self {
        HandConfig {
            cube_offset: kinematics::DEFAULT_CUBE_OFFSET,
            cube_rotvec: None,
            gripper_centre: kinematics::DEFAULT_GRIPPER_CENTRE,
        }
    }
}

/// The external camera: where it is (hidden from every learner), its intrinsics, its detector's noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// Height of the torso origin above the ground, metres (default 0.33: NAO standing).
    pub torso_height: f64,
    /// Camera position: metres in front of the torso (x), to its left (y), above the ground
    /// (default [0.80, 0.0, 0.40], as in the paper).
    pub position: [f64; 3],
    /// The point the optical axis goes through, torso frame, metres (default [0.10, -0.10, 0.05]:
    /// in front of the right shoulder, where the hand works). The image's "up" is the torso's +z.
    pub look_at: [f64; 3],
    /// Image width and height, pixels (default 640 x 480).
    pub width: u32,
    pub height: u32,
    /// Horizontal field of view, radians (default 60°). Square pixels, principal point at the centre.
    pub horizontal_fov: f64,
    /// Nearest distance at which cubes are still detected, metres (default 0.1).
    pub min_distance: f64,
    /// A cube is detected only if some marked face's outward normal is within this angle of the
    /// direction to the camera, radians (default 80°). The hand cube's face against the hand carries no
    /// marker, so it can face away.
    pub max_view_angle: f64,
    /// Standard deviation of the detection noise on each position coordinate, metres (default 1 mm).
    pub position_noise: f64,
    /// Standard deviation of the detection noise on each rotation axis, radians (default 0.5°).
    pub orientation_noise: f64,
    /// Edge of every cube (hand cube and targets), metres (default 4 cm).
    pub cube_edge: f64,
    /// Radius of the forearm and of the hand (wrist to hand frame) as seen by the camera, metres
    /// (default 2 cm). A cube whose line of sight passes within this distance of the forearm's or
    /// the hand's axis is hidden behind the arm; 0 turns occlusion by the arm off. The soft fingers
    /// beyond the hand frame do not hide anything.
    pub arm_radius: f64,
    /// How `--camera sim-render` and `sim-stream` turn the scene into a webcam's images.
    pub image: ImageModel,
}

/// The faults of a webcam that `--camera sim-render` and `--camera sim-stream` put into the rendered
/// images. The defaults are round 1's renderer (a perfect lens, 0.7 px blur, 2.5 grey levels of noise,
/// no compression, even light); [`ImageModel::webcam`] (the shipped `config/webcam.toml`) is a typical
/// 640x480 MJPG USB webcam indoors, which the detection does not yet cope with (docs/PERFORMANCE.md,
/// "The webcam model"). The simulator's own camera (the ideal detector, `--camera sim`) ignores them.
/// Motion blur is not modelled: every image the engine uses is taken after the arm settled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImageModel {
    /// OpenCV's lens distortion (k1, k2, p1, p2, k3) of the pinhole intrinsics (default none). The
    /// detector never gets these: it uses intrinsics from a ChArUco calibration on rendered board views,
    /// as a user would.
    pub distortion: [f64; 5],
    /// Defocus: Gaussian blur of the image, pixels (default 0.7).
    pub defocus_px: f64,
    /// Sensor noise: standard deviation of additive Gaussian noise, grey levels (default 2.5).
    pub noise: f64,
    /// JPEG quality of each frame as an MJPG webcam delivers it (default 0 = no compression).
    pub jpeg_quality: u8,
    /// Brightness lost at the image corners against the centre (lens vignetting), 0-1 (default 0).
    pub vignetting: f64,
    /// Light falling off across the workspace: brightness at the image's right edge against its left
    /// edge is 1 - light_gradient (default 0).
    pub light_gradient: f64,
    /// Frame-to-frame variation of the exposure (auto-exposure hunting): standard deviation of the
    /// gain, as a fraction (default 0).
    pub exposure_jitter: f64,
}

impl Default for ImageModel {
    fn default() -> Self {
        ImageModel {
            distortion: [0.0; 5],
            defocus_px: 0.7,
            noise: 2.5,
            jpeg_quality: 0,
            vignetting: 0.0,
            light_gradient: 0.0,
            exposure_jitter: 0.0,
        }
    }
}

impl ImageModel {
    /// A typical 640x480 MJPG USB webcam indoors: a wide lens's barrel distortion (k1 = 0.09, k2 = -0.22,
    /// p1 = 0.0012, p2 = -0.0009, k3 = 0.10, the size of published calibrations of common 60-70° USB
    /// webcams), 0.8 px defocus, 3 grey levels of noise, JPEG at quality 80, 30 % vignetting, light
    /// falling off by 25 % across the image, 3 % exposure hunting. `config/webcam.toml` sets the same.
    pub fn webcam() -> ImageModel {
        ImageModel {
            distortion: [0.09, -0.22, 0.0012, -0.0009, 0.10],
            defocus_px: 0.8,
            noise: 3.0,
            jpeg_quality: 80,
            vignetting: 0.3,
            light_gradient: 0.25,
            exposure_jitter: 0.03,
        }
    }
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            torso_height: 0.33,
            position: [0.80, 0.0, 0.40],
            look_at: [0.10, -0.10, 0.05],
            width: 640,
            height: 480,
            horizontal_fov: 60f64.to_radians(),
            min_distance: 0.1,
            max_view_angle: 80f64.to_radians(),
            position_noise: 0.001,
            orientation_noise: 0.5f64.to_radians(),
            cube_edge: 0.04,
            arm_radius: 0.02,
            image: ImageModel::default(),
        }
    }
}

impl CameraConfig {
    /// The camera's pose in the torso frame. Camera axes as OpenCV's: x right, y down, z forward.
    pub fn torso_from_camera(&self) -> Isometry3<f64> {
        let eye = Point3::new(
            self.position[0],
            self.position[1],
            self.position[2] - self.torso_height,
        );
        let target = Point3::from(self.look_at);
        let forward = (target - eye)
            .try_normalize(1e-9)
            .unwrap_or_else(|| -Vector3::x());
        // Image right = forward × up; with a vertical optical axis (forward ∥ up) fall back to the
        // torso's +y so the frame stays defined.
        let right = forward
            .cross(&Vector3::z())
            .try_normalize(1e-9)
            .unwrap_or_else(Vector3::y);
        let down = forward.cross(&right);
        let rotation = UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_basis_unchecked(&[
            right, down, forward,
        ]));
        Isometry3::from_parts(Translation3::from(eye.coords), rotation)
    }

    /// Focal length in pixels (square pixels).
    pub fn focal_px(&self) -> f64 {
        0.5 * self.width as f64 / (0.5 * self.horizontal_fov).tan()
    }

    /// Pixel of a point in the camera frame, if it is in front of the camera and inside the image.
    pub fn project(&self, p: &Point3<f64>) -> Option<[f64; 2]> {
        if p.z <= self.min_distance {
            return None;
        }
        let f = self.focal_px();
        let u = 0.5 * self.width as f64 + f * p.x / p.z;
        let v = 0.5 * self.height as f64 + f * p.y / p.z;
        let inside = (0.0..self.width as f64).contains(&u) && (0.0..self.height as f64).contains(&v);
        inside.then_some([u, v])
    }
}

/// The 12 capacitive sensors (MPR121-like board) and what disturbs them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TactileConfig {
    /// Per-channel baselines are drawn uniformly from this range, counts (default 600 .. 750).
    pub baseline_min: f64,
    pub baseline_max: f64,
    /// Drop of the filtered count at contact (distance 0), counts (default 120).
    pub touch_amplitude: f64,
    /// The drop falls off as exp(-distance / falloff), metres (default 5 mm: 12 counts, MPR121's usual
    /// touch threshold, at 11.5 mm).
    pub falloff: f64,
    /// Standard deviation of each reading's noise, counts (default 1.5).
    pub noise: f64,
    /// Radius of the simulated fingertip that `poke` places, metres (default 8 mm).
    pub poke_radius: f64,
    /// Distance of the sensors from the gripper's axis with the gripper deflated (open) and fully
    /// inflated (closed), metres (defaults 30 mm and 15 mm: a 4 cm cube is squeezed when closed).
    pub finger_radius_open: f64,
    pub finger_radius_closed: f64,
    /// Spacing of the 3 sensors along each finger, metres (default 15 mm, centred on the gripper
    /// centre).
    pub sensor_spacing: f64,
}

impl Default for TactileConfig {
    fn default() -> Self {
        TactileConfig {
            baseline_min: 600.0,
            baseline_max: 750.0,
            touch_amplitude: 120.0,
            falloff: 0.005,
            noise: 1.5,
            poke_radius: 0.008,
            finger_radius_open: 0.030,
            finger_radius_closed: 0.015,
            sensor_spacing: 0.015,
        }
    }
}

/// The pump and the soft gripper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GripperConfig {
    /// Time to inflate fully from deflated, seconds (default 1.5).
    pub inflate_time: f64,
    /// Time to deflate fully from inflated, seconds (default 1.0).
    pub deflate_time: f64,
    /// A cube is grasped when the gripper reaches full inflation with the cube's centre within this
    /// distance of the gripper centre, metres (default 15 mm).
    pub grasp_radius: f64,
    /// A grasped cube is released once the inflation falls below this while deflating (default 0.9).
    pub release_below: f64,
}

impl Default for GripperConfig {
    fn default() -> Self {
        GripperConfig {
            inflate_time: 1.5,
            deflate_time: 1.0,
            grasp_radius: 0.015,
            release_below: 0.9,
        }
    }
}

/// A target cube in the scene at start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CubePlacement {
    /// Cube id (>= 1; 0 is the hand cube).
    pub id: u32,
    /// Centre in the camera frame, metres.
    pub position: [f64; 3],
    /// Orientation in the camera frame, rotation vector, radians (default identity).
    #[serde(default)]
    pub rotvec: [f64; 3],
}

/// The scene at start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneConfig {
    /// Default: one cube, id 1, where the gripper centre is with the arm at the middle of the trained
    /// workspace (reachable, in view).
    pub cubes: Vec<CubePlacement>,
}

/// Where the default target cube sits, camera frame, metres: the gripper centre at
/// [`kinematics::workspace_centre`] seen by the default camera, rounded to the millimetre (a test checks
/// the two agree).
pub const DEFAULT_TARGET_POSITION: [f64; 3] = [-0.035, -0.065, 0.569];

impl Default for SceneConfig {
    fn default() -> Self {
        SceneConfig {
            cubes: vec![CubePlacement {
                id: 1,
                position: DEFAULT_TARGET_POSITION,
                rotvec: [0.0; 3],
            }],
        }
    }
}

impl SimConfig {
    /// Read a TOML file; every field is optional.
    pub fn load(path: &Path) -> Result<SimConfig, SimConfigError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| SimConfigError::Read {
            path: name.clone(),
            reason: e.to_string(),
        })?;
        Self::parse(&text, &name)
    }

    /// Parse TOML text; `name` says where it came from in errors.
    pub fn parse(text: &str, name: &str) -> Result<SimConfig, SimConfigError> {
        let config: SimConfig = toml::from_str(text).map_err(|e| SimConfigError::Parse {
            path: name.to_string(),
            reason: e.to_string().trim_end().to_string(),
        })?;
        config.validate(name)?;
        Ok(config)
    }

    /// The hand mount this configuration describes.
    pub fn hand_mount(&self) -> HandMount {
        let rotation = match self.hand.cube_rotvec {
            Some(r) => UnitQuaternion::from_scaled_axis(Vector3::from(r)),
            None => HandMount::centre_aligned_rotation(&self.camera.torso_from_camera().rotation),
        };
        HandMount::new(self.hand.cube_offset, rotation, self.hand.gripper_centre)
    }

    /// Check every value's range; the error names the field.
    pub fn validate(&self, name: &str) -> Result<(), SimConfigError> {
        let bad = |field: &str, value: String, reason: &str| {
            Err(SimConfigError::Invalid {
                path: name.to_string(),
                field: field.to_string(),
                value,
                reason: reason.to_string(),
            })
        };
        let positive = [
            ("arm.step", self.arm.step),
            ("arm.control_period", self.arm.control_period),
            ("arm.servo_time_constant", self.arm.servo_time_constant),
            ("camera.horizontal_fov", self.camera.horizontal_fov),
            ("camera.cube_edge", self.camera.cube_edge),
            ("tactile.falloff", self.tactile.falloff),
            ("gripper.inflate_time", self.gripper.inflate_time),
            ("gripper.deflate_time", self.gripper.deflate_time),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, v.to_string(), "must be a positive number");
            }
        }
        let non_negative = [
            ("arm.speed_scale", self.arm.speed_scale),
            ("arm.encoder_noise", self.arm.encoder_noise),
            ("camera.torso_height", self.camera.torso_height),
            ("camera.min_distance", self.camera.min_distance),
            ("camera.max_view_angle", self.camera.max_view_angle),
            ("camera.position_noise", self.camera.position_noise),
            ("camera.orientation_noise", self.camera.orientation_noise),
            ("camera.arm_radius", self.camera.arm_radius),
            ("camera.image.defocus_px", self.camera.image.defocus_px),
            ("camera.image.noise", self.camera.image.noise),
            ("camera.image.exposure_jitter", self.camera.image.exposure_jitter),
            ("tactile.touch_amplitude", self.tactile.touch_amplitude),
            ("tactile.noise", self.tactile.noise),
            ("tactile.poke_radius", self.tactile.poke_radius),
            ("tactile.finger_radius_open", self.tactile.finger_radius_open),
            ("tactile.finger_radius_closed", self.tactile.finger_radius_closed),
            ("tactile.sensor_spacing", self.tactile.sensor_spacing),
            ("gripper.grasp_radius", self.gripper.grasp_radius),
        ];
        for (field, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, v.to_string(), "must be a number >= 0");
            }
        }
        let image = &self.camera.image;
        for (field, v) in [
            ("camera.image.vignetting", image.vignetting),
            ("camera.image.light_gradient", image.light_gradient),
        ] {
            if !(v.is_finite() && (0.0..1.0).contains(&v)) {
                return bad(field, v.to_string(), "must be a fraction in [0, 1)");
            }
        }
        if image.jpeg_quality > 100 {
            return bad(
                "camera.image.jpeg_quality",
                image.jpeg_quality.to_string(),
                "must be 1-100, or 0 for no compression",
            );
        }
        if let Some(d) = image.distortion.iter().find(|d| !d.is_finite() || d.abs() > 2.0) {
            return bad(
                "camera.image.distortion",
                d.to_string(),
                "each coefficient must be a number within ±2",
            );
        }
        if self.arm.step > self.arm.control_period {
            return bad(
                "arm.step",
                self.arm.step.to_string(),
                "must not exceed arm.control_period",
            );
        }
        if self.camera.horizontal_fov >= std::f64::consts::PI {
            return bad(
                "camera.horizontal_fov",
                self.camera.horizontal_fov.to_string(),
                "must be below π (180°)",
            );
        }
        if self.camera.width == 0 || self.camera.height == 0 {
            return bad(
                "camera.width/height",
                format!("{}x{}", self.camera.width, self.camera.height),
                "must be at least 1 pixel",
            );
        }
        if !(0.0..=1023.0).contains(&self.tactile.baseline_min)
            || !(self.tactile.baseline_min..=1023.0).contains(&self.tactile.baseline_max)
        {
            return bad(
                "tactile.baseline_min/baseline_max",
                format!("{} .. {}", self.tactile.baseline_min, self.tactile.baseline_max),
                "must satisfy 0 <= min <= max <= 1023 (10-bit counts)",
            );
        }
        if !(0.0..=1.0).contains(&self.arm.initial_stiffness) {
            return bad(
                "arm.initial_stiffness",
                self.arm.initial_stiffness.to_string(),
                "must be within 0..1",
            );
        }
        if !(0.0..=1.0).contains(&self.gripper.release_below) {
            return bad(
                "gripper.release_below",
                self.gripper.release_below.to_string(),
                "must be within 0..1",
            );
        }
        if let Err(e) = JointAngles(self.arm.initial_joints).check_limits(0.0) {
            return bad(
                "arm.initial_joints",
                format!("{:?}", self.arm.initial_joints),
                &e.to_string(),
            );
        }
        let vectors = [
            ("camera.position", self.camera.position),
            ("camera.look_at", self.camera.look_at),
            ("hand.cube_offset", self.hand.cube_offset),
            ("hand.gripper_centre", self.hand.gripper_centre),
        ];
        for (field, v) in vectors {
            if !v.iter().all(|x| x.is_finite()) {
                return bad(field, format!("{v:?}"), "must be finite numbers");
            }
        }
        if let Some(r) = self.hand.cube_rotvec {
            if !r.iter().all(|x| x.is_finite()) {
                return bad("hand.cube_rotvec", format!("{r:?}"), "must be finite numbers");
            }
        }
        let mut seen = std::collections::BTreeSet::new();
        for (i, c) in self.scene.cubes.iter().enumerate() {
            let field = format!("scene.cubes[{i}]");
            if c.id == softgrasp_hal::devices::HAND_CUBE_ID {
                return bad(&format!("{field}.id"), c.id.to_string(), "id 0 is the hand cube");
            }
            if !seen.insert(c.id) {
                return bad(&format!("{field}.id"), c.id.to_string(), "appears twice");
            }
            if !c.position.iter().chain(c.rotvec.iter()).all(|x| x.is_finite()) {
                return bad(
                    &field,
                    format!("{:?} {:?}", c.position, c.rotvec),
                    "must be finite numbers",
                );
            }
        }
        Ok(())
    }
}
