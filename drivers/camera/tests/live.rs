//! The capture against a live source that keeps producing frames while nobody reads: an MJPEG-over-HTTP
//! server (tests/fixtures/mjpeg_server.py) whose frames carry their capture counter in their pixels and
//! whose log says when each was captured. Each frame the capture hands out for "captured after T" is
//! decoded back to its counter, so the test knows exactly when it was taken.

mod common;

use common::live::{frame_counter, monotonic, MjpegServer};
use softgrasp_camera::{Capture, CaptureConfig, Source};
use softgrasp_hal::devices::LinkState;
use softgrasp_hal::{Clock, DeviceError, WallClock};
use std::sync::Arc;
use std::time::Duration;

/// The wall clock softgrasp uses, and CLOCK_MONOTONIC at its zero (the server's frame times are on
/// CLOCK_MONOTONIC): monotonic = zero + clock.now().
fn clock() -> (Arc<WallClock>, f64) {
    let clock = Arc::new(WallClock::new());
    let zero = monotonic() - clock.now();
    (clock, zero)
}

fn open(server: &MjpegServer, clock: Arc<WallClock>, read_timeout: Duration) -> Capture {
    let config = CaptureConfig {
        read_timeout,
        backoff: Duration::from_millis(100),
        max_backoff: Duration::from_millis(400),
        ..CaptureConfig::default()
    };
    Capture::open(Source::parse(&server.url).expect("url"), clock, config).expect("open the stream")
}

#[test]
fn after_idle_gaps_every_frame_used_was_captured_after_the_request() {
    let fps = 20.0;
    let period = 1.0 / fps;
    let server = MjpegServer::start(fps);
    let (clock, zero) = clock();
    let cap = open(&server, clock.clone(), Duration::from_secs(2));
    let mut ages = Vec::new();
    // Nobody reads during the gaps: OpenCV alone would hand out a frame 9-81 frames old after them.
    for gap in [0.0, 0.0, 0.0, 0.5, 1.0, 0.0, 2.0, 4.0, 0.3] {
        std::thread::sleep(Duration::from_secs_f64(gap));
        let asked = clock.now();
        let f = cap
            .wait_frame_since(asked, Duration::from_secs(1))
            .unwrap_or_else(|e| panic!("no frame within 1 s after a {gap} s gap: {e}"));
        let used = clock.now();
        let counter = frame_counter(&f.image).expect("the frame's counter row");
        let log = server.captures_since(counter);
        let captured = log[&counter] - zero;
        println!(
            "gap {gap:.1} s: frame {counter} captured {:+.1} ms after the request, stamped {:+.1} ms, \
             {:.1} ms old when used",
            (captured - asked) * 1e3,
            (f.time - captured) * 1e3,
            (used - captured) * 1e3
        );
        assert!(
            captured >= asked,
            "after a {gap} s gap: frame {counter} was captured {:.1} ms BEFORE the request",
            (asked - captured) * 1e3
        );
        assert!(
            f.time <= captured + 1e-3,
            "the stamp {:.4} s is later than the capture {captured:.4} s",
            f.time
        );
        ages.push(used - captured);
    }
    ages.sort_by(f64::total_cmp);
    let median = ages[ages.len() / 2];
    assert!(
        median <= 2.0 * period,
        "median age at use {:.1} ms, more than 2 frame periods ({:.0} ms): {ages:?}",
        median * 1e3,
        2e3 * period
    );
    let status = cap.status();
    assert_eq!(status.link, LinkState::Connected);
    assert!(status.live);
    let fps_seen = status.fps.expect("a measured frame rate");
    assert!(
        (fps_seen - fps).abs() < 3.0,
        "measured {fps_seen:.1} fps of {fps}"
    );
    // The frames of the gaps were grabbed (and dropped by the capture, not by the link).
    assert!(status.frames as f64 > 7.0 * fps, "{status:?}");
    assert!(status.dropped < 5, "{status:?}");
}

#[test]
fn a_stream_that_dies_is_reported_lost_and_comes_back_by_itself() {
    let server = MjpegServer::start(30.0);
    let (clock, _) = clock();
    let cap = open(&server, clock.clone(), Duration::from_millis(800));
    let before = cap.next_frame().expect("a frame");
    server.cut(2.0);
    // Lost: the consumer is told so, as a link loss naming the camera.
    let t = std::time::Instant::now();
    let lost = loop {
        match cap.frame_since(clock.now()) {
            Err(e) => break e,
            Ok(_) => {
                assert!(
                    t.elapsed() < Duration::from_secs(3),
                    "the cut stream still looks alive"
                );
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    };
    assert!(lost.is_link_loss(), "{lost}");
    assert!(matches!(lost, DeviceError::Disconnected { .. }), "{lost}");
    assert!(lost.to_string().contains(&server.url), "{lost}");
    assert_ne!(cap.status().link, LinkState::Connected);
    // Back: reconnected with backoff, and the frames are new ones.
    let back = loop {
        match cap.wait_frame_since(clock.now(), Duration::from_millis(500)) {
            Ok(f) => break f,
            Err(_) => assert!(t.elapsed() < Duration::from_secs(10), "never reconnected"),
        }
    };
    assert!(
        t.elapsed() >= Duration::from_secs_f64(1.9),
        "back before the server was"
    );
    let (a, b) = (
        frame_counter(&before.image).expect("counter"),
        frame_counter(&back.image).expect("counter"),
    );
    assert!(b > a + 50, "frame {b} after the 2 s cut, {a} before");
    let status = cap.status();
    assert_eq!(status.link, LinkState::Connected);
    assert!(status.reconnects >= 1, "{status:?}");
}

#[test]
fn a_source_that_refuses_at_once_is_a_clear_error() {
    // A port nobody listens on.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .expect("bind")
        .local_addr()
        .expect("addr")
        .port();
    let url = format!("http://127.0.0.1:{port}/stream.mjpg");
    let (clock, _) = clock();
    let e = Capture::open(Source::parse(&url).expect("url"), clock, CaptureConfig::default())
        .err()
        .expect("nothing listens there")
        .to_string();
    assert!(e.contains(&url) && e.contains("cannot open"), "{e}");
}
