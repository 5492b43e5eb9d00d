//! OpenCV 4.6's `approxPolyDP` (closed curves of integer points) and `isContourConvex`, ported: the
//! same polygon, vertex for vertex (unit tests hold both to OpenCV's).
//!
//! Why: the candidate search runs the polygon fit on every contour of a marker's length, a few hundred a
//! frame on a cluttered table (the recall fixture's 001-single-dark: about 180 in one threshold window,
//! 42,000 points in all). Each call through the bindings wraps the points in an `InputArray`, allocates
//! OpenCV's work buffers and copies the result out into a new vector; here the points are read where
//! the tracer left them and the buffers are kept.

use opencv::core::Point;

/// Working memory of [`approx_closed`], kept across a frame's contours.
#[derive(Default)]
pub struct Approx {
    /// Pending slices of the contour (start, end), OpenCV's explicit recursion stack.
    stack: Vec<(usize, usize)>,
    /// The polygon's vertices.
    pub out: Vec<Point>,
}

impl Approx {
    /// Douglas-Peucker on the closed contour `src` with tolerance `eps` pixels, as OpenCV's
    /// `approxPolyDP(src, out, eps, true)` computes it (`approxPolyDP_` in imgproc/src/approx.cpp),
    /// into `self.out`: the same start (approximately the two farthest points, three passes), the same
    /// splits, and the same last pass removing vertices on near-straight runs.
    pub fn approx_closed(&mut self, src: &[Point], eps: f64) {
        let (stack, out) = (&mut self.stack, &mut self.out);
        stack.clear();
        out.clear();
        let count = src.len();
        if count == 0 {
            return;
        }
        let next = |p: usize| if p + 1 >= count { 0 } else { p + 1 };
        let eps = eps * eps;
        // 1. Approximately the two farthest points: from the first point, the farthest from it, then
        // the farthest from that, three times.
        let mut far = 0usize;
        let mut pos = 0usize;
        let mut start_pt = src[0];
        let mut le_eps = false;
        for _ in 0..3 {
            pos = (pos + far) % count;
            start_pt = src[pos];
            pos = next(pos);
            let mut max_dist = 0.0;
            for j in 1..count {
                let pt = src[pos];
                pos = next(pos);
                let (dx, dy) = ((pt.x - start_pt.x) as f64, (pt.y - start_pt.y) as f64);
                let dist = dx * dx + dy * dy;
                if dist > max_dist {
                    max_dist = dist;
                    far = j;
                }
            }
            le_eps = max_dist <= eps;
        }
        // 2. The two halves between them, or one point when the contour is within the tolerance.
        if le_eps {
            out.push(start_pt);
        } else {
            let first = pos % count;
            let second = (far + first) % count;
            stack.push((second, first));
            stack.push((first, second));
        }
        // 3. Split each slice at its point farthest from its chord until every slice is within the
        // tolerance; each kept slice gives its start point.
        let mut split = 0usize;
        while let Some((start, end)) = stack.pop() {
            let end_pt = src[end];
            let mut pos = start;
            let mut start_pt = src[pos];
            pos = next(pos);
            let le_eps = if pos != end {
                let (dx, dy) = ((end_pt.x - start_pt.x) as f64, (end_pt.y - start_pt.y) as f64);
                let mut max_dist = 0.0;
                while pos != end {
                    let pt = src[pos];
                    pos = next(pos);
                    let dist = ((pt.y - start_pt.y) as f64 * dx - (pt.x - start_pt.x) as f64 * dy).abs();
                    if dist > max_dist {
                        max_dist = dist;
                        split = (pos + count - 1) % count;
                    }
                }
                max_dist * max_dist <= eps * (dx * dx + dy * dy)
            } else {
                start_pt = src[start];
                true
            };
            if le_eps {
                out.push(start_pt);
            } else {
                stack.push((split, end));
                stack.push((start, split));
            }
        }
        // 4. Drop a vertex that lies within half the tolerance of the line through its neighbours,
        // between them, on a run that is neither horizontal nor vertical.
        // Step 2 wrote a point or pushed two slices, each of which writes at least one: `out` is not
        // empty, and `count - 1` below is in range.
        let count = out.len();
        let next = |p: usize| if p + 1 >= count { 0 } else { p + 1 };
        let mut new_count = count;
        let mut pos = count - 1;
        let mut start_pt = out[pos];
        pos = next(pos);
        let mut wpos = pos;
        let mut pt = out[pos];
        pos = next(pos);
        let mut i = 0;
        while i < count && new_count > 2 {
            let end_pt = out[pos];
            pos = next(pos);
            let (dx, dy) = ((end_pt.x - start_pt.x) as f64, (end_pt.y - start_pt.y) as f64);
            let dist = ((pt.x - start_pt.x) as f64 * dy - (pt.y - start_pt.y) as f64 * dx).abs();
            let inner = (pt.x - start_pt.x) * (end_pt.x - pt.x) + (pt.y - start_pt.y) * (end_pt.y - pt.y);
            if dist * dist <= 0.5 * eps * (dx * dx + dy * dy) && dx != 0.0 && dy != 0.0 && inner >= 0 {
                new_count -= 1;
                start_pt = end_pt;
                out[wpos] = start_pt;
                wpos = next(wpos);
                pt = out[pos];
                pos = next(pos);
                i += 2;
                continue;
            }
            start_pt = pt;
            out[wpos] = start_pt;
            wpos = next(wpos);
            pt = end_pt;
            i += 1;
        }
        out.truncate(new_count);
    }
}

