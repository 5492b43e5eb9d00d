//! The camera behind `--camera SOURCE`, and `softgrasp camera ...` (calibration, printable sheets).

use crate::setup::DeviceArgs;
use anyhow::{bail, Context, Result};
use softgrasp_camera::{Capture, CaptureConfig, CubeCamera, CubeSet, Detector, Intrinsics, Source};
use softgrasp_engine::clock::Clock;
use softgrasp_engine::{DeviceError, TargetCamera};
use softgrasp_sim::SimHandle;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// How long a frame may take before the camera counts as stopped (a 5 fps stream still delivers).
const FRAME_TIMEOUT: Duration = Duration::from_secs(2);
/// How long a source may take to open (a network stream negotiates first).
const OPEN_TIMEOUT: Duration = Duration::from_secs(10);

/// What `--camera` names.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraChoice {
    /// The simulator's ideal detector: true pose plus Gaussian noise, no image.
    Sim,
    /// The simulator's scene rendered as images and detected with OpenCV.
    SimRender,
    /// The simulator's rendered scene served as a live MJPEG stream on loopback and captured back
    /// through OpenCV like a network camera: the whole live path against the simulated world.
    SimStream,
    /// A real capture source (device, video file, image sequence, stream URL).
    Capture(Source),
}

impl CameraChoice {
    pub fn parse(s: &str) -> Result<CameraChoice> {
        Ok(match s.trim() {
            "" | "sim" => CameraChoice::Sim,
            "sim-render" => CameraChoice::SimRender,
            "sim-stream" => CameraChoice::SimStream,
            other => CameraChoice::Capture(Source::parse(other).with_context(|| {
                format!(
                    "--camera {other}: expected `sim`, `sim-render`, `sim-stream`, a device (/dev/videoN or N), \
                     a video file, an image sequence (frames/%04d.png) or a stream URL"
                )
            })?),
        })
    }

    /// A live camera (device or stream) delivers at wall time, so the engine must run at wall time too.
    pub fn is_live(&self) -> bool {
        matches!(
            self,
            CameraChoice::SimStream | CameraChoice::Capture(Source::Device(_) | Source::Url(_))
        )
    }

    /// The `--camera` value this choice was given as.
    pub fn name(&self) -> String {
        match self {
            CameraChoice::Sim => "sim".into(),
            CameraChoice::SimRender => "sim-render".into(),
            CameraChoice::SimStream => "sim-stream".into(),
            CameraChoice::Capture(s) => s.describe(),
        }
    }
}

/// The cube files of `--cubes`, or the shipped cubes.
pub fn load_cubes(files: &[PathBuf]) -> Result<CubeSet> {
    Ok(if files.is_empty() {
        CubeSet::builtin()
    } else {
        CubeSet::load_all(files)?
    })
}

/// The capture settings of a `--camera` source.
fn capture_config(args: &DeviceArgs) -> Result<CaptureConfig> {
    let latency = match args.camera_latency {
        None => None,
        Some(ms) if ms.is_finite() && (0.0..=5000.0).contains(&ms) => Some(Duration::from_secs_f64(ms / 1e3)),
        Some(ms) => bail!("--camera-latency {ms}: expected milliseconds between 0 and 5000"),
    };
    Ok(CaptureConfig {
        open_timeout: OPEN_TIMEOUT,
        read_timeout: FRAME_TIMEOUT,
        latency,
        ..CaptureConfig::default()
    })
}

/// The camera on a capture SOURCE (`--camera SOURCE --intrinsics FILE`). `sim_camera`: the camera
/// watches the simulator's served stream, whose cubes are drawn at the simulator's cube edge.
pub fn capture_camera(
    source: &Source,
    intrinsics: Option<&PathBuf>,
    cubes: &[PathBuf],
    clock: Arc<dyn Clock>,
    args: &DeviceArgs,
    sim_camera: Option<&softgrasp_sim::CameraConfig>,
) -> Result<Box<dyn TargetCamera>> {
    let Some(path) = intrinsics else {
        bail!(
            "--camera {}: needs --intrinsics FILE (OpenCV calibration YAML/XML; make one with `softgrasp \
             camera calibrate`, or `softgrasp sim intrinsics` for the simulator's stream)",
            source.describe()
        );
    };
    let intr = Intrinsics::load(path)?;
    let mut set = load_cubes(cubes)?;
    if let Some(camera) = sim_camera {
        set = crate::sim_camera::sim_cubes(camera, &set);
    }
    let detector = Detector::new(&intr, &set)?;
    let capture = Capture::open(source.clone(), clock, capture_config(args)?).with_context(|| {
        format!(
            "--camera {} (what OpenCV and FFmpeg said is in {})",
            source.describe(),
            crate::setup::log_file().display()
        )
    })?;
    Ok(Box::new(CubeCamera::new(Arc::new(capture), detector, true)))
}

