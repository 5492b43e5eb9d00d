//! Screen 6, Replay: the recording's timeline with its marks and the recorded events around now.

use super::super::model::UiModel;
use super::super::replay::ReplayStatus;
use super::common::*;
use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Paragraph, Wrap};
use ratatui::Frame;

pub fn play_state(r: &ReplayStatus) -> &'static str {
    if r.at_end && r.paused {
        "■ end (paused)"
    } else if r.at_end {
        "■ end"
    } else if r.paused {
        "⏸ paused"
    } else {
        "▶ playing"
    }
}

pub fn fmt_speed(x: f64) -> String {
    format!("{}x", (x * 100.0).round() / 100.0)
}

/// Column of time `t` on a timeline of `width` cells spanning `start..end`.
fn timeline_col(t: f64, start: f64, end: f64, width: usize) -> usize {
    let frac = if end > start {
        ((t - start) / (end - start)).clamp(0.0, 1.0)
    } else {
        1.0
    };
    (frac * width.saturating_sub(1) as f64).round() as usize
}

pub fn replay(f: &mut Frame, area: Rect, m: &UiModel) {
    let Some(r) = &m.replay else {
        f.render_widget(
            Paragraph::new(
                "live session: no recording is being replayed. Start `softgrasp replay SESSION` to review one.",
            )
            .block(block("replay"))
            .wrap(Wrap { trim: true }),
            area,
        );
        return;
    };
    let outer =
        Block::default()
            .borders(Borders::ALL)
            .title(format!("replay · {} ({})", r.session, r.mode_name()));
    let inner = outer.inner(area);
    f.render_widget(outer, area);
    let w = inner.width as usize;
    let bold = Style::default().add_modifier(Modifier::BOLD);
    let pos = timeline_col(r.time, r.start, r.end, w);
    let bar: String = (0..w)
        .map(|i| match i.cmp(&pos) {
            std::cmp::Ordering::Less => '━',
            std::cmp::Ordering::Equal => '●',
            std::cmp::Ordering::Greater => '─',
        })
        .collect();
    // Marks: where several share a cell the rarer kind wins (an e-stop over a phase).
    let mut marks = vec![' '; w];
    let rank = |c: char| match c {
        '!' => 4,
        'x' => 3,
        '[' | ']' => 2,
        '|' => 1,
        _ => 0,
    };
    if let Some(ms) = &r.markers {
        for mk in ms.iter() {
            let c = timeline_col(mk.time, r.start, r.end, w);
            if let Some(cell) = marks.get_mut(c) {
                if rank(mk.kind.glyph()) >= rank(*cell) {
                    *cell = mk.kind.glyph();
                }
            }
        }
    }
    let start_label = format!("{:.2} s", r.start);
    let end_label = format!("{:.2} s", r.end);
    let gap = w.saturating_sub(start_label.len() + end_label.len());
    let mut lines = vec![
        Line::from(vec![
            Span::styled(play_state(r), bold),
            Span::raw(format!(
                "  {:.2} s / {:.2} s  ·  speed {}  ·  step {:.0} ms",
                r.time,
                r.end,
                fmt_speed(r.speed),
                r.period * 1000.0
            )),
        ]),
        Line::from(""),
        Line::styled(bar, Style::default().fg(Color::Cyan)),
        Line::from(marks.into_iter().collect::<String>()),
        Line::styled(
            format!("{start_label}{}{end_label}", " ".repeat(gap)),
            Style::default().fg(Color::DarkGray),
        ),
        Line::styled(
            "[ job start  ] job end  x failed  | task phase  ! e-stop",
            Style::default().fg(Color::DarkGray),
        ),
        Line::from(""),
    ];
    let room = (inner.height as usize).saturating_sub(lines.len() + 1);
    match &r.markers {
        None => lines.push(Line::from("recorded events: reading the session ...")),
        Some(ms) if ms.is_empty() => {
            lines.push(Line::from("recorded events: none (no task events recorded)"))
        }
        Some(ms) => {
            lines.push(Line::styled(format!("recorded events ({})", ms.len()), bold));
            // The last events passed and the next ones: at most half the room for what is behind.
            let passed = ms.partition_point(|mk| mk.time <= r.time + 1e-9);
            let behind = passed.min(room / 2).max(room.saturating_sub(ms.len() - passed));
            let first = passed.saturating_sub(behind);
            for (i, mk) in ms.iter().enumerate().skip(first).take(room) {
                let style = if i + 1 == passed {
                    bold
                } else if i >= passed {
                    Style::default().fg(Color::DarkGray)
                } else {
                    Style::default()
                };
                let here = if i + 1 == passed { "▸" } else { " " };
                lines.push(Line::styled(
                    format!("{here}{} {:8.2} s  {}", mk.kind.glyph(), mk.time, mk.label),
                    style,
                ));
            }
        }
    }
    f.render_widget(Paragraph::new(lines), inner);
}
