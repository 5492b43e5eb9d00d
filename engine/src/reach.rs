//! Reaching (paper, section V.A), the planning half: target pose -> IK net -> θ_desired -> Δθ =
//! θ_desired - θ_init -> per-joint modulation nets -> α ([`plan`]); the goal an arm can take at a position
//! ([`consistent_goal`]); the refinement's correction ([`corrected_goal`]); the camera's mean of several
//! frames ([`mean_pose`]). The job that moves the arm is [`crate::jobs::reach::ReachJob`].

use crate::dataset::IkSample;
use crate::error::EngineError;
use crate::joints::{JointAngles, LEARNED_JOINTS};
use crate::learned::{Learned, OutOfWorkspace};
use crate::motion::clamp_command;
use crate::pose::Pose;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Camera frames averaged for each observation of the result (the detector's noise is ~1 mm a frame).
pub const RESULT_FRAMES: usize = 25;

/// One planned move, as shown step by step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReachPlan {
    pub iteration: usize,
    pub goal: Pose,
    pub theta_init: [f64; 4],
    pub theta_desired: [f64; 4],
    pub delta: [f64; 4],
    pub alpha: [f64; 4],
    /// Distance of the goal to the nearest training sample (normalised IK input space).
    pub nearest_sample: f64,
    /// Position distance of the goal to that sample, m.
    pub nearest_sample_m: f64,
}

/// The plan for reaching `goal` from `start`, with the learned models only.
pub fn plan(
    learned: &Learned,
    goal: &Pose,
    start: &JointAngles,
    iteration: usize,
) -> Result<ReachPlan, EngineError> {
    let ik = learned.ik_net.as_ref().ok_or_else(|| {
        EngineError::NotReady("reach: no inverse model; babble ik and train ik first".into())
    })?;
    let features = goal.features();
    let out = ik.predict(&features);
    let mut desired = *start;
    for (j, v) in LEARNED_JOINTS.iter().zip(&out) {
        desired[*j] = *v;
    }
    clamp_command(&mut desired);
    let (nearest, index) = learned.workspace.nearest(ik, &features);
    let nearest_m = index
        .and_then(|i| learned.ik_data.get(i))
        .map(|s| s.pose.distance_to(goal))
        .unwrap_or(f64::INFINITY);
    let mut p = ReachPlan {
        iteration,
        goal: *goal,
        theta_init: [0.0; 4],
        theta_desired: [0.0; 4],
        delta: [0.0; 4],
        alpha: [0.0; 4],
        nearest_sample: nearest,
        nearest_sample_m: nearest_m,
    };
    for (i, j) in LEARNED_JOINTS.iter().enumerate() {
        p.theta_init[i] = start[*j];
        p.theta_desired[i] = desired[*j];
        p.delta[i] = desired[*j] - start[*j];
        p.alpha[i] = learned.alpha_for(i, p.delta[i]);
    }
    Ok(p)
}

/// Babbling samples around the current pose that [`consistent_goal`] fits its local model to.
pub const CONSISTENT_NEIGHBOURS: usize = 40;

/// A goal at `position` (camera frame) with an orientation the arm can actually hold there, learned from
/// the babbling data alone.
///
/// Why: four joints reach a 4-dimensional set of hand poses, so "this position with that orientation" is
/// usually not a pose the arm can take; the inverse model, trained only on poses the arm took, answers such
/// a goal with a compromise that can miss the position by centimetres (a 15 cm line at a fixed
/// orientation, or a tactile step sideways). Around the hand's current pose, the
/// [`CONSISTENT_NEIGHBOURS`] nearest babbling samples give a local linear model of how position and
/// orientation change with the joints (least squares, no kinematics); the joint change that moves the
/// position by the wanted amount with the least motion (ridge-regularised pseudo-inverse) then says how
/// the orientation changes with it. None when there is no model or too few samples.
pub fn consistent_goal(learned: &Learned, current: &Pose, position: [f64; 3]) -> Option<Pose> {
    use nalgebra::{DMatrix, DVector, Matrix3x4, Matrix4, UnitQuaternion, Vector4};
    let ik = learned.ik_net.as_ref()?;
    let idx = learned
        .workspace
        .k_nearest(ik, &current.features(), CONSISTENT_NEIGHBOURS);
    if idx.len() < 12 {
        return None;
    }
    let samples: Vec<&IkSample> = idx.iter().filter_map(|&i| learned.ik_data.get(i)).collect();
    let n = samples.len() as f64;
    let r0 = current.rotation();
    // Joints (4) and pose (position, orientation as a rotation vector relative to the current one).
    let theta = |s: &IkSample| Vector4::from(s.joints);
    let pose = |s: &IkSample| {
        let w = (r0.inverse() * s.pose.rotation()).scaled_axis();
        let p = s.pose.position_vec();
        DVector::from_vec(vec![p.x, p.y, p.z, w.x, w.y, w.z])
    };
    let theta_mean = samples.iter().map(|s| theta(s)).sum::<Vector4<f64>>() / n;
    let pose_mean = samples
        .iter()
        .map(|s| pose(s))
        .fold(DVector::zeros(6), |a, b| a + b)
        / n;
    // A = Y Θᵀ (Θ Θᵀ + εI)⁻¹: pose change per joint change.
    let mut tt = Matrix4::<f64>::zeros();
    let mut yt = DMatrix::<f64>::zeros(6, 4);
    for s in &samples {
        let dt = theta(s) - theta_mean;
        let dy = pose(s) - &pose_mean;
        tt += dt * dt.transpose();
        for r in 0..6 {
            for c in 0..4 {
                yt[(r, c)] += dy[r] * dt[c];
            }
        }
    }
    let eps = 1e-9 * tt.trace().max(1e-12);
    let inv = (tt + Matrix4::identity() * eps).try_inverse()?;
    let a = yt * DMatrix::from_column_slice(4, 4, inv.as_slice());
    let a_p = Matrix3x4::from_fn(|r, c| a[(r, c)]);
    let a_w = Matrix3x4::from_fn(|r, c| a[(r + 3, c)]);
    // Least joint motion that moves the position as wanted: Δθ = A_pᵀ (A_p A_pᵀ + λI)⁻¹ Δp.
    let dp = Vector3::from(position) - current.position_vec();
    let g = a_p * a_p.transpose();
    let lambda = 1e-6 * g.trace().max(1e-12);
    let dtheta = a_p.transpose() * (g + nalgebra::Matrix3::identity() * lambda).try_inverse()? * dp;
    let dw = a_w * dtheta;
    let r = r0 * UnitQuaternion::from_scaled_axis(dw);
    let rv = r.scaled_axis();
    let goal = Pose::new(position, [rv.x, rv.y, rv.z]);
    goal.is_finite().then_some(goal)
}

