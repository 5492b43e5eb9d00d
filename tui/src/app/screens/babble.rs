//! Screen 1, Babbling: the running job's progress, the data and models, the joints and the jog keys.

use super::super::keymap::KeyMap;
use super::super::model::UiModel;
use super::common::*;
use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Gauge, Paragraph, Row, Table, Wrap};
use ratatui::Frame;
use softgrasp_engine::joints::{Joint, RIGHT_ARM};

/// Inner width of the joints table from which the joints' full names fit beside the numbers.
const FULL_NAMES_FROM: u16 = 56;

fn joints_table(m: &UiModel, width: u16) -> Table<'static> {
    let arm = m.state.as_ref().and_then(|s| s.arm);
    let jog_joint = super::super::jog::jog_joint(m);
    let full = width >= FULL_NAMES_FROM;
    let rows: Vec<Row> = RIGHT_ARM
        .iter()
        .map(|spec| {
            let (meas, cmd) = arm
                .map(|a| (a.measured[spec.joint], a.commanded[spec.joint]))
                .unwrap_or((f64::NAN, f64::NAN));
            let frac = ((meas - spec.min) / (spec.max - spec.min)).clamp(0.0, 1.0);
            let width = 12usize;
            let pos = if meas.is_finite() {
                (frac * (width - 1) as f64).round() as usize
            } else {
                width
            };
            let bar: String = (0..width).map(|i| if i == pos { '┃' } else { '─' }).collect();
            // The jog keys' joint is marked; its row is bold.
            let (mark, style) = if spec.joint == jog_joint {
                ("▶", Style::default().add_modifier(Modifier::BOLD))
            } else {
                (" ", Style::default())
            };
            let name = if full {
                spec.joint.name()
            } else {
                joint_abbrev(spec.joint)
            };
            Row::new(vec![
                format!("{mark}{name}"),
                fmt_deg(meas),
                fmt_deg(cmd),
                format!("{:.0}..{:.0}", spec.min.to_degrees(), spec.max.to_degrees()),
                bar,
            ])
            .style(style)
        })
        .collect();
    let (name_width, number_width) = if full { (16, 8) } else { (3, 7) };
    Table::new(
        rows,
        [
            Constraint::Length(name_width),
            Constraint::Length(number_width),
            Constraint::Length(number_width),
            Constraint::Length(if full { 10 } else { 9 }),
            Constraint::Min(8),
        ],
    )
    .header(
        Row::new(vec![
            if full { " joint" } else { " jt" },
            "meas°",
            "cmd°",
            "limits°",
            "position",
        ])
        .style(Style::default().add_modifier(Modifier::BOLD)),
    )
}

pub fn babble(f: &mut Frame, area: Rect, m: &UiModel, keys: &KeyMap) {
    let cols = Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Percentage(45), Constraint::Percentage(55)])
        .split(area);
    let left = Layout::default()
        .direction(Direction::Vertical)
        .constraints([Constraint::Length(3), Constraint::Min(3)])
        .split(cols[0]);
    let job = m.state.as_ref().and_then(|s| s.job.as_ref());
    let (ratio, label) = match job {
        Some(j) if j.total > 0 => (
            (j.done as f64 / j.total as f64).clamp(0.0, 1.0),
            format!(
                "{} {}/{}{}{}",
                j.name,
                j.done,
                j.total,
                if j.paused { " paused" } else { "" },
                m.job_seconds_left()
                    .filter(|_| !j.paused)
                    .map(|s| format!(" · ~{} left", duration(s)))
                    .unwrap_or_default()
            ),
        ),
        Some(j) => (0.0, format!("{} running", j.name)),
        None => (0.0, "no job: m babbles modulation, i babbles IK".into()),
    };
    f.render_widget(
        Gauge::default()
            .block(block("progress"))
            .ratio(ratio)
            .label(label),
        left[0],
    );
    let learned = m
        .state
        .as_ref()
        .and_then(|s| serde_json::to_value(&s.learned).ok())
        .map(|v| summary_lines(&v))
        .unwrap_or_default();
    let mut text = Vec::new();
    // The running job's own counters (samples kept, refused moves, cubes not seen ...).
    if let Some(j) = job.filter(|j| !j.detail.is_null()) {
        text.push(Line::styled(
            j.name.clone(),
            Style::default().add_modifier(Modifier::BOLD),
        ));
        text.extend(summary_lines(&j.detail));
        text.push(Line::from(""));
    }
    if learned.is_empty() {
        text.push(Line::from("nothing learned yet"));
    } else {
        text.extend(learned);
    }
    f.render_widget(
        Paragraph::new(text)
            .block(block("data and models"))
            .wrap(Wrap { trim: true }),
        left[1],
    );
    let b = block("joints");
    let inner = b.inner(cols[1]);
    f.render_widget(b, cols[1]);
    let legend = if inner.width >= FULL_NAMES_FROM {
        Vec::new()
    } else {
        joint_legend(&Joint::ALL, inner.width as usize, |_| {
            Style::default().fg(Color::DarkGray)
        })
    };
    let parts = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Min(6),
            Constraint::Length(legend.len() as u16),
            Constraint::Length(3),
        ])
        .split(inner);
    f.render_widget(joints_table(m, inner.width), parts[0]);
    f.render_widget(Paragraph::new(legend), parts[1]);
    f.render_widget(
        Paragraph::new(jog_lines(m, keys)).wrap(Wrap { trim: true }),
        parts[2],
    );
}

/// The hold-to-move keys under the joints: which joint they move, how to pick another, how a held key
/// stops on this terminal, and the jog under way.
fn jog_lines(m: &UiModel, keys: &KeyMap) -> Vec<Line<'static>> {
    let [plus, minus, next, prev] = super::super::jog::jog_keys(keys);
    let joint = super::super::jog::jog_joint(m);
    let key = |k: String| {
        Span::styled(
            format!(" {k} "),
            Style::default().add_modifier(Modifier::REVERSED),
        )
    };
    let jog = m
        .state
        .as_ref()
        .and_then(|s| s.job.as_ref())
        .filter(|j| j.name == "jog");
    let keys_line = |lead: Span<'static>| {
        Line::from(vec![
            lead,
            Span::raw(" "),
            key(plus),
            Span::raw("/"),
            key(minus),
            Span::raw(" move "),
            key(next),
            Span::raw("/"),
            key(prev),
            Span::raw(" joint"),
        ])
    };
    let hint = Line::styled(
        super::super::jog::release_hint(m),
        Style::default().fg(Color::DarkGray),
    );
    match jog {
        Some(j) => vec![
            Line::styled(format!("JOGGING {}", jog_what(j)), jog_style()),
            hint,
        ],
        None => vec![
            keys_line(Span::styled(
                format!("jog {}", joint.name()),
                Style::default().add_modifier(Modifier::BOLD),
            )),
            hint,
        ],
    }
}
