//! Printable sheets of the cube faces: one A4 page per cube with its six faces at true size, each
//! labelled with its side and which cube axis its top edge points to, as a PNG (with its print
//! resolution in a pHYs chunk, so 100 % scale prints true size) and as a vector PDF (the marker cells as
//! filled rectangles, exact at any printer resolution). Also the ChArUco calibration board.

use crate::calibrate::CharucoSpec;
use crate::cube::{CubeSpec, Side};
use crate::error::{CameraError, CvContext, Result};
use crate::render::face_texture;
use opencv::aruco;
use opencv::core::{self, Mat, Point, Rect, Scalar, Vector};
use opencv::imgproc;
use opencv::prelude::*;
use std::path::{Path, PathBuf};

/// A4, metres.
pub const A4: (f64, f64) = (0.210, 0.297);
const MARGIN_M: f64 = 0.015;
/// Gap between faces on the sheet (room for the label and cutting), metres.
const GAP_M: f64 = 0.012;
const INCH_M: f64 = 0.0254;

/// Which cube axis a face's top edge (its +y) points to, for the label.
fn up_axis(side: Side) -> &'static str {
    let y = side.rotation().column(1).into_owned();
    let names = [
        ("+x", 0, 1.0),
        ("-x", 0, -1.0),
        ("+y", 1, 1.0),
        ("-y", 1, -1.0),
        ("+z", 2, 1.0),
        ("-z", 2, -1.0),
    ];
    names
        .iter()
        .find(|(_, i, s)| (y[*i] - s).abs() < 1e-9)
        .map(|n| n.0)
        .unwrap_or("?")
}

/// Where each face goes on the page: top-left corner, metres from the page's top-left.
fn layout(cube: &CubeSpec) -> Result<Vec<(Side, [f64; 2])>> {
    let (cols, rows) = (2usize, 3usize);
    let need_w = 2.0 * MARGIN_M + cols as f64 * cube.edge + (cols - 1) as f64 * GAP_M;
    let need_h = 2.0 * MARGIN_M + rows as f64 * (cube.edge + GAP_M) + GAP_M;
    if need_w > A4.0 || need_h > A4.1 {
        return Err(CameraError::Invalid {
            what: format!("cube {} ({})", cube.id, cube.name),
            reason: format!(
                "six {:.0} mm faces do not fit an A4 sheet ({:.0} x {:.0} mm needed)",
                cube.edge * 1000.0,
                need_w * 1000.0,
                need_h * 1000.0
            ),
        });
    }
    // Centre the 2x3 grid on the page; each face has its label in the gap above it.
    let x0 = (A4.0 - (cols as f64 * cube.edge + (cols - 1) as f64 * GAP_M)) / 2.0;
    let y0 = MARGIN_M + 2.0 * GAP_M;
    Ok(cube
        .faces
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let (c, r) = (i % cols, i / cols);
            (
                f.side,
                [
                    x0 + c as f64 * (cube.edge + GAP_M),
                    y0 + r as f64 * (cube.edge + GAP_M),
                ],
            )
        })
        .collect())
}

fn label(cube: &CubeSpec, side: Side) -> String {
    format!(
        "cube {} {}  face {}  (top edge toward cube {})",
        cube.id,
        cube.name,
        side.name(),
        up_axis(side)
    )
}

fn title(cube: &CubeSpec) -> String {
    format!(
        "softgrasp cube {} \"{}\": edge {} mm, {} markers {} mm, {}. Print at 100 %; check the scale bar.",
        cube.id,
        cube.name,
        fmt_mm(cube.edge),
        cube.dictionary.name,
        cube.faces
            .first()
            .and_then(|f| f.markers.first())
            .map(|m| fmt_mm(m.size))
            .unwrap_or_default(),
        "faces cut along the grey lines"
    )
}

fn fmt_mm(m: f64) -> String {
    let mm = m * 1000.0;
    if (mm - mm.round()).abs() < 1e-6 {
        format!("{}", mm.round())
    } else {
        format!("{mm:.1}")
    }
}

