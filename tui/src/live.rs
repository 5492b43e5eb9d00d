//! Live output of the long headless commands (issue 17): a command's events handed out while the engine
//! runs it (after every tick, so a supervisor reading a pipe sees them as they happen), a `job_progress`
//! event at least every [`PROGRESS_EVERY`] for readers of `--json`, and a progress bar on stderr when
//! stderr is a terminal (none, and nothing else, when it is not).

use anyhow::Result;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressFinish, ProgressStyle};
use softgrasp_engine::{Command, Engine, EngineError, Event};
use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// Longest a running job goes without a `job_progress` event in `--json` output while its progress moves
/// (the jobs' own come every 100 babbling samples; training has none): often enough for a supervisor,
/// far below the event streams' rates.
pub const PROGRESS_EVERY: Duration = Duration::from_secs(1);

/// How often the bar's spinner turns and its elapsed time is redrawn while nothing else changes.
const TICK: Duration = Duration::from_millis(200);

/// Longest clock time one command of an evaluation or a learning command may keep the engine busy (a
/// day, as `softgrasp_eval::run_command` allows).
pub const MAX_COMMAND_SECONDS: f64 = 24.0 * 3600.0;

/// The progress bar of a headless command: drawn on stderr when stderr is a terminal, hidden (drawing, and
/// writing nothing to stderr by itself) otherwise. Clones show the same bar.
#[derive(Clone)]
pub struct Bar {
    bar: ProgressBar,
    /// Standard output is a terminal too, maybe the same one: writing to it clears the bar first.
    stdout_terminal: bool,
}

impl Bar {
    pub fn on_stderr() -> Bar {
        let target = if std::io::stderr().is_terminal() {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        };
        // Taken off the terminal when the command ends early (an error), not left behind.
        let bar = ProgressBar::with_draw_target(None, target)
            .with_style(style(false))
            .with_finish(ProgressFinish::AndClear);
        // Not drawn until the first `show`.
        bar.finish_and_clear();
        Bar {
            bar,
            stdout_terminal: std::io::stdout().is_terminal(),
        }
    }

    pub fn is_drawn(&self) -> bool {
        !self.bar.is_hidden()
    }

    /// Show `what` at `done` of `total` (a spinner and the count alone when `total` is 0, unknown).
    pub fn show(&self, what: &str, done: u64, total: u64) {
        if !self.is_drawn() {
            return;
        }
        if self.bar.is_finished() {
            self.bar.reset();
            // The spinner and the elapsed time move while a phase reports no progress of its own.
            self.bar.enable_steady_tick(TICK);
        }
        if self.bar.message() != what {
            // A new phase (script line, job): its own elapsed time.
            self.bar.reset_elapsed();
            self.bar.set_message(what.to_string());
        }
        if self.bar.length() != Some(total).filter(|t| *t > 0) {
            if total > 0 {
                self.bar.set_length(total);
            } else {
                self.bar.unset_length();
            }
            self.bar.set_style(style(total > 0));
        }
        self.bar.set_position(done);
    }

    /// Run `f`, which writes to stdout, with the bar out of the way when stdout shares its terminal.
    pub fn above_stdout<R>(&self, f: impl FnOnce() -> R) -> R {
        if self.stdout_terminal && self.is_drawn() {
            self.bar.suspend(f)
        } else {
            f()
        }
    }

    /// Print `line` on stderr, above the bar when there is one.
    pub fn eprintln(&self, line: &str) {
        self.bar.suspend(|| eprintln!("{line}"));
    }

    /// Take the bar off the terminal (it comes back with the next [`Bar::show`]).
    pub fn clear(&self) {
        if self.is_drawn() && !self.bar.is_finished() {
            self.bar.disable_steady_tick();
            self.bar.finish_and_clear();
        }
    }
}

/// The bar's look: `[=====>    ] done/total` when the total is known, the count alone when not.
fn style(total_known: bool) -> ProgressStyle {
    let template = if total_known {
        "{spinner} {msg} [{bar:30}] {pos}/{len} ({elapsed})"
    } else {
        "{spinner} {msg} {pos} ({elapsed})"
    };
    // Both templates are constants that parse (the bar tests draw them); the default is a fallback only.
    ProgressStyle::with_template(template)
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ")
}

/// Runs the engine to idle with the events handed out as they happen, the bar following the running job.
pub struct Live {
    pub bar: Bar,
    /// Add a `job_progress` event when a job whose progress moved has had none for [`PROGRESS_EVERY`]
    /// (for `--json`; people have the bar).
    pub paced_progress: bool,
    /// What the bar says before the job's name (`script.txt:3`, `eval reach`).
    pub label: String,
}

