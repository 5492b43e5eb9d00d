//! `softgrasp eval reach | trajectory | modulation` (the paper's figures beside ours) and the headless
//! learning commands `softgrasp babble`, `train` and `reach`, all on one engine.
//!
//! Every eval uses the models of `--session DIR` when given, else babbles and trains them first on the
//! simulator (simulated clock, seeded by the global `--seed`). The learner sees only the arm's encoders
//! and the camera; the evaluator uses the simulator's ground truth to choose reachable targets and to
//! measure the errors.

use crate::live::{Bar, Live, MAX_COMMAND_SECONDS};
use crate::setup::{build_engine, DeviceArgs, Pace};
use anyhow::{bail, Context, Result};
use softgrasp_engine::command::{BabbleKind, NetKind, ReachTarget};
use softgrasp_engine::{Command, Engine, Event, Pose};
use softgrasp_eval::{self as eval, ModulationReport, ReachReport, Shape, TrainPlan, TrajectoryReport};
use softgrasp_sim::{SimConfig, SimHandle};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Where the models come from.
#[derive(clap::Args, Debug, Clone)]
pub struct Models {
    /// Session folder with trained models (`DIR/models/`); without it the simulator babbles and trains
    /// first, seeded by --seed.
    #[arg(long)]
    pub session: Option<PathBuf>,
    /// Modulation babbling actions when training first (each gives one sample per joint).
    #[arg(long, default_value_t = 400)]
    pub modulation_actions: usize,
    /// IK babbling samples when training first (the paper's 10,000).
    #[arg(long, default_value_t = 10_000)]
    pub ik_samples: usize,
    /// Save the models trained here to this session folder.
    #[arg(long)]
    pub save: Option<PathBuf>,
    /// Print one JSON object (the report) on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Subcommand, Debug)]
pub enum EvalCmd {
    /// The whole grasp task on random reachable cubes (success rate, servo steps, alignment).
    Grasp(crate::cli_grasp::EvalGraspArgs),
    /// Tactile servoing, paper Fig. 8: pokes from above, right and left; the hand must move toward them.
    Servo(crate::cli_grasp::EvalServoArgs),
    /// Reach random reachable cube poses (paper V.A: 30 trials, mean 0.43 cm, max 2.13 cm): the hand
    /// cube's pose at random joints inside the trained workspace, where the camera sees it and the arm is
    /// at least 1 cm from the self-collision body model.
    Reach {
        #[arg(long, default_value_t = 30)]
        trials: usize,
        /// JSON list of {"position": [x,y,z], "rotvec": [..]} targets in the camera frame (metres,
        /// radians) instead of random ones.
        #[arg(long)]
        targets: Option<PathBuf>,
        /// Closed-loop refinement with the camera after each move.
        #[arg(long)]
        refine: bool,
        #[command(flatten)]
        models: Models,
    },
    /// Follow the paper's trajectories (V.B): `line` (15 cm along -Y) or `square` (4 cm x 4 cm), runs A
    /// (fixed orientation) and B (orientation updated after each step).
    Trajectory {
        #[arg(value_parser = ["line", "square"])]
        shape: String,
        #[arg(long)]
        refine: bool,
        #[command(flatten)]
        models: Models,
    },
    /// One frame's hand-cube pose against the truth at random arm poses 0.5-0.9 m from the camera
    /// (median and 90th percentile of the position and orientation errors, gross errors over 2 cm):
    /// what the camera, e.g. `--camera sim-render`'s webcam model, gives the learner.
    Camera {
        #[arg(long, default_value_t = 60)]
        poses: usize,
        #[arg(long)]
        json: bool,
    },
    /// Per-joint modulation error (paper: about 0.0003 rad) and the IK net's per-joint error histograms.
    Modulation {
        /// CPG actions to random configurations.
        #[arg(long, default_value_t = 100)]
        actions: usize,
        #[command(flatten)]
        models: Models,
    },
}

fn sim_config(devices: &DeviceArgs) -> Result<SimConfig> {
    if devices.robot != "sim" {
        bail!(
            "eval runs on the simulator only (it measures with the simulator's ground truth); drop --robot"
        );
    }
    match &devices.sim_config {
        Some(p) => SimConfig::load(p).with_context(|| format!("--sim-config {}", p.display())),
        None => Ok(SimConfig::default()),
    }
}

fn progress_printer(json: bool, bar: &Bar) -> impl FnMut(&Event) {
    let bar = bar.clone();
    move |e: &Event| {
        if json {
            return;
        }
        match e {
            Event::JobFinished { job, detail, .. }
                if job.starts_with("babble") || job.starts_with("train") =>
            {
                bar.eprintln(&format!("  {job}: {detail}"))
            }
            Event::Warning { message, .. } => bar.eprintln(&format!("  warning: {message}")),
            // Off a terminal, how far the babbling and training are (on one, the bar shows it).
            Event::JobProgress { job, done, total, .. } if !bar.is_drawn() => {
                bar.eprintln(&format!("  {job}: {done}/{total}"))
            }
            _ => {}
        }
    }
}

/// `softgrasp_eval::babble_and_train` (babble modulation, train modulation, babble ik, train ik,
/// as an operator would), with each command's events handed out while it runs: the bar follows the
/// babbling and the training, the longest phases of an evaluation.
fn babble_and_train(
    engine: &mut Engine,
    plan: &TrainPlan,
    live: &mut Live,
    sink: &mut dyn FnMut(&Event),
) -> Result<()> {
    let phases = [
        (
            BabbleKind::Modulation,
            plan.modulation_actions,
            NetKind::Modulation,
        ),
        (BabbleKind::Ik, plan.ik_samples, NetKind::Ik),
    ];
    for (kind, samples, net) in phases {
        let babble = Command::Babble {
            kind,
            samples: Some(samples),
            seed: Some(plan.seed),
        };
        for cmd in [babble, Command::Train { net, epochs: None }] {
            let out = &mut |events: &[Event]| -> Result<()> {
                events.iter().for_each(&mut *sink);
                Ok(())
            };
            live.run_command(engine, cmd, MAX_COMMAND_SECONDS, out)?
                .map_err(|e| anyhow::anyhow!("{e}"))?;
        }
    }
    Ok(())
}

/// An engine on the simulator with its ground truth, models loaded or trained (the bar of `live`
/// following the babbling and training).
pub(crate) fn prepared(
    devices: &DeviceArgs,
    models: &Models,
    live: &mut Live,
) -> Result<(Engine, SimHandle)> {
    // `--camera sim-render`: the learner sees detections from rendered images, in training too.
    let camera = crate::cli_camera::eval_camera(devices)?;
    let (mut engine, handle) =
        eval::sim_engine_with_camera(&sim_config(devices)?, devices.seed, camera.as_ref());
    let mut sink = progress_printer(models.json, &live.bar);
    match &models.session {
        Some(dir) => {
            eval::run_command(
                &mut engine,
                Command::Load {
                    dir: dir.display().to_string(),
                },
                &mut sink,
            )
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("loading models from {}", dir.display()))?;
            let l = engine.learned();
            if l.ik_net.is_none() || l.modulation_models().is_none() {
                bail!(
                    "{}: no trained models there (need models/ik.json and models/modulation-*.json)",
                    dir.display()
                );
            }
        }
        None => {
            if !models.json {
                live.bar.eprintln(&format!(
                    "softgrasp: no --session: babbling {} modulation actions and {} IK samples, then training (seed {})",
                    models.modulation_actions, models.ik_samples, devices.seed
                ));
            }
            let plan = TrainPlan {
                modulation_actions: models.modulation_actions,
                ik_samples: models.ik_samples,
                seed: devices.seed,
            };
            babble_and_train(&mut engine, &plan, live, &mut sink)?;
        }
    }
    if let Some(dir) = &models.save {
        eval::run_command(
            &mut engine,
            Command::Save {
                dir: dir.display().to_string(),
            },
            &mut sink,
        )
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok((engine, handle))
}

fn print_camera(report: &eval::camera::CameraReport, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(report)?);
        return Ok(());
    }
    let s = &report.summary;
    let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
    println!(
        "eval camera (seed {}): hand cube seen in {} of {} poses at {:.1}-{:.1} m; position error median {} mm, \
         p90 {} mm; orientation median {} deg, p90 {} deg; {} gross (over {:.0} mm), {} ambiguous",
        report.seed,
        s.seen,
        s.poses,
        eval::camera::DISTANCE_RANGE.0,
        eval::camera::DISTANCE_RANGE.1,
        f(s.position_median_mm),
        f(s.position_p90_mm),
        f(s.orientation_median_deg),
        f(s.orientation_p90_deg),
        s.gross,
        eval::camera::GROSS_ERROR * 1000.0,
        s.ambiguous
    );
    Ok(())
}

