//! A rigid pose: position (metres) and orientation as a rotation vector (Rodrigues, radians), the form
//! ArUco pose estimation returns and the inverse model's inputs (ωx, ωy, ωz, Px, Py, Pz) take.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    /// Metres.
    pub position: [f64; 3],
    /// Rotation vector, radians; its norm is the angle, at most π.
    pub rotvec: [f64; 3],
}

impl Pose {
    pub fn new(position: [f64; 3], rotvec: [f64; 3]) -> Pose {
        Pose { position, rotvec }
    }

    pub fn position_vec(&self) -> Vector3<f64> {
        Vector3::from(self.position)
    }

    pub fn rotation(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_scaled_axis(Vector3::from(self.rotvec))
    }

    pub fn to_isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.position_vec()), self.rotation())
    }

    pub fn from_isometry(iso: &Isometry3<f64>) -> Pose {
        let p = iso.translation.vector;
        let r = iso.rotation.scaled_axis();
        Pose {
            position: [p.x, p.y, p.z],
            rotvec: [r.x, r.y, r.z],
        }
    }

    /// The six inverse-model inputs in the paper's order: ωx, ωy, ωz, Px, Py, Pz.
    pub fn features(&self) -> [f64; 6] {
        [
            self.rotvec[0],
            self.rotvec[1],
            self.rotvec[2],
            self.position[0],
            self.position[1],
            self.position[2],
        ]
    }

    pub fn distance_to(&self, other: &Pose) -> f64 {
        (self.position_vec() - other.position_vec()).norm()
    }

    /// Angle in radians between the two orientations.
    pub fn angle_to(&self, other: &Pose) -> f64 {
        self.rotation().angle_to(&other.rotation())
    }

    pub fn is_finite(&self) -> bool {
        self.position
            .iter()
            .chain(self.rotvec.iter())
            .all(|v| v.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn isometry_round_trip() {
        let p = Pose::new([0.1, -0.2, 0.7], [0.3, -1.0, 0.5]);
        let q = Pose::from_isometry(&p.to_isometry());
        assert!(p.distance_to(&q) < 1e-12 && p.angle_to(&q) < 1e-9);
    }
}
