//! A long-running operation ([`Job`]) and what it may touch during one step ([`JobCtx`]): the clock,
//! the devices, the learned models, the events, the simulator's scene when there is one. A job advances
//! one control period (or one training epoch) per step, so the e-stop, pause and the deadman act within
//! one period.

use crate::clock::Clock;
use crate::command::Command;
use crate::devices::{DeviceError, Devices, Sighting};
use crate::error::EngineError;
use crate::event::Event;
use crate::summary::{JobSummary, JobView};
use softgrasp_hal::scene::SceneControl;

/// What a job reports after one step.
// `Done` comes once per job, and the summary moves straight into the event: boxing it would only add noise.
#[allow(clippy::large_enum_variant)]
pub enum JobStatus {
    Running,
    /// Finished, with its summary for the `job_finished` event.
    Done(JobSummary),
}

/// Everything a job may touch during one step.
pub struct JobCtx<'a> {
    pub clock: &'a dyn Clock,
    pub devices: &'a mut Devices,
    pub learned: &'a mut crate::learned::Learned,
    pub events: &'a mut Vec<Event>,
    pub scene: Option<&'a mut (dyn SceneControl + 'static)>,
}

/// How long, in wall-clock seconds, a job waits for an image taken after it asked (after the arm
/// settled) before it says the camera is late. A live camera delivers one within a frame period or two
/// (5 frames at 5 fps); the simulator's and a file's answer at once. On a clock with no wall rate
/// (simulated time) it is this many simulated seconds.
pub const FRAME_WAIT: f64 = 1.0;

/// How long, in wall-clock seconds, a job holds the arm waiting for an image taken after it asked before
/// it calls the camera frozen and fails. A stream on a loaded machine can fall a second or two behind
/// (measured: the server, FFmpeg and the engine sharing two cores with a build) and then catch up; failing
/// a long babble for that loses the operator's time. A source that stops delivering altogether is caught
/// sooner by the capture's own read timeout, as a lost link (the job pauses until the camera is back).
pub const FRAME_STALL_LIMIT: f64 = 10.0;

/// A job's request for a camera image taken at or after `not_before` (clock seconds): kept by the job
/// across control periods until [`JobCtx::look`] answers it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameRequest {
    pub not_before: f64,
    /// When the wait began; set by the first look, and again after the camera's link came back.
    since: Option<f64>,
    /// The wait outlasted [`FRAME_WAIT`] and a warning said so (an info follows when the image comes).
    late: bool,
}

impl FrameRequest {
    pub fn after(not_before: f64) -> FrameRequest {
        FrameRequest {
            not_before,
            since: None,
            late: false,
        }
    }
}

impl JobCtx<'_> {
    pub fn now(&self) -> f64 {
        self.clock.now()
    }

    /// The camera's observation of an image taken at or after `request.not_before` (e.g. when the arm
    /// settled), or None while no such image has come: the job holds the arm and looks again next control
    /// period. A stale image is never handed out, so no pose pairs the joints with where the hand was
    /// before. After [`FRAME_WAIT`] a warning says the camera is late; after [`FRAME_STALL_LIMIT`]
    /// without one the camera looks frozen: bad data, the job fails. A camera whose link is down gives
    /// [`EngineError::CameraLost`]: the engine pauses the job until the camera is back.
    pub fn look(
        &mut self,
        request: &mut FrameRequest,
    ) -> Result<Option<crate::devices::CameraObservation>, EngineError> {
        let now = self.clock.now();
        let rate = self.clock.wall_rate().unwrap_or(1.0);
        let since = *request.since.get_or_insert(now);
        match self.devices.camera.observe_since(request.not_before) {
            Ok(Sighting::Seen(obs)) => {
                if request.late {
                    self.emit(Event::Info {
                        time: now,
                        message: format!(
                            "{}: an image taken after {:.3} s came after {:.1} s; going on",
                            self.devices.camera.describe(),
                            request.not_before,
                            now - since,
                        ),
                    });
                }
                Ok(Some(obs))
            }
            Ok(Sighting::NotYet { newest }) => {
                let waited = now - since;
                if waited <= FRAME_WAIT * rate {
                    return Ok(None);
                }
                let newest = match newest {
                    Some(t) => format!("the newest was taken at {t:.3} s, {:.2} s before now", now - t),
                    None => "it has none".to_string(),
                };
                if waited <= FRAME_STALL_LIMIT * rate {
                    if !request.late {
                        request.late = true;
                        self.emit(Event::Warning {
                            time: now,
                            message: format!(
                                "{}: no image taken after {:.3} s came within {:.1} s ({newest}): the arm \
                                 holds and the job waits up to {FRAME_STALL_LIMIT:.0} s for one; no older \
                                 image is used",
                                self.devices.camera.describe(),
                                request.not_before,
                                FRAME_WAIT * rate,
                            ),
                        });
                    }
                    return Ok(None);
                }
                Err(EngineError::Device(DeviceError::BadData {
                    device: self.devices.camera.describe(),
                    reason: format!(
                        "no image taken after {:.3} s came within {:.1} s ({newest}): the camera looks \
                         frozen, its poses are not used",
                        request.not_before,
                        FRAME_STALL_LIMIT * rate,
                    ),
                }))
            }
            Err(e) if e.is_link_loss() => {
                // The wait starts again once the link is back.
                request.since = None;
                Err(EngineError::CameraLost(e))
            }
            Err(e) => Err(e.into()),
        }
    }

    pub fn emit(&mut self, e: Event) {
        self.events.push(e);
    }
}

/// A long-running operation, advanced one control period (or one epoch) per step.
pub trait Job: Send {
    fn name(&self) -> String;
    fn step(&mut self, ctx: &mut JobCtx<'_>) -> Result<JobStatus, EngineError>;
    /// (done, total) for progress gauges; total 0 when unknown.
    fn progress(&self) -> (u64, u64) {
        (0, 0)
    }
    /// True for jobs that move the arm: they pace the clock to the control period and stop on e-stop.
    fn moves_arm(&self) -> bool;
    /// True for jobs that look at the hand cube (IK babbling, reach, grasp): refused before they start
    /// when the camera does not watch the arm ([`crate::devices::NoCamera`]).
    fn needs_camera(&self) -> bool {
        false
    }
    /// True for jobs that read the tactile board and drive the pump (the grasp task): refused before
    /// they start when there is none ([`crate::devices::NoTactile`]).
    fn needs_tactile(&self) -> bool {
        false
    }
    /// A command addressed to the running job (`step`, `run`, `abort` ...). Return false when the job
    /// does not take it.
    fn handle(&mut self, _cmd: &Command, _ctx: &mut JobCtx<'_>) -> Result<bool, EngineError> {
        Ok(false)
    }
    /// What front ends draw of the running job (counts, plans, phases ...).
    fn snapshot(&self) -> JobView {
        JobView::None
    }
    /// The CPG action the job is running, if any: recorded on the `cpg` stream every control period.
    fn cpg_state(&self) -> Option<crate::cpg::CpgState> {
        None
    }
    /// True while the job waits for the operator (a step-by-step task showing its next plan): the
    /// engine counts it as idle, so a script's line ends there and the next line can be `step`.
    fn awaiting_operator(&self) -> bool {
        false
    }
    /// A job that ended inside [`Job::handle`] (`abort`, `release`) returns its summary here once; the
    /// engine then finishes it even while it is paused or held by the e-stop.
    fn take_finished(&mut self) -> Option<JobSummary> {
        None
    }
}
