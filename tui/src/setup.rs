//! Device options shared by every subcommand, and building an engine from them: the embedded simulator
//! unless a device is named.

use anyhow::{Context, Result};
use softgrasp_engine::clock::{Clock, SimClock, WallClock};
use softgrasp_engine::devices::{Devices, NoCamera, NoGripper, NoTactile};
use softgrasp_engine::safety::{safe_arm, EStop, SafetyConfig};
use softgrasp_engine::Engine;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(clap::Args, Debug, Clone, Default)]
pub struct DeviceArgs {
    /// The arm: `sim` (default), `nao://HOST[:PORT]` (qi over TCP, port 9559) or `tcps://HOST[:PORT]`
    /// (qi over TLS, NAOqi 2.9, port 9503; `nao+tls://` is the same). Login: SOFTGRASP_NAO_USER and
    /// SOFTGRASP_NAO_TOKEN when the robot asks.
    #[arg(long, global = true, default_value = "sim")]
    pub robot: String,
    /// With a TLS robot: its certificate (PEM); the robot must present exactly this one.
    #[arg(long, global = true, value_name = "FILE")]
    pub nao_cert: Option<PathBuf>,
    /// With a TLS robot: accept whatever certificate it presents. The link is encrypted but NOT
    /// authenticated (anyone on the network could pose as the robot): an explicit choice only.
    #[arg(long, global = true, conflicts_with = "nao_cert")]
    pub nao_insecure: bool,
    /// With a NAO robot: timeout of one control call (setAngles, getAngles) in milliseconds; a call
    /// that takes longer counts as a link loss (default: the driver's, 500 ms).
    #[arg(long, global = true, value_name = "MS", value_parser = clap::value_parser!(u64).range(1..))]
    pub nao_call_timeout: Option<u64>,
    /// Run the engine's control loop at real-time priority (SCHED_FIFO, default 40), as a robot PC
    /// should: a 100 Hz stream to a NAO misses periods on a busy machine without it. Needs root,
    /// CAP_SYS_NICE or an rtprio limit; refused at start with the fix named otherwise.
    #[arg(long, global = true, value_name = "PRIORITY", num_args = 0..=1,
          default_missing_value = "40", value_parser = clap::value_parser!(i32).range(1..=99))]
    pub realtime: Option<i32>,
    /// Seed of the simulator (same seed, same run).
    #[arg(long, global = true, default_value_t = 1)]
    pub seed: u64,
    /// Simulator configuration file (TOML); defaults are built in.
    #[arg(long, global = true)]
    pub sim_config: Option<PathBuf>,
    /// Serial port of the tactile board (MPR121 + pump, docs/tactile-protocol.md): replaces the
    /// simulator's tactile sensor and gripper.
    #[arg(long, global = true, value_name = "PATH")]
    pub tactile: Option<String>,
    /// What the --tactile board's pump is told when the link is lost, and again when it is back:
    /// `deflate` (let go) or `hold` (keep a grasp). The board deflates on its own watchdog regardless.
    #[arg(long, global = true, value_enum, default_value = "deflate")]
    pub tactile_on_loss: crate::cli_tactile::OnLinkLoss,
    /// Silence after which the board counts as lost, in milliseconds, for --tactile and `tactile
    /// monitor` (default: the board default, 150 ms).
    #[arg(long, global = true, value_name = "MS", value_parser = clap::value_parser!(u64).range(1..))]
    pub tactile_link_timeout: Option<u64>,
    /// Record the run to `SESSIONS_DIR/NAME/session.mcap` from the start (like the `record NAME` command).
    #[arg(long, global = true, value_name = "NAME")]
    pub record: Option<String>,
    /// Where sessions are recorded and looked up.
    #[arg(long, global = true, value_name = "DIR", default_value = "sessions")]
    pub sessions_dir: PathBuf,
    /// The camera: `sim` (the simulator's ideal detector, default), `sim-render` (the simulator's scene
    /// rendered as images and detected with OpenCV), or a capture SOURCE: a device (/dev/videoN or N), a
    /// video file, an image sequence (frames/%04d.png) or a stream URL. For `vision`: the camera's
    /// intrinsics FILE.
    #[arg(long, global = true, value_name = "SOURCE", default_value = "sim")]
    pub camera: String,
    /// Intrinsics of the --camera SOURCE: OpenCV FileStorage YAML/XML (`softgrasp camera calibrate`).
    #[arg(long, global = true, value_name = "FILE")]
    pub intrinsics: Option<PathBuf>,
    /// Cube description files (TOML) the camera detects; default: the shipped cubes/hand.toml and
    /// cubes/target.toml.
    #[arg(long, global = true, value_name = "FILE")]
    pub cubes: Vec<PathBuf>,
    /// How long a --camera SOURCE's frame may take from its capture to its arrival (exposure, encoding,
    /// the network), in milliseconds: a frame counts as taken after the arm settled only when it
    /// arrived this much later. Default: one measured frame period. A V4L2 webcam's own timestamps need
    /// none.
    #[arg(long, global = true, value_name = "MS")]
    pub camera_latency: Option<f64>,
    /// Serve the simulator's rendered scene as an MJPEG stream at http://ADDR/stream.mjpg (a live
    /// network camera looking at the simulator, for `--camera http://ADDR/stream.mjpg --intrinsics FILE`
    /// with `softgrasp sim intrinsics`; `--camera sim-stream` does both on a free loopback port).
    #[arg(long, global = true, value_name = "ADDR")]
    pub sim_stream_listen: Option<String>,
    /// Frames per second of the simulator's stream (--camera sim-stream, --sim-stream-listen).
    #[arg(long, global = true, value_name = "FPS", default_value_t = 20.0)]
    pub sim_stream_fps: f64,
    /// Simulator time runs this many times faster than the wall clock where it keeps to the wall clock:
    /// the TUI, and a live camera watching the simulator (--camera sim-stream).
    #[arg(long, global = true, default_value_t = 1.0)]
    pub sim_speed: f64,
    /// Serve the run live to Foxglove (WebSocket, read-only) at ADDR, default 127.0.0.1:8765: loopback
    /// only, so watch from a laptop through `ssh -L 8765:127.0.0.1:8765 HOST`. Before a subcommand
    /// write `--foxglove=ADDR` (or put it after the subcommand's arguments). With `replay SESSION`: plays
    /// the recording into the server.
    #[arg(long, global = true, value_name = "ADDR", num_args = 0..=1,
          default_missing_value = softgrasp_viz::live::DEFAULT_ADDR)]
    pub foxglove: Option<String>,
    /// Let --foxglove bind an address other machines reach. Off by default: the server has no
    /// authentication, and whoever reaches the port sees the camera and the whole run.
    #[arg(long, global = true)]
    pub foxglove_allow_remote: bool,
}

