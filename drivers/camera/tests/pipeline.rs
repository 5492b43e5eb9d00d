//! Capture -> detection -> TargetCamera, on rendered frames; and the bad-input cases.

mod common;

use softgrasp_camera::{
    render_cubes, Capture, CaptureConfig, CubeCamera, CubeSet, Detector, RenderOptions, RenderedCamera,
    Source,
};
use softgrasp_hal::devices::{CameraObservation, CubeDetection};
use softgrasp_hal::{DeviceError, Pose, SimClock, TargetCamera};
use std::sync::Arc;
use std::time::Duration;

fn write(path: &std::path::Path, img: &opencv::core::Mat) {
    opencv::imgcodecs::imwrite(path.to_str().expect("utf8"), img, &opencv::core::Vector::new())
        .expect("write");
}

#[test]
fn image_sequence_through_cube_camera_then_reports_the_end() {
    let intr = common::camera();
    let set = common::cubes();
    let dir = tempfile::tempdir().expect("tempdir");
    let hand = Pose::new([-0.08, 0.02, 0.8], [0.5, 0.6, 0.1]);
    let target = Pose::new([0.1, -0.03, 0.78], [-0.4, 0.9, 0.3]);
    let target2 = Pose::new([0.0, 0.08, 0.82], [1.2, -0.3, 0.4]);
    let scene = [
        (set.get(0).expect("hand").clone(), hand),
        (set.get(1).expect("target").clone(), target),
        (set.get(2).expect("target2").clone(), target2),
    ];
    for i in 0..3 {
        write(
            &dir.path().join(format!("f{i:03}.png")),
            &render_cubes(&intr, &scene, 640, 480, i + 1).expect("render"),
        );
    }
    let clock = Arc::new(SimClock::new());
    clock.advance(1.5);
    let pattern = dir.path().join("f%03d.png").display().to_string();
    let source = Source::parse(&pattern).expect("source");
    assert!(matches!(source, Source::Sequence(_)));
    let cap = Capture::open(source, clock.clone(), config(2000, 5000)).expect("open");
    let mut cam = CubeCamera::new(Arc::new(cap), Detector::new(&intr, &set).expect("detector"), true);
    for _ in 0..3 {
        let obs: CameraObservation = cam.observe().expect("observe");
        assert_eq!(obs.time, 1.5);
        assert_eq!(obs.frame.as_ref().map(|f| (f.width, f.height)), Some((640, 480)));
        for (id, truth) in [(0, hand), (1, target), (2, target2)] {
            let c: &CubeDetection = obs.cube(id).unwrap_or_else(|| panic!("cube {id} not found"));
            let (dp, da) = (
                c.pose.distance_to(&truth) * 1000.0,
                c.pose.angle_to(&truth).to_degrees(),
            );
            println!("cube {id}: {dp:.2} mm {da:.2} deg, {:.3} px", c.reprojection_px);
            assert!(dp < 10.0 && da < 3.0, "cube {id}: {dp:.2} mm {da:.2} deg");
        }
    }
    let err = cam.observe().expect_err("end of sequence");
    assert!(matches!(err, DeviceError::Disconnected { .. }), "{err}");
    assert!(
        err.to_string().contains("stopped delivering frames") && err.to_string().contains("after 3 frames"),
        "{err}"
    );
}

/// Capture settings with these read and open timeouts (ms).
fn config(read_ms: u64, open_ms: u64) -> CaptureConfig {
    CaptureConfig {
        read_timeout: Duration::from_millis(read_ms),
        open_timeout: Duration::from_millis(open_ms),
        ..CaptureConfig::default()
    }
}

#[test]
fn missing_sources_are_clear_errors() {
    let clock: Arc<SimClock> = Arc::new(SimClock::new());
    let e = Source::parse("/no/such/video.avi")
        .expect_err("missing file")
        .to_string();
    assert!(
        e.contains("/no/such/video.avi") && e.contains("no such video file"),
        "{e}"
    );
    let e = Source::parse("/dev/videoX").expect_err("bad device").to_string();
    assert!(e.contains("expected /dev/videoN"), "{e}");
    let e = Capture::open(Source::Device(57), clock, config(500, 5000))
        .err()
        .expect("no device 57")
        .to_string();
    assert!(e.contains("/dev/video57") && e.contains("cannot open"), "{e}");
}

