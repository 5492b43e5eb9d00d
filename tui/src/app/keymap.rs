//! One key map from key names to bindings: an engine [`Command`] (the same line a script would hold) or a
//! UI action. The defaults below can be changed by a TOML file:
//!
//! ```toml
//! [keys]
//! "space" = "estop"
//! "g" = "grasp"
//! "?" = "ui:help"
//! ```

use super::replay::ReplayControl;
use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use softgrasp_engine::Command;
use std::collections::BTreeMap;
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UiAction {
    Quit,
    Help,
    NextTab,
    PrevTab,
    Tab(usize),
    SelectPrev,
    SelectNext,
    /// Make the highlighted cube the grasp target (`select ID`).
    PickTarget,
    /// Open the `:` command line, which takes any command text line (`babble ik samples=200`).
    CommandLine,
    /// Drive a replay (`ui:replay-pause`, `ui:replay-faster`, `ui:replay-slower`, `ui:replay-step`,
    /// `ui:seek +1`, `ui:seek -10`, `ui:seek start` ...).
    Replay(ReplayControl),
    /// Hold to move the jog joint (`ui:jog +`, `ui:jog - speed=0.2`): each press or auto-repeat sends
    /// `jog JOINT +|-`, which renews the engine's short lease; the key's release (where the terminal
    /// reports releases) sends `jog stop`.
    Jog {
        direction: i8,
        speed: Option<f64>,
    },
    /// Pick the joint the jog keys move: +1 the next one, -1 the previous one (`ui:jog-next-joint`,
    /// `ui:jog-prev-joint`).
    JogJoint(i8),
}

#[derive(Debug, Clone, PartialEq)]
pub enum Binding {
    Engine(Command),
    Ui(UiAction),
}

impl Binding {
    pub fn parse(text: &str) -> Result<Binding, String> {
        if let Some(ui) = text.strip_prefix("ui:") {
            let a = match ui {
                "quit" => UiAction::Quit,
                "help" => UiAction::Help,
                "next-tab" => UiAction::NextTab,
                "prev-tab" => UiAction::PrevTab,
                "select-prev" => UiAction::SelectPrev,
                "select-next" => UiAction::SelectNext,
                "pick-target" => UiAction::PickTarget,
                "command" => UiAction::CommandLine,
                "jog-next-joint" => UiAction::JogJoint(1),
                "jog-prev-joint" => UiAction::JogJoint(-1),
                t if t.starts_with("jog ") => parse_jog(text, &t[4..])?,
                "replay-pause" => UiAction::Replay(ReplayControl::TogglePause),
                "replay-faster" => UiAction::Replay(ReplayControl::Faster),
                "replay-slower" => UiAction::Replay(ReplayControl::Slower),
                "replay-step" => UiAction::Replay(ReplayControl::Step),
                t if t.starts_with("seek ") => match ReplayControl::parse_line(t) {
                    Some(Ok(c)) => UiAction::Replay(c),
                    Some(Err(e)) => return Err(format!("{text:?}: {e}")),
                    None => return Err(format!("{text:?}: unknown UI action")),
                },
                t if t.starts_with("tab-") => match t[4..].parse::<usize>() {
                    Ok(n) if (1..=super::model::Tab::ALL.len()).contains(&n) => UiAction::Tab(n - 1),
                    _ => return Err(format!("{text:?}: no such tab")),
                },
                _ => return Err(format!("{text:?}: unknown UI action")),
            };
            Ok(Binding::Ui(a))
        } else {
            text.parse::<Command>()
                .map(Binding::Engine)
                .map_err(|e| format!("{text:?}: {e}"))
        }
    }

    /// The jog command a press of this binding sends, `joint` being the jog joint picked on the screen
    /// (a binding may also name its own joint: `"ctrl-up" = "jog RShoulderPitch -"`).
    pub fn jog_command(&self, joint: softgrasp_engine::joints::Joint) -> Option<Command> {
        match self {
            Binding::Engine(c @ Command::Jog { .. }) => Some(c.clone()),
            Binding::Ui(UiAction::Jog { direction, speed }) => Some(Command::Jog {
                joint,
                direction: *direction,
                speed: *speed,
            }),
            _ => None,
        }
    }

