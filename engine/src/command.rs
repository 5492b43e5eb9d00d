//! The command model: every operator action is a typed [`Command`], parsed from one text line and
//! printed back to the same line, so key maps, scripts and session logs speak the same strings. JSON
//! (serde, tagged by `cmd`) carries the same values in logs and recordings.
//!
//! Grammar: `verb [positional ...] [key=value ...]`, words separated by white space. `#` starts a comment
//! in a script (handled by the script reader, not here).

use crate::joints::JointAngles;
use crate::pose::Pose;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

pub use softgrasp_hal::scene::SimFault;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BabbleKind {
    /// Per joint: random α, run the CPG, record Δθ (trains the Δθ -> α modulation networks).
    Modulation,
    /// Random configurations of the first four joints, with the hand cube's pose (trains the IK network).
    Ik,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NetKind {
    Modulation,
    Ik,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReachTarget {
    /// A cube the camera sees, by id.
    Cube(u32),
    /// A pose in the camera frame.
    Pose(Pose),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CompareOp {
    #[serde(rename = "==")]
    Eq,
    #[serde(rename = "!=")]
    Ne,
    #[serde(rename = "<")]
    Lt,
    #[serde(rename = "<=")]
    Le,
    #[serde(rename = ">")]
    Gt,
    #[serde(rename = ">=")]
    Ge,
}

impl CompareOp {
    pub fn symbol(self) -> &'static str {
        match self {
            CompareOp::Eq => "==",
            CompareOp::Ne => "!=",
            CompareOp::Lt => "<",
            CompareOp::Le => "<=",
            CompareOp::Gt => ">",
            CompareOp::Ge => ">=",
        }
    }
}

/// An operator action. See the module docs for the text form; `Display` prints the canonical line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "cmd", rename_all = "snake_case")]
pub enum Command {
    /// Latch the e-stop: every motion stops within one control period.
    Estop { reason: Option<String> },
    /// Release a latched e-stop (motion stays stopped until a new command).
    Reset,
    /// Ramp the arm's stiffness to a value in 0..1.
    Stiffness { value: f64 },
    /// Move to joint angles (radians, chain order) at a fraction of max speed.
    Move { joints: JointAngles, speed: Option<f64> },
    /// Go to the rest pose and lower stiffness.
    Rest,
    /// Start motor babbling.
    Babble {
        kind: BabbleKind,
        samples: Option<usize>,
        seed: Option<u64>,
    },
    /// Pause the current job (babbling, training, task) where it stands.
    Pause,
    /// Resume a paused job.
    Resume,
    /// Stop the current job cleanly (samples taken so far are kept).
    Cancel,
    /// Train a network on the data collected so far.
    Train { net: NetKind, epochs: Option<usize> },
    /// Reach a target with the learned models.
    Reach { target: ReachTarget, refine: bool },
    /// Pick the target cube for the next grasp.
    Select { id: u32 },
    /// Run the reach -> servo -> grasp task, straight through or one step at a time.
    Grasp { target: Option<u32>, step: bool },
    /// Execute the next planned step of a step-by-step task.
    Step,
    /// Let a step-by-step task run straight through from here.
    Run,
    /// Abort the task (the gripper is left as it is; `release` deflates it).
    Abort,
    /// Deflate the gripper and let go.
    Release,
    /// Simulator: place a target cube (camera frame).
    Place { id: u32, pose: Pose },
    /// Simulator: remove a target cube.
    Remove { id: u32 },
    /// Simulator: a conductive fingertip pokes the gripper at a point in the hand frame (metres).
    Poke { position: [f64; 3] },
    /// Simulator: take the fingertip away.
    Unpoke,
    /// Teleoperation, hold to move: move one joint in `direction` (+1 or -1) at `speed` (fraction of its
    /// maximum speed) for a short lease that each repeat of the command renews; the arm stops when the
    /// lease runs out (a key released on a terminal that does not report releases) or on `jog stop`.
    Jog {
        joint: crate::joints::Joint,
        direction: i8,
        speed: Option<f64>,
    },
    /// End a jog at once (the key was released).
    JogStop,
    /// Simulator: inject a device fault (or end one), now or `after` seconds of clock time from now (so a
    /// script can have it strike in the middle of the next motion).
    Fault { fault: SimFault, after: Option<f64> },
    /// Start recording the session to `sessions/<name>/`.
    Record { name: String },
    /// Finish the recording.
    StopRecording,
    /// Save data sets and models to a session folder.
    Save { dir: String },
    /// Load models (and data sets) from a session folder.
    Load { dir: String },
    /// Let time pass (seconds), running whatever job is active.
    Wait { seconds: f64 },
    /// Script assertion on the engine state: `expect task.phase == holding`.
    Expect {
        path: String,
        op: CompareOp,
        value: String,
    },
    /// Leave the front end.
    Quit,
}

/// Why a line is not a command. The script runner adds the line number.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{message}")]
pub struct CommandParseError {
    pub message: String,
}

fn err<T>(message: impl Into<String>) -> Result<T, CommandParseError> {
    Err(CommandParseError {
        message: message.into(),
    })
}

pub const VERBS: &[&str] = &[
    "estop",
    "reset",
    "stiffness",
    "move",
    "rest",
    "babble",
    "pause",
    "resume",
    "cancel",
    "train",
    "reach",
    "select",
    "grasp",
    "step",
    "run",
    "abort",
    "release",
    "place",
    "remove",
    "poke",
    "unpoke",
    "record",
    "save",
    "load",
    "wait",
    "expect",
    "quit",
];

/// The words of one line, split into positionals and `key=value` options.
struct Words<'a> {
    verb: &'a str,
    positional: Vec<&'a str>,
    options: BTreeMap<&'a str, &'a str>,
}

impl<'a> Words<'a> {
    fn split(line: &'a str) -> Result<Words<'a>, CommandParseError> {
        let mut it = line.split_whitespace();
        let Some(verb) = it.next() else {
            return err("empty command");
        };
        let mut positional = Vec::new();
        let mut options = BTreeMap::new();
        for w in it {
            match w.split_once('=') {
                // `expect a == b` has a bare `==`, which is a positional operator, not an option.
                Some((k, v)) if !k.is_empty() && !matches!(w, "==" | "!=" | "<=" | ">=") => {
                    if options.insert(k, v).is_some() {
                        return err(format!("{verb}: option {k:?} given twice"));
                    }
                }
                _ => positional.push(w),
            }
        }
        Ok(Words {
            verb,
            positional,
            options,
        })
    }

    fn no_more(&self, allowed_positional: usize, allowed_options: &[&str]) -> Result<(), CommandParseError> {
        if self.positional.len() > allowed_positional {
            return err(format!(
                "{}: unexpected argument {:?}",
                self.verb, self.positional[allowed_positional]
            ));
        }
        if let Some(k) = self.options.keys().find(|k| !allowed_options.contains(k)) {
            return err(format!(
                "{}: unknown option {k:?} (allowed: {})",
                self.verb,
                if allowed_options.is_empty() {
                    "none".to_string()
                } else {
                    allowed_options.join(", ")
                }
            ));
        }
        Ok(())
    }

    fn pos(&self, i: usize, what: &str) -> Result<&'a str, CommandParseError> {
        match self.positional.get(i) {
            Some(w) => Ok(w),
            None => err(format!("{}: missing {what}", self.verb)),
        }
    }

    fn opt<T: FromStr>(&self, key: &str, what: &str) -> Result<Option<T>, CommandParseError> {
        match self.options.get(key) {
            None => Ok(None),
            Some(v) => v
                .parse()
                .map(Some)
                .or_else(|_| err(format!("{}: {key}={v:?} is not {what}", self.verb))),
        }
    }
}

fn number<T: FromStr>(verb: &str, what: &str, text: &str) -> Result<T, CommandParseError> {
    text.parse()
        .or_else(|_| err(format!("{verb}: {what} {text:?} is not a number")))
}

fn finite(verb: &str, what: &str, text: &str) -> Result<f64, CommandParseError> {
    let v: f64 = number(verb, what, text)?;
    if v.is_finite() {
        Ok(v)
    } else {
        err(format!("{verb}: {what} {text:?} is not finite"))
    }
}

fn triple(verb: &str, what: &str, text: &str) -> Result<[f64; 3], CommandParseError> {
    let parts: Vec<&str> = text.split(',').collect();
    if parts.len() != 3 {
        return err(format!(
            "{verb}: {what} must be x,y,z (three numbers), got {text:?}"
        ));
    }
    let mut out = [0.0; 3];
    for (o, p) in out.iter_mut().zip(parts) {
        *o = finite(verb, what, p)?;
    }
    Ok(out)
}

fn fmt_triple(v: &[f64; 3]) -> String {
    format!("{},{},{}", v[0], v[1], v[2])
}

fn boolean(verb: &str, key: &str, text: &str) -> Result<bool, CommandParseError> {
    match text {
        "true" | "yes" | "on" | "1" => Ok(true),
        "false" | "no" | "off" | "0" => Ok(false),
        _ => err(format!("{verb}: {key}={text:?} is not true/false")),
    }
}

impl FromStr for Command {
    type Err = CommandParseError;

    fn from_str(line: &str) -> Result<Command, CommandParseError> {
        let w = Words::split(line)?;
        let v = w.verb;
        let simple = |c: Command| -> Result<Command, CommandParseError> {
            w.no_more(0, &[])?;
            Ok(c)
        };
        match v {
            "estop" => {
                w.no_more(usize::MAX, &[])?;
                let reason = (!w.positional.is_empty()).then(|| w.positional.join(" "));
                Ok(Command::Estop { reason })
            }
            "reset" => simple(Command::Reset),
            "rest" => simple(Command::Rest),
            "pause" => simple(Command::Pause),
            "resume" => simple(Command::Resume),
            "cancel" => simple(Command::Cancel),
            "step" => simple(Command::Step),
            "run" => simple(Command::Run),
            "abort" => simple(Command::Abort),
            "release" => simple(Command::Release),
            "unpoke" => simple(Command::Unpoke),
            "quit" => simple(Command::Quit),
            "stiffness" => {
                w.no_more(1, &[])?;
                let value = finite(v, "stiffness", w.pos(0, "a stiffness 0..1")?)?;
                if !(0.0..=1.0).contains(&value) {
                    return err(format!("stiffness: {value} is outside 0..1"));
                }
                Ok(Command::Stiffness { value })
            }
            "move" => {
                w.no_more(1, &["speed"])?;
                let joints =
                    JointAngles::parse_list(w.pos(0, "joint angles a,b,c,d,e (radians)")?).map_err(|e| {
                        CommandParseError {
                            message: format!("move: {e}"),
                        }
                    })?;
                let speed: Option<f64> = w.opt("speed", "a fraction 0..1")?;
                if let Some(s) = speed {
                    if !(s > 0.0 && s <= 1.0) {
                        return err(format!("move: speed={s} must be in (0, 1]"));
                    }
                }
                Ok(Command::Move { joints, speed })
            }
            "babble" => {
                w.no_more(1, &["samples", "seed"])?;
                let kind = match w.pos(0, "what to babble: modulation or ik")? {
                    "modulation" => BabbleKind::Modulation,
                    "ik" => BabbleKind::Ik,
                    other => {
                        return err(format!(
                            "babble: unknown kind {other:?}: expected modulation or ik"
                        ))
                    }
                };
                Ok(Command::Babble {
                    kind,
                    samples: w.opt("samples", "a whole number")?,
                    seed: w.opt("seed", "a whole number")?,
                })
            }
            "train" => {
                w.no_more(1, &["epochs"])?;
                let net = match w.pos(0, "which network: modulation or ik")? {
                    "modulation" => NetKind::Modulation,
                    "ik" => NetKind::Ik,
                    other => {
                        return err(format!(
                            "train: unknown network {other:?}: expected modulation or ik"
                        ))
                    }
                };
                Ok(Command::Train {
                    net,
                    epochs: w.opt("epochs", "a whole number")?,
                })
            }
            "reach" => {
                w.no_more(0, &["target", "pose", "refine"])?;
                let refine = match w.options.get("refine") {
                    Some(t) => boolean(v, "refine", t)?,
                    None => false,
                };
                let target = match (w.options.get("target"), w.options.get("pose")) {
                    (Some(id), None) => ReachTarget::Cube(number(v, "target", id)?),
                    (None, Some(p)) => {
                        let n: Vec<&str> = p.split(',').collect();
                        if n.len() != 6 {
                            return err(format!(
                                "reach: pose must be x,y,z,rx,ry,rz (six numbers), got {p:?}"
                            ));
                        }
                        let mut f = [0.0; 6];
                        for (o, t) in f.iter_mut().zip(n) {
                            *o = finite(v, "pose", t)?;
                        }
                        ReachTarget::Pose(Pose::new([f[0], f[1], f[2]], [f[3], f[4], f[5]]))
                    }
                    _ => return err("reach: give exactly one of target=ID or pose=x,y,z,rx,ry,rz"),
                };
                Ok(Command::Reach { target, refine })
            }
            "select" => {
                w.no_more(1, &[])?;
                Ok(Command::Select {
                    id: number(v, "cube id", w.pos(0, "a cube id")?)?,
                })
            }
            "grasp" => {
                w.no_more(1, &["target"])?;
                let step = match w.positional.first() {
                    None => false,
                    Some(&"step") => true,
                    Some(other) => return err(format!("grasp: unexpected argument {other:?} (only `step`)")),
                };
                Ok(Command::Grasp {
                    target: w.opt("target", "a cube id")?,
                    step,
                })
            }
            "place" => {
                w.no_more(2, &["rotvec"])?;
                let id = number(v, "cube id", w.pos(0, "a cube id")?)?;
                let position = triple(
                    v,
                    "position",
                    w.pos(1, "a position x,y,z (metres, camera frame)")?,
                )?;
                let rotvec = match w.options.get("rotvec") {
                    Some(r) => triple(v, "rotvec", r)?,
                    None => [0.0; 3],
                };
                Ok(Command::Place {
                    id,
                    pose: Pose::new(position, rotvec),
                })
            }
            "remove" => {
                w.no_more(1, &[])?;
                Ok(Command::Remove {
                    id: number(v, "cube id", w.pos(0, "a cube id")?)?,
                })
            }
            "jog" => {
                if w.positional.first().copied() == Some("stop") {
                    w.no_more(1, &[])?;
                    return Ok(Command::JogStop);
                }
                w.no_more(2, &["speed"])?;
                let joint: crate::joints::Joint = w.pos(0, "a joint name, or `stop`")?.parse().map_err(
                    |e: crate::joints::UnknownJoint| CommandParseError {
                        message: format!("jog: {e}"),
                    },
                )?;
                let direction = match w.pos(1, "a direction, + or -")? {
                    "+" => 1,
                    "-" => -1,
                    d => return err(format!("jog: direction {d:?}: expected + or -")),
                };
                let speed: Option<f64> = w.opt("speed", "a fraction 0..1")?;
                if let Some(v) = speed {
                    if !(v > 0.0 && v <= 1.0) {
                        return err(format!("jog: speed={v} is outside (0, 1]"));
                    }
                }
                Ok(Command::Jog {
                    joint,
                    direction,
                    speed,
                })
            }
            "fault" => {
                w.no_more(2, &["after"])?;
                let words = w.positional.join(" ");
                let after: Option<f64> = w.opt("after", "seconds")?;
                if let Some(t) = after {
                    if !(t.is_finite() && t >= 0.0) {
                        return err(format!(
                            "fault: after={t} must be a finite number of seconds >= 0"
                        ));
                    }
                }
                match SimFault::ALL.iter().find(|(_, t)| *t == words) {
                    Some((fault, _)) => Ok(Command::Fault { fault: *fault, after }),
                    None => {
                        let known: Vec<&str> = SimFault::ALL.iter().map(|(_, t)| *t).collect();
                        err(format!(
                            "fault {words:?}: unknown fault (known: {})",
                            known.join(", ")
                        ))
                    }
                }
            }
            "poke" => {
                w.no_more(1, &[])?;
                Ok(Command::Poke {
                    position: triple(v, "position", w.pos(0, "a position x,y,z (metres, hand frame)")?)?,
                })
            }
            "record" => {
                w.no_more(1, &[])?;
                match w.pos(0, "a session name, or `stop`")? {
                    "stop" => Ok(Command::StopRecording),
                    name => {
                        crate::command::check_session_name(name)?;
                        Ok(Command::Record {
                            name: name.to_string(),
                        })
                    }
                }
            }
            "save" => {
                w.no_more(1, &[])?;
                Ok(Command::Save {
                    dir: w.pos(0, "a folder")?.to_string(),
                })
            }
            "load" => {
                w.no_more(1, &[])?;
                Ok(Command::Load {
                    dir: w.pos(0, "a folder")?.to_string(),
                })
            }
            "wait" => {
                w.no_more(1, &[])?;
                let seconds = finite(v, "duration", w.pos(0, "a duration in seconds")?)?;
                if seconds < 0.0 {
                    return err(format!("wait: duration {seconds} is negative"));
                }
                Ok(Command::Wait { seconds })
            }
            "expect" => {
                if w.positional.len() < 3 || !w.options.is_empty() {
                    return err("expect: use `expect PATH OP VALUE`, e.g. `expect task.phase == holding`");
                }
                let op = match w.positional[1] {
                    "==" => CompareOp::Eq,
                    "!=" => CompareOp::Ne,
                    "<" => CompareOp::Lt,
                    "<=" => CompareOp::Le,
                    ">" => CompareOp::Gt,
                    ">=" => CompareOp::Ge,
                    o => return err(format!("expect: unknown operator {o:?} (==, !=, <, <=, >, >=)")),
                };
                Ok(Command::Expect {
                    path: w.positional[0].to_string(),
                    op,
                    value: w.positional[2..].join(" "),
                })
            }
            other => err(format!(
                "unknown command {other:?}; commands are: {}",
                VERBS.join(", ")
            )),
        }
    }
}

/// Session names become folder names: keep them to a safe alphabet.
pub fn check_session_name(name: &str) -> Result<(), CommandParseError> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        && !name.starts_with('.');
    if ok {
        Ok(())
    } else {
        err(format!(
            "session name {name:?} must be 1-64 of A-Z a-z 0-9 - _ . and not start with a dot"
        ))
    }
}

