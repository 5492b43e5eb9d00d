//! ArUco detection and pose: markers in a frame, then each cube's pose from all of its visible markers.
//!
//! Per cube: the face with the most visible markers gives both IPPE solutions (the two poses a planar
//! target admits); each seeds `solvePnP` (ITERATIVE, extrinsic guess) over every visible corner of the
//! cube, refined by `solvePnPRefineLM`; the lower RMS reprojection error wins. With several faces the
//! points are not coplanar and the wrong seed converges badly or onto the right pose; with one face the
//! two can fit almost equally, and then the result says `ambiguous`.
//!
//! Markers: candidate quads and their bits as OpenCV finds and reads them, grouped as OpenCV 4.7+ does
//! (`candidates`, on OpenCV 4.6's primitives), then each marker's corners from its edges
//! ([`crate::refine`]).

mod candidates;
mod contours;
mod polygon;

use crate::cube::{CubeSet, CubeSpec, MarkerPlacement, Side};
use crate::dictionary::ArucoDict;
use crate::error::{CameraError, CvContext, Result};
use crate::intrinsics::Intrinsics;
use candidates::{centre, contains, Candidates, Decoded};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use opencv::aruco;
use opencv::calib3d;
use opencv::core::{self, Mat, Point2d, Point2f, Point3d, Ptr, Vector};
use opencv::imgproc;
use opencv::prelude::*;
use serde::Serialize;
use softgrasp_hal::Pose;
use std::collections::HashMap;

/// One pose hypothesis: rotation vector, translation (metres), RMS reprojection error (pixels).
type PoseCandidate = ([f64; 3], [f64; 3], f64);

/// When the runner-up pose of a single visible face fits within this factor of the best RMS error, the
/// two cannot be told apart from the image: the detection is reported ambiguous.
pub const AMBIGUITY_RATIO: f64 = 1.5;

/// A marker whose corners sit this far (RMS, pixels) off the fitted cube is taken as misdetected and the
/// cube is fitted again without it.
const OUTLIER_PX: f64 = 4.0;

/// OpenCV's adaptive-threshold window sizes (min, max, step), pixels: windows 3, 13 and 23, OpenCV's
/// default. Close cube faces need the 23-px pass: with a 13-px window the thin white gaps of a blurred,
/// foreshortened face go dark and a marker's border joins its neighbour's. On 540 images of the recall
/// fixture (tests/recall.rs; 2183 markers that OpenCV 4.7+ finds) OpenCV 4.6's candidates from windows 3
/// and 13 held 2134 of them, from all three windows every one, and no two windows did (3 and 23: 2111;
/// 5, 7, 9, 11 or 13 with 23: 2002-2084). The bench scene at 0.8 m, rendered crisply, needs only 3 and
/// 13; the third window costs about 0.35 ms a frame (box filter, comparison, contours).
pub const THRESHOLD_WINDOWS: (i32, i32, i32) = (3, 23, 10);

/// Smallest marker perimeter OpenCV considers, as a fraction of the image's larger side: 0.04 of 640 px
/// is a 6.4-px square, about a pixel a module for a 4x4 marker, the least that can be decoded at all
/// (OpenCV's default 0.03 also traces smaller contours that can never be markers).
pub const MIN_MARKER_PERIMETER_RATE: f64 = 0.04;

/// One detected marker: OpenCV's corners (TL, TR, BR, BL of the marker's own image), pixels.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DetectedMarker {
    pub dictionary: &'static str,
    pub id: u32,
    pub corners: [[f64; 2]; 4],
}

impl DetectedMarker {
    /// Area of the marker's image quad, square pixels.
    pub fn area_px(&self) -> f64 {
        let c = &self.corners;
        let mut a = 0.0;
        for i in 0..4 {
            let j = (i + 1) % 4;
            a += c[i][0] * c[j][1] - c[j][0] * c[i][1];
        }
        a.abs() / 2.0
    }
}

/// Pose of a single marker (OpenCV's marker frame).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MarkerPose {
    pub id: u32,
    /// Metres, camera frame.
    pub position: [f64; 3],
    /// Rotation vector, radians, camera frame.
    pub rotvec: [f64; 3],
    /// RMS distance between detected and reprojected corners, pixels.
    pub reprojection_px: f64,
    /// The other IPPE solution fits within [`AMBIGUITY_RATIO`].
    pub ambiguous: bool,
    pub corners: [[f64; 2]; 4],
}