/// The cube's sheet as a grey image at `dpi`.
pub fn cube_sheet_image(cube: &CubeSpec, dpi: f64) -> Result<Mat> {
    if !(dpi.is_finite() && (72.0..=1200.0).contains(&dpi)) {
        return Err(CameraError::Invalid {
            what: "sheet resolution".into(),
            reason: format!("{dpi} dpi: use 72 to 1200"),
        });
    }
    let px = |m: f64| (m / INCH_M * dpi).round() as i32;
    let (w, h) = (px(A4.0), px(A4.1));
    let mut page = Mat::new_rows_cols_with_default(h, w, core::CV_8UC1, Scalar::all(255.0)).cv("sheet")?;
    let font = imgproc::FONT_HERSHEY_SIMPLEX;
    let text_scale = dpi / 300.0 * 0.9;
    let thick = ((dpi / 150.0).round() as i32).max(1);
    imgproc::put_text(
        &mut page,
        &title(cube),
        Point::new(px(MARGIN_M), px(MARGIN_M)),
        font,
        text_scale * 0.8,
        Scalar::all(0.0),
        thick,
        imgproc::LINE_AA,
        false,
    )
    .cv("sheet title")?;
    // A 50 mm scale bar to check the print.
    let bar_y = px(A4.1 - MARGIN_M);
    imgproc::rectangle(
        &mut page,
        Rect::new(px(MARGIN_M), bar_y - px(0.002), px(0.05), px(0.002)),
        Scalar::all(0.0),
        -1,
        imgproc::LINE_8,
        0,
    )
    .cv("scale bar")?;
    imgproc::put_text(
        &mut page,
        "50 mm",
        Point::new(px(MARGIN_M + 0.053), bar_y),
        font,
        text_scale,
        Scalar::all(0.0),
        thick,
        imgproc::LINE_AA,
        false,
    )
    .cv("scale bar")?;
    for (side, [x, y]) in layout(cube)? {
        let edge_px = px(cube.edge);
        let tex = face_texture(cube, side, edge_px, 255.0, 0.0)?;
        let mut grey = Mat::default();
        imgproc::cvt_color_def(&tex, &mut grey, imgproc::COLOR_BGR2GRAY).cv("face to grey")?;
        let rect = Rect::new(px(x), px(y), edge_px, edge_px);
        let mut roi = Mat::roi_mut(&mut page, rect).cv("face on the sheet")?;
        grey.copy_to(&mut roi).cv("face on the sheet")?;
        // Cut line just outside the face, light so a slightly off cut does not leave a dark edge.
        imgproc::rectangle(
            &mut page,
            Rect::new(rect.x - 1, rect.y - 1, edge_px + 2, edge_px + 2),
            Scalar::all(170.0),
            1,
            imgproc::LINE_8,
            0,
        )
        .cv("cut line")?;
        imgproc::put_text(
            &mut page,
            &label(cube, side),
            Point::new(rect.x, rect.y - px(0.003)),
            font,
            text_scale * 0.75,
            Scalar::all(0.0),
            thick,
            imgproc::LINE_AA,
            false,
        )
        .cv("face label")?;
    }
    Ok(page)
}

/// CRC-32 (IEEE), as PNG chunks need.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xffff_ffffu32;
    for &b in bytes {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xedb8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// Encode `img` as PNG with a pHYs chunk saying `dpi`.
pub fn png_with_dpi(img: &Mat, dpi: f64) -> Result<Vec<u8>> {
    let mut buf: Vector<u8> = Vector::new();
    opencv::imgcodecs::imencode(".png", img, &mut buf, &Vector::new()).cv("encoding PNG")?;
    let png = buf.to_vec();
    // Signature (8) + IHDR chunk (4 length + 4 type + 13 data + 4 CRC): pHYs must come before IDAT.
    const IHDR_END: usize = 33;
    if png.len() < IHDR_END || &png[12..16] != b"IHDR" {
        return Err(CameraError::Invalid {
            what: "PNG encoder".into(),
            reason: "output does not start with an IHDR chunk".into(),
        });
    }
    let ppm = (dpi / INCH_M).round() as u32;
    let mut chunk = Vec::with_capacity(21);
    chunk.extend_from_slice(&9u32.to_be_bytes());
    let mut body = b"pHYs".to_vec();
    body.extend_from_slice(&ppm.to_be_bytes());
    body.extend_from_slice(&ppm.to_be_bytes());
    body.push(1); // unit: metre
    chunk.extend_from_slice(&body);
    chunk.extend_from_slice(&crc32(&body).to_be_bytes());
    let mut out = png[..IHDR_END].to_vec();
    out.extend_from_slice(&chunk);
    out.extend_from_slice(&png[IHDR_END..]);
    Ok(out)
}

/// Write `bytes` to `path` through a temporary name, so a failed write never leaves a whole-looking file.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    let io = |source| CameraError::Io {
        path: path.display().to_string(),
        source,
    };
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