/// A served stream of the simulator's scene: the server, and the world it shows (swapped by `eval`).
pub struct SimStream {
    pub server: softgrasp_camera::stream::MjpegServer,
    pub scene: crate::sim_camera::StreamScene,
}

/// Serve the simulator's rendered scene at `listen` (`--sim-stream-listen`, or a free loopback port
/// for `--camera sim-stream`).
pub fn serve_sim_stream(handle: SimHandle, listen: &str, args: &DeviceArgs) -> Result<SimStream> {
    let scene = crate::sim_camera::StreamScene::new(handle.clone());
    let set = load_cubes(&args.cubes)?;
    let server = crate::sim_camera::sim_stream(
        scene.clone(),
        &handle.config().camera,
        &set,
        listen,
        args.sim_stream_fps,
        args.seed,
    )
    .with_context(|| format!("serving the simulator's scene at {listen}"))?;
    tracing::info!(url = %server.url(), "serving the simulator's scene");
    Ok(SimStream { server, scene })
}

/// The detector of the simulator's stream: `intrinsics` (the simulator camera's calibration,
/// [`crate::sim_camera::sim_intrinsics`]) and the simulator's cube size.
fn sim_stream_detector(handle: &SimHandle, cubes: &[PathBuf], intrinsics: &Intrinsics) -> Result<Detector> {
    let camera = handle.config().camera;
    let set = crate::sim_camera::sim_cubes(&camera, &load_cubes(cubes)?);
    Ok(Detector::new(intrinsics, &set)?)
}

/// The simulator camera's calibration for `--camera sim-render`/`sim-stream`, made once for a run.
fn sim_detector_intrinsics(camera: &softgrasp_sim::CameraConfig, seed: u64) -> Result<Intrinsics> {
    crate::sim_camera::sim_intrinsics(camera, seed)
        .context("calibrating the simulated webcam on rendered ChArUco views")
}

/// The TargetCamera for `choice` with a simulated arm; None keeps the simulator's own camera.
/// `stream`: the simulator's served scene, when `--sim-stream-listen` started one.
pub fn build_camera(
    choice: &CameraChoice,
    intrinsics: Option<&PathBuf>,
    cubes: &[PathBuf],
    sim: SimHandle,
    stream: Option<&SimStream>,
    clock: Arc<dyn Clock>,
    args: &DeviceArgs,
) -> Result<Option<Box<dyn TargetCamera>>> {
    match choice {
        CameraChoice::Sim => {
            if intrinsics.is_some() || !cubes.is_empty() {
                bail!("--intrinsics and --cubes need a camera that detects markers: --camera sim-render or a SOURCE");
            }
            Ok(None)
        }
        CameraChoice::SimRender | CameraChoice::SimStream => {
            if let Some(p) = intrinsics {
                bail!(
                    "--intrinsics {}: --camera {} renders at the simulator camera's own intrinsics \
                     (set them with --sim-config [camera] width, height, horizontal_fov)",
                    p.display(),
                    choice.name()
                );
            }
            let intr = sim_detector_intrinsics(&sim.config().camera, args.seed)?;
            if *choice == CameraChoice::SimRender {
                let set = load_cubes(cubes)?;
                let cam = crate::sim_camera::sim_render_camera(sim, &set, &intr, args.seed)
                    .context("--camera sim-render")?;
                return Ok(Some(Box::new(cam)));
            }
            let url = match stream {
                Some(s) => s.server.url(),
                None => bail!("internal: --camera sim-stream without its stream"),
            };
            let source = Source::parse(&url)?;
            let capture = Capture::open(source, clock, capture_config(args)?)
                .with_context(|| format!("--camera sim-stream ({url})"))?;
            let detector = sim_stream_detector(&sim, cubes, &intr)?;
            Ok(Some(Box::new(CubeCamera::new(Arc::new(capture), detector, true))))
        }
        CameraChoice::Capture(source) => {
            // With the simulator's scene served (--sim-stream-listen), a capture source is there to
            // watch it (a simulated arm is seen by no real camera): its cubes are the simulator's size.
            let camera = sim.config().camera;
            capture_camera(source, intrinsics, cubes, clock, args, stream.map(|_| &camera)).map(Some)
        }
    }
}

