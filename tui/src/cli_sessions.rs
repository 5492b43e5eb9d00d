//! `softgrasp sessions list|inspect` and `softgrasp replay SESSION`.

use anyhow::{Context, Result};
use softgrasp_engine::session::inspect::{self, SessionSummary};
use softgrasp_engine::session::replay::{ReplayMode, ReplaySource};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(clap::Subcommand, Debug)]
pub enum SessionsCmd {
    /// The sessions under --sessions-dir: name, duration, messages, size, state.
    List {
        #[arg(long)]
        json: bool,
    },
    /// One session: streams and message counts, duration, metadata, job results, models.
    Inspect {
        /// A session name under --sessions-dir, a session folder, or an .mcap file.
        session: String,
        #[arg(long)]
        json: bool,
    },
}

#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// A session name under --sessions-dir, a session folder, or an .mcap file.
    pub session: String,
    /// No TUI: print the replayed stream on stdout.
    #[arg(long)]
    pub headless: bool,
    /// Playback speed (1 = as recorded; 0 = as fast as possible with --headless, 1 in the TUI).
    #[arg(long, default_value_t = 0.0)]
    pub speed: f64,
    /// Start at this clock time, seconds.
    #[arg(long)]
    pub from: Option<f64>,
    /// Re-run the recorded commands through the engine on the replayed devices and compare the joint
    /// commands with the recorded ones (exit status 1 when they differ).
    #[arg(long)]
    pub rerun: bool,
    /// Print one JSON object per replayed item.
    #[arg(long)]
    pub json: bool,
}

fn session_path(root: &Path, name: &str) -> PathBuf {
    softgrasp_engine::session::resolve(root, name)
}

pub fn run(root: &Path, cmd: &SessionsCmd) -> Result<ExitCode> {
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    match cmd {
        SessionsCmd::List { json } => {
            let list = inspect::list(root).with_context(|| format!("--sessions-dir {}", root.display()))?;
            if *json {
                let v: Vec<serde_json::Value> = list
                    .iter()
                    .map(|(name, s)| match s {
                        Ok(s) => serde_json::to_value(s).unwrap_or_default(),
                        Err(e) => serde_json::json!({"name": name, "error": e.to_string()}),
                    })
                    .collect();
                writeln!(out, "{}", serde_json::to_string_pretty(&v)?)?;
                return Ok(ExitCode::SUCCESS);
            }
            if list.is_empty() {
                writeln!(out, "no sessions under {}", root.display())?;
            }
            writeln!(
                out,
                "{:<24} {:>10} {:>10} {:>10}  state",
                "session", "duration", "messages", "size"
            )?;
            for (name, s) in &list {
                match s {
                    Ok(s) => writeln!(
                        out,
                        "{:<24} {:>9.1}s {:>10} {:>9.1}K  {}",
                        name,
                        s.duration_s,
                        s.messages,
                        s.bytes as f64 / 1024.0,
                        state(s)
                    )?,
                    Err(e) => writeln!(out, "{name:<24} unreadable: {e}")?,
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        SessionsCmd::Inspect { session, json } => {
            let p = session_path(root, session);
            let s = inspect::inspect(&p).with_context(|| format!("session {session}"))?;
            if *json {
                writeln!(out, "{}", serde_json::to_string_pretty(&s)?)?;
            } else {
                print_summary(&mut out, &s)?;
            }
            if let Some(w) = &s.warning {
                eprintln!("softgrasp: warning: {w}");
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn state(s: &SessionSummary) -> &'static str {
    if s.finished {
        "finished"
    } else {
        "recovered (not finished; see inspect)"
    }
}

fn print_summary(out: &mut impl Write, s: &SessionSummary) -> Result<()> {
    writeln!(out, "session   {}", s.name)?;
    writeln!(
        out,
        "file      {} ({} bytes, {} chunks, {})",
        s.path.display(),
        s.bytes,
        s.chunks,
        state(s)
    )?;
    writeln!(
        out,
        "time      {:.3} .. {:.3} s ({:.3} s)",
        s.start_s, s.end_s, s.duration_s
    )?;
    for (k, v) in &s.metadata {
        writeln!(out, "meta      {k} = {v}")?;
    }
    writeln!(out, "streams   {} messages", s.messages)?;
    for st in &s.streams {
        writeln!(out, "  {:<20} {:>9}  {}", st.stream, st.messages, st.schema)?;
    }
    if !s.jobs.is_empty() {
        writeln!(out, "jobs")?;
        for j in &s.jobs {
            writeln!(out, "  [{:9.3}] {} {}: {}", j.time, j.job, j.outcome, j.detail)?;
        }
    }
    if !s.models.is_empty() {
        writeln!(out, "models    {}", s.models.join(", "))?;
    }
    Ok(())
}

/// `replay`: the TUI on the replayed session, or with `--headless` play the recording (or rerun it) and
/// print what passes.
pub fn replay(root: &Path, args: &ReplayArgs, app: &crate::app::AppArgs) -> Result<ExitCode> {
    let p = session_path(root, &args.session);
    let mode = if args.rerun {
        ReplayMode::Rerun
    } else {
        ReplayMode::Watch
    };
    let mut src = ReplaySource::open(&p, mode).with_context(|| format!("session {}", args.session))?;
    for w in src.warnings() {
        eprintln!("softgrasp: warning: {w}");
    }
    if !(args.speed.is_finite() && args.speed >= 0.0) {
        anyhow::bail!("--speed {}: expected a number >= 0", args.speed);
    }
    if !args.headless {
        if args.json {
            anyhow::bail!("replay --json prints the stream: it needs --headless");
        }
        // The TUI starts at 1x unless --speed says otherwise (0, as fast as possible, is for --headless).
        crate::app::run_replay(src, app, args.speed, args.from)?;
        return Ok(ExitCode::SUCCESS);
    }
    let mut engine = src.build_engine(false).context("building the replay engine")?;
    // A rerun's grasp uses the layout a live run here would.
    crate::setup::configure(&mut engine)?;
    if args.speed > 0.0 {
        src.set_speed(args.speed)?;
    }
    if let Some(t) = args.from {
        src.seek(&mut engine, t)?;
    }
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let step = std::time::Duration::from_millis(20);
    while !src.at_end() {
        let items = if args.speed > 0.0 {
            std::thread::sleep(step);
            src.advance(&mut engine, step.as_secs_f64())
        } else {
            src.run_to_end(&mut engine)
        };
        for i in items {
            if args.json {
                writeln!(
                    out,
                    "{}",
                    serde_json::json!({"time": i.time, "stream": i.stream, "message": i.message})
                )?;
            } else {
                writeln!(out, "[{:9.3}] {:<18} {}", i.time, i.stream, i.message)?;
            }
        }
        out.flush()?;
    }
    let mut code = ExitCode::SUCCESS;
    if args.rerun {
        let c = src.comparison()?;
        if args.json {
            writeln!(out, "{}", serde_json::json!({"comparison": c}))?;
        } else if c.identical() {
            writeln!(
                out,
                "rerun: {} joint commands, identical to the recording",
                c.replayed
            )?;
        } else {
            writeln!(
                out,
                "rerun: DIFFERS: {} recorded, {} replayed, {} equal from the start; first difference {:?}",
                c.recorded, c.replayed, c.matching, c.first_mismatch
            )?;
            code = ExitCode::FAILURE;
        }
    }
    for w in src.warnings() {
        eprintln!("softgrasp: warning: {w}");
    }
    Ok(code)
}
