//! The log pane under every screen.

use super::super::model::{LogLevel, UiModel};
use super::common::*;
use ratatui::layout::Rect;
use ratatui::style::{Color, Style};
use ratatui::text::Line;
use ratatui::widgets::Paragraph;
use ratatui::Frame;

pub fn log_pane(f: &mut Frame, area: Rect, m: &UiModel) {
    let n = area.height.saturating_sub(2) as usize;
    let lines: Vec<Line> = m
        .log
        .iter()
        .rev()
        .take(n)
        .rev()
        .map(|l| {
            let style = match l.level {
                LogLevel::Info => Style::default(),
                LogLevel::Warn => Style::default().fg(Color::Yellow),
                LogLevel::Error => Style::default().fg(Color::Red),
            };
            Line::styled(format!("{:7.1} s {}", l.time, l.text), style)
        })
        .collect();
    f.render_widget(Paragraph::new(lines).block(block("log")), area);
}