/// The marker's cells, row 0 at the top: true = black.
fn marker_cells(cube: &CubeSpec, id: u32) -> Result<Vec<Vec<bool>>> {
    let dict = cube.dictionary.load()?;
    let cells = dict.marker_size() + 2;
    let mut img = Mat::default();
    aruco::draw_marker(&dict, id as i32, cells, &mut img, 1).cv("drawing a marker")?;
    let mut rows = Vec::new();
    for r in 0..cells {
        let mut row = Vec::new();
        for c in 0..cells {
            row.push(*img.at_2d::<u8>(r, c).cv("marker cell")? < 128);
        }
        rows.push(row);
    }
    Ok(rows)
}

/// Escape a string for a PDF literal.
fn pdf_text(s: &str) -> String {
    s.chars()
        .filter(|c| c.is_ascii() && !c.is_ascii_control())
        .flat_map(|c| match c {
            '(' | ')' | '\\' => vec!['\\', c],
            _ => vec![c],
        })
        .collect()
}

/// A PDF of one page per cube, the markers as vector rectangles (PDF points: 1/72 inch, y up).
pub fn cubes_pdf(cubes: &[CubeSpec]) -> Result<Vec<u8>> {
    let pt = |m: f64| m / INCH_M * 72.0;
    let page_h = pt(A4.1);
    let mut pages = Vec::new();
    for cube in cubes {
        let mut s = String::new();
        let text = |s: &mut String, x: f64, y_top: f64, size: f64, t: &str| {
            s.push_str(&format!(
                "BT /F1 {size:.1} Tf {:.3} {:.3} Td ({}) Tj ET\n",
                pt(x),
                page_h - pt(y_top),
                pdf_text(t)
            ));
        };
        text(&mut s, MARGIN_M, MARGIN_M, 8.0, &title(cube));
        // Scale bar, 50 mm.
        s.push_str(&format!(
            "0 g {:.3} {:.3} {:.3} {:.3} re f\n",
            pt(MARGIN_M),
            page_h - pt(A4.1 - MARGIN_M),
            pt(0.05),
            pt(0.002)
        ));
        text(&mut s, MARGIN_M + 0.053, A4.1 - MARGIN_M, 8.0, "50 mm");
        for (side, [x, y]) in layout(cube)? {
            let face = cube
                .faces
                .iter()
                .find(|f| f.side == side)
                .ok_or_else(|| CameraError::Invalid {
                    what: format!("cube {}", cube.id),
                    reason: format!("face {} missing", side.name()),
                })?;
            // Cut line.
            s.push_str(&format!(
                "0.67 G 0.3 w {:.3} {:.3} {:.3} {:.3} re S\n",
                pt(x),
                page_h - pt(y + cube.edge),
                pt(cube.edge),
                pt(cube.edge)
            ));
            text(&mut s, x, y - 0.003, 7.0, &label(cube, side));
            let half = cube.edge / 2.0;
            s.push_str("0 g\n");
            for m in &face.markers {
                let cells = marker_cells(cube, m.id)?;
                let n = cells.len() as f64;
                let cell = m.size / n;
                // Marker top-left in page metres (face +y is up on the page).
                let left = x + half + m.center[0] - m.size / 2.0;
                let top = y + half - (m.center[1] + m.size / 2.0);
                for (r, row) in cells.iter().enumerate() {
                    for (c, black) in row.iter().enumerate() {
                        if *black {
                            s.push_str(&format!(
                                "{:.4} {:.4} {:.4} {:.4} re\n",
                                pt(left + c as f64 * cell),
                                page_h - pt(top + (r + 1) as f64 * cell),
                                pt(cell),
                                pt(cell)
                            ));
                        }
                    }
                }
                s.push_str("f\n");
            }
        }
        pages.push(s);
    }
    // Objects: 1 catalog, 2 pages, 3 font, then per page a page object and its content stream.
    let mut objects: Vec<String> = vec![
        "<< /Type /Catalog /Pages 2 0 R >>".into(),
        String::new(),
        "<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica >>".into(),
    ];
    let mut kids = Vec::new();
    for content in &pages {
        let page_id = objects.len() + 1;
        kids.push(format!("{page_id} 0 R"));
        objects.push(format!(
            "<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {:.3} {:.3}] /Resources << /Font << /F1 3 0 R >> >> \
             /Contents {} 0 R >>",
            pt(A4.0),
            page_h,
            page_id + 1
        ));
        objects.push(format!(
            "<< /Length {} >>\nstream\n{content}endstream",
            content.len()
        ));
    }
    objects[1] = format!(
        "<< /Type /Pages /Kids [{}] /Count {} >>",
        kids.join(" "),
        pages.len()
    );
    let mut out = b"%PDF-1.4\n".to_vec();
    let mut offsets = Vec::new();
    for (i, o) in objects.iter().enumerate() {
        offsets.push(out.len());
        out.extend_from_slice(format!("{} 0 obj\n{o}\nendobj\n", i + 1).as_bytes());
    }
    let xref = out.len();
    out.extend_from_slice(format!("xref\n0 {}\n0000000000 65535 f \n", objects.len() + 1).as_bytes());
    for off in offsets {
        out.extend_from_slice(format!("{off:010} 00000 n \n").as_bytes());
    }
    out.extend_from_slice(
        format!(
            "trailer\n<< /Size {} /Root 1 0 R >>\nstartxref\n{xref}\n%%EOF\n",
            objects.len() + 1
        )
        .as_bytes(),
    );
    Ok(out)
}

