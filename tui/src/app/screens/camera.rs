//! Screen 3, Camera: the camera image (or a schematic view) and the table of cubes seen.

use super::super::model::UiModel;
use super::common::*;
use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::Span;
use ratatui::widgets::{Row, Table};
use ratatui::Frame;
use softgrasp_engine::devices::HAND_CUBE_ID;

/// The camera screen's view (left) and cube table (right).
pub fn camera_columns(body: Rect) -> std::rc::Rc<[Rect]> {
    Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Percentage(50), Constraint::Percentage(50)])
        .split(body)
}

/// Terminal rows a cube takes in the table at `table` (border included): 2 when the table is too narrow
/// for the position and the rotation side by side (the mouse handler maps clicks with it).
pub fn cube_row_height(table: Rect) -> u16 {
    // Border, mark, name, position (20) and rotation (17) with the spaces between them.
    if table.width < 2 + 1 + 9 + 20 + 17 + 3 {
        2
    } else {
        1
    }
}

pub fn camera(f: &mut Frame, area: Rect, m: &UiModel) {
    let cols = camera_columns(area);
    let cubes = m.cubes();
    let target = m.highlighted_target();
    let selected = m.state.as_ref().and_then(|s| s.selected_target);
    // Schematic camera view: each cube at its pinhole projection (normalised image coordinates).
    let view = ratatui::widgets::canvas::Canvas::default()
        .block(block("camera view"))
        .x_bounds([-0.6, 0.6])
        .y_bounds([-0.45, 0.45])
        .paint(|ctx| {
            for c in &cubes {
                let [x, y, z] = c.pose.position;
                if z <= 0.0 {
                    continue;
                }
                let (u, v) = (x / z, -y / z);
                let color = cube_colour(c.id, selected, target);
                let half = 0.02 / z;
                ctx.draw(&ratatui::widgets::canvas::Rectangle {
                    x: u - half,
                    y: v - half,
                    width: 2.0 * half,
                    height: 2.0 * half,
                    color,
                });
                ctx.print(
                    u + half,
                    v + half,
                    Span::styled(c.id.to_string(), Style::default().fg(color)),
                );
            }
        });
    match &m.frame {
        Some((_, t, frame)) => {
            // Room to spare (160x48): the schematic view with the cube outlines and the target stays
            // under the image (the state has no camera intrinsics to draw them on the image itself).
            let (image_area, schematic) = if cols[0].height >= 24 {
                let parts = Layout::default()
                    .direction(Direction::Vertical)
                    .constraints([Constraint::Percentage(65), Constraint::Percentage(35)])
                    .split(cols[0]);
                (parts[0], Some(parts[1]))
            } else {
                (cols[0], None)
            };
            let mut encoder = m.camera_image.borrow_mut();
            let protocol = encoder.as_ref().map(|e| e.protocol()).unwrap_or("halfblocks");
            let fps = 1.0 / m.frame_period.as_secs_f64();
            let title = format!(
                "camera frame {}x{} · t {t:.1} s · {protocol} ≤{fps:.0} fps",
                frame.width, frame.height
            );
            let b = block(&title);
            let inner = b.inner(image_area);
            f.render_widget(b, image_area);
            // The cubes outlined on the image itself, where the detector said where their markers are.
            let outlined = outline_cubes(frame, &cubes, inner.width, |id| cube_colour(id, selected, target));
            let frame = outlined.as_ref().unwrap_or(frame);
            let drawn = encoder
                .as_mut()
                .is_some_and(|e| e.render(*t, frame, inner, f.buffer_mut()));
            if !drawn {
                halfblocks(f.buffer_mut(), inner, frame);
            }
            if let Some(r) = schematic {
                f.render_widget(view, r);
            }
        }
        None => f.render_widget(view, cols[0]),
    }
    let two_lines = cube_row_height(cols[1]) == 2;
    let rows: Vec<Row> = cubes
        .iter()
        .map(|c| {
            let mark = if Some(c.id) == selected {
                "★"
            } else if Some(c.id) == target {
                "▶"
            } else {
                " "
            };
            let name = if c.id == HAND_CUBE_ID {
                format!("{} hand", c.id)
            } else {
                format!("{} target", c.id)
            };
            let p = c.pose.position;
            let r = c.pose.rotvec;
            let position = format!("{:.2},{:.2},{:.2}", p[0] * 100.0, p[1] * 100.0, p[2] * 100.0);
            let rotation = format!(
                "{:.1},{:.1},{:.1}",
                r[0].to_degrees(),
                r[1].to_degrees(),
                r[2].to_degrees()
            );
            if two_lines {
                // Too narrow for both side by side: the rotation under the position.
                Row::new(vec![
                    mark.to_string(),
                    name,
                    format!("{position} cm\n{rotation}°"),
                ])
                .height(2)
            } else {
                Row::new(vec![mark.to_string(), name, position, rotation])
            }
        })
        .collect();
    let age = m
        .state
        .as_ref()
        .and_then(|s| s.cubes.as_ref().map(|(t, _)| s.time - t));
    let title = match age {
        Some(a) => format!("cubes (age {:.0} ms) ↑↓ enter picks", a * 1000.0),
        None => "cubes: no camera data yet".into(),
    };
    let (widths, header) = if two_lines {
        (
            vec![Constraint::Length(1), Constraint::Length(9), Constraint::Min(10)],
            vec!["", "cube", "position cm / rotvec °"],
        )
    } else {
        (
            vec![
                Constraint::Length(1),
                Constraint::Length(9),
                Constraint::Length(20),
                Constraint::Min(10),
            ],
            vec!["", "cube", "position cm", "rotvec °"],
        )
    };
    let table = Table::new(rows, widths)
        .header(Row::new(header).style(Style::default().add_modifier(Modifier::BOLD)))
        .block(block(&title));
    f.render_widget(table, cols[1]);
}