/// The runner-up pose (the other IPPE branch), when there was one.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AlternativePose {
    pub position: [f64; 3],
    pub rotvec: [f64; 3],
    pub reprojection_px: f64,
}

/// Pose of one cube from all of its visible markers.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CubePose {
    pub id: u32,
    pub name: String,
    /// Cube centre, metres, camera frame.
    pub position: [f64; 3],
    /// Rotation vector of the cube frame, radians, camera frame.
    pub rotvec: [f64; 3],
    /// RMS distance between detected and reprojected corners over all markers used, pixels.
    pub reprojection_px: f64,
    /// Only one face was seen and the other IPPE branch fits almost as well: the orientation may be the
    /// mirror one.
    pub ambiguous: bool,
    pub alternative: Option<AlternativePose>,
    /// Marker ids used in the fit.
    pub markers: Vec<u32>,
    /// Marker ids seen but dropped as outliers.
    pub rejected: Vec<u32>,
    /// Faces the markers used lie on.
    pub faces: Vec<&'static str>,
}

impl CubePose {
    pub fn pose(&self) -> Pose {
        Pose::new(self.position, self.rotvec)
    }
}

/// Everything found in one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Detection {
    pub markers: Vec<DetectedMarker>,
    pub cubes: Vec<CubePose>,
}

/// Where a marker id lives: which cube, and its placement on it.
#[derive(Debug, Clone)]
struct Known {
    cube: usize,
    placement: MarkerPlacement,
}

pub struct Detector {
    intrinsics: Intrinsics,
    k: Mat,
    dist: Mat,
    params: Ptr<aruco::DetectorParameters>,
    dicts: Vec<(ArucoDict, Ptr<aruco::Dictionary>)>,
    cubes: CubeSet,
    known: HashMap<(i32, u32), Known>,
    edge_refine: bool,
}

/// Convert a pose (rvec, tvec) to an isometry.
fn iso_from(rvec: [f64; 3], tvec: [f64; 3]) -> Isometry3<f64> {
    Pose::new(tvec, rvec).to_isometry()
}

fn vec3_of(m: &Mat) -> Result<[f64; 3]> {
    let mut m64 = Mat::default();
    m.convert_to(&mut m64, core::CV_64F, 1.0, 0.0).cv("pose vector")?;
    let v = m64.data_typed::<f64>().cv("pose vector")?;
    if v.len() != 3 {
        return Err(CameraError::Invalid {
            what: "pose vector".into(),
            reason: format!("{} values, expected 3", v.len()),
        });
    }
    Ok([v[0], v[1], v[2]])
}

fn mat3(v: [f64; 3]) -> Result<Mat> {
    Mat::from_slice(&v)
        .and_then(|m| m.reshape(1, 3).and_then(|r| r.try_clone()))
        .cv("pose vector")
}

impl Detector {
    /// A detector for the cubes in `cubes` (it also reports every other marker of their dictionaries).
    pub fn new(intrinsics: &Intrinsics, cubes: &CubeSet) -> Result<Detector> {
        let mut dicts: Vec<ArucoDict> = Vec::new();
        for c in &cubes.cubes {
            if !dicts.contains(&c.dictionary) {
                dicts.push(c.dictionary);
            }
        }
        let mut known = HashMap::new();
        for (i, c) in cubes.cubes.iter().enumerate() {
            for p in c.placements() {
                known.insert(
                    (c.dictionary.code, p.id),
                    Known {
                        cube: i,
                        placement: p,
                    },
                );
            }
        }
        Self::build(intrinsics, cubes.clone(), dicts, known)
    }

    /// A detector of single markers of one dictionary (no cubes).
    pub fn markers_only(intrinsics: &Intrinsics, dictionary: ArucoDict) -> Result<Detector> {
        Self::build(intrinsics, CubeSet::default(), vec![dictionary], HashMap::new())
    }

