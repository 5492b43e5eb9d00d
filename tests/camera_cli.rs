//! `--camera` end to end through the real binary: a headless run that babbles and reaches on detection
//! from rendered images (`--camera sim-render`), a run on a real capture source (an image sequence
//! through OpenCV's videoio) that ends mid-run with a clear error, `camera calibrate` on board views
//! and `camera sheets`, and the option errors.

use softgrasp_camera::calibrate::{render_board_view, CharucoSpec};
use softgrasp_camera::detect::save_image;
use softgrasp_camera::{render_cubes, CubeSet, Intrinsics};
use softgrasp_engine::joints::JointAngles;
use softgrasp_engine::Pose;
use softgrasp_eval::{hand_cube_at, sim_engine};
use softgrasp_sim::SimConfig;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

mod common;
use common::{bin, copy_dir, text};

fn pose_arg(p: &Pose) -> String {
    p.position
        .iter()
        .chain(&p.rotvec)
        .map(|v| format!("{v:.6}"))
        .collect::<Vec<_>>()
        .join(",")
}

/// Models trained once on the simulator's ideal camera (the learned maps do not depend on how the
/// camera finds the cubes; only the detections do).
fn trained_session() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().expect("tempdir").keep();
        let session = dir.join("session");
        let script = format!(
            "save {s}\nstiffness 1\nbabble modulation samples=200 seed=3\ntrain modulation\n\
             babble ik samples=2000 seed=3\ntrain ik epochs=200\nsave {s}\n",
            s = session.display()
        );
        let path = dir.join("train.txt");
        std::fs::write(&path, script).expect("script");
        let o = bin().arg("run").arg(&path).output().expect("run");
        assert!(o.status.success(), "{}", text(&o));
        session
    })
}

/// Events of a `run --json`: one JSON object a line.
fn events(o: &Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// The summary of the last finished reach job.
fn last_reach(ev: &[serde_json::Value]) -> serde_json::Value {
    let s = ev.iter().rev().find_map(|e| {
        let text = e.to_string();
        (text.contains("\"reach\"") && text.contains("\"measured\"") && text.contains("\"observed\""))
            .then(|| find_key(e, "measured").map(|_| e.clone()))
            .flatten()
    });
    s.unwrap_or_else(|| panic!("no reach summary in {} events", ev.len()))
}

fn find_key<'a>(v: &'a serde_json::Value, key: &str) -> Option<&'a serde_json::Value> {
    match v {
        serde_json::Value::Object(m) => m.get(key).or_else(|| m.values().find_map(|x| find_key(x, key))),
        serde_json::Value::Array(a) => a.iter().find_map(|x| find_key(x, key)),
        _ => None,
    }
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
        .unwrap_or_default()
}

#[test]
fn sim_render_babbles_and_reaches_on_detection_from_rendered_images() {
    let session = trained_session();
    let dir = tempfile::tempdir().expect("tempdir");
    let (_engine, handle) = sim_engine(&SimConfig::default(), 1);
    let target = hand_cube_at(&handle, &JointAngles([0.3, -0.4, 0.9, 0.8, 0.0]));
    // The default target cube sits where the gripper goes and would hide the hand cube in the picture;
    // this reach is to a pose, so it is taken away first.
    // A copy of the session, so babbling does not append to the shared one.
    let copy = dir.path().join("copy");
    copy_dir(session, &copy);
    let script = format!(
        "load {s}\nexpect devices.camera == rendered(simulator-truth)\nstiffness 1\nremove 1\nbabble ik samples=10 seed=9\nexpect learned.ik_samples == 2010\n\
         reach pose={t} refine=true\nexpect last.error_cm < 1.0\n",
        s = copy.display(),
        t = pose_arg(&target)
    );
    let path = dir.path().join("reach.txt");
    std::fs::write(&path, script).expect("script");
    let o = bin()
        .args(["--camera", "sim-render", "run"])
        .arg(&path)
        .arg("--json")
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", text(&o));
    let ev = events(&o);
    let summary = last_reach(&ev);
    let measured = floats(find_key(&summary, "measured").expect("measured"));
    let observed = find_key(&summary, "observed").expect("observed");
    let observed = Pose::new(
        floats(&observed["position"]).try_into().expect("position"),
        floats(&observed["rotvec"]).try_into().expect("rotvec"),
    );
    // Ground truth: where the hand cube really is with the arm at its final joints.
    let q: [f64; 5] = measured.try_into().expect("five joints");
    let truth = hand_cube_at(&handle, &JointAngles(q));
    let reached_cm = truth.distance_to(&target) * 100.0;
    let detection_mm = observed.distance_to(&truth) * 1000.0;
    println!("sim-render reach: true error {reached_cm:.2} cm, detection error {detection_mm:.2} mm");
    assert!(
        reached_cm < 1.5,
        "the hand ended {reached_cm:.2} cm from the target"
    );
    assert!(
        detection_mm < 8.0,
        "the rendered detection is {detection_mm:.2} mm off the truth"
    );
}

