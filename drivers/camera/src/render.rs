//! Synthetic camera images of cubes at known poses, drawn with OpenCV alone (no code of the detector):
//! each face is a texture of `aruco::drawMarker` markers on white, warped with `warpPerspective` into the
//! face's projected quad, faces painted far to near. The scene is drawn at 3x resolution and area-averaged
//! down (so edges have the partial-pixel coverage a sensor gives), then lens distortion (when the
//! intrinsics have some) and the webcam's faults of [`crate::sensor`] (light, exposure, blur, noise,
//! JPEG) are applied.

use crate::cube::{CubeSpec, Side};
use crate::error::{CameraError, CvContext, Result};
use crate::intrinsics::Intrinsics;
use nalgebra::{Point3, Vector3};
use opencv::aruco;
use opencv::calib3d;
use opencv::core::{self, Mat, Point2f, Rect, Scalar, Size, Vector};
use opencv::imgproc;
use opencv::prelude::*;
use softgrasp_hal::Pose;
use std::collections::HashMap;

/// Supersampling factor of the scene before area-averaging down to the output size.
const SUPERSAMPLE: i32 = 3;
/// Texture resolution of one face, pixels a side.
const TEXTURE_PX: i32 = 1200;
/// Faces closer than this to the camera plane are not drawn (metres).
const NEAR_M: f64 = 0.02;

#[derive(Debug, Clone, PartialEq)]
pub struct RenderOptions {
    /// Gaussian blur of the final image (optics, motion), pixels; 0 = none.
    pub blur_sigma_px: f64,
    /// Standard deviation of additive Gaussian noise, grey levels; 0 = none.
    pub noise_sigma: f64,
    /// Background grey level at the top and the bottom of the image.
    pub background: (f64, f64),
    /// Grey level of the white paper and of the black marker squares when facing the camera.
    pub paper: f64,
    pub ink: f64,
    /// Brightness lost at the corners against the centre, 0-1 ([`crate::sensor::light_map`]).
    pub vignetting: f64,
    /// Brightness lost from the left edge to the right edge, 0-1.
    pub light_gradient: f64,
    /// Standard deviation of each frame's exposure gain, as a fraction.
    pub exposure_jitter: f64,
    /// JPEG quality each frame is compressed at (an MJPG webcam's), or None for none.
    pub jpeg_quality: Option<u8>,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            blur_sigma_px: 0.7,
            noise_sigma: 2.5,
            background: (95.0, 140.0),
            paper: 225.0,
            ink: 30.0,
            vignetting: 0.0,
            light_gradient: 0.0,
            exposure_jitter: 0.0,
            jpeg_quality: None,
        }
    }
}

/// A renderer for one camera: keeps face textures and the distortion map between frames.
pub struct Renderer {
    intrinsics: Intrinsics,
    width: i32,
    height: i32,
    options: RenderOptions,
    textures: HashMap<(u32, Side, String), Mat>,
    /// For each output pixel, where to sample the undistorted render (only with distortion).
    distort_map: Option<Mat>,
    /// The uneven light's gain per output pixel ([`crate::sensor::light_map`]), made on first use.
    light: Option<Option<Mat>>,
}

struct FaceDraw {
    depth: f64,
    key: (u32, Side, String),
    quad: [[f64; 2]; 4],
    shade: f64,
}

impl Renderer {
    pub fn new(intrinsics: &Intrinsics, width: u32, height: u32, options: RenderOptions) -> Result<Renderer> {
        if width == 0 || height == 0 || width > 16384 || height > 16384 {
            return Err(CameraError::Invalid {
                what: "render size".into(),
                reason: format!("{width}x{height} is not a usable image size"),
            });
        }
        let distort_map = if intrinsics.has_distortion() {
            Some(distortion_map(intrinsics, width as i32, height as i32)?)
        } else {
            None
        };
        Ok(Renderer {
            intrinsics: intrinsics.clone(),
            width: width as i32,
            height: height as i32,
            options,
            textures: HashMap::new(),
            distort_map,
            light: None,
        })
    }

