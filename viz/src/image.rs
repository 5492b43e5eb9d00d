//! Camera frames for Foxglove: the recorded foxglove.RawImage JSON (base64 RGB) as a JPEG
//! foxglove.CompressedImage, the detections drawn on it as foxglove.ImageAnnotations, and the
//! intrinsics as foxglove.CameraCalibration.

use crate::VizError;
use foxglove::messages::{
    points_annotation, CameraCalibration, Color, CompressedImage, ImageAnnotations, Point2, PointsAnnotation,
    TextAnnotation, Timestamp,
};
use serde_json::Value;

/// A pinhole camera's intrinsics, as OpenCV calibrates them (`camera_matrix` row-major, pixels).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraIntrinsics {
    pub camera_matrix: [[f64; 3]; 3],
    /// OpenCV's distortion coefficients (k1, k2, p1, p2[, k3 ...]): Foxglove's `plumb_bob` for up to 5,
    /// `rational_polynomial` for 8.
    pub distortion: Vec<f64>,
    pub width: u32,
    pub height: u32,
}

/// Decode standard base64 (RFC 4648, padded), as the recorder writes image bytes.
pub fn base64_decode(s: &str) -> Result<Vec<u8>, VizError> {
    fn val(c: u8) -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return None,
        } as u32)
    }
    let b = s.as_bytes();
    if !b.len().is_multiple_of(4) {
        return Err(VizError::BadMessage {
            stream: "camera".into(),
            reason: format!("base64 image data of {} characters, not a multiple of 4", b.len()),
        });
    }
    let mut out = Vec::with_capacity(b.len() / 4 * 3);
    for (i, q) in b.chunks(4).enumerate() {
        let pad = q.iter().rev().take_while(|&&c| c == b'=').count();
        let last = i + 1 == b.len() / 4;
        if pad > 2 || (pad > 0 && !last) {
            return Err(VizError::BadMessage {
                stream: "camera".into(),
                reason: format!("misplaced base64 padding in quad {i}"),
            });
        }
        let mut n = 0u32;
        for &c in &q[..4 - pad] {
            let v = val(c).ok_or_else(|| VizError::BadMessage {
                stream: "camera".into(),
                reason: format!("byte {c:#04x} in quad {i} is not base64"),
            })?;
            n = (n << 6) | v;
        }
        n <<= 6 * pad as u32;
        let bytes = [(n >> 16) as u8, (n >> 8) as u8, n as u8];
        out.extend_from_slice(&bytes[..3 - pad]);
    }
    Ok(out)
}

/// A Foxglove stamp from clock seconds (negative and non-finite clamp to 0).
pub fn stamp(seconds: f64) -> Timestamp {
    let ns = softgrasp_engine::session::to_ns(seconds);
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    // nsec < 1e9 by construction, so no carry can overflow.
    Timestamp::new_checked(sec, (ns % 1_000_000_000) as u32).unwrap_or(Timestamp::MAX)
}

fn stamp_of(v: &Value) -> Option<Timestamp> {
    let sec = u32::try_from(v.get("sec")?.as_u64()?).ok()?;
    let nsec = u32::try_from(v.get("nsec")?.as_u64()?).ok()?;
    Timestamp::new_checked(sec, nsec)
}

/// A recorded foxglove.RawImage (JSON, rgb8) as a JPEG foxglove.CompressedImage, with its width and
/// height.
pub fn jpeg_from_raw(message: &Value, quality: u8) -> Result<(CompressedImage, u32, u32), VizError> {
    let bad = |reason: String| VizError::BadMessage {
        stream: "camera".into(),
        reason,
    };
    let get_u = |k: &str| {
        message
            .get(k)
            .and_then(|v| v.as_u64())
            .ok_or_else(|| bad(format!("no `{k}`")))
    };
    let (w, h) = (get_u("width")?, get_u("height")?);
    let encoding = message.get("encoding").and_then(|e| e.as_str()).unwrap_or("");
    if encoding != "rgb8" {
        return Err(bad(format!("encoding {encoding:?}, expected rgb8")));
    }
    let (Ok(w16), Ok(h16)) = (u16::try_from(w), u16::try_from(h)) else {
        return Err(bad(format!("{w}x{h} is larger than JPEG allows")));
    };
    let data = message
        .get("data")
        .and_then(|d| d.as_str())
        .ok_or_else(|| bad("no `data`".into()))?;
    let rgb = base64_decode(data)?;
    if rgb.len() as u64 != w * h * 3 {
        return Err(bad(format!(
            "{} bytes for a {w}x{h} rgb8 image ({} expected)",
            rgb.len(),
            w * h * 3
        )));
    }
    let mut jpeg = Vec::with_capacity(rgb.len() / 10);
    jpeg_encoder::Encoder::new(&mut jpeg, quality)
        .encode(&rgb, w16, h16, jpeg_encoder::ColorType::Rgb)
        .map_err(|e| bad(format!("JPEG encoding failed: {e}")))?;
    let image = CompressedImage {
        timestamp: message.get("timestamp").and_then(stamp_of),
        frame_id: crate::frames::CAMERA.to_string(),
        data: jpeg.into(),
        format: "jpeg".to_string(),
    };
    Ok((image, w as u32, h as u32))
}

