//! ArUco marker candidates and their decoding, OpenCV's method with OpenCV 4.7+'s grouping, on OpenCV
//! 4.6's primitives.
//!
//! OpenCV 4.6's `detectMarkers` has two faults for this project's images:
//! - Of two candidate quads closer than `minMarkerDistanceRate`, it keeps the larger and never decodes
//!   the other. A printed marker whose white quiet zone is narrower than about 0.85 module, on a table
//!   darker or lighter than the paper, is lost: the paper's outline is the larger quad and fails to
//!   decode. OpenCV 4.7+ groups such quads and tries each in turn (largest first) until one decodes;
//!   so does [`decode_groups`].
//! - Its time goes mostly to the adaptive thresholds: each window's box filter is followed by a scalar
//!   table lookup per pixel, as long again. Markers nearer than about 0.6 m need the third, 23-px
//!   window (see [`super::THRESHOLD_WINDOWS`]), which `detectMarkers` could not afford beside
//!   the edge refinement. Here each threshold is OpenCV's box filter and a comparison loop the
//!   compiler vectorises, the same binary image in about half the time.
//!
//! The rest follows OpenCV: contours (`findContours`'s, every contour of every window, traced by the
//! port in [`super::contours`], which keeps only those of a marker's length), polygons (`approxPolyDP`
//! and `isContourConvex`, ported in [`super::polygon`]), the size, convexity, corner distance and image-border tests, clockwise corners, and
//! the bits read from the quad's perspective-free image (OpenCV's own `getPerspectiveTransform` and
//! nearest-pixel `warpPerspective`, Otsu's threshold, a cell white when more than half of its pixels
//! are), then OpenCV's `Dictionary::identify`, ported ([`Codes`]; a unit test holds it to OpenCV's). All
//! parameters come from OpenCV's `DetectorParameters`.

use super::contours::Contours;
use super::polygon::{is_convex, Approx};
use crate::error::{CvContext, Result};
use opencv::aruco;
use opencv::core::{self, Mat, Point, Point2f, Ptr, Size, Vector};
use opencv::imgproc;
use opencv::prelude::*;

/// One candidate quad: corners clockwise in the image (OpenCV's order before decoding), pixels, and
/// its perimeter.
#[derive(Debug, Clone, Copy)]
pub struct Quad {
    pub corners: [[f64; 2]; 4],
    perimeter: f64,
}

/// A decoded marker: its id, its corners in the marker's own order (TL, TR, BR, BL), and the other
/// quads of its group that lie on it (other threshold windows' outlines of the same marker), largest
/// first, for a corner refinement that cannot start from the first.
#[derive(Debug, Clone)]
pub struct Decoded {
    pub id: u32,
    pub corners: [[f64; 2]; 4],
    pub alternatives: Vec<[[f64; 2]; 4]>,
}

/// The detector parameters this module reads, copied once per frame out of OpenCV's object.
struct Params {
    windows: Vec<i32>,
    constant: f64,
    min_perimeter_rate: f64,
    max_perimeter_rate: f64,
    approx_rate: f64,
    min_corner_distance_rate: f64,
    min_distance_to_border: i32,
    min_marker_distance_rate: f64,
    cell_px: i32,
    cell_margin_rate: f64,
    max_border_error_rate: f64,
    min_otsu_std_dev: f64,
    error_correction_rate: f64,
}

