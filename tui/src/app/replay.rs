//! The TUI side of `softgrasp replay SESSION`: the engine thread plays a [`ReplaySource`] instead of
//! ticking live devices ([`ReplayDriver`]), the UI sends it [`ReplayControl`]s (play/pause, speed, step,
//! seek) and draws the [`ReplayStatus`] each snapshot carries on the Replay screen.

use softgrasp_engine::engine::JobInfo;
use softgrasp_engine::session::reader::SessionReader;
use softgrasp_engine::session::replay::{ReplayItem, ReplayMode, ReplaySource};
use softgrasp_engine::{Command, Engine, Event};
use std::sync::mpsc::{self, Receiver};
use std::sync::Arc;
use std::time::Instant;

/// Playback speeds the faster/slower keys walk through.
pub const SPEEDS: [f64; 7] = [0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0];

/// A seek within this many recorded seconds is played (every recorded event on the way reaches the
/// screens, so loss curves and task phases stay whole); a longer one jumps, and history before the new
/// time is not shown. The cap keeps a seek across a long session from decoding all of it.
pub const HISTORY_SECONDS: f64 = 120.0;

/// What the UI asks of the replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReplayControl {
    TogglePause,
    Faster,
    Slower,
    SetSpeed(f64),
    /// One control period, pausing first if playing.
    Step,
    SeekBy(f64),
    SeekTo(f64),
    SeekStart,
    SeekEnd,
}

impl ReplayControl {
    /// The `:` command line's replay lines: `seek T` (clock seconds), `seek +T` / `seek -T`,
    /// `seek start|end`, `speed X`, `play`/`playpause`. None when the line is not one of them (it is then
    /// parsed as an engine command); Some(Err) names what is wrong with a replay line.
    pub fn parse_line(line: &str) -> Option<Result<ReplayControl, String>> {
        let mut words = line.split_whitespace();
        let head = words.next()?;
        let arg = words.next();
        let extra = words.next();
        let parsed = match (head, arg, extra) {
            ("seek", Some(a), None) => match a {
                "start" => Ok(ReplayControl::SeekStart),
                "end" => Ok(ReplayControl::SeekEnd),
                _ => {
                    let relative = a.starts_with('+') || a.starts_with('-');
                    match a.trim_end_matches('s').parse::<f64>() {
                        Ok(x) if x.is_finite() && relative => Ok(ReplayControl::SeekBy(x)),
                        Ok(x) if x.is_finite() => Ok(ReplayControl::SeekTo(x)),
                        _ => Err(format!(
                            "seek {a}: expected seconds (`seek 3.5`, `seek +10`, `seek -1`) or start/end"
                        )),
                    }
                }
            },
            ("seek", _, _) => Err("seek: expected one time (`seek 3.5`, `seek +10`, `seek end`)".into()),
            ("speed", Some(a), None) => match a.trim_end_matches('x').parse::<f64>() {
                Ok(x) if x.is_finite() && x > 0.0 => Ok(ReplayControl::SetSpeed(x)),
                _ => Err(format!(
                    "speed {a}: expected a positive number (`speed 2`, `speed 0.25`)"
                )),
            },
            ("speed", _, _) => Err("speed: expected one number (`speed 2`)".into()),
            ("play", None, None) | ("playpause", None, None) => Ok(ReplayControl::TogglePause),
            _ => return None,
        };
        Some(parsed)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MarkerKind {
    JobStarted,
    JobFinished,
    JobFailed,
    Phase,
    EStop,
}

impl MarkerKind {
    /// The character drawn on the timeline.
    pub fn glyph(self) -> char {
        match self {
            MarkerKind::JobStarted => '[',
            MarkerKind::JobFinished => ']',
            MarkerKind::JobFailed => 'x',
            MarkerKind::Phase => '|',
            MarkerKind::EStop => '!',
        }
    }
}

/// A recorded event worth a mark on the timeline.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    pub time: f64,
    pub kind: MarkerKind,
    pub label: String,
}

fn marker_of(v: &serde_json::Value, time: f64) -> Option<Marker> {
    let s = |k: &str| v.get(k).and_then(|x| x.as_str()).unwrap_or("?").to_string();
    let (kind, label) = match v.get("event").and_then(|e| e.as_str())? {
        "job_started" => (MarkerKind::JobStarted, format!("{} started", s("job"))),
        "job_finished" => (MarkerKind::JobFinished, format!("{} finished", s("job"))),
        "job_failed" => (MarkerKind::JobFailed, format!("{} failed", s("job"))),
        "job_cancelled" => (MarkerKind::JobFailed, format!("{} cancelled", s("job"))),
        "task_phase" => (MarkerKind::Phase, format!("phase {}", s("phase"))),
        "e_stop" => (MarkerKind::EStop, format!("E-STOP {}", s("reason"))),
        _ => return None,
    };
    Some(Marker { time, kind, label })
}

/// The timeline's marks: job starts and ends, task phases and e-stops from the `task_events` stream.
/// Only the chunks that hold that stream are decoded (what `sessions inspect` reads for its job list);
/// a damaged chunk ends the scan with the marks found so far.
pub fn scan_markers(reader: &SessionReader) -> Vec<Marker> {
    let mut out = Vec::new();
    let Some(id) = reader.channel_id("task_events") else {
        return out;
    };
    for (i, c) in reader.chunks().iter().enumerate() {
        if !c.channels.contains(&id) {
            continue;
        }
        let Ok(msgs) = reader.read_chunk(i) else { break };
        for m in msgs.iter().filter(|m| m.channel == id) {
            let Ok(v) = m.json() else { continue };
            let time = v
                .get("time")
                .and_then(|t| t.as_f64())
                .unwrap_or(m.log_time as f64 * 1e-9);
            out.extend(marker_of(&v, time));
        }
    }
    out
}

/// What the Replay screen shows, published with every snapshot.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayStatus {
    pub session: String,
    pub mode: ReplayMode,
    pub time: f64,
    pub start: f64,
    pub end: f64,
    pub speed: f64,
    pub paused: bool,
    pub at_end: bool,
    pub period: f64,
    /// None while the background scan runs.
    pub markers: Option<Arc<Vec<Marker>>>,
}

