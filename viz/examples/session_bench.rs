//! Session benchmarks (docs/PERFORMANCE.md, "Sessions"):
//!
//! 1. the recorder's cost: every stream the taps and the engine write, at 100 Hz each, messages shaped
//!    as the taps shape them (JSON values built per message, as in the engine), CPU time per second of
//!    recorded clock time = share of one core;
//! 2. the size of one hour of that (written in full, not extrapolated);
//! 3. opening that hour and seeking anywhere: `SessionReader::open` + `ReplaySource` (watch mode) seeks to
//!    random times, each followed by the engine read that shows the arm there;
//! 4. what each stream costs: the first 600 s of each stream alone in a file of its own, per hour.
//!
//! The hour is recorded as the binary records it: with the Foxglove channels derived from the streams
//! (softgrasp-viz's `Converter`, issue #21); `SESSION_BENCH_FOXGLOVE=0` records the streams alone, as
//! before. (The bench lived in engine/examples until the Foxglove channels: the engine cannot depend
//! on the crate that derives them.)
//!
//! `cargo run --release -p softgrasp-viz --example session_bench [-- SECONDS]` (default 3600).

use serde_json::{json, Value};
use softgrasp_engine::cpg::{CpgPhase, CpgState, JointCpgState, NeuronState};
use softgrasp_engine::devices::{ArmState, TactileFrame};
use softgrasp_engine::devices::{CameraObservation, CubeDetection};
use softgrasp_engine::engine::Recorder;
use softgrasp_engine::joints::JointAngles;
use softgrasp_engine::pose::Pose;
use softgrasp_engine::session::reader::SessionReader;
use softgrasp_engine::session::record::{cpg_message, McapRecorder};
use softgrasp_engine::session::replay::{ReplayMode, ReplaySource};
use softgrasp_engine::session::tap::{normalised, quantize_observation, quantize_reading, quantize_target};
use softgrasp_engine::session::SessionSettings;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

