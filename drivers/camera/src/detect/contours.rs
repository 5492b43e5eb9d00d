//! OpenCV 4.6's `findContours(RETR_LIST, CHAIN_APPROX_NONE)`, ported: the same borders, the same
//! points in the same order, the same contours in the same order (a unit test holds it to OpenCV's).
//!
//! Why not OpenCV's own: on a noisy frame a threshold window has thousands of borders, almost all a few
//! pixels long (the recall fixture's 020-cube-dark: about 3100 in the 23-px window, 4.5 points each).
//! OpenCV 4.6 traces each into a `CvSeq` in a memory storage, links it into a tree, then copies every
//! one into its own `std::vector` of the output, and the Rust bindings copy each again to read it. That
//! cost 2.9 ms for three windows on that frame, about what OpenCV 4.7+'s whole detection takes. The
//! candidate search needs only contours of a marker's size (`minMarkerPerimeterRate` to
//! `maxMarkerPerimeterRate`), so this tracer follows every border as OpenCV does (each one marks the
//! image, which decides the borders after it) and keeps only those, in one reused buffer.
//!
//! The algorithm is Suzuki and Abe's border following as OpenCV 4.6 implements it (`cvFindNextContour`
//! and `icvFetchContour` in modules/imgproc/src/contours.cpp): the binary image with a one-pixel frame
//! of zeros, foreground 1; a raster scan starts an outer border where a 0 is followed by a 1 and a hole
//! border where a 1 or an already-followed (positive) pixel is followed by a 0; following marks each
//! pixel of the border 2, or -126 where the border leaves it on its right (the scan then starts no hole
//! there).

use opencv::core::Point;

/// Chain-code steps: right, up-right, up, up-left, left, down-left, down, down-right (OpenCV's order).
const STEP: [(i32, i32); 8] = [
    (1, 0),
    (1, -1),
    (0, -1),
    (-1, -1),
    (-1, 0),
    (-1, 1),
    (0, 1),
    (1, 1),
];

/// OpenCV's marks of a followed pixel (8-bit images, every border one label): 2, or 2 | -128 where
/// the border leaves the pixel on its right side (OpenCV's `schar` -126, stored here as its byte).
const MARK: u8 = 2;
const MARK_RIGHT: u8 = 0x82;

/// A binary image to trace (with OpenCV's one-pixel frame of zeros) and the contours kept from it.
pub struct Contours {
    /// Image width and height, without the frame.
    w: usize,
    h: usize,
    /// (w + 2) x (h + 2) pixels: 0 background, 1 foreground, or a mark once followed.
    img: Vec<u8>,
    /// The kept contours' points, one after another, and where each ends.
    points: Vec<Point>,
    ends: Vec<usize>,
}

impl Contours {
    /// An empty (all background) `w` x `h` image.
    pub fn new(w: usize, h: usize) -> Contours {
        Contours {
            w,
            h,
            img: vec![0; (w + 2) * (h + 2)],
            points: Vec::new(),
            ends: Vec::new(),
        }
    }

    /// The image's rows, top to bottom, to write in place: foreground 1, background 0. The frame is not
    /// among them, so it stays zero.
    pub fn rows_mut(&mut self) -> impl Iterator<Item = &mut [u8]> {
        let (w, h, stride) = (self.w, self.h, self.w + 2);
        self.img[stride..stride * (h + 1)]
            .chunks_exact_mut(stride)
            .map(move |r| &mut r[1..1 + w])
    }