/// Write `DIR/cube-ID-NAME.png` for each cube and `DIR/cubes.pdf` with all of them; returns the paths.
pub fn write_cube_sheets(cubes: &[CubeSpec], dir: &Path, dpi: f64) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|source| CameraError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    let mut written = Vec::new();
    for cube in cubes {
        let img = cube_sheet_image(cube, dpi)?;
        let safe: String = cube
            .name
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        let path = dir.join(format!("cube-{}-{safe}.png", cube.id));
        write_atomic(&path, &png_with_dpi(&img, dpi)?)?;
        written.push(path);
    }
    let pdf = dir.join("cubes.pdf");
    write_atomic(&pdf, &cubes_pdf(cubes)?)?;
    written.push(pdf);
    Ok(written)
}

/// The ChArUco board as a PNG at `dpi` (true size at 100 % scale) with a white margin. Returns the
/// square length as printed, metres (a square is a whole number of pixels, so it may differ from the
/// spec's by a fraction of a pixel; measure the print anyway).
pub fn write_board_png(spec: &CharucoSpec, path: &Path, dpi: f64) -> Result<f64> {
    let px_per_square = (spec.square_length / INCH_M * dpi).round() as u32;
    if px_per_square < 20 {
        return Err(CameraError::Invalid {
            what: "board resolution".into(),
            reason: format!("{dpi} dpi gives {px_per_square} px a square; use more"),
        });
    }
    let board = spec.draw(px_per_square)?;
    let margin = (0.01 / INCH_M * dpi).round() as i32;
    let mut page = Mat::default();
    core::copy_make_border(
        &board,
        &mut page,
        margin,
        margin,
        margin,
        margin,
        core::BORDER_CONSTANT,
        Scalar::all(255.0),
    )
    .cv("board margin")?;
    write_atomic(path, &png_with_dpi(&page, dpi)?)?;
    Ok(px_per_square as f64 / dpi * INCH_M)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_matches_the_png_reference_value() {
        // The CRC of "IEND" in every PNG file.
        assert_eq!(crc32(b"IEND"), 0xae42_6082);
    }

    #[test]
    fn labels_name_the_face_up_direction() {
        assert_eq!(up_axis(Side::PosX), "+z");
        assert_eq!(up_axis(Side::NegZ), "-y");
        assert_eq!(up_axis(Side::PosZ), "+y");
    }
}