    fn build(
        intrinsics: &Intrinsics,
        cubes: CubeSet,
        dicts: Vec<ArucoDict>,
        known: HashMap<(i32, u32), Known>,
    ) -> Result<Detector> {
        let mut params = aruco::DetectorParameters::create().cv("detector parameters")?;
        params.set_corner_refinement_method(aruco::CORNER_REFINE_NONE);
        let (min, max, step) = THRESHOLD_WINDOWS;
        params.set_adaptive_thresh_win_size_min(min);
        params.set_adaptive_thresh_win_size_max(max);
        params.set_adaptive_thresh_win_size_step(step);
        params.set_min_marker_perimeter_rate(MIN_MARKER_PERIMETER_RATE);
        let dicts = dicts
            .into_iter()
            .map(|d| Ok((d, d.load()?)))
            .collect::<Result<Vec<_>>>()?;
        Ok(Detector {
            intrinsics: intrinsics.clone(),
            k: intrinsics.camera_mat()?,
            dist: intrinsics.distortion_mat()?,
            params,
            dicts,
            cubes,
            known,
            edge_refine: true,
        })
    }

    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    pub fn cubes(&self) -> &CubeSet {
        &self.cubes
    }

    /// The detection's parameters, to tune: OpenCV's `DetectorParameters` (threshold windows and
    /// constant, sizes, polygon accuracy, close-candidate grouping, bit reading), which `candidates`
    /// reads as OpenCV does, and the corner method used without the edge refinement.
    pub fn params_mut(&mut self) -> &mut Ptr<aruco::DetectorParameters> {
        &mut self.params
    }

    /// Turn the edge-based corner refinement ([`crate::refine`]) on or off (on by default; off leaves
    /// OpenCV's sub-pixel corners as they are).
    pub fn set_edge_refinement(&mut self, on: bool) {
        self.edge_refine = on;
        // The edge fit starts best from the plain contour corners: OpenCV 4.6's cornerSubPix window
        // (5 px) spans neighbouring bits on small markers and scatters corners by 1-2 px.
        let method = if on {
            aruco::CORNER_REFINE_NONE
        } else {
            aruco::CORNER_REFINE_SUBPIX
        };
        self.params.set_corner_refinement_method(method);
    }

    /// Markers in an 8-bit grey, BGR or BGRA image.
    pub fn detect_markers(&self, image: &Mat) -> Result<Vec<DetectedMarker>> {
        let gray = gray_view(image)?;
        let mut out = Vec::new();
        let sampler = if self.edge_refine {
            Some(crate::refine::Sampler::new(&gray)?)
        } else {
            None
        };
        let subpix =
            !self.edge_refine && self.params.corner_refinement_method() == aruco::CORNER_REFINE_SUBPIX;
        let candidates = Candidates::find(&gray, &self.params)?;
        for (dict, d) in &self.dicts {
            let cells = (d.marker_size() + 2) as f64;
            for m in merge_same_marker(candidates.decode_groups(&gray, d)?) {
                // The first quad the edge refinement takes, else the decoded one as it is: where one
                // window's contour runs out along the paper's edge at a corner (its corner 10 px off,
                // and no edge to refine there) another window's is right.
                let corners = match &sampler {
                    Some(s) => std::iter::once(&m.corners)
                        .chain(&m.alternatives)
                        .find_map(|q| s.refine(q, cells))
                        .unwrap_or(m.corners),
                    None if subpix => self.corner_subpix(&gray, &m.corners)?,
                    None => m.corners,
                };
                out.push(DetectedMarker {
                    dictionary: dict.name,
                    id: m.id,
                    corners,
                });
            }
        }
        Ok(out)
    }

    /// OpenCV's sub-pixel corners (cornerSubPix with the parameters' window and criteria), what
    /// `detectMarkers` gives with CORNER_REFINE_SUBPIX.
    fn corner_subpix(&self, gray: &Mat, c: &[[f64; 2]; 4]) -> Result<[[f64; 2]; 4]> {
        let mut pts: Vector<Point2f> = c.iter().map(|p| Point2f::new(p[0] as f32, p[1] as f32)).collect();
        let win = self.params.corner_refinement_win_size();
        let criteria = core::TermCriteria::new(
            core::TermCriteria_COUNT + core::TermCriteria_EPS,
            self.params.corner_refinement_max_iterations(),
            self.params.corner_refinement_min_accuracy(),
        )
        .cv("term criteria")?;
        imgproc::corner_sub_pix(
            gray,
            &mut pts,
            core::Size::new(win, win),
            core::Size::new(-1, -1),
            criteria,
        )
        .cv("cornerSubPix")?;
        let mut out = *c;
        for (o, p) in out.iter_mut().zip(pts.iter()) {
            *o = [p.x as f64, p.y as f64];
        }
        Ok(out)
    }

