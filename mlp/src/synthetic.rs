//! Synthetic data of the inverse model's shape, for tests and benchmarks of the learning code on its own:
//! a NAO-like right arm (the published chain of `shared/reference/nao-right-arm.md`, first four joints)
//! maps joint angles to the hand's pose; the samples are (ωx, ωy, ωz, Px, Py, Pz) -> four angles, like
//! the babbling data set, without camera noise. The real babbling data come from the simulator and its
//! camera; this module only gives the trainer a smooth function of the same shape and difficulty.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The default babbling ranges (rad) of ShoulderPitch, ShoulderRoll, ElbowYaw, ElbowRoll.
pub const BABBLING_RANGES: [(f64, f64); 4] = [(-0.6, 1.2), (-1.0, 0.2), (-0.2, 2.0), (0.2, 1.5)];

/// Hand pose in the torso frame for the four joint angles (WristYaw = 0).
pub fn hand_pose(theta: &[f64; 4]) -> Isometry3<f64> {
    let rot =
        |axis: Vector3<f64>, a: f64| UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), a);
    let (x, y, z) = (Vector3::x(), Vector3::y(), Vector3::z());
    let shoulder = Isometry3::from_parts(Translation3::new(0.0, -0.098, 0.100), rot(y, theta[0]));
    let roll = Isometry3::from_parts(Translation3::identity(), rot(z, theta[1]));
    let elbow_yaw = Isometry3::from_parts(Translation3::new(0.105, -0.015, 0.0), rot(x, theta[2]));
    let elbow_roll = Isometry3::from_parts(Translation3::identity(), rot(z, theta[3]));
    let wrist = Isometry3::from_parts(Translation3::new(0.05595, 0.0, 0.0), UnitQuaternion::identity());
    let hand = Isometry3::from_parts(
        Translation3::new(0.05775, 0.0, -0.01231),
        UnitQuaternion::identity(),
    );
    shoulder * roll * elbow_yaw * elbow_roll * wrist * hand
}

/// The inverse-model input for a pose: orientation as the rotation vector relative to the pose at the
/// centre of the babbling ranges (so it stays far from the wrap at π), then the position (m).
pub fn pose_features(pose: &Isometry3<f64>) -> [f64; 6] {
    let centre: [f64; 4] = std::array::from_fn(|j| 0.5 * (BABBLING_RANGES[j].0 + BABBLING_RANGES[j].1));
    let reference = hand_pose(&centre).rotation;
    let w = (reference.inverse() * pose.rotation).scaled_axis();
    let p = pose.translation.vector;
    [w.x, w.y, w.z, p.x, p.y, p.z]
}

/// `n` seeded samples: inputs (6 pose features) and targets (4 angles) drawn uniformly in the babbling
/// ranges.
pub fn inverse_model_samples(n: usize, seed: u64) -> (Vec<[f64; 6]>, Vec<[f64; 4]>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut xs = Vec::with_capacity(n);
    let mut ys = Vec::with_capacity(n);
    for _ in 0..n {
        let theta: [f64; 4] =
            std::array::from_fn(|j| rng.random_range(BABBLING_RANGES[j].0..BABBLING_RANGES[j].1));
        xs.push(pose_features(&hand_pose(&theta)));
        ys.push(theta);
    }
    (xs, ys)
}