fn load_targets(path: &Path) -> Result<Vec<Pose>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("--targets {}", path.display()))?;
    let targets: Vec<Pose> = serde_json::from_str(&text).with_context(|| {
        format!(
            "--targets {}: expected a JSON list of {{\"position\": [x,y,z], \"rotvec\": [rx,ry,rz]}}",
            path.display()
        )
    })?;
    if targets.is_empty() {
        bail!("--targets {}: the list is empty", path.display());
    }
    if let Some(i) = targets.iter().position(|t| !t.is_finite()) {
        bail!("--targets {}: target {i} is not finite", path.display());
    }
    Ok(targets)
}

/// The bar and runner of an `eval` subcommand, its phases labelled `eval WHAT`; without `--json` the
/// training phases get paced `job_progress` too (printed on stderr when it is no terminal).
pub(crate) fn eval_live(what: &str, json: bool) -> Live {
    let mut live = Live::new(Bar::on_stderr(), !json);
    live.label = format!("eval {what}:");
    live
}

pub fn run_eval(devices: &DeviceArgs, cmd: &EvalCmd) -> Result<ExitCode> {
    if devices.robot != "sim" {
        // Every figure of `eval` compares the arm's true pose, which only a simulated world knows.
        bail!(
            "eval refused: --robot {}: `eval` measures on simulated worlds against their ground truth, which a \
             real arm does not have; on the robot, babble, train and reach with the camera that sees it \
             (--camera SOURCE --intrinsics FILE)",
            devices.robot
        );
    }
    match cmd {
        EvalCmd::Grasp(args) => return crate::cli_grasp::run_eval_grasp(devices, args),
        EvalCmd::Servo(args) => return crate::cli_grasp::run_eval_servo(devices, args),
        EvalCmd::Reach {
            trials,
            targets,
            refine,
            models,
        } => {
            let targets = targets.as_deref().map(load_targets).transpose()?;
            if targets.is_none() && *trials == 0 {
                bail!("--trials must be at least 1");
            }
            let mut live = eval_live("reach", models.json);
            let (mut engine, handle) = prepared(devices, models, &mut live)?;
            let json = models.json;
            let bar = &live.bar;
            let mut sink = progress_printer(json, bar);
            let total = targets.as_ref().map_or(*trials, Vec::len) as u64;
            bar.show("eval reach: trials", 0, total);
            let spec = eval::ReachSpec {
                trials: *trials,
                seed: devices.seed,
                targets,
                refine: *refine,
            };
            let report = eval::eval_reach(&mut engine, &handle, &spec, &mut sink, &mut |t| {
                bar.show("eval reach: trials", t.trial as u64 + 1, total);
                if !json {
                    bar.eprintln(&format!(
                        "  trial {:3}: error {:6.3} cm  (camera saw {}, nearest sample {:.3})",
                        t.trial,
                        t.error_cm,
                        t.observed_error_cm
                            .map(|e| format!("{e:.3} cm"))
                            .unwrap_or_else(|| "-".into()),
                        t.nearest_sample
                    ))
                }
            })
            .map_err(|e| anyhow::anyhow!("{e}"))?;
            bar.clear();
            print_reach(&report, json)?;
        }
        EvalCmd::Camera { poses, json } => {
            if *poses == 0 {
                bail!("--poses must be at least 1");
            }
            let camera = crate::cli_camera::eval_camera(devices)?;
            let live = eval_live("camera", *json);
            let bar = &live.bar;
            bar.show("eval camera: poses", 0, *poses as u64);
            let report = eval::camera::eval_camera(
                &sim_config(devices)?,
                devices.seed,
                camera.as_ref(),
                *poses,
                &mut |t| bar.show("eval camera: poses", t.trial as u64 + 1, *poses as u64),
            )
            .map_err(|e| anyhow::anyhow!("eval camera: {e}"))?;
            bar.clear();
            print_camera(&report, *json)?;
        }
        EvalCmd::Trajectory {
            shape,
            refine,
            models,
        } => {
            let shape = if shape == "line" {
                Shape::Line
            } else {
                Shape::Square
            };
            let mut live = eval_live("trajectory", models.json);
            let (mut engine, handle) = prepared(devices, models, &mut live)?;
            let bar = &live.bar;
            let mut printer = progress_printer(models.json, bar);
            // Runs A and B, one reach a way-point.
            let (mut points, total) = (0, 2 * shape.offsets().len() as u64);
            bar.show("eval trajectory: way-points", 0, total);
            let mut sink = |e: &Event| {
                printer(e);
                if let Event::JobFinished { job, .. } | Event::JobFailed { job, .. } = e {
                    if job == "reach" {
                        points += 1;
                        bar.show("eval trajectory: way-points", points, total);
                    }
                }
            };
            let mut runs = Vec::new();
            for update in [false, true] {
                runs.push(
                    eval::trajectory_run_on(&mut engine, &handle, shape, update, *refine, &mut sink)
                        .map_err(|e| anyhow::anyhow!("{e}"))?,
                );
            }
            bar.clear();
            let report = TrajectoryReport {
                shape: shape.name().into(),
                seed: devices.seed,
                start_joints_deg: shape.start_deg(),
                runs,
            };
            print_trajectory(&report, models.json)?;
        }
        EvalCmd::Modulation { actions, models } => {
            if *actions == 0 {
                bail!("--actions must be at least 1");
            }
            let mut live = eval_live("modulation", models.json);
            let (mut engine, handle) = prepared(devices, models, &mut live)?;
            let mut sink = progress_printer(models.json, &live.bar);
            // eval_modulation drives the arm itself and tells nothing until it ends: a spinner.
            live.bar
                .show(&format!("eval modulation: {actions} CPG actions"), 0, 0);
            let report = eval::eval_modulation(&mut engine, &handle, *actions, devices.seed, &mut sink)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            live.bar.clear();
            print_modulation(&report, models.json)?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn print_reach(r: &ReachReport, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(r)?);
        return Ok(());
    }
    let s = &r.summary;
    println!(
        "reach, {} trials, seed {}, {}",
        s.trials,
        r.seed,
        if r.refine {
            "closed-loop refinement"
        } else {
            "open loop"
        }
    );
    println!("{:<10} {:>10} {:>10}", "", "ours", "paper");
    println!("{:<10} {:>7.3} cm {:>7.2} cm", "mean", s.mean_cm, s.paper_mean_cm);
    println!("{:<10} {:>7.3} cm {:>10}", "median", s.median_cm, "-");
    println!("{:<10} {:>7.3} cm {:>7.2} cm", "max", s.max_cm, s.paper_max_cm);
    Ok(())
}

fn print_trajectory(r: &TrajectoryReport, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(r)?);
        return Ok(());
    }
    println!(
        "trajectory {}, seed {}, start joints {:?} deg",
        r.shape, r.seed, r.start_joints_deg
    );
    println!(
        "{:<4} {:>26} {:>26} {:>10}",
        "run", "end error Y / X / Z (ours)", "paper", "mean 3-D"
    );
    for run in &r.runs {
        let e = run.end_error_yxz_cm;
        let paper = run
            .paper_end_error_yxz_cm
            .map(|p| format!("{:.1} / {:.1} / {:.1} cm", p[0], p[1], p[2]))
            .unwrap_or_else(|| "-".into());
        println!(
            "{:<4} {:>26} {:>26} {:>7.3} cm",
            run.variant,
            format!("{:.3} / {:.3} / {:.3} cm", e[0], e[1], e[2]),
            paper,
            run.mean_error_cm
        );
    }
    Ok(())
}

