//! E-stop to halt on the wall clock (issue #10 goal: within one control period, 10 ms on the simulator).
//!
//! The engine runs a `move` on the simulated arm in real time; another thread, like the TUI's key
//! handler or the signal watcher, latches the e-stop at a random moment. A timing layer between the
//! safety decorators and the device stamps every command the device receives. For each trial the table
//! reports the wall time from the latch to the first command the device got after it (the hold at the
//! measured angles), and counts any command after that hold (motion nobody asked for).
//!
//! `cargo run --release -p softgrasp-engine --example safety_bench -- [TRIALS]` (default 200)

use rand::{Rng, SeedableRng};
use softgrasp_engine::clock::{Clock, WallClock};
use softgrasp_engine::devices::{Arm, ArmState, DeviceError, Devices, LinkState};
use softgrasp_engine::joints::JointAngles;
use softgrasp_engine::{Command, Engine};
use softgrasp_safety::{safe_arm, EStop, SafetyConfig};
use softgrasp_sim::{SimConfig, Simulator};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Every command that reaches the device, with the wall time it arrived.
type Log = Arc<Mutex<Vec<(Instant, JointAngles)>>>;

struct TimedArm {
    inner: Box<dyn Arm>,
    log: Log,
}

impl Arm for TimedArm {
    fn read(&mut self) -> Result<ArmState, DeviceError> {
        self.inner.read()
    }
    fn command(&mut self, target: &JointAngles) -> Result<(), DeviceError> {
        let r = self.inner.command(target);
        if let Ok(mut log) = self.log.lock() {
            log.push((Instant::now(), *target));
        }
        r
    }
    fn set_stiffness(&mut self, stiffness: f64) -> Result<(), DeviceError> {
        self.inner.set_stiffness(stiffness)
    }
    fn control_period(&self) -> f64 {
        self.inner.control_period()
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
    fn link(&self) -> LinkState {
        self.inner.link()
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn main() {
    let trials: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(200);
    let clock: Arc<dyn Clock> = Arc::new(WallClock::new());
    let estop = EStop::new();
    let sim = Simulator::new(SimConfig::default(), 1, clock.clone());
    let parts = sim.parts();
    let log: Log = Arc::default();
    let period = parts.arm.control_period();
    let timed = TimedArm {
        inner: parts.arm,
        log: log.clone(),
    };
    let devices = Devices {
        arm: safe_arm(Box::new(timed), &SafetyConfig::default(), estop.clone()),
        camera: parts.camera,
        tactile: parts.tactile,
        gripper: parts.gripper,
    };
    let mut engine = Engine::new(clock.clone(), devices, estop.clone(), Some(parts.scene));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    // Two far-apart configurations inside every margin, so each move lasts well over the latch delay.
    let ends = [
        JointAngles([0.3, -0.9, 0.8, 1.2, 0.0]),
        JointAngles([1.2, -0.1, 1.5, 0.3, 0.0]),
    ];
    let mut latencies_ms = Vec::new();
    let mut commands_after_hold = 0usize;
    let mut missed = 0usize;
    for trial in 0..trials {
        // The latched e-stop keeps the halted move; drop it, then reset for the next trial.
        for c in [Command::Cancel, Command::Reset] {
            if let Err(e) = engine.submit(c) {
                eprintln!("trial {trial}: {e}");
                std::process::exit(1);
            }
        }
        // From one end (reached in full) to the other, so every timed move is long.
        let to_start = engine
            .submit(Command::Move {
                joints: ends[0],
                speed: Some(0.3),
            })
            .and_then(|_| engine.run_until_idle(30.0))
            .and_then(|_| {
                engine.submit(Command::Move {
                    joints: ends[1],
                    speed: Some(0.15),
                })
            });
        if let Err(e) = to_start {
            eprintln!("trial {trial}: {e}");
            std::process::exit(1);
        }
        log.lock().unwrap_or_else(|p| p.into_inner()).clear();
        let delay = Duration::from_micros(rng.random_range(30_000..200_000));
        let trigger = {
            let estop = estop.clone();
            std::thread::spawn(move || {
                std::thread::sleep(delay);
                let t0 = Instant::now();
                estop.trigger("safety_bench");
                t0
            })
        };
        // Tick in real time until the latch has been seen and two more periods have passed.
        let mut seen_at: Option<Instant> = None;
        loop {
            if let Err(e) = engine.tick() {
                if !estop.is_latched() {
                    eprintln!("trial {trial}: the move failed before the latch: {e}");
                    std::process::exit(1);
                }
            }
            if estop.is_latched() && seen_at.is_none() {
                seen_at = Some(Instant::now());
            }
            if seen_at.is_some_and(|t| t.elapsed() > Duration::from_secs_f64(3.0 * period)) {
                break;
            }
            if !engine.is_busy() && !estop.is_latched() {
                eprintln!("trial {trial}: the move ended before the latch ({delay:?}): make it longer");
                std::process::exit(1);
            }
            if !engine.is_busy() {
                std::thread::sleep(Duration::from_secs_f64(period));
            }
        }
        let Ok(t0) = trigger.join() else {
            eprintln!("trial {trial}: trigger thread panicked");
            std::process::exit(1);
        };
        let mut log = log.lock().unwrap_or_else(|p| p.into_inner());
        let after: Vec<_> = log.iter().filter(|(t, _)| *t >= t0).collect();
        match after.first() {
            Some((t, _)) => {
                latencies_ms.push(t.duration_since(t0).as_secs_f64() * 1e3);
                commands_after_hold += after.len() - 1;
            }
            None => missed += 1,
        }
        log.clear();
    }
    let deadman = deadman_trials(&mut engine, &estop, &log, &ends, (trials / 4).max(10), period);
    latencies_ms.sort_by(|a, b| a.total_cmp(b));
    if latencies_ms.is_empty() {
        eprintln!("no trial measured a hold ({missed} missed)");
        std::process::exit(1);
    }
    let within = latencies_ms.iter().filter(|l| **l <= period * 1e3).count();
    println!(
        "| trials | control period (ms) | latch -> hold p50 (ms) | p99 (ms) | max (ms) | within 1 period | commands after the hold | trials without a hold |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    println!(
        "| {} | {:.0} | {:.2} | {:.2} | {:.2} | {}/{} | {} | {} |",
        trials,
        period * 1e3,
        percentile(&latencies_ms, 0.5),
        percentile(&latencies_ms, 0.99),
        latencies_ms[latencies_ms.len() - 1],
        within,
        latencies_ms.len(),
        commands_after_hold,
        missed
    );
    let mut d = deadman;
    d.sort_by(|a, b| a.total_cmp(b));
    println!();
    println!(
        "| deadman trials | timeout (ms) | last heartbeat -> last command p50 (ms) | p99 (ms) | max (ms) | within 200 ms |"
    );
    println!("|---|---|---|---|---|---|");
    let limit = DEADMAN_GOAL_S * 1e3;
    println!(
        "| {} | {:.0} | {:.1} | {:.1} | {:.1} | {}/{} |",
        d.len(),
        DEADMAN_S * 1e3,
        percentile(&d, 0.5),
        percentile(&d, 0.99),
        d[d.len() - 1],
        d.iter().filter(|l| **l <= limit).count(),
        d.len()
    );
}

/// The deadman timeout the TUI uses (tui/src/app/host.rs); the goal is a stop within 200 ms.
const DEADMAN_S: f64 = 0.18;
const DEADMAN_GOAL_S: f64 = 0.2;

/// Heartbeats every 30 ms from a front-end thread, which falls silent at a random moment mid-move. The
/// engine's loop, like the TUI's host, passes on the heartbeats that arrived before each tick. Each
/// trial gives the wall time from the last heartbeat sent to the last command the device received (the
/// hold): the deadman's stop.
fn deadman_trials(
    engine: &mut Engine,
    estop: &EStop,
    log: &Log,
    ends: &[JointAngles; 2],
    trials: usize,
    period: f64,
) -> Vec<f64> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let mut out = Vec::new();
    for trial in 0..trials {
        for c in [Command::Cancel, Command::Reset] {
            if let Err(e) = engine.submit(c) {
                eprintln!("deadman trial {trial}: {e}");
                std::process::exit(1);
            }
        }
        engine.set_deadman(None);
        let to_start = engine
            .submit(Command::Move {
                joints: ends[0],
                speed: Some(0.3),
            })
            .and_then(|_| engine.run_until_idle(30.0));
        if let Err(e) = to_start {
            eprintln!("deadman trial {trial}: {e}");
            std::process::exit(1);
        }
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        let beats = rng.random_range(3..12u32);
        let front_end = std::thread::spawn(move || {
            let mut last = Instant::now();
            for _ in 0..beats {
                last = Instant::now();
                if tx.send(()).is_err() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(30));
            }
            last
        });
        engine.set_wall_deadman(DEADMAN_S);
        if let Err(e) = engine.submit(Command::Move {
            joints: ends[1],
            speed: Some(0.1),
        }) {
            eprintln!("deadman trial {trial}: {e}");
            std::process::exit(1);
        }
        log.lock().unwrap_or_else(|p| p.into_inner()).clear();
        let started = Instant::now();
        let mut latched_at = None;
        loop {
            while rx.try_recv().is_ok() {
                engine.heartbeat();
            }
            let _ = engine.tick();
            if estop.is_latched() && latched_at.is_none() {
                latched_at = Some(Instant::now());
            }
            if latched_at.is_some_and(|t| t.elapsed() > Duration::from_secs_f64(3.0 * period)) {
                break;
            }
            if !engine.is_busy() && !estop.is_latched() || started.elapsed() > Duration::from_secs(5) {
                eprintln!("deadman trial {trial}: the move ended or ran on without the deadman firing");
                std::process::exit(1);
            }
        }
        let Ok(last_beat) = front_end.join() else {
            eprintln!("deadman trial {trial}: front-end thread panicked");
            std::process::exit(1);
        };
        if !estop.reason().unwrap_or_default().starts_with("deadman") {
            eprintln!("deadman trial {trial}: latched for {:?}", estop.reason());
            std::process::exit(1);
        }
        let log = log.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((t, _)) = log.last() {
            out.push(t.duration_since(last_beat).as_secs_f64() * 1e3);
        }
    }
    engine.set_deadman(None);
    out
}
