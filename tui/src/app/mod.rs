//! The ratatui operator app. This first screen shows the engine state and quits cleanly on `q`.

use crate::setup::{build_engine, DeviceArgs, Pace};
use anyhow::Result;
use crossterm::event::{self, Event as TermEvent, KeyCode, KeyEventKind};
use ratatui::widgets::{Block, Borders, Paragraph};
use std::time::Duration;

pub fn run(args: &DeviceArgs) -> Result<()> {
    let mut engine = build_engine(args, Pace::WallTime)?;
    let mut terminal = ratatui::init();
    let result = (|| -> Result<()> {
        loop {
            let state = engine.state();
            terminal.draw(|f| {
                let text = format!(
                    "softgrasp: arm {} | e-stop {}\n\nq quits",
                    state.devices.arm,
                    if state.estop { "LATCHED" } else { "clear" }
                );
                f.render_widget(
                    Paragraph::new(text).block(Block::default().borders(Borders::ALL)),
                    f.area(),
                );
            })?;
            if event::poll(Duration::from_millis(33))? {
                if let TermEvent::Key(k) = event::read()? {
                    if k.kind == KeyEventKind::Press && k.code == KeyCode::Char('q') {
                        return Ok(());
                    }
                }
            }
            engine.tick()?;
        }
    })();
    ratatui::restore();
    engine.shutdown()?;
    result
}
