//! Intrinsics files whose matrix nodes have the wrong shape are refused before OpenCV allocates from
//! them (issue #10 point 5, docs/FUZZING.md finding 2). Real OpenCV FileStorage files on disk.

use softgrasp_camera::error::CameraError;
use softgrasp_camera::intrinsics::Intrinsics;
use std::path::Path;

fn yaml(camera_matrix: &str, distortion: &str) -> String {
    format!(
        "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n{camera_matrix}\
         distortion_coefficients: !!opencv-matrix\n{distortion}"
    )
}

const K: &str = "   rows: 3\n   cols: 3\n   dt: d\n   data: [ 600., 0., 320., 0., 600., 240., 0., 0., 1. ]\n";
const D5: &str = "   rows: 1\n   cols: 5\n   dt: d\n   data: [ 0.1, -0.05, 0., 0., 0. ]\n";

fn load_text(dir: &Path, name: &str, text: &[u8]) -> Result<Intrinsics, CameraError> {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    Intrinsics::load(&p)
}

fn refused(dir: &Path, name: &str, text: &[u8]) -> String {
    match load_text(dir, name, text) {
        Ok(i) => panic!("{name} loaded: {i:?}"),
        Err(e) => {
            let msg = e.to_string();
            assert!(matches!(e, CameraError::Intrinsics { .. }), "{msg}");
            assert!(msg.contains(name), "the error names the file: {msg}");
            msg
        }
    }
}

/// The fuzzer's input (first byte: the target's format selector, 1 = YAML): `cols:\xdf3` made
/// FileNode::mat() ask for 48 GiB. Refused by the shape check, naming the file and the field; before the
/// fix the error (when the allocation failed at all) was OpenCV's out-of-memory from inside mat().
#[test]
fn the_fuzzers_48_gib_matrix_is_refused_by_its_shape() {
    let input = include_bytes!("../../../fuzz/regressions/camera_files-opencv-mat-48gib");
    assert_eq!(input[0], 1);
    let dir = tempfile::tempdir().unwrap();
    let msg = refused(dir.path(), "tampered.yml", &input[1..]);
    assert!(msg.contains("camera_matrix"), "{msg}");
    assert!(
        msg.contains("expected 3x3") || msg.contains("`cols` is missing or not an integer"),
        "refused by the shape check, not by OpenCV: {msg}"
    );
}

#[test]
fn wrong_shapes_types_and_counts_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let huge = "   rows: 3\n   cols: 2000000000\n   dt: d\n   data: [ 1. ]\n";
    let msg = refused(d, "huge.yml", yaml(huge, D5).as_bytes());
    assert!(
        msg.contains("camera_matrix: a 3x2000000000 matrix; expected 3x3"),
        "{msg}"
    );

    let k4 = "   rows: 4\n   cols: 4\n   dt: d\n   data: [ 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1. ]\n";
    let msg = refused(d, "k4.yml", yaml(k4, D5).as_bytes());
    assert!(msg.contains("a 4x4 matrix; expected 3x3"), "{msg}");

    let three_channels = K.replace("dt: d", "dt: \"3d\"");
    let msg = refused(d, "channels.yml", yaml(&three_channels, D5).as_bytes());
    assert!(msg.contains("camera_matrix: element type `dt`"), "{msg}");

    let short = K.replace(" 0., 0., 1. ]", " 0. ]");
    let msg = refused(d, "short.yml", yaml(&short, D5).as_bytes());
    assert!(
        msg.contains("camera_matrix: `data` holds 7 values, a 3x3 matrix needs 9"),
        "{msg}"
    );

    let d7 = "   rows: 1\n   cols: 7\n   dt: d\n   data: [ 0., 0., 0., 0., 0., 0., 0. ]\n";
    let msg = refused(d, "d7.yml", yaml(K, d7).as_bytes());
    assert!(
        msg.contains("distortion_coefficients: a 1x7 matrix; expected 1x4, 4x1, 1x5"),
        "{msg}"
    );

    let d2d = "   rows: 2\n   cols: 5\n   dt: d\n   data: [ 0., 0., 0., 0., 0., 0., 0., 0., 0., 0. ]\n";
    let msg = refused(d, "d2d.yml", yaml(K, d2d).as_bytes());
    assert!(msg.contains("distortion_coefficients: a 2x5 matrix"), "{msg}");

    let nd = "   sizes: [ 3, 3, 1000000 ]\n   dt: d\n   data: [ 1. ]\n";
    let msg = refused(d, "nd.yml", yaml(nd, D5).as_bytes());
    assert!(msg.contains("camera_matrix: an n-dimensional matrix"), "{msg}");

    let real_rows = K.replace("rows: 3", "rows: 3.5");
    let msg = refused(d, "real.yml", yaml(&real_rows, D5).as_bytes());
    assert!(
        msg.contains("camera_matrix: `rows` is missing or not an integer"),
        "{msg}"
    );

    let seq = "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: [ 1, 2, 3 ]\n";
    let msg = refused(d, "seq.yml", seq.as_bytes());
    assert!(msg.contains("camera_matrix: not a matrix"), "{msg}");
}

/// What OpenCV's calibration samples write (5x1 distortion) and what `save` writes (1xN, in every
/// format) still load.
#[test]
fn accepted_shapes_still_load() {
    let dir = tempfile::tempdir().unwrap();
    let d5x1 = "   rows: 5\n   cols: 1\n   dt: d\n   data: [ 0.1, -0.05, 0., 0., 0. ]\n";
    let i = load_text(dir.path(), "col.yml", yaml(K, d5x1).as_bytes()).unwrap();
    assert_eq!(i.distortion, vec![0.1, -0.05, 0.0, 0.0, 0.0]);
    assert_eq!(i.camera_matrix[0][2], 320.0);
    let f14 = "   rows: 1\n   cols: 14\n   dt: f\n   data: [ 0., 0., 0., 0., 0., 0., 0., 0., 0., 0., 0., 0., 0., 0.5 ]\n";
    let i = load_text(dir.path(), "f14.yml", yaml(K, f14).as_bytes()).unwrap();
    assert_eq!(i.distortion.len(), 14);
    assert_eq!(i.distortion[13], 0.5);

    let mut intr = Intrinsics::pinhole(640, 480, 610.5);
    for (n, name) in [(4, "cam.yml"), (8, "cam.xml"), (12, "cam.json")] {
        intr.distortion = (0..n).map(|k| 0.01 * k as f64).collect();
        let p = dir.path().join(name);
        intr.save(&p, &[]).unwrap();
        assert_eq!(Intrinsics::load(&p).unwrap(), intr, "{name}");
    }
}
