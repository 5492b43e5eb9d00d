//! Done-when (issue 17, live camera): on images softgrasp's renderer did not make, detection finds every
//! marker OpenCV 4.7+'s `ArucoDetector` finds, at the same place, and reports no id that is not in the
//! image.
//!
//! tests/fixtures/real_images.py draws the images with OpenCV-Python's own functions (generateImageMarker,
//! warpPerspective, area shrinking, blur, noise, a JPEG round trip): 8 cm printed markers with a white
//! quiet zone on tables darker and lighter than the paper, the shipped cubes on both, partly occluded
//! markers, 0.3-1.2 m from the test camera. It runs the pip wheel's ArucoDetector on each (the reference)
//! and writes what it drew and what the reference found. Single markers go through
//! `Detector::markers_only` (what `softgrasp vision markers` runs), cubes through `Detector::new` with the
//! shipped cubes and `detect` (what `softgrasp vision detect` runs).

mod common;

use serde::Deserialize;
use softgrasp_camera::{detect::read_image, ArucoDict, CubeSet, DetectedMarker, Detector};
use softgrasp_hal::Pose;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

/// Images per case, and the fixture's seed. SOFTGRASP_RECALL_PER_CASE and SOFTGRASP_RECALL_SEED draw
/// other or more images; SOFTGRASP_RECALL_IMAGES=DIR reads a folder the fixture wrote before instead.
const PER_CASE: usize = 10;
const SEED: u64 = 17;

fn env_or(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .map(|v| {
            v.parse()
                .unwrap_or_else(|_| panic!("{name}={v}: not a whole number"))
        })
        .unwrap_or(default)
}
/// "At the same place": each of our corners within this distance of the reference's or of the drawn
/// one, pixels (the reference's own corners are up to 6 px off the drawn ones on small, steep markers).
const SAME_PLACE_PX: f64 = 2.0;
/// A marker of ours that the reference did not find, and that no occluder touches, is where it was drawn
/// when each corner is within this of the drawn corners, pixels; farther off it is a failed corner fit.
/// (Every marker of ours must have its centre inside the drawn square of its id, or it is a misread.)
const DRAWN_PLACE_PX: f64 = 3.0;

#[derive(Deserialize)]
struct Manifest {
    opencv_version: String,
    images: Vec<Image>,
}

#[derive(Deserialize)]
struct Image {
    file: String,
    case: String,
    background: String,
    distance_m: f64,
    dictionary: String,
    markers: Vec<Drawn>,
    cubes: Vec<CubeTruth>,
    reference: Vec<Found>,
}

/// A marker the fixture drew: true corners, and the fraction of it an occluder hides.
#[derive(Deserialize)]
struct Drawn {
    dictionary: String,
    id: u32,
    corners: [[f64; 2]; 4],
    occluded: f64,
}

#[derive(Deserialize)]
struct Found {
    id: u32,
    corners: [[f64; 2]; 4],
}

#[derive(Deserialize)]
struct CubeTruth {
    id: u32,
    rvec: [f64; 3],
    tvec: [f64; 3],
}

/// Largest distance between corresponding corners, pixels.
fn corner_distance(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
        .fold(0.0, f64::max)
}

/// Largest over the corners of the distance from ours to the nearer of the reference's corner and the
/// drawn one, pixels: a corner where the reference's is off and ours is right is at its place.
fn nearer_distance(ours: &[[f64; 2]; 4], reference: &[[f64; 2]; 4], drawn: Option<&[[f64; 2]; 4]>) -> f64 {
    (0..4)
        .map(|k| {
            let d = |q: &[f64; 2]| (ours[k][0] - q[0]).hypot(ours[k][1] - q[1]);
            drawn.map_or(d(&reference[k]), |t| d(&reference[k]).min(d(&t[k])))
        })
        .fold(0.0, f64::max)
}