/// The real-time priority the engine thread takes, set once at start by [`check_realtime`].
static ENGINE_PRIORITY: std::sync::OnceLock<i32> = std::sync::OnceLock::new();

/// With --realtime: check at start, in a probe thread, that this process may take real-time priority
/// (so a refusal is an error before anything connects, not a warning from a thread), then remember it
/// for [`promote_engine_thread`].
pub fn check_realtime(args: &DeviceArgs) -> Result<()> {
    let Some(priority) = args.realtime else {
        return Ok(());
    };
    let probe = std::thread::Builder::new()
        .name("realtime-probe".into())
        .spawn(move || softgrasp_nao::realtime::promote_current_thread(priority))
        .context("starting the real-time probe thread")?
        .join()
        .map_err(|_| anyhow::anyhow!("the real-time probe thread panicked"))?;
    probe.context("--realtime")?;
    let _ = ENGINE_PRIORITY.set(priority);
    Ok(())
}

/// Called first by whichever thread runs the engine's control loop (the TUI's engine thread, or the
/// main thread headless). Does nothing without --realtime.
pub fn promote_engine_thread() {
    if let Some(&priority) = ENGINE_PRIORITY.get() {
        match softgrasp_nao::realtime::promote_current_thread(priority) {
            Ok(()) => tracing::info!(priority, "engine thread runs SCHED_FIFO"),
            Err(e) => tracing::warn!(error = %e, "engine thread keeps default scheduling"),
        }
    }
}

