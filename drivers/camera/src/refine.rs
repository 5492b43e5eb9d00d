//! Sub-pixel marker corners from the marker's four outer edges, in two stages.
//!
//! 1. Lines: each edge is located along perpendicular intensity profiles (the gradient peak of the
//!    black-to-white step nearest the contour, parabola-fitted), a line is fitted to each edge's points
//!    robustly (the innermost run of them, see `fit_line_robust`), and the corners are the lines'
//!    intersections. OpenCV 4.6's contour corners sit about 0.7 px inside the true square on small
//!    markers, and `cornerSubPix` with its fixed window is pulled by the neighbouring bits and the face
//!    edge (its window is wider than a module at 80 cm); that inward bias shrinks every marker and pushes
//!    the cube ~2 cm too far.
//! 2. Offsets: a gradient peak is itself pulled inward when another edge lies close outside the marker.
//!    On the shipped cubes the white margin between a marker and the face's edge is 0.6 of a module
//!    (1.7 px at 80 cm), so with the ~0.9 px blur of the optics the face edge's opposite step shifts the
//!    peak by 0.1-0.2 px, the more so the more the face is turned away. Each edge's profiles, averaged
//!    along the edge line of stage 1, are fitted with a model of three blurred steps (the border's inner
//!    edge, the marker edge and the next edge outside) that share one blur, and the line is moved to
//!    the fitted marker edge. On the accuracy test's 50 rendered poses this took the corners' mean inward
//!    bias from 0.093 to 0.060 px and the cube position's median error from 3.0 mm (two stage-1
//!    passes, the code before) to 1.85 mm; on two other sets of 50 poses, 2.4 and 1.8 mm.

mod model;

use crate::error::{CvContext, Result};
use model::fit_marker_edge;
use opencv::core::{self, Mat};
use opencv::prelude::*;

/// Profile step of stage 1's edge search, pixels. A fifth of a pixel: stage 2 moves each line to the
/// edge its model fits, so stage 1 has to give the line's direction more than its exact offset. With
/// the final detector the accuracy test's median cube position error is 1.55 mm at 0.2 px and 1.70 mm at
/// 0.1 px (other poses, seeds 11 and 12: 1.54 / 1.69 mm against 1.92 / 1.60 mm), for half the samples.
/// (Before stage 2 existed, 0.2 px cost a millimetre: the bilinear profile's gradient is piecewise
/// constant, and the parabola fit's offset alone then decided the line.)
const FINE_STEP: f64 = 0.2;
/// Stage 1's points of one edge kept on the stack for the robust fit (an edge has at most 60 samples).
const MAX_PROFILE: usize = 64;
/// Stage 1's profile samples kept on the stack: the whole reach, 2 * MAX_REACH / FINE_STEP + 1 = 121
/// samples. (At 64, a marker with modules over 10 px, a single marker at 0.3 m, allocated the profile
/// for each of its samples.)
const FINE_PROFILE: usize = 128;
/// The farthest an edge is searched from the contour's edge, pixels (0.6 of a 20-px module: a marker
/// filling a third of the image).
const MAX_REACH: f64 = 12.0;
/// The nearest an edge is searched, pixels: OpenCV's contour corners sit up to a pixel inside the edge,
/// and a corner off by a pixel or two more tilts the sampling line. With 1 px (the bound before) small
/// or foreshortened markers (module 1.7-2.4 px across the edge) lost most of their profiles, failed, and
/// kept OpenCV's corners, 1-2.5 px off (on the recall test's images and on the accuracy test's steep
/// faces); at 1.5 px the accuracy test's corners' mean inward bias went from 0.069 to 0.050 px (2 px:
/// 0.045 px, for a longer search on every small marker).
const MIN_REACH: f64 = 1.5;
/// A gradient hill counts as an edge when it rises above this fraction of the profile's strongest; of
/// those, stage 1 takes the one nearest the contour's line (see `fine_peak`). Over 540 images of the
/// recall fixture (the test's 60 and 480 of seeds 101-104; 2183 markers) the markers with a corner more
/// than 2 px off both OpenCV 4.7+'s and the drawn one: 9 at 0.3 (none of the test's), 10 at 0.5, 12
/// taking the strongest hill as before (2 of the test's).
const HILL_FRACTION: f64 = 0.3;

