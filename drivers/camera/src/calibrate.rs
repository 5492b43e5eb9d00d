//! Camera calibration from ChArUco board views (OpenCV 4.6's aruco contrib module: `CharucoBoard`,
//! `interpolateCornersCharuco`, `calibrateCameraCharuco`), the printable board, and synthetic board
//! views at known intrinsics (OpenCV drawing and warping only) to test the calibration against.

use crate::dictionary::ArucoDict;
use crate::error::{CameraError, CvContext, Result};
use crate::intrinsics::Intrinsics;
use opencv::aruco::{self, CharucoBoard};
use opencv::core::{self, Mat, Point2f, Ptr, Scalar, Size, Vector};
use opencv::imgproc;
use opencv::prelude::*;
use softgrasp_hal::Pose;

/// A ChArUco board: `squares_x` x `squares_y` chessboard squares, markers in the white ones.
#[derive(Debug, Clone, PartialEq)]
pub struct CharucoSpec {
    pub squares_x: u32,
    pub squares_y: u32,
    /// Side of a chessboard square, metres.
    pub square_length: f64,
    /// Side of a marker's black square, metres (less than the square).
    pub marker_length: f64,
    pub dictionary: ArucoDict,
}

impl Default for CharucoSpec {
    /// 7 x 5 squares of 30 mm with 22 mm markers of DICT_4X4_50: fits an A4 sheet with margins.
    fn default() -> Self {
        CharucoSpec {
            squares_x: 7,
            squares_y: 5,
            square_length: 0.03,
            marker_length: 0.022,
            dictionary: ArucoDict::by_name("DICT_4X4_50").unwrap_or(ArucoDict {
                name: "DICT_4X4_50",
                code: 0,
                size: 50,
            }),
        }
    }
}

impl CharucoSpec {
    fn invalid(reason: String) -> CameraError {
        CameraError::Invalid {
            what: "ChArUco board".into(),
            reason,
        }
    }

    pub fn validate(&self) -> Result<()> {
        if self.squares_x < 2 || self.squares_y < 2 || self.squares_x > 100 || self.squares_y > 100 {
            return Err(Self::invalid(format!(
                "{}x{} squares: need 2..100 each way",
                self.squares_x, self.squares_y
            )));
        }
        if !(self.square_length.is_finite() && self.square_length > 0.0) {
            return Err(Self::invalid(format!(
                "square length must be positive, got {}",
                self.square_length
            )));
        }
        if !(self.marker_length.is_finite()
            && self.marker_length > 0.0
            && self.marker_length < self.square_length)
        {
            return Err(Self::invalid(format!(
                "marker length must be positive and less than the square ({} m), got {}",
                self.square_length, self.marker_length
            )));
        }
        let markers = self.squares_x * self.squares_y / 2;
        if markers > self.dictionary.size {
            return Err(Self::invalid(format!(
                "{} markers do not fit {} ({} ids)",
                markers, self.dictionary.name, self.dictionary.size
            )));
        }
        Ok(())
    }

    /// OpenCV's board object.
    pub fn board(&self) -> Result<Ptr<CharucoBoard>> {
        self.validate()?;
        let dict = self.dictionary.load()?;
        CharucoBoard::create(
            self.squares_x as i32,
            self.squares_y as i32,
            self.square_length as f32,
            self.marker_length as f32,
            &dict,
        )
        .cv("creating the ChArUco board")
    }

    /// Number of inner chessboard corners (the points calibration uses).
    pub fn corners(&self) -> u32 {
        (self.squares_x - 1) * (self.squares_y - 1)
    }

    /// The board drawn by OpenCV at `px_per_square` pixels a square (no margin), grey 8-bit.
    pub fn draw(&self, px_per_square: u32) -> Result<Mat> {
        let mut board = self.board()?;
        let size = Size::new(
            (self.squares_x * px_per_square) as i32,
            (self.squares_y * px_per_square) as i32,
        );
        let mut img = Mat::default();
        board.draw(size, &mut img, 0, 1).cv("drawing the ChArUco board")?;
        Ok(img)
    }
}

/// What a calibration found.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub intrinsics: Intrinsics,
    /// RMS reprojection error over all corners used, pixels.
    pub rms_px: f64,
    /// Views used, with the number of ChArUco corners found and their own RMS error.
    pub views: Vec<(String, usize, f64)>,
    /// Views left out, with the reason.
    pub skipped: Vec<(String, String)>,
}

/// Fewest interpolated ChArUco corners for a view to be used (a homography needs 4; more keeps
/// near-degenerate views out).
pub const MIN_CORNERS: usize = 8;
/// Fewest usable views: intrinsics with distortion from fewer are not determined.
pub const MIN_VIEWS: usize = 4;

