//! Session benchmarks (docs/PERFORMANCE.md, "Sessions"):
//!
//! 1. the recorder's cost: every stream the taps and the engine write, at 100 Hz each, messages shaped
//!    as the taps shape them (JSON values built per message, as in the engine), CPU time per second of
//!    recorded clock time = share of one core;
//! 2. the size of one hour of that (written in full, not extrapolated);
//! 3. opening that hour and seeking anywhere: `SessionReader::open` + `ReplaySource` (watch mode) seeks to
//!    random times, each followed by the engine read that shows the arm there.
//!
//! `cargo run --release -p softgrasp-engine --example session_bench [-- SECONDS]` (default 3600).

use serde_json::json;
use softgrasp_engine::engine::Recorder;
use softgrasp_engine::session::reader::SessionReader;
use softgrasp_engine::session::record::McapRecorder;
use softgrasp_engine::session::replay::{ReplayMode, ReplaySource};
use softgrasp_engine::session::SessionSettings;
use std::time::Instant;

fn cpu_seconds() -> f64 {
    // Process CPU time (user + system) from /proc/self/stat, in clock ticks of 1/100 s.
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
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
    let period = 0.01;
    let n = (seconds / period) as usize;
    let mut rng = 0x9e3779b97f4a7c15u64;
    let mut noise = || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        (rng >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let wall = Instant::now();
    let cpu0 = cpu_seconds();
    let mut messages = 0u64;
    let camera_every: usize = std::env::var("SESSION_BENCH_CAMERA_EVERY")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1)
        .max(1);
    for k in 0..n {
        let t = k as f64 * period;
        let q: Vec<f64> = (0..5)
            .map(|j| (0.3 * t + j as f64).sin() * 0.8 + 1e-4 * noise())
            .collect();
        let m = json!({"time": t, "reading": {"time": t, "measured": q, "commanded": q, "stiffness": 1.0}});
        rec.record("joint_readings", t, &m);
        rec.record("joint_commands", t, &json!({"time": t, "target": q}));
        let cubes = json!([{"id": 0, "pose": {"position": [0.1 + 1e-4 * noise(), 0.05, 0.7],
            "rotvec": [0.01, 0.2 + 1e-4 * noise(), 0.0]}, "reprojection_px": 0.3}]);
        // SESSION_BENCH_CAMERA_EVERY=3: detections at a 33 Hz camera's rate instead of 100 Hz.
        if k % camera_every == 0 {
            rec.record(
                "detections",
                t,
                &json!({"time": t, "observation_time": t, "cubes": cubes, "has_frame": false}),
            );
        }
        let filtered: Vec<f64> = (0..12).map(|_| (600.0 + 3.0 * noise()).round()).collect();
        let baseline = vec![600.0; 12];
        let normalised: Vec<f64> = filtered.iter().map(|f| (600.0 - f) / 600.0).collect();
        rec.record(
            "tactile",
            t,
            &json!({"time": t, "frame": {"time": t, "seq": k, "filtered": filtered,
            "baseline": baseline}, "normalised": normalised}),
        );
        rec.record(
            "pump",
            t,
            &json!({"time": t, "state": {"time": t, "pump": "idle", "inflation": 0.0}}),
        );
        // The engine's `cpg` message: 4 joints, two neurons each, 4 significant digits.
        let r4 = |x: f64| format!("{x:.3e}").parse::<f64>().unwrap_or(x);
        let neuron =
            |x: f64| json!({"v": r4(4.5 * x), "q": r4(0.3 * x), "pf": r4(0.5 + 0.1 * x), "mn": r4(0.6 * x)});
        let joints: Vec<_> = (0..4)
            .map(|j| {
                let x = (2.0 * t + j as f64).sin();
                json!({"theta_init": r4(q[j]), "alpha": r4(0.3), "k_gain": 2.5, "extensor": neuron(x),
                    "flexor": neuron(-x), "delta_theta": r4(0.2 * x), "target": r4(q[j] + 0.2 * x)})
            })
            .collect();
        rec.record(
            "cpg",
            t,
            &json!({"time": t, "cpg": {"time": r4(t % 1.0), "phase": "plateau", "joints": joints}}),
        );
        messages += 6;
        if k % 1000 == 0 {
            rec.record(
                "operator_commands",
                t,
                &json!({"event": "command", "time": t, "line": "wait 10"}),
            );
            rec.record(
                "task_events",
                t,
                &json!({"event": "job_progress", "time": t, "job": "babble", "done": k, "total": n}),
            );
            messages += 2;
        }
    }
    rec.finish().expect("finish");
    let cpu = cpu_seconds() - cpu0;
    let wall_s = wall.elapsed().as_secs_f64();
    let path = dir.join("hour").join("session.mcap");
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    println!("| measure | value |");
    println!("|---|---|");
    println!("| recorded clock time | {seconds} s, 7 streams at 100 Hz (+2 sparse), {messages} messages |");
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
        let t = seconds * (noise() + 0.5);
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
    let _ = std::fs::remove_dir_all(&dir);
}
