//! The engine's state snapshot, for drawing and for a script's `expect`.

use super::*;

#[derive(Debug, Clone, Serialize)]
pub struct JobInfo {
    pub name: String,
    pub paused: bool,
    pub done: u64,
    pub total: u64,
    pub detail: crate::summary::JobView,
}

#[derive(Debug, Clone, Serialize)]
pub struct DeviceSummary {
    pub arm: String,
    pub arm_link: crate::devices::LinkState,
    pub camera: String,
    /// Link, frame rate, dropped frames and age of the frame in use.
    pub camera_status: CameraStatus,
    /// False when no camera watches the arm (a real arm given no `--camera`): IK babbling, reach and
    /// grasp are refused.
    pub camera_watches_arm: bool,
    pub tactile: String,
    pub gripper: String,
}

/// A snapshot for drawing and for script `expect`s.
#[derive(Debug, Clone, Serialize)]
pub struct EngineState {
    pub time: f64,
    pub devices: DeviceSummary,
    pub arm: Option<ArmState>,
    pub gripper: Option<GripperState>,
    pub estop: bool,
    pub estop_reason: Option<String>,
    pub job: Option<JobInfo>,
    pub recording: Option<String>,
    pub selected_target: Option<u32>,
    pub learned: crate::learned::LearnedSummary,
    /// The last finished job's summary, for `expect last.xxx`.
    pub last: Option<crate::summary::JobSummary>,
    /// Latest tactile frame, when monitoring (TUI) or a job read one.
    pub tactile: Option<TactileFrame>,
    /// Latest camera detections (time, cubes), when monitoring or a job looked.
    pub cubes: Option<(f64, Vec<CubeDetection>)>,
    /// Latest camera image (time, frame) the monitor saw, for front ends that show it (the pixels are
    /// shared, not copied; not serialised).
    #[serde(skip)]
    pub frame: Option<(f64, crate::devices::Frame)>,
}

impl Engine {
    pub fn state(&mut self) -> EngineState {
        if let Ok(g) = self.devices.gripper.state() {
            self.last_gripper = Some(g);
        }
        let job = self.job.as_ref().map(|j| {
            let (done, total) = j.progress();
            JobInfo {
                name: j.name(),
                paused: self.paused,
                done,
                total,
                detail: j.snapshot(),
            }
        });
        EngineState {
            time: self.clock.now(),
            devices: DeviceSummary {
                arm: self.devices.arm.describe(),
                arm_link: self.devices.arm.link(),
                camera: self.devices.camera.describe(),
                camera_status: self.devices.camera.status(),
                camera_watches_arm: self.devices.camera.watches_arm(),
                tactile: self.devices.tactile.describe(),
                gripper: self.devices.gripper.describe(),
            },
            arm: self.last_arm.or_else(|| self.devices.arm.read().ok()),
            gripper: self.last_gripper,
            estop: self.estop.is_latched(),
            estop_reason: self.estop.reason(),
            job,
            recording: self.recorder.as_ref().map(|r| r.name()),
            selected_target: self.selected_target,
            learned: self.learned.summary(),
            last: self.last_summary.clone(),
            tactile: self.last_tactile.clone(),
            cubes: self.last_cubes.clone(),
            frame: self.last_frame.clone(),
        }
    }

    pub(super) fn expect(&mut self, path: &str, op: CompareOp, expected: &str) -> Result<(), EngineError> {
        let state = serde_json::to_value(self.state()).map_err(|e| EngineError::Invalid(e.to_string()))?;
        let mut cur = &state;
        for part in path.split('.') {
            let next = match cur {
                serde_json::Value::Object(m) => m.get(part),
                serde_json::Value::Array(a) => part.parse::<usize>().ok().and_then(|i| a.get(i)),
                _ => None,
            };
            cur = match next {
                Some(n) => n,
                None => {
                    let known = match &state {
                        serde_json::Value::Object(m) => m.keys().cloned().collect::<Vec<_>>().join(", "),
                        _ => String::new(),
                    };
                    return Err(EngineError::UnknownPath {
                        path: path.to_string(),
                        known,
                    });
                }
            };
        }
        let actual_text = match cur {
            serde_json::Value::String(s) => s.clone(),
            other => other.to_string(),
        };
        let ok = match (cur.as_f64(), expected.parse::<f64>()) {
            (Some(a), Ok(b)) => match op {
                CompareOp::Eq => a == b,
                CompareOp::Ne => a != b,
                CompareOp::Lt => a < b,
                CompareOp::Le => a <= b,
                CompareOp::Gt => a > b,
                CompareOp::Ge => a >= b,
            },
            _ => match op {
                CompareOp::Eq => actual_text == expected,
                CompareOp::Ne => actual_text != expected,
                _ => false,
            },
        };
        if ok {
            let actual = cur.clone();
            self.emit(Event::ExpectPassed {
                time: self.clock.now(),
                path: path.to_string(),
                actual,
            });
            Ok(())
        } else {
            Err(EngineError::ExpectFailed {
                path: path.to_string(),
                op: op.symbol(),
                expected: expected.to_string(),
                actual: actual_text,
            })
        }
    }
}
