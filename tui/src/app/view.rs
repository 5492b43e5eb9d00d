//! Drawing: a pure function of the [`UiModel`] and the key map, so TestBackend snapshots show exactly what
//! an operator sees. Fits 80x24 and uses more room when there is more.

use super::keymap::KeyMap;
use super::model::{Tab, UiModel};
use super::screens::{babble, camera, footer, header, help, log, replay, tactile, task, train};
use ratatui::layout::{Alignment, Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Style};
use ratatui::widgets::{Paragraph, Wrap};
use ratatui::Frame;

pub const MIN_WIDTH: u16 = 60;
pub const MIN_HEIGHT: u16 = 16;

pub fn draw(f: &mut Frame, m: &UiModel, keys: &KeyMap) {
    let area = f.area();
    if area.width < MIN_WIDTH || area.height < MIN_HEIGHT {
        let msg = format!(
            "terminal too small: {}x{}\nsoftgrasp needs at least {MIN_WIDTH}x{MIN_HEIGHT}\n\n{} e-stop · q quit",
            area.width,
            area.height,
            header::estop_key(keys)
        );
        let estop = m.state.as_ref().is_some_and(|s| s.estop);
        let style = if estop {
            Style::default().fg(Color::White).bg(Color::Red)
        } else {
            Style::default()
        };
        f.render_widget(
            Paragraph::new(msg)
                .style(style)
                .alignment(Alignment::Center)
                .wrap(Wrap { trim: true }),
            area,
        );
        return;
    }
    let rows = main_rows(area);
    header::header(f, rows[0], m, keys);
    header::tabs(f, rows[1], m);
    match m.tab {
        Tab::Babble => babble::babble(f, rows[2], m, keys),
        Tab::Train => train::train(f, rows[2], m),
        Tab::Camera => camera::camera(f, rows[2], m),
        Tab::Tactile => tactile::tactile(f, rows[2], m),
        Tab::Task => task::task(f, rows[2], m),
        Tab::Replay => replay::replay(f, rows[2], m),
    }
    log::log_pane(f, rows[3], m);
    footer::status(f, rows[4], m);
    footer::footer(f, rows[5], m, keys);
    if m.help {
        help::help(f, area, keys);
    }
}

/// Header, tabs, screen body, log, status, footer: shared with the mouse handler so clicks land where
/// things are drawn.
pub fn main_rows(area: Rect) -> std::rc::Rc<[Rect]> {
    let log_lines = if area.height >= 40 { 8 } else { 3 };
    Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Length(2),
            Constraint::Length(1),
            Constraint::Min(6),
            Constraint::Length(log_lines + 2),
            Constraint::Length(1),
            Constraint::Length(1),
        ])
        .split(area)
}
