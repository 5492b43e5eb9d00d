//! The simulator mode that runs the whole pipeline on real detection (`--camera sim-render`): the
//! simulator's true cube poses are drawn as camera images ([`crate::render`]) and detected again with
//! OpenCV ([`crate::detect`]), so the engine sees what a detector makes of a picture, not the
//! simulator's ideal pose plus Gaussian noise.

use softgrasp_camera::calibrate::{
    calibrate, render_board_view_with, Calibration, CharucoSpec, HANDHELD_BOARD_POSES,
};
use softgrasp_camera::camera::{RenderedCamera, SceneRenderer};
use softgrasp_camera::error::Result;
use softgrasp_camera::{CubeSet, Detector, Intrinsics, RenderOptions};
use softgrasp_hal::devices::{CameraObservation, CubeDetection, HAND_CUBE_ID};
use softgrasp_hal::{DeviceError, TargetCamera};
use softgrasp_sim::{CameraConfig, SimHandle};

/// The simulator camera's lens: square pixels, principal point at the image centre, the focal length of
/// its horizontal field of view, and the image model's lens distortion. The simulator projects with
/// `u = w/2 + f x/z` (pixel edges at integers), so the principal point is `w/2`, not OpenCV's
/// pixel-centre `(w-1)/2`. Only the renderer uses it: the detector gets [`sim_intrinsics`].
pub fn sim_lens(camera: &CameraConfig) -> Intrinsics {
    let f = camera.focal_px();
    let mut intr = Intrinsics::pinhole(camera.width, camera.height, f);
    intr.camera_matrix[0][2] = 0.5 * camera.width as f64;
    intr.camera_matrix[1][2] = 0.5 * camera.height as f64;
    intr.distortion = camera.image.distortion.to_vec();
    intr
}

/// The webcam faults of the simulator's image model as the renderer's options.
pub fn sim_render_options(camera: &CameraConfig) -> RenderOptions {
    let m = &camera.image;
    RenderOptions {
        blur_sigma_px: m.defocus_px,
        noise_sigma: m.noise,
        vignetting: m.vignetting,
        light_gradient: m.light_gradient,
        exposure_jitter: m.exposure_jitter,
        jpeg_quality: (m.jpeg_quality > 0).then_some(m.jpeg_quality),
        ..RenderOptions::default()
    }
}

/// The intrinsics the simulator camera's detector uses: a ChArUco calibration ([`calibrate`]) of board
/// views rendered through the simulated webcam (its lens and faults), as a user calibrates a real one
/// with `softgrasp camera calibrate`. So the detector carries the calibration's errors, not the lens's
/// true parameters. `seed` fixes the views' noise.
pub fn sim_calibration(camera: &CameraConfig, seed: u64) -> Result<Calibration> {
    let lens = sim_lens(camera);
    let options = sim_render_options(camera);
    let spec = CharucoSpec::default();
    let mut views = Vec::with_capacity(HANDHELD_BOARD_POSES.len());
    for (i, (p, r)) in HANDHELD_BOARD_POSES.iter().enumerate() {
        let pose = softgrasp_hal::Pose::new(*p, *r);
        let seed = seed.wrapping_mul(1_000_003).wrapping_add(i as u64 + 1);
        let img = render_board_view_with(&spec, &lens, &pose, &options, seed)?;
        views.push((format!("board view {}", i + 1), img));
    }
    calibrate(&spec, &views)
}

/// The intrinsics of the simulator camera's detector ([`sim_calibration`]).
pub fn sim_intrinsics(camera: &CameraConfig, seed: u64) -> Result<Intrinsics> {
    Ok(sim_calibration(camera, seed)?.intrinsics)
}

/// True poses of the cubes the simulated camera can see (in view, near enough, a marked face toward
/// the camera, not behind the arm), without the simulator's detection noise: the noise comes from the
/// rendering and the detector instead.
pub struct SimTruthCamera {
    handle: SimHandle,
}

impl SimTruthCamera {
    pub fn new(handle: SimHandle) -> SimTruthCamera {
        SimTruthCamera { handle }
    }
}

