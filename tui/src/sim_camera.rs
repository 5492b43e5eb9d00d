//! The simulator mode that runs the whole pipeline on real detection (`--camera sim-render`): the
//! simulator's true cube poses are drawn as camera images ([`crate::render`]) and detected again with
//! OpenCV ([`crate::detect`]), so the engine sees what a detector makes of a picture, not the
//! simulator's ideal pose plus Gaussian noise.

use softgrasp_camera::camera::{RenderedCamera, SceneRenderer};
use softgrasp_camera::error::Result;
use softgrasp_camera::{CubeSet, Detector, Intrinsics, RenderOptions};
use softgrasp_hal::devices::{CameraObservation, CubeDetection, HAND_CUBE_ID};
use softgrasp_hal::{DeviceError, TargetCamera};
use softgrasp_sim::{CameraConfig, SimHandle};

/// The simulator camera's intrinsics: square pixels, principal point at the image centre, the focal
/// length of its horizontal field of view. The simulator projects with `u = w/2 + f x/z` (pixel edges at
/// integers), so the principal point is `w/2`, not OpenCV's pixel-centre `(w-1)/2`.
pub fn sim_intrinsics(camera: &CameraConfig) -> Intrinsics {
    let f = camera.focal_px();
    let mut intr = Intrinsics::pinhole(camera.width, camera.height, f);
    intr.camera_matrix[0][2] = 0.5 * camera.width as f64;
    intr.camera_matrix[1][2] = 0.5 * camera.height as f64;
    intr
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

/// `--camera sim-render`: the simulator's scene rendered at the simulator camera's intrinsics and size,
/// detected with the cubes of `cubes` at the simulator's cube edge ([`sim_cubes`]). `seed` fixes the
/// image noise (same seed, same run).
pub fn sim_render_camera(handle: SimHandle, cubes: &CubeSet, seed: u64) -> Result<RenderedCamera> {
    let camera = handle.config().camera;
    let intr = sim_intrinsics(&camera);
    let detector = Detector::new(&intr, &sim_cubes(&camera, cubes))?;
    RenderedCamera::new(
        Box::new(SimTruthCamera::new(handle)),
        detector,
        RenderOptions::default(),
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
    let intr = sim_intrinsics(camera);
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
                &intr,
                cubes.clone(),
                RenderOptions::default(),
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
        let mut cam = sim_render_camera(handle.clone(), &files, 5).expect("sim-render camera");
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
        let files_detector = Detector::new(&sim_intrinsics(&config.camera), &files).expect("detector");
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