/// Profile step of the edge model's mean profile, pixels (about: a whole number of steps spans the
/// window). The mean over an edge's samples is a smooth edge spread
/// function (each sample sees the edge at another sub-pixel phase); 0.4 px resolves it as well as 0.25 px
/// did on the accuracy test (median position error within 0.1 mm), at 16 points for a 2.9 px module.
const MODEL_STEP: f64 = 0.4;
/// The model's window, in modules of the marker: inside far enough to hold the border's inner edge (one
/// module in), outside far enough to hold the next edge of a narrow margin, and no farther: the bits
/// and an adjacent face beyond are not modelled.
const MODEL_INSIDE_MODULES: f64 = 1.3;
const MODEL_OUTSIDE_MODULES: f64 = 0.9;
/// Points of the model's mean profile, at least and at most.
const MIN_MODEL_PROFILE: usize = 10;
const MAX_MODEL_PROFILE: usize = 24;

/// A borrowed 8-bit grey image for sampling: bilinear samples straight from its bytes, no copy and no
/// float image.
pub struct Sampler<'a> {
    data: &'a [u8],
    w: usize,
    h: usize,
}

impl<'a> Sampler<'a> {
    /// A sampler over `gray`, which must be a continuous 8-bit single-channel image (what
    /// [`crate::detect::to_gray`] returns).
    pub fn new(gray: &'a Mat) -> Result<Sampler<'a>> {
        if gray.typ() != core::CV_8UC1 || !gray.is_continuous() {
            return Err(crate::error::CameraError::Invalid {
                what: "edge refinement".into(),
                reason: format!(
                    "needs a continuous 8-bit grey image, got type {} (continuous: {})",
                    gray.typ(),
                    gray.is_continuous()
                ),
            });
        }
        Ok(Sampler {
            data: gray.data_bytes().cv("grey image")?,
            w: gray.cols() as usize,
            h: gray.rows() as usize,
        })
    }

    /// Whether a bilinear sample at (x, y) has all four of its pixels in the image.
    fn inside(&self, x: f64, y: f64) -> bool {
        x >= 0.0 && y >= 0.0 && x < (self.w - 1) as f64 && y < (self.h - 1) as f64
    }

    /// Refine the corners (TL, TR, BR, BL) of a marker with `cells` modules a side (bits + 2 border).
    /// Returns None when an edge cannot be located (then keep OpenCV's corners).
    pub fn refine(&self, corners: &[[f64; 2]; 4], cells: f64) -> Option<[[f64; 2]; 4]> {
        let mut c = *corners;
        // Stage 1 once: stage 2 samples across the edges where stage 1 put them, so a contour corner a
        // pixel off (which tilts stage 1's sampling lines) does not reach the result. (A second stage-1
        // pass, as before stage 2 existed, changed the test poses' median error by under 0.2 mm either way.)
        let mut pts = Vec::with_capacity(60);
        c = self.refine_once(&c, cells, &mut pts)?;
        // Stage 2 keeps stage 1's line where the model does not fit (see `fit_marker_edge`).
        if let Some(moved) = self.refine_offsets(&c, cells) {
            c = moved;
        }
        // A refinement that moves a corner by more than a module is not a refinement. The module from the
        // mean side: one diagonal is short on a marker foreshortened along the other, and the contour's
        // corners there sit 2 px and more inside the true ones (blur rounds the acute corners).
        let side = (0..4)
            .map(|k| {
                let (a, b) = (corners[k], corners[(k + 1) % 4]);
                (a[0] - b[0]).hypot(a[1] - b[1])
            })
            .sum::<f64>()
            / 4.0;
        let module = side / cells;
        for k in 0..4 {
            if (c[k][0] - corners[k][0]).hypot(c[k][1] - corners[k][1]) > module.max(1.0) {
                return None;
            }
        }
        Some(c)
    }

    /// The intensity profile along `n` through `p` at offsets `from + k * step` (k = 0..count) into
    /// `prof`; None if it leaves the image.
    fn profile(&self, p: [f64; 2], n: [f64; 2], from: f64, step: f64, prof: &mut [f64]) -> Option<()> {
        let last = from + prof.len().saturating_sub(1) as f64 * step;
        // The samples lie on a segment: when both ends are inside, so is every sample, and the loop
        // below needs no bounds test of its own.
        if !(self.inside(p[0] + n[0] * from, p[1] + n[1] * from)
            && self.inside(p[0] + n[0] * last, p[1] + n[1] * last))
        {
            return None;
        }
        let (w, data) = (self.w, self.data);
        // The sample index as a float, counted (exact for whole numbers, so `off` is what the bounds
        // test above computed), which saves an unsigned-to-float conversion per sample.
        let mut kf = 0.0;
        for v in prof.iter_mut() {
            let off = from + kf * step;
            kf += 1.0;
            let (x, y) = (p[0] + n[0] * off, p[1] + n[1] * off);
            // Non-negative and inside the image (the ends were checked): truncation is floor, and unlike
            // `f64::floor` one instruction without SSE4.1 (floor is a libm call on the baseline x86-64
            // target). Through i32 (an OpenCV image's sides are i32): a single conversion each way,
            // where usize costs a saturating sequence; the value is the same.
            let (x0, y0) = (x as i32, y as i32);
            let (fx, fy) = (x - x0 as f64, y - y0 as f64);
            let i = y0 as usize * w + x0 as usize;
            // The four pixels, with one bounds check.
            let px = &data[i..i + w + 2];
            let (a, b, c, d) = (px[0] as f64, px[1] as f64, px[w] as f64, px[w + 1] as f64);
            let top = a + (b - a) * fx;
            let bottom = c + (d - c) * fx;
            *v = top + (bottom - top) * fy;
        }
        Some(())
    }

    /// Offset along the outward normal `n` of the strongest dark-to-bright step within `reach` of `p`
    /// (sub-sample by a parabola through the gradient peak), with its gradient; None if there is none.
    /// The whole reach at the fine step: a coarse pass first, then the fine step only around its peak,
    /// was tried and moves corners by 0.1-2 px (a blurred edge's fine gradient is a plateau about a
    /// pixel wide, and which sample tops it decides the offset; over the many samples of an edge the
    /// line fit averages that out only when every sample searches the same way).
    fn edge_offset(&self, p: [f64; 2], n: [f64; 2], reach: f64) -> Option<(f64, f64)> {
        let last = (2.0 * reach / FINE_STEP) as usize;
        self.fine_peak(p, n, reach, 0, last + 1)
    }

    /// The gradient peak over fine-grid samples `first..first + count` (offsets `-reach + k *
    /// FINE_STEP`), parabola-refined: (offset, gradient); None if it is weak or at the window's end.
    fn fine_peak(
        &self,
        p: [f64; 2],
        n: [f64; 2],
        reach: f64,
        first: usize,
        count: usize,
    ) -> Option<(f64, f64)> {
        if count < 5 {
            return None;
        }
        // Profile and gradient on the stack up to the longest reach (MAX_REACH), so no sample allocates.
        let mut fine = [0.0; FINE_PROFILE];
        let mut grad = [0.0; FINE_PROFILE];
        let mut long = (Vec::new(), Vec::new());
        let (prof, grad): (&mut [f64], &mut [f64]) = if count <= FINE_PROFILE {
            (&mut fine[..count], &mut grad[..count - 2])
        } else {
            long.0.resize(count, 0.0);
            long.1.resize(count - 2, 0.0);
            (&mut long.0, &mut long.1)
        };
        let from = -reach + first as f64 * FINE_STEP;
        self.profile(p, n, from, FINE_STEP, prof)?;
        // Derivative along the outward normal (dark inside to bright outside: positive); grad[k] is at
        // profile sample k + 1. Once per sample: the searches below read it up to three times.
        for (k, g) in grad.iter_mut().enumerate() {
            *g = (prof[k + 2] - prof[k]) / (2.0 * FINE_STEP);
        }
        let g = |k: usize| grad[k];
        let glen = count - 2;
        // The peak of the hill nearest the contour's line (offset 0) among those above HILL_FRACTION of
        // the strongest: outside a marker's edge the next dark-to-bright step (a shaded face's edge on a
        // brighter table, 0.6 module out) can be the stronger one, and took up to half an edge's
        // profiles at close range.
        let top = grad.iter().copied().fold(f64::MIN, f64::max);
        let hill = top * HILL_FRACTION;
        let offset = |k: usize| from + (k as f64 + 1.0) * FINE_STEP;
        let mut best: Option<(usize, f64)> = None;
        let mut run: Option<(usize, f64)> = None;
        for k in 0..=glen {
            let v = if k < glen { g(k) } else { f64::MIN };
            if v > hill {
                if run.is_none_or(|(_, r)| v > r) {
                    run = Some((k, v));
                }
            } else if let Some((kr, vr)) = run.take() {
                if best.is_none_or(|(kb, _)| offset(kr).abs() < offset(kb).abs()) {
                    best = Some((kr, vr));
                }
            }
        }
        let (kmax, gmax) = best?;
        // A peak at the window's end is not located (at the reach's end it is no edge of this marker).
        if gmax <= 5.0 || kmax == 0 || kmax + 1 >= glen {
            return None;
        }
        let (gl, gr) = (g(kmax - 1), g(kmax + 1));
        let denom = gl - 2.0 * gmax + gr;
        let frac = if denom.abs() > 1e-12 {
            0.5 * (gl - gr) / denom
        } else {
            0.0
        };
        Some((from + (kmax as f64 + 1.0 + frac) * FINE_STEP, gmax))
    }

    /// Stage 2: move each of the lines through `c` (corners TL, TR, BR, BL) to the marker edge that
    /// the blurred-step model fits to the edge's mean profile. None if an edge's profile leaves the
    /// image or its model does not fit.
    fn refine_offsets(&self, c: &[[f64; 2]; 4], cells: f64) -> Option<[[f64; 2]; 4]> {
        let mut lines = [([0.0; 2], [0.0; 2]); 4];
        let mut one = [0.0; MAX_MODEL_PROFILE];
        let mut mean = [0.0; MAX_MODEL_PROFILE];
        for (i, line) in lines.iter_mut().enumerate() {
            let edge = Edge::of(c, i)?;
            let Edge { d, n, mid, .. } = edge;
            let module = module_across(c, i, cells);
            let from = -MODEL_INSIDE_MODULES * module;
            let window = (MODEL_INSIDE_MODULES + MODEL_OUTSIDE_MODULES) * module;
            let count = (window / MODEL_STEP) as usize + 1;
            // Too few points to hold three steps: a marker this small keeps stage 1's lines. Past
            // MAX_MODEL_PROFILE (a module over 4.2 px) the margin is over 2.5 px, and the pull of the
            // next edge on stage 1's peak is under 0.03 px: stage 1's lines are the answer.
            if !(MIN_MODEL_PROFILE..=MAX_MODEL_PROFILE).contains(&count) {
                return None;
            }
            let step = window / (count - 1) as f64;
            let (one, mean) = (&mut one[..count], &mut mean[..count]);
            mean.fill(0.0);
            let mut used = 0usize;
            for p in edge.sample_points() {
                if self.profile(p, n, from, step, one).is_some() {
                    mean.iter_mut().zip(one.iter()).for_each(|(m, v)| *m += v);
                    used += 1;
                }
            }
            if used < 4 {
                return None;
            }
            mean.iter_mut().for_each(|m| *m /= used as f64);
            // An edge the model does not fit keeps its stage-1 line.
            let offset = fit_marker_edge(from, step, mean, module).unwrap_or(0.0);
            *line = ([mid[0] + n[0] * offset, mid[1] + n[1] * offset], d);
        }
        corners_of(&lines)
    }

    fn refine_once(
        &self,
        c: &[[f64; 2]; 4],
        cells: f64,
        pts: &mut Vec<([f64; 2], f64)>,
    ) -> Option<[[f64; 2]; 4]> {
        let mut lines = [([0.0; 2], [0.0; 2]); 4];
        for (i, line) in lines.iter_mut().enumerate() {
            let edge = Edge::of(c, i)?;
            let n = edge.n;
            let module = module_across(c, i, cells);
            // Search within about half a module either side: inside is the black border (one module),
            // outside the white quiet zone.
            let reach = (0.6 * module).clamp(MIN_REACH, MAX_REACH);
            pts.clear();
            for p in edge.sample_points() {
                if let Some((off, g)) = self.edge_offset(p, n, reach) {
                    pts.push(([p[0] + n[0] * off, p[1] + n[1] * off], g));
                }
            }
            if pts.len() < 4 {
                return None;
            }
            *line = fit_line_robust(pts, n)?;
        }
        corners_of(&lines)
    }
}

/// The module of a marker with corners `c` (TL, TR, BR, BL) and `cells` modules a side, across its
/// edge `i`: the mean length of the two edges beside it over `cells`. Along an edge's normal the black
/// border is a module of those edges, not of the edge itself: on a marker foreshortened to 10 x 15 px
/// the short edges' own length gave a 1-px search that missed their blurred edges.
fn module_across(c: &[[f64; 2]; 4], i: usize, cells: f64) -> f64 {
    let len = |k: usize| {
        let (a, b) = (c[k % 4], c[(k + 1) % 4]);
        (a[0] - b[0]).hypot(a[1] - b[1])
    };
    (len(i + 1) + len(i + 3)) / (2.0 * cells)
}

/// Edge `i` of a marker with corners `c` (TL, TR, BR, BL): from corner i to corner i + 1.
struct Edge {
    a: [f64; 2],
    dx: f64,
    dy: f64,
    len: f64,
    /// Unit direction, and the unit normal pointing out of the marker.
    d: [f64; 2],
    n: [f64; 2],
    mid: [f64; 2],
}

impl Edge {
    /// None for an edge under 4 px: too short to refine.
    fn of(c: &[[f64; 2]; 4], i: usize) -> Option<Edge> {
        let centre = [
            (c[0][0] + c[1][0] + c[2][0] + c[3][0]) / 4.0,
            (c[0][1] + c[1][1] + c[2][1] + c[3][1]) / 4.0,
        ];
        let a = c[i];
        let b = c[(i + 1) % 4];
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = dx.hypot(dy);
        if len < 4.0 {
            return None;
        }
        let d = [dx / len, dy / len];
        let mut n = [-d[1], d[0]];
        let mid = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
        if (mid[0] - centre[0]) * n[0] + (mid[1] - centre[1]) * n[1] < 0.0 {
            n = [-n[0], -n[1]];
        }
        Some(Edge {
            a,
            dx,
            dy,
            len,
            d,
            n,
            mid,
        })
    }

