//! `softgrasp sim ...`: look inside the embedded simulator from the command line.
//!
//! - `sim fk --joints a,b,c,d,e [--json]`: forward kinematics (radians, chain order RShoulderPitch,
//!   RShoulderRoll, RElbowYaw, RElbowRoll, RWristYaw): the hand frame in the torso frame and the hand
//!   cube's pose in the camera frame, noise-free.
//! - `sim observe [--seed S] [--json]`: what the simulated camera, tactile board and pump report.
//! - `sim intrinsics --out FILE`: the simulator camera's intrinsics as an OpenCV calibration file, for
//!   `--camera http://... --intrinsics FILE` on the simulator's stream (`--sim-stream-listen`).

use crate::setup::DeviceArgs;
use anyhow::{Context, Result};
use serde_json::json;
use softgrasp_engine::clock::{Clock, SimClock};
use softgrasp_engine::devices::{CameraObservation, GripperState, TactileFrame};
use softgrasp_engine::joints::{Joint, JointAngles};
use softgrasp_engine::pose::Pose;
use softgrasp_sim::{kinematics, SimConfig, Simulator};
use std::process::ExitCode;
use std::sync::Arc;

#[derive(clap::Args, Debug)]
pub struct SimArgs {
    #[command(subcommand)]
    pub command: SimCmd,
}

#[derive(clap::Subcommand, Debug)]
pub enum SimCmd {
    /// Forward kinematics: the hand frame in the torso frame and the hand cube in the camera frame.
    Fk {
        /// Five joint angles in radians: RShoulderPitch,RShoulderRoll,RElbowYaw,RElbowRoll,RWristYaw.
        #[arg(long, allow_hyphen_values = true)]
        joints: String,
        /// Print JSON: {"hand": {"position", "rotvec"}, "hand_cube": {...}}.
        #[arg(long)]
        json: bool,
        /// Compute the geometry even for angles outside the joint limits (e.g. the zero pose, whose
        /// RElbowRoll 0 lies below its 2° limit). The arm itself can never get there.
        #[arg(long)]
        allow_outside_limits: bool,
    },
    /// The simulator camera's intrinsics as an OpenCV FileStorage calibration (what `camera calibrate`
    /// writes), for a capture of the simulator's stream: `--sim-stream-listen ADDR --camera
    /// http://ADDR/stream.mjpg --intrinsics FILE`.
    Intrinsics {
        /// Where to write it (.yml, .yaml, .xml or .json).
        #[arg(long)]
        out: std::path::PathBuf,
    },
    /// What the simulated camera, tactile board and pump report (use the global --seed).
    Observe {
        /// Put the arm at these joint angles first (radians, chain order); default: the start pose.
        #[arg(long, allow_hyphen_values = true)]
        joints: Option<String>,
        /// Let this much simulated time pass before observing, seconds.
        #[arg(long, default_value_t = 0.0)]
        after: f64,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
}

fn load_config(devices: &DeviceArgs) -> Result<SimConfig> {
    match &devices.sim_config {
        Some(p) => SimConfig::load(p).with_context(|| format!("--sim-config {}", p.display())),
        None => Ok(SimConfig::default()),
    }
}

fn parse_joints(text: &str) -> Result<JointAngles> {
    let q = parse_joints_unchecked(text)?;
    q.check_limits(0.0)
        .with_context(|| format!("--joints {text:?}"))?;
    Ok(q)
}

fn parse_joints_unchecked(text: &str) -> Result<JointAngles> {
    let q = JointAngles::parse_list(text).with_context(|| format!("--joints {text:?}"))?;
    if let Some((i, v)) = q.0.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        anyhow::bail!(
            "--joints {text:?}: {} = {v} is not a finite number",
            Joint::ALL[i]
        );
    }
    Ok(q)
}

