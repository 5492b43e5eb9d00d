//! Sub-pixel marker corners from the marker's four outer edges. OpenCV 4.6's contour corners sit about
//! 0.7 px inside the true square on small markers, and `cornerSubPix` with its fixed window is pulled
//! by the neighbouring bits and the face edge (its window is wider than a module at 80 cm). That inward
//! bias shrinks every marker and pushes the cube ~2 cm too far. Here each edge is located along
//! perpendicular intensity profiles (the gradient peak of the black-to-white step, parabola-fitted),
//! a line is fitted to each edge, and the corners are the lines' intersections.

use crate::error::{CvContext, Result};
use opencv::core::{self, Mat};
use opencv::prelude::*;

/// Bilinear sample of an 8-bit grey image; None outside.
fn sample(img: &[u8], w: usize, h: usize, x: f64, y: f64) -> Option<f64> {
    if x < 0.0 || y < 0.0 || x >= (w - 1) as f64 || y >= (h - 1) as f64 {
        return None;
    }
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let p = |xx: usize, yy: usize| img[yy * w + xx] as f64;
    Some(
        p(x0, y0) * (1.0 - fx) * (1.0 - fy)
            + p(x0 + 1, y0) * fx * (1.0 - fy)
            + p(x0, y0 + 1) * (1.0 - fx) * fy
            + p(x0 + 1, y0 + 1) * fx * fy,
    )
}

/// Profile step of the final edge search, pixels. A tenth of a pixel: at a fifth the median cube
/// position error grows from 3 to 4 mm (the gradient of the bilinear profile is piecewise constant, so
/// a coarse step biases the parabola fit).
const FINE_STEP: f64 = 0.1;
/// Profile samples kept on the stack (a reach up to 3.15 px, a module up to 5 px; beyond, the profile
/// is allocated).
const MAX_PROFILE: usize = 64;
/// The farthest an edge is searched from the contour's edge, pixels (0.6 of a 20-px module: a marker
/// filling a third of the image).
const MAX_REACH: f64 = 12.0;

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

    fn at(&self, x: f64, y: f64) -> Option<f64> {
        sample(self.data, self.w, self.h, x, y)
    }

    /// Refine the corners (TL, TR, BR, BL) of a marker with `cells` modules a side (bits + 2 border).
    /// Returns None when an edge cannot be located (then keep OpenCV's corners).
    pub fn refine(&self, corners: &[[f64; 2]; 4], cells: f64) -> Option<[[f64; 2]; 4]> {
        let mut c = *corners;
        // Twice: the second pass samples across the edges where the first put them (the contour's
        // corners can be a pixel off, which tilts the sampling lines of the first pass).
        let mut pts = Vec::with_capacity(60);
        for _ in 0..2 {
            c = self.refine_once(&c, cells, &mut pts)?;
        }
        // A refinement that moves a corner by more than a module is not a refinement.
        let side = ((corners[0][0] - corners[2][0]).hypot(corners[0][1] - corners[2][1])) / 2f64.sqrt();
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
        for (k, v) in prof.iter_mut().enumerate() {
            let off = from + k as f64 * step;
            *v = self.at(p[0] + n[0] * off, p[1] + n[1] * off)?;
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
        let mut fine = [0.0; MAX_PROFILE];
        let mut long = Vec::new();
        let prof: &mut [f64] = if count <= MAX_PROFILE {
            &mut fine[..count]
        } else {
            long.resize(count, 0.0);
            &mut long
        };
        let from = -reach + first as f64 * FINE_STEP;
        self.profile(p, n, from, FINE_STEP, prof)?;
        // Derivative along the outward normal (dark inside to bright outside: positive); g(k) is at
        // profile sample k + 1.
        let g = |k: usize| (prof[k + 2] - prof[k]) / (2.0 * FINE_STEP);
        let glen = count - 2;
        let (kmax, gmax) =
            (0..glen)
                .map(|k| (k, g(k)))
                .fold((0, f64::MIN), |acc, (k, v)| if v > acc.1 { (k, v) } else { acc });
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

    fn refine_once(
        &self,
        c: &[[f64; 2]; 4],
        cells: f64,
        pts: &mut Vec<([f64; 2], f64)>,
    ) -> Option<[[f64; 2]; 4]> {
        let centre = [
            (c[0][0] + c[1][0] + c[2][0] + c[3][0]) / 4.0,
            (c[0][1] + c[1][1] + c[2][1] + c[3][1]) / 4.0,
        ];
        let mut lines = [([0.0; 2], [0.0; 2]); 4];
        for i in 0..4 {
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
            let module = len / cells;
            // Search within about half a module either side: inside is the black border (one module),
            // outside the white quiet zone.
            let reach = (0.6 * module).clamp(1.0, MAX_REACH);
            let samples = (len.ceil() as usize).clamp(6, 60);
            pts.clear();
            for s in 0..samples {
                // The middle 70 % of the edge: corners are rounded by blur.
                let t = 0.15 + 0.7 * (s as f64 + 0.5) / samples as f64;
                let p = [a[0] + dx * t, a[1] + dy * t];
                if let Some((off, g)) = self.edge_offset(p, n, reach) {
                    pts.push(([p[0] + n[0] * off, p[1] + n[1] * off], g));
                }
            }
            if pts.len() < 4 {
                return None;
            }
            lines[i] = fit_line(pts)?;
        }
        let mut out = [[0.0; 2]; 4];
        // Corner k joins edge k-1 (into it) and edge k (out of it).
        for k in 0..4 {
            out[k] = intersect(lines[(k + 3) % 4], lines[k])?;
        }
        Some(out)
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