impl ReplayStatus {
    pub fn mode_name(&self) -> &'static str {
        match self.mode {
            ReplayMode::Watch => "watch",
            ReplayMode::Rerun => "rerun",
        }
    }
}

/// The replay inside the engine thread: advances the source by wall time, applies controls, and turns
/// the recorded items into the [`Event`]s the screens already draw.
pub struct ReplayDriver {
    src: ReplaySource,
    last: Instant,
    markers: Option<Arc<Vec<Marker>>>,
    marker_rx: Option<Receiver<Vec<Marker>>>,
    /// Events for the next snapshot: the engine's own (commands, e-stops) and the recorded ones.
    pending: Vec<Event>,
    /// Watching runs no job: the job the recording ran, from its events, for the screens' gauges.
    job: Option<JobInfo>,
    /// The UI must drop what it accumulated (a seek back, or a jump).
    reset: bool,
}

impl ReplayDriver {
    pub fn new(src: ReplaySource) -> ReplayDriver {
        let (tx, rx) = mpsc::channel();
        let reader = src.reader().clone();
        // The scan decodes every chunk holding task events: off the engine thread, so playing starts at
        // once. A failed spawn only costs the marks.
        let spawned = std::thread::Builder::new()
            .name("replay-markers".into())
            .spawn(move || {
                let _ = tx.send(scan_markers(&reader));
            })
            .is_ok();
        ReplayDriver {
            src,
            last: Instant::now(),
            markers: None,
            marker_rx: spawned.then_some(rx),
            pending: Vec::new(),
            job: None,
            reset: false,
        }
    }

    pub fn source(&self) -> &ReplaySource {
        &self.src
    }

    /// Commands an operator may give a replay: the e-stop and its reset (in a rerun the e-stop stops the
    /// rerun's arm commands; watching, nothing moves). Anything else would fight the recorded commands.
    pub fn accepts(&self, cmd: &Command) -> Result<(), String> {
        match cmd {
            Command::Estop { .. } | Command::Reset => Ok(()),
            other => Err(format!(
                "`{other}`: not during a replay ({} mode replays the recorded commands; \
                 only the e-stop and its reset are taken)",
                match self.src.mode() {
                    ReplayMode::Watch => "watch",
                    ReplayMode::Rerun => "rerun",
                }
            )),
        }
    }