/// Whether `p` lies inside the convex quad `q` (either winding).
fn inside(q: &[[f64; 2]; 4], p: [f64; 2]) -> bool {
    let side = |k: usize| {
        let (a, b) = (q[k], q[(k + 1) % 4]);
        (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
    };
    let s: Vec<f64> = (0..4).map(side).collect();
    s.iter().all(|&v| v >= 0.0) || s.iter().all(|&v| v <= 0.0)
}

fn quad(q: &[[f64; 2]; 4]) -> String {
    let p: Vec<String> = q.iter().map(|c| format!("({:.1}, {:.1})", c[0], c[1])).collect();
    p.join(" ")
}

fn centre(q: &[[f64; 2]; 4]) -> [f64; 2] {
    [
        q.iter().map(|c| c[0]).sum::<f64>() / 4.0,
        q.iter().map(|c| c[1]).sum::<f64>() / 4.0,
    ]
}

#[derive(Default)]
struct CaseStats {
    images: usize,
    reference: usize,
    found: usize,
    beyond_reference: usize,
    false_ids: usize,
    misplaced: usize,
    duplicates: usize,
    vs_reference_px: Vec<f64>,
    ours_vs_truth_px: Vec<f64>,
    reference_vs_truth_px: Vec<f64>,
    cube_error_mm: Vec<f64>,
}

/// Run the fixture into `dir` and read its manifest.
fn fixture(dir: &Path, seed: u64, per_case: u64) -> Manifest {
    let intr = common::camera();
    let script = softgrasp_testkit::workspace_root().join("drivers/camera/tests/fixtures/real_images.py");
    let run = Command::new(softgrasp_testkit::python())
        .arg(&script)
        .arg(dir)
        .args(["--seed", &seed.to_string(), "--per-case", &per_case.to_string()])
        .arg("--cubes")
        .arg(softgrasp_testkit::workspace_root().join("cubes"))
        .args([
            "--width",
            &intr.width.to_string(),
            "--height",
            &intr.height.to_string(),
        ])
        .args(["--fx", &intr.fx().to_string(), "--fy", &intr.fy().to_string()])
        .args(["--cx", &intr.cx().to_string(), "--cy", &intr.cy().to_string()])
        .output()
        .expect("run the fixture");
    assert!(
        run.status.success(),
        "{} failed ({}); if cv2 is missing: {}\n{}",
        script.display(),
        run.status,
        common::VENV_HELP,
        String::from_utf8_lossy(&run.stderr)
    );
    read_manifest(dir)
}

fn read_manifest(dir: &Path) -> Manifest {
    let text = std::fs::read_to_string(dir.join("manifest.json")).expect("manifest");
    serde_json::from_str(&text).expect("manifest json")
}

/// Check our detections on one image against what was drawn and what the reference found; failures
/// go to `failures`.
fn check(img: &Image, ours: &[DetectedMarker], s: &mut CaseStats, failures: &mut Vec<String>) {
    let what = format!(
        "{} ({}, {} background, {:.2} m)",
        img.file, img.case, img.background, img.distance_m
    );
    s.images += 1;
    let drawn = |id: u32| {
        img.markers
            .iter()
            .find(|m| m.id == id && m.dictionary == img.dictionary)
    };
    for r in &img.reference {
        s.reference += 1;
        let truth = drawn(r.id).map(|d| &d.corners);
        if let Some(t) = truth {
            s.reference_vs_truth_px.push(corner_distance(&r.corners, t));
        }
        let best = ours
            .iter()
            .filter(|m| m.id == r.id)
            .map(|m| (nearer_distance(&m.corners, &r.corners, truth), m))
            .min_by(|a, b| a.0.total_cmp(&b.0));
        match best {
            Some((e, _)) if e <= SAME_PLACE_PX => {
                s.found += 1;
                s.vs_reference_px.push(e);
            }
            Some((e, m)) => failures.push(format!(
                "{what}: id {} found {e:.2} px from the reference's corners {} and the drawn ones: ours {}",
                r.id,
                quad(&r.corners),
                quad(&m.corners)
            )),
            None => failures.push(format!("{what}: id {} that the reference found is missed", r.id)),
        }
    }
    let mut seen: BTreeMap<u32, usize> = BTreeMap::new();
    for m in ours {
        *seen.entry(m.id).or_default() += 1;
        let Some(d) = drawn(m.id) else {
            s.false_ids += 1;
            failures.push(format!("{what}: id {} reported, not in the image", m.id));
            continue;
        };
        // A misread: an id that is in the image, reported somewhere else (a quad across two markers of a
        // grazing face can read as a third's id).
        if !inside(&d.corners, centre(&m.corners)) {
            s.false_ids += 1;
            failures.push(format!(
                "{what}: id {} reported at {}, drawn at {}",
                m.id,
                quad(&m.corners),
                quad(&d.corners)
            ));
            continue;
        }
        let e = corner_distance(&m.corners, &d.corners);
        if d.occluded == 0.0 {
            s.ours_vs_truth_px.push(e);
        }
        // A marker the reference found was checked against it above; one it did not find must be
        // where it is drawn.
        if img.reference.iter().any(|r| r.id == m.id) {
            continue;
        }
        s.beyond_reference += 1;
        if d.occluded == 0.0 && e > DRAWN_PLACE_PX {
            s.misplaced += 1;
            failures.push(format!(
                "{what}: id {} (not found by the reference) reported {e:.2} px from where it is drawn \
                 ({:.0} % hidden): corners {} drawn {}",
                m.id,
                100.0 * d.occluded,
                quad(&m.corners),
                quad(&d.corners)
            ));
        }
    }
    for (id, n) in seen.into_iter().filter(|&(_, n)| n > 1) {
        s.duplicates += n - 1;
        failures.push(format!("{what}: id {id} reported {n} times"));
    }
}

fn summary(v: &[f64]) -> String {
    if v.is_empty() {
        return "-".into();
    }
    format!(
        "{:.2} / {:.2}",
        common::median(v),
        v.iter().copied().fold(0.0, f64::max)
    )
}

#[test]
fn finds_every_marker_the_opencv_4_7_reference_finds_and_no_false_ids() {
    let (seed, per_case) = (
        env_or("SOFTGRASP_RECALL_SEED", SEED),
        env_or("SOFTGRASP_RECALL_PER_CASE", PER_CASE as u64),
    );
    let tmp = tempfile::tempdir().expect("tempdir");
    let (dir, manifest) = match std::env::var_os("SOFTGRASP_RECALL_IMAGES") {
        Some(d) => (std::path::PathBuf::from(&d), read_manifest(Path::new(&d))),
        None => (tmp.path().to_path_buf(), fixture(tmp.path(), seed, per_case)),
    };
    let intr = common::camera();
    let cubes = CubeSet::builtin();
    let cube_detector = Detector::new(&intr, &cubes).expect("cube detector");
    let mut single: BTreeMap<String, Detector> = BTreeMap::new();
    let mut stats: BTreeMap<String, CaseStats> = BTreeMap::new();
    let mut failures = Vec::new();
    for img in &manifest.images {
        let frame = read_image(&dir.join(&img.file)).expect("read image");
        let s = stats.entry(img.case.clone()).or_default();
        let ours = if !img.case.contains("cube") {
            let det = single.entry(img.dictionary.clone()).or_insert_with(|| {
                let d = ArucoDict::by_name(&img.dictionary).expect("dictionary");
                Detector::markers_only(&intr, d).expect("marker detector")
            });
            det.detect_markers(&frame).expect("detect markers")
        } else {
            let found = cube_detector.detect(&frame).expect("detect");
            for truth in &img.cubes {
                if let Some(c) = found.cubes.iter().find(|c| c.id == truth.id) {
                    let t = Pose::new(truth.tvec, truth.rvec);
                    s.cube_error_mm.push(c.pose().distance_to(&t) * 1000.0);
                }
            }
            found.markers
        };
        check(img, &ours, s, &mut failures);
    }
    println!(
        "Reference: pip cv2 {} ArucoDetector (default parameters, sub-pixel corners); images from {}",
        manifest.opencv_version,
        match std::env::var_os("SOFTGRASP_RECALL_IMAGES") {
            Some(d) => d.to_string_lossy().into_owned(),
            None => format!("the fixture, seed {seed}, {per_case} a case"),
        }
    );
    println!(
        "| case | images | reference markers | found by us (<= {SAME_PLACE_PX} px of reference or truth) | \
         recall | ours beyond reference | false ids (not drawn, or drawn elsewhere) | misplaced | \
         duplicates | ours vs reference or truth px (median / max) | ours vs truth px | \
         reference vs truth px | cube position error mm |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (case, s) in &stats {
        println!(
            "| {case} | {} | {} | {} | {:.1} % | {} | {} | {} | {} | {} | {} | {} | {} |",
            s.images,
            s.reference,
            s.found,
            100.0 * s.found as f64 / s.reference.max(1) as f64,
            s.beyond_reference,
            s.false_ids,
            s.misplaced,
            s.duplicates,
            summary(&s.vs_reference_px),
            summary(&s.ours_vs_truth_px),
            summary(&s.reference_vs_truth_px),
            summary(&s.cube_error_mm),
        );
    }
    // The fixture must have given the reference something to find in every case, or the case tests
    // nothing.
    for (case, s) in &stats {
        assert!(
            s.reference > 0,
            "case {case}: the reference found no marker at all"
        );
    }
    assert!(
        failures.is_empty(),
        "{} failure(s):\n{}",
        failures.len(),
        failures.join("\n")
    );
}
