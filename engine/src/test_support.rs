//! An engine on the embedded simulator, for the engine's own tests (the library itself never sees the
//! simulator). softgrasp-eval builds its evaluation engines the same way.

use crate::devices::{Devices, TargetCamera};
use crate::engine::Engine;
use crate::safety::{safe_arm, EStop, SafetyConfig};
use softgrasp_hal::clock::{Clock, SimClock};
use softgrasp_sim::{SimConfig, SimHandle, Simulator};
use std::sync::Arc;

/// An engine on a fresh simulated world (simulated clock, safety decorators as always) and the world's
/// ground truth; its camera is what `camera` makes of the simulator's ideal one.
pub fn sim_engine_with(
    config: &SimConfig,
    seed: u64,
    camera: impl FnOnce(Box<dyn TargetCamera>) -> Box<dyn TargetCamera>,
) -> (Engine, SimHandle) {
    let clock: Arc<dyn Clock> = Arc::new(SimClock::new());
    let estop = EStop::new();
    let sim = Simulator::new(config.clone(), seed, clock.clone());
    let parts = sim.parts();
    let devices = Devices {
        arm: safe_arm(parts.arm, &SafetyConfig::default(), estop.clone()),
        camera: camera(parts.camera),
        tactile: parts.tactile,
        gripper: parts.gripper,
    };
    (
        Engine::new(clock, devices, estop, Some(parts.scene)),
        sim.handle(),
    )
}

/// [`sim_engine_with`] and the simulator's ideal camera.
pub fn sim_engine(config: &SimConfig, seed: u64) -> (Engine, SimHandle) {
    sim_engine_with(config, seed, |ideal| ideal)
}

/// Submit a command, run until idle, hand the events to `sink`; the finished job's summary.
pub fn run_command(
    engine: &mut Engine,
    cmd: crate::Command,
    sink: &mut dyn FnMut(&crate::Event),
) -> Result<serde_json::Value, crate::EngineError> {
    let r = engine
        .submit(cmd)
        .and_then(|_| engine.run_until_idle(24.0 * 3600.0));
    for e in engine.drain_events() {
        sink(&e);
    }
    r?;
    Ok(serde_json::to_value(engine.state().last).unwrap_or_default())
}
