//! Does a Foxglove client slow the control loop? (issue #21, docs/PERFORMANCE.md "Foxglove live server")
//!
//! The engine babbles (`babble ik`: CPG actions paced to the 10 ms control period, a camera look after
//! each) on the simulated arm in real time (WallClock), its devices tapped as in the binary, the
//! simulated camera's observations carrying a 640x480 frame as `--camera sim-render`'s do, so the live
//! path JPEG-encodes real-sized images. A timing layer under the taps stamps every command the arm
//! receives. Cases: no live view; the live server with no client; one subscribed client
//! (tests/foxglove_ws_client.py); a subscribed client beside one sending garbage and one flooding the
//! server with frames while reading nothing. Per case, the lateness of each control period's command
//! (interval to the previous command minus the period, for intervals under 3 periods: longer ones are
//! the job's looks between actions) and the periods missed (interval over 1.5 periods).
//!
//! `cargo run --release -p softgrasp-viz --example live_lateness -- [SECONDS]` (default 20 per case)

use softgrasp_engine::clock::{Clock, WallClock};
use softgrasp_engine::devices::{
    Arm, ArmState, CameraObservation, CameraStatus, DeviceError, Devices, Frame, LinkState, Sighting,
    TargetCamera,
};
use softgrasp_engine::joints::JointAngles;
use softgrasp_engine::session::tap::Tap;
use softgrasp_engine::{Command, Engine};
use softgrasp_safety::{safe_arm, EStop, SafetyConfig};
use softgrasp_sim::{SimConfig, Simulator};
use softgrasp_viz::{LiveOptions, LiveServer, VizConfig};
use std::path::PathBuf;
use std::process::{Child, Command as Process, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

type Log = Arc<Mutex<Vec<Instant>>>;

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
            log.push(Instant::now());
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

/// The simulator's ideal camera with a VGA frame on every observation (as a rendering camera has).
struct FramedCamera {
    inner: Box<dyn TargetCamera>,
    frame: Frame,
}

impl FramedCamera {
    fn framed(&self, mut o: CameraObservation) -> CameraObservation {
        o.frame = Some(self.frame.clone());
        o
    }
}

impl TargetCamera for FramedCamera {
    fn observe(&mut self) -> Result<CameraObservation, DeviceError> {
        self.inner.observe().map(|o| self.framed(o))
    }
    fn observe_since(&mut self, not_before: f64) -> Result<Sighting, DeviceError> {
        Ok(match self.inner.observe_since(not_before)? {
            Sighting::Seen(o) => Sighting::Seen(self.framed(o)),
            other => other,
        })
    }
    fn status(&self) -> CameraStatus {
        self.inner.status()
    }
    fn watches_arm(&self) -> bool {
        self.inner.watches_arm()
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

#[derive(Clone, Copy, PartialEq)]
enum Case {
    Off,
    NoClient,
    Subscribed,
    Hostile,
}

impl Case {
    fn name(self) -> &'static str {
        match self {
            Case::Off => "no live view",
            Case::NoClient => "server, no client",
            Case::Subscribed => "1 subscribed client",
            Case::Hostile => "subscribed + garbage + flood clients",
        }
    }
}

fn client(url: &str, seconds: f64, mode: &str) -> Option<Child> {
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    Process::new(repo.join(".venv/bin/python"))
        .arg(repo.join("tests/foxglove_ws_client.py"))
        .args([url, "--seconds", &format!("{seconds}"), "--mode", mode])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .map_err(|e| eprintln!("live_lateness: cannot start the client: {e}"))
        .ok()
}

/// The /tf messages the client got; a client still running 15 s after its end is killed.
fn tf_received(mut child: Child) -> u64 {
    let deadline = Instant::now() + Duration::from_secs(15);
    while child.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    if child.try_wait().ok().flatten().is_none() {
        eprintln!("live_lateness: a client did not stop; killing it");
        let _ = child.kill();
    }
    let out = child.wait_with_output().ok();
    let v: serde_json::Value = out
        .and_then(|o| serde_json::from_slice(&o.stdout).ok())
        .unwrap_or_default();
    v["topics"]["/tf"]["count"].as_u64().unwrap_or(0)
}

fn run(case: Case, seconds: f64) {
    let clock: Arc<dyn Clock> = Arc::new(WallClock::new());
    let estop = EStop::new();
    let sim = Simulator::new(SimConfig::default(), 1, clock.clone());
    let parts = sim.parts();
    let log: Log = Arc::default();
    let period = parts.arm.control_period();
    let tap = Tap::new(clock.clone());
    // A frame of noise: incompressible for JPEG, the worst case for the encoder.
    let mut x = 0x2545_f491_4f6c_dd1du64;
    let rgb: Vec<u8> = (0..640 * 480 * 3)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 56) as u8
        })
        .collect();
    let frame = Frame {
        width: 640,
        height: 480,
        rgb: Arc::new(rgb),
    };
    let timed = TimedArm {
        inner: parts.arm,
        log: log.clone(),
    };
    let devices = Devices {
        arm: safe_arm(tap.arm(Box::new(timed)), &SafetyConfig::default(), estop.clone()),
        camera: tap.camera(Box::new(FramedCamera {
            inner: parts.camera,
            frame,
        })),
        tactile: tap.tactile(parts.tactile),
        gripper: tap.gripper(parts.gripper),
    };
    let mut engine = Engine::new(clock.clone(), devices, estop, Some(parts.scene));
    engine.set_device_tap(tap);
    let server = (case != Case::Off).then(|| {
        let opts = LiveOptions::new(
            "127.0.0.1:0".parse().expect("a socket address"),
            false,
            VizConfig {
                transform_period: 1.0 / 30.0,
                scene_period: 1.0,
                ..VizConfig::default()
            },
        );
        match LiveServer::start(opts) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("live_lateness: {e}");
                std::process::exit(1);
            }
        }
    });
    if let Some(s) = &server {
        engine.set_live_view(Some(Box::new(s.view())));
    }
    let url = server.as_ref().map(|s| format!("ws://{}", s.addr()));
    let mut clients = Vec::new();
    let modes: &[&str] = match case {
        Case::Subscribed => &["subscribe"],
        Case::Hostile => &["subscribe", "garbage", "flood"],
        _ => &[],
    };
    for m in modes {
        if let Some(c) = url.as_deref().and_then(|u| client(u, seconds + 1.0, m)) {
            clients.push((*m, c));
        }
    }
    let cmd: Command = match "babble ik samples=100000 seed=3".parse() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("live_lateness: {e}");
            std::process::exit(1);
        }
    };
    for c in [Command::Stiffness { value: 1.0 }, cmd] {
        if let Err(e) = engine.submit(c) {
            eprintln!("live_lateness: {e}");
            std::process::exit(1);
        }
    }
    // One second for the clients to connect and subscribe, then the measured window.
    let start = Instant::now();
    let window_start = start + Duration::from_secs(1);
    let end = window_start + Duration::from_secs_f64(seconds);
    while Instant::now() < end {
        if let Err(e) = engine.tick() {
            eprintln!("live_lateness: {e}");
            break;
        }
    }
    let stamps: Vec<Instant> = log
        .lock()
        .map(|l| l.iter().copied().filter(|t| *t >= window_start).collect())
        .unwrap_or_default();
    let mut late_ms = Vec::new();
    let mut missed = 0;
    for w in stamps.windows(2) {
        let dt = (w[1] - w[0]).as_secs_f64();
        if dt < 3.0 * period {
            late_ms.push((dt - period).max(0.0) * 1e3);
            if dt > 1.5 * period {
                missed += 1;
            }
        }
    }
    late_ms.sort_by(f64::total_cmp);
    let dropped = server.as_ref().map_or(0, |s| s.dropped());
    let received: Vec<String> = clients
        .into_iter()
        .map(|(m, c)| format!("{m} {}", tf_received(c)))
        .collect();
    println!(
        "| {} | {} | {:.2} | {:.2} | {:.2} | {} | {} | {} |",
        case.name(),
        late_ms.len(),
        percentile(&late_ms, 0.5),
        percentile(&late_ms, 0.99),
        late_ms.last().copied().unwrap_or(f64::NAN),
        missed,
        dropped,
        if received.is_empty() {
            "-".to_string()
        } else {
            received.join(", ")
        },
    );
}

fn main() {
    let seconds: f64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(20.0);
    let utc = Process::new("date")
        .args(["-u", "+%Y-%m-%d %H:%M UTC"])
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default();
    println!(
        "live_lateness: {seconds} s per case, {utc}, load average {}",
        loadavg()
    );
    println!();
    println!("| case | periods | lateness p50 (ms) | p99 (ms) | max (ms) | missed (> 1.5 periods) | dropped by the view | /tf messages a client got |");
    println!("|---|---|---|---|---|---|---|---|");
    for case in [Case::Off, Case::NoClient, Case::Subscribed, Case::Hostile] {
        run(case, seconds);
    }
    println!();
    println!("load average at the end {}", loadavg());
}