    /// Markers and cube poses in one image.
    pub fn detect(&self, image: &Mat) -> Result<Detection> {
        let markers = self.drop_misread_twins(self.detect_markers(image)?)?;
        let cubes = self.cube_poses(&markers)?;
        Ok(Detection { markers, cubes })
    }

    /// Every marker of a cube exists once, so one of its ids found at two places is at least one misread
    /// (a quad across two markers of a grazing face can decode as another marker's id). Each such id
    /// keeps the detection that the cube's other markers, fitted alone, project best; the others are
    /// dropped. An id with no other marker of its cube to check it against keeps every detection (the
    /// fit then takes the largest).
    fn drop_misread_twins(&self, markers: Vec<DetectedMarker>) -> Result<Vec<DetectedMarker>> {
        let mut twins: HashMap<(usize, u32), Vec<usize>> = HashMap::new();
        for (i, m) in markers.iter().enumerate() {
            if let Some(k) = self.known_marker(m) {
                twins.entry((k.cube, m.id)).or_default().push(i);
            }
        }
        let mut dropped = vec![false; markers.len()];
        for ((cube, _), idx) in twins.iter().filter(|(_, v)| v.len() > 1) {
            // The cube's markers seen once (so not this id).
            let others: Vec<(&DetectedMarker, &MarkerPlacement)> = markers
                .iter()
                .filter_map(|m| self.known_marker(m).map(|k| (m, k)))
                .filter(|(m, k)| k.cube == *cube && twins.get(&(k.cube, m.id)).is_some_and(|v| v.len() == 1))
                .map(|(m, k)| (m, &k.placement))
                .collect();
            let Some(fit) = self.fit_cube(&self.cubes.cubes[*cube], others)? else {
                continue;
            };
            let Some(placement) = self.known_marker(&markers[idx[0]]).map(|k| &k.placement) else {
                continue;
            };
            let obj: Vec<[f64; 3]> = placement.corners.iter().map(|c| [c.x, c.y, c.z]).collect();
            let mut best: Option<(usize, f64)> = None;
            for &i in idx {
                let e = self.rms(&obj, &markers[i].corners, fit.rotvec, fit.position)?;
                if best.is_none_or(|(_, b)| e < b) {
                    best = Some((i, e));
                }
            }
            for &i in idx {
                dropped[i] = best.is_some_and(|(b, _)| b != i);
            }
        }
        Ok(markers
            .into_iter()
            .zip(dropped)
            .filter_map(|(m, d)| (!d).then_some(m))
            .collect())
    }

    /// Where on which cube `m` is; None for a marker on no cube.
    fn known_marker(&self, m: &DetectedMarker) -> Option<&Known> {
        let code = self
            .dicts
            .iter()
            .find(|(d, _)| d.name == m.dictionary)
            .map(|(d, _)| d.code)?;
        self.known.get(&(code, m.id))
    }

    /// Pose of each marker alone (OpenCV's marker frame, side `marker_length` metres), from both IPPE
    /// solutions of the square.
    pub fn marker_poses(&self, markers: &[DetectedMarker], marker_length: f64) -> Result<Vec<MarkerPose>> {
        if !(marker_length.is_finite() && marker_length > 0.0) {
            return Err(CameraError::Invalid {
                what: "marker length".into(),
                reason: format!("must be a positive length in metres, got {marker_length}"),
            });
        }
        let h = marker_length / 2.0;
        let obj = [[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]];
        let mut out = Vec::new();
        for m in markers {
            let sols = self.ippe(&obj, &m.corners, calib3d::SOLVEPNP_IPPE_SQUARE)?;
            let Some(best) = sols.first() else { continue };
            let ambiguous = sols
                .get(1)
                .is_some_and(|s| s.2 < AMBIGUITY_RATIO * best.2.max(1e-3));
            out.push(MarkerPose {
                id: m.id,
                position: best.1,
                rotvec: best.0,
                reprojection_px: best.2,
                ambiguous,
                corners: m.corners,
            });
        }
        Ok(out)
    }

