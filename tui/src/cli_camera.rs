//! The camera behind `--camera SOURCE`, and `softgrasp camera ...` (calibration, printable sheets).

use anyhow::{bail, Context, Result};
use softgrasp_camera::{Capture, CubeCamera, CubeSet, Detector, Intrinsics, Source};
use softgrasp_engine::clock::Clock;
use softgrasp_engine::sim::SimHandle;
use softgrasp_engine::{DeviceError, TargetCamera};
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
    /// A real capture source (device, video file, image sequence, stream URL).
    Capture(Source),
}

impl CameraChoice {
    pub fn parse(s: &str) -> Result<CameraChoice> {
        Ok(match s.trim() {
            "" | "sim" => CameraChoice::Sim,
            "sim-render" => CameraChoice::SimRender,
            other => CameraChoice::Capture(Source::parse(other).with_context(|| {
                format!(
                    "--camera {other}: expected `sim`, `sim-render`, a device (/dev/videoN or N), a video file, \
                     an image sequence (frames/%04d.png) or a stream URL"
                )
            })?),
        })
    }

    /// A live camera (device or stream) delivers at wall time, so the engine must run at wall time too.
    pub fn is_live(&self) -> bool {
        matches!(self, CameraChoice::Capture(Source::Device(_) | Source::Url(_)))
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

/// The TargetCamera for `choice`; None keeps the simulator's own camera.
pub fn build_camera(
    choice: &CameraChoice,
    intrinsics: Option<&PathBuf>,
    cubes: &[PathBuf],
    sim: SimHandle,
    seed: u64,
    clock: Arc<dyn Clock>,
) -> Result<Option<Box<dyn TargetCamera>>> {
    match choice {
        CameraChoice::Sim => {
            if intrinsics.is_some() || !cubes.is_empty() {
                bail!("--intrinsics and --cubes need a camera that detects markers: --camera sim-render or a SOURCE");
            }
            Ok(None)
        }
        CameraChoice::SimRender => {
            if let Some(p) = intrinsics {
                bail!(
                    "--intrinsics {}: --camera sim-render renders at the simulator camera's own intrinsics \
                     (set them with --sim-config [camera] width, height, horizontal_fov)",
                    p.display()
                );
            }
            let set = load_cubes(cubes)?;
            let cam =
                softgrasp_camera::sim::sim_render_camera(sim, &set, seed).context("--camera sim-render")?;
            Ok(Some(Box::new(cam)))
        }
        CameraChoice::Capture(source) => {
            let Some(path) = intrinsics else {
                bail!(
                    "--camera {}: needs --intrinsics FILE (OpenCV calibration YAML/XML; make one with \
                     `softgrasp camera calibrate`)",
                    source.describe()
                );
            };
            let intr = Intrinsics::load(path)?;
            let set = load_cubes(cubes)?;
            let detector = Detector::new(&intr, &set)?;
            let capture = Capture::open(source.clone(), clock, FRAME_TIMEOUT, OPEN_TIMEOUT)
                .with_context(|| format!("--camera {}", source.describe()))?;
            Ok(Some(Box::new(CubeCamera::new(capture, detector, true))))
        }
    }
}

/// The camera of the `eval` commands' simulated worlds (each trial builds its own): None for `--camera
/// sim` (the simulator's ideal detector), rendered images detected with OpenCV for `sim-render`. A real
/// capture source cannot see those worlds. The cube files are checked here, once, so a bad one is an
/// error before any trial runs.
pub fn eval_camera(
    devices: &crate::setup::DeviceArgs,
) -> Result<Option<softgrasp_engine::eval::CameraFactory>> {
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
            // The cube set's dictionaries load (any intrinsics do for that).
            Detector::new(&Intrinsics::pinhole(640, 480, 554.0), &set).context("--camera sim-render")?;
            Ok(Some(softgrasp_engine::eval::CameraFactory(Arc::new(
                move |handle: SimHandle, seed: u64| -> Box<dyn TargetCamera> {
                    match softgrasp_camera::sim::sim_render_camera(handle, &set, seed) {
                        Ok(cam) => Box::new(cam),
                        Err(e) => Box::new(FailedCamera(format!("--camera sim-render: {e}"))),
                    }
                },
            ))))
        }
        CameraChoice::Capture(source) => bail!(
            "--camera {}: `eval` measures on simulated worlds, which a real camera cannot see; use --camera \
             sim-render for real detection on rendered images",
            source.describe()
        ),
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
