//! `eval camera`: how far one frame's hand-cube pose is from the truth, over random arm poses, through
//! the camera an evaluation uses (the simulator's ideal one, or rendered webcam images detected with
//! OpenCV). The figure of issue 18 [real-images]: median position error over 60 poses at 0.5-0.9 m.

use crate::{draw_visible, random_joints, sim_engine_with_camera, CameraFactory};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use softgrasp_engine::learned::Learned;
use softgrasp_hal::devices::HAND_CUBE_ID;
use softgrasp_sim::SimConfig;

/// Distances from the camera the poses are drawn at (metres): where the hand works.
pub const DISTANCE_RANGE: (f64, f64) = (0.5, 0.9);
/// A detection further than this from the truth is a gross error (a flipped face, a misread marker),
/// counted apart from the scatter (metres).
pub const GROSS_ERROR: f64 = 0.02;

/// One pose: the truth and what the camera made of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraTrial {
    pub trial: usize,
    pub joints: [f64; 5],
    pub distance_m: f64,
    /// None when the camera did not report the hand cube.
    pub position_error_mm: Option<f64>,
    pub orientation_error_deg: Option<f64>,
    /// The detector flagged the pose as ambiguous (a second pose fits the face as well).
    pub ambiguous: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraSummary {
    pub poses: usize,
    pub seen: usize,
    pub gross: usize,
    pub ambiguous: usize,
    /// Over the poses seen, gross errors included.
    pub position_median_mm: Option<f64>,
    pub position_p90_mm: Option<f64>,
    pub orientation_median_deg: Option<f64>,
    pub orientation_p90_deg: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraReport {
    pub seed: u64,
    pub summary: CameraSummary,
    pub trials: Vec<CameraTrial>,
}

fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted.get(i).copied()
}

/// `poses` random arm poses inside the default babbling ranges where the simulator says the camera
/// sees the hand cube at [`DISTANCE_RANGE`]; one observation each through `camera` (None: the
/// simulator's ideal camera), against the world's truth.
pub fn eval_camera(
    config: &SimConfig,
    seed: u64,
    camera: Option<&CameraFactory>,
    poses: usize,
    on_trial: &mut dyn FnMut(&CameraTrial),
) -> Result<CameraReport, String> {
    let (mut engine, handle) = sim_engine_with_camera(config, seed, camera);
    let learned = Learned::default();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x00ca_3e7a);
    let mut trials = Vec::with_capacity(poses);
    for trial in 0..poses {
        // Up to 100 tries for a pose in the distance range; the last is kept otherwise.
        let mut q = draw_visible(&handle, || random_joints(&learned, &mut rng, 0.0, 0.0));
        for _ in 0..100 {
            let d = crate::hand_cube_at(&handle, &q).position_vec().norm();
            if (DISTANCE_RANGE.0..=DISTANCE_RANGE.1).contains(&d) {
                break;
            }
            q = draw_visible(&handle, || random_joints(&learned, &mut rng, 0.0, 0.0));
        }
        handle.set_joints(&q);
        let truth = handle.hand_cube_in_camera();
        let obs = engine
            .devices_mut()
            .camera
            .observe()
            .map_err(|e| format!("pose {trial}: {e}"))?;
        let seen = obs.cube(HAND_CUBE_ID).filter(|c| c.pose.is_finite());
        let t = CameraTrial {
            trial,
            joints: q.0,
            distance_m: truth.position_vec().norm(),
            position_error_mm: seen.map(|c| c.pose.distance_to(&truth) * 1000.0),
            orientation_error_deg: seen.map(|c| c.pose.angle_to(&truth).to_degrees()),
            ambiguous: seen.is_some_and(|c| c.alternative.is_some()),
        };
        on_trial(&t);
        trials.push(t);
    }
    let mut pos: Vec<f64> = trials.iter().filter_map(|t| t.position_error_mm).collect();
    let mut ori: Vec<f64> = trials.iter().filter_map(|t| t.orientation_error_deg).collect();
    pos.sort_by(f64::total_cmp);
    ori.sort_by(f64::total_cmp);
    let summary = CameraSummary {
        poses,
        seen: pos.len(),
        gross: pos.iter().filter(|e| **e > GROSS_ERROR * 1000.0).count(),
        ambiguous: trials.iter().filter(|t| t.ambiguous).count(),
        position_median_mm: quantile(&pos, 0.5),
        position_p90_mm: quantile(&pos, 0.9),
        orientation_median_deg: quantile(&ori, 0.5),
        orientation_p90_deg: quantile(&ori, 0.9),
    };
    Ok(CameraReport {
        seed,
        summary,
        trials,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The simulator's ideal camera: its noise is 1 mm a coordinate (median of the 3-D error about
    /// 1.5 mm) and it never makes a gross error.
    #[test]
    fn the_ideal_camera_scatters_by_its_configured_noise() {
        let r = eval_camera(&SimConfig::default(), 3, None, 40, &mut |_| {}).expect("eval");
        let s = &r.summary;
        assert_eq!(s.seen, 40, "{s:?}");
        assert_eq!(s.gross, 0, "{s:?}");
        let median = s.position_median_mm.expect("median");
        // The norm of a 3-D Gaussian of 1 mm per axis has its median at 1.54 mm.
        assert!((1.0..2.2).contains(&median), "{s:?}");
        for t in &r.trials {
            assert!(
                (DISTANCE_RANGE.0 - 1e-9..=DISTANCE_RANGE.1 + 1e-9).contains(&t.distance_m),
                "{t:?}"
            );
        }
    }
}