#[test]
fn image_sequence_camera_feeds_a_reach_then_ends_with_a_clear_error() {
    let session = trained_session();
    let dir = tempfile::tempdir().expect("tempdir");
    let sim = SimConfig::default();
    // The simulator camera's intrinsics, as a user gets them for its stream.
    let cam = dir.path().join("cam.yml");
    let o = bin()
        .args(["sim", "intrinsics", "--out"])
        .arg(&cam)
        .output()
        .expect("sim intrinsics");
    assert!(o.status.success(), "{}", text(&o));
    let intr = Intrinsics::load(&cam).expect("the written intrinsics load");
    let set = CubeSet::builtin();
    let (_engine, handle) = sim_engine(&sim, 1);
    let target = hand_cube_at(&handle, &JointAngles([0.5, -0.2, 1.2, 0.6, 0.0]));
    // Frame 0: the target cube; then 25 frames of the hand cube 4 mm beside it, as a camera would see
    // the hand after the move. 26 frames in all: the second reach finds the stream at its end.
    let frames = dir.path().join("frames");
    std::fs::create_dir_all(&frames).expect("mkdir");
    let mut beside = target;
    beside.position[0] += 0.004;
    for i in 0..26u64 {
        let (id, pose) = if i == 0 { (1, target) } else { (0, beside) };
        let img = render_cubes(
            &intr,
            &[(set.get(id).expect("cube").clone(), pose)],
            640,
            480,
            i + 1,
        )
        .expect("render");
        save_image(&frames.join(format!("{i:03}.png")), &img).expect("frame");
    }
    let script = dir.path().join("reach.txt");
    std::fs::write(
        &script,
        format!(
            "load {}\nstiffness 1\nreach target=1\nexpect last.error_cm < 1.0\nreach target=1\n",
            session.display()
        ),
    )
    .expect("script");
    let o = bin()
        .arg("--camera")
        .arg(frames.join("%03d.png"))
        .arg("--intrinsics")
        .arg(&cam)
        .arg("run")
        .arg(&script)
        .output()
        .expect("run");
    let out = text(&o);
    assert!(!o.status.success(), "the second reach should fail: {out}");
    assert!(
        out.contains("ok: last.error_cm"),
        "the first reach did not finish: {out}"
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("stopped delivering frames") && stderr.contains("after 26 frames"),
        "{out}"
    );
    assert!(!stderr.contains("panicked"), "{out}");
}

#[test]
fn camera_options_and_sources_are_checked() {
    let dir = tempfile::tempdir().expect("tempdir");
    let script = dir.path().join("s.txt");
    std::fs::write(&script, "stiffness 1\n").expect("script");
    let run = |args: &[&str]| {
        let o = bin().args(args).arg("run").arg(&script).output().expect("run");
        assert!(!o.status.success(), "{args:?} should fail: {}", text(&o));
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    let e = run(&["--camera", "/no/such/video.avi"]);
    assert!(
        e.contains("no such video file") && e.contains("--camera /no/such/video.avi"),
        "{e}"
    );
    let video = dir.path().join("v.avi");
    std::fs::write(&video, b"not a video").expect("write");
    let e = run(&["--camera", video.to_str().expect("utf8")]);
    assert!(e.contains("needs --intrinsics FILE"), "{e}");
    let cam = dir.path().join("cam.yml");
    Intrinsics::pinhole(640, 480, 554.0)
        .save(&cam, &[])
        .expect("intrinsics");
    let e = run(&[
        "--camera",
        video.to_str().expect("utf8"),
        "--intrinsics",
        cam.to_str().expect("utf8"),
    ]);
    assert!(e.contains("cannot open it"), "{e}");
    let e = run(&[
        "--camera",
        "sim-render",
        "--intrinsics",
        cam.to_str().expect("utf8"),
    ]);
    assert!(
        e.contains("renders at the simulator camera's own intrinsics"),
        "{e}"
    );
    // `eval` takes sim-render (see eval_reach_runs_on_detection_from_rendered_images), not a real camera,
    // which cannot see its simulated worlds; `eval servo` stays on the ideal camera and says so.
    let o = bin()
        .args(["eval", "reach", "--camera", video.to_str().expect("utf8")])
        .output()
        .expect("run");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("a real camera cannot see"),
        "{}",
        text(&o)
    );
    let o = bin()
        .args(["eval", "servo", "--camera", "sim-render"])
        .output()
        .expect("run");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("`eval servo` pokes the fingers on the simulator's ideal camera"),
        "{}",
        text(&o)
    );
    let bad_cubes = dir.path().join("c.toml");
    std::fs::write(
        &bad_cubes,
        "[[cube]]\nid = 1\nedge = 0.06\ndictionary = \"DICT_9X9_1\"\n",
    )
    .expect("write");
    let e = run(&[
        "--camera",
        "sim-render",
        "--cubes",
        bad_cubes.to_str().expect("utf8"),
    ]);
    assert!(e.contains("c.toml"), "{e}");
}