fn print_modulation(r: &ModulationReport, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(r)?);
        return Ok(());
    }
    println!("modulation error (true Δθ - wanted Δθ), seed {}", r.seed);
    println!(
        "{:<16} {:>8} {:>14} {:>14} {:>14}",
        "joint", "actions", "mean |e| rad", "rmse rad", "max |e| rad"
    );
    for m in &r.modulation {
        println!(
            "{:<16} {:>8} {:>14.6} {:>14.6} {:>14.6}",
            m.joint.name(),
            m.samples,
            m.mean_abs_rad,
            m.rmse_rad,
            m.max_abs_rad
        );
    }
    println!(
        "mean over joints: {:.6} rad (paper: about {:.4} rad)",
        r.modulation_mean_abs_rad, r.paper_modulation_rad
    );
    if !r.ik.is_empty() {
        println!("\nIK net error on its test split (θ_net - θ_recorded), per joint:");
        for j in &r.ik {
            let h = &j.histogram;
            let peak = h.counts.iter().copied().max().unwrap_or(0).max(1);
            let bars: String = h
                .counts
                .iter()
                .map(|&c| [' ', '▁', '▂', '▃', '▄', '▅', '▆', '▇', '█'][(c * 8).div_ceil(peak) as usize])
                .collect();
            println!(
                "{:<16} rmse {:.5} rad  max {:.5} rad  [{:+.4} .. {:+.4}] |{bars}|",
                j.joint.name(),
                j.rmse_rad,
                j.max_abs_rad,
                h.lo,
                h.hi
            );
        }
    }
    Ok(())
}