    /// Play on by the wall time since the last call, at the replay speed.
    pub fn advance(&mut self, engine: &mut Engine) {
        // Capped, so a stalled machine plays on slower rather than skipping a stretch.
        let wall = self.last.elapsed().as_secs_f64().min(0.25);
        self.last = Instant::now();
        // The engine's own events (a command's echo, an e-stop) before the source drains them.
        self.pending.extend(engine.drain_events());
        let items = self.src.advance(engine, wall);
        self.take_items(items);
    }

    fn take_items(&mut self, items: Vec<ReplayItem>) {
        for i in items {
            if i.message.get("event").is_none() {
                continue; // cpg, joint commands: no screen reads them as events
            }
            match serde_json::from_value::<Event>(i.message) {
                Ok(e) => {
                    self.track_job(&e);
                    self.pending.push(e);
                }
                Err(e) => self.pending.push(Event::Warning {
                    time: i.time,
                    message: format!(
                        "replay: a recorded {} message does not read as an event: {e}",
                        i.stream
                    ),
                }),
            }
        }
    }

    fn track_job(&mut self, e: &Event) {
        match e {
            Event::JobStarted { job, .. } => {
                self.job = Some(JobInfo {
                    name: job.clone(),
                    paused: false,
                    done: 0,
                    total: 0,
                    detail: softgrasp_engine::summary::JobView::None,
                })
            }
            Event::JobProgress { job, done, total, .. } => {
                if let Some(j) = self.job.as_mut().filter(|j| j.name == *job) {
                    j.done = *done;
                    j.total = *total;
                }
            }
            Event::JobPaused { .. } | Event::JobResumed { .. } => {
                if let Some(j) = self.job.as_mut() {
                    j.paused = matches!(e, Event::JobPaused { .. });
                }
            }
            Event::JobFinished { .. } | Event::JobFailed { .. } | Event::JobCancelled { .. } => {
                self.job = None
            }
            _ => {}
        }
    }

    pub fn control(&mut self, engine: &mut Engine, c: ReplayControl) -> Result<(), String> {
        self.pending.extend(engine.drain_events());
        let now = self.src.time();
        let (start, end) = self.src.span();
        match c {
            ReplayControl::TogglePause if self.src.is_paused() => {
                if self.src.at_end() {
                    self.seek(engine, start)?;
                }
                self.src.resume();
                self.last = Instant::now();
            }
            ReplayControl::TogglePause => self.src.pause(),
            ReplayControl::Faster | ReplayControl::Slower => {
                let s = self.src.speed();
                let next = if c == ReplayControl::Faster {
                    SPEEDS
                        .iter()
                        .copied()
                        .find(|x| *x > s + 1e-9)
                        .unwrap_or(SPEEDS[SPEEDS.len() - 1])
                } else {
                    SPEEDS
                        .iter()
                        .rev()
                        .copied()
                        .find(|x| *x < s - 1e-9)
                        .unwrap_or(SPEEDS[0])
                };
                self.src.set_speed(next).map_err(|e| e.to_string())?;
            }
            ReplayControl::SetSpeed(s) => self.src.set_speed(s).map_err(|e| e.to_string())?,
            ReplayControl::Step => {
                self.src.pause();
                let items = self.src.step_period(engine);
                self.take_items(items);
            }
            ReplayControl::SeekBy(d) => self.seek(engine, now + d)?,
            ReplayControl::SeekTo(t) => {
                if !(start - 1e-9..=end + 1e-9).contains(&t) {
                    return Err(format!(
                        "seek {t}: outside the recording ({start:.2} .. {end:.2} s)"
                    ));
                }
                self.seek(engine, t)?
            }
            ReplayControl::SeekStart => self.seek(engine, start)?,
            ReplayControl::SeekEnd => self.seek(engine, end)?,
        }
        Ok(())
    }