/// Calibrate from `views` (name, image). Views where too few corners are found are skipped and listed.
pub fn calibrate(spec: &CharucoSpec, views: &[(String, Mat)]) -> Result<Calibration> {
    let board = spec.board()?;
    let dict = spec.dictionary.load()?;
    let params = aruco::DetectorParameters::create().cv("detector parameters")?;
    let mut all_corners: Vector<Mat> = Vector::new();
    let mut all_ids: Vector<Mat> = Vector::new();
    let mut used = Vec::new();
    let mut skipped = Vec::new();
    let mut size: Option<(Size, String)> = None;
    for (name, img) in views {
        let gray = crate::detect::to_gray(img).map_err(|e| CameraError::Image {
            path: name.clone(),
            reason: e.to_string(),
        })?;
        let s = gray.size().cv("image size")?;
        match &size {
            None => size = Some((s, name.clone())),
            Some((first, first_name)) if *first != s => {
                return Err(CameraError::Image {
                    path: name.clone(),
                    reason: format!(
                        "{}x{} but {first_name} is {}x{}: calibrate views of one camera at one resolution",
                        s.width, s.height, first.width, first.height
                    ),
                })
            }
            Some(_) => {}
        }
        let mut corners: Vector<Vector<Point2f>> = Vector::new();
        let mut ids: Vector<i32> = Vector::new();
        let mut rejected: Vector<Vector<Point2f>> = Vector::new();
        aruco::detect_markers(&gray, &dict, &mut corners, &mut ids, &params, &mut rejected)
            .cv("detecting the board's markers")?;
        if ids.len() < 2 {
            skipped.push((name.clone(), format!("{} board markers found", ids.len())));
            continue;
        }
        let mut ch_corners = Mat::default();
        let mut ch_ids = Mat::default();
        let n = aruco::interpolate_corners_charuco(
            &corners,
            &ids,
            &gray,
            &board,
            &mut ch_corners,
            &mut ch_ids,
            &core::no_array(),
            &core::no_array(),
            2,
        )
        .cv("interpolating ChArUco corners")?;
        let n = n.max(0) as usize;
        if n < MIN_CORNERS {
            skipped.push((
                name.clone(),
                format!("{n} ChArUco corners found (need {MIN_CORNERS})"),
            ));
            continue;
        }
        all_corners.push(ch_corners);
        all_ids.push(ch_ids);
        used.push((name.clone(), n));
    }
    let Some((image_size, _)) = size else {
        return Err(CameraError::Calibration("no views given".into()));
    };
    if used.len() < MIN_VIEWS {
        let why: Vec<String> = skipped.iter().map(|(n, r)| format!("{n}: {r}")).collect();
        return Err(CameraError::Calibration(format!(
            "{} usable board views, need at least {MIN_VIEWS} (skipped: {})",
            used.len(),
            if why.is_empty() {
                "none".into()
            } else {
                why.join("; ")
            }
        )));
    }
    let mut k = Mat::default();
    let mut dist = Mat::default();
    let mut rvecs: Vector<Mat> = Vector::new();
    let mut tvecs: Vector<Mat> = Vector::new();
    let mut std_intr = Mat::default();
    let mut std_extr = Mat::default();
    let mut per_view = Mat::default();
    let criteria = core::TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 100, 1e-12)
        .cv("criteria")?;
    let rms = aruco::calibrate_camera_charuco_extended(
        &all_corners,
        &all_ids,
        &board,
        image_size,
        &mut k,
        &mut dist,
        &mut rvecs,
        &mut tvecs,
        &mut std_intr,
        &mut std_extr,
        &mut per_view,
        0,
        criteria,
    )
    .map_err(|e| CameraError::Calibration(format!("calibrateCameraCharuco: {}", e.message)))?;
    let mut k64 = Mat::default();
    k.convert_to(&mut k64, core::CV_64F, 1.0, 0.0)
        .cv("camera matrix")?;
    let kv = k64.data_typed::<f64>().cv("camera matrix")?;
    let mut d64 = Mat::default();
    dist.convert_to(&mut d64, core::CV_64F, 1.0, 0.0)
        .cv("distortion")?;
    let d64 = d64.reshape(1, 1).cv("distortion")?.try_clone().cv("distortion")?;
    let dv = d64.data_typed::<f64>().cv("distortion")?.to_vec();
    if kv.len() != 9 {
        return Err(CameraError::Calibration(format!(
            "camera matrix has {} values",
            kv.len()
        )));
    }
    let intrinsics = Intrinsics {
        camera_matrix: [
            [kv[0], kv[1], kv[2]],
            [kv[3], kv[4], kv[5]],
            [kv[6], kv[7], kv[8]],
        ],
        distortion: dv,
        width: image_size.width as u32,
        height: image_size.height as u32,
    };
    if !(rms.is_finite() && intrinsics.fx() > 0.0 && intrinsics.fy() > 0.0) {
        return Err(CameraError::Calibration(format!(
            "did not converge (RMS {rms}, fx {}, fy {})",
            intrinsics.fx(),
            intrinsics.fy()
        )));
    }
    let mut pv = Mat::default();
    per_view
        .convert_to(&mut pv, core::CV_64F, 1.0, 0.0)
        .cv("per-view errors")?;
    let pv: Vec<f64> = if pv.empty() {
        Vec::new()
    } else {
        pv.data_typed::<f64>().cv("per-view errors")?.to_vec()
    };
    let views = used
        .into_iter()
        .enumerate()
        .map(|(i, (n, c))| (n, c, pv.get(i).copied().unwrap_or(f64::NAN)))
        .collect();
    Ok(Calibration {
        intrinsics,
        rms_px: rms,
        views,
        skipped,
    })
}