// ----- headless learning commands: `softgrasp babble | train | reach` -----

#[derive(clap::Args, Debug)]
pub struct BabbleArgs {
    #[arg(value_parser = ["modulation", "ik"])]
    pub kind: String,
    /// Samples (IK) or actions (modulation); defaults: 10,000 and 300.
    #[arg(long)]
    pub samples: Option<usize>,
    /// Session folder: loaded first when it exists; every sample is appended to DIR/data/ as it is
    /// taken; the models are saved there at the end.
    #[arg(long)]
    pub session: PathBuf,
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    #[arg(value_parser = ["modulation", "ik"])]
    pub net: String,
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Session folder with the data (DIR/data/); the trained models are saved to DIR/models/.
    #[arg(long)]
    pub session: PathBuf,
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args, Debug)]
pub struct ReachArgs {
    /// Target pose in the camera frame: x,y,z,rx,ry,rz (metres, rotation vector in radians).
    #[arg(long, allow_hyphen_values = true, conflicts_with = "target")]
    pub pose: Option<String>,
    /// Target cube id, as the camera sees it.
    #[arg(long)]
    pub target: Option<u32>,
    #[arg(long)]
    pub refine: bool,
    /// Session folder with trained models.
    #[arg(long)]
    pub session: PathBuf,
    #[arg(long)]
    pub json: bool,
}