    /// IPPE on coplanar points (z = 0): up to two (rvec, tvec, rms px), best first.
    fn ippe(&self, obj: &[[f64; 3]], img: &[[f64; 2]; 4], flag: i32) -> Result<Vec<PoseCandidate>> {
        let img: Vec<[f64; 2]> = img.to_vec();
        self.ippe_points(obj, &img, flag)
    }

    fn ippe_points(&self, obj: &[[f64; 3]], img: &[[f64; 2]], flag: i32) -> Result<Vec<PoseCandidate>> {
        let o: Vector<Point3d> = obj.iter().map(|p| Point3d::new(p[0], p[1], p[2])).collect();
        let i: Vector<Point2d> = img.iter().map(|p| Point2d::new(p[0], p[1])).collect();
        let mut rvecs: Vector<Mat> = Vector::new();
        let mut tvecs: Vector<Mat> = Vector::new();
        let mut errs = Mat::default();
        let method = if flag == calib3d::SOLVEPNP_IPPE_SQUARE {
            calib3d::SolvePnPMethod::SOLVEPNP_IPPE_SQUARE
        } else {
            calib3d::SolvePnPMethod::SOLVEPNP_IPPE
        };
        let n = calib3d::solve_pnp_generic(
            &o,
            &i,
            &self.k,
            &self.dist,
            &mut rvecs,
            &mut tvecs,
            false,
            method,
            &core::no_array(),
            &core::no_array(),
            &mut errs,
        )
        .cv("IPPE pose")?;
        let mut out = Vec::new();
        for s in 0..(n.max(0) as usize).min(rvecs.len()) {
            let r = vec3_of(&rvecs.get(s).cv("IPPE rvec")?)?;
            let t = vec3_of(&tvecs.get(s).cv("IPPE tvec")?)?;
            let rms = self.rms(obj, img, r, t)?;
            if rms.is_finite() && t[2] > 0.0 {
                out.push((r, t, rms));
            }
        }
        out.sort_by(|a, b| a.2.total_cmp(&b.2));
        Ok(out)
    }

    /// `obj` projected at (rvec, tvec), pixels.
    fn project(&self, obj: &[[f64; 3]], r: [f64; 3], t: [f64; 3]) -> Result<Vector<Point2d>> {
        let o: Vector<Point3d> = obj.iter().map(|p| Point3d::new(p[0], p[1], p[2])).collect();
        let mut proj: Vector<Point2d> = Vector::with_capacity(obj.len());
        calib3d::project_points_def(&o, &mat3(r)?, &mat3(t)?, &self.k, &self.dist, &mut proj)
            .cv("projecting")?;
        Ok(proj)
    }

    /// RMS distance in pixels between `img` and `obj` projected at (rvec, tvec).
    fn rms(&self, obj: &[[f64; 3]], img: &[[f64; 2]], r: [f64; 3], t: [f64; 3]) -> Result<f64> {
        let proj = self.project(obj, r, t)?;
        Ok(rms_of(proj.iter().zip(img)))
    }

