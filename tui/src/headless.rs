//! The headless front end: runs a script of command lines through the same engine the TUI drives.

use crate::setup::{build_engine, DeviceArgs, Pace};
use anyhow::{Context, Result};
use softgrasp_engine::{Command, Engine, Event};
use std::io::{BufRead, Write};
use std::path::Path;
use std::process::ExitCode;

/// Longest clock time one script line may keep the engine busy (an hour of simulated time).
const MAX_LINE_SECONDS: f64 = 3600.0;

/// One script line with its number, comment stripped; None for blank and comment-only lines.
pub fn script_line(raw: &str) -> Option<&str> {
    let text = raw.split('#').next().unwrap_or("").trim();
    (!text.is_empty()).then_some(text)
}

pub fn run_script(args: &DeviceArgs, script: &Path, json: bool) -> Result<ExitCode> {
    let reader: Box<dyn BufRead> = if script.as_os_str() == "-" {
        Box::new(std::io::stdin().lock())
    } else {
        let f = std::fs::File::open(script)
            .with_context(|| format!("cannot open script {}", script.display()))?;
        Box::new(std::io::BufReader::new(f))
    };
    let mut engine = build_engine(args, Pace::AsFastAsPossible)?;
    // A signal latches the e-stop; the running line then fails cleanly and the session is finished.
    let _quit = crate::setup::watch_signals(engine.estop_handle())?;
    let name = script.display().to_string();
    let code = run_lines(&mut engine, reader, &name, json)?;
    engine.shutdown().context("finishing the session")?;
    Ok(code)
}

fn print_events(engine: &mut Engine, json: bool, out: &mut impl Write) -> Result<()> {
    for e in engine.drain_events() {
        if json {
            writeln!(out, "{}", serde_json::to_string(&e)?)?;
        } else if let Some(text) = human(&e) {
            writeln!(out, "{text}")?;
        }
    }
    Ok(())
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
        Event::JobFinished { time, job, detail } => format!("[{time:9.3}] {job}: done {detail}"),
        Event::JobCancelled { time, job } => format!("[{time:9.3}] {job}: cancelled"),
        Event::JobFailed { time, job, reason } => format!("[{time:9.3}] {job}: FAILED {reason}"),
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
        Event::TaskPhase { time, phase, .. } => format!("[{time:9.3}] grasp: phase {phase}"),
        Event::TaskPlanned {
            time,
            step,
            phase,
            action,
            plan,
        } => format!("[{time:9.3}] grasp: step {step} ({phase}) planned: {action} {plan}"),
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

/// Run every line; stop at the first that fails, naming the script and line number.
pub fn run_lines(engine: &mut Engine, reader: impl BufRead, name: &str, json: bool) -> Result<ExitCode> {
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    for (i, raw) in reader.lines().enumerate() {
        let n = i + 1;
        let raw = raw.with_context(|| format!("{name}:{n}: cannot read line"))?;
        let Some(text) = script_line(&raw) else { continue };
        let outcome = text
            .parse::<Command>()
            .map_err(|e| e.to_string())
            .and_then(|cmd| {
                let quit = cmd == Command::Quit;
                engine.submit(cmd).map_err(|e| e.to_string())?;
                engine
                    .run_until_idle(MAX_LINE_SECONDS)
                    .map_err(|e| e.to_string())?;
                Ok(quit)
            });
        // Events first, so the failure is the last thing printed.
        print_events(engine, json, &mut out)?;
        match outcome {
            Ok(true) => break,
            Ok(false) => {}
            Err(reason) => {
                if json {
                    let err = serde_json::json!({"event": "script_failed", "script": name, "line": n, "text": text, "reason": reason});
                    writeln!(out, "{err}")?;
                }
                out.flush()?;
                eprintln!("softgrasp: {name}:{n}: {reason}\n  in: {text}");
                return Ok(ExitCode::FAILURE);
            }
        }
    }
    out.flush()?;
    Ok(ExitCode::SUCCESS)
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
