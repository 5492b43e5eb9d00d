//! What watches over a running job besides the job itself: the deadman (a front end that stops sending
//! heartbeats stops the arm), the sensor monitor (display polling), and a lost camera (the job pauses
//! until it is back).

use super::*;

impl Engine {
    /// Arm the deadman (`Some(timeout)`, seconds of the engine's clock) or disarm it. Armed, the engine
    /// latches the e-stop when no [`Engine::heartbeat`] came for `timeout` while a job moves the arm.
    pub fn set_deadman(&mut self, timeout: Option<f64>) {
        let now = self.clock.now();
        self.deadman = timeout.map(|timeout| Deadman {
            timeout,
            last_heartbeat: now,
            fired: false,
        });
    }

    /// Arm the deadman with a timeout in wall-clock seconds, converted to the engine's clock (a sped-up
    /// simulator counts it faster). On a clock with no wall rate (simulated time, a replay) nothing physical
    /// moves in wall time and the deadman stays off. Returns whether it was armed.
    pub fn set_wall_deadman(&mut self, wall_timeout: f64) -> bool {
        match self.clock.wall_rate() {
            Some(rate) => {
                self.set_deadman(Some(wall_timeout * rate));
                true
            }
            None => {
                self.set_deadman(None);
                false
            }
        }
    }

    /// The front end is alive.
    pub fn heartbeat(&mut self) {
        let now = self.clock.now();
        if let Some(d) = self.deadman.as_mut() {
            d.last_heartbeat = now;
            d.fired = false;
        }
    }

    /// Latch the e-stop when the armed deadman's heartbeat is overdue while the arm moves.
    pub(super) fn check_deadman(&mut self) {
        let now = self.clock.now();
        let moving = self.state_moving();
        let Some(d) = self.deadman.as_mut() else { return };
        let silent = now - d.last_heartbeat;
        if moving && !d.fired && silent > d.timeout {
            d.fired = true;
            let reason = format!(
                "deadman: no heartbeat from the front end for {:.0} ms (limit {:.0} ms)",
                silent * 1e3,
                d.timeout * 1e3
            );
            self.trigger_estop(&reason);
        }
    }

    /// Poll camera and tactile board at these periods for display (the TUI). Off by default, so headless
    /// runs read sensors only when a job does and a seeded run stays the same with or without a screen.
    pub fn set_monitor(&mut self, monitor: Option<Monitor>) {
        self.monitor = monitor;
    }

    pub(super) fn poll_monitor(&mut self) {
        let Some(mut m) = self.monitor else { return };
        let now = self.clock.now();
        if now >= m.next_tactile && self.devices.tactile.present() {
            m.next_tactile = now + m.tactile_period;
            match self.devices.tactile.read() {
                Ok(frame) => self.emit(Event::Tactile { frame }),
                Err(e) => self.emit(Event::DeviceFault {
                    time: now,
                    device: "tactile".into(),
                    reason: e.to_string(),
                }),
            }
        }
        if now >= m.next_camera && self.devices.camera.watches_arm() {
            m.next_camera = now + m.camera_period;
            match self.devices.camera.observe() {
                Ok(o) => {
                    if let Some(frame) = o.frame {
                        self.last_frame = Some((o.time, frame));
                    }
                    self.emit(Event::Detections {
                        time: o.time,
                        cubes: o.cubes,
                    })
                }
                Err(e) => self.emit(Event::DeviceFault {
                    time: now,
                    device: "camera".into(),
                    reason: e.to_string(),
                }),
            }
        }
        self.monitor = Some(m);
    }

    /// How long (wall-clock seconds, converted to the engine's clock) a job paused by a lost camera waits
    /// for it before failing; [`CAMERA_OUTAGE_LIMIT`] unless set.
    pub fn set_camera_outage_limit(&mut self, wall_seconds: f64) {
        self.camera_outage_limit = wall_seconds;
    }

    /// The running job's camera went away: pause it (the arm holds its last command), say why.
    pub(super) fn pause_for_camera(&mut self, lost: DeviceError) {
        let now = self.clock.now();
        let reason = lost.to_string();
        let first = self.camera_wait.is_none();
        if first {
            self.camera_wait = Some((now, reason.clone()));
        }
        self.emit(Event::DeviceFault {
            time: now,
            device: "camera".into(),
            reason: reason.clone(),
        });
        if !self.paused {
            self.paused = true;
            let job = self.job.as_ref().map(|j| j.name()).unwrap_or_default();
            self.emit(Event::JobPaused {
                time: now,
                job,
                reason: Some(format!("{reason}; it goes on when the camera is back")),
            });
        }
    }

    /// A job paused by a lost camera: resume it once the camera's link is up again, fail it when the
    /// camera stayed away longer than the outage limit.
    pub(super) fn check_camera_wait(&mut self) -> Result<(), EngineError> {
        let Some((since, reason)) = self.camera_wait.clone() else {
            return Ok(());
        };
        let now = self.clock.now();
        let status = self.devices.camera.status();
        if status.link == crate::devices::LinkState::Connected {
            self.camera_wait = None;
            if self.paused {
                self.paused = false;
                self.next_period = now;
                let job = self.job.as_ref().map(|j| j.name()).unwrap_or_default();
                self.emit(Event::JobResumed { time: now, job });
            }
            return Ok(());
        }
        let limit = self.camera_outage_limit * self.clock.wall_rate().unwrap_or(1.0);
        if now - since > limit {
            self.camera_wait = None;
            self.paused = false;
            if let Some(job) = self.job.take() {
                let reason = format!(
                    "the camera ({}) was lost for {:.0} s (limit {:.0} s): {reason}",
                    self.devices.camera.describe(),
                    now - since,
                    limit
                );
                let kind = crate::summary::FailureKind::LinkLost;
                self.emit(Event::JobFailed {
                    time: now,
                    job: job.name(),
                    reason: reason.clone(),
                    kind,
                });
                if job.moves_arm() {
                    self.hold_measured();
                }
                return Err(EngineError::JobFailed {
                    job: job.name(),
                    reason,
                    kind,
                });
            }
        }
        Ok(())
    }

    /// Once a second while recording, a live camera's status (frame rate, dropped frames, age of the
    /// frame in use, link), or any camera's while its link is down, on the `camera_status` stream.
    pub(super) fn record_camera_status(&mut self) {
        let Some(rec) = self.recorder.as_mut() else {
            return;
        };
        let now = self.clock.now();
        if now - self.camera_status_recorded < 1.0 {
            return;
        }
        self.camera_status_recorded = now;
        let status = self.devices.camera.status();
        // A camera that answers when asked (the simulator's, a file) has nothing to say beyond its link.
        if !status.live && status.link == crate::devices::LinkState::Connected {
            return;
        }
        if let Ok(v) = serde_json::to_value(&status) {
            let mut v = v;
            v["time"] = now.into();
            rec.record("camera_status", now, &v);
        }
    }
}
