//! The help overlay: every key of the key map.

use super::super::keymap::{Binding, KeyMap, UiAction};
use super::common::*;
use ratatui::layout::{Constraint, Rect};
use ratatui::widgets::{Clear, Row, Table};
use ratatui::Frame;

pub fn help(f: &mut Frame, area: Rect, keys: &KeyMap) {
    // The screen keys share one row (`123456  screens by number`), the rest one row each.
    let mut cells: Vec<[String; 2]> = Vec::new();
    let mut tab_keys = String::new();
    for (k, b) in &keys.keys {
        match b {
            Binding::Ui(UiAction::Tab(_)) if k.chars().count() == 1 => tab_keys.push_str(k),
            _ => cells.push([k.clone(), b.describe()]),
        }
    }
    if !tab_keys.is_empty() {
        cells.push([tab_keys, "screens by number".into()]);
    }
    // Two columns when one does not fit the height (80x24 holds 22 rows, the key map has more).
    let n = cells.len();
    let two = n + 2 > area.height as usize && area.width >= 70;
    let per_col = if two { n.div_ceil(2) } else { n };
    let w = area.width.min(if two { 140 } else { 70 });
    let h = area.height.min(per_col as u16 + 2);
    let r = Rect {
        x: area.x + (area.width - w) / 2,
        y: area.y + (area.height - h) / 2,
        width: w,
        height: h,
    };
    let rows: Vec<Row> = (0..per_col)
        .map(|i| {
            let mut row: Vec<String> = cells[i].to_vec();
            if two {
                row.extend(cells.get(i + per_col).cloned().unwrap_or_default());
            }
            Row::new(row)
        })
        .collect();
    let widths: &[Constraint] = if two {
        &[
            Constraint::Length(10),
            Constraint::Fill(1),
            Constraint::Length(10),
            Constraint::Fill(1),
        ]
    } else {
        &[Constraint::Length(10), Constraint::Min(20)]
    };
    f.render_widget(Clear, r);
    f.render_widget(
        Table::new(rows, widths.to_vec()).block(block("keys (? or esc closes)")),
        r,
    );
}
