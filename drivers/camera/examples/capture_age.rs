//! How old is the frame an observation uses? A live MJPEG-over-HTTP camera (tests/fixtures/mjpeg_server.py,
//! each frame's capture counter in its pixels, its capture time in the server's log) is read after idle
//! gaps of 0 to 4 s, once the way OpenCV reads it (one `read` per observation) and once through
//! softgrasp's capture (grabbed continuously, "a frame captured after the request"). Prints a table per
//! frame rate: whether the frame used was captured after the request, how long the request waited, and
//! the frame's age when used.
//!
//! Run (release, on an otherwise idle machine; the venv from scripts/install-deps.sh):
//!   cargo run --release -p softgrasp-camera --example capture_age -- [REPEATS]

#[path = "../tests/common/live.rs"]
mod live;

use live::{frame_counter, monotonic, MjpegServer};
use opencv::core::Mat;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};
use softgrasp_camera::{Capture, CaptureConfig, Source};
use softgrasp_hal::{Clock, WallClock};
use std::sync::Arc;
use std::time::Duration;

const GAPS: [f64; 5] = [0.0, 0.5, 1.0, 2.0, 4.0];

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), String> {
    let repeats: usize = std::env::args()
        .nth(1)
        .and_then(|r| r.parse().ok())
        .unwrap_or(5)
        .max(1);
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "load average at start: {}",
        load.split_whitespace().take(3).collect::<Vec<_>>().join(" ")
    );
    println!(
        "| fps | idle gap | OpenCV read: frames behind (median) | softgrasp: captured after the request | \
         wait after the request, median / max | age at use, median / max (frame periods) |"
    );
    println!("|---|---|---|---|---|---|");
    for fps in [20.0, 30.0] {
        let period = 1.0 / fps;
        let server = MjpegServer::start(fps);
        // One `read` per observation, as OpenCV is used.
        let mut plain =
            VideoCapture::from_file(&server.url, videoio::CAP_FFMPEG).map_err(|e| e.to_string())?;
        let mut behind = vec![Vec::new(); GAPS.len()];
        for _ in 0..repeats {
            for (g, gap) in GAPS.iter().enumerate() {
                std::thread::sleep(Duration::from_secs_f64(*gap));
                let mut img = Mat::default();
                plain.read(&mut img).map_err(|e| e.to_string())?;
                let Some(n) = frame_counter(&img) else {
                    let _ = opencv::imgcodecs::imwrite_def("/tmp/capture_age_bad.png", &img);
                    return Err(format!(
                        "no counter in a {}x{} frame read by OpenCV",
                        img.cols(),
                        img.rows()
                    ));
                };
                let newest = *server.captures_since(n).keys().last().ok_or("empty log")?;
                behind[g].push((newest - n) as f64);
            }
        }
        drop(plain);
        let clock = Arc::new(WallClock::new());
        let zero = monotonic() - clock.now();
        let cap = Capture::open(
            Source::parse(&server.url).map_err(|e| e.to_string())?,
            clock.clone(),
            CaptureConfig::default(),
        )
        .map_err(|e| e.to_string())?;
        for (g, gap) in GAPS.iter().enumerate() {
            let (mut after, mut waits, mut ages) = (0, Vec::new(), Vec::new());
            for _ in 0..repeats {
                std::thread::sleep(Duration::from_secs_f64(*gap));
                let asked = clock.now();
                let f = cap
                    .wait_frame_since(asked, Duration::from_secs(2))
                    .map_err(|e| e.to_string())?;
                let used = clock.now();
                let n = frame_counter(&f.image).ok_or("no counter in a frame")?;
                let captured = server.captures_since(n)[&n] - zero;
                after += usize::from(captured >= asked);
                waits.push((used - asked) * 1e3);
                ages.push((used - captured) / period);
            }
            let max = |v: &[f64]| v.iter().copied().fold(f64::NAN, f64::max);
            let (wmax, amax) = (max(&waits), max(&ages));
            println!(
                "| {fps:.0} | {gap:.1} s | {:.0} | {after} / {repeats} | {:.0} / {wmax:.0} ms | {:.2} / {amax:.2} |",
                median(&mut behind[g]),
                median(&mut waits),
                median(&mut ages),
            );
        }
    }
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "load average at end: {}",
        load.split_whitespace().take(3).collect::<Vec<_>>().join(" ")
    );
    Ok(())
}
