//! `softgrasp grasp` (the reach -> servo -> grasp task, headless on the simulator) and the grasp side of
//! `softgrasp eval`: `eval grasp` (success rate over random reachable cubes) and `eval servo` (Fig. 8).
//!
//! The task needs trained models: `--session DIR` loads them, else the simulator babbles and trains first
//! with the global `--seed` (the `eval` commands' own helper, [`crate::cli_eval::prepared`]).

use crate::cli_eval::Models;
use crate::live::{Bar, Live};
use crate::setup::{build_engine, DeviceArgs, Pace};
use anyhow::{bail, Context, Result};
use softgrasp_engine::jobs::grasp::{Phase, Planned};
use softgrasp_engine::learned::Learned;
use softgrasp_engine::tactile::SensorLayout;
use softgrasp_engine::{Command, Event};
use softgrasp_eval::grasp::{self as eval_grasp, GraspEval, GraspReport, ServoReport};
use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args, Debug, Clone)]
pub struct GraspArgs {
    /// Target cube id (default: the selected cube, else the first target cube the camera sees).
    #[arg(long)]
    pub target: Option<u32>,
    /// One CPG action per step: each plan is printed, then stdin says `step` (or an empty line), `run`,
    /// `abort` or `release`.
    #[arg(long)]
    pub step: bool,
    /// Gripper layout file (sensors, mount, servo gains); default config/gripper_layout.toml when present,
    /// else the built-in copy of it.
    #[arg(long)]
    pub layout: Option<PathBuf>,
    /// Models: `--session DIR`, else babble and train first; `--json` prints one JSON object per event.
    #[command(flatten)]
    pub models: Models,
}

#[derive(clap::Args, Debug, Clone)]
pub struct EvalGraspArgs {
    /// Trials (the global --seed seeds the cube placements, the simulated worlds and the training).
    #[arg(long, default_value_t = 100)]
    pub trials: usize,
    /// Gripper layout file (default as for `softgrasp grasp`).
    #[arg(long)]
    pub layout: Option<PathBuf>,
    #[command(flatten)]
    pub models: Models,
}

#[derive(clap::Args, Debug, Clone)]
pub struct EvalServoArgs {
    /// Runs per direction (the global --seed seeds them).
    #[arg(long, default_value_t = 20)]
    pub runs: usize,
    /// Gripper layout file (default as for `softgrasp grasp`).
    #[arg(long)]
    pub layout: Option<PathBuf>,
    #[command(flatten)]
    pub models: Models,
}

fn layout(path: &Option<PathBuf>) -> Result<SensorLayout> {
    crate::setup::gripper_layout(path.as_deref())
}

/// The models of `--session`, or babbled and trained first (the `eval` commands' own helper), handed
/// back out of that engine.
fn trained_models(devices: &DeviceArgs, models: &Models, live: &mut Live) -> Result<Learned> {
    let (mut engine, _handle) = crate::cli_eval::prepared(devices, models, live)?;
    Ok(std::mem::take(engine.learned_mut()))
}

fn print_events(events: &[Event], json: bool, bar: &Bar) -> Result<()> {
    let mut text = Vec::new();
    write_events(events, json, &mut text)?;
    if text.is_empty() {
        // Nothing to print: the bar stays where it is.
        return Ok(());
    }
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    bar.above_stdout(|| out.write_all(&text).and_then(|()| out.flush()))?;
    Ok(())
}