    /// Where the perpendicular profiles cross the edge: about one a pixel (6 to 60) over its middle
    /// 70 %, since blur rounds the corners.
    fn sample_points(&self) -> impl Iterator<Item = [f64; 2]> + '_ {
        let samples = (self.len.ceil() as usize).clamp(6, 60);
        (0..samples).map(move |s| {
            let t = 0.15 + 0.7 * (s as f64 + 0.5) / samples as f64;
            [self.a[0] + self.dx * t, self.a[1] + self.dy * t]
        })
    }
}

/// Weighted total-least-squares line: (point, direction).
fn fit_line(pts: &[([f64; 2], f64)]) -> Option<([f64; 2], [f64; 2])> {
    let wsum: f64 = pts.iter().map(|p| p.1).sum();
    let mx = pts.iter().map(|p| p.0[0] * p.1).sum::<f64>() / wsum;
    let my = pts.iter().map(|p| p.0[1] * p.1).sum::<f64>() / wsum;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for (p, w) in pts {
        let (x, y) = (p[0] - mx, p[1] - my);
        sxx += w * x * x;
        sxy += w * x * y;
        syy += w * y * y;
    }
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let d = [angle.cos(), angle.sin()];
    (mx.is_finite() && my.is_finite()).then_some(([mx, my], d))
}