/// The camera of the `eval` commands' simulated worlds (each trial builds its own): None for `--camera
/// sim` (the simulator's ideal detector), rendered images detected with OpenCV for `sim-render`. A real
/// capture source cannot see those worlds. The cube files are checked here, once, so a bad one is an
/// error before any trial runs.
pub fn eval_camera(devices: &crate::setup::DeviceArgs) -> Result<Option<softgrasp_eval::CameraFactory>> {
    let (intrinsics, cubes) = (devices.intrinsics.as_ref(), &devices.cubes[..]);
    match CameraChoice::parse(&devices.camera)? {
        CameraChoice::Sim => {
            if intrinsics.is_some() || !cubes.is_empty() {
                bail!("--intrinsics and --cubes need a camera that detects markers: --camera sim-render");
            }
            Ok(None)
        }
        CameraChoice::SimRender => {
            if let Some(p) = intrinsics {
                bail!(
                    "--intrinsics {}: --camera sim-render renders at the simulator camera's own intrinsics",
                    p.display()
                );
            }
            let set = load_cubes(cubes)?;
            let camera = eval_sim_config(devices)?.camera;
            // One calibration for every world, as one camera is calibrated once.
            let intr = sim_detector_intrinsics(&camera, devices.seed)?;
            // The cube set's dictionaries load.
            Detector::new(&intr, &set).context("--camera sim-render")?;
            Ok(Some(softgrasp_eval::CameraFactory::on_demand(
                move |handle: SimHandle, seed: u64| -> Box<dyn TargetCamera> {
                    match crate::sim_camera::sim_render_camera(handle, &set, &intr, seed) {
                        Ok(cam) => Box::new(cam),
                        Err(e) => Box::new(FailedCamera(format!("--camera sim-render: {e}"))),
                    }
                },
            )))
        }
        CameraChoice::SimStream => {
            if let Some(p) = intrinsics {
                bail!(
                    "--intrinsics {}: --camera sim-stream renders at the simulator camera's own intrinsics",
                    p.display()
                );
            }
            // One stream and one capture for every world the evaluation builds: each new world is
            // shown on the stream when its camera is made, so the capture's stamps keep the frames of
            // the world before it out of every observation.
            let config = eval_sim_config(devices)?;
            let intr = sim_detector_intrinsics(&config.camera, devices.seed)?;
            let placeholder = softgrasp_sim::Simulator::new(
                config,
                devices.seed,
                Arc::new(softgrasp_engine::clock::WallClock::new()),
            );
            let listen = devices
                .sim_stream_listen
                .clone()
                .unwrap_or_else(|| "127.0.0.1:0".into());
            let stream = serve_sim_stream(placeholder.handle(), &listen, devices)?;
            let url = stream.server.url();
            let clock: Arc<dyn Clock> = if (devices.sim_speed - 1.0).abs() > f64::EPSILON {
                Arc::new(softgrasp_engine::clock::ScaledClock::new(devices.sim_speed))
            } else {
                Arc::new(softgrasp_engine::clock::WallClock::new())
            };
            let capture = Arc::new(
                Capture::open(Source::parse(&url)?, clock.clone(), capture_config(devices)?)
                    .with_context(|| format!("--camera sim-stream ({url})"))?,
            );
            let cubes = cubes.to_vec();
            let stream = Arc::new(stream);
            Ok(Some(softgrasp_eval::CameraFactory {
                make: Arc::new(move |handle: SimHandle, _seed: u64| -> Box<dyn TargetCamera> {
                    stream.scene.show(handle.clone());
                    match sim_stream_detector(&handle, &cubes, &intr) {
                        // The stream's server lives as long as a world's camera watches it.
                        Ok(detector) => {
                            Box::new(CubeCamera::new(capture.clone(), detector, true).keeping(stream.clone()))
                        }
                        Err(e) => Box::new(FailedCamera(format!("--camera sim-stream: {e}"))),
                    }
                }),
                clock: Some(clock),
            }))
        }
        CameraChoice::Capture(source) => bail!(
            "--camera {}: `eval` measures on simulated worlds, which a real camera cannot see; use --camera \
             sim-render (or sim-stream) for real detection on rendered images",
            source.describe()
        ),
    }
}