/// The --tactile board's configuration from the --tactile-* options.
pub fn tactile_board_config(args: &DeviceArgs) -> softgrasp_tactile::BoardConfig {
    let default = softgrasp_tactile::BoardConfig::default();
    softgrasp_tactile::BoardConfig {
        on_link_loss: args.tactile_on_loss.action(),
        link_timeout: args
            .tactile_link_timeout
            .map_or(default.link_timeout, std::time::Duration::from_millis),
        ..default
    }
}

/// Which clock: simulated time runs as fast as it can headless; the TUI watches the simulator at wall time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    AsFastAsPossible,
    WallTime,
    /// Wall time sped up by a factor (the simulator only).
    Scaled(f64),
}

pub fn build_engine(args: &DeviceArgs, pace: Pace) -> Result<Engine> {
    // A real robot runs on wall time whatever pace the front end asked for: simulated time would not
    // wait for it.
    let real_robot = args.robot != "sim";
    let camera_choice = crate::cli_camera::CameraChoice::parse(&args.camera)?;
    let clock: Arc<dyn Clock> = match pace {
        // So does a real tactile board: its pump inflates and its frames arrive in wall time.
        _ if real_robot || args.tactile.is_some() => Arc::new(WallClock::new()),
        // A live camera delivers in wall time; one showing the simulator may run it faster.
        _ if camera_choice.is_live() => wall_or_scaled(args.sim_speed),
        Pace::AsFastAsPossible => Arc::new(SimClock::new()),
        Pace::WallTime => Arc::new(WallClock::new()),
        Pace::Scaled(k) => wall_or_scaled(k),
    };
    let estop = EStop::new();
    let safety = SafetyConfig::default();
    let nao_arm: Option<Box<dyn softgrasp_engine::Arm>> = match args.robot.as_str() {
        "sim" => None,
        url if softgrasp_nao::client::URL_SCHEMES
            .iter()
            .any(|s| url.starts_with(s)) =>
        {
            let mut config = softgrasp_nao::NaoConfig::new(url).with_env_credentials();
            if let Some(ms) = args.nao_call_timeout {
                config.call_timeout = std::time::Duration::from_millis(ms);
            }
            config.connect.tls_trust = match (&args.nao_cert, args.nao_insecure) {
                (Some(path), _) => softgrasp_nao::TlsTrust::Pinned(path.clone()),
                (None, true) => softgrasp_nao::TlsTrust::AnyCertificate,
                (None, false) => softgrasp_nao::TlsTrust::Unset,
            };
            if args.nao_insecure {
                eprintln!("warning: --nao-insecure: any certificate the robot presents is accepted");
            }
            // The link's first state; the engine's header shows the later ones (connected, lost,
            // reconnecting). stderr: stdout stays clean for --json.
            eprintln!("robot: connecting to {url} ...");
            let arm = softgrasp_nao::NaoArm::connect(config, clock.clone())
                .with_context(|| format!("--robot {url}"))?;
            Some(Box::new(arm))
        }
        other => anyhow::bail!("--robot {other}: expected `sim`, nao://HOST[:PORT] or tcps://HOST[:PORT]"),
    };
    // The simulator exists only for what is simulated: with a real arm nothing in a simulated world
    // moves, so its camera and its tactile sensors would watch and feel nothing.
    let sim = match nao_arm {
        Some(_) => None,
        None => {
            let config = match &args.sim_config {
                Some(p) => softgrasp_sim::SimConfig::load(p)
                    .with_context(|| format!("--sim-config {}", p.display()))?,
                None => softgrasp_sim::SimConfig::default(),
            };
            Some(softgrasp_sim::Simulator::new(config, args.seed, clock.clone()))
        }
    };
    // `--camera sim-stream` serves the scene on a free loopback port unless told where.
    let listen = args.sim_stream_listen.clone().or_else(|| {
        (camera_choice == crate::cli_camera::CameraChoice::SimStream).then(|| "127.0.0.1:0".to_string())
    });
    let stream = match (&sim, &listen) {
        (Some(sim), Some(addr)) => Some(crate::cli_camera::serve_sim_stream(sim.handle(), addr, args)?),
        (None, Some(addr)) => anyhow::bail!(
            "--sim-stream-listen {addr}: there is no simulated scene to serve with --robot {}",
            args.robot
        ),
        (_, None) => None,
    };
    let sim_config = sim.as_ref().map(|s| s.handle().config());
    let mut parts = sim.as_ref().map(|s| s.parts());
    let camera: Box<dyn softgrasp_engine::TargetCamera> = match (&sim, camera_choice) {
        (None, crate::cli_camera::CameraChoice::Capture(source)) => crate::cli_camera::capture_camera(
            &source,
            args.intrinsics.as_ref(),
            &args.cubes,
            clock.clone(),
            args,
            None,
        )?,
        (None, choice) => {
            let reason = format!(
                "--robot {} has no camera that sees it (--camera {} watches the simulator's arm, which nothing \
                 moves): name the camera with --camera SOURCE --intrinsics FILE",
                args.robot,
                choice.name()
            );
            eprintln!("warning: {reason}; babble ik, reach and grasp are refused");
            Box::new(NoCamera { reason })
        }
        (Some(sim), choice) => {
            let built = crate::cli_camera::build_camera(
                &choice,
                args.intrinsics.as_ref(),
                &args.cubes,
                sim.handle(),
                stream.as_ref(),
                clock.clone(),
                args,
            )?;
            match (built, parts.as_mut()) {
                (Some(camera), _) => camera,
                (None, Some(p)) => std::mem::replace(
                    &mut p.camera,
                    Box::new(NoCamera {
                        reason: "taken".into(),
                    }),
                ),
                (None, None) => anyhow::bail!("internal: a simulator without its parts"),
            }
        }
    };
    let (tactile, gripper): (
        Box<dyn softgrasp_engine::Tactile>,
        Box<dyn softgrasp_engine::Gripper>,
    ) = match (&args.tactile, parts.as_mut()) {
        (Some(path), _) => {
            let (t, g) =
                softgrasp_tactile::TactileBoard::open(path, tactile_board_config(args), clock.clone())
                    .with_context(|| format!("--tactile {path}"))?;
            (Box::new(t), Box::new(g))
        }
        (None, Some(p)) => (
            std::mem::replace(
                &mut p.tactile,
                Box::new(NoTactile {
                    reason: "taken".into(),
                }),
            ),
            std::mem::replace(
                &mut p.gripper,
                Box::new(NoGripper {
                    reason: "taken".into(),
                }),
            ),
        ),
        (None, None) => {
            let reason = format!(
                "--robot {} has no tactile board: name it with --tactile PATH (the simulator's sensors \
                 would feel a simulated hand that nothing moves)",
                args.robot
            );
            (
                Box::new(NoTactile {
                    reason: reason.clone(),
                }),
                Box::new(NoGripper { reason }),
            )
        }
    };
    // Recording taps sit right around the devices, under the safety decorators: a recording then holds
    // every device answer, and a replay (which puts its devices in the same place) reruns exactly.
    let tap = softgrasp_engine::session::tap::Tap::new(clock.clone());
    let (arm, scene) = match (nao_arm, parts) {
        (Some(arm), _) => (arm, None),
        (None, Some(p)) => (p.arm, Some(p.scene)),
        (None, None) => anyhow::bail!("internal: no arm"),
    };
    let devices = Devices {
        arm: safe_arm(tap.arm(arm), &safety, estop.clone()),
        camera: tap.camera(camera),
        tactile: tap.tactile(tactile),
        gripper: tap.gripper(gripper),
    };
    let mut engine = Engine::new(clock, devices, estop, scene);
    configure(&mut engine)?;
    engine.set_device_tap(tap);
    if let Some(stream) = stream {
        // The stream's server lives as long as the engine that watches it.
        engine.keep_alive(Box::new(stream));
    }
    engine.set_session_settings(softgrasp_engine::session::SessionSettings {
        root: args.sessions_dir.clone(),
        seed: (!real_robot).then_some(args.seed),
        extra: vec![
            ("robot".to_string(), args.robot.clone()),
            ("camera".to_string(), args.camera.clone()),
        ],
    });
    // Sessions carry Foxglove's well-known channels; --foxglove serves the same live.
    let viz = crate::foxglove::viz_config(args, sim_config.as_ref())?;
    engine.set_session_store(Box::new(softgrasp_viz::FoxgloveStore { config: viz.clone() }));
    if let Some(server) = crate::foxglove::start_live(args, viz)? {
        engine.set_live_view(Some(Box::new(server.view())));
        engine.keep_alive(Box::new(server));
    }
    if let Some(name) = &args.record {
        let cmd: softgrasp_engine::Command = format!("record {name}")
            .parse()
            .map_err(|e| anyhow::anyhow!("--record {name}: {e}"))?;
        engine.submit(cmd).with_context(|| format!("--record {name}"))?;
    }
    Ok(engine)
}