/// A copy of `frame` with a box drawn around each cube whose markers the detector placed in it
/// (`image_box`), or None when there is none to draw. The lines are as thick as one terminal column's
/// worth of pixels at `columns` wide (at least 2), so half blocks, which sample one pixel a cell, keep them.
pub fn outline_cubes(
    frame: &softgrasp_engine::devices::Frame,
    cubes: &[softgrasp_engine::devices::CubeDetection],
    columns: u16,
    colour: impl Fn(u32) -> Color,
) -> Option<softgrasp_engine::devices::Frame> {
    let (w, h) = (frame.width as i64, frame.height as i64);
    let boxes: Vec<_> = cubes
        .iter()
        .filter_map(|c| c.image_box.map(|b| (c.id, b)))
        .filter(|(_, b)| b.iter().all(|v| v.is_finite()))
        .collect();
    if boxes.is_empty() || w == 0 || h == 0 || frame.rgb.len() < (w * h * 3) as usize {
        return None;
    }
    let thick = ((w as f64 / columns.max(1) as f64).ceil() as i64).max(2);
    let mut rgb = frame.rgb.as_ref().clone();
    for (id, [x0, y0, x1, y1]) in boxes {
        let [r, g, b] = match colour(id) {
            Color::Green => [0, 220, 0],
            Color::Yellow => [255, 220, 0],
            Color::Cyan => [0, 220, 255],
            _ => [255, 255, 255],
        };
        // A margin of one line width around the markers, clipped to the image.
        let clip = |v: f64, hi: i64| (v.round() as i64).clamp(0, hi - 1);
        let (x0, y0) = (clip(x0 - thick as f64, w), clip(y0 - thick as f64, h));
        let (x1, y1) = (clip(x1 + thick as f64, w), clip(y1 + thick as f64, h));
        let mut put = |x: i64, y: i64| {
            let i = ((y * w + x) * 3) as usize;
            rgb[i..i + 3].copy_from_slice(&[r, g, b]);
        };
        for y in y0..=y1 {
            for x in x0..=x1 {
                let edge = x - x0 < thick || x1 - x < thick || y - y0 < thick || y1 - y < thick;
                if edge {
                    put(x, y);
                }
            }
        }
    }
    Some(softgrasp_engine::devices::Frame {
        width: frame.width,
        height: frame.height,
        rgb: std::sync::Arc::new(rgb),
    })
}

/// An RGB image in terminal cells: each cell shows two pixels stacked (`▀`, top in the foreground colour,
/// bottom in the background), sampled nearest-neighbour to fit the area at the image's aspect ratio. Works
/// on any true-colour terminal, SSH included; a frame of wrong size is skipped, not read past its end.
fn halfblocks(buf: &mut ratatui::buffer::Buffer, area: Rect, frame: &softgrasp_engine::devices::Frame) {
    let (w, h) = (frame.width as usize, frame.height as usize);
    if w == 0 || h == 0 || frame.rgb.len() < w * h * 3 || area.width == 0 || area.height == 0 {
        return;
    }
    // Cells are about twice as tall as wide; two pixel rows a cell make them square.
    let scale = (area.width as f64 / w as f64).min(2.0 * area.height as f64 / h as f64);
    let cols = ((w as f64 * scale) as u16).clamp(1, area.width);
    let rows = ((h as f64 * scale / 2.0) as u16).clamp(1, area.height);
    let x0 = area.x + (area.width - cols) / 2;
    let pixel = |px: usize, py: usize| {
        let i = (py.min(h - 1) * w + px.min(w - 1)) * 3;
        Color::Rgb(frame.rgb[i], frame.rgb[i + 1], frame.rgb[i + 2])
    };
    for cy in 0..rows {
        for cx in 0..cols {
            let px = (cx as f64 / scale) as usize;
            let top = ((2 * cy) as f64 / scale) as usize;
            let bottom = ((2 * cy + 1) as f64 / scale) as usize;
            if let Some(cell) = buf.cell_mut((x0 + cx, area.y + cy)) {
                cell.set_symbol("▀")
                    .set_fg(pixel(px, top))
                    .set_bg(pixel(px, bottom));
            }
        }
    }
}
