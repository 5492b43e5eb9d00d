//! Forward kinematics of NAO's right arm from the published link lengths and joint axes
//! (`shared/reference/nao-right-arm.md`). The link lengths are facts only the simulator may know: the
//! learners never see them, so they live here and nowhere else.
//!
//! Torso frame: x forward, y left, z up, origin at the torso. The chain, each joint's frame placed at its
//! origin from the previous frame and rotated about its axis:
//!
//! ```text
//! T_hand = Trans(0, -0.098, 0.100) · Ry(RShoulderPitch) · Rz(RShoulderRoll)
//!        · Trans(0.105, -0.015, 0) · Rx(RElbowYaw) · Rz(RElbowRoll)
//!        · Trans(0.05595, 0, 0) · Rx(RWristYaw)
//!        · Trans(0.05775, 0, -0.01231)
//! ```
//!
//! At the zero pose every rotation is the identity, so the arm points straight forward (+x) and the hand
//! frame is parallel to the torso frame. A positive RShoulderPitch turns the arm down (Ry(+θ) takes +x
//! towards -z); a negative RShoulderRoll swings it outwards (-y); a positive RElbowRoll bends the forearm
//! inwards (+y).
//!
//! On the hand sit two simulator-only points: the hand cube (the ArUco cube the camera tracks, id
//! [`softgrasp_hal::devices::HAND_CUBE_ID`]) and the gripper centre (where a grasped object sits). Their offsets in
//! the hand frame are a [`HandMount`].

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use softgrasp_hal::joints::{Joint, JointAngles};

/// Shoulder offset from the torso origin along -y (right), metres.
pub const SHOULDER_OFFSET_Y: f64 = 0.098;
/// Shoulder offset from the torso origin along +z, metres.
pub const SHOULDER_OFFSET_Z: f64 = 0.100;
/// Shoulder to elbow along the upper arm, metres.
pub const UPPER_ARM_LENGTH: f64 = 0.105;
/// Elbow offset along -y from the upper arm's axis, metres.
pub const ELBOW_OFFSET_Y: f64 = 0.015;
/// Elbow to wrist along the forearm, metres.
pub const LOWER_ARM_LENGTH: f64 = 0.05595;
/// Wrist to hand frame along the hand's x, metres.
pub const HAND_OFFSET_X: f64 = 0.05775;
/// Wrist to hand frame along the hand's -z, metres.
pub const HAND_OFFSET_Z: f64 = 0.01231;

/// The joint ranges the learners babble in (and that the hand cube's frame is tuned for, see
/// [`HandMount::centre_aligned_rotation`]), radians, chain order. RWristYaw stays at 0.
pub const TRAINED_WORKSPACE: [(f64, f64); 5] =
    [(-0.6, 1.2), (-1.0, 0.2), (-0.2, 2.0), (0.2, 1.5), (0.0, 0.0)];

/// The middle of [`TRAINED_WORKSPACE`].
pub fn workspace_centre() -> JointAngles {
    JointAngles(TRAINED_WORKSPACE.map(|(lo, hi)| 0.5 * (lo + hi)))
}

/// Where the hand cube and the gripper centre sit on the hand, in the hand frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandMount {
    /// Hand frame -> hand cube frame.
    pub hand_from_cube: Isometry3<f64>,
    /// The gripper centre (grasp point), hand frame, metres.
    pub gripper_centre: Point3<f64>,
}

/// Default hand cube centre in the hand frame: on the back (top) of the hand, 3.5 cm above the hand
/// frame's origin and 1 cm behind it, clear of the gripper's fingers.
pub const DEFAULT_CUBE_OFFSET: [f64; 3] = [-0.01, 0.0, 0.035];
/// Default gripper centre in the hand frame: 5 cm beyond the hand frame along the hand's x, between the
/// four soft fingers.
pub const DEFAULT_GRIPPER_CENTRE: [f64; 3] = [0.05, 0.0, 0.0];

impl HandMount {
    /// A mount whose cube frame is the hand frame turned by `cube_rotation`.
    pub fn new(cube_offset: [f64; 3], cube_rotation: UnitQuaternion<f64>, gripper_centre: [f64; 3]) -> Self {
        HandMount {
            hand_from_cube: Isometry3::from_parts(
                Translation3::from(Vector3::from(cube_offset)),
                cube_rotation,
            ),
            gripper_centre: Point3::from(gripper_centre),
        }
    }