    /// LM refinement (solvePnPRefineLM) over all points from a seed; returns (rvec, tvec, rms).
    fn refine(
        &self,
        obj: &[[f64; 3]],
        img: &[[f64; 2]],
        seed: &Isometry3<f64>,
    ) -> Result<([f64; 3], [f64; 3], f64)> {
        let o: Vector<Point3d> = obj.iter().map(|p| Point3d::new(p[0], p[1], p[2])).collect();
        let i: Vector<Point2d> = img.iter().map(|p| Point2d::new(p[0], p[1])).collect();
        let seed_pose = Pose::from_isometry(seed);
        let mut rvec = mat3(seed_pose.rotvec)?;
        let mut tvec = mat3(seed_pose.position)?;
        // The IPPE seed is already in the right basin, so Levenberg-Marquardt from it is all the refinement
        // needed (a seeded ITERATIVE solvePnP first ran the same minimisation twice).
        let criteria = core::TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 30, 1e-10)
            .cv("term criteria")?;
        calib3d::solve_pnp_refine_lm(&o, &i, &self.k, &self.dist, &mut rvec, &mut tvec, criteria)
            .cv("solvePnPRefineLM")?;
        let r = vec3_of(&rvec)?;
        let t = vec3_of(&tvec)?;
        let rms = self.rms(obj, img, r, t)?;
        Ok((r, t, rms))
    }

    /// Pose of every cube that has at least one visible marker.
    pub fn cube_poses(&self, markers: &[DetectedMarker]) -> Result<Vec<CubePose>> {
        // Group markers by cube; for a marker id seen twice keep the larger image.
        let mut per_cube: HashMap<usize, Vec<(&DetectedMarker, &MarkerPlacement)>> = HashMap::new();
        for m in markers {
            if let Some(k) = self.known_marker(m) {
                let list = per_cube.entry(k.cube).or_default();
                if let Some(prev) = list.iter_mut().find(|(pm, _)| pm.id == m.id) {
                    if m.area_px() > prev.0.area_px() {
                        prev.0 = m;
                    }
                } else {
                    list.push((m, &k.placement));
                }
            }
        }
        let mut out = Vec::new();
        let mut order: Vec<_> = per_cube.into_iter().collect();
        order.sort_by_key(|(c, _)| self.cubes.cubes[*c].id);
        for (ci, list) in order {
            let cube = &self.cubes.cubes[ci];
            if let Some(p) = self.fit_cube(cube, list)? {
                out.push(p);
            }
        }
        Ok(out)
    }

    fn fit_cube(
        &self,
        cube: &CubeSpec,
        mut list: Vec<(&DetectedMarker, &MarkerPlacement)>,
    ) -> Result<Option<CubePose>> {
        let mut rejected = Vec::new();
        loop {
            let Some(fit) = self.fit_once(cube, &list)? else {
                return Ok(None);
            };
            // Drop the worst marker if it is far off the fit and enough remain to fit without it.
            if list.len() > 2 {
                // One projection of every corner, then each marker's four.
                let obj: Vec<[f64; 3]> = list
                    .iter()
                    .flat_map(|(_, p)| p.corners.iter().map(|c| [c.x, c.y, c.z]))
                    .collect();
                let proj = self.project(&obj, fit.rotvec, fit.position)?;
                let mut worst: Option<(usize, f64)> = None;
                for (idx, (m, _)) in list.iter().enumerate() {
                    let e = rms_of(
                        (idx * 4..idx * 4 + 4)
                            .filter_map(|k| proj.get(k).ok())
                            .zip(&m.corners),
                    );
                    if worst.is_none_or(|(_, w)| e > w) {
                        worst = Some((idx, e));
                    }
                }
                if let Some((idx, e)) = worst {
                    if e > OUTLIER_PX {
                        rejected.push(list[idx].0.id);
                        list.remove(idx);
                        continue;
                    }
                }
            }
            let mut fit = fit;
            fit.rejected = rejected;
            return Ok(Some(fit));
        }
    }

    fn fit_once(
        &self,
        cube: &CubeSpec,
        list: &[(&DetectedMarker, &MarkerPlacement)],
    ) -> Result<Option<CubePose>> {
        if list.is_empty() {
            return Ok(None);
        }
        // The seed face: most visible markers, then the largest image area.
        let mut faces: Vec<(Side, usize, f64)> = Vec::new();
        for (m, p) in list {
            match faces.iter_mut().find(|f| f.0 == p.side) {
                Some(f) => {
                    f.1 += 1;
                    f.2 += m.area_px();
                }
                None => faces.push((p.side, 1, m.area_px())),
            }
        }
        faces.sort_by(|a, b| b.1.cmp(&a.1).then(b.2.total_cmp(&a.2)));
        let seed_side = faces[0].0;
        let face = cube
            .faces
            .iter()
            .find(|f| f.side == seed_side)
            .ok_or_else(|| CameraError::Invalid {
                what: format!("cube {}", cube.id),
                reason: format!("face {} missing from its spec", seed_side.name()),
            })?;
        let mut face_obj = Vec::new();
        let mut face_img = Vec::new();
        for (m, p) in list.iter().filter(|(_, p)| p.side == seed_side) {
            for k in 0..4 {
                face_obj.push([p.face_corners[k][0], p.face_corners[k][1], 0.0]);
                face_img.push(m.corners[k]);
            }
        }
        let seeds = self.ippe_points(&face_obj, &face_img, calib3d::SOLVEPNP_IPPE)?;
        // Face frame in the cube frame: the camera-from-cube pose is camera-from-face * face-from-cube.
        let cube_from_face = Isometry3::from_parts(
            Translation3::from(face.center(cube.edge).coords),
            UnitQuaternion::from_matrix(&seed_side.rotation()),
        );
        let face_from_cube = cube_from_face.inverse();
        let mut obj = Vec::new();
        let mut img = Vec::new();
        for (m, p) in list {
            for k in 0..4 {
                let c: Point3<f64> = p.corners[k];
                obj.push([c.x, c.y, c.z]);
                img.push(m.corners[k]);
            }
        }
        let mut fits = Vec::new();
        for (r, t, _) in &seeds {
            let seed = iso_from(*r, *t) * face_from_cube;
            let fit = self.refine(&obj, &img, &seed)?;
            if fit.1[2] > 0.0 && fit.2.is_finite() {
                fits.push(fit);
            }
        }
        fits.sort_by(|a, b| a.2.total_cmp(&b.2));
        let Some(best) = fits.first().copied() else {
            return Ok(None);
        };
        // The runner-up only counts as an alternative if it is a different pose.
        let alt = fits.get(1).copied().filter(|a| {
            let d = Pose::new(a.1, a.0);
            let b = Pose::new(best.1, best.0);
            d.angle_to(&b) > 2f64.to_radians() || d.distance_to(&b) > 0.005
        });
        let single_face = faces.len() == 1;
        let distinct = |a: &PoseCandidate| {
            let d = Pose::new(a.1, a.0);
            let b = Pose::new(best.1, best.0);
            d.angle_to(&b) > 2f64.to_radians() || d.distance_to(&b) > 0.005
        };
        // On one face the two refinements can slide into one basin of a flat valley: the orientation is
        // then no better determined than IPPE's two branches say, so their fit decides the ambiguity and
        // the other (unrefined) branch is the alternative.
        let alt = match alt {
            Some(a) => Some(a),
            None if single_face
                && seeds.len() == 2
                && seeds[1].2 < AMBIGUITY_RATIO * seeds[0].2.max(1e-3) =>
            {
                let iso = iso_from(seeds[1].0, seeds[1].1) * face_from_cube;
                let p = Pose::from_isometry(&iso);
                let rms = self.rms(&obj, &img, p.rotvec, p.position)?;
                Some((p.rotvec, p.position, rms)).filter(distinct)
            }
            None => None,
        };
        let ambiguous = single_face && alt.is_some_and(|a| a.2 < AMBIGUITY_RATIO * best.2.max(1e-3));
        let mut face_names: Vec<&'static str> = faces.iter().map(|f| f.0.name()).collect();
        face_names.sort();
        Ok(Some(CubePose {
            id: cube.id,
            name: cube.name.clone(),
            position: best.1,
            rotvec: best.0,
            reprojection_px: best.2,
            ambiguous,
            alternative: alt.map(|a| AlternativePose {
                position: a.1,
                rotvec: a.0,
                reprojection_px: a.2,
            }),
            markers: list.iter().map(|(m, _)| m.id).collect(),
            rejected: Vec::new(),
            faces: face_names,
        }))
    }
}