    /// Move to `t`. Forward within [`HISTORY_SECONDS`]: played, so every event on the way arrives. Back:
    /// the UI drops its history and the replay plays again from the start, or (further than
    /// [`HISTORY_SECONDS`]) jumps. A rerun always runs its engine to `t` (jobs cannot start mid-way).
    fn seek(&mut self, engine: &mut Engine, t: f64) -> Result<(), String> {
        let (start, end) = self.src.span();
        let t = t.clamp(start, end);
        let now = self.src.time();
        let err = |e: softgrasp_engine::session::SessionError| e.to_string();
        let items = match self.src.mode() {
            ReplayMode::Rerun if t >= now => self.src.play_to(engine, t),
            ReplayMode::Rerun => {
                self.reset_history();
                self.src.seek(engine, t).map_err(err)?
            }
            ReplayMode::Watch if t >= now && t - now <= HISTORY_SECONDS => self.src.play_to(engine, t),
            ReplayMode::Watch if t - start <= HISTORY_SECONDS => {
                self.reset_history();
                // The monitor's next reads are due at times after `now`: start it afresh.
                engine.set_monitor(Some(super::host::display_monitor()));
                self.src.seek(engine, start).map_err(err)?;
                let mut items = self.src.take_due();
                items.extend(self.src.play_to(engine, t));
                items
            }
            ReplayMode::Watch => {
                self.reset_history();
                engine.set_monitor(Some(super::host::display_monitor()));
                self.pending.push(Event::Info {
                    time: t,
                    message: format!("replay jumped to {t:.2} s: the screens show history from here on"),
                });
                self.src.seek(engine, t).map_err(err)?;
                self.src.take_due()
            }
        };
        self.take_items(items);
        self.last = Instant::now();
        Ok(())
    }

    fn reset_history(&mut self) {
        self.reset = true;
        self.job = None;
        // Events not yet published belong to the history being dropped.
        self.pending.clear();
    }

    /// (events, reset, status) for the next snapshot; watching, `job` is the recorded job.
    pub fn publish(&mut self, job: &mut Option<JobInfo>) -> (Vec<Event>, bool, ReplayStatus) {
        if let Some(rx) = &self.marker_rx {
            if let Ok(m) = rx.try_recv() {
                self.markers = Some(Arc::new(m));
                self.marker_rx = None;
            }
        }
        if self.src.mode() == ReplayMode::Watch {
            *job = self.job.clone();
        }
        let (start, end) = self.src.span();
        let status = ReplayStatus {
            session: self.src.name().to_string(),
            mode: self.src.mode(),
            time: self.src.time(),
            start,
            end,
            speed: self.src.speed(),
            paused: self.src.is_paused(),
            at_end: self.src.at_end(),
            period: self.src.period(),
            markers: self.markers.clone(),
        };
        (
            std::mem::take(&mut self.pending),
            std::mem::take(&mut self.reset),
            status,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replay_lines_parse_and_bad_ones_say_why() {
        assert_eq!(
            ReplayControl::parse_line("seek 3.5"),
            Some(Ok(ReplayControl::SeekTo(3.5)))
        );
        assert_eq!(
            ReplayControl::parse_line("seek +10"),
            Some(Ok(ReplayControl::SeekBy(10.0)))
        );
        assert_eq!(
            ReplayControl::parse_line("seek -1s"),
            Some(Ok(ReplayControl::SeekBy(-1.0)))
        );
        assert_eq!(
            ReplayControl::parse_line("seek end"),
            Some(Ok(ReplayControl::SeekEnd))
        );
        assert_eq!(
            ReplayControl::parse_line("speed 4x"),
            Some(Ok(ReplayControl::SetSpeed(4.0)))
        );
        assert_eq!(ReplayControl::parse_line("grasp"), None);
        let e = ReplayControl::parse_line("seek soon").unwrap().unwrap_err();
        assert!(e.contains("seek soon"), "{e}");
        assert!(ReplayControl::parse_line("speed -2").unwrap().is_err());
        assert!(ReplayControl::parse_line("seek 1 2").unwrap().is_err());
    }

    #[test]
    fn markers_of_the_grasp_session() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../sessions/grasp/session.mcap");
        let reader = SessionReader::open(std::path::Path::new(path)).unwrap();
        let m = scan_markers(&reader);
        assert_eq!(m.first().map(|m| m.kind), Some(MarkerKind::JobStarted), "{m:?}");
        assert_eq!(m.last().map(|m| m.kind), Some(MarkerKind::JobFinished), "{m:?}");
        assert!(m.iter().any(|m| m.label == "phase reach"), "{m:?}");
        assert!(m.windows(2).all(|w| w[0].time <= w[1].time));
    }
}
