//! The frame tree the 3D panel orbits around: the arm's links from the measured joint angles and NAO's
//! published dimensions ([`softgrasp_body`]), the camera placed in the torso frame by a display-only
//! registration, and the cubes in the camera frame where the detections say.
//!
//! Nothing here feeds the engine: the engine learns without a kinematic model or a hand-eye calibration,
//! and the crate graph keeps it so (`engine` does not depend on `body` or on this crate).

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};
use softgrasp_body::kinematics::{self, ArmPoses};
use softgrasp_hal::joints::JointAngles;

/// The root of the tree: NAO's torso frame (x forward, y left, z up).
pub const TORSO: &str = "torso";
pub const CAMERA: &str = "camera";
pub const SHOULDER: &str = "r_shoulder";
pub const ELBOW: &str = "r_elbow";
pub const WRIST: &str = "r_wrist";
pub const HAND: &str = "r_hand";
/// The gripper frame of the tactile layout: origin at the gripper centre, axes those of the hand.
pub const GRIPPER: &str = "gripper";
/// The hand cube as the camera sees it.
pub const HAND_CUBE: &str = "hand_cube";

/// The frame of cube `id` as seen by the camera.
pub fn cube_frame(id: u32) -> String {
    if id == softgrasp_hal::devices::HAND_CUBE_ID {
        HAND_CUBE.to_string()
    } else {
        format!("cube_{id}")
    }
}

/// (parent, child, parent_from_child) of every arm link at joint angles `q`, torso first.
pub fn arm_links(
    q: &JointAngles,
    gripper_centre: [f64; 3],
) -> [(&'static str, &'static str, Isometry3<f64>); 5] {
    let p: ArmPoses = kinematics::forward(q);
    [
        (TORSO, SHOULDER, p.shoulder),
        (SHOULDER, ELBOW, p.shoulder.inverse() * p.elbow),
        (ELBOW, WRIST, p.elbow.inverse() * p.wrist),
        (WRIST, HAND, p.wrist.inverse() * p.hand),
        (
            HAND,
            GRIPPER,
            Isometry3::translation(gripper_centre[0], gripper_centre[1], gripper_centre[2]),
        ),
    ]
}

/// The hand cube's centre in the torso frame at `q`, with the cube `offset` (hand frame, metres).
pub fn hand_cube_in_torso(q: &JointAngles, offset: [f64; 3]) -> Vector3<f64> {
    (kinematics::forward(q).hand * Point3::from(offset)).coords
}

/// A pose from a recorded `{position, rotvec}` (camera frame, metres / rotation vector).
pub fn isometry(position: [f64; 3], rotvec: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(Vector3::from(position)),
        UnitQuaternion::from_scaled_axis(Vector3::from(rotvec)),
    )
}

/// Least-squares `torso_from_camera` from pairs of the hand cube's centre in both frames (the arm's
/// forward kinematics, the camera's detection): for display only, so the camera's cubes and the arm
/// share one 3D scene. Kept pairs are at least [`Registration::MIN_SPACING`] apart, the newest replacing
/// the oldest beyond [`Registration::MAX_PAIRS`].
#[derive(Debug, Default, Clone)]
pub struct Registration {
    /// (torso, camera) positions of the hand cube.
    pairs: Vec<(Vector3<f64>, Vector3<f64>)>,
    next: usize,
    estimate: Option<Isometry3<f64>>,
}

impl Registration {
    pub const MAX_PAIRS: usize = 200;
    /// Metres between kept pairs (in the torso frame): near-duplicates only weigh one spot more.
    pub const MIN_SPACING: f64 = 0.01;
    /// Pairs needed, spread over a plane at least, before there is an estimate.
    pub const MIN_PAIRS: usize = 6;

    /// Add a pair; true when the estimate changed.
    pub fn add(&mut self, torso: Vector3<f64>, camera: Vector3<f64>) -> bool {
        if !(torso.iter().chain(camera.iter()).all(|v| v.is_finite())) {
            return false;
        }
        if self
            .pairs
            .iter()
            .any(|(t, _)| (t - torso).norm() < Self::MIN_SPACING)
        {
            return false;
        }
        if self.pairs.len() < Self::MAX_PAIRS {
            self.pairs.push((torso, camera));
        } else {
            self.pairs[self.next] = (torso, camera);
            self.next = (self.next + 1) % Self::MAX_PAIRS;
        }
        let e = kabsch(&self.pairs);
        let changed = e.is_some();
        if e.is_some() {
            self.estimate = e;
        }
        changed
    }

    pub fn estimate(&self) -> Option<Isometry3<f64>> {
        self.estimate
    }

    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }
}

/// The rigid transform T minimising Σ |t_i - T c_i|² over (t_i, c_i) pairs (Kabsch), or None when the
/// points do not span a plane (a line or a point leaves a rotation free).
fn kabsch(pairs: &[(Vector3<f64>, Vector3<f64>)]) -> Option<Isometry3<f64>> {
    if pairs.len() < Registration::MIN_PAIRS {
        return None;
    }
    let n = pairs.len() as f64;
    let mt = pairs.iter().map(|(t, _)| t).sum::<Vector3<f64>>() / n;
    let mc = pairs.iter().map(|(_, c)| c).sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (t, c) in pairs {
        h += (c - mc) * (t - mt).transpose();
    }
    let svd = h.svd(true, true);
    let mut s = svd.singular_values;
    s.as_mut_slice().sort_by(|a, b| b.total_cmp(a));
    // Second singular value: spread (m²) across the second direction. 1 cm over the pairs is plenty.
    if s[1] < 1e-4 {
        return None;
    }
    let (u, v_t) = (svd.u?, svd.v_t?);
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let rot = UnitQuaternion::from_matrix(&r);
    let t = mt - rot * mc;
    Some(Isometry3::from_parts(Translation3::from(t), rot))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn registration_recovers_a_known_camera_placement() {
        let truth = Isometry3::from_parts(
            Translation3::new(0.1, -0.05, 0.4),
            UnitQuaternion::from_euler_angles(-2.0, 0.3, 1.1),
        );
        let mut r = Registration::default();
        for i in 0..40 {
            let t = Vector3::new(
                0.1 + 0.01 * (i % 7) as f64,
                -0.1 - 0.013 * (i % 5) as f64,
                0.02 * (i % 3) as f64,
            );
            r.add(t, (truth.inverse() * Point3::from(t)).coords);
        }
        let e = r.estimate().expect("an estimate from 40 spread pairs");
        assert!(
            (e.translation.vector - truth.translation.vector).norm() < 1e-9,
            "{e:?}"
        );
        assert!(e.rotation.angle_to(&truth.rotation) < 1e-9, "{e:?}");
    }

    #[test]
    fn collinear_pairs_give_no_estimate() {
        let mut r = Registration::default();
        for i in 0..20 {
            let t = Vector3::new(0.02 * i as f64, 0.0, 0.0);
            r.add(t, t);
        }
        assert!(r.estimate().is_none());
    }

    #[test]
    fn link_chain_composes_to_the_body_models_hand() {
        let q = JointAngles([0.3, -0.4, 0.9, 0.85, 0.1]);
        let links = arm_links(&q, [0.05, 0.0, 0.0]);
        let hand = links[..4]
            .iter()
            .fold(Isometry3::identity(), |acc, (_, _, t)| acc * t);
        let want = kinematics::forward(&q).hand;
        assert!((hand.translation.vector - want.translation.vector).norm() < 1e-12);
        assert!(hand.rotation.angle_to(&want.rotation) < 1e-12);
    }
}
