//! ChArUco calibration against known intrinsics: board views drawn by OpenCV (`CharucoBoard::draw`,
//! warped by the plane's homography, lens distortion by `undistortPoints`' map) at a camera we choose,
//! then `calibrate` must give back fx, fy, cx, cy within 1.5 %. And the views it must refuse.

mod common;

use softgrasp_camera::calibrate::{
    calibrate, calibrate_to_file, render_board_view, CharucoSpec, HANDHELD_BOARD_POSES,
};
use softgrasp_camera::Intrinsics;
use softgrasp_hal::Pose;

fn truth() -> Intrinsics {
    Intrinsics {
        camera_matrix: [[612.0, 0.0, 331.0], [0.0, 598.0, 229.0], [0.0, 0.0, 1.0]],
        distortion: vec![-0.11, 0.06, 0.0008, -0.0006, 0.0],
        width: 640,
        height: 480,
    }
}

/// Board poses a person holding a board in front of a camera would give: the first 12 of the crate's
/// handheld set (0.4-0.6 m away, tilted up to about 35 degrees both ways, moved around the image).
fn poses() -> Vec<Pose> {
    HANDHELD_BOARD_POSES[..12]
        .iter()
        .map(|(p, r)| Pose::new(*p, *r))
        .collect()
}

fn views(spec: &CharucoSpec, intr: &Intrinsics) -> Vec<(String, opencv::core::Mat)> {
    poses()
        .iter()
        .enumerate()
        .map(|(i, p)| {
            (
                format!("view{i:02}"),
                render_board_view(spec, intr, p, i as u64 + 1).expect("render view"),
            )
        })
        .collect()
}

#[test]
fn calibration_recovers_the_intrinsics_of_rendered_views() {
    let spec = CharucoSpec::default();
    let t = truth();
    let v = views(&spec, &t);
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("cam.yml");
    let cal = calibrate_to_file(&spec, &v, &out).expect("calibrate");
    let got = &cal.intrinsics;
    println!(
        "true fx {:.1} fy {:.1} cx {:.1} cy {:.1} k {:?}",
        t.fx(),
        t.fy(),
        t.cx(),
        t.cy(),
        t.distortion
    );
    println!(
        "got  fx {:.1} fy {:.1} cx {:.1} cy {:.1} k {:?}  RMS {:.3} px, {} views, skipped {:?}",
        got.fx(),
        got.fy(),
        got.cx(),
        got.cy(),
        got.distortion,
        cal.rms_px,
        cal.views.len(),
        cal.skipped
    );
    for (name, want, have) in [
        ("fx", t.fx(), got.fx()),
        ("fy", t.fy(), got.fy()),
        ("cx", t.cx(), got.cx()),
        ("cy", t.cy(), got.cy()),
    ] {
        let rel = (have - want).abs() / want;
        assert!(
            rel < 0.015,
            "{name}: {have:.2} vs {want:.2} ({:.2} %)",
            rel * 100.0
        );
    }
    assert!((got.width, got.height) == (640, 480));
    assert!(cal.rms_px < 0.5, "RMS {:.3} px", cal.rms_px);
    assert!(cal.views.len() >= 10, "only {} views used", cal.views.len());
    // The file is OpenCV's format and reads back the same.
    let back = Intrinsics::load(&out).expect("load the written file");
    assert_eq!(&back, got);
    let text = std::fs::read_to_string(&out).expect("read");
    for field in [
        "camera_matrix",
        "distortion_coefficients",
        "image_width",
        "image_height",
        "avg_reprojection_error",
    ] {
        assert!(text.contains(field), "{field} missing in\n{text}");
    }
}

#[test]
fn too_few_or_mismatched_views_are_refused() {
    let spec = CharucoSpec::default();
    let t = truth();
    let v = views(&spec, &t);
    let e = calibrate(&spec, &v[..2]).expect_err("two views").to_string();
    assert!(e.contains("2 usable board views, need at least 4"), "{e}");
    // A blank image is skipped with its reason, and named.
    let blank = opencv::core::Mat::new_rows_cols_with_default(
        480,
        640,
        opencv::core::CV_8UC1,
        opencv::core::Scalar::all(128.0),
    )
    .expect("blank");
    let mut some = v[..3].to_vec();
    some.push(("blank.png".into(), blank));
    let e = calibrate(&spec, &some).expect_err("blank").to_string();
    assert!(e.contains("blank.png: 0 board markers found"), "{e}");
    // Views of another resolution.
    let mut small = Intrinsics::pinhole(320, 240, 300.0);
    small.distortion.clear();
    let mut mixed = v[..5].to_vec();
    mixed.push((
        "small.png".into(),
        render_board_view(&spec, &small, &poses()[0], 1).expect("render"),
    ));
    let e = calibrate(&spec, &mixed).expect_err("mixed").to_string();
    assert!(
        e.contains("small.png") && e.contains("320x240 but view00 is 640x480"),
        "{e}"
    );
    // A board that cannot exist.
    let bad = CharucoSpec {
        marker_length: 0.04,
        ..CharucoSpec::default()
    };
    let e = calibrate(&bad, &v).expect_err("marker > square").to_string();
    assert!(
        e.contains("marker length must be positive and less than the square"),
        "{e}"
    );
}
