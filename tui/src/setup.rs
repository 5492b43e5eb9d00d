//! Device options shared by every subcommand, and building an engine from them: the embedded simulator
//! unless a device is named.

use anyhow::{Context, Result};
use softgrasp_engine::clock::{Clock, SimClock, WallClock};
use softgrasp_engine::safety::{safe_arm, EStop, SafetyConfig};
use softgrasp_engine::{devices::Devices, Engine};
use std::path::PathBuf;
use std::sync::Arc;

#[derive(clap::Args, Debug, Clone, Default)]
pub struct DeviceArgs {
    /// The arm: `sim` (default) or `nao://HOST[:PORT]`.
    #[arg(long, global = true, default_value = "sim")]
    pub robot: String,
    /// Seed of the simulator (same seed, same run).
    #[arg(long, global = true, default_value_t = 1)]
    pub seed: u64,
    /// Simulator configuration file (TOML); defaults are built in.
    #[arg(long, global = true)]
    pub sim_config: Option<PathBuf>,
}

/// Which clock: simulated time runs as fast as it can headless; the TUI watches the simulator at wall time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    AsFastAsPossible,
    WallTime,
}

pub fn build_engine(args: &DeviceArgs, pace: Pace) -> Result<Engine> {
    let clock: Arc<dyn Clock> = match pace {
        Pace::AsFastAsPossible => Arc::new(SimClock::new()),
        Pace::WallTime => Arc::new(WallClock::new()),
    };
    let estop = EStop::new();
    let safety = SafetyConfig::default();
    if args.robot != "sim" {
        anyhow::bail!("--robot {}: only `sim` is available in this build", args.robot);
    }
    let config = match &args.sim_config {
        Some(p) => softgrasp_engine::sim::SimConfig::load(p)
            .with_context(|| format!("--sim-config {}", p.display()))?,
        None => softgrasp_engine::sim::SimConfig::default(),
    };
    let sim = softgrasp_engine::sim::Simulator::new(config, args.seed, clock.clone());
    let parts = sim.parts();
    let devices = Devices {
        arm: safe_arm(parts.arm, &safety, estop.clone()),
        camera: parts.camera,
        tactile: parts.tactile,
        gripper: parts.gripper,
    };
    Ok(Engine::new(clock, devices, estop, Some(parts.scene)))
}

/// Log with tracing to a file, never to the terminal the TUI draws on. Level from `SOFTGRASP_LOG`
/// (e.g. `info`, `softgrasp_engine=debug`); folder from `SOFTGRASP_LOG_DIR` (default: the system temp dir).
pub fn init_logging() -> Option<tracing_appender::non_blocking::WorkerGuard> {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_env("SOFTGRASP_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    let dir = std::env::var_os("SOFTGRASP_LOG_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(std::env::temp_dir);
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
