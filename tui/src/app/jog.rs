//! Hold-to-move teleoperation from the keyboard. A jog key (`ui:jog +`, or a binding that names a joint,
//! `jog RShoulderPitch -`) sends `jog JOINT +|-` on its press and on each auto-repeat; every one renews the
//! engine's short lease ([`softgrasp_engine::jobs::JOG_LEASE`]), so the joint moves while the key is held.
//! How it stops depends on the terminal:
//! - one that reports key releases (crossterm's keyboard enhancement, kitty's protocol): the release sends
//!   `jog stop` and the arm stops within a control period;
//! - one that does not (tmux, most SSH clients): the auto-repeats stop when the key is let go and the
//!   lease runs out in the engine, so the arm stops one lease after the last repeat.
//!
//! Either way a UI that stops sending (a frozen or closed terminal) stops the arm: the lease runs out, and
//! the engine's deadman stops all motion when the heartbeats stop.

use super::keymap::{key_name, Binding, KeyMap, UiAction};
use super::model::{LogLevel, UiModel};
use crossterm::event::KeyEvent;
use softgrasp_engine::joints::Joint;
use softgrasp_engine::Command;
use std::time::{Duration, Instant};

/// The joint the jog keys move now.
pub fn jog_joint(m: &UiModel) -> Joint {
    Joint::ALL[m.jog_joint.min(Joint::ALL.len() - 1)]
}

/// A jog key's press or auto-repeat: (re)send its jog, remember the key for its release.
pub fn press(k: &KeyEvent, b: &Binding, m: &mut UiModel, send: &mut dyn FnMut(Command)) -> bool {
    let Some(cmd) = b.jog_command(jog_joint(m)) else {
        return false;
    };
    let name = key_name(k);
    // Only a new hold says so in the status: the repeats (up to 30 a second, which a terminal without
    // enhancement reports as presses) would bury everything else there.
    let lease = Duration::from_secs_f64(softgrasp_engine::jobs::JOG_LEASE);
    let fresh = m
        .jog_key
        .as_ref()
        .is_none_or(|(key, at)| Some(key) != name.as_ref() || at.elapsed() > lease);
    if fresh {
        m.status = format!("{cmd}: {}", release_hint(m));
    }
    if let Some(name) = name {
        m.jog_key = Some((name, Instant::now()));
    }
    send(cmd);
    true
}

/// A key release (only terminals with keyboard enhancement report them). The release of the held jog
/// key, or of any key bound to a jog (shift may be let go first, so `+` comes back as `=`), ends the jog.
pub fn release(k: &KeyEvent, keys: &KeyMap, m: &mut UiModel, send: &mut dyn FnMut(Command)) {
    let name = key_name(k);
    let held = m
        .jog_key
        .as_ref()
        .is_some_and(|(key, _)| Some(key) == name.as_ref());
    let jog_key = keys
        .lookup(k)
        .is_some_and(|b| b.jog_command(Joint::RElbowRoll).is_some());
    if m.jog_key.is_some() && (held || jog_key) {
        m.jog_key = None;
        m.status = "jog stop: key released".into();
        send(Command::JogStop);
    }
}

/// Move the jog selection to the next or previous joint. A running jog keeps its joint until the next
/// press of a jog key.
pub fn select(m: &mut UiModel, step: i8) {
    let n = Joint::ALL.len();
    m.jog_joint = (m.jog_joint.min(n - 1) + n).wrapping_add_signed(step as isize) % n;
    let t = m.state.as_ref().map(|s| s.time).unwrap_or(0.0);
    let joint = jog_joint(m);
    m.push_log(t, LogLevel::Info, format!("jog joint: {joint}"));
    m.status = format!(
        "jog joint {joint}: hold a jog key to move it ({})",
        release_hint(m)
    );
}

/// How a held key stops on this terminal, for the status line and the screens.
pub fn release_hint(m: &UiModel) -> &'static str {
    if m.key_release {
        "hold to move: key release stops"
    } else {
        "hold to move: release = repeat timeout"
    }
}

/// The keys bound to `ui:jog +`, `ui:jog -` and the joint selection, for the screens: ("+", "-", "j", "k").
pub fn jog_keys(keys: &KeyMap) -> [String; 4] {
    let find = |want: &dyn Fn(&UiAction) -> bool, dflt: &str| {
        keys.keys
            .iter()
            .filter(|(_, b)| matches!(b, Binding::Ui(a) if want(a)))
            .map(|(k, _)| k.clone())
            // The plainest key: `+` before `=` (both jog +), a short name before a long one.
            .min_by_key(|k| (k.len(), k != "+"))
            .unwrap_or_else(|| dflt.into())
    };
    [
        find(
            &|a| matches!(a, UiAction::Jog { direction, .. } if *direction > 0),
            "?",
        ),
        find(
            &|a| matches!(a, UiAction::Jog { direction, .. } if *direction < 0),
            "?",
        ),
        find(&|a| *a == UiAction::JogJoint(1), "?"),
        find(&|a| *a == UiAction::JogJoint(-1), "?"),
    ]
}