/// What the engine's jobs are configured with from the working directory: the gripper layout of
/// [`gripper_layout`] (the grasp subcommand's `--layout` overrides it).
pub fn configure(engine: &mut Engine) -> Result<()> {
    engine.set_config(softgrasp_engine::jobs::EngineConfig {
        gripper_layout: gripper_layout(None)?,
        ..softgrasp_engine::jobs::EngineConfig::default()
    });
    Ok(())
}

/// The gripper layout (sensors, mount, servo gains): the file `path`, else `config/gripper_layout.toml`
/// in the working directory when there is one (the operator's edited copy), else the built-in default.
pub fn gripper_layout(path: Option<&std::path::Path>) -> Result<softgrasp_engine::tactile::SensorLayout> {
    use softgrasp_engine::tactile::{SensorLayout, DEFAULT_LAYOUT_PATH};
    let chosen = path
        .map(PathBuf::from)
        .or_else(|| Some(PathBuf::from(DEFAULT_LAYOUT_PATH)).filter(|p| p.is_file()));
    match chosen {
        Some(p) => SensorLayout::load(&p).with_context(|| format!("gripper layout {}", p.display())),
        None => Ok(SensorLayout::default_layout()),
    }
}

/// The wall clock, or one `speed` times faster (the simulator only).
fn wall_or_scaled(speed: f64) -> Arc<dyn Clock> {
    if (speed - 1.0).abs() < f64::EPSILON {
        Arc::new(WallClock::new())
    } else {
        Arc::new(softgrasp_engine::clock::ScaledClock::new(speed))
    }
}