/// One line on stdout, with the bar out of the way.
fn out_line(bar: &Bar, line: &str) -> Result<()> {
    use std::io::Write;
    bar.above_stdout(|| writeln!(std::io::stdout().lock(), "{line}"))?;
    Ok(())
}

fn print_event(e: &Event, json: bool, bar: &Bar) -> Result<()> {
    if json {
        return out_line(bar, &serde_json::to_string(e)?);
    }
    match e {
        // On a terminal the bar shows it.
        Event::JobProgress { job, done, total, .. } if !bar.is_drawn() => {
            bar.eprintln(&format!("  {job}: {done}/{total}"))
        }
        Event::TrainingEpoch {
            net,
            epoch,
            train_rmse,
            test_rmse,
            ..
        } if epoch % 50 == 0 => bar.eprintln(&format!(
            "  {net} epoch {epoch}: train {train_rmse:.5} test {test_rmse:.5}"
        )),
        Event::ReachPlanned {
            iteration,
            delta,
            alpha,
            nearest_sample,
            ..
        } => out_line(
            bar,
            &format!(
                "plan {iteration}: Δθ {:?} α {:?} (nearest sample {nearest_sample:.3})",
                delta.map(|d| (d * 1e4).round() / 1e4),
                alpha.map(|a| (a * 1e4).round() / 1e4)
            ),
        )?,
        Event::ReachResult {
            iteration, error_cm, ..
        } => out_line(
            bar,
            &format!(
                "result {iteration}: camera error {}",
                error_cm
                    .map(|e| format!("{e:.3} cm"))
                    .unwrap_or_else(|| "hand cube not seen".into())
            ),
        )?,
        Event::JobFinished { job, detail, .. } => out_line(bar, &format!("{job}: done {detail}"))?,
        Event::JobFailed { job, reason, .. } => bar.eprintln(&format!("{job}: FAILED {reason}")),
        Event::Warning { message, .. } => bar.eprintln(&format!("warning: {message}")),
        _ => {}
    }
    Ok(())
}

