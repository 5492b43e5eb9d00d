//! `softgrasp`: the operator's front ends on one engine. With no subcommand it starts the TUI on the
//! embedded simulator; `run SCRIPT` drives the same engine headless.

mod app;
mod cli_arm;
mod cli_camera;
mod cli_eval;
mod cli_grasp;
mod cli_sessions;
mod cli_sim;
mod cli_tactile;
mod cli_vision;
mod foxglove;
mod headless;
mod live;
mod setup;
mod sim_camera;

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "softgrasp",
    version,
    about = "Teach a NAO humanoid's right arm to reach and grasp with a soft gripper"
)]
pub struct Cli {
    #[command(flatten)]
    pub devices: setup::DeviceArgs,
    #[command(flatten)]
    pub app: app::AppArgs,
    #[command(subcommand)]
    pub command: Option<Cmd>,
}

#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// Run a script of commands headless (one command a line; `#` comments; `-` reads stdin).
    Run {
        script: PathBuf,
        /// Print one JSON object per event on stdout, as it happens.
        #[arg(long)]
        json: bool,
        /// After a failed line, report it and run the rest of the script (the exit code still says
        /// failure); without it the script stops at the first failure.
        #[arg(long)]
        keep_going: bool,
    },
    /// The reach -> tactile servo -> grasp task, headless on the simulator (`--step`: one CPG action per
    /// step, each plan printed first; stdin says step, run, abort or release).
    Grasp(cli_grasp::GraspArgs),
    /// Evaluate on the simulator and print the paper's figures beside ours (`--json` for JSON).
    Eval {
        #[command(subcommand)]
        what: cli_eval::EvalCmd,
    },
    /// Motor babbling into a session folder (every sample appended as it is taken).
    Babble(cli_eval::BabbleArgs),
    /// Train a network on a session folder's data and save it there.
    Train(cli_eval::TrainArgs),
    /// Reach a pose or a cube with a session folder's models.
    Reach(cli_eval::ReachArgs),
    /// Look inside the embedded simulator: `sim fk --joints a,b,c,d,e`, `sim observe`.
    Sim(cli_sim::SimArgs),
    /// The tactile board on a serial port (`tactile monitor --port PATH`).
    Tactile {
        #[command(subcommand)]
        command: cli_tactile::TactileCmd,
    },
    /// The arm of any --robot: `arm read [--json]`, `arm move --joints a,b,c,d,e [--speed F]`, `arm rest`.
    Arm {
        #[command(subcommand)]
        command: cli_arm::ArmCmd,
    },
    /// Recorded sessions under --sessions-dir: `sessions list`, `sessions inspect SESSION [--json]`.
    Sessions {
        #[command(subcommand)]
        command: cli_sessions::SessionsCmd,
    },
    /// Replay a recorded session (`--headless` prints it; `--rerun` re-runs and compares commands).
    Replay(cli_sessions::ReplayArgs),
    /// ArUco markers and cube poses in an image: `vision markers IMAGE --camera FILE --marker-length M`,
    /// `vision detect IMAGE --camera FILE [--cubes FILE]... [--json]`.
    Vision {
        #[command(subcommand)]
        command: cli_vision::VisionCmd,
    },
    /// The camera: `camera calibrate VIEWS... --out FILE` (ChArUco), `camera sheets --out DIR` (printable
    /// cube faces), `camera board --out PNG` (the ChArUco board to print).
    Camera {
        #[command(subcommand)]
        command: cli_camera::CameraCmd,
    },
}

fn main() -> ExitCode {
    // Before any thread allocates: OpenCV's per-frame temporaries then stay in the heap instead of being
    // page-faulted in again every frame (softgrasp_camera::heap has the measurement).
    let heap_tuned = softgrasp_camera::heap::keep_freed_memory_for_reuse();
    let cli = Cli::parse();
    let _log_guard = setup::init_logging();
    tracing::debug!(heap_tuned, "C heap thresholds for per-frame image work");
    // OpenCV's, FFmpeg's and GLib's own messages into the log file, never raw onto the terminal.
    let routed = softgrasp_camera::native_log::route_native_logs();
    tracing::debug!(?routed, "native library messages routed to the log");
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("softgrasp: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    setup::check_realtime(&cli.devices)?;
    if !matches!(cli.command, None | Some(Cmd::Replay(_))) {
        // Headless, the main thread runs the engine's control loop; the TUI gives it a thread of its own.
        setup::promote_engine_thread();
    }
    match cli.command {
        None => app::run(&cli.devices, &cli.app).map(|_| ExitCode::SUCCESS),
        Some(Cmd::Run {
            script,
            json,
            keep_going,
        }) => headless::run_script(
            &cli.devices,
            &script,
            headless::ScriptOptions { json, keep_going },
        ),
        // The evaluators build their own simulators; `--camera sim-render` gives each its rendered camera.
        Some(Cmd::Eval { what }) => cli_eval::run_eval(&cli.devices, &what),
        Some(Cmd::Grasp(args)) => cli_grasp::run_grasp(&cli.devices, &args),
        Some(Cmd::Babble(args)) => cli_eval::run_babble(&cli.devices, &args),
        Some(Cmd::Train(args)) => cli_eval::run_train(&cli.devices, &args),
        Some(Cmd::Reach(args)) => cli_eval::run_reach(&cli.devices, &args),
        Some(Cmd::Sim(args)) => cli_sim::run(&cli.devices, &args),
        Some(Cmd::Tactile { command }) => cli_tactile::run(&command, &cli.devices),
        Some(Cmd::Arm { command }) => cli_arm::run(&cli.devices, &command),
        Some(Cmd::Sessions { command }) => cli_sessions::run(&cli.devices.sessions_dir, &command),
        Some(Cmd::Replay(args)) if cli.devices.foxglove.is_some() => {
            if args.rerun || args.json || args.headless {
                anyhow::bail!(
                    "replay --foxglove plays the recording into the server as it is: no --rerun, --json or \
                     --headless with it"
                );
            }
            let path = softgrasp_engine::session::resolve(&cli.devices.sessions_dir, &args.session);
            foxglove::replay(&path, &cli.devices, args.speed, args.from).map(|_| ExitCode::SUCCESS)
        }
        Some(Cmd::Replay(args)) => cli_sessions::replay(&cli.devices.sessions_dir, &args, &cli.app),
        Some(Cmd::Vision { command }) => cli_vision::run(&command, &cli.devices),
        Some(Cmd::Camera { command }) => cli_camera::run(&command),
    }
}
