//! Shared helpers of the camera tests: the test camera, random cube poses, error statistics.
#![allow(dead_code)]

pub mod live;

use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use softgrasp_camera::{CubeSet, Intrinsics};
use softgrasp_hal::Pose;

/// What to do when the venv's python has no cv2 (softgrasp_testkit::python finds the python).
pub const VENV_HELP: &str = "run scripts/install-deps.sh at the workspace root (it makes .venv with \
                             opencv-contrib-python-headless>=4.7 and numpy), or set SOFTGRASP_PYTHON";

/// A 640x480 camera with a 60 degree horizontal field of view (fx = 554 px).
pub fn camera() -> Intrinsics {
    let f = 320.0 / (30f64.to_radians()).tan();
    Intrinsics::pinhole(640, 480, f)
}

pub fn cubes() -> CubeSet {
    CubeSet::builtin()
}

/// `n` random cube poses around 80 cm in front of the camera, uniformly random orientation.
pub fn random_poses(n: usize, seed: u64) -> Vec<Pose> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let p = [
                rng.random_range(-0.12..0.12),
                rng.random_range(-0.08..0.08),
                rng.random_range(0.75..0.85),
            ];
            // Uniform rotation: a normalised 4-D Gaussian.
            let q = loop {
                let v: [f64; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
                let n2: f64 = v.iter().map(|x| x * x).sum();
                if n2 > 1e-3 && n2 <= 1.0 {
                    break UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(v[0], v[1], v[2], v[3]));
                }
            };
            let r = q.scaled_axis();
            Pose::new(p, [r.x, r.y, r.z])
        })
        .collect()
}

pub fn rotation(axis: [f64; 3], deg: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(
        &nalgebra::Unit::new_normalize(Vector3::from(axis)),
        deg.to_radians(),
    )
}

pub fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    if s.is_empty() {
        return f64::NAN;
    }
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

pub fn percentile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    if s.is_empty() {
        return f64::NAN;
    }
    s[((s.len() - 1) as f64 * q).round() as usize]
}