    pub fn options_mut(&mut self) -> &mut RenderOptions {
        // The light map follows the options.
        self.light = None;
        &mut self.options
    }

    /// The face's texture: white paper with its markers, TEXTURE_PX square, 3 channels.
    fn texture(&mut self, cube: &CubeSpec, side: Side) -> Result<&Mat> {
        let key = (cube.id, side, cube.name.clone());
        if !self.textures.contains_key(&key) {
            let t = face_texture(cube, side, TEXTURE_PX, self.options.paper, self.options.ink)?;
            self.textures.insert(key.clone(), t);
        }
        self.textures.get(&key).ok_or_else(|| CameraError::Invalid {
            what: "texture cache".into(),
            reason: "lost an entry just inserted".into(),
        })
    }

    /// Draw `cubes` (each at its pose in the camera frame) into a BGR image. `seed` fixes the noise.
    pub fn render(&mut self, cubes: &[(CubeSpec, Pose)], seed: u64) -> Result<Mat> {
        let ss = SUPERSAMPLE;
        let (w, h) = (self.width * ss, self.height * ss);
        let mut scene = background(w, h, self.options.background)?;
        // Collect every face that faces the camera, then paint far to near.
        let mut draws = Vec::new();
        for (cube, pose) in cubes {
            let iso = pose.to_isometry();
            for side in Side::ALL {
                let r = side.rotation();
                let n_cam = iso.rotation * Vector3::from(r.column(2));
                let centre = iso * Point3::from(r.column(2) * (cube.edge / 2.0));
                if n_cam.dot(&centre.coords) >= 0.0 {
                    continue;
                }
                let e = cube.edge / 2.0;
                let face_corners = [[-e, e], [e, e], [e, -e], [-e, -e]];
                let mut quad = [[0.0; 2]; 4];
                let mut behind = false;
                for (q, fc) in quad.iter_mut().zip(face_corners) {
                    let local = Point3::from(r.column(2) * e + r.column(0) * fc[0] + r.column(1) * fc[1]);
                    let p = iso * local;
                    if p.z < NEAR_M {
                        behind = true;
                        break;
                    }
                    let px = self.intrinsics.project_pinhole([p.x, p.y, p.z]);
                    // Output pixel centres are integers; supersampled pixel i covers output (i + 0.5)/ss - 0.5.
                    *q = [(px[0] + 0.5) * ss as f64 - 0.5, (px[1] + 0.5) * ss as f64 - 0.5];
                }
                if behind {
                    continue;
                }
                let cos = (-n_cam.dot(&centre.coords.normalize())).clamp(0.0, 1.0);
                draws.push(FaceDraw {
                    depth: centre.z,
                    key: (cube.id, side, cube.name.clone()),
                    quad,
                    shade: 0.5 + 0.5 * cos,
                });
                // Build the texture now (needs the spec), the draw below only needs the key.
                self.texture(cube, side)?;
            }
        }
        draws.sort_by(|a, b| b.depth.total_cmp(&a.depth));
        for d in &draws {
            let tex = self.textures.get(&d.key).ok_or_else(|| CameraError::Invalid {
                what: "texture cache".into(),
                reason: format!("no texture for cube {} face {}", d.key.0, d.key.1.name()),
            })?;
            warp_face(&mut scene, tex, &d.quad, d.shade)?;
        }
        let mut small = Mat::default();
        imgproc::resize(
            &scene,
            &mut small,
            Size::new(self.width, self.height),
            0.0,
            0.0,
            imgproc::INTER_AREA,
        )
        .cv("downsampling the render")?;
        if let Some(map) = &self.distort_map {
            let mut distorted = Mat::default();
            imgproc::remap(
                &small,
                &mut distorted,
                map,
                &core::no_array(),
                imgproc::INTER_LINEAR,
                core::BORDER_REPLICATE,
                Scalar::default(),
            )
            .cv("lens distortion")?;
            small = distorted;
        }
        if self.light.is_none() {
            self.light = Some(crate::sensor::light_map(
                self.width,
                self.height,
                3,
                &self.options,
            )?);
        }
        let light = self.light.as_ref().and_then(|l| l.as_ref());
        crate::sensor::degrade(&small, &self.options, light, seed)
    }
}

