//! Throughput soak: 100 Hz tactile frames through a real pseudo-terminal for 60 s (TACTILE_SOAK_SECONDS
//! to change), counting every frame the board wrote against every frame the host delivered. Runs the Rust
//! board emulator and, when g++ is available, the firmware's own board logic (drivers/firmware/host_test).
//!
//!   CARGO_TARGET_DIR=... cargo bench -p softgrasp-tactile --bench throughput
//!
//! Prints a markdown table (docs/PERFORMANCE.md keeps the last one).

#[path = "../tests/common/mod.rs"]
mod common;

use softgrasp_hal::clock::{Clock, WallClock};
use softgrasp_tactile::{BoardConfig, SerialTactile, TactileBoard};
use std::io::BufRead;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

struct Row {
    board: &'static str,
    seconds: f64,
    sent: Option<u64>,
    received: u64,
    seq_span: u64,
    dropped: u64,
    corrupt: u64,
    rate: f64,
    gap_p50_ms: f64,
    gap_p99_ms: f64,
    gap_max_ms: f64,
    /// Waits of 500 ms with the link up and no frame, and link losses (silence, session end, port error).
    stalls: u64,
    link_losses: u64,
    board_errors: u64,
    last_board_error: String,
}

fn soak(board: &'static str, tactile: &mut SerialTactile, seconds: f64, clock: &dyn Clock) -> Row {
    let start = Instant::now();
    let end = start + Duration::from_secs_f64(seconds);
    let mut times = Vec::with_capacity((seconds * 110.0) as usize);
    let mut first_seq = None;
    let mut last_seq = 0;
    let mut stalls = 0;
    while Instant::now() < end {
        match tactile.next_frame(Duration::from_millis(500)) {
            Ok(f) => {
                first_seq.get_or_insert(f.seq);
                last_seq = f.seq;
                times.push(f.time);
            }
            // Counted, not fatal: the row says what happened and the run fails at the end.
            Err(e) if e.is_link_loss() => {
                eprintln!("{board}: {e}");
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => {
                eprintln!("{board}: {e}");
                stalls += 1;
            }
        }
    }
    let _ = clock;
    let elapsed = start.elapsed().as_secs_f64();
    let mut gaps: Vec<f64> = times.windows(2).map(|w| (w[1] - w[0]) * 1e3).collect();
    gaps.sort_by(|a, b| a.total_cmp(b));
    let pct = |p: f64| {
        gaps.get(((gaps.len() as f64 - 1.0) * p) as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    let snap = tactile.snapshot();
    let s = snap.stats;
    Row {
        board,
        seconds: elapsed,
        sent: None,
        received: times.len() as u64,
        seq_span: last_seq - first_seq.unwrap_or(0) + 1,
        dropped: s.decoder.dropped,
        corrupt: s.decoder.corrupt,
        rate: times.len() as f64 / elapsed,
        gap_p50_ms: pct(0.5),
        gap_p99_ms: pct(0.99),
        gap_max_ms: gaps.last().copied().unwrap_or(f64::NAN),
        stalls,
        link_losses: s.link_losses,
        board_errors: s.board_errors,
        last_board_error: snap
            .last_board_error
            .map(|e| format!("{} ({}): {}", e.code, e.detail, e.text))
            .unwrap_or_else(|| "-".into()),
    }
}

fn main() {
    // `cargo bench` passes `--bench`; `cargo test --all-targets` (CI) runs this binary without it, and a
    // two-minute zero-tolerance soak is a benchmark, not a test: run only under bench.
    if !std::env::args().any(|a| a == "--bench") {
        println!("throughput: run with `cargo bench -p softgrasp-tactile --bench throughput`");
        return;
    }
    let seconds: f64 = std::env::var("TACTILE_SOAK_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    let clock: Arc<dyn Clock> = Arc::new(WallClock::new());
    let mut rows = Vec::new();

    {
        let emu = common::Emulator::pair(common::Behaviour::default());
        let (mut t, _g) = TactileBoard::open(&emu.host_path, BoardConfig::default(), clock.clone()).unwrap();
        // Start counting at a frame boundary of the host's own delivery.
        let before = emu.record(|r| r.tactile_sent);
        let mut row = soak("Rust emulator (pty pair)", &mut t, seconds, clock.as_ref());
        let after = emu.record(|r| r.tactile_sent);
        row.sent = Some(after - before);
        rows.push(row);
    }

    let cpp = Path::new(env!("CARGO_MANIFEST_DIR")).join("../firmware/host_test.cpp");
    let bin = std::env::temp_dir().join("softgrasp_host_test_bench");
    let built = Command::new("g++")
        .args(["-std=c++11", "-O2", "-o"])
        .arg(&bin)
        .arg(&cpp)
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if built {
        let mut child = Command::new(&bin)
            .arg("board")
            .arg((seconds + 10.0).to_string())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut path = String::new();
        std::io::BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut path)
            .unwrap();
        let (mut t, _g) = TactileBoard::open(path.trim(), BoardConfig::default(), clock.clone()).unwrap();
        rows.push(soak(
            "firmware board logic (host_test, pty)",
            &mut t,
            seconds,
            clock.as_ref(),
        ));
        drop(t);
        let _ = child.kill();
        let _ = child.wait();
    } else {
        eprintln!("g++ not available: firmware row skipped");
    }

    println!("| board | seconds | frames sent | frames received | seq span | dropped | corrupt | rate (Hz) | gap p50 (ms) | gap p99 (ms) | gap max (ms) | stalls | link losses | board errors |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &rows {
        println!(
            "| {} | {:.1} | {} | {} | {} | {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {} | {} | {} |",
            r.board,
            r.seconds,
            r.sent.map(|s| s.to_string()).unwrap_or_else(|| "-".into()),
            r.received,
            r.seq_span,
            r.dropped,
            r.corrupt,
            r.rate,
            r.gap_p50_ms,
            r.gap_p99_ms,
            r.gap_max_ms,
            r.stalls,
            r.link_losses,
            r.board_errors
        );
    }
    for r in rows.iter().filter(|r| r.board_errors > 0) {
        println!("{}: last board error {}", r.board, r.last_board_error);
    }
    let lost: u64 = rows
        .iter()
        .map(|r| r.dropped + r.corrupt + (r.seq_span - r.received) + r.stalls + r.link_losses)
        .sum();
    if lost > 0 {
        eprintln!("FAIL: {lost} frames lost, stalls or link losses");
        std::process::exit(1);
    }
}
