//! `softgrasp vision ...`: ArUco markers and cube poses in one image, with OpenCV (drivers/camera).

use crate::setup::DeviceArgs;
use anyhow::{bail, Context, Result};
use softgrasp_camera::{detect::read_image, ArucoDict, Detector, Intrinsics};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Subcommand, Debug)]
pub enum VisionCmd {
    /// Single markers in IMAGE, each in OpenCV's standard marker frame. The camera's intrinsics: `--camera
    /// FILE` (or `--intrinsics FILE`), OpenCV FileStorage YAML/XML (camera_matrix, distortion_coefficients).
    Markers {
        image: PathBuf,
        /// Side of the markers' black square, metres.
        #[arg(long)]
        marker_length: f64,
        /// ArUco dictionary by OpenCV's name.
        #[arg(long, default_value = "DICT_4X4_100")]
        dict: String,
        #[arg(long)]
        json: bool,
    },
    /// Cube poses in IMAGE from all of each cube's visible markers. Intrinsics as for `markers`; cube files
    /// with `--cubes FILE` (default: the shipped cubes/hand.toml and cubes/target.toml).
    Detect {
        image: PathBuf,
        #[arg(long)]
        json: bool,
    },
}

/// The intrinsics file of a `vision` command: `--intrinsics FILE`, or `--camera FILE` (the issue's
/// spelling; here `--camera` names the camera's calibration, not a capture source).
fn intrinsics_file(devices: &DeviceArgs) -> Result<PathBuf> {
    if let Some(p) = &devices.intrinsics {
        return Ok(p.clone());
    }
    match devices.camera.as_str() {
        "sim" | "sim-render" | "" => bail!(
            "vision: needs the camera's intrinsics: --camera FILE (OpenCV FileStorage YAML/XML, e.g. from \
             `softgrasp camera calibrate`)"
        ),
        file => Ok(PathBuf::from(file)),
    }
}

pub fn run(cmd: &VisionCmd, devices: &DeviceArgs) -> Result<ExitCode> {
    let intrinsics = &intrinsics_file(devices)?;
    match cmd {
        VisionCmd::Markers {
            image,
            marker_length,
            dict,
            json,
        } => {
            let intr = Intrinsics::load(intrinsics)?;
            let d = ArucoDict::by_name(dict).with_context(|| {
                format!(
                    "--dict {dict}: unknown ArUco dictionary (OpenCV's names: {})",
                    ArucoDict::known_names()
                )
            })?;
            let img = read_image(image)?;
            let det = Detector::markers_only(&intr, d)?;
            let markers = det.marker_poses(&det.detect_markers(&img)?, *marker_length)?;
            if *json {
                println!("{}", serde_json::json!({ "image": image, "markers": markers }));
            } else {
                println!("{} marker(s) in {}", markers.len(), image.display());
                for m in &markers {
                    println!(
                        "  id {:>4}  position {:+.4} {:+.4} {:+.4} m  rotvec {:+.4} {:+.4} {:+.4} rad  reprojection {:.3} px{}",
                        m.id, m.position[0], m.position[1], m.position[2], m.rotvec[0], m.rotvec[1], m.rotvec[2],
                        m.reprojection_px, if m.ambiguous { "  (ambiguous)" } else { "" }
                    );
                }
            }
        }
        VisionCmd::Detect { image, json } => {
            let intr = Intrinsics::load(intrinsics)?;
            let set = crate::cli_camera::load_cubes(&devices.cubes)?;
            let img = read_image(image)?;
            let det = Detector::new(&intr, &set)?;
            let found = det.detect(&img)?;
            if *json {
                println!(
                    "{}",
                    serde_json::json!({ "image": image, "cubes": found.cubes, "markers_seen": found.markers.len() })
                );
            } else {
                println!(
                    "{} cube(s), {} marker(s) in {}",
                    found.cubes.len(),
                    found.markers.len(),
                    image.display()
                );
                for c in &found.cubes {
                    println!(
                        "  cube {} ({})  position {:+.4} {:+.4} {:+.4} m  rotvec {:+.4} {:+.4} {:+.4} rad  reprojection {:.3} px  markers {:?} faces {:?}{}",
                        c.id, c.name, c.position[0], c.position[1], c.position[2], c.rotvec[0], c.rotvec[1],
                        c.rotvec[2], c.reprojection_px, c.markers, c.faces,
                        if c.ambiguous { "  (ambiguous: one face, mirror pose fits too)" } else { "" }
                    );
                }
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
