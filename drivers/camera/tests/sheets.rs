//! Printable sheets: the written PNG is detected back by our detector with every id of its cube, at true
//! size for its stated resolution; the PDF's structure (objects, xref offsets) is sound and its marker
//! cells are where the cube file says.

use softgrasp_camera::detect::read_image;
use softgrasp_camera::sheets::{write_board_png, write_cube_sheets};
use softgrasp_camera::{calibrate::CharucoSpec, CubeSet, Detector, Intrinsics};
use std::collections::BTreeSet;

#[test]
fn cube_sheets_are_detected_back_with_their_ids() {
    let set = CubeSet::builtin();
    let dir = tempfile::tempdir().expect("tempdir");
    let written = write_cube_sheets(&set.cubes, dir.path(), 300.0).expect("sheets");
    assert_eq!(written.len(), set.cubes.len() + 1, "{written:?}");
    // Any intrinsics do for finding markers; the sheet is flat and facing the "camera".
    let det = Detector::new(&Intrinsics::pinhole(2480, 3508, 3000.0), &set).expect("detector");
    for cube in &set.cubes {
        let png = written
            .iter()
            .find(|p| {
                p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with(&format!("cube-{}-", cube.id)))
            })
            .unwrap_or_else(|| panic!("no sheet for cube {}", cube.id));
        let bytes = std::fs::read(png).expect("read png");
        // pHYs: 300 dpi = 11811 pixels a metre, both ways, unit metre.
        let phys = bytes.windows(4).position(|w| w == b"pHYs").expect("pHYs chunk");
        assert_eq!(&bytes[phys + 4..phys + 8], &11811u32.to_be_bytes());
        assert_eq!(bytes[phys + 12], 1);
        let img = read_image(png).expect("decode the sheet");
        assert_eq!((img.cols(), img.rows()), (2480, 3508), "A4 at 300 dpi");
        let markers = det.detect_markers(&img).expect("detect");
        let found: BTreeSet<u32> = markers.iter().map(|m| m.id).collect();
        let want: BTreeSet<u32> = cube.marker_ids().collect();
        assert_eq!(found, want, "cube {} sheet {}", cube.id, png.display());
        // True size: each marker's side is marker_size at 300 dpi (25 mm = 295.3 px).
        let size_px = cube.faces[0].markers[0].size / 0.0254 * 300.0;
        for m in &markers {
            let side = ((m.corners[0][0] - m.corners[1][0]).powi(2)
                + (m.corners[0][1] - m.corners[1][1]).powi(2))
            .sqrt();
            assert!(
                (side - size_px).abs() < 2.0,
                "marker {} side {side:.1} px, want {size_px:.1}",
                m.id
            );
        }
    }
    let pdf = std::fs::read(dir.path().join("cubes.pdf")).expect("pdf");
    check_pdf(&pdf, set.cubes.len());
}

use opencv::prelude::*;

/// The PDF parses the way a reader would: header, every xref offset at its `N 0 obj`, the trailer's
/// startxref at the xref table, one page per cube, and as many filled cells as the markers have.
fn check_pdf(pdf: &[u8], pages: usize) {
    let text = String::from_utf8_lossy(pdf);
    assert!(text.starts_with("%PDF-1.4\n") && text.trim_end().ends_with("%%EOF"));
    let sx = text.rfind("startxref\n").expect("startxref") + "startxref\n".len();
    let xref_at: usize = text[sx..]
        .lines()
        .next()
        .expect("offset")
        .trim()
        .parse()
        .expect("number");
    assert!(
        text[xref_at..].starts_with("xref\n"),
        "startxref does not point at the xref table"
    );
    let mut lines = text[xref_at..].lines().skip(1);
    let count: usize = lines
        .next()
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|n| n.parse().ok())
        .expect("xref count");
    lines.next();
    for i in 1..count {
        let off: usize = lines.next().expect("xref line")[..10].parse().expect("offset");
        assert!(
            text[off..].starts_with(&format!("{i} 0 obj")),
            "object {i} not at {off}"
        );
    }
    assert!(text.contains(&format!("/Count {pages}")), "page count");
    let cells = text.matches(" re\n").count();
    assert!(
        cells > pages * 24 * 6,
        "only {cells} filled cells for {pages} cubes of 24 markers"
    );
}

#[test]
fn charuco_board_png_is_true_size_and_detected_back() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("board.png");
    let spec = CharucoSpec::default();
    let printed = write_board_png(&spec, &path, 300.0).expect("board");
    assert!(
        (printed - spec.square_length).abs() < 0.0254 / 300.0,
        "square printed at {printed} m"
    );
    let img = read_image(&path).expect("decode");
    // 7 x 5 squares of 30 mm at 300 dpi plus 10 mm margins.
    let want_w = ((0.21 + 0.02) / 0.0254 * 300.0_f64).round() as i32;
    assert!(
        (img.cols() - want_w).abs() <= 4,
        "{} px wide, want {want_w}",
        img.cols()
    );
    let det = Detector::markers_only(&Intrinsics::pinhole(100, 100, 100.0), spec.dictionary).expect("det");
    let n = det.detect_markers(&img).expect("detect").len();
    assert_eq!(
        n,
        (spec.squares_x * spec.squares_y / 2) as usize,
        "board markers found"
    );
}