/// The simulator configuration of the `eval` commands' worlds (`--sim-config`, or the defaults).
fn eval_sim_config(devices: &crate::setup::DeviceArgs) -> Result<softgrasp_sim::SimConfig> {
    match &devices.sim_config {
        Some(p) => softgrasp_sim::SimConfig::load(p).with_context(|| format!("--sim-config {}", p.display())),
        None => Ok(softgrasp_sim::SimConfig::default()),
    }
}

/// A camera that could not be built: every observation says why (the engine reports it as a device
/// failure of the trial).
struct FailedCamera(String);

impl TargetCamera for FailedCamera {
    fn observe(&mut self) -> std::result::Result<softgrasp_engine::devices::CameraObservation, DeviceError> {
        Err(DeviceError::Failed {
            device: "camera".into(),
            reason: self.0.clone(),
        })
    }
    fn describe(&self) -> String {
        "camera (failed)".into()
    }
}

#[derive(clap::Subcommand, Debug)]
pub enum CameraCmd {
    /// Calibrate from ChArUco board views (image files, or folders of them) and write OpenCV's
    /// FileStorage file (camera_matrix, distortion_coefficients, image_width, image_height).
    Calibrate {
        /// Board views: image files or folders of images (PNG, JPEG, BMP, TIFF).
        #[arg(required = true)]
        views: Vec<PathBuf>,
        /// Where to write the calibration (.yml, .yaml, .xml or .json).
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        board: BoardArgs,
    },
    /// Printable A4 sheets of the cube faces at true size: DIR/cube-ID-NAME.png and DIR/cubes.pdf.
    Sheets {
        /// Cube description files (TOML); default: the shipped cubes.
        #[arg(long)]
        cubes: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        /// Print resolution of the PNGs (written into the file, so 100 % scale prints true size).
        #[arg(long, default_value_t = 300.0)]
        dpi: f64,
    },
    /// The ChArUco calibration board as a printable PNG at true size.
    Board {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 300.0)]
        dpi: f64,
        #[command(flatten)]
        board: BoardArgs,
    },
}

/// The ChArUco board's geometry (defaults: the board `softgrasp camera board` prints).
#[derive(clap::Args, Debug)]
pub struct BoardArgs {
    /// Chessboard squares across x down, e.g. 7x5.
    #[arg(long, default_value = "7x5")]
    squares: String,
    /// Side of a chessboard square, metres (measure the print).
    #[arg(long, default_value_t = 0.03)]
    square_length: f64,
    /// Side of a marker's black square, metres.
    #[arg(long, default_value_t = 0.022)]
    marker_length: f64,
    /// ArUco dictionary of the board's markers, by OpenCV's name.
    #[arg(long, default_value = "DICT_4X4_50")]
    dict: String,
}

impl BoardArgs {
    fn spec(&self) -> Result<softgrasp_camera::calibrate::CharucoSpec> {
        let (x, y) = self
            .squares
            .split_once(['x', 'X'])
            .and_then(|(a, b)| Some((a.trim().parse().ok()?, b.trim().parse().ok()?)))
            .with_context(|| format!("--squares {}: expected COLSxROWS such as 7x5", self.squares))?;
        let dictionary = softgrasp_camera::ArucoDict::by_name(&self.dict).with_context(|| {
            format!(
                "--dict {}: unknown ArUco dictionary (OpenCV's names: {})",
                self.dict,
                softgrasp_camera::ArucoDict::known_names()
            )
        })?;
        let spec = softgrasp_camera::calibrate::CharucoSpec {
            squares_x: x,
            squares_y: y,
            square_length: self.square_length,
            marker_length: self.marker_length,
            dictionary,
        };
        spec.validate()?;
        Ok(spec)
    }
}