/// Where a person holds the ChArUco board for `softgrasp camera calibrate` (board centre in the camera
/// frame, metres; rotation vector, radians): 0.35-0.6 m away, tilted up
/// to about 35° both ways, moved about the image so the corners see the distortion. (The board is the
/// default A4 one, 21 x 15 cm.)
pub const HANDHELD_BOARD_POSES: [([f64; 3], [f64; 3]); 24] = [
    ([0.0, 0.0, 0.45], [0.0, 0.0, 0.0]),
    ([-0.10, -0.06, 0.5], [0.45, 0.3, 0.1]),
    ([0.10, -0.06, 0.5], [0.45, -0.35, -0.1]),
    ([-0.10, 0.07, 0.5], [-0.4, 0.35, 0.05]),
    ([0.10, 0.07, 0.5], [-0.4, -0.4, 0.2]),
    ([0.0, 0.0, 0.6], [0.6, 0.0, 0.0]),
    ([0.0, 0.0, 0.6], [0.0, 0.6, 0.3]),
    ([0.05, 0.03, 0.42], [0.2, -0.2, 1.2]),
    ([-0.05, -0.02, 0.55], [-0.3, 0.1, -0.8]),
    ([0.0, 0.09, 0.55], [0.5, 0.5, 0.0]),
    ([0.0, -0.09, 0.55], [-0.5, -0.5, 0.0]),
    ([0.12, 0.0, 0.6], [0.0, -0.55, 0.0]),
    ([-0.17, -0.11, 0.6], [0.3, 0.3, 0.0]),
    ([0.17, -0.11, 0.6], [0.3, -0.3, 0.0]),
    ([-0.17, 0.11, 0.6], [-0.3, 0.3, 0.0]),
    ([0.17, 0.11, 0.6], [-0.3, -0.3, 0.0]),
    // Strongly tilted and at other depths: perspective that separates the focal length from the
    // distance (fronto-parallel views leave the two tied) and from the radial terms.
    ([0.0, 0.0, 0.35], [0.85, 0.0, 0.0]),
    ([0.0, 0.0, 0.35], [0.0, 0.85, 0.0]),
    ([0.0, 0.0, 0.75], [-0.85, 0.0, 0.2]),
    ([0.0, 0.0, 0.75], [0.0, -0.85, -0.2]),
    ([-0.08, 0.05, 0.4], [0.6, 0.6, 0.4]),
    ([0.08, -0.05, 0.4], [-0.6, -0.6, -0.4]),
    ([0.10, 0.08, 0.8], [0.7, -0.5, 0.0]),
    ([-0.10, -0.08, 0.8], [-0.7, 0.5, 0.0]),
];

/// A synthetic view of the board at `pose` (the board's centre and orientation in the camera frame;
/// identity = facing the camera, its rows along the image rows) through a camera with `intr`, drawn
/// with OpenCV alone: the board image from `CharucoBoard::draw`, warped by the plane's homography at
/// 3x resolution and area-averaged down, then lens distortion, blur (0.6 px) and noise (2 grey levels).
pub fn render_board_view(spec: &CharucoSpec, intr: &Intrinsics, pose: &Pose, seed: u64) -> Result<Mat> {
    let sensor = crate::render::RenderOptions {
        blur_sigma_px: 0.6,
        noise_sigma: 2.0,
        ..crate::render::RenderOptions::default()
    };
    render_board_view_with(spec, intr, pose, &sensor, seed)
}