impl Live {
    pub fn new(bar: Bar, paced_progress: bool) -> Live {
        Live {
            bar,
            paced_progress,
            label: String::new(),
        }
    }

    /// [`Engine::run_until_idle`], handing every tick's events (with any paced `job_progress` added) to
    /// `out` as they come. The outer error is `out`'s (after it the events are no longer handed out and the
    /// engine is left to finish the command), the inner one the engine's.
    pub fn run_until_idle(
        &mut self,
        engine: &mut Engine,
        max_seconds: f64,
        out: &mut dyn FnMut(&[Event]) -> Result<()>,
    ) -> Result<Result<(), EngineError>> {
        let clock = engine.clock().clone();
        let mut pacer = Pacer::new(Instant::now());
        let mut failed = None;
        let (bar, label, paced) = (&self.bar, &self.label, self.paced_progress);
        let r = engine.run_until_idle_with(max_seconds, &mut |mut events, job| {
            if failed.is_some() {
                return;
            }
            let now = Instant::now();
            if events.iter().any(|e| matches!(e, Event::JobProgress { .. })) {
                pacer.sent(now, None);
            }
            if let Some(job) = job {
                let (done, total) = job.progress();
                if bar.is_drawn() {
                    bar.show(format!("{label} {}", job.name()).trim_start(), done, total);
                }
                if paced && pacer.due(now, (done, total)) {
                    pacer.sent(now, Some((done, total)));
                    events.push(Event::JobProgress {
                        time: clock.now(),
                        job: job.name(),
                        done,
                        total,
                    });
                }
            }
            if !events.is_empty() {
                if let Err(e) = out(&events) {
                    failed = Some(e);
                }
            }
        });
        match failed {
            Some(e) => Err(e),
            None => Ok(r),
        }
    }

    /// Submit `cmd`, run it to idle (for at most `max_seconds` of clock time) as [`Live::run_until_idle`]
    /// does and hand out what is left; the finished job's summary (`last`), as
    /// `softgrasp_eval::run_command` gives it.
    pub fn run_command(
        &mut self,
        engine: &mut Engine,
        cmd: Command,
        max_seconds: f64,
        out: &mut dyn FnMut(&[Event]) -> Result<()>,
    ) -> Result<Result<Option<softgrasp_engine::summary::JobSummary>, EngineError>> {
        let submitted = engine.submit(cmd);
        hand_out(engine, out)?;
        if let Err(e) = submitted {
            return Ok(Err(e));
        }
        let r = self.run_until_idle(engine, max_seconds, out)?;
        hand_out(engine, out)?;
        Ok(r.map(|()| engine.state().last))
    }
}

/// The events the engine still holds (those of `submit`, or of a run that stopped early), if any.
fn hand_out(engine: &mut Engine, out: &mut dyn FnMut(&[Event]) -> Result<()>) -> Result<()> {
    let events = engine.drain_events();
    if events.is_empty() {
        return Ok(());
    }
    out(&events)
}

/// When a paced `job_progress` is due: [`PROGRESS_EVERY`] after the last one (the job's own or ours), and
/// only when the progress moved since the last one we sent and is known at all.
struct Pacer {
    last: Instant,
    last_sent: Option<(u64, u64)>,
}

impl Pacer {
    fn new(now: Instant) -> Pacer {
        Pacer {
            last: now,
            last_sent: None,
        }
    }

    fn due(&self, now: Instant, progress: (u64, u64)) -> bool {
        progress != (0, 0) && self.last_sent != Some(progress) && now - self.last >= PROGRESS_EVERY
    }

    fn sent(&mut self, now: Instant, progress: Option<(u64, u64)>) {
        self.last = now;
        if progress.is_some() {
            self.last_sent = progress;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paced_progress_waits_its_period_and_for_a_change() {
        let t0 = Instant::now();
        let mut p = Pacer::new(t0);
        assert!(!p.due(t0 + PROGRESS_EVERY / 2, (5, 10)), "too soon");
        assert!(p.due(t0 + PROGRESS_EVERY, (5, 10)));
        assert!(!p.due(t0 + PROGRESS_EVERY, (0, 0)), "no progress known");
        p.sent(t0 + PROGRESS_EVERY, Some((5, 10)));
        assert!(!p.due(t0 + 3 * PROGRESS_EVERY, (5, 10)), "unchanged");
        assert!(p.due(t0 + 3 * PROGRESS_EVERY, (6, 10)));
        // The job's own progress event restarts the period.
        p.sent(t0 + 3 * PROGRESS_EVERY, None);
        assert!(!p.due(t0 + 3 * PROGRESS_EVERY + PROGRESS_EVERY / 2, (7, 10)));
    }
}
