//! Pieces every screen uses: the bordered block, number formats, the jog highlight, cube colours.

use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders};
use softgrasp_engine::devices::HAND_CUBE_ID;
use softgrasp_engine::joints::Joint;

pub fn block(title: &str) -> Block<'_> {
    Block::default().borders(Borders::ALL).title(title)
}

pub fn fmt_deg(rad: f64) -> String {
    if rad.is_finite() {
        format!("{:7.1}", rad.to_degrees())
    } else {
        "     ?".into()
    }
}

/// "JOINT DIRECTION" of a running jog job, from its view.
pub fn jog_what(j: &softgrasp_engine::engine::JobInfo) -> String {
    match &j.detail {
        softgrasp_engine::summary::JobView::Jog(v) => format!("{} {}", v.joint.name(), v.direction),
        _ => "?".into(),
    }
}

/// How a running jog shows, in the header and on the Babbling screen: it moves the arm, so it stands out.
pub fn jog_style() -> Style {
    Style::default()
        .fg(Color::Black)
        .bg(Color::Yellow)
        .add_modifier(Modifier::BOLD)
}

/// One colour per cube on every camera view: the picked target, the highlighted one, the hand, others.
pub fn cube_colour(id: u32, selected: Option<u32>, target: Option<u32>) -> Color {
    if Some(id) == selected {
        Color::Green
    } else if Some(id) == target {
        Color::Yellow
    } else if id == HAND_CUBE_ID {
        Color::Cyan
    } else {
        Color::White
    }
}

/// A joint's short name for narrow tables: SP, SR, EY, ER, WY (see [`joint_legend`]).
pub fn joint_abbrev(j: Joint) -> &'static str {
    match j {
        Joint::RShoulderPitch => "SP",
        Joint::RShoulderRoll => "SR",
        Joint::RElbowYaw => "EY",
        Joint::RElbowRoll => "ER",
        Joint::RWristYaw => "WY",
    }
}

/// A joint's name as a table of `width` columns shows it: the full name when it fits, else the short one,
/// so two names never cut down to the same text (`RShould`).
pub fn joint_label(j: Joint, width: usize) -> &'static str {
    if j.name().len() <= width {
        j.name()
    } else {
        joint_abbrev(j)
    }
}

/// What the short joint names stand for (`joints`, in order), packed into lines of at most `width`
/// columns: `SP RShoulderPitch  SR RShoulderRoll ...`, the i-th joint's item in `style(i)` (a chart's
/// colour for that joint, so the legend is also the chart's key).
pub fn joint_legend(joints: &[Joint], width: usize, style: impl Fn(usize) -> Style) -> Vec<Line<'static>> {
    let mut lines = Vec::new();
    let mut line: Vec<Span<'static>> = Vec::new();
    let mut used = 0;
    for (i, j) in joints.iter().enumerate() {
        let item = format!("{} {}", joint_abbrev(*j), j.name());
        let len = item.chars().count();
        if used > 0 && used + 2 + len > width {
            lines.push(Line::from(std::mem::take(&mut line)));
            used = 0;
        }
        if used > 0 {
            line.push(Span::raw("  "));
            used += 2;
        }
        line.push(Span::styled(item, style(i)));
        used += len;
    }
    if !line.is_empty() {
        lines.push(Line::from(line));
    }
    lines
}

/// Degrees to 0.1 with the sign (`+12.3°`), `?` when unknown.
pub fn deg(rad: f64) -> String {
    if rad.is_finite() {
        format!("{:+.1}°", rad.to_degrees())
    } else {
        "?".into()
    }
}

/// A position in metres as centimetres to 0.01 (`12.34, -5.60, 45.00 cm`).
pub fn cm3(p: [f64; 3]) -> String {
    format!("{:.2}, {:.2}, {:.2} cm", p[0] * 100.0, p[1] * 100.0, p[2] * 100.0)
}

/// A duration for people: `4.2 s` under a minute, `3 min 20 s` under ten, `47 min`, `2 h 47 min`.
pub fn duration(seconds: f64) -> String {
    if !seconds.is_finite() || seconds < 0.0 {
        return "?".into();
    }
    if seconds < 60.0 {
        return format!("{seconds:.1} s");
    }
    let s = seconds.round() as u64;
    match s {
        _ if s < 600 && !s.is_multiple_of(60) => format!("{} min {} s", s / 60, s % 60),
        _ if s < 3600 => format!("{} min", s / 60),
        _ => format!("{} h {} min", s / 3600, (s % 3600) / 60),
    }
}

/// A bold line.
pub fn bold(text: impl Into<String>) -> Line<'static> {
    Line::styled(text.into(), Style::default().add_modifier(Modifier::BOLD))
}