impl Params {
    fn of(p: &Ptr<aruco::DetectorParameters>) -> Params {
        let (min, max, step) = (
            p.adaptive_thresh_win_size_min(),
            p.adaptive_thresh_win_size_max(),
            p.adaptive_thresh_win_size_step().max(1),
        );
        // OpenCV's window sizes: min, min + step, ... up to max, each made odd.
        let windows = (0..=((max - min) / step).max(0))
            .map(|k| min + k * step)
            .map(|w| if w % 2 == 0 { w + 1 } else { w })
            .collect();
        Params {
            windows,
            constant: p.adaptive_thresh_constant(),
            min_perimeter_rate: p.min_marker_perimeter_rate(),
            max_perimeter_rate: p.max_marker_perimeter_rate(),
            approx_rate: p.polygonal_approx_accuracy_rate(),
            min_corner_distance_rate: p.min_corner_distance_rate(),
            min_distance_to_border: p.min_distance_to_border(),
            min_marker_distance_rate: p.min_marker_distance_rate(),
            cell_px: p.perspective_remove_pixel_per_cell().max(1),
            cell_margin_rate: p.perspective_remove_ignored_margin_per_cell(),
            max_border_error_rate: p.max_erroneous_bits_in_border_rate(),
            min_otsu_std_dev: p.min_otsu_std_dev(),
            error_correction_rate: p.error_correction_rate(),
        }
    }
}

/// Reads candidates and decodes them; holds the per-frame buffers.
pub struct Candidates {
    params: Params,
    quads: Vec<Quad>,
}

impl Candidates {
    /// The candidate quads of a continuous 8-bit grey image, every threshold window's.
    pub fn find(gray: &Mat, params: &Ptr<aruco::DetectorParameters>) -> Result<Candidates> {
        let params = Params::of(params);
        let (w, h) = (gray.cols(), gray.rows());
        let side = w.max(h) as f64;
        let min_len = (params.min_perimeter_rate * side) as usize;
        let max_len = (params.max_perimeter_rate * side) as usize;
        let mut mean = Mat::default();
        let mut image = Contours::new(w as usize, h as usize);
        let mut approx = Approx::default();
        let mut quads = Vec::new();
        for &win in &params.windows {
            adaptive_threshold(gray, win, params.constant, &mut mean, &mut image)?;
            image.trace(min_len, max_len);
            for c in image.iter() {
                approx.approx_closed(c, c.len() as f64 * params.approx_rate);
                if approx.out.len() != 4 || !is_convex(&approx.out) {
                    continue;
                }
                if let Some(q) = quad_of(&approx.out, c.len(), w, h, &params) {
                    quads.push(q);
                }
            }
        }
        Ok(Candidates { params, quads })
    }

    /// Decode the candidates against `dict`: groups of close quads (OpenCV 4.7+'s grouping), each
    /// group's quads tried largest first until one decodes; a group whose quad holds a marker already
    /// decoded is not tried (the outline of a face or of the paper around it), as in OpenCV 4.7+.
    pub fn decode_groups(&self, gray: &Mat, dict: &Ptr<aruco::Dictionary>) -> Result<Vec<Decoded>> {
        let cells = (dict.marker_size() + 2) as usize;
        // Every group has at least one quad (group_close makes one per root), so `[0]` is in range.
        let mut groups = group_close(&self.quads, self.params.min_marker_distance_rate);
        // Smallest groups first: markers before the outlines around them.
        groups.sort_by(|a, b| self.quads[a[0]].perimeter.total_cmp(&self.quads[b[0]].perimeter));
        let codes = Codes::of(dict)?;
        let mut out: Vec<Decoded> = Vec::new();
        let mut buf = Buffers {
            bits: vec![0u8; cells * cells],
            counts: Vec::new(),
            canonical: Mat::default(),
        };
        for group in &groups {
            let first = &self.quads[group[0]];
            if out.iter().any(|d| contains(&first.corners, centre(&d.corners))) {
                continue;
            }
            // OpenCV 4.7+ tries a further quad of a group only when it differs from the last tried by
            // more than 0.21 module (its minGroupDistance): nearer ones read the same bits.
            let mut tried: Option<&Quad> = None;
            for &k in group {
                let q = &self.quads[k];
                if let Some(t) = tried {
                    let module = q.perimeter / (4.0 * cells as f64);
                    if mean_corner_distance(&t.corners, &q.corners) <= MIN_GROUP_DISTANCE * module {
                        continue;
                    }
                }
                tried = Some(q);
                if let Some((id, rotation)) = self.decode(gray, &q.corners, cells, &codes, &mut buf)? {
                    let mut corners = [[0.0; 2]; 4];
                    for (j, c) in corners.iter_mut().enumerate() {
                        *c = q.corners[(j + 4 - rotation) % 4];
                    }
                    let rotate = |c: &[[f64; 2]; 4]| -> [[f64; 2]; 4] {
                        // The other quads' corners, matched to these by nearest first corner.
                        let shift = (0..4)
                            .min_by(|&a, &b| dist2(c[a], corners[0]).total_cmp(&dist2(c[b], corners[0])))
                            .unwrap_or(0);
                        std::array::from_fn(|j| c[(j + shift) % 4])
                    };
                    let alternatives = group
                        .iter()
                        .map(|&o| &self.quads[o])
                        .filter(|o| !std::ptr::eq(*o, q) && contains(&q.corners, centre(&o.corners)))
                        .map(|o| rotate(&o.corners))
                        .collect();
                    out.push(Decoded {
                        id,
                        corners,
                        alternatives,
                    });
                    break;
                }
            }
        }
        Ok(out)
    }

