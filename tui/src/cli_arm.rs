//! `softgrasp arm read|move|rest`: quick operator commands for the arm of any `--robot` (the simulator or
//! a NAO). They build the same engine as every front end, so a move goes through the safety decorators and
//! the engine's move job exactly as it would from the TUI or a script.

use crate::setup::{build_engine, DeviceArgs, Pace};
use anyhow::{bail, Context, Result};
use softgrasp_engine::devices::Arm as _;
use softgrasp_engine::joints::{Joint, JointAngles};
use softgrasp_engine::safety::SafetyConfig;
use softgrasp_engine::summary::JobSummary;
use softgrasp_engine::{ArmState, Command, Engine, Event};
use std::process::ExitCode;

/// Longest a move or rest may take before the command gives up (clock seconds).
const MAX_MOVE_SECONDS: f64 = 60.0;
/// Below this stiffness the arm cannot follow a move; `arm move` ramps it to 1 first.
const MOVE_STIFFNESS: f64 = 0.99;

#[derive(clap::Subcommand, Debug)]
pub enum ArmCmd {
    /// Joint angles (radians) and stiffness.
    Read {
        /// One JSON object: {"joints": {"RShoulderPitch": rad, ...}, "stiffness": s, ...}.
        #[arg(long)]
        json: bool,
    },
    /// Move to joint angles (radians, NAO's order: RShoulderPitch,RShoulderRoll,RElbowYaw,RElbowRoll,
    /// RWristYaw). Refused outside the safety margins inside NAO's limits.
    Move {
        #[arg(long, value_name = "A,B,C,D,E", allow_hyphen_values = true)]
        joints: String,
        /// Fraction of each joint's max speed, in (0, 1] (default 0.2).
        #[arg(long, value_name = "FRACTION")]
        speed: Option<f64>,
    },
    /// Go to the rest pose, then let the arm go limp (stiffness 0).
    Rest,
}

pub fn run(devices: &DeviceArgs, cmd: &ArmCmd) -> Result<ExitCode> {
    // Validate before connecting to anything: a refused move never touches the robot.
    let planned = match cmd {
        ArmCmd::Move { joints, speed } => Some(check_move(joints, *speed)?),
        _ => None,
    };
    let mut engine = build_engine(devices, Pace::AsFastAsPossible)?;
    let code = match (cmd, planned) {
        (ArmCmd::Read { json }, _) => {
            let state = read(&mut engine)?;
            print_state(&engine_arm_name(&mut engine), &state, *json);
            ExitCode::SUCCESS
        }
        (ArmCmd::Move { .. }, Some((joints, speed))) => {
            let before = read(&mut engine)?;
            if before.stiffness < MOVE_STIFFNESS {
                eprintln!(
                    "arm: stiffness {:.2}: ramping it to 1.0 before moving",
                    before.stiffness
                );
                submit(&mut engine, Command::Stiffness { value: 1.0 })?;
            }
            submit(&mut engine, Command::Move { joints, speed })?;
            finish(&mut engine, "move")?
        }
        (ArmCmd::Rest, _) => {
            submit(&mut engine, Command::Rest)?;
            finish(&mut engine, "rest")?
        }
        (ArmCmd::Move { .. }, None) => bail!("internal: move without a checked target"),
    };
    engine.shutdown().context("closing the engine")?;
    Ok(code)
}

/// Parse and check a move: five finite angles inside the safety margins, a speed in (0, 1].
pub fn check_move(joints: &str, speed: Option<f64>) -> Result<(JointAngles, Option<f64>)> {
    let target = JointAngles::parse_list(joints).with_context(|| format!("--joints {joints}"))?;
    let margin = SafetyConfig::default().margin;
    if let Err(e) = target.check_limits(margin) {
        bail!(
            "arm move refused: {e} (the limits are NAO's published ones shrunk by the safety margin of \
             {:.1}°); nothing was sent to the arm",
            margin.to_degrees()
        );
    }
    if let Some(s) = speed {
        if !(s > 0.0 && s <= 1.0) {
            bail!("arm move refused: --speed {s} must be a fraction of max speed in (0, 1]");
        }
    }
    Ok((target, speed))
}