impl TargetCamera for SimTruthCamera {
    fn observe(&mut self) -> std::result::Result<CameraObservation, DeviceError> {
        let time = self.handle.now();
        let mut cubes = Vec::new();
        let hand = (HAND_CUBE_ID, self.handle.hand_cube_in_camera());
        for (id, pose) in std::iter::once(hand).chain(self.handle.target_cubes()) {
            if self.handle.cube_visible(id) {
                cubes.push(CubeDetection {
                    id,
                    pose,
                    reprojection_px: 0.0,
                    image_box: None,
                    alternative: None,
                });
            }
        }
        Ok(CameraObservation {
            time,
            cubes,
            frame: None,
        })
    }
    fn describe(&self) -> String {
        "simulator-truth".into()
    }
}

/// The cubes as the simulator has them: each file's markers and layout at the simulator's cube edge
/// (`camera.cube_edge`, 4 cm by default; the shipped files describe the printed 6 cm cubes). The
/// simulator's occlusion and touch use its own edge, so the picture must show that size, and the
/// detector must look for it, or every detected pose would be a cube the simulator does not have.
pub fn sim_cubes(camera: &CameraConfig, cubes: &CubeSet) -> CubeSet {
    let mut out = cubes.clone();
    for c in &mut out.cubes {
        *c = c.scaled_to(camera.cube_edge);
    }
    out
}

/// `--camera sim-render`: the simulator's scene rendered through its webcam model ([`sim_lens`],
/// [`sim_render_options`]), detected at `intrinsics` (from [`sim_intrinsics`]: computed once, as a
/// calibration is made once for a camera) with the cubes of `cubes` at the simulator's cube edge
/// ([`sim_cubes`]). `seed` fixes the image noise (same seed, same run).
pub fn sim_render_camera(
    handle: SimHandle,
    cubes: &CubeSet,
    intrinsics: &Intrinsics,
    seed: u64,
) -> Result<RenderedCamera> {
    let camera = handle.config().camera;
    let detector = Detector::new(intrinsics, &sim_cubes(&camera, cubes))?;
    RenderedCamera::new(
        Box::new(SimTruthCamera::new(handle)),
        &sim_lens(&camera),
        detector,
        sim_render_options(&camera),
        seed,
    )
}

/// Which simulated world a stream shows: set once for a run, swapped for each world an evaluation
/// builds (the stream keeps going; frames drawn before a swap are older than anything asked for after
/// it, so the stamps keep them out).
#[derive(Clone, Default)]
pub struct StreamScene(std::sync::Arc<std::sync::Mutex<Option<SimHandle>>>);

impl StreamScene {
    pub fn new(handle: SimHandle) -> StreamScene {
        let scene = StreamScene::default();
        scene.show(handle);
        scene
    }

    pub fn show(&self, handle: SimHandle) {
        *self.0.lock().unwrap_or_else(|p| p.into_inner()) = Some(handle);
    }