    /// OpenCV's bit reading of one quad (4.6's `_extractBits`, `_getBorderErrors` and the dictionary's
    /// `identify`): (id, rotation) when it is a marker of the dictionary.
    fn decode(
        &self,
        gray: &Mat,
        c: &[[f64; 2]; 4],
        cells: usize,
        codes: &Codes,
        buf: &mut Buffers,
    ) -> Result<Option<(u32, usize)>> {
        let Buffers {
            bits,
            counts,
            canonical,
        } = buf;
        let p = &self.params;
        let cell = p.cell_px as usize;
        let size = cells * cell;
        // The perspective-free image as OpenCV 4.6 makes it (getPerspectiveTransform from the f32
        // corners, warpPerspective nearest, constant border 0): at a cell of 2 px the samples fall on
        // pixel boundaries, and only OpenCV's own arithmetic rounds them as it does.
        let src: Vector<Point2f> = c.iter().map(|p| Point2f::new(p[0] as f32, p[1] as f32)).collect();
        let last = (size - 1) as f32;
        let dst: Vector<Point2f> = [(0.0, 0.0), (last, 0.0), (last, last), (0.0, last)]
            .iter()
            .map(|&(x, y)| Point2f::new(x, y))
            .collect();
        let m = imgproc::get_perspective_transform(&src, &dst, core::DECOMP_LU).cv("perspective")?;
        imgproc::warp_perspective(
            gray,
            canonical,
            &m,
            Size::new(size as i32, size as i32),
            imgproc::INTER_NEAREST,
            core::BORDER_CONSTANT,
            core::Scalar::all(0.0),
        )
        .cv("perspective removal")?;
        let img = canonical.data_bytes().cv("perspective removal")?;
        // Too little contrast for Otsu: all cells one colour (an invalid marker, as OpenCV decides).
        let half = cell / 2;
        let (mut sum, mut sq, mut n) = (0u64, 0u64, 0u64);
        for v in half..size - half {
            for &px in &img[v * size + half..v * size + size - half] {
                sum += px as u64;
                sq += (px as u64) * (px as u64);
                n += 1;
            }
        }
        let mean = sum as f64 / n as f64;
        let std = (sq as f64 / n as f64 - mean * mean).max(0.0).sqrt();
        if std < p.min_otsu_std_dev {
            bits.fill(u8::from(mean > 127.0));
        } else {
            let t = otsu(img);
            let margin = (p.cell_margin_rate * cell as f64) as usize;
            let span = cell - 2 * margin;
            counts.clear();
            counts.resize(cells * cells, 0);
            for v in 0..size {
                let (y, in_cell) = (v / cell, v % cell);
                if in_cell < margin || in_cell >= margin + span {
                    continue;
                }
                let row = &img[v * size..(v + 1) * size];
                for (x, chunk) in row.chunks_exact(cell).enumerate() {
                    counts[y * cells + x] +=
                        chunk[margin..margin + span].iter().filter(|&&px| px > t).count();
                }
            }
            // A cell is white when more than half its pixels are (OpenCV: nZ > total / 2).
            let majority = span * span / 2;
            for (b, &c) in bits.iter_mut().zip(counts.iter()) {
                *b = u8::from(c > majority);
            }
        }
        let inner = cells - 2;
        let border_errors = (0..cells * cells)
            .filter(|&k| {
                let (y, x) = (k / cells, k % cells);
                (y == 0 || x == 0 || y == cells - 1 || x == cells - 1) && bits[k] != 0
            })
            .count();
        if border_errors > ((inner * inner) as f64 * p.max_border_error_rate) as usize {
            return Ok(None);
        }
        Ok(codes.identify(bits, cells, p.error_correction_rate))
    }
}

