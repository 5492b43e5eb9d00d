//! The two header lines (arm, job, camera, tactile, pump, recording or the replay) with the e-stop box,
//! and the row of screen tabs.

use super::super::keymap::{Binding, KeyMap};
use super::super::model::{Tab, UiModel};
use super::common::*;
use super::replay::{fmt_speed, play_state};
use ratatui::layout::{Alignment, Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Paragraph, Tabs};
use ratatui::Frame;
use softgrasp_engine::session::replay::ReplayMode;
use softgrasp_engine::Command;

/// The e-stop key to show: the plainest one bound (`space` rather than `ctrl-space`).
pub fn estop_key(keys: &KeyMap) -> String {
    keys.keys
        .iter()
        .filter(|(_, b)| matches!(b, Binding::Engine(Command::Estop { .. })))
        .min_by_key(|(k, _)| k.len())
        .map(|(k, _)| k.clone())
        .unwrap_or_else(|| "?".into())
}

/// The camera in the header: what it is, and for a live one its frame rate, the age of the frame in use
/// and the frames it dropped; in red when no camera watches the arm or its link is down.
fn camera_spans(d: &softgrasp_engine::engine::DeviceSummary) -> Vec<Span<'static>> {
    let alarm = Style::default()
        .fg(Color::White)
        .bg(Color::Red)
        .add_modifier(Modifier::BOLD);
    if !d.camera_watches_arm {
        return vec![Span::styled(
            " NO CAMERA sees the arm: --camera SOURCE ".to_string(),
            alarm,
        )];
    }
    let st = &d.camera_status;
    let mut out = vec![Span::raw(format!("camera {}", d.camera))];
    if st.link != softgrasp_engine::devices::LinkState::Connected {
        let why = st.error.clone().unwrap_or_else(|| "link down".into());
        out.push(Span::styled(
            format!(" {} ({why}) ", format!("{:?}", st.link).to_uppercase()),
            alarm,
        ));
    } else if st.live {
        let fps = st.fps.map_or("? fps".to_string(), |f| format!("{f:.1} fps"));
        let age = st
            .age_in_use
            .map_or(String::new(), |a| format!(" · age {:.0} ms", a * 1e3));
        out.push(Span::raw(format!(" [{fps}{age} · {} dropped]", st.dropped)));
    }
    out
}

pub fn header(f: &mut Frame, area: Rect, m: &UiModel, keys: &KeyMap) {
    let cols = Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Min(30), Constraint::Length(24)])
        .split(area);
    let (line1, line2) = match &m.state {
        None => (Line::from("softgrasp · connecting to the engine"), Line::from("")),
        Some(s) => {
            let link = format!("{:?}", s.devices.arm_link).to_lowercase();
            let stiff = s
                .arm
                .map(|a| format!("{:.2}", a.stiffness))
                .unwrap_or_else(|| "?".into());
            let pump = s
                .gripper
                .map(|g| {
                    format!(
                        "{} {:.0}%",
                        format!("{:?}", g.pump).to_lowercase(),
                        g.inflation * 100.0
                    )
                })
                .unwrap_or_else(|| "?".into());
            let job = match &s.job {
                Some(j) if j.paused => format!("{} (paused)", j.name),
                Some(j) => j.name.clone(),
                None => "idle".into(),
            };
            // A held jog key moves the arm: say so where the e-stop is, in a colour that stands out.
            let jogging = s
                .job
                .as_ref()
                .filter(|j| j.name == "jog")
                .map(|j| Span::styled(format!(" JOG {} ", jog_what(j)), jog_style()));
            let rec = s
                .recording
                .clone()
                .map(|r| format!("● REC {r}"))
                .unwrap_or_else(|| "not recording".into());
            if let Some(r) = &m.replay {
                // A replay has no live devices: say whose recording this is and where it stands.
                let what = match r.mode {
                    ReplayMode::Watch => "watch only: nothing moves",
                    ReplayMode::Rerun => "rerun: recorded commands drive the engine",
                };
                (
                    Line::from(vec![
                        Span::styled(
                            format!("REPLAY {} ", r.session),
                            Style::default()
                                .fg(Color::Black)
                                .bg(Color::Cyan)
                                .add_modifier(Modifier::BOLD),
                        ),
                        Span::raw(format!(" stiffness {stiff} · job {job} · pump {pump}")),
                    ]),
                    Line::from(format!(
                        "{} {:.2}/{:.2} s {} · {what}",
                        play_state(r),
                        r.time,
                        r.end,
                        fmt_speed(r.speed)
                    )),
                )
            } else {
                let mut first = vec![
                    Span::styled("softgrasp ", Style::default().add_modifier(Modifier::BOLD)),
                    Span::raw(format!(
                        "arm {} [{link}] stiffness {stiff} · job {job}",
                        s.devices.arm
                    )),
                ];
                if let Some(jog) = jogging {
                    // Before the rest: a narrow terminal cuts the line's end, never this.
                    first.insert(0, jog);
                }
                let mut second = camera_spans(&s.devices);
                second.push(Span::raw(format!(
                    " · tactile {} · pump {} {pump} · {rec}",
                    s.devices.tactile, s.devices.gripper
                )));
                (Line::from(first), Line::from(second))
            }
        }
    };
    f.render_widget(Paragraph::new(vec![line1, line2]), cols[0]);
    let latched = m.state.as_ref().is_some_and(|s| s.estop);
    let (text, style) = if latched {
        (
            vec![
                Line::from(" ■ E-STOP LATCHED "),
                Line::from(format!(" {} resets ", reset_key(keys))),
            ],
            Style::default()
                .fg(Color::White)
                .bg(Color::Red)
                .add_modifier(Modifier::BOLD),
        )
    } else {
        (
            vec![
                Line::from(" e-stop ready "),
                Line::from(format!(" [{}] to stop ", estop_key(keys))),
            ],
            Style::default().fg(Color::Black).bg(Color::Green),
        )
    };
    f.render_widget(
        Paragraph::new(text).style(style).alignment(Alignment::Center),
        cols[1],
    );
}

fn reset_key(keys: &KeyMap) -> String {
    keys.key_for(&Binding::Engine(Command::Reset))
        .unwrap_or("reset")
        .to_string()
}

pub fn tabs(f: &mut Frame, area: Rect, m: &UiModel) {
    let titles: Vec<Line> = Tab::ALL
        .iter()
        .enumerate()
        .map(|(i, t)| Line::from(format!("{} {}", i + 1, t.title())))
        .collect();
    f.render_widget(
        Tabs::new(titles)
            .select(m.tab.index())
            .highlight_style(Style::default().add_modifier(Modifier::BOLD | Modifier::REVERSED)),
        area,
    );
}
