//! The real app model and views driven without a terminal: TestBackend buffers at 80x24 and 160x48,
//! compared with insta snapshots, from a real engine on the simulator.

use super::keymap::{Binding, KeyMap};
use super::model::{Tab, UiModel};
use super::{apply_binding, render_to_buffer};
use crate::setup::{build_engine, DeviceArgs, Pace};
use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use softgrasp_engine::engine::Monitor;
use softgrasp_engine::Command;

fn text(buf: &ratatui::buffer::Buffer) -> String {
    let mut out = String::new();
    for y in 0..buf.area.height {
        for x in 0..buf.area.width {
            out.push_str(buf[(x, y)].symbol());
        }
        out.push('\n');
    }
    out
}

/// A model fed by a real simulated engine after a few commands.
fn live_model(commands: &[&str]) -> UiModel {
    let args = DeviceArgs {
        robot: "sim".into(),
        seed: 7,
        ..Default::default()
    };
    let mut engine = build_engine(&args, Pace::AsFastAsPossible).unwrap();
    engine.set_monitor(Some(Monitor::new(0.1, 0.05)));
    let mut m = UiModel::default();
    for c in commands {
        let _ = engine.submit(c.parse::<Command>().unwrap());
        let _ = engine.run_until_idle(60.0);
    }
    for _ in 0..3 {
        engine.tick().unwrap();
    }
    for e in engine.drain_events() {
        m.apply_event(&e);
    }
    m.apply_state(engine.state());
    // Log times differ with the machine's speed only for wall clocks; this is a SimClock, so they are fixed.
    m
}

fn key(c: char) -> KeyEvent {
    KeyEvent::new(KeyCode::Char(c), KeyModifiers::NONE)
}

#[test]
fn every_screen_at_80x24_and_160x48() {
    let keys = KeyMap::default();
    let mut m = live_model(&["move 0.3,-0.2,0.5,0.8,0 speed=0.5"]);
    for tab in Tab::ALL {
        m.tab = tab;
        for (w, h) in [(80, 24), (160, 48)] {
            let buf = render_to_buffer(&m, &keys, w, h).unwrap();
            insta::assert_snapshot!(format!("{}_{w}x{h}", tab.title().to_lowercase()), text(&buf));
        }
    }
}

#[test]
fn estop_shows_latched_in_the_header_on_every_screen() {
    let keys = KeyMap::default();
    let mut m = live_model(&["estop test"]);
    for tab in Tab::ALL {
        m.tab = tab;
        let s = text(&render_to_buffer(&m, &keys, 80, 24).unwrap());
        assert!(s.contains("E-STOP LATCHED"), "{tab:?}:\n{s}");
    }
}

#[test]
fn tiny_terminals_get_a_message_not_a_panic() {
    let keys = KeyMap::default();
    let m = live_model(&[]);
    for (w, h) in [(40, 12), (1, 1), (59, 30), (200, 15), (0, 0)] {
        let buf = render_to_buffer(&m, &keys, w, h).unwrap();
        if w > 20 && h > 3 {
            assert!(text(&buf).contains("terminal too small"), "{w}x{h}");
        }
    }
}

#[test]
fn keys_drive_the_model_and_send_commands() {
    let keys = KeyMap::default();
    let mut m = live_model(&[]);
    let mut sent = Vec::new();
    for c in ['3', '?', ' ', 'g'] {
        let b: &Binding = keys.lookup(&key(c)).unwrap();
        assert!(!apply_binding(b, &mut m, &mut |cmd| sent.push(cmd)));
    }
    assert_eq!(m.tab, Tab::Camera);
    assert!(m.help);
    assert_eq!(sent.len(), 2);
    assert!(matches!(sent[0], Command::Estop { .. }));
    assert_eq!(
        sent[1],
        Command::Grasp {
            target: None,
            step: false
        }
    );
    assert!(apply_binding(
        keys.lookup(&key('q')).unwrap(),
        &mut m,
        &mut |_| {}
    ));
}