/// One decoding's working memory, kept across a frame's decodings: the cell bits (border included), the
/// white pixels counted per cell, and the perspective-free image.
struct Buffers {
    bits: Vec<u8>,
    counts: Vec<usize>,
    canonical: Mat,
}

/// A dictionary's codes as OpenCV stores them (`bytesList`): per marker its four rotations, each the
/// bits row by row packed into bytes, first bit highest.
struct Codes {
    bytes: Vec<u8>,
    per_rotation: usize,
    markers: usize,
    max_correction_bits: i32,
}

impl Codes {
    fn of(dict: &Ptr<aruco::Dictionary>) -> Result<Codes> {
        let list = dict.bytes_list();
        let bytes = list.data_bytes().cv("dictionary codes")?.to_vec();
        let markers = list.rows().max(0) as usize;
        let n = (dict.marker_size() * dict.marker_size()).max(0) as usize;
        let per_rotation = n.div_ceil(8);
        if bytes.len() != markers * 4 * per_rotation {
            return Err(crate::error::CameraError::Invalid {
                what: "dictionary".into(),
                reason: format!(
                    "{} code bytes for {markers} markers of {n} bits (expected {})",
                    bytes.len(),
                    markers * 4 * per_rotation
                ),
            });
        }
        Ok(Codes {
            bytes,
            per_rotation,
            markers,
            max_correction_bits: dict.max_correction_bits(),
        })
    }

    /// OpenCV's `Dictionary::identify` of a cell grid (`cells` a side, border included): the first
    /// marker whose nearest rotation is within the correctable bits, with that rotation.
    fn identify(&self, bits: &[u8], cells: usize, correction_rate: f64) -> Option<(u32, usize)> {
        let inner = cells - 2;
        // The candidate's bytes, packed as OpenCV's getByteListFromBits packs rotation 0 (up to 8x8 bits:
        // OpenCV's dictionaries have at most 7x7).
        let mut packed = [0u8; 8];
        if self.per_rotation > packed.len() || inner * inner > 8 * packed.len() {
            return None;
        }
        let (mut byte, mut bit) = (0, 0);
        for y in 1..=inner {
            for x in 1..=inner {
                packed[byte] = (packed[byte] << 1) | bits[y * cells + x];
                bit += 1;
                if bit == 8 {
                    bit = 0;
                    byte += 1;
                }
            }
        }
        let candidate = packed.get(..self.per_rotation)?;
        let max_correction = (self.max_correction_bits as f64 * correction_rate) as u32;
        (0..self.markers).find_map(|m| {
            let row = &self.bytes[m * 4 * self.per_rotation..(m + 1) * 4 * self.per_rotation];
            let (distance, rotation) = row
                .chunks_exact(self.per_rotation)
                .map(|r| {
                    r.iter()
                        .zip(candidate)
                        .map(|(a, b)| (a ^ b).count_ones())
                        .sum::<u32>()
                })
                .enumerate()
                .fold(
                    (u32::MAX, 0),
                    |best, (r, d)| if d < best.0 { (d, r) } else { best },
                );
            (distance <= max_correction).then_some((m as u32, rotation))
        })
    }
}

/// OpenCV 4.7+'s `minGroupDistance`, in modules.
const MIN_GROUP_DISTANCE: f64 = 0.21;