/// The trained-workspace check of a plan: `Ok(None)` inside; outside, an error (policy `Refuse`) or
/// the warning text (policy `Warn`). `what` names the goal in the message ("reach: target").
pub fn workspace_check(learned: &Learned, p: &ReachPlan, what: &str) -> Result<Option<String>, EngineError> {
    let radius = learned.workspace.radius(&learned.config);
    if p.nearest_sample <= radius {
        return Ok(None);
    }
    let [x, y, z] = p.goal.position;
    let msg = format!(
        "{what} [{x:.3}, {y:.3}, {z:.3}] m is outside the trained workspace: the nearest training sample \
         is {:.3} away in normalised input space (limit {:.3}), {:.1} cm in position",
        p.nearest_sample,
        radius,
        p.nearest_sample_m * 100.0
    );
    match learned.config.out_of_workspace {
        OutOfWorkspace::Refuse => Err(EngineError::Invalid(msg)),
        OutOfWorkspace::Warn => Ok(Some(msg)),
    }
}

/// `goal + (target - observed)`: positions add, rotations compose.
pub fn corrected_goal(goal: &Pose, target: &Pose, observed: &Pose) -> Pose {
    let p = goal.position_vec() + (target.position_vec() - observed.position_vec());
    let r = target.rotation() * observed.rotation().inverse() * goal.rotation();
    let rv = r.scaled_axis();
    Pose::new([p.x, p.y, p.z], [rv.x, rv.y, rv.z])
}

/// The standard error of the mean of the detections' positions (m): how far their mean may be from what
/// the detector would average to over many frames. 0 for fewer than two.
pub fn position_standard_error(poses: &[Pose]) -> f64 {
    let n = poses.len();
    if n < 2 {
        return 0.0;
    }
    let mean = poses.iter().map(|p| p.position_vec()).sum::<Vector3<f64>>() / n as f64;
    let ss: f64 = poses
        .iter()
        .map(|p| (p.position_vec() - mean).norm_squared())
        .sum();
    (ss / (n * (n - 1)) as f64).sqrt()
}

/// Mean of several detections of one cube: positions averaged, rotations averaged in the tangent space
/// of the first (they differ by the detector's noise, a fraction of a degree).
pub fn mean_pose(poses: &[Pose]) -> Option<Pose> {
    let first = poses.first()?;
    let n = poses.len() as f64;
    let mut p = Vector3::zeros();
    let mut w = Vector3::zeros();
    let r0 = first.rotation();
    for q in poses {
        p += q.position_vec() / n;
        w += (r0.inverse() * q.rotation()).scaled_axis() / n;
    }
    let r = r0 * nalgebra::UnitQuaternion::from_scaled_axis(w);
    let rv = r.scaled_axis();
    Some(Pose::new([p.x, p.y, p.z], [rv.x, rv.y, rv.z]))
}

/// The earliest time an image newer than one taken at `t` can have: the next representable clock value
/// (images are stamped at distinct times, a control period or a frame apart).
pub fn next_after(t: f64) -> f64 {
    t + (t.abs() * f64::EPSILON).max(1e-9)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn correction_moves_the_goal_by_the_remaining_error() {
        let target = Pose::new([0.1, 0.0, 0.6], [0.0, 0.2, 0.0]);
        let observed = Pose::new([0.11, -0.01, 0.6], [0.0, 0.25, 0.0]);
        let g = corrected_goal(&target, &target, &observed);
        assert!((g.position[0] - 0.09).abs() < 1e-12 && (g.position[1] - 0.01).abs() < 1e-12);
        assert!((g.rotvec[1] - 0.15).abs() < 1e-9, "{:?}", g.rotvec);
    }

    #[test]
    fn mean_pose_averages_positions_and_rotations() {
        let a = Pose::new([0.0, 0.0, 1.0], [0.0, 0.0, 0.1]);
        let b = Pose::new([0.2, 0.0, 1.0], [0.0, 0.0, 0.3]);
        let m = mean_pose(&[a, b]).unwrap();
        assert!((m.position[0] - 0.1).abs() < 1e-12);
        assert!((m.rotvec[2] - 0.2).abs() < 1e-9);
        assert!(mean_pose(&[]).is_none());
    }
}
