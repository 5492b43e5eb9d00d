//! Hard views of a cube, rendered with OpenCV: edge-on (two faces at 45 degrees, or one face and one at
//! a grazing angle), partly occluded, and single faces seen nearly head-on, where a planar target has two
//! poses that fit (the IPPE ambiguity): the detector must resolve it or report it with the other pose.
//! Also the range of distances the detector's tuned parameters (threshold windows, smallest marker) must
//! still cover.

mod common;

use opencv::core::{Rect, Scalar};
use opencv::imgproc;
use softgrasp_camera::{render_cubes, CubeSpec, Detector, Intrinsics};
use softgrasp_hal::Pose;

fn setup() -> (Intrinsics, CubeSpec, Detector) {
    let intr = common::camera();
    let set = common::cubes();
    let det = Detector::new(&intr, &set).expect("detector");
    (intr, set.get(1).expect("target cube").clone(), det)
}

fn pose(p: [f64; 3], axis: [f64; 3], deg: f64) -> Pose {
    let r = common::rotation(axis, deg).scaled_axis();
    Pose::new(p, [r.x, r.y, r.z])
}

fn errors(got: &Pose, truth: &Pose) -> (f64, f64) {
    (got.distance_to(truth) * 1000.0, got.angle_to(truth).to_degrees())
}

#[test]
fn edge_on_cubes_are_found() {
    let (intr, cube, det) = setup();
    let cases = [
        // An edge toward the camera: two faces at 45 degrees each.
        (
            "edge toward the camera",
            pose([0.02, 0.01, 0.8], [0.0, 1.0, 0.0], 45.0),
        ),
        (
            "edge toward the camera, tilted",
            pose([-0.05, 0.03, 0.8], [0.3, 1.0, 0.0], 45.0),
        ),
        // One face nearly frontal, its neighbour at a grazing 80 degrees (unreadable).
        (
            "one face, neighbour grazing",
            pose([0.0, 0.0, 0.8], [0.0, 1.0, 0.0], 10.0),
        ),
        // Both visible faces steep: 70 and 20 degrees.
        ("steep faces", pose([0.06, -0.04, 0.85], [1.0, 0.2, 0.0], 70.0)),
    ];
    for (i, (name, truth)) in cases.iter().enumerate() {
        let img = render_cubes(&intr, &[(cube.clone(), *truth)], 640, 480, i as u64 + 1).expect("render");
        let d = det.detect(&img).expect("detect");
        let c = d
            .cubes
            .iter()
            .find(|c| c.id == cube.id)
            .unwrap_or_else(|| panic!("{name}: not found"));
        let (mm, deg) = errors(&c.pose(), truth);
        println!(
            "{name}: faces {:?} markers {:?}: {mm:.2} mm {deg:.2} deg",
            c.faces, c.markers
        );
        assert!(mm < 10.0 && deg < 3.0, "{name}: {mm:.2} mm {deg:.2} deg");
    }
}

#[test]
fn partly_occluded_cube_is_found_from_what_is_left() {
    let (intr, cube, det) = setup();
    let truth = pose([0.0, 0.0, 0.8], [0.4, 1.0, 0.1], 40.0);
    let mut img = render_cubes(&intr, &[(cube.clone(), truth)], 640, 480, 9).expect("render");
    let full = det.detect(&img).expect("detect");
    let all = full.cubes[0].markers.len();
    // An object in front covering the cube's left part (the cube spans about 60-70 px around the centre).
    let centre = intr.project_pinhole(truth.position);
    imgproc::rectangle(
        &mut img,
        Rect::new(0, 0, centre[0] as i32 + 2, 480),
        Scalar::all(60.0),
        -1,
        imgproc::LINE_8,
        0,
    )
    .expect("occluder");
    let d = det.detect(&img).expect("detect");
    let c = d
        .cubes
        .iter()
        .find(|c| c.id == cube.id)
        .expect("occluded cube not found");
    let (mm, deg) = errors(&c.pose(), &truth);
    println!(
        "occluded: {} of {all} markers ({:?}, faces {:?}): {mm:.2} mm {deg:.2} deg",
        c.markers.len(),
        c.markers,
        c.faces
    );
    assert!(c.markers.len() < all, "the occluder hid nothing");
    assert!(mm < 8.0 && deg < 4.0, "{mm:.2} mm {deg:.2} deg");
}