/// `eval reach --camera sim-render` (the option after the subcommand): the learner's view comes from
/// rendered images detected with OpenCV. Every trial saw the hand cube, and what it saw agrees with the
/// simulator's truth; with a cube file that lacks the hand cube the same trials see nothing, so the
/// detections did come from the pictures.
#[test]
fn eval_reach_runs_on_detection_from_rendered_images() {
    let session = trained_session();
    let eval = |extra: &[&str]| -> serde_json::Value {
        let o = bin()
            .args([
                "eval",
                "reach",
                "--trials",
                "3",
                "--json",
                "--camera",
                "sim-render",
            ])
            .arg("--session")
            .arg(session)
            .args(extra)
            .output()
            .expect("eval");
        assert!(o.status.success(), "{}", text(&o));
        serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", text(&o)))
    };
    let report = eval(&["--refine"]);
    let trials = report["trials"].as_array().expect("trials");
    assert_eq!(trials.len(), 3);
    for t in trials {
        let truth = t["error_cm"].as_f64().expect("error_cm");
        let seen = t["observed_error_cm"]
            .as_f64()
            .unwrap_or_else(|| panic!("trial {} saw no hand cube: {t}", t["trial"]));
        println!("eval reach on sim-render: true error {truth:.2} cm, camera saw {seen:.2} cm");
        assert!(truth < 3.0, "trial {}: {truth:.2} cm from the target", t["trial"]);
        assert!(
            (seen - truth).abs() < 1.0,
            "trial {}: the camera saw {seen:.2} cm, the truth is {truth:.2} cm",
            t["trial"]
        );
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let targets_only = dir.path().join("targets.toml");
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../cubes/target.toml");
    std::fs::copy(shipped, &targets_only).expect("copy");
    // No --refine: a refinement needs the hand cube in view, and here it cannot be.
    let blind = eval(&["--cubes", targets_only.to_str().expect("utf8")]);
    for t in blind["trials"].as_array().expect("trials") {
        assert!(
            t["observed_error_cm"].is_null(),
            "without the hand cube's file the camera still saw it: {t}"
        );
    }
}

#[test]
fn calibrate_and_sheets_commands_write_their_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let truth = Intrinsics {
        camera_matrix: [[600.0, 0.0, 318.0], [0.0, 600.0, 242.0], [0.0, 0.0, 1.0]],
        distortion: vec![-0.08, 0.02, 0.0, 0.0, 0.0],
        width: 640,
        height: 480,
    };
    let spec = CharucoSpec::default();
    let views = dir.path().join("views");
    std::fs::create_dir_all(&views).expect("mkdir");
    let poses = [
        ([0.0, 0.0, 0.45], [0.0, 0.0, 0.0]),
        ([-0.1, -0.06, 0.5], [0.45, 0.3, 0.1]),
        ([0.1, -0.06, 0.5], [0.45, -0.35, -0.1]),
        ([-0.1, 0.07, 0.5], [-0.4, 0.35, 0.05]),
        ([0.1, 0.07, 0.5], [-0.4, -0.4, 0.2]),
        ([0.0, 0.0, 0.6], [0.6, 0.0, 0.0]),
        ([0.0, 0.0, 0.6], [0.0, 0.6, 0.3]),
    ];
    for (i, (p, r)) in poses.iter().enumerate() {
        let img = render_board_view(&spec, &truth, &Pose::new(*p, *r), i as u64 + 1).expect("view");
        save_image(&views.join(format!("v{i}.png")), &img).expect("save");
    }
    std::fs::write(views.join("junk.png"), b"not an image").expect("junk");
    let out = dir.path().join("cam.yml");
    // A junk image among the views is a clear error naming it.
    let o = bin()
        .args(["camera", "calibrate"])
        .arg(&views)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run");
    assert!(
        !o.status.success() && String::from_utf8_lossy(&o.stderr).contains("junk.png"),
        "{}",
        text(&o)
    );
    std::fs::remove_file(views.join("junk.png")).expect("rm");
    let o = bin()
        .args(["camera", "calibrate"])
        .arg(&views)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", text(&o));
    let got = Intrinsics::load(&out).expect("load");
    for (want, have) in [
        (truth.fx(), got.fx()),
        (truth.fy(), got.fy()),
        (truth.cx(), got.cx()),
        (truth.cy(), got.cy()),
    ] {
        assert!(
            (have - want).abs() / want < 0.02,
            "{have} vs {want}\n{}",
            text(&o)
        );
    }
    // The calibration is usable by `vision detect` as it is: a cube seen through the true camera (with
    // its distortion) comes out where it is.
    let set = CubeSet::builtin();
    let cube_pose = Pose::new([0.04, -0.03, 0.7], [0.5, 0.8, -0.3]);
    let img = render_cubes(
        &truth,
        &[(set.get(1).expect("target").clone(), cube_pose)],
        640,
        480,
        3,
    )
    .expect("render");
    let png = dir.path().join("cube.png");
    save_image(&png, &img).expect("save");
    let o = bin()
        .args(["vision", "detect"])
        .arg(&png)
        .arg("--camera")
        .arg(&out)
        .arg("--json")
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let c = &v["cubes"][0];
    let got_pose = Pose::new(
        floats(&c["position"]).try_into().expect("position"),
        floats(&c["rotvec"]).try_into().expect("rotvec"),
    );
    let mm = got_pose.distance_to(&cube_pose) * 1000.0;
    assert!(
        mm < 10.0 && got_pose.angle_to(&cube_pose) < 3f64.to_radians(),
        "{mm:.1} mm: {v}"
    );
    let sheets = dir.path().join("sheets");
    let o = bin()
        .args(["camera", "sheets", "--out"])
        .arg(&sheets)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", text(&o));
    for f in [
        "cube-0-hand.png",
        "cube-1-target.png",
        "cube-2-target2.png",
        "cubes.pdf",
    ] {
        assert!(sheets.join(f).is_file(), "{f} missing: {}", text(&o));
    }
    // The printed sheet, photographed head-on by a camera of the sheet's size: all 24 hand cube markers.
    let sheet_cam = dir.path().join("sheet-cam.yml");
    Intrinsics::pinhole(2480, 3508, 3000.0)
        .save(&sheet_cam, &[])
        .expect("intrinsics");
    let o = bin()
        .args(["vision", "markers"])
        .arg(sheets.join("cube-0-hand.png"))
        .arg("--camera")
        .arg(&sheet_cam)
        .args(["--marker-length", "0.025", "--json"])
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let mut ids: Vec<u64> = v["markers"]
        .as_array()
        .expect("markers")
        .iter()
        .filter_map(|m| m["id"].as_u64())
        .collect();
    ids.sort();
    assert_eq!(ids, (0..24).collect::<Vec<u64>>(), "hand cube sheet ids");
}