pub fn run(devices: &DeviceArgs, args: &SimArgs) -> Result<ExitCode> {
    if devices.robot != "sim" {
        anyhow::bail!(
            "`softgrasp sim` works on the simulator only; drop --robot {}",
            devices.robot
        );
    }
    match &args.command {
        SimCmd::Fk {
            joints,
            json,
            allow_outside_limits,
        } => {
            let q = if *allow_outside_limits {
                parse_joints_unchecked(joints)?
            } else {
                parse_joints(joints)?
            };
            fk(devices, &q, *json)
        }
        SimCmd::Observe { joints, after, json } => observe(devices, joints.as_deref(), *after, *json),
        SimCmd::Intrinsics { out } => {
            let config = load_config(devices)?;
            let cal = crate::sim_camera::sim_calibration(&config.camera, devices.seed)
                .context("calibrating the simulated webcam on rendered ChArUco views")?;
            let intr = cal.intrinsics;
            intr.save(
                out,
                &[
                    ("avg_reprojection_error", cal.rms_px),
                    ("views", cal.views.len() as f64),
                ],
            )
            .with_context(|| format!("--out {}", out.display()))?;
            println!(
                "wrote {}: {}x{}, fx {:.2} px, RMS {:.3} px over {} views (a ChArUco calibration of the \
                 simulator's webcam, as `camera calibrate` makes one; its stream's detection also needs \
                 the simulator's cube edge, {} m: --cubes files scaled to it, or --camera sim-stream)",
                out.display(),
                intr.width,
                intr.height,
                intr.fx(),
                cal.rms_px,
                cal.views.len(),
                config.camera.cube_edge
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn fk(devices: &DeviceArgs, q: &JointAngles, json: bool) -> Result<ExitCode> {
    let q = *q;
    let config = load_config(devices)?;
    let poses = kinematics::forward_with(&q, &config.hand_mount());
    let camera = config.camera.torso_from_camera();
    let hand = Pose::from_isometry(&poses.hand);
    let hand_cube = Pose::from_isometry(&(camera.inverse() * poses.hand_cube));
    if json {
        println!("{}", json!({ "hand": hand, "hand_cube": hand_cube }));
    } else {
        println!("joints (rad):");
        for j in Joint::ALL {
            println!(
                "  {:<15} {:>9.4} rad  {:>8.2}°",
                j.name(),
                q[j],
                q[j].to_degrees()
            );
        }
        println!(
            "{:<34} {:>25}   {:>27}",
            "", "position (cm)", "rotation vector (°)"
        );
        println!("{:<34} {}", "hand frame in the torso frame", pose_row(&hand));
        println!("{:<34} {}", "hand cube in the camera frame", pose_row(&hand_cube));
        let angle = hand_cube.rotation().angle().to_degrees();
        println!("hand cube rotation angle in the camera frame: {angle:.2}°");
    }
    Ok(ExitCode::SUCCESS)
}

fn pose_row(p: &Pose) -> String {
    let cm = p.position.map(|v| v * 100.0);
    let deg = p.rotvec.map(f64::to_degrees);
    format!(
        "{:>8.2} {:>8.2} {:>8.2}   {:>8.2} {:>8.2} {:>8.2}",
        cm[0], cm[1], cm[2], deg[0], deg[1], deg[2]
    )
}

fn observe(devices: &DeviceArgs, joints: Option<&str>, after: f64, json: bool) -> Result<ExitCode> {
    let q = joints.map(parse_joints).transpose()?;
    if !(after.is_finite() && (0.0..=86_400.0).contains(&after)) {
        anyhow::bail!("--after {after}: expected seconds within 0 .. 86400");
    }
    let config = load_config(devices)?;
    let clock = Arc::new(SimClock::new());
    let sim = Simulator::new(config, devices.seed, clock.clone());
    let mut parts = sim.parts();
    if let Some(q) = q {
        sim.handle().set_joints(&q);
    }
    clock.advance(after);
    let arm = parts.arm.read().context("reading the simulated arm")?;
    let camera = parts.camera.observe().context("reading the simulated camera")?;
    let tactile = parts
        .tactile
        .read()
        .context("reading the simulated tactile board")?;
    let gripper = parts.gripper.state().context("reading the simulated pump")?;
    if json {
        let cubes: Vec<_> = camera
            .cubes
            .iter()
            .map(|c| json!({ "id": c.id, "pose": c.pose }))
            .collect();
        let out = json!({
            "seed": devices.seed,
            "time": clock.now(),
            "arm": arm,
            "camera": { "time": camera.time, "cubes": cubes },
            "tactile": tactile,
            "gripper": gripper,
        });
        println!("{out}");
    } else {
        print_observation(devices.seed, &arm, &camera, &tactile, &gripper);
    }
    Ok(ExitCode::SUCCESS)
}

fn print_observation(
    seed: u64,
    arm: &softgrasp_engine::ArmState,
    camera: &CameraObservation,
    tactile: &TactileFrame,
    gripper: &GripperState,
) {
    println!("simulator, seed {seed}, t = {:.3} s", arm.time);
    println!("arm (encoders, stiffness {:.2}):", arm.stiffness);
    for j in Joint::ALL {
        println!(
            "  {:<15} {:>9.4} rad  {:>8.2}°",
            j.name(),
            arm.measured[j],
            arm.measured[j].to_degrees()
        );
    }
    println!(
        "camera: {} cube(s) seen{}",
        camera.cubes.len(),
        if camera.cubes.is_empty() {
            ""
        } else {
            "  (position cm, rotation vector °)"
        }
    );
    for c in &camera.cubes {
        let what = if c.id == softgrasp_engine::devices::HAND_CUBE_ID {
            "hand cube"
        } else {
            "target"
        };
        println!("  id {:<3} {:<9} {}", c.id, what, pose_row(&c.pose));
    }
    println!("tactile (seq {}): channel  filtered  baseline  drop", tactile.seq);
    for (ch, f) in tactile.filtered.iter().enumerate() {
        let b = tactile.baseline.as_ref().and_then(|b| b.get(ch)).copied();
        match b {
            Some(b) => println!("  {ch:>2} {f:>8.0} {b:>9.0} {:>5.0}", b - f),
            None => println!("  {ch:>2} {f:>8.0}"),
        }
    }
    println!(
        "gripper: pump {:?}, inflation {:.2}",
        gripper.pump, gripper.inflation
    );
}
