//! Recording: the taps around the devices, `record NAME` / `record stop`, and what the recorder is fed.

use super::*;

impl Engine {
    pub fn set_recorder(&mut self, recorder: Option<Box<dyn Recorder>>) -> Option<Box<dyn Recorder>> {
        let old = std::mem::replace(&mut self.recorder, recorder);
        self.update_tap();
        old
    }

    /// A live view of the run (the front end's Foxglove server): it gets every message a recorder
    /// would get, recording or not, on the engine's thread, so its `record` must only hand the message
    /// on (a bounded queue that drops when full), never encode or send. While a live view is installed
    /// the taps are active, so arm readings and targets are on the 0.1 mrad grid as in a recording.
    pub fn set_live_view(&mut self, live: Option<Box<dyn Recorder>>) -> Option<Box<dyn Recorder>> {
        let old = std::mem::replace(&mut self.live, live);
        self.update_tap();
        old
    }

    fn update_tap(&self) {
        if let Some(tap) = &self.tap {
            tap.set_active(self.is_observed());
        }
    }

    /// True when a recorder or a live view wants the run's messages.
    pub(super) fn is_observed(&self) -> bool {
        self.recorder.is_some() || self.live.is_some()
    }

    /// One message to the recorder and the live view.
    pub(super) fn record_all(&mut self, stream: &str, time: f64, message: &serde_json::Value) {
        for r in self.recorder.iter_mut().chain(self.live.iter_mut()) {
            r.record(stream, time, message);
        }
    }

    /// The taps around the devices (see [`crate::session::tap`]): with them a recording holds every
    /// device answer, and replays reproduce runs exactly.
    pub fn set_device_tap(&mut self, tap: crate::session::tap::Tap) {
        tap.set_active(self.is_observed());
        self.tap = Some(tap);
    }

    /// What makes the recorder of `record NAME` ([`crate::session::McapStore`] unless set).
    pub fn set_session_store(&mut self, store: Box<dyn crate::session::SessionStore>) {
        self.session_store = store;
    }

    /// Where `record NAME` writes and what it puts in the file's metadata.
    pub fn set_session_settings(&mut self, settings: crate::session::SessionSettings) {
        self.session_settings = settings;
    }

    /// Start recording to `<sessions root>/<name>/` (the `record NAME` command).
    pub fn start_recording(&mut self, name: &str) -> Result<(), EngineError> {
        if let Some(r) = &self.recorder {
            return Err(EngineError::Invalid(format!(
                "record {name}: already recording session {:?}; `record stop` first",
                r.name()
            )));
        }
        let dir = self.session_settings.root.join(name);
        let d = &self.devices;
        let devices = [
            ("arm", d.arm.describe()),
            ("camera", d.camera.describe()),
            ("tactile", d.tactile.describe()),
            ("gripper", d.gripper.describe()),
            ("arm_control_period", d.arm.control_period().to_string()),
        ]
        .map(|(k, v)| (k.to_string(), v));
        let clock = if self.clock.is_simulated() {
            "simulated"
        } else {
            "wall"
        };
        // What was learned before the recording starts goes into the session too (metadata says so):
        // a rerun of the session starts from it, as the run did.
        let learned = self.learned.summary();
        let learned_before = learned.ik_trained
            || learned.modulation_trained
            || learned.ik_samples > 0
            || learned.modulation_samples > 0;
        let mut settings = self.session_settings.clone();
        if learned_before {
            settings.extra.push((
                crate::session::replay::LEARNED_AT_START_KEY.to_string(),
                crate::session::replay::LEARNED_AT_START_DIR.to_string(),
            ));
        }
        let rec = self
            .session_store
            .create(&dir, &settings, &devices, clock)
            .map_err(|e| EngineError::File {
                what: "session",
                path: dir.display().to_string(),
                reason: e.to_string(),
            })?;
        if learned_before {
            if let Err(e) = self
                .learned
                .save_copy(&dir.join(crate::session::replay::LEARNED_AT_START_DIR))
            {
                let mut rec = rec;
                let _ = rec.finish();
                return Err(e);
            }
        }
        self.set_recorder(Some(rec));
        Ok(())
    }

    /// Finish the recording (the `record stop` command); the learned models go into the session folder.
    pub fn stop_recording(&mut self) -> Result<(), EngineError> {
        self.flush_taps();
        let Some(mut r) = self.set_recorder(None) else {
            return Err(EngineError::Invalid(
                "record stop: nothing is being recorded".into(),
            ));
        };
        let name = r.name();
        r.finish().map_err(|e| EngineError::File {
            what: "session",
            path: name.clone(),
            reason: e,
        })?;
        let dir = self.session_settings.root.join(&name);
        let learned = self.learned.summary();
        let anything = learned.modulation_samples > 0 || learned.ik_samples > 0;
        if dir.is_dir() && anything {
            self.learned.save(&dir)?;
            // Nothing learned during the recording: the copy taken at its start is the same files.
            crate::session::replay::drop_learned_at_start_if_same(&dir).map_err(|e| EngineError::File {
                what: "session",
                path: dir.display().to_string(),
                reason: e.to_string(),
            })?;
        }
        Ok(())
    }

    pub(super) fn flush_taps(&mut self) {
        let Some(tap) = &self.tap else {
            return;
        };
        for e in tap.drain() {
            self.record_all(e.stream, e.time, &e.message);
        }
    }

    pub(super) fn flush_to_recorder(&mut self, from: usize) {
        // Sensor events a job emitted also feed the display state.
        for e in &self.events[from..] {
            match e {
                Event::Tactile { frame } => self.last_tactile = Some(frame.clone()),
                Event::Detections { time, cubes } => self.last_cubes = Some((*time, cubes.clone())),
                _ => {}
            }
        }
        self.flush_taps();
        let tapped = self.tap.is_some();
        if !self.is_observed() {
            return;
        }
        let events = std::mem::take(&mut self.events);
        for e in &events[from..] {
            // The taps already recorded what the devices answered; these events are views of it.
            if tapped && crate::session::tap::TAP_STREAMS.contains(&e.stream()) {
                continue;
            }
            if let Ok(v) = serde_json::to_value(e) {
                let t = v
                    .get("time")
                    .and_then(|t| t.as_f64())
                    .unwrap_or_else(|| self.clock.now());
                self.record_all(e.stream(), t, &v);
            }
        }
        self.events = events;
    }
}