/// A camera that cannot be opened: softgrasp's own error on stderr naming `--camera`, and what OpenCV and
/// FFmpeg said about it in the log file at warn level, not raw on the terminal (where it would land in
/// the TUI's screen or the progress bar).
#[test]
fn opencv_and_ffmpeg_messages_go_to_the_log_not_the_terminal() {
    let dir = tempfile::tempdir().expect("tempdir");
    let script = dir.path().join("s.txt");
    std::fs::write(&script, "stiffness 1\n").expect("script");
    let cam = dir.path().join("cam.yml");
    Intrinsics::pinhole(640, 480, 554.0)
        .save(&cam, &[])
        .expect("intrinsics");
    // A file that is no video (FFmpeg and OpenCV's backends complain) and an image sequence with no
    // images (CAP_IMAGES complains).
    let video = dir.path().join("v.avi");
    std::fs::write(&video, b"RIFF\0\0\0\0AVI not a video at all").expect("write");
    let frames = dir.path().join("frames").join("%04d.png");
    std::fs::create_dir_all(frames.parent().expect("parent")).expect("frames dir");
    for (k, source) in [video, frames].iter().enumerate() {
        let logs = dir.path().join(format!("logs{k}"));
        let o = bin()
            .env("SOFTGRASP_LOG_DIR", &logs)
            .env("SOFTGRASP_LOG", "info")
            .args(["--camera", source.to_str().expect("utf8")])
            .args(["--intrinsics", cam.to_str().expect("utf8")])
            .arg("run")
            .arg(&script)
            .output()
            .expect("run");
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{}", text(&o));
        assert!(stderr.contains("--camera"), "{stderr}");
        for raw in ["[ WARN", "[ERROR", "global cap", " @ 0x", "CAP_IMAGES:"] {
            assert!(
                !stderr.contains(raw),
                "raw OpenCV/FFmpeg output {raw:?} on stderr: {stderr}"
            );
        }
        let log = std::fs::read_to_string(logs.join("softgrasp.log")).expect("the log file");
        let native: Vec<&str> = log
            .lines()
            .filter(|l| l.contains(" WARN ") && (l.contains(" opencv:") || l.contains(" ffmpeg:")))
            .collect();
        assert!(
            !native.is_empty(),
            "no OpenCV/FFmpeg warning in the log for {source:?}:\n{log}"
        );
    }
}