    fn current(&self) -> Option<SimHandle> {
        self.0.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

/// The simulator's scene served as a live MJPEG stream (`--camera sim-stream`, `--sim-stream-listen`):
/// drawn as `--camera sim-render` draws it, `fps` frames a second in wall time, at
/// `http://LISTEN/stream.mjpg`. `seed` fixes the image noise.
pub fn sim_stream(
    scene: StreamScene,
    camera: &CameraConfig,
    cubes: &CubeSet,
    listen: &str,
    fps: f64,
    seed: u64,
) -> Result<softgrasp_camera::stream::MjpegServer> {
    let lens = sim_lens(camera);
    // The stream's own JPEG is the compression; the model's would be a second one.
    let options = RenderOptions {
        jpeg_quality: None,
        ..sim_render_options(camera)
    };
    let cubes = sim_cubes(camera, cubes);
    let mut drawn: Option<(SimHandle, SceneRenderer)> = None;
    let mut seed = seed;
    let produce = move || -> std::result::Result<opencv::core::Mat, String> {
        let handle = scene.current().ok_or("no simulated world to show yet")?;
        // A new world (an evaluation's next trial): a renderer of its own.
        if !drawn.as_ref().is_some_and(|(h, _)| h.same_world(&handle)) {
            seed = seed.wrapping_add(1_000_003);
            let r = SceneRenderer::new(
                Box::new(SimTruthCamera::new(handle.clone())),
                &lens,
                cubes.clone(),
                options.clone(),
                seed,
            )
            .map_err(|e| e.to_string())?;
            drawn = Some((handle, r));
        }
        let (_, renderer) = drawn.as_mut().ok_or("no renderer")?;
        renderer.render().map(|(img, _)| img).map_err(|e| e.to_string())
    };
    softgrasp_camera::stream::MjpegServer::start(listen, fps, Box::new(produce))
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::prelude::*;

    /// Pixels of `points` (camera frame, metres) through `intr`, distortion included (OpenCV's own
    /// projection).
    fn project(intr: &Intrinsics, points: &[[f64; 3]]) -> Vec<[f64; 2]> {
        use opencv::core::{Point3d, Vector};
        let obj: Vector<Point3d> = points.iter().map(|p| Point3d::new(p[0], p[1], p[2])).collect();
        let zero = opencv::core::Mat::from_slice(&[0.0f64; 3])
            .expect("zero")
            .try_clone()
            .expect("zero");
        let mut px: Vector<opencv::core::Point2d> = Vector::new();
        opencv::calib3d::project_points_def(
            &obj,
            &zero,
            &zero,
            &intr.camera_mat().expect("K"),
            &intr.distortion_mat().expect("D"),
            &mut px,
        )
        .expect("project");
        px.iter().map(|p| [p.x, p.y]).collect()
    }

    /// The detector's intrinsics come from a ChArUco calibration on board views rendered through the
    /// simulated webcam, not from its lens: close to the lens over the whole image (where cubes are
    /// seen), with the calibration's own small errors.
    #[test]
    fn the_detector_gets_a_calibration_of_the_simulated_webcam_that_matches_its_lens() {
        let mut camera = softgrasp_sim::SimConfig::default().camera;
        camera.image = softgrasp_sim::ImageModel::webcam();
        let cal = sim_calibration(&camera, 1).expect("calibration");
        assert!(
            cal.views.len() >= 12,
            "views used: {:?}, skipped {:?}",
            cal.views,
            cal.skipped
        );
        assert!(cal.rms_px < 0.5, "RMS {} px", cal.rms_px);
        let lens = sim_lens(&camera);
        // Points over the image at 0.5-0.9 m (the workspace's distance), out to 90 % of the half-field.
        let (hx, hy) = (
            0.9 * 0.5 * camera.width as f64 / camera.focal_px(),
            0.9 * 0.5 * camera.height as f64 / camera.focal_px(),
        );
        let mut points = Vec::new();
        for z in [0.5, 0.7, 0.9] {
            for i in 0..9 {
                for j in 0..7 {
                    let (u, v) = (-hx + 2.0 * hx * i as f64 / 8.0, -hy + 2.0 * hy * j as f64 / 6.0);
                    points.push([u * z, v * z, z]);
                }
            }
        }
        let truth = project(&lens, &points);
        let calibrated = project(&cal.intrinsics, &points);
        let mut off: Vec<f64> = truth
            .iter()
            .zip(&calibrated)
            .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
            .collect();
        off.sort_by(f64::total_cmp);
        let (median, max) = (off[off.len() / 2], off[off.len() - 1]);
        // A calibration's principal point and its radial terms are its least certain parts: they move
        // with the views' noise alone (seed 1, 20 of 24 views used: 1.3 px off at the median, 5.5 px at the
        // corner of the grid), as with a real calibration of this RMS (0.1 px). A consistent warp of this
        // size is what the calibration-free learning absorbs.
        assert!(
            median < 2.5 && max < 7.0,
            "calibration vs lens: median {median:.3} px, max {max:.3} px"
        );
        let k = &cal.intrinsics;
        assert!((k.fx() / lens.fx() - 1.0).abs() < 0.005 && (k.fy() / lens.fy() - 1.0).abs() < 0.005);
        assert!((k.cx() - lens.cx()).abs() < 3.0 && (k.cy() - lens.cy()).abs() < 3.0);
        // And it is a real estimate, not the lens handed over.
        assert!(cal.intrinsics.distortion != lens.distortion);
        // Without the calibration's distortion the same points are pixels off at the edges: the lens
        // does distort, and the detector must know it.
        let mut undistorted = cal.intrinsics.clone();
        undistorted.distortion = vec![0.0; 5];
        let pinhole = project(&undistorted, &points);
        let worst = truth
            .iter()
            .zip(&pinhole)
            .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
            .fold(0.0, f64::max);
        assert!(
            worst > 3.0,
            "the webcam's lens moves the image's edges by only {worst:.2} px"
        );
    }

    /// `--camera sim-render` draws the simulator's cubes at the simulator's own edge (4 cm; the shipped
    /// files describe the printed 6 cm cubes) and detects them at that size: the detected hand cube is where
    /// the simulator has it, and the same picture read with the files' 6 cm cubes comes out 1.5 times as far.
    #[test]
    fn sim_render_draws_and_detects_the_simulators_cube_size() {
        use softgrasp_hal::joints::JointAngles;
        let (_engine, handle) = softgrasp_eval::sim_engine(&softgrasp_sim::SimConfig::default(), 1);
        let config = handle.config();
        assert!(
            (config.camera.cube_edge - 0.06).abs() > 1e-3,
            "the simulator's cubes are the files' size now: this test no longer tells the sizes apart"
        );
        handle.set_joints(&JointAngles([0.3, -0.4, 0.9, 0.8, 0.0]));
        assert!(
            handle.cube_visible(0),
            "the hand cube is in view at the test configuration"
        );
        let files = CubeSet::builtin();
        let scaled = sim_cubes(&config.camera, &files);
        for c in &scaled.cubes {
            assert_eq!(c.edge, config.camera.cube_edge, "cube {}", c.id);
        }
        let intr = sim_intrinsics(&config.camera, 1).expect("calibration");
        let mut cam = sim_render_camera(handle.clone(), &files, &intr, 5).expect("sim-render camera");
        let obs = cam.observe().expect("observe");
        let truth = handle.hand_cube_in_camera();
        let seen = obs.cube(0).expect("the hand cube is detected");
        let off_mm = seen.pose.distance_to(&truth) * 1000.0;
        // One pose of a 4 cm cube seen on the arm: sim-render's errors over 60 random arm poses have a
        // median of 4.5 mm and a 90th percentile of 18 mm (partly hidden and edge-on faces); this one is
        // 11 mm. Read at the files' 6 cm, the same picture is hundreds of millimetres off (below).
        assert!(
            off_mm < 15.0,
            "detected {off_mm:.1} mm from the simulator's hand cube"
        );
        // The same picture with the files' (unscaled) cubes.
        let frame = obs.frame.expect("a frame");
        let rgb = opencv::core::Mat::from_slice(&frame.rgb[..]).expect("bytes");
        let rgb = rgb
            .reshape(3, frame.height as i32)
            .and_then(|m| m.try_clone())
            .expect("reshape");
        let mut bgr = opencv::core::Mat::default();
        opencv::imgproc::cvt_color_def(&rgb, &mut bgr, opencv::imgproc::COLOR_RGB2BGR).expect("bgr");
        let files_detector = Detector::new(&intr, &files).expect("detector");
        let det = files_detector.detect(&bgr).expect("detect");
        let as_files = det
            .cubes
            .iter()
            .find(|c| c.id == 0)
            .expect("hand cube with the files' size");
        let ratio = as_files.position[2] / truth.position[2];
        let expected = files.get(0).expect("hand").edge / config.camera.cube_edge;
        assert!(
            (ratio - expected).abs() < 0.05 * expected,
            "distance ratio {ratio:.3}, expected {expected:.3}: the picture is not drawn at the simulator's size"
        );
    }
}