    pub fn describe(&self) -> String {
        match self {
            Binding::Engine(c) => c.to_string(),
            Binding::Ui(a) => match a {
                UiAction::Quit => "quit".into(),
                UiAction::Help => "help".into(),
                UiAction::NextTab => "next screen".into(),
                UiAction::PrevTab => "previous screen".into(),
                UiAction::Tab(n) => format!("screen {}", super::model::Tab::ALL[*n].title()),
                UiAction::SelectPrev => "previous cube".into(),
                UiAction::SelectNext => "next cube".into(),
                UiAction::PickTarget => "pick highlighted cube as target".into(),
                UiAction::CommandLine => "command line (any command)".into(),
                UiAction::Jog { direction, speed } => format!(
                    "hold: jog joint {}{}",
                    if *direction > 0 { "+" } else { "-" },
                    speed.map(|s| format!(" speed={s}")).unwrap_or_default()
                ),
                UiAction::JogJoint(d) if *d > 0 => "next jog joint".into(),
                UiAction::JogJoint(_) => "previous jog joint".into(),
                UiAction::Replay(c) => match c {
                    ReplayControl::TogglePause => "replay play/pause".into(),
                    ReplayControl::Faster => "replay faster".into(),
                    ReplayControl::Slower => "replay slower".into(),
                    ReplayControl::SetSpeed(x) => format!("replay at {x}x"),
                    ReplayControl::Step => "replay one control period".into(),
                    ReplayControl::SeekBy(d) => format!("replay seek {d:+} s"),
                    ReplayControl::SeekTo(t) => format!("replay seek to {t} s"),
                    ReplayControl::SeekStart => "replay to the start".into(),
                    ReplayControl::SeekEnd => "replay to the end".into(),
                },
            },
        }
    }
}

/// `ui:jog +|- [speed=S]`: the engine's own `jog` parser checks direction and speed, with a placeholder
/// joint (the UI fills in the jog joint at each press).
fn parse_jog(text: &str, rest: &str) -> Result<UiAction, String> {
    match format!("jog RElbowRoll {rest}").parse::<Command>() {
        Ok(Command::Jog { direction, speed, .. }) => Ok(UiAction::Jog { direction, speed }),
        Ok(_) => Err(format!("{text:?}: expected `ui:jog +` or `ui:jog -`")),
        Err(e) => Err(format!("{text:?}: {e}")),
    }
}

/// A key in the map's text form: `q`, `G`, `space`, `enter`, `tab`, `backtab`, `up`, `ctrl-r`, `f1` ...
pub fn key_name(k: &KeyEvent) -> Option<String> {
    let base = match k.code {
        KeyCode::Char(' ') => "space".to_string(),
        // A terminal with keyboard enhancement may report shift-m as `m` with SHIFT: the map says `M`.
        KeyCode::Char(c) if k.modifiers.contains(KeyModifiers::SHIFT) && c.is_ascii_lowercase() => {
            c.to_ascii_uppercase().to_string()
        }
        KeyCode::Char(c) => c.to_string(),
        KeyCode::Enter => "enter".into(),
        KeyCode::Tab => "tab".into(),
        KeyCode::BackTab => "backtab".into(),
        KeyCode::Esc => "esc".into(),
        KeyCode::Backspace => "backspace".into(),
        KeyCode::Up => "up".into(),
        KeyCode::Down => "down".into(),
        KeyCode::Left => "left".into(),
        KeyCode::Right => "right".into(),
        KeyCode::Home => "home".into(),
        KeyCode::End => "end".into(),
        KeyCode::F(n) => format!("f{n}"),
        _ => return None,
    };
    if k.modifiers.contains(KeyModifiers::CONTROL) {
        Some(format!("ctrl-{base}"))
    } else {
        Some(base)
    }
}

#[derive(Debug, Clone)]
pub struct KeyMap {
    pub keys: BTreeMap<String, Binding>,
}

