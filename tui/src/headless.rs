//! The headless front end: runs a script of command lines through the same engine the TUI drives. The
//! events of a line are printed (and flushed) while it runs; a progress bar follows the line's job on
//! stderr when stderr is a terminal.

use crate::live::{Bar, Live};
use crate::setup::{build_engine, DeviceArgs, Pace};
use anyhow::{Context, Result};
use softgrasp_engine::{Command, Engine, Event};
use std::io::{BufRead, Write};
use std::path::Path;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

/// Longest clock time one script line may keep the engine busy (an hour of simulated time).
const MAX_LINE_SECONDS: f64 = 3600.0;

/// One script line with its number, comment stripped; None for blank and comment-only lines.
pub fn script_line(raw: &str) -> Option<&str> {
    let text = raw.split('#').next().unwrap_or("").trim();
    (!text.is_empty()).then_some(text)
}

/// How `softgrasp run` runs a script.
#[derive(Debug, Clone, Copy, Default)]
pub struct ScriptOptions {
    /// One JSON object per event on stdout.
    pub json: bool,
    /// After a failed line, report it and run the next ones (the exit code still says failure).
    pub keep_going: bool,
}

pub fn run_script(args: &DeviceArgs, script: &Path, opts: ScriptOptions) -> Result<ExitCode> {
    let reader: Box<dyn BufRead> = if script.as_os_str() == "-" {
        Box::new(std::io::stdin().lock())
    } else {
        let f = std::fs::File::open(script)
            .with_context(|| format!("cannot open script {}", script.display()))?;
        Box::new(std::io::BufReader::new(f))
    };
    let mut engine = build_engine(args, Pace::AsFastAsPossible)?;
    // A signal latches the e-stop; the running line then fails cleanly and the session is finished.
    let quit = crate::setup::watch_signals(engine.estop_handle())?;
    let name = script.display().to_string();
    let code = run_lines(&mut engine, reader, &name, opts, &quit)?;
    engine.shutdown().context("finishing the session")?;
    Ok(code)
}

/// Standard output of a script run: buffered, flushed after every batch of events, so a reader of a pipe
/// gets each batch as the engine hands it out and the process makes one write a batch, not one a line.
struct Printer<W: Write> {
    out: W,
    json: bool,
    bar: Bar,
}

impl<W: Write> Printer<W> {
    fn events(&mut self, events: &[Event]) -> Result<()> {
        let mut text = String::new();
        for e in events {
            if self.json {
                text.push_str(&serde_json::to_string(e)?);
            } else if let Some(line) = human(e) {
                text.push_str(&line);
            } else {
                continue;
            }
            text.push('\n');
        }
        self.write(&text)
    }

    /// A JSON object of the script's own (`script_failed`, `script_finished`), in `--json` only.
    fn object(&mut self, v: serde_json::Value) -> Result<()> {
        if !self.json {
            return Ok(());
        }
        self.write(&format!("{v}\n"))
    }

    /// Write and flush `text`, the bar out of its way (when there is anything to write: moving the bar
    /// aside for nothing would make it flicker).
    fn write(&mut self, text: &str) -> Result<()> {
        if text.is_empty() {
            return Ok(());
        }
        let out = &mut self.out;
        self.bar
            .above_stdout(|| out.write_all(text.as_bytes()).and_then(|()| out.flush()))?;
        Ok(())
    }
}

/// A one-line rendering for people; None for the high-rate streams (arm readings) in text mode.
fn human(e: &Event) -> Option<String> {
    Some(match e {
        Event::Command { time, line } => format!("[{time:9.3}] > {line}"),
        Event::JobStarted { time, job } => format!("[{time:9.3}] {job}: started"),
        Event::JobProgress { .. }
        | Event::Arm { .. }
        | Event::Detections { .. }
        | Event::Gripper { .. }
        | Event::Tactile { .. } => return None,
        Event::JobPaused { time, job, reason } => match reason {
            Some(why) => format!("[{time:9.3}] {job}: paused: {why}"),
            None => format!("[{time:9.3}] {job}: paused"),
        },
        Event::JobResumed { time, job } => format!("[{time:9.3}] {job}: resumed"),
        Event::JobFinished { time, job, detail } => format!("[{time:9.3}] {job}: done {}", detail.to_json()),
        Event::JobCancelled { time, job } => format!("[{time:9.3}] {job}: cancelled"),
        Event::JobFailed { time, job, reason, .. } => format!("[{time:9.3}] {job}: FAILED {reason}"),
        Event::TrainingEpoch {
            epoch,
            net,
            train_rmse,
            test_rmse,
            ..
        } => {
            if *epoch % 50 != 0 {
                return None;
            }
            format!("          {net} epoch {epoch}: train RMSE {train_rmse:.5}, test RMSE {test_rmse:.5}")
        }
        Event::EStop { time, reason } => format!("[{time:9.3}] E-STOP: {reason}"),
        Event::EStopReset { time } => format!("[{time:9.3}] e-stop reset"),
        Event::ExpectPassed { path, actual, .. } => format!("          ok: {path} = {actual}"),
        Event::DeviceFault { time, device, reason } => format!("[{time:9.3}] {device} fault: {reason}"),
        Event::Warning { time, message } => format!("[{time:9.3}] warning: {message}"),
        Event::Info { time, message } => format!("[{time:9.3}] {message}"),
        Event::TaskPhase { time, phase, .. } => format!("[{time:9.3}] grasp: phase {}", phase.name()),
        Event::TaskPlanned {
            time,
            step,
            phase,
            action,
            plan,
        } => format!(
            "[{time:9.3}] grasp: step {step} ({}) planned: {action} {}",
            phase.name(),
            serde_json::to_value(plan).unwrap_or_default()
        ),
        Event::BabbleSample { .. } => return None,
        Event::ReachPlanned {
            time,
            iteration,
            delta,
            alpha,
            nearest_sample,
            ..
        } => format!(
            "[{time:9.3}] reach: plan {iteration}: Δθ {delta:.4?} α {alpha:.4?} (nearest sample {nearest_sample:.3})"
        ),
        Event::ReachResult {
            time,
            iteration,
            error_cm,
            ..
        } => match error_cm {
            Some(e) => format!("[{time:9.3}] reach: result {iteration}: camera sees the hand {e:.3} cm from the target"),
            None => format!("[{time:9.3}] reach: result {iteration}: hand cube not seen"),
        },
    })
}