/// One entry per marker: the same marker decoded twice (two windows' outlines that were not close
/// enough to group, both decoding) is one marker, its first decoding kept and the other's quads added
/// to its alternatives. Detections of one id apart from each other are separate markers (two prints of a
/// marker). Order: first appearance.
fn merge_same_marker(found: Vec<Decoded>) -> Vec<Decoded> {
    let mut out: Vec<Decoded> = Vec::with_capacity(found.len());
    for d in found {
        let same = out.iter_mut().find(|k| {
            k.id == d.id
                && (contains(&k.corners, centre(&d.corners)) || contains(&d.corners, centre(&k.corners)))
        });
        match same {
            Some(k) => {
                k.alternatives.push(d.corners);
                k.alternatives.extend(d.alternatives);
            }
            None => out.push(d),
        }
    }
    out
}

/// RMS distance between projected and detected points, pixels (0 for none).
fn rms_of<'a>(pairs: impl Iterator<Item = (Point2d, &'a [f64; 2])>) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (p, q) in pairs {
        sum += (p.x - q[0]).powi(2) + (p.y - q[1]).powi(2);
        n += 1;
    }
    (sum / n.max(1) as f64).sqrt()
}

/// Grey copy of an 8-bit image (1, 3 or 4 channels).
pub fn to_gray(image: &Mat) -> Result<Mat> {
    Ok(match gray_view(image)? {
        Gray::Borrowed(m) => m.try_clone().cv("copy")?,
        Gray::Owned(m) => m,
    })
}

