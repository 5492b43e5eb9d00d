//! Done-when: cubes rendered at known poses (OpenCV drawing and warping) in 640x480 at ~80 cm; over 50
//! poses the median error is at most 3 mm and 2 degrees, and no worse than OpenCV's own Python pipeline
//! (ArucoDetector with sub-pixel corners + solvePnP) on the same saved images.

mod common;

use softgrasp_camera::{detect::read_image, render_cubes, Detector};
use softgrasp_hal::Pose;
use std::process::Command;

struct Stats {
    found: usize,
    pos_mm: Vec<f64>,
    ang_deg: Vec<f64>,
}

impl Stats {
    fn print(&self, name: &str) {
        println!(
            "{name:<38} found {:>2}/50  position median {:6.2} mm  p90 {:6.2} mm   orientation median {:5.2} deg  p90 {:5.2} deg",
            self.found,
            common::median(&self.pos_mm),
            common::percentile(&self.pos_mm, 0.9),
            common::median(&self.ang_deg),
            common::percentile(&self.ang_deg, 0.9)
        );
    }
}

#[test]
fn fifty_rendered_poses_beat_opencv_reference() {
    let py = softgrasp_testkit::python();
    let intr = common::camera();
    let set = common::cubes();
    let hand = set.get(0).expect("hand cube").clone();
    let poses = common::random_poses(50, 7);
    let dir = tempfile::tempdir().expect("tempdir");
    let mut paths = Vec::new();
    for (i, p) in poses.iter().enumerate() {
        let img = render_cubes(&intr, &[(hand.clone(), *p)], 640, 480, i as u64 + 1).expect("render");
        let path = dir.path().join(format!("{i:03}.png"));
        opencv::imgcodecs::imwrite(path.to_str().expect("utf8"), &img, &opencv::core::Vector::new())
            .expect("write");
        paths.push(path);
    }
    // The reference: OpenCV's Python pipeline on the same files, over the same cube's markers.
    let markers: serde_json::Map<String, serde_json::Value> = hand
        .placements()
        .iter()
        .map(|p| {
            (
                p.id.to_string(),
                serde_json::json!(p.corners.iter().map(|c| [c.x, c.y, c.z]).collect::<Vec<_>>()),
            )
        })
        .collect();
    let job = serde_json::json!({
        "camera_matrix": intr.camera_matrix, "distortion": intr.distortion, "dictionary": hand.dictionary.name,
        "markers": markers, "images": paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
    });
    let job_path = dir.path().join("job.json");
    let out_path = dir.path().join("out.json");
    std::fs::write(&job_path, job.to_string()).expect("job");
    let run = Command::new(&py)
        .arg(softgrasp_testkit::workspace_root().join("bench/camera_compare.py"))
        .arg("reference")
        .arg(&job_path)
        .arg(&out_path)
        .output()
        .expect("run python");
    assert!(
        run.status.success(),
        "the Python reference failed ({}); if cv2 is missing: {}\n{}",
        run.status,
        common::VENV_HELP,
        String::from_utf8_lossy(&run.stderr)
    );
    let out: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out_path).expect("out")).expect("json");
    let mut reference = Stats {
        found: 0,
        pos_mm: vec![],
        ang_deg: vec![],
    };
    for (r, truth) in out["results"].as_array().expect("results").iter().zip(&poses) {
        if r["found"].as_bool() != Some(true) {
            continue;
        }
        let v = |k: &str| -> [f64; 3] {
            let a: Vec<f64> = r[k]
                .as_array()
                .expect(k)
                .iter()
                .filter_map(|x| x.as_f64())
                .collect();
            [a[0], a[1], a[2]]
        };
        let p = Pose::new(v("tvec"), v("rvec"));
        reference.found += 1;
        reference.pos_mm.push(p.distance_to(truth) * 1000.0);
        reference.ang_deg.push(p.angle_to(truth).to_degrees());
    }
    let images: Vec<_> = paths.iter().map(|p| read_image(p).expect("read back")).collect();
    let ours = |edge: bool| {
        let mut det = Detector::new(&intr, &set).expect("detector");
        det.set_edge_refinement(edge);
        let mut s = Stats {
            found: 0,
            pos_mm: vec![],
            ang_deg: vec![],
        };
        for (img, truth) in images.iter().zip(&poses) {
            let d = det.detect(img).expect("detect");
            if let Some(c) = d.cubes.iter().find(|c| c.id == 0) {
                s.found += 1;
                s.pos_mm.push(c.pose().distance_to(truth) * 1000.0);
                s.ang_deg.push(c.pose().angle_to(truth).to_degrees());
            }
        }
        s
    };
    let plain = ours(false);
    let refined = ours(true);
    println!("OpenCV Python {}:", out["opencv_version"]);
    reference.print("reference (ArucoDetector subpix+solvePnP)");
    plain.print("softgrasp, OpenCV 4.6 subpix corners");
    refined.print("softgrasp, + edge refinement (default)");
    let (pm, am) = (common::median(&refined.pos_mm), common::median(&refined.ang_deg));
    assert!(
        refined.found >= 48,
        "found the cube in only {} of 50 images",
        refined.found
    );
    assert!(pm <= 3.0, "median position error {pm:.2} mm > 3 mm");
    assert!(am <= 2.0, "median orientation error {am:.2} deg > 2 deg");
    assert!(refined.found >= reference.found, "reference found more cubes");
    assert!(
        pm <= common::median(&reference.pos_mm),
        "worse than the reference in position"
    );
    assert!(
        am <= common::median(&reference.ang_deg),
        "worse than the reference in orientation"
    );
}

