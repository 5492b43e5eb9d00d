//! What a webcam's sensor and encoder do to the image its lens forms: uneven light (vignetting and a
//! light falling off across the workspace), an exposure that hunts from frame to frame, defocus, sensor
//! noise and MJPG's JPEG compression. Applied to the ideal (already lens-distorted) render of
//! [`crate::render::Renderer`] and to the ChArUco board views of [`crate::calibrate`], so that a
//! calibration sees the same camera as the detector.

use crate::error::{CvContext, Result};
use crate::render::RenderOptions;
use opencv::core::{self, Mat, Scalar, Size, Vector};
use opencv::imgcodecs;
use opencv::imgproc;
use opencv::prelude::*;

/// The brightness gain of each pixel (`channels` channels, CV_32F), or None when the light is even:
/// `(1 - vignetting r²)` with r = 1 at the image corners, times a ramp from 1 at the left edge to
/// `1 - light_gradient` at the right.
pub fn light_map(width: i32, height: i32, channels: i32, options: &RenderOptions) -> Result<Option<Mat>> {
    if options.vignetting <= 0.0 && options.light_gradient <= 0.0 {
        return Ok(None);
    }
    let (cx, cy) = (0.5 * (width - 1) as f64, 0.5 * (height - 1) as f64);
    let r2_corner = (cx * cx + cy * cy).max(1.0);
    let mut gain =
        Mat::new_rows_cols_with_default(height, width, core::CV_32FC1, Scalar::all(1.0)).cv("light map")?;
    for y in 0..height {
        for x in 0..width {
            let r2 = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)) / r2_corner;
            let ramp = 1.0 - options.light_gradient * x as f64 / (width - 1).max(1) as f64;
            *gain.at_2d_mut::<f32>(y, x).cv("light map")? = ((1.0 - options.vignetting * r2) * ramp) as f32;
        }
    }
    if channels == 1 {
        return Ok(Some(gain));
    }
    let planes: Vector<Mat> = (0..channels).map(|_| gain.clone()).collect();
    let mut merged = Mat::default();
    core::merge(&planes, &mut merged).cv("light map channels")?;
    Ok(Some(merged))
}

/// `image` (8-bit, 1 or 3 channels) as the webcam delivers it: light and exposure, defocus, noise, then
/// JPEG. `light` is [`light_map`] for this image's size and channels; `seed` fixes the noise and the
/// exposure of this frame.
pub fn degrade(image: &Mat, options: &RenderOptions, light: Option<&Mat>, seed: u64) -> Result<Mat> {
    // OpenCV's RNG is a multiply-with-carry generator: seeds 1, 2, 3 ... (one per frame) give nearly the
    // same first draws, so the exposure's one draw comes from a SplitMix64-spread seed. The noise keeps
    // the frame's own seed (its image after the first draws is unrelated from frame to frame, and the
    // rendered test scenes stay the ones earlier rounds measured).
    let exposure = if options.exposure_jitter > 0.0 {
        let mut draw = core::RNG::new(splitmix64(seed).max(1)).cv("exposure generator")?;
        (1.0 + draw.gaussian(options.exposure_jitter).cv("exposure")?).max(0.1)
    } else {
        1.0
    };
    let mut rng = core::RNG::new(seed.max(1)).cv("noise generator")?;
    let mut img = Mat::default();
    image
        .convert_to(&mut img, core::CV_32F, exposure, 0.0)
        .cv("exposure")?;
    if let Some(gain) = light {
        let mut lit = Mat::default();
        core::multiply(&img, gain, &mut lit, 1.0, -1).cv("uneven light")?;
        img = lit;
    }
    if options.blur_sigma_px > 0.0 {
        let mut blurred = Mat::default();
        let s = options.blur_sigma_px;
        imgproc::gaussian_blur(&img, &mut blurred, Size::new(0, 0), s, s, core::BORDER_REPLICATE)
            .cv("blur")?;
        img = blurred;
    }
    if options.noise_sigma > 0.0 {
        let mut noise = Mat::new_rows_cols_with_default(img.rows(), img.cols(), img.typ(), Scalar::all(0.0))
            .cv("noise buffer")?;
        rng.fill(
            &mut noise,
            core::RNG_NORMAL,
            &Scalar::all(0.0),
            &Scalar::all(options.noise_sigma),
            false,
        )
        .cv("noise")?;
        let mut noisy = Mat::default();
        core::add(&img, &noise, &mut noisy, &core::no_array(), -1).cv("adding noise")?;
        img = noisy;
    }
    let mut out = Mat::default();
    img.convert_to(&mut out, core::CV_8U, 1.0, 0.0)
        .cv("8-bit image")?;
    match options.jpeg_quality {
        Some(q) => jpeg_round_trip(&out, q),
        None => Ok(out),
    }
}

