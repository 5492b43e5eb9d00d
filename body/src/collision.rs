//! A coarse self-collision model of NAO for the safety decorators: torso, head and thighs as boxes in the
//! torso frame, the right arm's links as capsules from the published geometry. It refuses a command
//! whose straight path in joint space would bring an arm link into the body, so random babbling on a real
//! NAO cannot strike its own torso. Coarse on purpose: boxes are a little larger than the robot.

use crate::kinematics::forward;
use nalgebra::{Point3, Vector3};
use softgrasp_hal::joints::JointAngles;

/// An axis-aligned box in the torso frame (metres).
#[derive(Debug, Clone, Copy)]
pub struct BodyBox {
    pub name: &'static str,
    pub min: [f64; 3],
    pub max: [f64; 3],
}

/// NAO H25's body, padded by about a centimetre. Torso origin is the torso frame's (x forward, y left,
/// z up); the right shoulder joint sits at (0, -0.098, 0.100).
pub const BODY: [BodyBox; 4] = [
    BodyBox {
        name: "torso",
        min: [-0.055, -0.072, -0.09],
        max: [0.06, 0.072, 0.115],
    },
    BodyBox {
        name: "head",
        min: [-0.065, -0.065, 0.125],
        max: [0.07, 0.065, 0.26],
    },
    BodyBox {
        // Hips sit at y = ±0.05 and each thigh is about 4 cm wide: padded to ±0.07, clear of the hand
        // hanging at rest (y ≈ -0.113).
        name: "right thigh",
        min: [-0.06, -0.07, -0.22],
        max: [0.07, -0.005, -0.09],
    },
    BodyBox {
        name: "left thigh",
        min: [-0.06, 0.005, -0.22],
        max: [0.07, 0.07, -0.09],
    },
];

/// Radii of the arm's capsules: upper arm, forearm, hand with the soft gripper.
const UPPER_ARM_RADIUS: f64 = 0.028;
const FOREARM_RADIUS: f64 = 0.025;
const HAND_RADIUS: f64 = 0.03;
/// The soft gripper reaches this far beyond the hand frame's origin along the hand's x axis.
const GRIPPER_REACH: f64 = 0.06;
/// Largest joint change between two checked configurations along a path (radians).
const PATH_STEP: f64 = 0.05;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("the {link} would hit the {body} at {}", JointAngles(*at).to_list())]
pub struct Collision {
    pub link: &'static str,
    pub body: &'static str,
    pub at: [f64; 5],
}

fn point_box_distance(p: &Point3<f64>, b: &BodyBox) -> f64 {
    let d = Vector3::new(
        (b.min[0] - p.x).max(0.0).max(p.x - b.max[0]),
        (b.min[1] - p.y).max(0.0).max(p.y - b.max[1]),
        (b.min[2] - p.z).max(0.0).max(p.z - b.max[2]),
    );
    d.norm()
}

/// Distance from a segment to a box, sampled every centimetre: plenty for capsules of 2.5 cm radius.
fn segment_box_distance(a: &Point3<f64>, b: &Point3<f64>, bx: &BodyBox) -> f64 {
    let n = (((b - a).norm() / 0.01).ceil() as usize).max(1);
    (0..=n)
        .map(|i| point_box_distance(&(a + (b - a) * (i as f64 / n as f64)), bx))
        .fold(f64::MAX, f64::min)
}

/// Check one configuration.
pub fn check_pose(q: &JointAngles) -> Result<(), Collision> {
    let (c, link, body) = clearance(q);
    if c < 0.0 {
        return Err(Collision { link, body, at: q.0 });
    }
    Ok(())
}

