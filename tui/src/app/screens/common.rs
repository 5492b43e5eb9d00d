//! Pieces every screen uses: the bordered block, number formats, the jog highlight, cube colours.

use ratatui::style::{Color, Modifier, Style};
use ratatui::text::Line;
use ratatui::widgets::{Block, Borders};
use softgrasp_engine::devices::HAND_CUBE_ID;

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

/// Flatten a small JSON object into `key: value` lines (numbers rounded).
pub fn summary_lines(v: &serde_json::Value) -> Vec<Line<'static>> {
    let mut out = Vec::new();
    fn walk(prefix: &str, v: &serde_json::Value, out: &mut Vec<Line<'static>>) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, x) in m {
                    let p = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&p, x, out);
                }
            }
            serde_json::Value::Array(a) if a.len() > 6 => {
                out.push(Line::from(format!("{prefix}: [{} values]", a.len())))
            }
            serde_json::Value::Array(a) if a.iter().all(|x| x.is_number()) => {
                let items: Vec<String> = a
                    .iter()
                    .filter_map(|x| x.as_f64())
                    .map(|x| {
                        if x.fract() != 0.0 {
                            format!("{x:.3}")
                        } else {
                            format!("{x}")
                        }
                    })
                    .collect();
                out.push(Line::from(format!("{prefix}: [{}]", items.join(", "))))
            }
            serde_json::Value::Number(n) => {
                let s = match n.as_f64() {
                    Some(x) if x.fract() != 0.0 => format!("{x:.5}"),
                    _ => n.to_string(),
                };
                out.push(Line::from(format!("{prefix}: {s}")))
            }
            serde_json::Value::Null => {}
            other => out.push(Line::from(format!("{prefix}: {other}"))),
        }
    }
    walk("", v, &mut out);
    out
}

/// "JOINT DIRECTION" of a running jog job, from its snapshot.
pub fn jog_what(j: &softgrasp_engine::engine::JobInfo) -> String {
    format!(
        "{} {}",
        j.detail["joint"].as_str().unwrap_or("?"),
        j.detail["direction"].as_str().unwrap_or("")
    )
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
        _ if s < 600 && s % 60 != 0 => format!("{} min {} s", s / 60, s % 60),
        _ if s < 3600 => format!("{} min", s / 60),
        _ => format!("{} h {} min", s / 3600, (s % 3600) / 60),
    }
}