/// Stage 1's points farther than this many times their median distance from the line of the inner
/// points (and more than [`MIN_OUTLIER_PX`]) are not on the edge.
const OUTLIER_MEDIANS: f64 = 4.0;
const MIN_OUTLIER_PX: f64 = 0.5;

/// The edge line through stage 1's points (offsets along the outward normal `n`), robust to points on
/// another edge outside: a stronger dark-to-bright step within the search's reach (a shaded face's
/// edge on a brighter table 0.6 module out, a dark line on the table beside a narrow quiet zone) takes
/// some profiles' peaks, up to half of an edge's at close range, and one such run tilted a line 4
/// degrees, a corner 9 px. The marker's edge is the innermost such step (inside is its black border),
/// so: a first fit; a fit to the points on or inside it; then a fit to every point near that line.
fn fit_line_robust(pts: &mut Vec<([f64; 2], f64)>, n: [f64; 2]) -> Option<([f64; 2], [f64; 2])> {
    let signed = |p: &[f64; 2], (q, _): &([f64; 2], [f64; 2])| (p[0] - q[0]) * n[0] + (p[1] - q[1]) * n[1];
    let first = fit_line(pts)?;
    let count = pts.len().min(MAX_PROFILE);
    let mut off = [0.0; MAX_PROFILE];
    for (slot, (p, _)) in off.iter_mut().zip(pts.iter()) {
        *slot = signed(p, &first);
    }
    let mut sorted = off;
    let (_, &mut mid, _) = sorted[..count].select_nth_unstable_by(count / 2, f64::total_cmp);
    let inner: Vec<([f64; 2], f64)> = pts
        .iter()
        .zip(off.iter())
        .filter(|(_, &o)| o <= mid)
        .map(|(p, _)| *p)
        .collect();
    if inner.len() < 4 {
        return Some(first);
    }
    let line = fit_line(&inner)?;
    let mut spread = [0.0; MAX_PROFILE];
    for (slot, (p, _)) in spread.iter_mut().zip(inner.iter()) {
        *slot = signed(p, &line).abs();
    }
    let m = inner.len().min(MAX_PROFILE);
    let (_, &mut median, _) = spread[..m].select_nth_unstable_by(m / 2, f64::total_cmp);
    let limit = (OUTLIER_MEDIANS * median).max(MIN_OUTLIER_PX);
    pts.retain(|(p, _)| signed(p, &line).abs() <= limit);
    if pts.len() < 4 {
        return None;
    }
    fit_line(pts)
}