/// OpenCV's `adaptiveThreshold(gray, 255, ADAPTIVE_THRESH_MEAN_C, THRESH_BINARY_INV, win, constant)`
/// into `image` (of gray's size; foreground where OpenCV's is 255): OpenCV's box filter for the mean
/// (`mean` is its buffer), then a comparison the compiler vectorises where OpenCV looks each pixel up in
/// a table. A pixel is set when it is at most the mean minus the constant's floor, as in OpenCV.
fn adaptive_threshold(
    gray: &Mat,
    win: i32,
    constant: f64,
    mean: &mut Mat,
    image: &mut Contours,
) -> Result<()> {
    imgproc::box_filter(
        gray,
        mean,
        -1,
        Size::new(win, win),
        Point::new(-1, -1),
        true,
        core::BORDER_REPLICATE | core::BORDER_ISOLATED,
    )
    .cv("adaptive threshold mean")?;
    let delta = constant.floor() as i16;
    let w = gray.cols().max(1) as usize;
    let src = gray.data_bytes().cv("grey image")?;
    let m = mean.data_bytes().cv("threshold mean")?;
    for ((row, s), mm) in image.rows_mut().zip(src.chunks_exact(w)).zip(m.chunks_exact(w)) {
        for ((d, &s), &mm) in row.iter_mut().zip(s).zip(mm) {
            *d = u8::from(s as i16 <= mm as i16 - delta);
        }
    }
    Ok(())
}

/// A quad from the four vertices `pts` of an approximated contour of `len` points (the caller checks
/// there are four), or None when it fails OpenCV's tests (corner distance, image border).
fn quad_of(pts: &[Point], len: usize, w: i32, h: i32, p: &Params) -> Option<Quad> {
    let min_d = len as f64 * p.min_corner_distance_rate;
    for j in 0..4 {
        let (a, b) = (pts[j], pts[(j + 1) % 4]);
        let d2 = ((a.x - b.x) as f64).powi(2) + ((a.y - b.y) as f64).powi(2);
        if d2 < min_d * min_d {
            return None;
        }
    }
    let b = p.min_distance_to_border;
    if pts
        .iter()
        .any(|q| q.x < b || q.y < b || q.x > w - 1 - b || q.y > h - 1 - b)
    {
        return None;
    }
    let mut corners: [[f64; 2]; 4] = std::array::from_fn(|j| [pts[j].x as f64, pts[j].y as f64]);
    // Clockwise in the image (y down), as OpenCV orders them.
    let (d1, d2) = (
        [corners[1][0] - corners[0][0], corners[1][1] - corners[0][1]],
        [corners[2][0] - corners[0][0], corners[2][1] - corners[0][1]],
    );
    if d1[0] * d2[1] - d1[1] * d2[0] < 0.0 {
        corners.swap(1, 3);
    }
    let perimeter = (0..4)
        .map(|j| dist2(corners[j], corners[(j + 1) % 4]).sqrt())
        .sum();
    Some(Quad { corners, perimeter })
}

/// Groups of quads (indices, largest perimeter first) whose corners lie within `rate` of the smaller's
/// perimeter of each other on average (OpenCV 4.7+'s close-candidate test, any rotation of the corners).
fn group_close(quads: &[Quad], rate: f64) -> Vec<Vec<usize>> {
    let n = quads.len();
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    let centres: Vec<[f64; 2]> = quads.iter().map(|q| centre(&q.corners)).collect();
    for i in 0..n {
        for j in i + 1..n {
            let limit = quads[i].perimeter.min(quads[j].perimeter) * rate;
            // The centres' distance is at most the mean corner distance: a cheap first test.
            if dist2(centres[i], centres[j]) >= limit * limit {
                continue;
            }
            if mean_corner_distance(&quads[i].corners, &quads[j].corners) < limit {
                let (a, b) = (root(&mut parent, i), root(&mut parent, j));
                parent[a] = b;
            }
        }
    }
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut slot: Vec<Option<usize>> = vec![None; n];
    for i in 0..n {
        let r = root(&mut parent, i);
        match slot[r] {
            Some(g) => groups[g].push(i),
            None => {
                slot[r] = Some(groups.len());
                groups.push(vec![i]);
            }
        }
    }
    for g in &mut groups {
        g.sort_by(|&a, &b| quads[b].perimeter.total_cmp(&quads[a].perimeter));
    }
    groups
}