/// A continuous 8-bit grey image: the input itself when it already is one (no copy per frame), else a
/// converted copy.
enum Gray<'a> {
    Borrowed(&'a Mat),
    Owned(Mat),
}

impl std::ops::Deref for Gray<'_> {
    type Target = Mat;
    fn deref(&self) -> &Mat {
        match self {
            Gray::Borrowed(m) => m,
            Gray::Owned(m) => m,
        }
    }
}

fn gray_view(image: &Mat) -> Result<Gray<'_>> {
    if image.empty() {
        return Err(CameraError::Invalid {
            what: "image".into(),
            reason: "empty".into(),
        });
    }
    if image.depth() != core::CV_8U {
        return Err(CameraError::Invalid {
            what: "image".into(),
            reason: format!("pixel depth {} is not 8-bit", image.depth()),
        });
    }
    let code = match image.channels() {
        1 if image.is_continuous() => return Ok(Gray::Borrowed(image)),
        1 => return Ok(Gray::Owned(image.try_clone().cv("copy")?)),
        3 => imgproc::COLOR_BGR2GRAY,
        4 => imgproc::COLOR_BGRA2GRAY,
        n => {
            return Err(CameraError::Invalid {
                what: "image".into(),
                reason: format!("{n} channels (want 1, 3 or 4)"),
            })
        }
    };
    let mut gray = Mat::default();
    imgproc::cvt_color_def(image, &mut gray, code).cv("to grey")?;
    Ok(Gray::Owned(gray))
}

/// Read an image file, with a clear error when it is missing or not an image.
pub fn read_image(path: &std::path::Path) -> Result<Mat> {
    let err = |reason: String| CameraError::Image {
        path: path.display().to_string(),
        reason,
    };
    if !path.is_file() {
        return Err(err("no such file".into()));
    }
    let name = path.to_str().ok_or_else(|| err("path is not UTF-8".into()))?;
    let img = opencv::imgcodecs::imread(name, opencv::imgcodecs::IMREAD_COLOR)
        .map_err(|e| err(format!("cannot decode: {}", e.message)))?;
    if img.empty() {
        return Err(err(
            "not an image OpenCV can decode (PNG, JPEG, BMP, TIFF, ...)".into()
        ));
    }
    Ok(img)
}

/// Angle between two rotation vectors, radians.
pub fn rotvec_angle(a: [f64; 3], b: [f64; 3]) -> f64 {
    UnitQuaternion::from_scaled_axis(Vector3::from(a))
        .angle_to(&UnitQuaternion::from_scaled_axis(Vector3::from(b)))
}

/// Write an image file (format from the extension), with a clear error naming the path.
pub fn save_image(path: &std::path::Path, image: &Mat) -> Result<()> {
    let err = |reason: String| CameraError::Image {
        path: path.display().to_string(),
        reason,
    };
    let name = path.to_str().ok_or_else(|| err("path is not UTF-8".into()))?;
    match opencv::imgcodecs::imwrite(name, image, &Vector::new()) {
        Ok(true) => Ok(()),
        Ok(false) => Err(err("OpenCV could not write it (unknown extension?)".into())),
        Err(e) => Err(err(format!("cannot write: {}", e.message))),
    }
}