    /// The cube rotation (in the hand frame) that makes the cube read as the identity orientation in a
    /// camera with rotation `torso_from_camera` when the arm is at [`workspace_centre`].
    ///
    /// Why: the camera reports orientations as rotation vectors, which wrap at an angle of π (a rotation
    /// by π - ε about n and one by π - ε about -n are neighbours in space but far apart as vectors). The
    /// inverse model regresses on those vectors, so the hand cube's frame is chosen to put the middle of
    /// the trained workspace at the identity: over the whole workspace the rotation vector's norm then
    /// stays well below π (a test samples the workspace and checks it stays below 2.6 rad).
    pub fn centre_aligned_rotation(torso_from_camera: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        let hand = forward_chain(&workspace_centre()).hand.rotation;
        // camera_from_cube = camera_from_torso · torso_from_hand · hand_from_cube = I
        //   => hand_from_cube = hand_from_torso · torso_from_camera
        hand.inverse() * torso_from_camera
    }
}

/// Every frame of the arm at one set of joint angles, in the torso frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmPoses {
    /// RShoulderPitch/RShoulderRoll frame (after both rotations).
    pub shoulder: Isometry3<f64>,
    /// RElbowYaw/RElbowRoll frame (after both rotations).
    pub elbow: Isometry3<f64>,
    /// RWristYaw frame (after its rotation).
    pub wrist: Isometry3<f64>,
    /// The hand frame: the published hand offset from the wrist.
    pub hand: Isometry3<f64>,
    /// The hand cube's frame (its centre, axes as the [`HandMount`] says).
    pub hand_cube: Isometry3<f64>,
    /// The gripper centre.
    pub gripper_centre: Point3<f64>,
}

fn rot(axis: Vector3<f64>, angle: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_scaled_axis(axis * angle),
    )
}

fn trans(x: f64, y: f64, z: f64) -> Isometry3<f64> {
    Isometry3::translation(x, y, z)
}

/// The chain without a mount (hand cube and gripper centre at the hand frame's origin).
fn forward_chain(q: &JointAngles) -> ArmPoses {
    let (x, y, z) = (Vector3::x(), Vector3::y(), Vector3::z());
    let shoulder = trans(0.0, -SHOULDER_OFFSET_Y, SHOULDER_OFFSET_Z)
        * rot(y, q[Joint::RShoulderPitch])
        * rot(z, q[Joint::RShoulderRoll]);
    let elbow = shoulder
        * trans(UPPER_ARM_LENGTH, -ELBOW_OFFSET_Y, 0.0)
        * rot(x, q[Joint::RElbowYaw])
        * rot(z, q[Joint::RElbowRoll]);
    let wrist = elbow * trans(LOWER_ARM_LENGTH, 0.0, 0.0) * rot(x, q[Joint::RWristYaw]);
    let hand = wrist * trans(HAND_OFFSET_X, 0.0, -HAND_OFFSET_Z);
    ArmPoses {
        shoulder,
        elbow,
        wrist,
        hand,
        hand_cube: hand,
        gripper_centre: hand * Point3::origin(),
    }
}

/// Forward kinematics of the chain alone: the hand cube and the gripper centre are put at the hand
/// frame (what the self-collision check needs; [`forward_with`] places them for a mount).
pub fn forward(q: &JointAngles) -> ArmPoses {
    forward_chain(q)
}