/// OpenCV's `isContourConvex` of a polygon of integer points: every turn the same way, and none
/// straight (a straight or reversed turn is not convex).
pub fn is_convex(p: &[Point]) -> bool {
    let n = p.len();
    if n == 0 {
        return false;
    }
    let mut prev = p[(2 * n - 2) % n];
    let mut cur = p[n - 1];
    let (mut dx0, mut dy0) = (cur.x - prev.x, cur.y - prev.y);
    let mut orientation = 0;
    for &q in p {
        prev = cur;
        cur = q;
        let (dx, dy) = (cur.x - prev.x, cur.y - prev.y);
        let (dxdy0, dydx0) = (dx as i64 * dy0 as i64, dy as i64 * dx0 as i64);
        orientation |= if dydx0 > dxdy0 {
            1
        } else if dydx0 < dxdy0 {
            2
        } else {
            3
        };
        if orientation == 3 {
            return false;
        }
        (dx0, dy0) = (dx, dy);
    }
    true
}

#[cfg(test)]
mod tests {
    use super::super::contours::Contours;
    use super::*;
    use opencv::core::{Mat, Vector};
    use opencv::imgproc;
    use opencv::prelude::*;

    fn lcg(state: &mut u64) -> u64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        *state >> 33
    }

    /// Contours of thresholded noisy squares and gradients (what the detector fits polygons to), and
    /// of random blobs.
    fn contours() -> Vec<Vec<Point>> {
        let (w, h) = (160usize, 120usize);
        let mut state = 11u64;
        let mut all = Vec::new();
        for round in 0..3 {
            let gray: Vec<u8> = (0..w * h)
                .map(|i| {
                    let (x, y) = (i % w, i / w);
                    let (u, v) = (x as f64 + 0.3 * y as f64, y as f64 - 0.2 * x as f64);
                    let square = ((u / (11.0 + round as f64)) as i64 + (v / 13.0) as i64) % 3 == 0;
                    let base = if square { 40 } else { 140 + (x as u64 / 4) };
                    (base + lcg(&mut state) % (20 + 20 * round)).min(255) as u8
                })
                .collect();
            let gray = Mat::new_rows_cols_with_data(h as i32, w as i32, &gray)
                .expect("image")
                .try_clone()
                .expect("image");
            for win in [3, 13, 23] {
                let mut bin = Mat::default();
                imgproc::adaptive_threshold(
                    &gray,
                    &mut bin,
                    255.0,
                    imgproc::ADAPTIVE_THRESH_MEAN_C,
                    imgproc::THRESH_BINARY_INV,
                    win,
                    7.0,
                )
                .expect("threshold");
                let px = bin.data_bytes().expect("bytes");
                let mut traced = Contours::new(w, h);
                for (y, row) in traced.rows_mut().enumerate() {
                    for (x, v) in row.iter_mut().enumerate() {
                        *v = u8::from(px[y * w + x] != 0);
                    }
                }
                traced.trace(1, usize::MAX);
                all.extend(traced.iter().map(|c| c.to_vec()));
            }
        }
        assert!(all.len() > 500, "{} contours", all.len());
        all
    }

    #[test]
    fn polygons_are_opencvs() {
        let mut ours = Approx::default();
        let mut theirs: Vector<Point> = Vector::new();
        let mut tried = 0;
        for c in contours() {
            for rate in [0.01, 0.03, 0.05, 0.1, 0.2] {
                let eps = c.len() as f64 * rate;
                let v: Vector<Point> = c.iter().copied().collect();
                imgproc::approx_poly_dp(&v, &mut theirs, eps, true).expect("OpenCV polygon");
                ours.approx_closed(&c, eps);
                assert_eq!(
                    ours.out,
                    theirs.to_vec(),
                    "contour of {} points at {rate}: {c:?}",
                    c.len()
                );
                tried += 1;
            }
        }
        assert!(tried > 2500);
    }

    #[test]
    fn convexity_is_opencvs() {
        let mut state = 3u64;
        let mut convex = 0;
        for k in 0..4000 {
            let n = 1 + k % 6;
            let spread = if k % 2 == 0 { 6 } else { 40 };
            let p: Vec<Point> = (0..n)
                .map(|_| {
                    Point::new(
                        (lcg(&mut state) % spread) as i32,
                        (lcg(&mut state) % spread) as i32,
                    )
                })
                .collect();
            let v: Vector<Point> = p.iter().copied().collect();
            let expected = imgproc::is_contour_convex(&v).expect("OpenCV convexity");
            assert_eq!(is_convex(&p), expected, "{p:?}");
            convex += usize::from(expected);
        }
        assert!(convex > 500, "{convex} convex of 4000");
    }
}