/// The root-mean-square distance between two quads' corners, at the best of the four rotations.
fn mean_corner_distance(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> f64 {
    (0..4)
        .map(|r| (0..4).map(|c| dist2(a[(c + r) % 4], b[c])).sum::<f64>() / 4.0)
        .fold(f64::INFINITY, f64::min)
        .sqrt()
}

fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

pub(crate) fn centre(q: &[[f64; 2]; 4]) -> [f64; 2] {
    let (x, y) = q.iter().fold((0.0, 0.0), |(x, y), c| (x + c[0], y + c[1]));
    [x / 4.0, y / 4.0]
}

/// Whether `p` lies inside the convex quad `q` (either winding).
pub(crate) fn contains(q: &[[f64; 2]; 4], p: [f64; 2]) -> bool {
    let side = |k: usize| {
        let (a, b) = (q[k], q[(k + 1) % 4]);
        (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
    };
    let s = [side(0), side(1), side(2), side(3)];
    s.iter().all(|&v| v >= 0.0) || s.iter().all(|&v| v <= 0.0)
}

/// Otsu's threshold of 8-bit samples: pixels above it are white (OpenCV's THRESH_BINARY | THRESH_OTSU).
fn otsu(px: &[u8]) -> u8 {
    let mut hist = [0u32; 256];
    for &p in px {
        hist[p as usize] += 1;
    }
    let total = px.len() as f64;
    let sum: f64 = hist.iter().enumerate().map(|(i, &c)| i as f64 * c as f64).sum();
    let (mut w0, mut sum0, mut best, mut t) = (0.0, 0.0, -1.0, 0u8);
    for (i, &c) in hist.iter().enumerate() {
        w0 += c as f64;
        if w0 == 0.0 {
            continue;
        }
        let w1 = total - w0;
        if w1 == 0.0 {
            break;
        }
        sum0 += i as f64 * c as f64;
        let (m0, m1) = (sum0 / w0, (sum - sum0) / w1);
        let between = w0 * w1 * (m0 - m1) * (m0 - m1);
        if between > best {
            best = between;
            t = i as u8;
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The port of `Dictionary::identify` answers as OpenCV does: on every marker of two dictionaries
    /// in its four rotations, with a bit flipped, and on patterns of random bits.
    #[test]
    fn identify_agrees_with_opencv() {
        for code in [1, 10] {
            let dict = aruco::get_predefined_dictionary_i32(code).expect("dictionary");
            let codes = Codes::of(&dict).expect("codes");
            let n = dict.marker_size() as usize;
            let cells = n + 2;
            let opencv = |inner: &[u8]| {
                let mut only = Mat::new_rows_cols_with_default(n as i32, n as i32, core::CV_8UC1, 0.0.into())
                    .expect("bits");
                only.data_bytes_mut().expect("bits").copy_from_slice(inner);
                let (mut idx, mut rot) = (-1, 0);
                let found = dict.identify(&only, &mut idx, &mut rot, 0.6).expect("identify");
                found.then_some((idx as u32, rot as usize))
            };
            let ours = |inner: &[u8]| {
                let mut bits = vec![0u8; cells * cells];
                for y in 0..n {
                    bits[(y + 1) * cells + 1..(y + 1) * cells + 1 + n]
                        .copy_from_slice(&inner[y * n..(y + 1) * n]);
                }
                codes.identify(&bits, cells, 0.6)
            };
            let mut state = 12345u64;
            let mut tried = 0;
            for m in 0..codes.markers.min(60) {
                let row = dict
                    .bytes_list()
                    .row(m as i32)
                    .expect("row")
                    .try_clone()
                    .expect("row");
                let bits = aruco::Dictionary::get_bits_from_byte_list(&row, n as i32).expect("bits");
                let b: Vec<u8> = bits.data_bytes().expect("bits").to_vec();
                for r in 0..4 {
                    // Rotate r quarter turns.
                    let mut g = b.clone();
                    for _ in 0..r {
                        let prev = g.clone();
                        for y in 0..n {
                            for x in 0..n {
                                g[y * n + x] = prev[(n - 1 - x) * n + y];
                            }
                        }
                    }
                    assert_eq!(ours(&g), opencv(&g), "dict {code} marker {m} rotation {r}");
                    let mut flipped = g.clone();
                    flipped[(m * 7 + r) % (n * n)] ^= 1;
                    assert_eq!(
                        ours(&flipped),
                        opencv(&flipped),
                        "dict {code} marker {m} rotation {r}, a bit off"
                    );
                    tried += 2;
                }
            }
            for _ in 0..200 {
                let g: Vec<u8> = (0..n * n)
                    .map(|_| {
                        state = state
                            .wrapping_mul(6364136223846793005)
                            .wrapping_add(1442695040888963407);
                        ((state >> 33) & 1) as u8
                    })
                    .collect();
                assert_eq!(ours(&g), opencv(&g), "dict {code} random bits {g:?}");
                tried += 1;
            }
            assert!(tried > 400);
        }
    }

    /// The threshold is OpenCV's, pixel for pixel, for each window the detector uses, on an image with
    /// edges, gradients, noise and both ends of the grey range.
    #[test]
    fn threshold_is_opencvs() {
        let (w, h): (i32, i32) = (97, 61);
        let mut state = 7u64;
        let px: Vec<u8> = (0..w * h)
            .map(|i| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let (x, y) = (i % w, i / w);
                let base = if (x / 9 + y / 7) % 2 == 0 { 20 } else { 230 };
                (base + (x - 48) + ((state >> 40) % 23) as i32 - 11).clamp(0, 255) as u8
            })
            .collect();
        let gray = Mat::new_rows_cols_with_data(h, w, &px)
            .expect("image")
            .try_clone()
            .expect("image");
        for win in [3, 13, 23] {
            for constant in [7.0, 7.5, -3.0] {
                let mut expected = Mat::default();
                imgproc::adaptive_threshold(
                    &gray,
                    &mut expected,
                    255.0,
                    imgproc::ADAPTIVE_THRESH_MEAN_C,
                    imgproc::THRESH_BINARY_INV,
                    win,
                    constant,
                )
                .expect("OpenCV threshold");
                let mut mean = Mat::default();
                let mut image = Contours::new(w as usize, h as usize);
                adaptive_threshold(&gray, win, constant, &mut mean, &mut image).expect("threshold");
                let ours: Vec<u8> = image
                    .rows_mut()
                    .flat_map(|r| r.iter().map(|&v| v * 255).collect::<Vec<u8>>())
                    .collect();
                assert_eq!(
                    ours,
                    expected.data_bytes().expect("OpenCV's"),
                    "window {win}, constant {constant}"
                );
            }
        }
    }

    #[test]
    fn otsu_splits_two_levels() {
        let mut px = vec![30u8; 50];
        px.extend(vec![200u8; 50]);
        let t = otsu(&px);
        assert!((30..200).contains(&t), "{t}");
    }

    #[test]
    fn close_quads_group_and_far_ones_do_not() {
        let q = |x: f64, s: f64| {
            let corners = [[x, 0.0], [x + s, 0.0], [x + s, s], [x, s]];
            Quad {
                corners,
                perimeter: 4.0 * s,
            }
        };
        // A 40-px quad and one 0.5 px larger (another window's outline): one group; one far away: another.
        let groups = group_close(&[q(0.0, 40.0), q(-0.5, 41.0), q(100.0, 40.0)], 0.05);
        assert_eq!(groups.len(), 2);
        assert_eq!(groups[0], vec![1, 0]);
    }
}