/// Forward kinematics with a given [`HandMount`].
pub fn forward_with(q: &JointAngles, mount: &HandMount) -> ArmPoses {
    let mut poses = forward_chain(q);
    poses.hand_cube = poses.hand * mount.hand_from_cube;
    poses.gripper_centre = poses.hand * mount.gripper_centre;
    poses
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn q(a: [f64; 5]) -> JointAngles {
        JointAngles(a)
    }

    fn assert_point(what: &str, got: Vector3<f64>, want: [f64; 3]) {
        let want = Vector3::from(want);
        assert!(
            (got - want).norm() < 1e-9,
            "{what}: got {got:?}, derived by hand {want:?}"
        );
    }

    fn hand(a: [f64; 5]) -> Vector3<f64> {
        forward(&q(a)).hand.translation.vector
    }

    // Shorthands for the hand derivations below (metres).
    const SY: f64 = 0.098; // ShoulderOffsetY
    const SZ: f64 = 0.100; // ShoulderOffsetZ
    const UA: f64 = 0.105; // UpperArmLength
    const EY: f64 = 0.015; // ElbowOffsetY
    const LA: f64 = 0.05595; // LowerArmLength
    const HX: f64 = 0.05775; // HandOffsetX
    const HZ: f64 = 0.01231; // HandOffsetZ

    #[test]
    fn zero_pose_puts_the_hand_where_the_published_offsets_say() {
        // 1. Zero pose: no rotation, every offset adds up along the torso axes:
        //    x = 0.105 + 0.05595 + 0.05775 = 0.2187, y = -0.098 - 0.015 = -0.113, z = 0.100 - 0.01231.
        assert_point("hand", hand([0.0; 5]), [UA + LA + HX, -SY - EY, SZ - HZ]);
        assert_point("hand", hand([0.0; 5]), [0.2187, -0.113, 0.08769]);
        let p = forward(&JointAngles::ZERO);
        assert_point("elbow", p.elbow.translation.vector, [UA, -SY - EY, SZ]);
        assert_point("wrist", p.wrist.translation.vector, [UA + LA, -SY - EY, SZ]);
        assert!(
            p.hand.rotation.angle() < 1e-12,
            "hand frame parallel to the torso at zero"
        );
    }

    #[test]
    fn shoulder_pitch_and_roll_swing_the_whole_arm() {
        // 2. ShoulderPitch = π/2: Ry(π/2) maps (x, y, z) -> (z, y, -x). Everything after the shoulder,
        //    the vector (UA + LA + HX, -EY, -HZ) from the shoulder, becomes (-HZ, -EY, -(UA + LA + HX)):
        //    the arm points straight down.
        assert_point(
            "pitch +π/2",
            hand([FRAC_PI_2, 0.0, 0.0, 0.0, 0.0]),
            [-HZ, -SY - EY, SZ - (UA + LA + HX)],
        );
        // 3. ShoulderPitch = -π/2: Ry(-π/2) maps (x, y, z) -> (-z, y, x): the arm points straight up.
        assert_point(
            "pitch -π/2",
            hand([-FRAC_PI_2, 0.0, 0.0, 0.0, 0.0]),
            [HZ, -SY - EY, SZ + UA + LA + HX],
        );
        // 4. ShoulderRoll = -π/2 (beyond the published -76°, but the geometry holds): Rz(-π/2) maps
        //    (x, y, z) -> (y, -x, z). The shoulder-relative vector (UA + LA + HX, -EY, -HZ) becomes
        //    (-EY, -(UA + LA + HX), -HZ): the arm points out to the right.
        assert_point(
            "roll -π/2",
            hand([0.0, -FRAC_PI_2, 0.0, 0.0, 0.0]),
            [-EY, -SY - (UA + LA + HX), SZ - HZ],
        );
        // 5. ShoulderPitch = π (beyond the limits, geometry only): Ry(π) maps (x, y, z) -> (-x, y, -z):
        //    the arm points backwards and the hand offset z flips up.
        assert_point(
            "pitch π",
            hand([std::f64::consts::PI, 0.0, 0.0, 0.0, 0.0]),
            [-(UA + LA + HX), -SY - EY, SZ + HZ],
        );
    }

    #[test]
    fn elbow_and_wrist_turn_the_forearm() {
        // 6. ElbowRoll = π/2: the forearm turns about the elbow's z by +90°, Rz maps (x, y, z) ->
        //    (-y, x, z). Elbow at (UA, -SY - EY, SZ); the elbow-relative vector (LA + HX, 0, -HZ) becomes
        //    (0, LA + HX, -HZ): the forearm points inwards (+y).
        assert_point(
            "elbow roll π/2",
            hand([0.0, 0.0, 0.0, FRAC_PI_2, 0.0]),
            [UA, -SY - EY + LA + HX, SZ - HZ],
        );
        // 7. ElbowYaw = π/2 alone: rotating about the forearm's own axis (x) only moves the hand offset
        //    -HZ: Rx(π/2) maps (x, y, z) -> (x, -z, y), so (LA + HX, 0, -HZ) -> (LA + HX, HZ, 0).
        assert_point(
            "elbow yaw π/2",
            hand([0.0, 0.0, FRAC_PI_2, 0.0, 0.0]),
            [UA + LA + HX, -SY - EY + HZ, SZ],
        );
        // 8. ElbowYaw = π/2 then ElbowRoll = π/2: Rx(π/2)·Rz(π/2) maps the forearm's x to
        //    Rx(π/2)(0, 1, 0) = (0, 0, 1): the forearm points up. The wrist-relative hand offset
        //    (HX, 0, -HZ): Rz(π/2) gives (0, HX, -HZ), then Rx(π/2) gives (0, HZ, HX). So the hand sits at
        //    elbow + (0, 0, LA) + (0, HZ, HX).
        assert_point(
            "elbow yaw π/2 + roll π/2",
            hand([0.0, 0.0, FRAC_PI_2, FRAC_PI_2, 0.0]),
            [UA, -SY - EY + HZ, SZ + LA + HX],
        );
        // 9. WristYaw = π/2: turns the hand offset about the hand's x: (HX, 0, -HZ) -> (HX, HZ, 0).
        assert_point(
            "wrist yaw π/2",
            hand([0.0, 0.0, 0.0, 0.0, FRAC_PI_2]),
            [UA + LA + HX, -SY - EY + HZ, SZ],
        );
        // 10. WristYaw = -π/2: (HX, 0, -HZ) -> Rx(-π/2) maps (x, y, z) -> (x, z, -y) -> (HX, -HZ, 0).
        assert_point(
            "wrist yaw -π/2",
            hand([0.0, 0.0, 0.0, 0.0, -FRAC_PI_2]),
            [UA + LA + HX, -SY - EY - HZ, SZ],
        );
    }

    #[test]
    fn combined_poses_derived_by_hand() {
        // 11. ShoulderPitch = π/2 (arm down), ElbowRoll = π/2: in the shoulder frame the arm would be as
        //     in case 6 (elbow-relative (0, LA + HX, -HZ) after (UA, -EY, 0)), i.e. shoulder-relative
        //     (UA, -EY + LA + HX, -HZ). Ry(π/2) maps (x, y, z) -> (z, y, -x): (-HZ, -EY + LA + HX, -UA).
        assert_point(
            "pitch π/2 + elbow roll π/2",
            hand([FRAC_PI_2, 0.0, 0.0, FRAC_PI_2, 0.0]),
            [-HZ, -SY - EY + LA + HX, SZ - UA],
        );
        // 12. ShoulderRoll = -π/2 then ElbowRoll = π/2: shoulder-relative as in case 11 before the
        //     shoulder rotation, (UA, -EY + LA + HX, -HZ); Rz(-π/2) maps (x, y, z) -> (y, -x, z):
        //     (-EY + LA + HX, -UA, -HZ). The forearm swings back forwards.
        assert_point(
            "roll -π/2 + elbow roll π/2",
            hand([0.0, -FRAC_PI_2, 0.0, FRAC_PI_2, 0.0]),
            [-EY + LA + HX, -SY - UA, SZ - HZ],
        );
        // 13. ShoulderPitch = π/6 (30° down): the zero-pose shoulder-relative vector (UA + LA + HX, -EY,
        //     -HZ) under Ry(π/6) = (x cos + z sin, y, -x sin + z cos) with cos = √3/2, sin = 1/2.
        let (c, s) = (3f64.sqrt() / 2.0, 0.5);
        let l = UA + LA + HX;
        assert_point(
            "pitch π/6",
            hand([std::f64::consts::FRAC_PI_6, 0.0, 0.0, 0.0, 0.0]),
            [l * c - HZ * s, -SY - EY, SZ - l * s - HZ * c],
        );
    }

    #[test]
    fn mount_points_follow_the_hand() {
        // At the zero pose the hand frame is the torso frame shifted, so the gripper centre is 5 cm
        // further forward and the cube centre offsets add directly.
        let mount = HandMount::new([0.01, 0.02, 0.03], UnitQuaternion::identity(), [0.05, 0.0, 0.0]);
        let p = forward_with(&JointAngles::ZERO, &mount);
        assert_point(
            "gripper",
            p.gripper_centre.coords,
            [UA + LA + HX + 0.05, -SY - EY, SZ - HZ],
        );
        assert_point(
            "cube",
            p.hand_cube.translation.vector,
            [UA + LA + HX + 0.01, -SY - EY + 0.02, SZ - HZ + 0.03],
        );
        // Arm down (pitch π/2): the hand's x points down, so the gripper centre is 5 cm lower.
        let p = forward_with(&q([FRAC_PI_2, 0.0, 0.0, 0.0, 0.0]), &mount);
        assert_point(
            "gripper down",
            p.gripper_centre.coords,
            [-HZ, -SY - EY, SZ - (UA + LA + HX) - 0.05],
        );
    }
}