const DEFAULTS: &[(&str, &str)] = &[
    ("space", "estop operator pressed space"),
    // Inside the `:` command line space types a space; ctrl-space still stops the arm there.
    ("ctrl-space", "estop operator pressed ctrl-space"),
    (":", "ui:command"),
    ("R", "reset"),
    ("q", "ui:quit"),
    ("?", "ui:help"),
    ("tab", "ui:next-tab"),
    ("backtab", "ui:prev-tab"),
    ("1", "ui:tab-1"),
    ("2", "ui:tab-2"),
    ("3", "ui:tab-3"),
    ("4", "ui:tab-4"),
    ("5", "ui:tab-5"),
    ("6", "ui:tab-6"),
    ("up", "ui:select-prev"),
    ("down", "ui:select-next"),
    ("enter", "ui:pick-target"),
    ("m", "babble modulation"),
    ("i", "babble ik"),
    ("p", "pause"),
    ("c", "resume"),
    ("x", "cancel"),
    ("M", "train modulation"),
    ("I", "train ik"),
    ("g", "grasp"),
    ("G", "grasp step"),
    ("n", "step"),
    ("r", "run"),
    ("a", "abort"),
    ("l", "release"),
    ("s", "stiffness 1"),
    ("z", "rest"),
    // Replay (`softgrasp replay SESSION`); on a live session they say there is nothing to replay.
    ("P", "ui:replay-pause"),
    (".", "ui:replay-step"),
    ("]", "ui:replay-faster"),
    ("[", "ui:replay-slower"),
    ("right", "ui:seek +1"),
    ("left", "ui:seek -1"),
    (">", "ui:seek +10"),
    ("<", "ui:seek -10"),
    ("home", "ui:seek start"),
    ("end", "ui:seek end"),
    // Hold to move (teleoperation): + and - move the jog joint while held (`=` is + without shift on
    // most layouts), j and k pick the joint.
    ("+", "ui:jog +"),
    ("=", "ui:jog +"),
    ("-", "ui:jog -"),
    ("j", "ui:jog-next-joint"),
    ("k", "ui:jog-prev-joint"),
];

impl Default for KeyMap {
    fn default() -> Self {
        let keys = DEFAULTS
            .iter()
            // The defaults are literals checked by `defaults_parse` below; a bad one would be dropped, not panic.
            .filter_map(|(k, v)| Binding::parse(v).ok().map(|b| (k.to_string(), b)))
            .collect();
        KeyMap { keys }
    }
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct KeyFile {
    keys: BTreeMap<String, String>,
}

impl KeyMap {
    /// The defaults, overridden by the bindings of a TOML file. `""` unbinds a key.
    pub fn load(path: &Path) -> Result<KeyMap, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("key map {}: {e}", path.display()))?;
        let file: KeyFile = toml::from_str(&text).map_err(|e| format!("key map {}: {e}", path.display()))?;
        let mut map = KeyMap::default();
        for (k, v) in file.keys {
            if v.is_empty() {
                map.keys.remove(&k);
                continue;
            }
            let b = Binding::parse(&v).map_err(|e| format!("key map {}: key {k:?}: {e}", path.display()))?;
            map.keys.insert(k, b);
        }
        // The e-stop must stay reachable whatever the file says.
        if !map
            .keys
            .values()
            .any(|b| matches!(b, Binding::Engine(Command::Estop { .. })))
        {
            return Err(format!("key map {}: no key is bound to `estop`", path.display()));
        }
        Ok(map)
    }

    pub fn lookup(&self, k: &KeyEvent) -> Option<&Binding> {
        key_name(k).and_then(|n| self.keys.get(&n))
    }

    /// The key bound to a binding, for the footer.
    pub fn key_for(&self, b: &Binding) -> Option<&str> {
        self.keys.iter().find(|(_, v)| *v == b).map(|(k, _)| k.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_parse() {
        for (k, v) in DEFAULTS {
            assert!(Binding::parse(v).is_ok(), "default {k} = {v}");
        }
        assert_eq!(KeyMap::default().keys.len(), DEFAULTS.len());
    }

    #[test]
    fn file_overrides_and_errors_name_the_key() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("keys.toml");
        std::fs::write(&p, "[keys]\n\"g\" = \"grasp step\"\n\"z\" = \"\"\n").unwrap();
        let m = KeyMap::load(&p).unwrap();
        assert_eq!(
            m.keys["g"],
            Binding::Engine(Command::Grasp {
                target: None,
                step: true
            })
        );
        assert!(!m.keys.contains_key("z"));
        std::fs::write(&p, "[keys]\n\"g\" = \"fly away\"\n").unwrap();
        let e = KeyMap::load(&p).unwrap_err();
        assert!(e.contains("\"g\"") && e.contains("unknown command"), "{e}");
        // Unbinding one e-stop key is fine while another stays; unbinding all of them is refused.
        std::fs::write(&p, "[keys]\n\"space\" = \"\"\n").unwrap();
        assert!(KeyMap::load(&p).is_ok());
        std::fs::write(&p, "[keys]\n\"space\" = \"\"\n\"ctrl-space\" = \"\"\n").unwrap();
        assert!(KeyMap::load(&p).unwrap_err().contains("estop"));
    }
}
