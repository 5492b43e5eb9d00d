//! [`TargetCamera`]s built on the detector: [`CubeCamera`] on a real capture, and [`RenderedCamera`],
//! which renders the cubes a pose source (the simulator's camera) reports and detects them again, so
//! the pipeline runs on real detection in simulation.

use crate::capture::{Capture, Captured};
use crate::cube::CubeSet;
use crate::detect::{CubePose, DetectedMarker, Detector};
use crate::error::{CvContext, Result};
use crate::intrinsics::Intrinsics;
use crate::render::{RenderOptions, Renderer};
use opencv::core::Mat;
use opencv::imgproc;
use opencv::prelude::*;
use softgrasp_hal::devices::{CameraObservation, CameraStatus, CubeDetection, Frame, Sighting};
use softgrasp_hal::{DeviceError, Pose, TargetCamera};
use std::sync::Arc;

/// A BGR Mat as the engine's RGB8 frame.
pub fn to_frame(bgr: &Mat) -> Result<Frame> {
    let mut rgb = Mat::default();
    imgproc::cvt_color_def(bgr, &mut rgb, imgproc::COLOR_BGR2RGB).cv("BGR to RGB")?;
    let rgb = if rgb.is_continuous() {
        rgb
    } else {
        rgb.try_clone().cv("copy")?
    };
    Ok(Frame {
        width: rgb.cols() as u32,
        height: rgb.rows() as u32,
        rgb: Arc::new(rgb.data_bytes().cv("frame bytes")?.to_vec()),
    })
}

/// The engine's detection of `c`, with the box around the corners of the markers its pose was fitted to.
fn detection(c: &CubePose, markers: &[DetectedMarker]) -> CubeDetection {
    let corners = markers
        .iter()
        .filter(|m| c.markers.contains(&m.id))
        .flat_map(|m| m.corners.iter());
    let image_box = corners.fold(None, |b: Option<[f64; 4]>, p| {
        Some(match b {
            None => [p[0], p[1], p[0], p[1]],
            Some([x0, y0, x1, y1]) => [x0.min(p[0]), y0.min(p[1]), x1.max(p[0]), y1.max(p[1])],
        })
    });
    CubeDetection {
        id: c.id,
        pose: c.pose(),
        reprojection_px: c.reprojection_px,
        image_box,
        alternative: c
            .alternative
            .as_ref()
            .filter(|_| c.ambiguous)
            .map(|a| Pose::new(a.position, a.rotvec)),
    }
}

fn failed(device: &str, e: crate::error::CameraError) -> DeviceError {
    DeviceError::Failed {
        device: device.to_string(),
        reason: e.to_string(),
    }
}

pub struct CubeCamera {
    /// Shared: an evaluation's worlds, one camera each, watch one stream.
    capture: Arc<Capture>,
    detector: Detector,
    with_frames: bool,
    /// What the source needs alive while this camera watches it (the server of a stream this process
    /// serves).
    keep_alive: Option<Arc<dyn std::any::Any + Send + Sync>>,
}

impl CubeCamera {
    pub fn new(capture: Arc<Capture>, detector: Detector, with_frames: bool) -> CubeCamera {
        CubeCamera {
            capture,
            detector,
            with_frames,
            keep_alive: None,
        }
    }

    /// Keep `source` (e.g. the server of the stream this camera reads) alive as long as the camera.
    pub fn keeping(mut self, source: Arc<dyn std::any::Any + Send + Sync>) -> CubeCamera {
        self.keep_alive = Some(source);
        self
    }

    /// Detect the cubes in one captured frame.
    fn detect(&mut self, frame: &Captured) -> std::result::Result<CameraObservation, DeviceError> {
        let img = &*frame.image;
        let dev = self.describe();
        // Intrinsics calibrated at another resolution would put every pose off by the scale factor.
        let intr = self.detector.intrinsics();
        if (img.cols() as u32, img.rows() as u32) != (intr.width, intr.height) {
            return Err(DeviceError::BadData {
                device: dev,
                reason: format!(
                    "frame is {}x{} but the intrinsics are for {}x{} (calibrate at this resolution)",
                    img.cols(),
                    img.rows(),
                    intr.width,
                    intr.height
                ),
            });
        }
        let det = self.detector.detect(img).map_err(|e| failed(&dev, e))?;
        let image = if self.with_frames {
            Some(to_frame(img).map_err(|e| failed(&dev, e))?)
        } else {
            None
        };
        self.capture.note_use(frame.time);
        Ok(CameraObservation {
            time: frame.time,
            cubes: det.cubes.iter().map(|c| detection(c, &det.markers)).collect(),
            frame: image,
        })
    }
}

