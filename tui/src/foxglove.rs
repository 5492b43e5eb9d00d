//! Foxglove in the binary: every session carries Foxglove's well-known channels
//! ([`softgrasp_viz::FoxgloveStore`]), `--foxglove [ADDR]` serves a run live, and `replay SESSION
//! --foxglove` plays a recording into the same server. The views are drawn with what this front end
//! knows about the devices (the simulator's cube edge and camera, the gripper layout, the intrinsics
//! file); the engine never sees any of it.

use crate::setup::DeviceArgs;
use anyhow::{Context, Result};
use softgrasp_engine::session::reader::SessionReader;
use softgrasp_viz::{CameraIntrinsics, LiveOptions, LiveServer, VizConfig};
use std::net::{SocketAddr, ToSocketAddrs};
use std::path::Path;
use std::time::{Duration, Instant};

/// Live transforms at up to 30 Hz (sessions keep 5 Hz, for their size).
const LIVE_TRANSFORM_PERIOD: f64 = 1.0 / 30.0;
/// Live, the whole scene once a second: a client that connects late has it at once (sessions: every
/// 10 s, Foxglove backfills the last one on a seek).
const LIVE_SCENE_PERIOD: f64 = 1.0;

fn intrinsics_of(i: &softgrasp_camera::Intrinsics) -> CameraIntrinsics {
    CameraIntrinsics {
        camera_matrix: i.camera_matrix,
        distortion: i.distortion.clone(),
        width: i.width,
        height: i.height,
    }
}

/// What the views are drawn with for these devices. `sim`: the simulator's configuration when the run
/// is simulated.
pub fn viz_config(args: &DeviceArgs, sim: Option<&softgrasp_sim::SimConfig>) -> Result<VizConfig> {
    let layout = crate::setup::gripper_layout(None)?;
    let mut cfg = VizConfig {
        sensors: layout.sensors.iter().map(|s| s.position).collect(),
        ..VizConfig::default()
    };
    match sim {
        Some(sim) => {
            cfg.cube_edge = sim.camera.cube_edge;
            cfg.cube_offset = sim.hand.cube_offset;
            cfg.gripper_centre = sim.hand.gripper_centre;
            // The lens the simulated images are drawn through (no calibration needed to display them).
            cfg.intrinsics = Some(intrinsics_of(&crate::sim_camera::sim_lens(&sim.camera)));
        }
        None => {
            let cubes = crate::cli_camera::load_cubes(&args.cubes)?;
            if let Some(edge) = cubes.cubes.iter().map(|c| c.edge).reduce(f64::max) {
                cfg.cube_edge = edge;
            }
        }
    }
    if let Some(p) = &args.intrinsics {
        let i =
            softgrasp_camera::Intrinsics::load(p).with_context(|| format!("--intrinsics {}", p.display()))?;
        cfg.intrinsics = Some(intrinsics_of(&i));
    }
    Ok(cfg)
}

/// The address of `--foxglove ADDR` (HOST:PORT; `localhost` resolves to loopback).
pub fn parse_addr(addr: &str) -> Result<SocketAddr> {
    addr.to_socket_addrs()
        .with_context(|| format!("--foxglove {addr}: expected HOST:PORT, e.g. 127.0.0.1:8765"))?
        .next()
        .ok_or_else(|| anyhow::anyhow!("--foxglove {addr}: the name resolves to no address"))
}

/// Start the `--foxglove` server, if asked for, and say where it listens (stderr: stdout stays clean
/// for --json).
pub fn start_live(args: &DeviceArgs, mut cfg: VizConfig) -> Result<Option<LiveServer>> {
    let Some(addr) = &args.foxglove else {
        return Ok(None);
    };
    let sock = parse_addr(addr)?;
    cfg.transform_period = LIVE_TRANSFORM_PERIOD;
    cfg.scene_period = LIVE_SCENE_PERIOD;
    let server = LiveServer::start(LiveOptions::new(sock, args.foxglove_allow_remote, cfg))?;
    let remote = if softgrasp_viz::live::is_loopback(&server.addr()) {
        ""
    } else {
        " - NOT loopback: anyone who reaches this address sees the run"
    };
    // Said before the TUI takes the terminal, and kept in the log file.
    eprintln!("foxglove: serving ws://{} (read-only){remote}", server.addr());
    tracing::info!(addr = %server.addr(), "foxglove: serving (read-only)");
    Ok(Some(server))
}

/// `replay SESSION --foxglove`: the recording's streams into a live server, paced at `speed` (1 when
/// 0), from clock time `from`. Waits for the first client, then plays to the end.
pub fn replay(path: &Path, args: &DeviceArgs, speed: f64, from: Option<f64>) -> Result<()> {
    let reader = SessionReader::open(path).with_context(|| format!("session {}", path.display()))?;
    if let Some(w) = reader.warning() {
        eprintln!("softgrasp: warning: {w}");
    }
    let meta = reader.metadata().get(softgrasp_engine::session::METADATA_NAME);
    let simulated = meta.and_then(|m| m.get("robot")).is_none_or(|r| r == "sim");
    let sim = simulated.then(softgrasp_sim::SimConfig::default);
    let mut devices = args.clone();
    if let Some(c) = meta.and_then(|m| m.get("camera")) {
        devices.camera = c.clone();
    }
    let cfg = viz_config(&devices, sim.as_ref())?;
    let Some(server) = start_live(args, cfg)? else {
        anyhow::bail!("replay --foxglove: no server address");
    };
    eprintln!(
        "foxglove: waiting for a client (open Foxglove, Open connection, ws://{})",
        server.addr()
    );
    while server.clients() == 0 {
        std::thread::sleep(Duration::from_millis(50));
    }
    // The client subscribes after it has seen the channels advertised.
    std::thread::sleep(Duration::from_millis(500));
    let speed = if speed > 0.0 { speed } else { 1.0 };
    let from_ns = softgrasp_engine::session::to_ns(from.unwrap_or(0.0));
    let feed = server.feed();
    let mut start: Option<(Instant, u64)> = None;
    let mut sent = 0u64;
    reader.for_each_message(|c, m| {
        // The streams: the server derives the Foxglove channels (and the log) from them again.
        if c.message_encoding != "json"
            || c.topic.starts_with('/')
            || c.topic == "log"
            || m.log_time < from_ns
        {
            return Ok(());
        }
        let (t0, ns0) = *start.get_or_insert((Instant::now(), m.log_time));
        let due = t0 + Duration::from_secs_f64(m.log_time.saturating_sub(ns0) as f64 / 1e9 / speed);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        if let Ok(v) = m.json() {
            if feed.send(&c.topic, softgrasp_engine::session::to_seconds(m.log_time), v) {
                sent += 1;
            }
        }
        Ok(())
    })?;
    // Let the publisher and the clients' queues drain before the server goes.
    std::thread::sleep(Duration::from_millis(500));
    eprintln!("foxglove: replayed {sent} messages");
    Ok(())
}