fn write_events(events: &[Event], json: bool, out: &mut impl Write) -> Result<()> {
    for e in events {
        if json {
            writeln!(out, "{}", serde_json::to_string(e)?)?;
            continue;
        }
        let text = match e {
            Event::TaskPhase { time, phase, .. } => format!("[{time:9.3}] grasp: phase {}", phase.name()),
            Event::TaskPlanned {
                time,
                step,
                phase,
                action,
                plan,
            } => {
                let mut s = format!("[{time:9.3}] grasp: step {step} ({}): {action}", phase.name());
                let joints = match plan {
                    Planned::Reach { plan, .. } | Planned::Servo { plan, .. } => Some(plan),
                    Planned::Inflate { .. } => None,
                };
                if let Some(p) = joints {
                    let f = |v: &[f64; 4]| v.iter().map(|x| format!("{x:+.4}")).collect::<Vec<_>>().join(" ");
                    s.push_str(&format!("  Δθ [{}] rad  α [{}]", f(&p.delta), f(&p.alpha)));
                }
                if let Planned::Servo {
                    translation_gripper, ..
                } = plan
                {
                    let mm: Vec<String> = translation_gripper
                        .iter()
                        .map(|x| format!("{:+.1}", 1000.0 * x))
                        .collect();
                    s.push_str(&format!("  move [{}] mm (gripper frame)", mm.join(" ")));
                }
                s
            }
            Event::JobFinished { time, job, detail } => match detail.as_grasp() {
                Some(g) => {
                    let brief = serde_json::json!({
                        "phase": g.phase, "servo_steps": g.servo_steps, "reaches": g.reaches,
                        "aligned": g.aligned, "alignment_cm": g.alignment_cm, "seconds": g.seconds,
                    });
                    format!("[{time:9.3}] {job}: done {brief}")
                }
                None => format!("[{time:9.3}] {job}: done {}", detail.to_json()),
            },
            Event::JobFailed {
                time, job, reason, ..
            } => format!("[{time:9.3}] {job}: FAILED {reason}"),
            Event::Warning { time, message } => format!("[{time:9.3}] warning: {message}"),
            Event::EStop { time, reason } => format!("[{time:9.3}] E-STOP: {reason}"),
            _ => continue,
        };
        writeln!(out, "{text}")?;
    }
    Ok(())
}

