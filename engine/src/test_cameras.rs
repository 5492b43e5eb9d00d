//! Cameras for tests of how the engine copes with a detector's faults.

use softgrasp_hal::devices::{CameraObservation, DeviceError, TargetCamera, HAND_CUBE_ID};
use softgrasp_hal::pose::Pose;
use std::sync::{Arc, Mutex};

/// A camera (the simulator's, in the tests) whose hand cube, on every `every`-th frame after the
/// first `after`, is reported on the wrong branch of an ambiguous single-face fit, the way the OpenCV
/// detector can: the pose it reports is turned 0.7 rad away and the true one is the alternative.
/// `marked` logs each (reported, true) pair.
pub struct WrongBranchHand {
    inner: Box<dyn TargetCamera>,
    after: usize,
    every: usize,
    frames: usize,
    pub marked: Arc<Mutex<Vec<(Pose, Pose)>>>,
}

impl WrongBranchHand {
    pub fn new(inner: Box<dyn TargetCamera>, after: usize, every: usize) -> WrongBranchHand {
        WrongBranchHand {
            inner,
            after,
            every: every.max(1),
            frames: 0,
            marked: Arc::default(),
        }
    }
}

impl TargetCamera for WrongBranchHand {
    fn observe(&mut self) -> Result<CameraObservation, DeviceError> {
        let mut obs = self.inner.observe()?;
        self.frames += 1;
        if self.frames > self.after && self.frames.is_multiple_of(self.every) {
            for c in obs.cubes.iter_mut().filter(|c| c.id == HAND_CUBE_ID) {
                let truth = c.pose;
                c.pose.rotvec[0] += 0.7;
                c.alternative = Some(truth);
                self.marked.lock().unwrap().push((c.pose, truth));
            }
        }
        Ok(obs)
    }
    fn describe(&self) -> String {
        "test camera: the hand cube on the wrong ambiguous branch".into()
    }
}
