//! `softgrasp vision markers|detect` on a rendered image: JSON shape and accuracy, and bad input.

use softgrasp_camera::{detect::save_image, render_cubes, CubeSet, Intrinsics};
use softgrasp_engine::Pose;
use std::process::Command;

fn softgrasp() -> Command {
    Command::new(env!("CARGO_BIN_EXE_softgrasp"))
}

#[test]
fn vision_detect_and_markers_json() {
    let dir = tempfile::tempdir().expect("tempdir");
    let intr = Intrinsics::pinhole(640, 480, 554.0);
    let cam = dir.path().join("cam.yml");
    intr.save(&cam, &[]).expect("intrinsics");
    let set = CubeSet::builtin();
    let truth = Pose::new([0.03, -0.02, 0.8], [0.4, 0.7, -0.2]);
    let img = render_cubes(
        &intr,
        &[(set.get(1).expect("target").clone(), truth)],
        640,
        480,
        5,
    )
    .expect("render");
    let png = dir.path().join("scene.png");
    save_image(&png, &img).expect("png");
    let out = softgrasp()
        .args(["vision", "detect"])
        .arg(&png)
        .arg("--camera")
        .arg(&cam)
        .arg("--cubes")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/../cubes/target.toml"))
        .arg("--json")
        .output()
        .expect("run");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let cube = &v["cubes"][0];
    assert_eq!(cube["id"], 1);
    let p: Vec<f64> = cube["position"]
        .as_array()
        .expect("position")
        .iter()
        .filter_map(|x| x.as_f64())
        .collect();
    let r: Vec<f64> = cube["rotvec"]
        .as_array()
        .expect("rotvec")
        .iter()
        .filter_map(|x| x.as_f64())
        .collect();
    let got = Pose::new([p[0], p[1], p[2]], [r[0], r[1], r[2]]);
    assert!(
        got.distance_to(&truth) < 0.01 && got.angle_to(&truth) < 0.05,
        "{got:?}"
    );
    assert!(cube["reprojection_px"].as_f64().expect("rms") < 1.5);
    let out = softgrasp()
        .args(["vision", "markers"])
        .arg(&png)
        .arg("--camera")
        .arg(&cam)
        .args(["--marker-length", "0.025", "--json"])
        .output()
        .expect("run");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let markers = v["markers"].as_array().expect("markers");
    assert!(markers.len() >= 4, "{v}");
    for m in markers {
        let id = m["id"].as_u64().expect("id");
        assert!((24..48).contains(&id), "marker {id} is not the target cube's");
        let z = m["position"][2].as_f64().expect("z");
        assert!((0.7..0.9).contains(&z), "marker {id} at z {z}");
        assert!(m["rotvec"].as_array().is_some_and(|a| a.len() == 3) && m["reprojection_px"].is_number());
    }
}

#[test]
fn vision_bad_input_is_a_clear_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cam = dir.path().join("cam.yml");
    std::fs::write(&cam, "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n").expect("write");
    let img = dir.path().join("x.png");
    std::fs::write(&img, b"not an image").expect("write");
    let out = softgrasp()
        .args(["vision", "detect"])
        .arg(&img)
        .arg("--camera")
        .arg(&cam)
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("missing field `camera_matrix`"),
        "{err}"
    );
    Intrinsics::pinhole(640, 480, 554.0)
        .save(&cam, &[])
        .expect("intrinsics");
    let out = softgrasp()
        .args(["vision", "detect"])
        .arg(&img)
        .arg("--camera")
        .arg(&cam)
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("x.png") && err.contains("not an image"),
        "{err}"
    );
    let cubes = dir.path().join("dup.toml");
    std::fs::write(
        &cubes,
        "[[cube]]\nid = 3\nedge = 0.06\ndictionary = \"DICT_4X4_50\"\nmarker_size = 0.025\n[[cube.face]]\nside = \"+z\"\nids = [1, 2, 2, 3]\n",
    )
    .expect("write");
    let out = softgrasp()
        .args(["vision", "detect"])
        .arg(&img)
        .arg("--camera")
        .arg(&cam)
        .arg("--cubes")
        .arg(&cubes)
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("dup.toml") && err.contains("duplicate marker id 2"),
        "{err}"
    );
    std::fs::write(
        &cubes,
        std::fs::read_to_string(&cubes)
            .expect("read")
            .replace("4X4_50", "4X4_77")
            .replace("2, 2", "2, 4"),
    )
    .expect("write");
    let out = softgrasp()
        .args(["vision", "detect"])
        .arg(&img)
        .arg("--camera")
        .arg(&cam)
        .arg("--cubes")
        .arg(&cubes)
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("unknown ArUco dictionary \"DICT_4X4_77\""),
        "{err}"
    );
}

/// `--camera` and `--cubes` are global: before the subcommand as well as after it; `--intrinsics FILE`
/// is the other spelling of the calibration; without either, a clear error.
#[test]
fn camera_options_go_before_or_after_the_subcommand() {
    let dir = tempfile::tempdir().expect("tempdir");
    let intr = Intrinsics::pinhole(640, 480, 554.0);
    let cam = dir.path().join("cam.yml");
    intr.save(&cam, &[]).expect("intrinsics");
    let set = CubeSet::builtin();
    let truth = Pose::new([0.02, 0.01, 0.75], [0.5, -0.6, 0.2]);
    let img =
        render_cubes(&intr, &[(set.get(0).expect("hand").clone(), truth)], 640, 480, 9).expect("render");
    let png = dir.path().join("scene.png");
    save_image(&png, &img).expect("png");
    let hand_toml = concat!(env!("CARGO_MANIFEST_DIR"), "/../cubes/hand.toml");
    let positions = |args: &[&std::ffi::OsStr]| -> serde_json::Value {
        let out = softgrasp().args(args).output().expect("run");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice(&out.stdout).expect("json")
    };
    let (c, p, h) = (cam.as_os_str(), png.as_os_str(), std::ffi::OsStr::new(hand_toml));
    let s = |t: &'static str| std::ffi::OsStr::new(t);
    let before = positions(&[
        s("--camera"),
        c,
        s("--cubes"),
        h,
        s("vision"),
        s("detect"),
        p,
        s("--json"),
    ]);
    let after = positions(&[
        s("vision"),
        s("detect"),
        p,
        s("--json"),
        s("--cubes"),
        h,
        s("--camera"),
        c,
    ]);
    let other = positions(&[s("vision"), s("detect"), p, s("--intrinsics"), c, s("--json")]);
    assert_eq!(before["cubes"], after["cubes"]);
    assert_eq!(before["cubes"], other["cubes"]);
    assert_eq!(before["cubes"][0]["id"], 0, "{before}");
    let out = softgrasp()
        .args(["vision", "detect"])
        .arg(&png)
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("needs the camera's intrinsics: --camera FILE"),
        "{err}"
    );
}