const IMAGE_EXTENSIONS: [&str; 8] = ["png", "jpg", "jpeg", "bmp", "tif", "tiff", "pgm", "ppm"];

/// Image files named on the command line, folders expanded (sorted by name).
fn view_files(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("{}: cannot list the folder", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| {
                    f.extension()
                        .and_then(|e| e.to_str())
                        .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
                })
                .collect();
            if files.is_empty() {
                bail!("{}: no images in the folder", p.display());
            }
            files.sort();
            out.extend(files);
        } else {
            out.push(p.clone());
        }
    }
    Ok(out)
}

pub fn run(cmd: &CameraCmd) -> Result<std::process::ExitCode> {
    match cmd {
        CameraCmd::Calibrate { views, out, board } => {
            let spec = board.spec()?;
            let mut images = Vec::new();
            for f in view_files(views)? {
                let img = softgrasp_camera::detect::read_image(&f)?;
                images.push((f.display().to_string(), img));
            }
            let cal = softgrasp_camera::calibrate::calibrate_to_file(&spec, &images, out)?;
            let i = &cal.intrinsics;
            println!(
                "calibrated {}x{} from {} of {} views: fx {:.2} fy {:.2} cx {:.2} cy {:.2} px, distortion {:?}, RMS {:.3} px",
                i.width,
                i.height,
                cal.views.len(),
                images.len(),
                i.fx(),
                i.fy(),
                i.cx(),
                i.cy(),
                i.distortion.iter().map(|d| (d * 1e5).round() / 1e5).collect::<Vec<_>>(),
                cal.rms_px
            );
            for (name, corners, rms) in &cal.views {
                println!("  used    {name}: {corners} corners, RMS {rms:.3} px");
            }
            for (name, why) in &cal.skipped {
                println!("  skipped {name}: {why}");
            }
            println!("wrote {}", out.display());
        }
        CameraCmd::Sheets { cubes, out, dpi } => {
            let set = load_cubes(cubes)?;
            for p in softgrasp_camera::sheets::write_cube_sheets(&set.cubes, out, *dpi)? {
                println!("wrote {}", p.display());
            }
        }
        CameraCmd::Board { out, dpi, board } => {
            let spec = board.spec()?;
            let printed = softgrasp_camera::sheets::write_board_png(&spec, out, *dpi)?;
            println!(
                "wrote {} ({}x{} squares of {:.2} mm at {dpi} dpi, markers {} mm, {}); print at 100 %, measure a \
                 square and give it to `camera calibrate --square-length`",
                out.display(),
                spec.squares_x,
                spec.squares_y,
                printed * 1000.0,
                spec.marker_length * 1000.0,
                spec.dictionary.name
            );
        }
    }
    Ok(std::process::ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `eval --camera sim-stream`: one capture stamps the frames of every world on its clock, so every
    /// world must run on that same clock; a world on a clock of its own (started at another instant)
    /// would take frames from before the arm settled for fresh ones.
    #[test]
    fn every_world_of_a_sim_stream_eval_runs_on_the_captures_clock() {
        let devices = DeviceArgs {
            camera: "sim-stream".into(),
            sim_speed: 4.0,
            sim_stream_fps: 20.0,
            ..DeviceArgs::default()
        };
        let factory = eval_camera(&devices).unwrap().expect("a camera factory");
        let shared = factory.clock.clone().expect("a live camera's clock");
        for seed in [1, 2] {
            let (engine, _) = softgrasp_eval::sim_engine_with_camera(
                &softgrasp_sim::SimConfig::default(),
                seed,
                Some(&factory),
            );
            assert!(
                Arc::ptr_eq(engine.clock(), &shared),
                "world {seed} has a clock of its own"
            );
        }
    }
}