/// The bar and runner of a learning command (`babble`, `train`, `reach`); `--json` gets paced
/// `job_progress` events.
fn learning_live(json: bool) -> Live {
    Live::new(Bar::on_stderr(), json)
}

/// Run `cmd` to its end, its events printed as they come.
fn run_one(engine: &mut Engine, live: &mut Live, cmd: Command, json: bool) -> Result<()> {
    let line = cmd.to_string();
    let bar = live.bar.clone();
    let r = live.run_command(engine, cmd, MAX_COMMAND_SECONDS, &mut |events| {
        events.iter().try_for_each(|e| print_event(e, json, &bar))
    })?;
    r.map(|_| ()).map_err(|e| anyhow::anyhow!("`{line}`: {e}"))
}

fn open_session(engine: &mut Engine, live: &mut Live, dir: &Path, json: bool) -> Result<()> {
    let d = dir.display().to_string();
    if dir.join("models").is_dir() || dir.join("data").is_dir() {
        run_one(engine, live, Command::Load { dir: d }, json)
    } else {
        // A new session: create it, so every sample lands on disk as it is taken.
        run_one(engine, live, Command::Save { dir: d }, json)
    }
}

pub fn run_babble(devices: &DeviceArgs, args: &BabbleArgs) -> Result<ExitCode> {
    let mut engine = build_engine(devices, Pace::AsFastAsPossible)?;
    let mut live = learning_live(args.json);
    open_session(&mut engine, &mut live, &args.session, args.json)?;
    let kind = if args.kind == "ik" {
        BabbleKind::Ik
    } else {
        BabbleKind::Modulation
    };
    let cmd = Command::Babble {
        kind,
        samples: args.samples,
        seed: Some(devices.seed),
    };
    run_one(&mut engine, &mut live, cmd, args.json)?;
    run_one(
        &mut engine,
        &mut live,
        Command::Save {
            dir: args.session.display().to_string(),
        },
        args.json,
    )?;
    live.bar.clear();
    engine.shutdown()?;
    Ok(ExitCode::SUCCESS)
}

pub fn run_train(devices: &DeviceArgs, args: &TrainArgs) -> Result<ExitCode> {
    if !args.session.is_dir() {
        bail!(
            "--session {}: no such folder (babble into it first)",
            args.session.display()
        );
    }
    let mut engine = build_engine(devices, Pace::AsFastAsPossible)?;
    let mut live = learning_live(args.json);
    open_session(&mut engine, &mut live, &args.session, args.json)?;
    let net = if args.net == "ik" {
        NetKind::Ik
    } else {
        NetKind::Modulation
    };
    run_one(
        &mut engine,
        &mut live,
        Command::Train {
            net,
            epochs: args.epochs,
        },
        args.json,
    )?;
    run_one(
        &mut engine,
        &mut live,
        Command::Save {
            dir: args.session.display().to_string(),
        },
        args.json,
    )?;
    live.bar.clear();
    engine.shutdown()?;
    Ok(ExitCode::SUCCESS)
}

pub fn run_reach(devices: &DeviceArgs, args: &ReachArgs) -> Result<ExitCode> {
    let target = match (&args.pose, args.target) {
        (Some(p), None) => {
            let line = format!("reach pose={p}");
            match line.parse::<Command>() {
                Ok(Command::Reach { target, .. }) => target,
                Ok(_) => bail!("--pose {p}: not a pose"),
                Err(e) => bail!("--pose {p}: {e}"),
            }
        }
        (None, Some(id)) => ReachTarget::Cube(id),
        _ => bail!("give exactly one of --pose x,y,z,rx,ry,rz or --target ID"),
    };
    if !args.session.is_dir() {
        bail!("--session {}: no such folder", args.session.display());
    }
    let mut engine = build_engine(devices, Pace::AsFastAsPossible)?;
    let mut live = learning_live(args.json);
    run_one(
        &mut engine,
        &mut live,
        Command::Load {
            dir: args.session.display().to_string(),
        },
        args.json,
    )?;
    run_one(
        &mut engine,
        &mut live,
        Command::Reach {
            target,
            refine: args.refine,
        },
        args.json,
    )?;
    live.bar.clear();
    engine.shutdown()?;
    Ok(ExitCode::SUCCESS)
}