/// Single faces nearly head-on, tilted 3 to 15 degrees (a 5.5 cm face at 80 cm): no confident wrong
/// pose. Each result is within 3 degrees of the truth or flagged ambiguous with the other pose beside it.
#[test]
fn single_face_ambiguity_is_resolved_or_reported() {
    let (intr, cube, det) = setup();
    let mut rng_axes = common::random_poses(40, 11).into_iter();
    let (mut right, mut reported, mut with_alt, mut alt_right) = (0, 0, 0, 0);
    for i in 0..40 {
        // The -z face toward the camera (identity orientation), tilted 2-12 degrees about a random axis.
        let axis = rng_axes.next().expect("pose").rotvec;
        let tilt = 3.0 + 12.0 * (i as f64 / 39.0);
        let x = -0.1 + 0.2 * ((i * 7) % 40) as f64 / 39.0;
        let truth = pose([x, 0.02, 0.8], axis, tilt);
        let img = render_cubes(&intr, &[(cube.clone(), truth)], 640, 480, 100 + i).expect("render");
        let d = det.detect(&img).expect("detect");
        let c = d.cubes.iter().find(|c| c.id == cube.id).expect("cube not found");
        assert_eq!(c.faces, vec!["-z"], "case {i}: expected a single face");
        let (mm, deg) = errors(&c.pose(), &truth);
        let ok = mm < 10.0 && deg < 3.0;
        let alt_ok = c
            .alternative
            .as_ref()
            .map(|a| errors(&Pose::new(a.position, a.rotvec), &truth))
            .is_some_and(|(m, d)| m < 10.0 && d < 3.0);
        if c.alternative.is_some() {
            with_alt += 1;
        }
        let alt_deg = c
            .alternative
            .as_ref()
            .map(|a| errors(&Pose::new(a.position, a.rotvec), &truth).1);
        println!(
            "case {i:2} tilt {tilt:4.1}: {mm:5.1} mm {deg:5.1} deg  ambiguous {}  alternative {:?} deg  rms {:.3} vs {:?}",
            c.ambiguous,
            alt_deg.map(|d| (d * 10.0).round() / 10.0),
            c.reprojection_px,
            c.alternative.as_ref().map(|a| (a.reprojection_px * 1000.0).round() / 1000.0)
        );
        if ok {
            right += 1;
        }
        // A confident answer is right (within 3 degrees); anything further off is flagged.
        if !ok {
            // A wrong answer must not come out confident: it is flagged, with the other pose beside it.
            assert!(
                c.ambiguous && c.alternative.is_some(),
                "case {i} (tilt {tilt:.1} deg): wrong pose ({mm:.1} mm, {deg:.1} deg) not reported ambiguous: {c:?}"
            );
        }
        if alt_ok {
            alt_right += 1;
        }
        if c.ambiguous {
            reported += 1;
            let alt = c
                .alternative
                .as_ref()
                .expect("an ambiguous result carries the other pose");
            assert!(alt.reprojection_px.is_finite());
        }
    }
    println!(
        "single faces: {right}/40 right, {reported} reported ambiguous, {with_alt} with an alternative, \
         {alt_right} with the alternative right"
    );
    // Measured: 26 of 40 within 3 degrees, all the others flagged (head-on faces are truly ambiguous).
    assert!(right >= 20, "only {right} of 40 single-face poses right");
}

/// The detector's parameters (fewer threshold windows than OpenCV's default, a smallest marker fitted to
/// the cubes) still find the cube from 30 cm (markers ~50 px) to 1 m (~14 px), in several
/// orientations, within 2.5 % of the distance (a single face 1 m away is ~1 cm off in depth; at 80 cm
/// the accuracy test's median is 2 mm). NOT covered: at 1.15 m one view (35 deg about [0.3, 1, 0.1])
/// comes out 86 mm off, from the only 2 markers decoded; OpenCV's default windows decode the same 2.
#[test]
fn cubes_are_found_across_the_workspace_distances() {
    let (intr, cube, det) = setup();
    let orientations = [
        ([0.3, 1.0, 0.1], 35.0),
        ([1.0, 0.2, -0.3], 60.0),
        ([0.1, 0.3, 1.0], 25.0),
    ];
    let mut seed = 100;
    for z in [0.3, 0.45, 0.6, 0.8, 1.0] {
        for (axis, deg) in orientations {
            seed += 1;
            let truth = pose([0.03 * z, -0.02 * z, z], axis, deg);
            let img = render_cubes(&intr, &[(cube.clone(), truth)], 640, 480, seed).expect("render");
            let d = det.detect(&img).expect("detect");
            let c = d
                .cubes
                .iter()
                .find(|c| c.id == cube.id)
                .unwrap_or_else(|| panic!("at {z} m, {deg} deg about {axis:?}: not found"));
            let (mm, ang) = errors(&c.pose(), &truth);
            println!(
                "{z:.2} m {deg:>4} deg: markers {:?}: {mm:.2} mm {ang:.2} deg",
                c.markers
            );
            assert!(
                mm < 25.0 * z && ang < 3.0,
                "at {z} m, {deg} deg about {axis:?}: {mm:.2} mm {ang:.2} deg"
            );
        }
    }
}