/// Draw `cubes` at their poses into a `width` x `height` BGR image with the default options.
pub fn render_cubes(
    intrinsics: &Intrinsics,
    cubes: &[(CubeSpec, Pose)],
    width: u32,
    height: u32,
    seed: u64,
) -> Result<Mat> {
    Renderer::new(intrinsics, width, height, RenderOptions::default())?.render(cubes, seed)
}

/// A vertical grey gradient with faint texture, so the background is not a flat colour.
fn background(w: i32, h: i32, (top, bottom): (f64, f64)) -> Result<Mat> {
    let mut col = Mat::new_rows_cols_with_default(h, 1, core::CV_8UC3, Scalar::all(0.0)).cv("background")?;
    for y in 0..h {
        let g = top + (bottom - top) * y as f64 / (h - 1).max(1) as f64;
        let v = g.round().clamp(0.0, 255.0) as u8;
        *col.at_2d_mut::<core::Vec3b>(y, 0).cv("background")? = core::Vec3b::from([v, v, v]);
    }
    let mut bg = Mat::default();
    imgproc::resize(&col, &mut bg, Size::new(w, h), 0.0, 0.0, imgproc::INTER_NEAREST).cv("background")?;
    Ok(bg)
}

/// One face of `cube` as a texture: paper-white with its markers (top toward the face's +y).
pub fn face_texture(cube: &CubeSpec, side: Side, px: i32, paper: f64, ink: f64) -> Result<Mat> {
    let mut tex = Mat::new_rows_cols_with_default(px, px, core::CV_8UC1, Scalar::all(255.0)).cv("texture")?;
    if let Some(face) = cube.faces.iter().find(|f| f.side == side) {
        let dict = cube.dictionary.load()?;
        let scale = px as f64 / cube.edge;
        let half = cube.edge / 2.0;
        for m in &face.markers {
            let side_px = (m.size * scale).round() as i32;
            let u0 = ((m.center[0] - m.size / 2.0 + half) * scale).round() as i32;
            let v0 = ((half - (m.center[1] + m.size / 2.0)) * scale).round() as i32;
            let rect = Rect::new(u0, v0, side_px, side_px);
            if side_px < 6 || u0 < 0 || v0 < 0 || u0 + side_px > px || v0 + side_px > px {
                return Err(CameraError::Invalid {
                    what: format!("cube {} face {}", cube.id, side.name()),
                    reason: format!("marker {} does not fit the face texture", m.id),
                });
            }
            let mut marker = Mat::default();
            aruco::draw_marker(&dict, m.id as i32, side_px, &mut marker, 1).cv("drawing a marker")?;
            let mut roi = Mat::roi_mut(&mut tex, rect).cv("texture roi")?;
            marker.copy_to(&mut roi).cv("placing a marker")?;
        }
    }
    // 0/255 -> ink/paper, then 3 channels.
    let mut grey = Mat::default();
    tex.convert_to(&mut grey, core::CV_8U, (paper - ink) / 255.0, ink)
        .cv("texture levels")?;
    let mut bgr = Mat::default();
    imgproc::cvt_color_def(&grey, &mut bgr, imgproc::COLOR_GRAY2BGR).cv("texture colour")?;
    Ok(bgr)
}