fn engine_arm_name(engine: &mut Engine) -> String {
    engine.devices_mut().arm.describe()
}

fn read(engine: &mut Engine) -> Result<ArmState> {
    let arm = &mut engine.devices_mut().arm;
    let name = arm.describe();
    arm.read().with_context(|| format!("reading the arm ({name})"))
}

fn submit(engine: &mut Engine, cmd: Command) -> Result<()> {
    let line = cmd.to_string();
    let r = engine.submit(cmd);
    report(engine);
    r.with_context(|| format!("`{line}`"))
}

/// Run the job to the end, report how it went, and print where the arm ended up.
fn finish(engine: &mut Engine, what: &str) -> Result<ExitCode> {
    let r = engine.run_until_idle(MAX_MOVE_SECONDS);
    let settled = report(engine);
    r.with_context(|| format!("arm {what}"))?;
    let state = read(engine)?;
    print_state(&engine_arm_name(engine), &state, false);
    Ok(match settled {
        Some(false) => {
            eprintln!("arm {what}: the arm did not settle on the target (see max_error_rad above)");
            ExitCode::FAILURE
        }
        _ => ExitCode::SUCCESS,
    })
}

/// Print the events worth a person's attention; return the last job's `settled`, if it said.
fn report(engine: &mut Engine) -> Option<bool> {
    let mut settled = None;
    for e in engine.drain_events() {
        match e {
            Event::JobFinished { job, detail, .. } => match &detail {
                JobSummary::Move(m) => {
                    settled = Some(m.settled);
                    eprintln!(
                        "{job}: done in {:.2} s, max error {:.2}°",
                        m.seconds,
                        m.max_error_rad.to_degrees()
                    )
                }
                other => eprintln!("{job}: done {}", other.to_json()),
            },
            Event::JobFailed { job, reason, .. } => eprintln!("{job}: FAILED: {reason}"),
            Event::EStop { reason, .. } => eprintln!("E-STOP: {reason}"),
            Event::DeviceFault { device, reason, .. } => eprintln!("{device} fault: {reason}"),
            Event::Warning { message, .. } => eprintln!("warning: {message}"),
            _ => {}
        }
    }
    settled
}

fn print_state(robot: &str, s: &ArmState, json: bool) {
    if json {
        let joints: serde_json::Map<String, serde_json::Value> = Joint::ALL
            .iter()
            .map(|j| (j.name().to_string(), serde_json::json!(s.measured[*j])))
            .collect();
        let commanded: serde_json::Map<String, serde_json::Value> = Joint::ALL
            .iter()
            .map(|j| (j.name().to_string(), serde_json::json!(s.commanded[*j])))
            .collect();
        println!(
            "{}",
            serde_json::json!({
                "robot": robot, "time": s.time, "joints": joints, "commanded": commanded,
                "stiffness": s.stiffness,
            })
        );
    } else {
        println!("arm {robot}  stiffness {:.2}", s.stiffness);
        for j in Joint::ALL {
            println!(
                "  {:<15} {:>8.4} rad {:>8.2}°   (commanded {:>8.4} rad)",
                j.name(),
                s.measured[j],
                s.measured[j].to_degrees(),
                s.commanded[j]
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::check_move;

    #[test]
    fn moves_outside_the_margin_are_refused_with_the_joint_named() {
        assert!(check_move("0,-0.2,0,0.5,0", Some(0.3)).is_ok());
        // RShoulderRoll's max is 0.314159; 0.3 is inside the limit but inside the 2° margin band.
        let e = check_move("0,0.3,0,0.5,0", None).unwrap_err().to_string();
        assert!(
            e.contains("RShoulderRoll") && e.contains("safety margin of 2.0°"),
            "{e}"
        );
        let e = format!("{:#}", check_move("0,0,0", None).unwrap_err());
        assert!(e.contains("expected 5"), "{e}");
        let e = check_move("0,-0.2,0,0.5,0", Some(1.5)).unwrap_err().to_string();
        assert!(e.contains("--speed 1.5"), "{e}");
    }
}