/// `softgrasp grasp`.
pub fn run_grasp(devices: &DeviceArgs, args: &GraspArgs) -> Result<ExitCode> {
    let gripper_layout = layout(&args.layout)?;
    let json = args.models.json;
    // Paced progress for the training first (a line on stderr off a terminal) and the task's JSON.
    let mut live = Live::new(Bar::on_stderr(), true);
    live.label = "grasp:".into();
    let learned = trained_models(devices, &args.models, &mut live)?;
    // The recording (--record) starts once the models are in: the session keeps them as what was
    // learned before it, and a rerun starts from them.
    let unrecorded = DeviceArgs {
        record: None,
        ..devices.clone()
    };
    let mut engine = build_engine(&unrecorded, Pace::AsFastAsPossible)?;
    engine.set_config(softgrasp_engine::jobs::EngineConfig {
        gripper_layout,
        ..engine.config().clone()
    });
    let _quit = crate::setup::watch_signals(engine.estop_handle())?;
    *engine.learned_mut() = learned;
    if let Some(name) = &devices.record {
        engine
            .submit(Command::Record { name: name.clone() })
            .with_context(|| format!("--record {name}"))?;
    }
    let grasp = Command::Grasp {
        target: args.target,
        step: args.step,
    };
    engine.submit(grasp)?;
    let stdin = std::io::stdin();
    let mut lines = stdin.lock().lines();
    let bar = live.bar.clone();
    let mut print = |events: &[Event]| print_events(events, json, &bar);
    loop {
        print(&engine.drain_events())?;
        live.run_until_idle(&mut engine, 600.0, &mut print)??;
        print(&engine.drain_events())?;
        let state = engine.state();
        let Some(job) = state.job else { break };
        // The task waits for the operator: its plan is printed above.
        live.bar.clear();
        if !json {
            eprint!("step / run / abort / release > ");
        }
        let line = match lines.next() {
            Some(l) => l.context("reading stdin")?,
            None => "abort".to_string(),
        };
        let word = line.trim();
        let cmd = match word {
            "" | "step" | "s" => Command::Step,
            "run" | "r" => Command::Run,
            "abort" | "a" | "q" => Command::Abort,
            "release" => Command::Release,
            other => {
                eprintln!(
                    "softgrasp: {other:?}: type step, run, abort or release (job {})",
                    job.name
                );
                continue;
            }
        };
        if let Err(e) = engine.submit(cmd) {
            eprintln!("softgrasp: {e}");
        }
    }
    live.bar.clear();
    let last = engine.state().last;
    engine.shutdown()?;
    let holding = last
        .as_ref()
        .and_then(|l| l.as_grasp())
        .is_some_and(|g| g.phase == Phase::Holding);
    Ok(if holding {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// `softgrasp eval grasp`.
pub fn run_eval_grasp(devices: &DeviceArgs, args: &EvalGraspArgs) -> Result<ExitCode> {
    if args.trials == 0 {
        bail!("--trials must be at least 1");
    }
    let layout = layout(&args.layout)?;
    let mut live = crate::cli_eval::eval_live("grasp", args.models.json);
    let mut learned = trained_models(devices, &args.models, &mut live)?;
    let mut eval = GraspEval::new(args.trials, devices.seed);
    eval.layout = layout;
    eval.camera = crate::cli_camera::eval_camera(devices)?;
    if let Some(p) = &devices.sim_config {
        eval.sim =
            softgrasp_sim::SimConfig::load(p).with_context(|| format!("--sim-config {}", p.display()))?;
    }
    let json = args.models.json;
    let (bar, total) = (&live.bar, args.trials as u64);
    bar.show("eval grasp: trials", 0, total);
    let report = eval_grasp::eval_grasp(&mut learned, &eval, |t| {
        bar.show("eval grasp: trials", t.index as u64 + 1, total);
        if !json {
            bar.eprintln(&format!(
                "trial {:3}: {} phase {:8} servo steps {} reaches {} alignment {} {}",
                t.index,
                if t.success { "ok  " } else { "FAIL" },
                t.phase,
                t.servo_steps,
                t.reaches,
                t.alignment_cm
                    .map(|a| format!("{a:.2} cm"))
                    .unwrap_or_else(|| "-".into()),
                t.error.as_deref().unwrap_or("")
            ));
        }
    });
    bar.clear();
    print_grasp_report(&report, json)?;
    Ok(ExitCode::SUCCESS)
}

fn print_grasp_report(r: &GraspReport, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(r)?);
        return Ok(());
    }
    let s = &r.summary;
    println!("grasp evaluation, seed {}: {} trials", r.seed, s.trials);
    println!(
        "  success rate      {:.1} % ({} of {})",
        100.0 * s.success_rate,
        s.successes,
        s.trials
    );
    println!(
        "  alignment         mean {:.2} cm, max {:.2} cm (lateral mean {:.2} cm)",
        s.alignment_cm_mean, s.alignment_cm_max, s.lateral_cm_mean
    );
    println!(
        "  servo steps       median {}, mean {:.2}, max {}",
        s.servo_steps_median, s.servo_steps_mean, s.servo_steps_max
    );
    println!("  reaches           mean {:.2}", s.reaches_mean);
    println!(
        "  time per phase    reach {:.2} s, servo {:.2} s, grasp {:.2} s (simulated); wall {:.1} s in all",
        s.seconds_mean.reach, s.seconds_mean.servo, s.seconds_mean.grasp, s.wall_seconds
    );
    Ok(())
}

/// `softgrasp eval servo`.
pub fn run_eval_servo(devices: &DeviceArgs, args: &EvalServoArgs) -> Result<ExitCode> {
    if args.runs == 0 {
        bail!("--runs must be at least 1");
    }
    if crate::cli_camera::eval_camera(devices)?.is_some() {
        bail!(
            "--camera {}: `eval servo` pokes the fingers on the simulator's ideal camera only (its runs measure \
             the tactile servo, not detection); `eval reach` and `eval grasp` take --camera sim-render",
            devices.camera
        );
    }
    let layout = layout(&args.layout)?;
    let mut live = crate::cli_eval::eval_live("servo", args.models.json);
    let mut learned = trained_models(devices, &args.models, &mut live)?;
    let sim = match &devices.sim_config {
        Some(p) => {
            softgrasp_sim::SimConfig::load(p).with_context(|| format!("--sim-config {}", p.display()))?
        }
        None => softgrasp_sim::SimConfig::default(),
    };
    let json = args.models.json;
    let bar = &live.bar;
    let (mut done, total) = (0, (eval_grasp::STIMULI.len() * args.runs) as u64);
    bar.show("eval servo: runs", 0, total);
    let report = eval_grasp::eval_servo(&mut learned, &sim, &layout, args.runs, devices.seed, |r| {
        done += 1;
        bar.show("eval servo: runs", done, total);
        if !json {
            bar.eprintln(&format!(
                "{:5} run {:2}: {} toward {:+.1} mm cos {:.2} steps {} {}",
                r.direction,
                r.run,
                if r.moved_toward { "ok  " } else { "FAIL" },
                r.toward_mm,
                r.cosine,
                r.servo_steps,
                r.error.as_deref().unwrap_or("")
            ));
        }
    });
    bar.clear();
    print_servo_report(&report, json)?;
    Ok(ExitCode::SUCCESS)
}

fn print_servo_report(r: &ServoReport, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(r)?);
        return Ok(());
    }
    println!("tactile servoing (Fig. 8), seed {}", r.seed);
    for d in &r.summary {
        println!(
            "  {:6} moved toward the stimulus in {} of {} runs; along it mean {:.1} mm, min {:.1} mm; cos min {:.2}",
            d.direction, d.moved_toward, d.runs, d.toward_mm_mean, d.toward_mm_min, d.cosine_min
        );
    }
    Ok(())
}