/// The corners (TL, TR, BR, BL) where the four edge lines (point, direction) meet: corner k joins edge
/// k-1 (into it) and edge k (out of it). None if two neighbouring lines are parallel.
fn corners_of(lines: &[([f64; 2], [f64; 2]); 4]) -> Option<[[f64; 2]; 4]> {
    let mut out = [[0.0; 2]; 4];
    for (k, corner) in out.iter_mut().enumerate() {
        *corner = intersect(lines[(k + 3) % 4], lines[k])?;
    }
    Some(out)
}

fn intersect(l1: ([f64; 2], [f64; 2]), l2: ([f64; 2], [f64; 2])) -> Option<[f64; 2]> {
    let (p, r) = l1;
    let (q, s) = l2;
    let cross = r[0] * s[1] - r[1] * s[0];
    if cross.abs() < 1e-6 {
        return None;
    }
    let t = ((q[0] - p[0]) * s[1] - (q[1] - p[1]) * s[0]) / cross;
    Some([p[0] + t * r[0], p[1] + t * r[1]])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_non_grey_image_is_refused_with_its_type() {
        let bgr = Mat::new_rows_cols_with_default(4, 4, core::CV_8UC3, core::Scalar::all(0.0)).expect("mat");
        let err = Sampler::new(&bgr).err().expect("refused").to_string();
        assert!(err.contains("8-bit grey"), "{err}");
    }
}