fn cpu_seconds() -> f64 {
    // Process CPU time (user + system) from /proc/self/stat, in clock ticks of 1/100 s.
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

/// The messages of one control period, shaped as the taps and the engine shape them (the same
/// functions: reading quantisation, normalised tactile counts, the `cpg` message).
struct Generator {
    rng: u64,
    camera_every: usize,
    total: usize,
}

impl Generator {
    fn noise(&mut self) -> f64 {
        self.rng ^= self.rng << 13;
        self.rng ^= self.rng >> 7;
        self.rng ^= self.rng << 17;
        (self.rng >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    }

    fn tick(&mut self, k: usize, out: &mut Vec<(&'static str, f64, Value)>) {
        let period = 0.01;
        let t = k as f64 * period;
        // A target that moves all the time (the worst case: the CPG never idles), full f64 digits as
        // the CPG computes it, sent (and recorded) on the tap's grid.
        let target_at = |t: f64| {
            let mut a = JointAngles([0.0; 5]);
            for (j, v) in a.0.iter_mut().enumerate() {
                *v = (0.3 * t + j as f64).sin() * 0.8;
            }
            quantize_target(a)
        };
        let target = target_at(t);
        let previous = target_at(t - period);
        // Encoders: the arm lags its last command a little, plus 1 mrad of noise (the simulator's).
        let mut measured = [0.0; 5];
        for (j, m) in measured.iter_mut().enumerate() {
            *m = previous.0[j] + 0.002 * (0.3 * t).cos() + 2e-3 * self.noise();
        }
        let commanded = previous.0;
        let reading = quantize_reading(ArmState {
            time: t,
            measured: JointAngles(measured),
            commanded: JointAngles(commanded),
            stiffness: 1.0,
        });
        out.push(("joint_readings", t, json!({"time": t, "reading": reading})));
        out.push(("joint_commands", t, json!({"time": t, "target": target})));
        // SESSION_BENCH_CAMERA_EVERY=3: detections at a 33 Hz camera's rate instead of 100 Hz.
        if k.is_multiple_of(self.camera_every) {
            // A marker pose with full f64 digits of noise on every coordinate, as solvePnP gives it.
            let mut n = [0.0; 7];
            for v in n.iter_mut() {
                *v = self.noise();
            }
            let o = quantize_observation(CameraObservation {
                time: t,
                cubes: vec![CubeDetection {
                    id: 0,
                    pose: Pose {
                        position: [0.1 + 1e-4 * n[0], 0.05 + 1e-4 * n[1], 0.7 + 1e-4 * n[2]],
                        rotvec: [0.01 + 1e-3 * n[3], 0.2 + 1e-3 * n[4], 1e-3 * n[5]],
                    },
                    reprojection_px: 0.3 + 0.05 * n[6],
                    image_box: None,
                    alternative: None,
                }],
                frame: None,
            });
            out.push((
                "detections",
                t,
                json!({"time": t, "observation_time": o.time, "cubes": o.cubes, "has_frame": false}),
            ));
        }
        let frame = TactileFrame {
            time: t,
            seq: k as u64,
            filtered: (0..12).map(|_| (600.0 + 3.0 * self.noise()).round()).collect(),
            baseline: Some(vec![600.0; 12]),
        };
        let norm = normalised(&frame);
        out.push((
            "tactile",
            t,
            json!({"time": t, "frame": frame, "normalised": norm}),
        ));
        out.push((
            "pump",
            t,
            json!({"time": t, "state": {"time": t, "pump": "idle", "inflation": 0.0}}),
        ));
        // The engine's `cpg` message for 4 joints whose neurons move every period.
        let neuron = |x: f64| NeuronState {
            v: 4.5 * x,
            q: 0.3 * x,
            pf: 0.5 + 0.1 * x,
            mn: 0.6 * x,
        };
        // θ_init, α and K are set when an action starts (one action per 2 s here); the neurons move
        // every period (the worst case: a real plateau settles).
        let action_start = (t / 2.0).floor() * 2.0;
        let joints = (0..4)
            .map(|j| {
                let x = (2.0 * t + j as f64).sin();
                JointCpgState {
                    theta_init: (0.3 * action_start + j as f64).sin() * 0.8,
                    alpha: 0.3,
                    k_gain: 2.5,
                    extensor: neuron(x),
                    flexor: neuron(-x),
                    delta_theta: 0.2 * x,
                    target: target.0[j],
                }
            })
            .collect();
        let state = CpgState {
            time: t - action_start,
            phase: CpgPhase::Plateau,
            joints,
        };
        out.push(("cpg", t, cpg_message(t, &state)));
        if k.is_multiple_of(1000) {
            out.push((
                "operator_commands",
                t,
                json!({"event": "command", "time": t, "line": "wait 10"}),
            ));
            out.push((
                "task_events",
                t,
                json!({"event": "job_progress", "time": t, "job": "babble", "done": k, "total": self.total}),
            ));
        }
    }
}

fn generator(total: usize) -> Generator {
    let camera_every: usize = std::env::var("SESSION_BENCH_CAMERA_EVERY")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1)
        .max(1);
    Generator {
        rng: 0x9e3779b97f4a7c15,
        camera_every,
        total,
    }
}

/// Each stream alone in its own file (same recorder, same chunks): what each stream costs.
fn per_stream_sizes(dir: &Path, settings: &SessionSettings, n: usize) -> BTreeMap<&'static str, u64> {
    let mut recorders: BTreeMap<&'static str, McapRecorder> = BTreeMap::new();
    let mut g = generator(n);
    let mut out = Vec::new();
    for k in 0..n {
        out.clear();
        g.tick(k, &mut out);
        for (stream, t, m) in &out {
            let rec = recorders.entry(stream).or_insert_with(|| {
                McapRecorder::create(&dir.join(format!("only-{stream}")), settings, &[], "simulated")
                    .expect("create")
            });
            rec.record(stream, *t, m);
        }
    }
    recorders
        .into_iter()
        .map(|(stream, mut rec)| {
            rec.finish().expect("finish");
            (
                stream,
                std::fs::metadata(rec.path()).map(|m| m.len()).unwrap_or(0),
            )
        })
        .collect()
}

fn main() {
    let seconds: f64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(3600.0);
    let dir = std::env::temp_dir().join(format!("softgrasp-session-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let settings = SessionSettings {
        root: dir.clone(),
        seed: Some(1),
        extra: vec![],
    };
    let devices = [("arm_control_period".to_string(), "0.01".to_string())];
    let mut rec = McapRecorder::create(&dir.join("hour"), &settings, &devices, "simulated").expect("create");
    let foxglove = std::env::var("SESSION_BENCH_FOXGLOVE").map_or(true, |v| v != "0");
    if foxglove {
        // The binary's configuration for the simulator: its gripper layout's 12 electrodes.
        let layout = softgrasp_engine::tactile::SensorLayout::default_layout();
        let cfg = softgrasp_viz::VizConfig {
            sensors: layout.sensors.iter().map(|s| s.position).collect(),
            cube_edge: 0.04,
            ..softgrasp_viz::VizConfig::default()
        };
        rec = rec.with_deriver(Box::new(softgrasp_viz::Converter::new(cfg)));
    }
    let period = 0.01;
    let n = (seconds / period) as usize;
    let mut g = generator(n);
    let mut batch = Vec::new();
    let wall = Instant::now();
    let cpu0 = cpu_seconds();
    let mut messages = 0u64;
    for k in 0..n {
        batch.clear();
        g.tick(k, &mut batch);
        for (stream, t, m) in &batch {
            rec.record(stream, *t, m);
        }
        messages += batch.len() as u64;
    }
    let derived: Vec<String> = rec
        .counts()
        .iter()
        .filter(|(t, _)| t.starts_with('/'))
        .map(|(t, n)| format!("{t} {n}"))
        .collect();
    rec.finish().expect("finish");
    let cpu = cpu_seconds() - cpu0;
    let wall_s = wall.elapsed().as_secs_f64();
    let path = dir.join("hour").join("session.mcap");
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    println!("| measure | value |");
    println!("|---|---|");
    println!("| recorded clock time | {seconds} s, 7 streams at 100 Hz (+2 sparse), {messages} messages |");
    println!(
        "| Foxglove channels | {} |",
        if foxglove {
            derived.join(", ")
        } else {
            "off (SESSION_BENCH_FOXGLOVE=0)".to_string()
        }
    );
    println!("| recorder CPU (user+sys) | {cpu:.2} s; wall {wall_s:.2} s |");
    println!(
        "| share of one core at 100 Hz | {:.2} % (CPU s per recorded s) |",
        100.0 * cpu / seconds
    );
    println!(
        "| file size | {:.1} MiB for {seconds} s = {:.1} MiB per hour |",
        bytes as f64 / 1048576.0,
        bytes as f64 / 1048576.0 * 3600.0 / seconds
    );
    // Open + seek.
    let t0 = Instant::now();
    let reader = SessionReader::open(&path).expect("open");
    let open_ms = t0.elapsed().as_secs_f64() * 1e3;
    println!(
        "| SessionReader::open | {open_ms:.1} ms ({} chunks, {} bytes) |",
        reader.chunks().len(),
        reader.file_len()
    );
    let t0 = Instant::now();
    let mut src = ReplaySource::open(&path, ReplayMode::Watch).expect("replay open");
    let mut engine = src.build_engine(false).expect("engine");
    let open_replay_ms = t0.elapsed().as_secs_f64() * 1e3;
    let mut times = Vec::new();
    for i in 0..50 {
        let t = seconds * (g.noise() + 0.5);
        let t0 = Instant::now();
        src.seek(&mut engine, t).expect("seek");
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let arm = engine.state().arm.expect("arm state after a seek");
        assert!(
            (arm.time - t).abs() <= 0.011,
            "seek {i} to {t}: arm at {}",
            arm.time
        );
        times.push(ms);
    }
    times.sort_by(f64::total_cmp);
    println!("| ReplaySource::open + engine | {open_replay_ms:.1} ms |");
    println!(
        "| seek anywhere (50 random) | median {:.2} ms, max {:.2} ms |",
        times[times.len() / 2],
        times[times.len() - 1]
    );
    println!(
        "| open + worst seek | {:.1} ms |",
        open_replay_ms + times[times.len() - 1]
    );
    // Per stream: the first 600 s (or all of a shorter run) of each stream alone, per hour.
    let per_n = n.min(60_000);
    let sizes = per_stream_sizes(&dir, &settings, per_n);
    let per_hour = 3600.0 / (per_n as f64 * period);
    let line: Vec<String> = sizes
        .iter()
        .map(|(s, b)| format!("{s} {:.1}", *b as f64 / 1048576.0 * per_hour))
        .collect();
    println!("| each stream alone, MiB per hour | {} |", line.join(", "));
    if std::env::var_os("SESSION_BENCH_KEEP").is_some() {
        println!("kept {}", path.display());
    } else {
        let _ = std::fs::remove_dir_all(&dir);
    }
}