/// Run every line; stop at the first that fails, naming the script and line number (with `keep_going`,
/// report it and go on; then a signal stops the script after its line, and `--json` ends with a
/// `script_finished` object counting the failed lines).
pub fn run_lines(
    engine: &mut Engine,
    reader: impl BufRead,
    name: &str,
    opts: ScriptOptions,
    quit: &AtomicBool,
) -> Result<ExitCode> {
    let bar = Bar::on_stderr();
    let mut live = Live::new(bar.clone(), opts.json);
    // The bar names the script by its file name: a long path would not leave room for the bar.
    let short = Path::new(name)
        .file_name()
        .map_or_else(|| name.to_string(), |f| f.to_string_lossy().into_owned());
    let stdout = std::io::stdout();
    let mut printer = Printer {
        out: std::io::BufWriter::new(stdout.lock()),
        json: opts.json,
        bar: bar.clone(),
    };
    let mut ran = 0usize;
    let mut failed = Vec::new();
    let mut stopped = false;
    for (i, raw) in reader.lines().enumerate() {
        let n = i + 1;
        let raw = raw.with_context(|| format!("{name}:{n}: cannot read line"))?;
        let Some(text) = script_line(&raw) else { continue };
        if opts.keep_going && quit.load(Ordering::SeqCst) {
            bar.eprintln(&format!(
                "softgrasp: {name}: a signal latched the e-stop; stopping before line {n}"
            ));
            stopped = true;
            break;
        }
        ran += 1;
        live.label = format!("{short}:{n}");
        bar.show(&format!("{short}:{n} {text}"), 0, 0);
        let outcome = match text.parse::<Command>() {
            Err(e) => Err(e.to_string()),
            Ok(cmd) => {
                let quit_line = cmd == Command::Quit;
                // Events first, so the failure is the last thing printed.
                let r = live.run_command(engine, cmd, MAX_LINE_SECONDS, &mut |e| printer.events(e))?;
                r.map(|_| quit_line).map_err(|e| e.to_string())
            }
        };
        match outcome {
            Ok(true) => break,
            Ok(false) => {}
            Err(reason) => {
                printer.object(serde_json::json!({
                    "event": "script_failed", "script": name, "line": n, "text": text, "reason": reason,
                }))?;
                bar.eprintln(&format!("softgrasp: {name}:{n}: {reason}\n  in: {text}"));
                failed.push(n);
                if !opts.keep_going {
                    bar.clear();
                    return Ok(ExitCode::FAILURE);
                }
            }
        }
    }
    bar.clear();
    if opts.keep_going {
        printer.object(serde_json::json!({
            "event": "script_finished", "script": name, "lines": ran, "failed": failed.len(),
            "failed_lines": failed, "complete": !stopped,
        }))?;
        if !failed.is_empty() {
            let list: Vec<String> = failed.iter().map(|n| n.to_string()).collect();
            eprintln!(
                "softgrasp: {name}: {} of {ran} lines failed: {}",
                failed.len(),
                list.join(", ")
            );
        }
    }
    printer.out.flush()?;
    Ok(if failed.is_empty() && !stopped {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

#[cfg(test)]
mod tests {
    use super::script_line;

    #[test]
    fn comments_and_blank_lines_are_skipped() {
        assert_eq!(script_line("  # a comment"), None);
        assert_eq!(script_line(""), None);
        assert_eq!(script_line("wait 1 # let it settle"), Some("wait 1"));
    }
}