#[test]
fn unreadable_image_is_a_clear_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("garbage.png");
    std::fs::write(&p, b"not a png").expect("write");
    let e = softgrasp_camera::detect::read_image(&p)
        .expect_err("garbage")
        .to_string();
    assert!(e.contains("garbage.png") && e.contains("not an image"), "{e}");
    let e = softgrasp_camera::detect::read_image(&dir.path().join("none.png"))
        .expect_err("missing")
        .to_string();
    assert!(e.contains("no such file"), "{e}");
}

/// A pose source like the simulator's camera: fixed true poses.
struct Truth(Vec<CubeDetection>);
impl TargetCamera for Truth {
    fn observe(&mut self) -> Result<CameraObservation, DeviceError> {
        Ok(CameraObservation {
            time: 2.0,
            cubes: self.0.clone(),
            frame: None,
        })
    }
    fn describe(&self) -> String {
        "truth".into()
    }
}

#[test]
fn rendered_camera_detects_what_the_pose_source_reports() {
    let intr = common::camera();
    let set: CubeSet = common::cubes();
    let hand = Pose::new([0.05, 0.0, 0.8], [0.3, -0.7, 0.2]);
    let target = Pose::new([-0.07, 0.04, 0.75], [2.0, 0.4, -0.3]);
    let src = Truth(vec![
        CubeDetection {
            id: 0,
            pose: hand,
            reprojection_px: 0.0,
            image_box: None,
            alternative: None,
        },
        CubeDetection {
            id: 1,
            pose: target,
            reprojection_px: 0.0,
            image_box: None,
            alternative: None,
        },
        CubeDetection {
            id: 99,
            pose: target,
            reprojection_px: 0.0,
            image_box: None,
            alternative: None,
        },
    ]);
    let mut cam = RenderedCamera::new(
        Box::new(src),
        &intr,
        Detector::new(&intr, &set).expect("det"),
        RenderOptions::default(),
        3,
    )
    .expect("rendered camera");
    let obs = cam.observe().expect("observe");
    assert_eq!(obs.time, 2.0);
    assert!(obs.frame.is_some());
    assert!(
        obs.cube(99).is_none(),
        "a cube without a description cannot be seen"
    );
    for (id, truth) in [(0, hand), (1, target)] {
        let c = obs.cube(id).unwrap_or_else(|| panic!("cube {id}"));
        assert!(
            c.pose.distance_to(&truth) < 0.01 && c.pose.angle_to(&truth) < 3f64.to_radians(),
            "cube {id}"
        );
        // Where its markers lie in the image, for the TUI's outline: inside the frame, and around the
        // pinhole projection of the cube's centre.
        let [x0, y0, x1, y1] = c
            .image_box
            .unwrap_or_else(|| panic!("cube {id} has no image box"));
        assert!(
            0.0 <= x0 && x0 < x1 && x1 < 640.0 && 0.0 <= y0 && y0 < y1 && y1 < 480.0,
            "{:?}",
            c.image_box
        );
        let k = &intr.camera_matrix;
        let (fx, fy, cx, cy) = (k[0][0], k[1][1], k[0][2], k[1][2]);
        let [x, y, z] = truth.position;
        let (u, v) = (fx * x / z + cx, fy * y / z + cy);
        let margin = 0.05 * fx / z; // 5 cm at the cube's distance
        assert!(
            x0 - margin < u && u < x1 + margin && y0 - margin < v && v < y1 + margin,
            "cube {id}: centre at ({u:.0}, {v:.0}) px, box {:?}",
            c.image_box
        );
    }
}

/// A stream URL whose server accepts the connection and then says nothing: the open is reported within
/// its timeout instead of hanging the engine.
#[test]
fn a_silent_stream_is_reported_within_the_open_timeout() {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let port = listener.local_addr().expect("addr").port();
    // Hold every connection open without a byte of answer.
    std::thread::spawn(move || {
        let mut held = Vec::new();
        for s in listener.incoming().flatten() {
            held.push(s);
        }
    });
    let url = format!("http://127.0.0.1:{port}/stream.mjpg");
    let source = Source::parse(&url).expect("url");
    assert!(matches!(source, Source::Url(_)));
    let t = std::time::Instant::now();
    let e = Capture::open(source, Arc::new(SimClock::new()), config(500, 1500))
        .err()
        .expect("a silent server cannot open")
        .to_string();
    // Not before the open timeout; the upper bound only catches "hung" (a loaded machine is slow).
    assert!(
        t.elapsed() >= Duration::from_millis(1500) && t.elapsed() < Duration::from_secs(15),
        "took {:?}",
        t.elapsed()
    );
    assert!(
        e.contains(&url) && e.contains("did not open within 1500 ms"),
        "{e}"
    );
}