/// SplitMix64's output function: consecutive seeds to unrelated 64-bit states.
fn splitmix64(seed: u64) -> u64 {
    let mut z = seed.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// `image` encoded as JPEG at `quality` (1-100) and decoded again: the blocking and ringing an MJPG
/// webcam's frames carry.
pub fn jpeg_round_trip(image: &Mat, quality: u8) -> Result<Mat> {
    let params = Vector::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, i32::from(quality.clamp(1, 100))]);
    let mut buf: Vector<u8> = Vector::new();
    imgcodecs::imencode(".jpg", image, &mut buf, &params).cv("JPEG encoding")?;
    let flags = if image.channels() == 1 {
        imgcodecs::IMREAD_GRAYSCALE
    } else {
        imgcodecs::IMREAD_COLOR
    };
    imgcodecs::imdecode(&buf, flags).cv("JPEG decoding")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grey(w: i32, h: i32, v: f64) -> Mat {
        Mat::new_rows_cols_with_default(h, w, core::CV_8UC3, Scalar::all(v)).expect("image")
    }

    fn at(m: &Mat, x: i32, y: i32) -> f64 {
        f64::from(m.at_2d::<core::Vec3b>(y, x).expect("pixel")[0])
    }

    fn faults() -> RenderOptions {
        RenderOptions {
            vignetting: 0.3,
            light_gradient: 0.25,
            exposure_jitter: 0.0,
            jpeg_quality: None,
            blur_sigma_px: 0.0,
            noise_sigma: 0.0,
            ..RenderOptions::default()
        }
    }

    #[test]
    fn the_light_falls_off_toward_the_corners_and_to_the_right() {
        let img = grey(64, 48, 200.0);
        let o = faults();
        let light = light_map(64, 48, 3, &o).expect("map");
        let out = degrade(&img, &o, light.as_ref(), 1).expect("degrade");
        let centre = at(&out, 32, 24);
        // r² = 0 at the centre, the ramp there is 1 - 0.25 * 32/63.
        assert!(
            (centre - 200.0 * (1.0 - 0.25 * 32.0 / 63.0)).abs() <= 1.0,
            "{centre}"
        );
        // Left corner: r² = 1 (0.7 of the light), ramp 1; right corner: 0.7 * 0.75.
        assert!((at(&out, 0, 0) - 140.0).abs() <= 1.0, "{}", at(&out, 0, 0));
        assert!((at(&out, 63, 47) - 105.0).abs() <= 1.0, "{}", at(&out, 63, 47));
        assert!(light_map(64, 48, 3, &RenderOptions::default())
            .expect("map")
            .is_none());
    }

    #[test]
    fn the_exposure_varies_from_frame_to_frame_and_each_seed_gives_the_same_frame() {
        let img = grey(32, 32, 120.0);
        let o = RenderOptions {
            exposure_jitter: 0.05,
            ..faults()
        };
        let levels: Vec<f64> = (1..40)
            .map(|s| at(&degrade(&img, &o, None, s).expect("degrade"), 5, 5))
            .collect();
        let mean = levels.iter().sum::<f64>() / levels.len() as f64;
        let sd = (levels.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / levels.len() as f64).sqrt();
        assert!((mean - 120.0).abs() < 4.0, "mean {mean}");
        assert!((3.0..9.0).contains(&sd), "sd {sd} grey levels, expected about 6");
        let again = at(&degrade(&img, &o, None, 7).expect("degrade"), 5, 5);
        assert_eq!(again, levels[6]);
    }

    #[test]
    fn jpeg_leaves_blocking_on_a_sharp_edge_and_keeps_flat_areas() {
        let mut img = grey(64, 64, 40.0);
        imgproc::rectangle(
            &mut img,
            core::Rect::new(21, 0, 43, 64),
            Scalar::all(220.0),
            -1,
            imgproc::LINE_8,
            0,
        )
        .expect("rectangle");
        let out = jpeg_round_trip(&img, 60).expect("jpeg");
        let mut diff = Mat::default();
        core::absdiff(&img, &out, &mut diff).expect("diff");
        let mut max = 0.0;
        let flat = diff.reshape(1, 0).expect("one channel");
        core::min_max_loc(&flat, None, Some(&mut max), None, None, &core::no_array()).expect("max");
        assert!(max >= 4.0, "JPEG at 60 changed nothing near the edge: {max}");
        assert!(
            (at(&out, 2, 30) - 40.0).abs() <= 3.0,
            "flat dark area {}",
            at(&out, 2, 30)
        );
        assert!(
            (at(&out, 50, 30) - 220.0).abs() <= 3.0,
            "flat light area {}",
            at(&out, 50, 30)
        );
    }
}
