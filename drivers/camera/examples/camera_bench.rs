//! The Rust side of `bench/camera_compare.py bench` (which runs OpenCV's Python bindings beside it):
//!
//!   camera_bench render OUT.png         the bench scene: hand cube and two target cubes at ~80 cm, 640x480
//!   camera_bench detect IMAGE RUNS      time marker detection and markers + cube poses; JSON on stdout
//!   camera_bench latency VIDEO FRAMES   write an MJPG video of the scene, then time CubeCamera on it:
//!                                       capture (read + decode) and detection per frame; JSON on stdout
//!
//! Build in release mode: `cargo build --release -p softgrasp-camera --example camera_bench`.

use opencv::core::Size;
use opencv::prelude::*;
use opencv::videoio::{VideoWriter, VideoWriterTrait};
use softgrasp_camera::{detect::read_image, render_cubes, CubeSet, Detector, Intrinsics};
use softgrasp_hal::Pose;
use std::process::ExitCode;
use std::time::Instant;

fn camera() -> Intrinsics {
    Intrinsics::pinhole(640, 480, 320.0 / 30f64.to_radians().tan())
}

fn scene(set: &CubeSet, i: u64) -> Result<opencv::core::Mat, String> {
    let wobble = 0.01 * (i as f64 * 0.3).sin();
    let cubes = [
        (0, Pose::new([-0.08 + wobble, 0.02, 0.8], [0.5, 0.6, 0.1])),
        (1, Pose::new([0.1, -0.03, 0.78], [-0.4, 0.9, 0.3])),
        (2, Pose::new([0.0, 0.08, 0.82], [1.2, -0.3, 0.4])),
    ];
    let mut list = Vec::new();
    for (id, p) in cubes {
        list.push((set.get(id).ok_or(format!("no cube {id}"))?.clone(), p));
    }
    render_cubes(&camera(), &list, 640, 480, i + 1).map_err(|e| e.to_string())
}

/// Bench-only overrides of the detector's parameters, to try others without a rebuild:
/// SOFTGRASP_BENCH_WINDOWS=min,max,step, SOFTGRASP_BENCH_PERIMETER=rate and SOFTGRASP_BENCH_DISTANCE=rate
/// (OpenCV's minMarkerDistanceRate).
fn tune(det: &mut Detector) -> Result<(), String> {
    if let Ok(w) = std::env::var("SOFTGRASP_BENCH_WINDOWS") {
        let v: Vec<i32> = w.split(',').filter_map(|x| x.trim().parse().ok()).collect();
        let [min, max, step] = v[..] else {
            return Err(format!("SOFTGRASP_BENCH_WINDOWS={w}: expected min,max,step"));
        };
        let p = det.params_mut();
        p.set_adaptive_thresh_win_size_min(min);
        p.set_adaptive_thresh_win_size_max(max);
        p.set_adaptive_thresh_win_size_step(step);
    }
    if let Ok(r) = std::env::var("SOFTGRASP_BENCH_PERIMETER") {
        let rate: f64 = r
            .parse()
            .map_err(|_| format!("SOFTGRASP_BENCH_PERIMETER={r}: not a number"))?;
        det.params_mut().set_min_marker_perimeter_rate(rate);
    }
    if let Ok(r) = std::env::var("SOFTGRASP_BENCH_DISTANCE") {
        let rate: f64 = r
            .parse()
            .map_err(|_| format!("SOFTGRASP_BENCH_DISTANCE={r}: not a number"))?;
        det.params_mut().set_min_marker_distance_rate(rate);
    }
    Ok(())
}

/// The clock the detection runs are timed on: wall time, or with SOFTGRASP_BENCH_CLOCK=cpu this
/// thread's CPU time (on a shared machine a run's wall time is mostly whether it got a core; its CPU
/// time is the work, give or take the caches other processes share).
struct Clock {
    cpu: bool,
}

impl Clock {
    fn from_env() -> Clock {
        Clock {
            cpu: std::env::var("SOFTGRASP_BENCH_CLOCK").is_ok_and(|c| c == "cpu"),
        }
    }

    /// Now, milliseconds on this clock.
    fn now_ms(&self) -> f64 {
        if self.cpu {
            let mut ts = libc::timespec {
                tv_sec: 0,
                tv_nsec: 0,
            };
            // SAFETY: clock_gettime writes one timespec through a valid pointer; the thread CPU-time
            // clock exists on every Linux (a failure leaves ts zero and the run reads as 0 ms).
            unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
            ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 * 1e-6
        } else {
            START.with(|s| s.elapsed().as_secs_f64() * 1e3)
        }
    }
}