impl fmt::Display for Command {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Command::Estop { reason: None } => write!(f, "estop"),
            Command::Estop { reason: Some(r) } => write!(f, "estop {r}"),
            Command::Reset => write!(f, "reset"),
            Command::Stiffness { value } => write!(f, "stiffness {value}"),
            Command::Move { joints, speed } => {
                write!(f, "move {}", joints.to_list())?;
                if let Some(s) = speed {
                    write!(f, " speed={s}")?;
                }
                Ok(())
            }
            Command::Rest => write!(f, "rest"),
            Command::Babble { kind, samples, seed } => {
                write!(
                    f,
                    "babble {}",
                    if *kind == BabbleKind::Modulation {
                        "modulation"
                    } else {
                        "ik"
                    }
                )?;
                if let Some(n) = samples {
                    write!(f, " samples={n}")?;
                }
                if let Some(s) = seed {
                    write!(f, " seed={s}")?;
                }
                Ok(())
            }
            Command::Pause => write!(f, "pause"),
            Command::Resume => write!(f, "resume"),
            Command::Cancel => write!(f, "cancel"),
            Command::Train { net, epochs } => {
                write!(
                    f,
                    "train {}",
                    if *net == NetKind::Modulation {
                        "modulation"
                    } else {
                        "ik"
                    }
                )?;
                if let Some(e) = epochs {
                    write!(f, " epochs={e}")?;
                }
                Ok(())
            }
            Command::Reach { target, refine } => {
                match target {
                    ReachTarget::Cube(id) => write!(f, "reach target={id}")?,
                    ReachTarget::Pose(p) => write!(
                        f,
                        "reach pose={},{}",
                        fmt_triple(&p.position),
                        fmt_triple(&p.rotvec)
                    )?,
                }
                if *refine {
                    write!(f, " refine=true")?;
                }
                Ok(())
            }
            Command::Select { id } => write!(f, "select {id}"),
            Command::Grasp { target, step } => {
                write!(f, "grasp")?;
                if *step {
                    write!(f, " step")?;
                }
                if let Some(t) = target {
                    write!(f, " target={t}")?;
                }
                Ok(())
            }
            Command::Step => write!(f, "step"),
            Command::Run => write!(f, "run"),
            Command::Abort => write!(f, "abort"),
            Command::Release => write!(f, "release"),
            Command::Place { id, pose } => {
                write!(f, "place {id} {}", fmt_triple(&pose.position))?;
                if pose.rotvec != [0.0; 3] {
                    write!(f, " rotvec={}", fmt_triple(&pose.rotvec))?;
                }
                Ok(())
            }
            Command::Remove { id } => write!(f, "remove {id}"),
            Command::Poke { position } => write!(f, "poke {}", fmt_triple(position)),
            Command::Unpoke => write!(f, "unpoke"),
            Command::Jog {
                joint,
                direction,
                speed,
            } => {
                write!(f, "jog {joint} {}", if *direction > 0 { "+" } else { "-" })?;
                if let Some(v) = speed {
                    write!(f, " speed={v}")?;
                }
                Ok(())
            }
            Command::JogStop => write!(f, "jog stop"),
            Command::Fault { fault, after } => {
                write!(f, "fault {}", fault.text())?;
                if let Some(t) = after {
                    write!(f, " after={t}")?;
                }
                Ok(())
            }
            Command::Record { name } => write!(f, "record {name}"),
            Command::StopRecording => write!(f, "record stop"),
            Command::Save { dir } => write!(f, "save {dir}"),
            Command::Load { dir } => write!(f, "load {dir}"),
            Command::Wait { seconds } => write!(f, "wait {seconds}"),
            Command::Expect { path, op, value } => write!(f, "expect {path} {} {value}", op.symbol()),
            Command::Quit => write!(f, "quit"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn lines_round_trip_through_display_and_json() {
        for line in [
            "estop",
            "estop operator pressed space",
            "reset",
            "stiffness 0.8",
            "move 0,0.1,0,0.5,0 speed=0.2",
            "babble modulation samples=200 seed=7",
            "babble ik",
            "train ik epochs=300",
            "reach target=1",
            "reach pose=0.1,0.05,0.6,0,0,0.5 refine=true",
            "select 2",
            "grasp step target=1",
            "grasp",
            "place 1 0.1,0.05,0.7 rotvec=0,0.2,0",
            "poke 0,0.01,0",
            "fault camera freeze",
            "jog RElbowRoll +",
            "jog RShoulderPitch - speed=0.2",
            "jog stop",
            "fault camera thaw",
            "fault arm lose after=0.25",
            "fault arm restore",
            "record demo-1",
            "record stop",
            "wait 1.5",
            "expect task.phase == holding",
            "quit",
        ] {
            let c: Command = line.parse().unwrap_or_else(|e| panic!("{line}: {e}"));
            assert_eq!(c.to_string(), line);
            let json = serde_json::to_string(&c).unwrap();
            assert_eq!(serde_json::from_str::<Command>(&json).unwrap(), c);
        }
    }

    #[test]
    fn errors_name_what_was_wrong() {
        let cases = [
            ("", "empty"),
            ("fly", "unknown command \"fly\""),
            ("move 0,0", "expected 5"),
            ("move 0,0,0,0,0 speed=2", "speed=2"),
            ("babble legs", "unknown kind"),
            ("stiffness 3", "outside 0..1"),
            ("reach", "exactly one"),
            ("reach target=1 pose=1,2,3,4,5,6", "exactly one"),
            ("wait -1", "negative"),
            ("wait nan", "not finite"),
            ("train ik epoch=3", "unknown option \"epoch\""),
            ("record ../etc", "session name"),
            ("reset now", "unexpected argument"),
            ("jog RKnee +", "jog: unknown joint \"RKnee\""),
            ("jog RElbowRoll up", "direction \"up\": expected + or -"),
            ("jog RElbowRoll + speed=3", "speed=3 is outside"),
            (
                "fault camera melt",
                "fault \"camera melt\": unknown fault (known: camera freeze",
            ),
        ];
        for (line, want) in cases {
            let e = line.parse::<Command>().unwrap_err().to_string();
            assert!(e.contains(want), "{line:?}: {e:?} lacks {want:?}");
        }
    }

    proptest! {
        #[test]
        fn parser_never_panics(line in ".{0,80}") {
            let _ = line.parse::<Command>();
        }

        #[test]
        fn move_round_trips(a in -2.0f64..2.0, b in -1.3f64..0.3, c in -2.0f64..2.0, d in 0.04f64..1.5, e in -1.8f64..1.8) {
            let cmd = Command::Move { joints: JointAngles([a, b, c, d, e]), speed: Some(0.5) };
            prop_assert_eq!(cmd.to_string().parse::<Command>().unwrap(), cmd);
        }
    }
}
