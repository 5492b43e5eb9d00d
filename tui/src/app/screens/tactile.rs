//! Screen 4, Tactile: the 12 electrodes' counts below baseline by finger, and the gripper map with the
//! centre of stimulation.

use super::super::model::UiModel;
use super::common::*;
use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols;
use ratatui::text::{Line, Span};
use ratatui::widgets::Paragraph;
use ratatui::Frame;
use softgrasp_engine::devices::TACTILE_CHANNELS;

pub fn tactile(f: &mut Frame, area: Rect, m: &UiModel) {
    let frame = m.state.as_ref().and_then(|s| s.tactile.clone());
    let Some(frame) = frame else {
        f.render_widget(
            Paragraph::new("no tactile data yet").block(block("tactile")),
            area,
        );
        return;
    };
    let proc = &m.layout.processing;
    if frame.filtered.len() != TACTILE_CHANNELS {
        f.render_widget(
            Paragraph::new(Line::styled(
                format!(
                    "frame has {} channels, expected {TACTILE_CHANNELS}: not shown",
                    frame.filtered.len()
                ),
                Style::default().fg(Color::Red),
            ))
            .block(block("tactile")),
            area,
        );
        return;
    }
    // Counts below baseline per channel (the board's baseline when it sends one).
    let deficit: Vec<f64> = (0..TACTILE_CHANNELS)
        .map(|ch| {
            let base = frame
                .baseline
                .as_ref()
                .and_then(|b| b.get(ch).copied())
                .unwrap_or(frame.filtered[ch]);
            base - frame.filtered[ch]
        })
        .collect();
    let map_width = if area.width >= 90 { area.width / 3 } else { 26 };
    let cols = Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Min(40), Constraint::Length(map_width)])
        .split(area);
    let width = (cols[0].width as usize).saturating_sub(34).clamp(8, 60);
    let thr = ((proc.touch_threshold / proc.full_scale) * width as f64).round() as usize;
    let mut lines = Vec::new();
    // Channels grouped by finger, in the layout's order of fingers.
    let mut fingers: Vec<&str> = Vec::new();
    for s in &m.layout.sensors {
        if !fingers.contains(&s.finger.as_str()) {
            fingers.push(&s.finger);
        }
    }
    for finger in &fingers {
        for s in m.layout.sensors.iter().filter(|s| s.finger == *finger) {
            let ch = s.channel;
            let Some(&d) = deficit.get(ch) else { continue };
            let n = ((d.max(0.0) / proc.full_scale).min(1.0) * width as f64).round() as usize;
            let bar: String = (0..width)
                .map(|i| {
                    if i < n {
                        '█'
                    } else if i == thr {
                        '│'
                    } else {
                        '·'
                    }
                })
                .collect();
            let touched = d >= proc.touch_threshold;
            let base = frame.filtered[ch] + d;
            lines.push(Line::from(vec![
                Span::raw(format!("{:>6} {ch:2} ", finger)),
                Span::styled(
                    bar,
                    Style::default().fg(if touched { Color::Yellow } else { Color::DarkGray }),
                ),
                Span::raw(format!(" {:4.0}/{base:4.0} Δ{d:4.0}", frame.filtered[ch])),
            ]));
        }
    }
    let title = format!(
        "tactile #{} · Δ below baseline · │ touch {:.0}",
        frame.seq, proc.touch_threshold
    );
    f.render_widget(Paragraph::new(lines).block(block(&title)), cols[0]);
    tactile_map(f, cols[1], m, &deficit);
}

/// The gripper seen along its approach axis (y right, z up, metres): each finger's three electrodes
/// drawn outward from the centre, proximal first, lit when touched, and the centre of stimulation of
/// eq. (9) as a cross.
fn tactile_map(f: &mut Frame, area: Rect, m: &UiModel, deficit: &[f64]) {
    use ratatui::widgets::canvas::{Canvas, Circle, Line as CLine};
    use softgrasp_engine::tactile::{centre_of_stimulation, ChannelStatus, Stimulation};
    let proc = &m.layout.processing;
    let normalised: Vec<f64> = deficit
        .iter()
        .map(|d| {
            if *d >= proc.touch_threshold {
                (d / proc.full_scale).clamp(0.0, 1.0)
            } else {
                0.0
            }
        })
        .collect();
    let status = vec![ChannelStatus::Ok; normalised.len()];
    let stim = centre_of_stimulation(&m.layout, &normalised, &status);
    let title = match stim {
        Stimulation::NoContact => "gripper: no contact".to_string(),
        Stimulation::Contact(c) => format!("centre y {:+.2} z {:+.2} cm", c.y_c * 100.0, c.z_c * 100.0),
    };
    // Where a sensor is drawn: its finger's direction in the y-z plane, pushed outward by its x along
    // the finger so the three electrodes of a finger do not sit on top of each other.
    let drawn = |p: [f64; 3]| -> (f64, f64) {
        let (y, z) = (p[1], p[2]);
        let r = (y * y + z * z).sqrt().max(1e-9);
        let out = 0.030 + p[0];
        (y / r * out, z / r * out)
    };
    let canvas = Canvas::default()
        .block(block(&title))
        .marker(symbols::Marker::Braille)
        .x_bounds([-0.06, 0.06])
        .y_bounds([-0.06, 0.06])
        .paint(|ctx| {
            for s in &m.layout.sensors {
                let (y, z) = drawn(s.position);
                let r = (y * y + z * z).sqrt().max(1e-9);
                ctx.draw(&CLine {
                    x1: y / r * 0.008,
                    y1: z / r * 0.008,
                    x2: y,
                    y2: z,
                    color: Color::DarkGray,
                });
            }
            ctx.layer();
            for s in &m.layout.sensors {
                let (y, z) = drawn(s.position);
                let d = deficit.get(s.channel).copied().unwrap_or(0.0);
                let touched = d >= proc.touch_threshold;
                ctx.draw(&Circle {
                    x: y,
                    y: z,
                    radius: 0.004 + 0.004 * (d.max(0.0) / proc.full_scale).min(1.0),
                    color: if touched { Color::Yellow } else { Color::Gray },
                });
            }
            if let Stimulation::Contact(c) = stim {
                ctx.layer();
                ctx.print(
                    c.y_c,
                    c.z_c,
                    Span::styled("✚", Style::default().fg(Color::Red).add_modifier(Modifier::BOLD)),
                );
            }
        });
    f.render_widget(canvas, area);
}