    /// Follow every border of the image (which marks it: set it again before the next call) and keep
    /// the contours of `min_len..=max_len` points, what OpenCV's `findContours` would give filtered
    /// by length.
    pub fn trace(&mut self, min_len: usize, max_len: usize) {
        self.points.clear();
        self.ends.clear();
        let (w, h, stride) = (self.w, self.h, self.w + 2);
        let s = stride as isize;
        // The neighbour in each chain-code direction, twice over (the search below wraps past 7).
        let d8 = [1, 1 - s, -s, -s - 1, -1, s - 1, s, s + 1];
        let deltas: [isize; 16] = std::array::from_fn(|k| d8[k % 8]);
        for y in 1..=h {
            let row = y * stride;
            let mut prev: u8 = 0;
            let mut x = 1;
            while x <= w {
                // Runs of one value, eight pixels at a time (noise-free rows are mostly runs): the
                // first byte that differs from `prev`, or the frame past the row's end.
                let rep = u64::from(prev) * 0x0101_0101_0101_0101;
                while x + 7 <= w + 1 {
                    let i = row + x;
                    let mut word = [0u8; 8];
                    word.copy_from_slice(&self.img[i..i + 8]);
                    let diff = u64::from_le_bytes(word) ^ rep;
                    if diff != 0 {
                        x += diff.trailing_zeros() as usize / 8;
                        break;
                    }
                    x += 8;
                }
                if x > w {
                    break;
                }
                let p = self.img[row + x];
                if p == prev {
                    x += 1;
                    continue;
                }
                // An outer border starts at 0 then 1; a hole border at a 1 or a followed pixel not on a
                // border's right side (positive as OpenCV's `schar`), then 0.
                let hole = if prev == 0 && p == 1 {
                    false
                } else if p == 0 && (1..0x80).contains(&prev) {
                    true
                } else {
                    prev = p;
                    x += 1;
                    continue;
                };
                let start = row + x - usize::from(hole);
                // Image coordinates: the frame shifts everything by one pixel.
                let origin = Point::new((x - usize::from(hole) - 1) as i32, (y - 1) as i32);
                let begin = self.points.len();
                follow(&mut self.img, start, origin, hole, &deltas, &mut self.points);
                let len = self.points.len() - begin;
                if (min_len..=max_len).contains(&len) {
                    self.ends.push(self.points.len());
                } else {
                    self.points.truncate(begin);
                }
                // Following may have marked this pixel; the scan goes on from what it is now.
                prev = self.img[row + x];
                x += 1;
            }
        }
    }

    /// The kept contours in the order OpenCV's `findContours` returns them: RETR_LIST links each
    /// new contour in front of the ones before it, so the last found comes first.
    pub fn iter(&self) -> impl Iterator<Item = &[Point]> + '_ {
        (0..self.ends.len()).rev().map(move |k| {
            let begin = if k == 0 { 0 } else { self.ends[k - 1] };
            &self.points[begin..self.ends[k]]
        })
    }
}