/// [`render_board_view`] through the webcam faults of `sensor` ([`crate::sensor::degrade`]: light,
/// exposure, blur, noise, JPEG), so a calibration sees the camera the detector will.
pub fn render_board_view_with(
    spec: &CharucoSpec,
    intr: &Intrinsics,
    pose: &Pose,
    sensor: &crate::render::RenderOptions,
    seed: u64,
) -> Result<Mat> {
    const SS: f64 = 3.0;
    let px_per_square = 160u32;
    let board_img = spec.draw(px_per_square)?;
    // Board pixel (u, v) -> board point (X, Y, 0) with the origin at the board's centre.
    let m_per_px = spec.square_length / px_per_square as f64;
    let (bw, bh) = (
        spec.squares_x as f64 * spec.square_length,
        spec.squares_y as f64 * spec.square_length,
    );
    let iso = pose.to_isometry();
    let r = iso.rotation.to_rotation_matrix();
    let r = r.matrix();
    let t = iso.translation.vector;
    // Supersampled pinhole camera: pixel centres at (i + 0.5) / SS - 0.5 of the output.
    let k = |p: nalgebra::Vector3<f64>| -> [f64; 2] {
        let x = intr.fx() * p.x / p.z + intr.camera_matrix[0][1] * p.y / p.z + intr.cx();
        let y = intr.fy() * p.y / p.z + intr.cy();
        [(x + 0.5) * SS - 0.5, (y + 0.5) * SS - 0.5]
    };
    let corners_px = [
        [-0.5, -0.5],
        [board_img.cols() as f64 - 0.5, -0.5],
        [board_img.cols() as f64 - 0.5, board_img.rows() as f64 - 0.5],
        [-0.5, board_img.rows() as f64 - 0.5],
    ];
    let mut src = [Point2f::new(0.0, 0.0); 4];
    let mut dst = [Point2f::new(0.0, 0.0); 4];
    for (i, c) in corners_px.iter().enumerate() {
        let bx = (c[0] + 0.5) * m_per_px - bw / 2.0;
        let by = (c[1] + 0.5) * m_per_px - bh / 2.0;
        let p = r * nalgebra::Vector3::new(bx, by, 0.0) + t;
        if p.z < 0.05 {
            return Err(CameraError::Invalid {
                what: "board view".into(),
                reason: "the board reaches behind the camera".into(),
            });
        }
        let q = k(p);
        src[i] = Point2f::new(c[0] as f32, c[1] as f32);
        dst[i] = Point2f::new(q[0] as f32, q[1] as f32);
    }
    let h = imgproc::get_perspective_transform_slice(src, dst, core::DECOMP_LU).cv("board homography")?;
    let big = Size::new((intr.width as f64 * SS) as i32, (intr.height as f64 * SS) as i32);
    let mut scene = Mat::default();
    imgproc::warp_perspective(
        &board_img,
        &mut scene,
        &h,
        big,
        imgproc::INTER_LINEAR,
        core::BORDER_CONSTANT,
        Scalar::all(110.0),
    )
    .cv("warping the board")?;
    let mut small = Mat::default();
    imgproc::resize(
        &scene,
        &mut small,
        Size::new(intr.width as i32, intr.height as i32),
        0.0,
        0.0,
        imgproc::INTER_AREA,
    )
    .cv("downsampling the board view")?;
    if intr.has_distortion() {
        let map = crate::render::distortion_map(intr, intr.width as i32, intr.height as i32)?;
        let mut d = Mat::default();
        imgproc::remap(
            &small,
            &mut d,
            &map,
            &core::no_array(),
            imgproc::INTER_LINEAR,
            core::BORDER_REPLICATE,
            Scalar::default(),
        )
        .cv("lens distortion")?;
        small = d;
    }
    let light = crate::sensor::light_map(small.cols(), small.rows(), small.channels(), sensor)?;
    crate::sensor::degrade(&small, sensor, light.as_ref(), seed)
}

/// Calibrate and write OpenCV's FileStorage file (with the RMS error and the number of views).
pub fn calibrate_to_file(
    spec: &CharucoSpec,
    views: &[(String, Mat)],
    out: &std::path::Path,
) -> Result<Calibration> {
    let cal = calibrate(spec, views)?;
    cal.intrinsics.save(
        out,
        &[
            ("avg_reprojection_error", cal.rms_px),
            ("views", cal.views.len() as f64),
        ],
    )?;
    Ok(cal)
}