/// The marker corners themselves against their true projections, over the same 50 poses: the edge
/// model's job is to remove the inward bias that a close edge outside the marker (the face's edge,
/// 0.6 module away on the shipped cubes) gives a plain gradient-peak edge: 0.096 px on average without
/// it, 0.06 px with it. The bounds sit between the two, and well under OpenCV's own corners.
#[test]
fn corners_are_not_pulled_inward() {
    let intr = common::camera();
    let set = common::cubes();
    let hand = set.get(0).expect("hand cube").clone();
    let placements = hand.placements();
    let det = Detector::new(&intr, &set).expect("detector");
    let (mut inward, mut squared, mut n) = (0.0, 0.0, 0.0);
    for (i, pose) in common::random_poses(50, 7).iter().enumerate() {
        let img = render_cubes(&intr, &[(hand.clone(), *pose)], 640, 480, i as u64 + 1).expect("render");
        let iso = pose.to_isometry();
        for m in det.detect_markers(&img).expect("detect") {
            let Some(pl) = placements.iter().find(|p| p.id == m.id) else {
                continue;
            };
            let truth = pl.corners.map(|c| {
                let q = iso * c;
                intr.project_pinhole([q.x, q.y, q.z])
            });
            let centre = [
                truth.iter().map(|t| t[0]).sum::<f64>() / 4.0,
                truth.iter().map(|t| t[1]).sum::<f64>() / 4.0,
            ];
            for (found, t) in m.corners.iter().zip(&truth) {
                let (ex, ey) = (found[0] - t[0], found[1] - t[1]);
                let (rx, ry) = (t[0] - centre[0], t[1] - centre[1]);
                inward -= (ex * rx + ey * ry) / rx.hypot(ry);
                squared += ex * ex + ey * ey;
                n += 1.0;
            }
        }
    }
    assert!(n > 600.0, "only {n} corners found");
    let (inward, rms) = (inward / n, (squared / n).sqrt());
    println!("{n} corners: mean inward error {inward:.4} px, rms error {rms:.4} px");
    assert!(
        inward.abs() < 0.08,
        "corners lie {inward:.3} px inside their true place on average"
    );
    assert!(rms < 0.34, "corner rms error {rms:.3} px");
}