/// `icvFetchContour` with CHAIN_APPROX_NONE: follow the border through pixel `i0` (an outer border's
/// first pixel, or the foreground pixel left of a hole's), marking it, every point into `out`.
fn follow(img: &mut [u8], i0: usize, mut pt: Point, hole: bool, deltas: &[isize; 16], out: &mut Vec<Point>) {
    // Indices stay inside the image: every followed pixel is foreground, so not on the zero frame, and
    // its eight neighbours exist.
    let at = |i: usize, s: usize| (i as isize + deltas[s]) as usize;
    // The first neighbour, searched clockwise on the image (down the chain codes) from the side the
    // scan came from: left of an outer border's pixel, right of a hole's.
    let first = if hole { 0 } else { 4 };
    let mut s = first;
    let mut i1;
    loop {
        s = (s + 7) & 7;
        i1 = at(i0, s);
        if img[i1] != 0 || s == first {
            break;
        }
    }
    if s == first {
        // A lone pixel.
        img[i0] = MARK_RIGHT;
        out.push(pt);
        return;
    }
    let mut i3 = i0;
    loop {
        let s_end = s;
        // The next border pixel: counter-clockwise (up the chain codes) from the one we came from.
        let mut k = s;
        let mut i4;
        loop {
            k += 1;
            i4 = at(i3, k);
            if img[i4] != 0 || k >= 15 {
                break;
            }
        }
        s = k & 7;
        if s.wrapping_sub(1) < s_end {
            img[i3] = MARK_RIGHT;
        } else if img[i3] == 1 {
            img[i3] = MARK;
        }
        out.push(pt);
        pt.x += STEP[s].0;
        pt.y += STEP[s].1;
        if i4 == i0 && i3 == i1 {
            break;
        }
        i3 = i4;
        s = (s + 4) & 7;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{Mat, Vector};
    use opencv::imgproc;
    use opencv::prelude::*;

    /// Every contour OpenCV finds, point for point and in its order, on `px` (w x h, nonzero set).
    fn assert_same(px: &[u8], w: usize, h: usize, what: &str) {
        let img = Mat::new_rows_cols_with_data(h as i32, w as i32, px)
            .expect("image")
            .try_clone()
            .expect("image");
        let mut expected: Vector<Vector<Point>> = Vector::new();
        imgproc::find_contours(
            &img,
            &mut expected,
            imgproc::RETR_LIST,
            imgproc::CHAIN_APPROX_NONE,
            Point::new(0, 0),
        )
        .expect("OpenCV contours");
        let mut ours = Contours::new(w, h);
        for (y, row) in ours.rows_mut().enumerate() {
            for (x, v) in row.iter_mut().enumerate() {
                *v = u8::from(px[y * w + x] != 0);
            }
        }
        ours.trace(0, usize::MAX);
        let got: Vec<Vec<Point>> = ours.iter().map(|c| c.to_vec()).collect();
        let want: Vec<Vec<Point>> = expected.iter().map(|c| c.to_vec()).collect();
        assert_eq!(got.len(), want.len(), "{what}: contour count");
        for (k, (g, e)) in got.iter().zip(&want).enumerate() {
            assert_eq!(g, e, "{what}: contour {k}");
        }
        // The length filter keeps what OpenCV's lengths say, in the same order.
        ours.rows_mut().enumerate().for_each(|(y, row)| {
            row.iter_mut()
                .enumerate()
                .for_each(|(x, v)| *v = u8::from(px[y * w + x] != 0))
        });
        ours.trace(8, 40);
        let kept: Vec<Vec<Point>> = ours.iter().map(|c| c.to_vec()).collect();
        let want: Vec<Vec<Point>> = want.into_iter().filter(|c| (8..=40).contains(&c.len())).collect();
        assert_eq!(kept, want, "{what}: filtered");
    }

    fn lcg(state: &mut u64) -> u64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        *state >> 33
    }

    #[test]
    fn random_pixels_trace_as_opencv_does() {
        let mut state = 99u64;
        for (w, h, density) in [(37, 23, 50), (64, 48, 30), (50, 41, 70), (3, 3, 50), (1, 7, 50)] {
            for round in 0..5 {
                let px: Vec<u8> = (0..w * h)
                    .map(|_| u8::from(lcg(&mut state) % 100 < density) * 255)
                    .collect();
                assert_same(&px, w, h, &format!("{w}x{h} at {density} %, round {round}"));
            }
        }
    }

    #[test]
    fn shapes_trace_as_opencv_does() {
        // Filled and hollow rectangles, one touching the image's edge, a diagonal line, lone pixels,
        // nested rings: outer borders, holes, one-pixel-wide parts and the frame.
        let (w, h) = (80usize, 60usize);
        let mut px = vec![0u8; w * h];
        let mut set = |x: usize, y: usize| px[y * w + x] = 255;
        for y in 5..20 {
            for x in 5..30 {
                set(x, y);
            }
        }
        for y in 0..25 {
            for x in 40..80 {
                if !(3..22).contains(&y) || !(43..77).contains(&x) || (10..12).contains(&y) {
                    set(x, y);
                }
            }
        }
        for k in 0..25 {
            set(10 + k, 30 + k);
        }
        set(70, 50);
        set(72, 52);
        for y in 30..58 {
            for x in 45..75 {
                let r = (x as i32 - 60).abs().max((y as i32 - 44).abs());
                if r % 4 < 2 {
                    set(x, y);
                }
            }
        }
        assert_same(&px, w, h, "shapes");
    }

    #[test]
    fn thresholded_noise_traces_as_opencv_does() {
        // A noisy grey gradient with dark squares, thresholded as the detector does.
        let (w, h) = (120usize, 90usize);
        let mut state = 5u64;
        let gray: Vec<u8> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let square = (x / 15 + y / 15) % 3 == 0;
                let base = if square { 40 } else { 150 + (x as u64 / 3) };
                (base + lcg(&mut state) % 40).min(255) as u8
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
            assert_same(bin.data_bytes().expect("bytes"), w, h, &format!("window {win}"));
        }
    }
}