/// Warp a face texture into `quad` (TL, TR, BR, BL in scene pixels) over what is already drawn.
fn warp_face(scene: &mut Mat, tex: &Mat, quad: &[[f64; 2]; 4], shade: f64) -> Result<()> {
    let (w, h) = (scene.cols(), scene.rows());
    let min_x = quad.iter().map(|q| q[0]).fold(f64::INFINITY, f64::min).floor() as i32 - 1;
    let max_x = quad.iter().map(|q| q[0]).fold(f64::NEG_INFINITY, f64::max).ceil() as i32 + 1;
    let min_y = quad.iter().map(|q| q[1]).fold(f64::INFINITY, f64::min).floor() as i32 - 1;
    let max_y = quad.iter().map(|q| q[1]).fold(f64::NEG_INFINITY, f64::max).ceil() as i32 + 1;
    let (x0, y0) = (min_x.max(0), min_y.max(0));
    let (x1, y1) = (max_x.min(w), max_y.min(h));
    if x1 <= x0 || y1 <= y0 {
        return Ok(());
    }
    // Area-average the texture to about the quad's size first, so the warp samples a band-limited image.
    let longest = (0..4)
        .map(|i| {
            let j = (i + 1) % 4;
            ((quad[i][0] - quad[j][0]).powi(2) + (quad[i][1] - quad[j][1]).powi(2)).sqrt()
        })
        .fold(0.0, f64::max);
    let n = ((longest * 1.5).ceil() as i32).clamp(8, tex.cols());
    let mut small = Mat::default();
    imgproc::resize(tex, &mut small, Size::new(n, n), 0.0, 0.0, imgproc::INTER_AREA).cv("texture resize")?;
    let mut shaded = Mat::default();
    small
        .convert_to(&mut shaded, core::CV_8U, shade, 0.0)
        .cv("shading")?;
    // Texture pixel centres are integers, so the face's outer edge is at -0.5 and n - 0.5.
    let e = n as f32 - 0.5;
    let src: [Point2f; 4] = [
        Point2f::new(-0.5, -0.5),
        Point2f::new(e, -0.5),
        Point2f::new(e, e),
        Point2f::new(-0.5, e),
    ];
    let dst: [Point2f; 4] = quad.map(|q| Point2f::new((q[0] - x0 as f64) as f32, (q[1] - y0 as f64) as f32));
    let hmat = imgproc::get_perspective_transform_slice(src, dst, core::DECOMP_LU).cv("face homography")?;
    let mut roi = Mat::roi_mut(scene, Rect::new(x0, y0, x1 - x0, y1 - y0)).cv("scene roi")?;
    let size = roi.size().cv("roi size")?;
    imgproc::warp_perspective(
        &shaded,
        &mut roi,
        &hmat,
        size,
        imgproc::INTER_LINEAR,
        core::BORDER_TRANSPARENT,
        Scalar::default(),
    )
    .cv("warping a face")
}

/// For each pixel of the distorted output, the point of the ideal pinhole image it sees.
pub(crate) fn distortion_map(intr: &Intrinsics, w: i32, h: i32) -> Result<Mat> {
    let mut pts: Vector<Point2f> = Vector::with_capacity((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            pts.push(Point2f::new(x as f32, y as f32));
        }
    }
    let k = intr.camera_mat()?;
    let mut und: Vector<Point2f> = Vector::new();
    calib3d::undistort_points(&pts, &mut und, &k, &intr.distortion_mat()?, &core::no_array(), &k)
        .cv("undistorting the pixel grid")?;
    let mut map =
        Mat::new_rows_cols_with_default(h, w, core::CV_32FC2, Scalar::all(0.0)).cv("distortion map")?;
    for y in 0..h {
        for x in 0..w {
            let p = und.get((y * w + x) as usize).cv("distortion map")?;
            *map.at_2d_mut::<core::Vec2f>(y, x).cv("distortion map")? = core::Vec2f::from([p.x, p.y]);
        }
    }
    Ok(map)
}