impl TargetCamera for CubeCamera {
    fn observe(&mut self) -> std::result::Result<CameraObservation, DeviceError> {
        let frame = self.capture.newest()?;
        self.detect(&frame)
    }
    fn observe_since(&mut self, not_before: f64) -> std::result::Result<Sighting, DeviceError> {
        // Only the frame that will be used is detected: a live camera's older frames cost nothing.
        match self.capture.frame_since(not_before)? {
            Some(frame) => self.detect(&frame).map(Sighting::Seen),
            None => Ok(Sighting::NotYet {
                newest: self.capture.newest().ok().map(|f| f.time),
            }),
        }
    }
    fn status(&self) -> CameraStatus {
        self.capture.status()
    }
    fn describe(&self) -> String {
        format!("camera {}", self.capture.describe())
    }
}

/// Draws what a pose source (the simulator's true poses) reports as a camera image.
pub struct SceneRenderer {
    source: Box<dyn TargetCamera>,
    renderer: Renderer,
    cubes: CubeSet,
    seed: u64,
}

impl SceneRenderer {
    /// Images at `intrinsics`' size, of the cubes of `cubes` that `source` reports; `seed` fixes the
    /// image noise (same seed, same images).
    pub fn new(
        source: Box<dyn TargetCamera>,
        intrinsics: &Intrinsics,
        cubes: CubeSet,
        options: RenderOptions,
        seed: u64,
    ) -> Result<SceneRenderer> {
        let renderer = Renderer::new(intrinsics, intrinsics.width, intrinsics.height, options)?;
        Ok(SceneRenderer {
            source,
            renderer,
            cubes,
            seed,
        })
    }

    /// The next image (BGR) and the clock time of the poses it shows.
    pub fn render(&mut self) -> std::result::Result<(Mat, f64), DeviceError> {
        let truth = self.source.observe()?;
        // Cubes the source knows but the cube file does not describe cannot be drawn; they are not seen.
        let scene: Vec<_> = truth
            .cubes
            .iter()
            .filter_map(|c| self.cubes.get(c.id).map(|spec| (spec.clone(), c.pose)))
            .collect();
        self.seed = self.seed.wrapping_add(1);
        let img = self
            .renderer
            .render(&scene, self.seed)
            .map_err(|e| failed(&self.describe(), e))?;
        Ok((img, truth.time))
    }

    pub fn describe(&self) -> String {
        format!("rendered({})", self.source.describe())
    }
}

/// Renders what `source` reports and detects it again.
pub struct RenderedCamera {
    scene: SceneRenderer,
    detector: Detector,
}

impl RenderedCamera {
    /// Images drawn through `lens` (the true intrinsics, distortion included), detected at the
    /// detector's intrinsics (a calibration of that lens, or the lens itself).
    pub fn new(
        source: Box<dyn TargetCamera>,
        lens: &Intrinsics,
        detector: Detector,
        options: RenderOptions,
        seed: u64,
    ) -> Result<RenderedCamera> {
        let cubes = detector.cubes().clone();
        let scene = SceneRenderer::new(source, lens, cubes, options, seed)?;
        Ok(RenderedCamera { scene, detector })
    }
}

impl TargetCamera for RenderedCamera {
    fn observe(&mut self) -> std::result::Result<CameraObservation, DeviceError> {
        let (img, time) = self.scene.render()?;
        let dev = self.describe();
        let det = self.detector.detect(&img).map_err(|e| failed(&dev, e))?;
        Ok(CameraObservation {
            time,
            cubes: det.cubes.iter().map(|c| detection(c, &det.markers)).collect(),
            frame: Some(to_frame(&img).map_err(|e| failed(&dev, e))?),
        })
    }
    fn describe(&self) -> String {
        self.scene.describe()
    }
}