const HAND_COLOUR: Color = Color {
    r: 0.2,
    g: 0.6,
    b: 1.0,
    a: 1.0,
};
const TARGET_COLOUR: Color = Color {
    r: 1.0,
    g: 0.55,
    b: 0.1,
    a: 1.0,
};

/// The colour a cube is drawn in: the hand cube blue, targets orange.
pub fn cube_colour(id: u32) -> Color {
    if id == softgrasp_hal::devices::HAND_CUBE_ID {
        HAND_COLOUR
    } else {
        TARGET_COLOUR
    }
}

/// The detected cubes' image boxes (`image_box`: x_min, y_min, x_max, y_max) as outlines with their
/// ids, at `timestamp` (the image's, so Foxglove pairs them with it).
pub fn annotations(detections: &Value, timestamp: Option<Timestamp>) -> ImageAnnotations {
    let mut a = ImageAnnotations {
        timestamp,
        ..Default::default()
    };
    let cubes = detections.get("cubes").and_then(|c| c.as_array());
    for c in cubes.into_iter().flatten() {
        let Some(id) = c
            .get("id")
            .and_then(|i| i.as_u64())
            .and_then(|i| u32::try_from(i).ok())
        else {
            continue;
        };
        let Some(b) = crate::convert::numbers::<4>(c.get("image_box")) else {
            continue;
        };
        let colour = cube_colour(id);
        let corners = [(b[0], b[1]), (b[2], b[1]), (b[2], b[3]), (b[0], b[3])];
        a.points.push(PointsAnnotation {
            timestamp,
            r#type: points_annotation::Type::LineLoop as i32,
            points: corners.iter().map(|&(x, y)| Point2 { x, y }).collect(),
            outline_color: Some(colour),
            thickness: 2.0,
            ..Default::default()
        });
        let name = if id == softgrasp_hal::devices::HAND_CUBE_ID {
            format!("hand cube {id}")
        } else {
            format!("cube {id}")
        };
        a.texts.push(TextAnnotation {
            timestamp,
            position: Some(Point2 {
                x: b[0],
                y: (b[1] - 4.0).max(12.0),
            }),
            text: name,
            font_size: 14.0,
            text_color: Some(colour),
            background_color: Some(Color {
                r: 0.0,
                g: 0.0,
                b: 0.0,
                a: 0.6,
            }),
            ..Default::default()
        });
    }
    a
}

/// The intrinsics as foxglove.CameraCalibration (no rectification: R identity, P = [K | 0]).
pub fn calibration(i: &CameraIntrinsics, timestamp: Option<Timestamp>) -> CameraCalibration {
    let k = i.camera_matrix;
    let model = if i.distortion.len() > 5 {
        "rational_polynomial"
    } else {
        "plumb_bob"
    };
    CameraCalibration {
        timestamp,
        frame_id: crate::frames::CAMERA.to_string(),
        width: i.width,
        height: i.height,
        distortion_model: model.to_string(),
        d: i.distortion.clone(),
        k: k.iter().flatten().copied().collect(),
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            k[0][0], k[0][1], k[0][2], 0.0, k[1][0], k[1][1], k[1][2], 0.0, k[2][0], k[2][1], k[2][2], 0.0,
        ],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_decodes_what_the_recorder_encodes() {
        for len in 0..40usize {
            let bytes: Vec<u8> = (0..len).map(|i| (i * 37 + 11) as u8).collect();
            let s = softgrasp_engine::session::tap::base64(&bytes);
            assert_eq!(base64_decode(&s).unwrap(), bytes, "{len} bytes");
        }
        assert!(base64_decode("Zm9").is_err());
        assert!(base64_decode("Zm=v").is_err());
        assert!(base64_decode("Zm9*").is_err());
    }

    #[test]
    fn a_raw_frame_becomes_a_jpeg_of_its_size() {
        let (w, h) = (64u32, 48u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i % 251) as u8).collect();
        let frame = softgrasp_hal::devices::Frame {
            width: w,
            height: h,
            rgb: std::sync::Arc::new(rgb),
        };
        let raw = softgrasp_engine::session::tap::raw_image_json(1.25, &frame);
        let (img, iw, ih) = jpeg_from_raw(&raw, 80).unwrap();
        assert_eq!((iw, ih), (w, h));
        assert_eq!(&img.data[..2], &[0xFF, 0xD8], "JPEG SOI marker");
        assert_eq!(img.format, "jpeg");
        let mut short = raw.clone();
        short["width"] = 65.into();
        let e = jpeg_from_raw(&short, 80).unwrap_err().to_string();
        assert!(e.contains("65x48"), "{e}");
    }
}