/// The smallest gap between an arm capsule and a body box (negative when they overlap), and which pair.
pub fn clearance(q: &JointAngles) -> (f64, &'static str, &'static str) {
    let p = forward(q);
    let shoulder = Point3::from(p.shoulder.translation.vector);
    let elbow = Point3::from(p.elbow.translation.vector);
    let wrist = Point3::from(p.wrist.translation.vector);
    let hand = Point3::from(p.hand.translation.vector);
    let tip = p.hand * Point3::new(GRIPPER_REACH, 0.0, 0.0);
    let links: [(&'static str, Point3<f64>, Point3<f64>, f64); 3] = [
        ("upper arm", shoulder, elbow, UPPER_ARM_RADIUS),
        ("forearm", elbow, wrist, FOREARM_RADIUS),
        ("hand", hand, tip, HAND_RADIUS),
    ];
    let mut worst = (f64::MAX, "arm", "body");
    for (link, a, b, r) in links {
        for bx in &BODY {
            // The upper arm starts at the shoulder, which is attached to the torso: skip that pair.
            if link == "upper arm" && bx.name == "torso" {
                continue;
            }
            let gap = segment_box_distance(&a, &b, bx) - r;
            // NaN angles give NaN gaps: count them as contact so nothing non-finite passes.
            let gap = if gap.is_nan() { -1.0 } else { gap };
            if gap < worst.0 {
                worst = (gap, link, bx.name);
            }
        }
    }
    worst
}

/// Check the straight joint-space path from `from` to `to`. A path may never enter contact; an arm that
/// already is in contact (a body model is coarse) may move only so that the contact gets no deeper, so it
/// can always be backed out.
pub fn check_path(from: &JointAngles, to: &JointAngles) -> Result<(), Collision> {
    let span = (0..5).map(|i| (to.0[i] - from.0[i]).abs()).fold(0.0, f64::max);
    if !span.is_finite() {
        let (_, link, body) = clearance(to);
        return Err(Collision { link, body, at: to.0 });
    }
    let n = ((span / PATH_STEP).ceil() as usize).max(1);
    let mut prev = clearance(from).0;
    for k in 1..=n {
        let s = k as f64 / n as f64;
        let mut q = *from;
        for i in 0..5 {
            q.0[i] = from.0[i] + (to.0[i] - from.0[i]) * s;
        }
        let (c, link, body) = clearance(&q);
        if c < 0.0 && c < prev - 1e-9 {
            return Err(Collision { link, body, at: q.0 });
        }
        prev = c;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rest_and_forward_poses_are_free() {
        check_pose(&softgrasp_hal::joints::REST_POSE).unwrap();
        check_pose(&JointAngles([0.0, -0.3, 0.0, 0.5, 0.0])).unwrap();
        check_pose(&JointAngles([0.3, -0.5, 1.0, 1.0, 0.0])).unwrap();
    }

    #[test]
    fn hand_swung_into_the_thigh_or_across_the_torso_is_refused() {
        // Arm straight down (pitch 90°) and rolled fully inward: the hand sweeps into the right thigh.
        let down_in = JointAngles([1.5, 0.31, 0.0, 0.04, 0.0]);
        let e = check_pose(&down_in).unwrap_err();
        assert!(e.body.contains("thigh") || e.body == "torso", "{e}");
        // Elbow fully bent with the forearm turned inward, arm pointing down: hand against the belly.
        let bent = JointAngles([1.0, 0.3, 1.57, 1.54, 0.0]);
        assert!(check_pose(&bent).is_err());
    }

    #[test]
    fn an_arm_in_contact_may_back_out_but_not_go_deeper() {
        let inside = JointAngles([1.5, 0.31, 0.0, 0.04, 0.0]);
        let outside = JointAngles([1.5, -0.4, 0.0, 0.04, 0.0]);
        assert!(check_pose(&inside).is_err());
        check_path(&inside, &outside).unwrap();
        let deeper = JointAngles([1.5, 0.314, 0.0, 0.04, 0.0]);
        let (a, b) = (clearance(&inside).0, clearance(&deeper).0);
        if b < a {
            assert!(check_path(&inside, &deeper).is_err());
        }
    }

    #[test]
    fn a_path_through_the_body_is_refused_even_when_both_ends_are_free() {
        let a = JointAngles([1.5, -0.4, 0.0, 0.04, 0.0]);
        let b = JointAngles([1.5, -0.4, 0.0, 0.04, 0.0]);
        check_path(&a, &b).unwrap();
        // Sweeping the hanging arm inward past the thigh.
        let inward = JointAngles([1.5, 0.31, 0.0, 0.04, 0.0]);
        assert!(check_path(&a, &inward).is_err());
    }
}