thread_local! {
    static START: Instant = Instant::now();
}

fn stats(ms: &mut [f64]) -> (f64, f64, f64) {
    ms.sort_by(|a, b| a.total_cmp(b));
    let n = ms.len();
    let median = if n % 2 == 1 {
        ms[n / 2]
    } else {
        (ms[n / 2 - 1] + ms[n / 2]) / 2.0
    };
    let p90 = ms[((n - 1) as f64 * 0.9).round() as usize];
    (median, p90, ms.iter().sum::<f64>() / n as f64)
}

fn run(args: &[String]) -> Result<(), String> {
    // OpenCV's threads, as camera_compare.py sets them for every pipeline (-1: OpenCV's default).
    if let Ok(t) = std::env::var("SOFTGRASP_BENCH_THREADS") {
        let n: i32 = t
            .parse()
            .map_err(|_| format!("SOFTGRASP_BENCH_THREADS={t}: not a number"))?;
        opencv::core::set_num_threads(n).map_err(|e| e.to_string())?;
    }
    // As the softgrasp binary does at start (softgrasp_camera::heap); SOFTGRASP_BENCH_DEFAULT_HEAP=1
    // times glibc's defaults instead.
    let heap_tuned = std::env::var_os("SOFTGRASP_BENCH_DEFAULT_HEAP").is_none()
        && softgrasp_camera::heap::keep_freed_memory_for_reuse();
    let set = CubeSet::builtin();
    let intr = camera();
    match args.first().map(String::as_str) {
        Some("render") => {
            let out = args.get(1).ok_or("render OUT.png")?;
            let img = scene(&set, 0)?;
            softgrasp_camera::detect::save_image(std::path::Path::new(out), &img).map_err(|e| e.to_string())
        }
        Some("detect") => {
            let image = args.get(1).ok_or("detect IMAGE RUNS")?;
            let runs: usize = args.get(2).and_then(|r| r.parse().ok()).unwrap_or(200).max(1);
            let bgr = read_image(std::path::Path::new(image)).map_err(|e| e.to_string())?;
            // Grey in, as the Python side is timed (its cvtColor is outside the timing too).
            let img = softgrasp_camera::detect::to_gray(&bgr).map_err(|e| e.to_string())?;
            let mut det = Detector::new(&intr, &set).map_err(|e| e.to_string())?;
            tune(&mut det)?;
            for _ in 0..5 {
                det.detect(&img).map_err(|e| e.to_string())?;
            }
            // Candidates and decoding alone (no corner refinement at all), to split the time.
            let mut plain = Detector::new(&intr, &set).map_err(|e| e.to_string())?;
            tune(&mut plain)?;
            plain.set_edge_refinement(false);
            plain
                .params_mut()
                .set_corner_refinement_method(opencv::aruco::CORNER_REFINE_NONE);
            let plain_markers = plain.detect_markers(&img).map_err(|e| e.to_string())?.len();
            let params = {
                let p = det.params_mut();
                serde_json::json!({
                    "adaptiveThreshWinSizeMin": p.adaptive_thresh_win_size_min(),
                    "adaptiveThreshWinSizeMax": p.adaptive_thresh_win_size_max(),
                    "adaptiveThreshWinSizeStep": p.adaptive_thresh_win_size_step(),
                    "minMarkerPerimeterRate": p.min_marker_perimeter_rate(),
                    "minMarkerDistanceRate": p.min_marker_distance_rate(),
                    "cornerRefinementMethod": p.corner_refinement_method(),
                })
            };
            let mut plain_ms = Vec::with_capacity(runs);
            let mut markers_ms = Vec::with_capacity(runs);
            let mut full_ms = Vec::with_capacity(runs);
            let mut markers = 0;
            let mut cubes = 0;
            let clock = Clock::from_env();
            // Interleaved, so both see the same machine load.
            for _ in 0..runs {
                let t = clock.now_ms();
                plain.detect_markers(&img).map_err(|e| e.to_string())?;
                plain_ms.push(clock.now_ms() - t);
                let t = clock.now_ms();
                markers = det.detect_markers(&img).map_err(|e| e.to_string())?.len();
                markers_ms.push(clock.now_ms() - t);
                let t = clock.now_ms();
                cubes = det.detect(&img).map_err(|e| e.to_string())?.cubes.len();
                full_ms.push(clock.now_ms() - t);
            }
            // The raw times too: camera_compare.py pools several short runs of every pipeline taken in
            // turn, so that all of them see the same (shared, loaded) machine.
            let samples = serde_json::json!({
                "plain": plain_ms.clone(), "markers": markers_ms.clone(), "full": full_ms.clone(),
            });
            let (m_med, m_p90, m_mean) = stats(&mut markers_ms);
            let (f_med, f_p90, f_mean) = stats(&mut full_ms);
            let (p_med, p_p90, p_mean) = stats(&mut plain_ms);
            println!(
                "{}",
                serde_json::json!({
                    "opencv_version": format!("{}.{}.{}", opencv::core::CV_VERSION_MAJOR, opencv::core::CV_VERSION_MINOR,
                        opencv::core::CV_VERSION_REVISION),
                    "runs": runs, "markers": markers, "cubes": cubes, "params": params, "heap_tuned": heap_tuned,
                    "plain_markers": plain_markers, "samples_ms": samples,
                    "markers_median_ms": m_med, "markers_p90_ms": m_p90, "markers_mean_ms": m_mean,
                    "plain_median_ms": p_med, "plain_p90_ms": p_p90, "plain_mean_ms": p_mean,
                    "median_ms": f_med, "p90_ms": f_p90, "mean_ms": f_mean,
                })
            );
            Ok(())
        }
        Some("latency") => {
            let video = args.get(1).ok_or("latency VIDEO FRAMES")?;
            let frames: u64 = args.get(2).and_then(|r| r.parse().ok()).unwrap_or(100).max(2);
            let fourcc = VideoWriter::fourcc('M', 'J', 'P', 'G').map_err(|e| e.to_string())?;
            let mut writer = VideoWriter::new(video, fourcc, 30.0, Size::new(640, 480), true)
                .map_err(|e| e.to_string())?;
            if !writer.is_opened().map_err(|e| e.to_string())? {
                return Err(format!("cannot write {video} (MJPG)"));
            }
            for i in 0..frames {
                writer.write(&scene(&set, i)?).map_err(|e| e.to_string())?;
            }
            writer.release().map_err(|e| e.to_string())?;
            let clock = std::sync::Arc::new(softgrasp_hal::WallClock::new());
            let source = softgrasp_camera::Source::parse(video).map_err(|e| e.to_string())?;
            let config = softgrasp_camera::CaptureConfig {
                read_timeout: std::time::Duration::from_secs(2),
                open_timeout: std::time::Duration::from_secs(5),
                ..Default::default()
            };
            let cap = softgrasp_camera::Capture::open(source, clock, config).map_err(|e| e.to_string())?;
            let det = Detector::new(&intr, &set).map_err(|e| e.to_string())?;
            let (mut cap_ms, mut det_ms, mut total_ms) = (Vec::new(), Vec::new(), Vec::new());
            let mut found = 0;
            for _ in 0..frames {
                let t0 = Instant::now();
                let frame = cap.next_frame().map_err(|e| e.to_string())?;
                let t1 = Instant::now();
                found += det.detect(&frame.image).map_err(|e| e.to_string())?.cubes.len();
                let t2 = Instant::now();
                cap_ms.push((t1 - t0).as_secs_f64() * 1e3);
                det_ms.push((t2 - t1).as_secs_f64() * 1e3);
                total_ms.push((t2 - t0).as_secs_f64() * 1e3);
            }
            let (c_med, c_p90, _) = stats(&mut cap_ms);
            let (d_med, d_p90, _) = stats(&mut det_ms);
            let (t_med, t_p90, _) = stats(&mut total_ms);
            println!(
                "{}",
                serde_json::json!({
                    "frames": frames, "cubes_found_per_frame": found as f64 / frames as f64,
                    "capture_median_ms": c_med, "capture_p90_ms": c_p90,
                    "detect_median_ms": d_med, "detect_p90_ms": d_p90,
                    "total_median_ms": t_med, "total_p90_ms": t_p90,
                })
            );
            Ok(())
        }
        _ => Err("usage: camera_bench render OUT.png | detect IMAGE RUNS | latency VIDEO FRAMES".into()),
    }
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("camera_bench: {e}");
            ExitCode::FAILURE
        }
    }
}
