//! The status line and the footer: the keys that matter on this screen, or the open `:` command line.

use super::super::keymap::{Binding, KeyMap, UiAction};
use super::super::model::{Tab, UiModel};
use super::super::replay::ReplayControl;
use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::Paragraph;
use ratatui::Frame;

pub fn status(f: &mut Frame, area: Rect, m: &UiModel) {
    let text = if m.engine_alive {
        m.status.clone()
    } else {
        "ENGINE STOPPED: see the log file; q quits".into()
    };
    f.render_widget(
        Paragraph::new(text).style(Style::default().add_modifier(Modifier::REVERSED)),
        area,
    );
}

/// The few keys that matter on each screen, then the ones that matter everywhere.
pub fn footer(f: &mut Frame, area: Rect, m: &UiModel, keys: &KeyMap) {
    if let Some(line) = &m.prompt {
        let hint = "  enter runs · esc closes · ↑↓ history · ctrl-space e-stops";
        let text = Line::from(vec![
            Span::styled(format!(":{line}█"), Style::default().add_modifier(Modifier::BOLD)),
            Span::styled(hint, Style::default().fg(Color::DarkGray)),
        ]);
        f.render_widget(Paragraph::new(text), area);
        return;
    }
    let here: &[&str] = match m.tab {
        Tab::Babble => &["babble modulation", "babble ik", "pause", "resume", "cancel"],
        Tab::Train => &["train modulation", "train ik"],
        Tab::Camera => &["ui:pick-target"],
        Tab::Tactile => &[],
        Tab::Task => &["grasp", "grasp step", "step", "run", "abort", "release"],
        Tab::Replay if m.replay.is_none() => &[],
        Tab::Replay => &[
            "ui:replay-pause",
            "ui:replay-step",
            "ui:seek -1",
            "ui:seek +1",
            "ui:replay-slower",
            "ui:replay-faster",
            "ui:seek -10",
            "ui:seek +10",
            "ui:seek start",
            "ui:seek end",
        ],
    };
    let mut spans = Vec::new();
    for b in here.iter().chain(["ui:command", "ui:help", "ui:quit"].iter()) {
        let Ok(binding) = Binding::parse(b) else { continue };
        if let Some(k) = keys.key_for(&binding) {
            let label = match &binding {
                Binding::Ui(UiAction::PickTarget) => "pick".to_string(),
                Binding::Ui(UiAction::CommandLine) => "command".to_string(),
                Binding::Ui(UiAction::Replay(c)) => replay_label(c),
                other => other.describe(),
            };
            spans.push(Span::styled(
                format!(" {k} "),
                Style::default().add_modifier(Modifier::REVERSED),
            ));
            spans.push(Span::raw(format!(" {label}  ")));
        }
    }
    f.render_widget(Paragraph::new(Line::from(spans)), area);
}

/// Short footer labels of the replay keys.
fn replay_label(c: &ReplayControl) -> String {
    match c {
        ReplayControl::TogglePause => "play/pause".into(),
        ReplayControl::Step => "step".into(),
        ReplayControl::Faster => "faster".into(),
        ReplayControl::Slower => "slower".into(),
        ReplayControl::SeekBy(d) => format!("{d:+} s"),
        ReplayControl::SeekStart => "start".into(),
        ReplayControl::SeekEnd => "end".into(),
        ReplayControl::SetSpeed(x) => format!("{x}x"),
        ReplayControl::SeekTo(t) => format!("to {t} s"),
    }
}