/// The folder of the log file: `SOFTGRASP_LOG_DIR`, else the system temp dir.
fn log_dir() -> PathBuf {
    std::env::var_os("SOFTGRASP_LOG_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(std::env::temp_dir)
}

/// The log file [`init_logging`] writes (OpenCV's and FFmpeg's own messages land there too).
pub fn log_file() -> PathBuf {
    log_dir().join("softgrasp.log")
}

/// Log with tracing to a file, never to the terminal the TUI draws on. Level from `SOFTGRASP_LOG`
/// (e.g. `info`, `softgrasp_engine=debug`); folder from `SOFTGRASP_LOG_DIR` (default: the system temp dir).
pub fn init_logging() -> Option<tracing_appender::non_blocking::WorkerGuard> {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_env("SOFTGRASP_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    let dir = log_dir();
    if std::fs::create_dir_all(&dir).is_err() {
        return None;
    }
    let appender = tracing_appender::rolling::never(dir, "softgrasp.log");
    let (writer, guard) = tracing_appender::non_blocking(appender);
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(writer)
        .with_ansi(false)
        .try_init()
        .ok()?;
    Some(guard)
}

/// Latch the e-stop on SIGINT, SIGTERM or SIGHUP (which an SSH drop sends), and raise the returned flag
/// so the front end finishes cleanly (holding the arm, closing the recording) instead of dying mid-move.
pub fn watch_signals(estop: softgrasp_engine::safety::EStop) -> Result<Arc<std::sync::atomic::AtomicBool>> {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    let quit = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM, SIGHUP])
        .context("installing signal handlers")?;
    let flag = quit.clone();
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            for sig in signals.forever() {
                let name = match sig {
                    SIGINT => "SIGINT",
                    SIGTERM => "SIGTERM",
                    _ => "SIGHUP",
                };
                estop.trigger(&format!("{name} received"));
                tracing::warn!(signal = name, "e-stop latched by signal");
                flag.store(true, std::sync::atomic::Ordering::SeqCst);
            }
        })
        .context("starting the signal thread")?;
    Ok(quit)
}
