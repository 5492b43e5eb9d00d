//! Tactile processing (paper Sec. IV.B): one [`TactileFrame`] of MPR121 filtered counts -> validation
//! (wrong channel count, non-finite, saturated or dead channels are reported and excluded) -> per-channel
//! baseline removal and normalisation to 0..1 -> the centre of stimulation (y_c, z_c) of eq. (9) over the
//! sensor layout of [`SensorLayout`] (3 sensors per finger, 4 fingers, positions in the gripper frame).
//!
//! Gripper frame (the simulator's hand frame, see `config/gripper_layout.toml`): origin at the gripper
//! centre, x along the approach direction (out of the palm, toward the object), y and z across it. Two
//! fingers lie on the y axis and two on the z axis; eq. (9) takes y_c from the sensors of the y fingers
//! and z_c from the sensors of the z fingers ("N_y is the number of sensors positioned on the y-axis").

use crate::devices::{TactileFrame, TACTILE_CHANNELS};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The layout shipped with the project, compiled in so the default and the operator's file agree.
pub const DEFAULT_LAYOUT_TOML: &str = include_str!("../../config/gripper_layout.toml");
/// Where the operator edits it, relative to the workspace root.
pub const DEFAULT_LAYOUT_PATH: &str = "config/gripper_layout.toml";

/// The largest count a 10-bit MPR121 channel reports.
pub const MAX_COUNT: f64 = 1023.0;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TactileError {
    #[error("tactile frame {seq}: {got} channels, expected {expected}")]
    ChannelCount { seq: u64, got: usize, expected: usize },
    #[error("tactile frame {seq}: board baseline has {got} channels, expected {expected}")]
    BaselineCount { seq: u64, got: usize, expected: usize },
    #[error("tactile frame {seq}: time {time} is not finite")]
    BadTime { seq: u64, time: f64 },
    #[error("{path}: {field}: {reason}")]
    Layout {
        path: String,
        field: String,
        reason: String,
    },
}

/// Which axis of the gripper frame a finger lies on, i.e. which coordinate of the centre its sensors vote
/// for in eq. (9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FingerAxis {
    Y,
    Z,
}

/// One electrode on the gripper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorSpec {
    /// MPR121 electrode, 0..11.
    pub channel: usize,
    /// Name of the finger it is sewn on (`right`, `left`, `top`, `bottom` in the default layout).
    pub finger: String,
    pub axis: FingerAxis,
    /// Position of the electrode's centre in the gripper frame, metres.
    pub position: [f64; 3],
}

/// Tunable constants of the processing, optionally in a `[processing]` table of the layout file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProcessingConfig {
    /// A channel is touched when baseline - filtered exceeds this (counts); MPR121 touch threshold.
    pub touch_threshold: f64,
    /// ... and released when the deficit falls below this (counts); MPR121 release threshold.
    pub release_threshold: f64,
    /// Deficit (counts) that normalises to 1; larger deficits clamp to 1.
    pub full_scale: f64,
    /// Per-frame IIR rate of the baseline while the channel is released (the MPR121's slow third filter).
    pub baseline_rate: f64,
    /// A channel whose reading does not change at all over this many consecutive frames is dead
    /// (0 turns the check off: a noise-free simulator would otherwise look dead).
    pub dead_frames: usize,
    /// Readings at or below this count are saturated (the electrode shorted or the board lost it).
    pub saturated_low: f64,
    /// Readings at or above this count are saturated (10-bit full scale: electrode open).
    pub saturated_high: f64,
}

impl Default for ProcessingConfig {
    fn default() -> Self {
        ProcessingConfig {
            touch_threshold: 12.0,
            release_threshold: 6.0,
            full_scale: 120.0,
            baseline_rate: 0.005,
            dead_frames: 50,
            saturated_low: 0.0,
            saturated_high: MAX_COUNT,
        }
    }
}

/// The 12 electrodes, indexed by channel, the processing constants, how the gripper sits on the hand
/// cube and the servo's tunables: everything the operator may edit about the gripper, in one file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SensorLayout {
    /// `sensors[c]` is channel c.
    pub sensors: Vec<SensorSpec>,
    pub processing: ProcessingConfig,
    pub mount: crate::servo::Mount,
    pub servo: crate::servo::ServoConfig,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LayoutFile {
    #[serde(default)]
    processing: ProcessingConfig,
    #[serde(default)]
    mount: crate::servo::Mount,
    #[serde(default)]
    servo: crate::servo::ServoConfig,
    #[serde(default)]
    sensor: Vec<SensorSpec>,
}

impl SensorLayout {
    /// The layout compiled in from `config/gripper_layout.toml`.
    pub fn default_layout() -> SensorLayout {
        // The shipped file is checked by the `default_layout_parses` test; should it ever be broken the
        // error names it, rather than a panic.
        match SensorLayout::parse(DEFAULT_LAYOUT_TOML, DEFAULT_LAYOUT_PATH) {
            Ok(l) => l,
            Err(e) => {
                tracing::error!("built-in layout: {e}");
                SensorLayout {
                    sensors: Vec::new(),
                    processing: ProcessingConfig::default(),
                    mount: Default::default(),
                    servo: Default::default(),
                }
            }
        }
    }

    pub fn load(path: &Path) -> Result<SensorLayout, TactileError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| TactileError::Layout {
            path: name.clone(),
            field: "file".into(),
            reason: e.to_string(),
        })?;
        SensorLayout::parse(&text, &name)
    }

    /// Parse and check a layout; `name` is the file name errors carry.
    pub fn parse(text: &str, name: &str) -> Result<SensorLayout, TactileError> {
        let bad = |field: String, reason: String| TactileError::Layout {
            path: name.to_string(),
            field,
            reason,
        };
        let file: LayoutFile = toml::from_str(text).map_err(|e| {
            let field = e
                .span()
                .map(|s| format!("line {}", line_at(text, s.start)))
                .unwrap_or_else(|| "toml".into());
            bad(field, e.message().to_string())
        })?;
        let p = &file.processing;
        for (field, v) in [
            ("touch_threshold", p.touch_threshold),
            ("release_threshold", p.release_threshold),
            ("full_scale", p.full_scale),
            ("baseline_rate", p.baseline_rate),
            ("saturated_low", p.saturated_low),
            ("saturated_high", p.saturated_high),
        ] {
            if !v.is_finite() || v < 0.0 {
                return Err(bad(
                    format!("processing.{field}"),
                    format!("{v} must be a finite number >= 0"),
                ));
            }
        }
        if p.release_threshold > p.touch_threshold {
            return Err(bad(
                "processing.release_threshold".into(),
                format!(
                    "{} is above touch_threshold {} (hysteresis needs release <= touch)",
                    p.release_threshold, p.touch_threshold
                ),
            ));
        }
        if p.full_scale <= 0.0 || p.baseline_rate > 1.0 || p.saturated_low >= p.saturated_high {
            return Err(bad(
                "processing".into(),
                "need full_scale > 0, baseline_rate <= 1 and saturated_low < saturated_high".into(),
            ));
        }
        file.servo.validate().map_err(|e| bad("servo".into(), e))?;
        let m = &file.mount;
        if !m
            .gripper_centre_in_cube
            .iter()
            .chain(m.gripper_rotvec_in_cube.iter())
            .all(|v| v.is_finite())
        {
            return Err(bad("mount".into(), "values must be finite numbers".into()));
        }
        if file.sensor.len() != TACTILE_CHANNELS {
            return Err(bad(
                "sensor".into(),
                format!(
                    "{} [[sensor]] entries, expected {TACTILE_CHANNELS} (3 per finger, 4 fingers)",
                    file.sensor.len()
                ),
            ));
        }
        let mut by_channel: Vec<Option<SensorSpec>> = vec![None; TACTILE_CHANNELS];
        for (i, s) in file.sensor.iter().enumerate() {
            if s.channel >= TACTILE_CHANNELS {
                return Err(bad(
                    format!("sensor[{i}].channel"),
                    format!("{} is not an MPR121 electrode 0..11", s.channel),
                ));
            }
            if by_channel[s.channel].is_some() {
                return Err(bad(
                    format!("sensor[{i}].channel"),
                    format!("channel {} is listed twice", s.channel),
                ));
            }
            if !s.position.iter().all(|v| v.is_finite() && v.abs() < 1.0) {
                return Err(bad(
                    format!("sensor[{i}].position"),
                    format!(
                        "{:?} must be three finite metres within 1 m of the centre",
                        s.position
                    ),
                ));
            }
            by_channel[s.channel] = Some(s.clone());
        }
        // Every channel is present once: 12 distinct channels in 0..12.
        let sensors: Vec<SensorSpec> = by_channel.into_iter().flatten().collect();
        let mut fingers: Vec<(&str, FingerAxis, usize)> = Vec::new();
        for s in &sensors {
            match fingers.iter_mut().find(|f| f.0 == s.finger) {
                Some(f) if f.1 != s.axis => {
                    return Err(bad(
                        format!("sensor channel {}.axis", s.channel),
                        format!("finger {:?} has sensors on both axes", s.finger),
                    ))
                }
                Some(f) => f.2 += 1,
                None => fingers.push((&s.finger, s.axis, 1)),
            }
        }
        if fingers.len() != 4 || fingers.iter().any(|f| f.2 != 3) {
            return Err(bad(
                "sensor.finger".into(),
                format!(
                    "expected 4 fingers with 3 sensors each, got {}",
                    fingers
                        .iter()
                        .map(|f| format!("{}: {}", f.0, f.2))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        }
        for axis in [FingerAxis::Y, FingerAxis::Z] {
            if fingers.iter().filter(|f| f.1 == axis).count() != 2 {
                return Err(bad(
                    "sensor.axis".into(),
                    format!("expected two fingers on the {axis:?} axis"),
                ));
            }
        }
        Ok(SensorLayout {
            sensors,
            processing: file.processing,
            mount: file.mount,
            servo: file.servo,
        })
    }
}

/// Why a channel was left out of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum ChannelStatus {
    Ok,
    NotFinite,
    Saturated { value: f64 },
    Dead { value: f64, frames: usize },
}

impl ChannelStatus {
    pub fn is_ok(&self) -> bool {
        matches!(self, ChannelStatus::Ok)
    }
}

/// The centre of stimulation of eq. (9), gripper frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Centre {
    /// Weighted mean y of the y fingers' sensors; 0 when none of them is touched.
    pub y_c: f64,
    /// Weighted mean z of the z fingers' sensors; 0 when none of them is touched.
    pub z_c: f64,
    /// f_y of eq. (9): the summed normalised readings of the y fingers.
    pub f_y: f64,
    /// The same for the z fingers.
    pub f_z: f64,
    /// Not in the paper: the weighted mean x (along the fingers) of every touched sensor, the object's
    /// depth in the gripper; used by the servo to centre the object along the approach axis too.
    pub x_c: f64,
}

impl Centre {
    pub fn total(&self) -> f64 {
        self.f_y + self.f_z
    }
}

/// What eq. (9) says about one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "contact", rename_all = "snake_case")]
pub enum Stimulation {
    /// No channel is touched: there is no centre.
    NoContact,
    Contact(Centre),
}

/// One frame after processing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProcessedFrame {
    pub time: f64,
    pub seq: u64,
    pub status: Vec<ChannelStatus>,
    /// Baseline minus filtered, counts (positive = touched direction); 0 for excluded channels.
    pub deficit: Vec<f64>,
    /// Normalised reading f_i, 0..1; 0 for released and excluded channels.
    pub normalised: Vec<f64>,
    pub touched: Vec<bool>,
    pub stimulation: Stimulation,
}

impl ProcessedFrame {
    /// Channels left out of this frame.
    pub fn excluded(&self) -> Vec<usize> {
        (0..self.status.len())
            .filter(|&c| !self.status[c].is_ok())
            .collect()
    }
    /// True when every channel could be used: servoing moves only on such frames.
    pub fn trusted(&self) -> bool {
        self.status.iter().all(|s| s.is_ok())
    }
    /// A one-line reason naming the excluded channels, for events and errors.
    pub fn distrust_reason(&self, layout: &SensorLayout) -> Option<String> {
        let parts: Vec<String> = self
            .excluded()
            .into_iter()
            .map(|c| {
                let finger = layout.sensors.get(c).map(|s| s.finger.as_str()).unwrap_or("?");
                let why = match self.status[c] {
                    ChannelStatus::Ok => "ok".to_string(),
                    ChannelStatus::NotFinite => "not a finite number".to_string(),
                    ChannelStatus::Saturated { value } => format!("saturated at {value} counts"),
                    ChannelStatus::Dead { value, frames } => {
                        format!("dead: stuck at {value} counts for {frames} frames")
                    }
                };
                format!("channel {c} ({finger} finger) {why}")
            })
            .collect();
        (!parts.is_empty()).then(|| format!("tactile frame {}: {}", self.seq, parts.join("; ")))
    }
}

/// Per-channel state carried from frame to frame.
#[derive(Debug, Clone, Copy, Default)]
struct ChannelTrack {
    baseline: Option<f64>,
    touched: bool,
    last: Option<f64>,
    unchanged: usize,
}

/// Stateful processing of a stream of frames: baselines, touch hysteresis and dead-channel detection.
#[derive(Debug, Clone)]
pub struct TactileProcessor {
    layout: SensorLayout,
    tracks: Vec<ChannelTrack>,
}

impl TactileProcessor {
    pub fn new(layout: SensorLayout) -> TactileProcessor {
        TactileProcessor {
            layout,
            tracks: vec![ChannelTrack::default(); TACTILE_CHANNELS],
        }
    }

    pub fn layout(&self) -> &SensorLayout {
        &self.layout
    }

    /// Our baseline per channel (None until the channel gave a good reading).
    pub fn baselines(&self) -> Vec<Option<f64>> {
        self.tracks.iter().map(|t| t.baseline).collect()
    }

    /// Forget the baselines (e.g. after the gripper was re-seated); the next frame starts them again.
    pub fn reset(&mut self) {
        self.tracks = vec![ChannelTrack::default(); TACTILE_CHANNELS];
    }

    /// Process one frame. A frame with the wrong shape is an error and changes no state; bad channels are
    /// reported in `status` and left out of the centre.
    pub fn process(&mut self, frame: &TactileFrame) -> Result<ProcessedFrame, TactileError> {
        if frame.filtered.len() != TACTILE_CHANNELS {
            return Err(TactileError::ChannelCount {
                seq: frame.seq,
                got: frame.filtered.len(),
                expected: TACTILE_CHANNELS,
            });
        }
        if let Some(b) = &frame.baseline {
            if b.len() != TACTILE_CHANNELS {
                return Err(TactileError::BaselineCount {
                    seq: frame.seq,
                    got: b.len(),
                    expected: TACTILE_CHANNELS,
                });
            }
        }
        if !frame.time.is_finite() {
            return Err(TactileError::BadTime {
                seq: frame.seq,
                time: frame.time,
            });
        }
        let p = self.layout.processing;
        let mut status = vec![ChannelStatus::Ok; TACTILE_CHANNELS];
        let mut deficit = vec![0.0; TACTILE_CHANNELS];
        let mut normalised = vec![0.0; TACTILE_CHANNELS];
        let mut touched = vec![false; TACTILE_CHANNELS];
        for c in 0..TACTILE_CHANNELS {
            let v = frame.filtered[c];
            let t = &mut self.tracks[c];
            if !v.is_finite() {
                status[c] = ChannelStatus::NotFinite;
                t.last = None;
                t.unchanged = 0;
                continue;
            }
            // Stuck-value check runs before the saturation check so a channel pinned at 0 is "saturated"
            // from the first frame and "dead" only when it is stuck inside the range.
            if t.last == Some(v) {
                t.unchanged += 1;
            } else {
                t.unchanged = 0;
            }
            t.last = Some(v);
            if v <= p.saturated_low || v >= p.saturated_high {
                status[c] = ChannelStatus::Saturated { value: v };
                continue;
            }
            if p.dead_frames > 0 && t.unchanged + 1 >= p.dead_frames {
                status[c] = ChannelStatus::Dead {
                    value: v,
                    frames: t.unchanged + 1,
                };
                continue;
            }
            // A fresh channel starts from the board's baseline when it is usable, else from this reading
            // (the gripper is assumed free when processing starts).
            let board = frame
                .baseline
                .as_ref()
                .map(|b| b[c])
                .filter(|b| b.is_finite() && *b > p.saturated_low && *b < p.saturated_high);
            let baseline = *t.baseline.get_or_insert(board.unwrap_or(v));
            let d = baseline - v;
            t.touched = if t.touched {
                d > p.release_threshold
            } else {
                d > p.touch_threshold
            };
            if !t.touched {
                // The MPR121's third filter: follow slow drift only while nothing touches, so a held touch
                // is never learnt into the baseline.
                t.baseline = Some(baseline + p.baseline_rate * (v - baseline));
            }
            deficit[c] = d;
            touched[c] = t.touched;
            if t.touched {
                normalised[c] = (d / p.full_scale).clamp(0.0, 1.0);
            }
        }
        let stimulation = centre_of_stimulation(&self.layout, &normalised, &status);
        Ok(ProcessedFrame {
            time: frame.time,
            seq: frame.seq,
            status,
            deficit,
            normalised,
            touched,
            stimulation,
        })
    }
}

/// Eq. (9): y_c = f_y⁻¹ Σ f_i y_i over the sensors of the y fingers, z_c likewise over the z fingers.
/// Excluded channels do not vote. A coordinate whose fingers feel nothing is 0 (no evidence to move on that
/// axis); when no channel at all is touched the answer is [`Stimulation::NoContact`].
pub fn centre_of_stimulation(
    layout: &SensorLayout,
    normalised: &[f64],
    status: &[ChannelStatus],
) -> Stimulation {
    let (mut f_y, mut f_z, mut sy, mut sz, mut sx) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for s in &layout.sensors {
        let ok = status.get(s.channel).is_none_or(|st| st.is_ok());
        let f = normalised.get(s.channel).copied().unwrap_or(0.0);
        if !ok || f.is_nan() || f <= 0.0 {
            continue;
        }
        sx += f * s.position[0];
        match s.axis {
            FingerAxis::Y => {
                f_y += f;
                sy += f * s.position[1];
            }
            FingerAxis::Z => {
                f_z += f;
                sz += f * s.position[2];
            }
        }
    }
    if f_y <= 0.0 && f_z <= 0.0 {
        return Stimulation::NoContact;
    }
    Stimulation::Contact(Centre {
        y_c: if f_y > 0.0 { sy / f_y } else { 0.0 },
        z_c: if f_z > 0.0 { sz / f_z } else { 0.0 },
        f_y,
        f_z,
        x_c: sx / (f_y + f_z),
    })
}

/// 1-based line of byte `offset` in `text`. Counts newline bytes instead of slicing the text, so an
/// offset inside a multi-byte character (a parser's span may point anywhere) cannot panic, and an
/// offset at the start of a line names that line (slicing and `lines()` named the one before).
fn line_at(text: &str, offset: usize) -> usize {
    let end = offset.min(text.len());
    1 + text.as_bytes()[..end].iter().filter(|b| **b == b'\n').count()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_at_is_safe_inside_a_multi_byte_character() {
        let text = "a = 1\n\u{e9}\u{1F600} = 2\n";
        // Byte 7 is inside 'é' (bytes 6..8), byte 9 inside the emoji (bytes 8..12).
        assert!(!text.is_char_boundary(7) && !text.is_char_boundary(9));
        assert_eq!(line_at(text, 7), 2);
        assert_eq!(line_at(text, 9), 2);
        assert_eq!(line_at(text, 6), 2, "an offset at a line's start names that line");
        assert_eq!(line_at(text, 0), 1);
        assert_eq!(line_at(text, 5), 1);
        assert_eq!(line_at(text, 1000), 3, "past the end: the last line");
    }

    /// A layout whose TOML error sits right at a multi-byte character that starts a line: the error names
    /// the file and that line (the line before, and a possible slice panic, before the fix).
    #[test]
    fn a_toml_error_at_a_multi_byte_character_names_its_line() {
        let text = format!("{}\n\u{e9}\u{1F600} = 1\n", DEFAULT_LAYOUT_TOML);
        let line = text.lines().count();
        match SensorLayout::parse(&text, "bad.toml") {
            Err(TactileError::Layout { path, field, .. }) => {
                assert_eq!(path, "bad.toml");
                assert_eq!(field, format!("line {line}"));
            }
            other => panic!("expected a layout error, got {other:?}"),
        }
    }

    fn frame(seq: u64, filtered: Vec<f64>) -> TactileFrame {
        TactileFrame {
            time: seq as f64 * 0.01,
            seq,
            filtered,
            baseline: None,
        }
    }

    /// A processor warmed up on a few untouched frames with a little alternating noise.
    fn warmed() -> (TactileProcessor, u64) {
        let mut p = TactileProcessor::new(SensorLayout::default_layout());
        for s in 0..10 {
            let f: Vec<f64> = (0..12).map(|c| 600.0 + c as f64 + (s % 2) as f64).collect();
            let out = p.process(&frame(s, f)).unwrap();
            assert!(out.trusted());
            assert_eq!(out.stimulation, Stimulation::NoContact);
        }
        (p, 10)
    }

    fn touch(p: &mut TactileProcessor, seq: u64, presses: &[(usize, f64)]) -> ProcessedFrame {
        let mut f: Vec<f64> = (0..12).map(|c| 600.0 + c as f64).collect();
        for &(c, d) in presses {
            f[c] -= d;
        }
        p.process(&frame(seq, f)).unwrap()
    }

    #[test]
    fn default_layout_parses() {
        let l = SensorLayout::parse(DEFAULT_LAYOUT_TOML, DEFAULT_LAYOUT_PATH).unwrap();
        assert_eq!(l.sensors.len(), 12);
        for (c, s) in l.sensors.iter().enumerate() {
            assert_eq!(s.channel, c);
        }
    }

    fn contact(out: &ProcessedFrame) -> Centre {
        match out.stimulation {
            Stimulation::Contact(c) => c,
            Stimulation::NoContact => panic!("no contact in {out:?}"),
        }
    }

    /// Fig. 4, left and middle: a light touch and a stronger touch on one sensor both put the centre at
    /// that sensor; the stronger one has the larger total.
    #[test]
    fn one_sensor_light_and_strong_touch() {
        let layout = SensorLayout::default_layout();
        let c = layout
            .sensors
            .iter()
            .find(|s| s.axis == FingerAxis::Y && s.position[1] > 0.0)
            .unwrap()
            .channel;
        let (mut p, seq) = warmed();
        let light = contact(&touch(&mut p, seq, &[(c, 20.0)]));
        let strong = contact(&touch(&mut p, seq + 1, &[(c, 90.0)]));
        let y = layout.sensors[c].position[1];
        assert!((light.y_c - y).abs() < 1e-12 && (strong.y_c - y).abs() < 1e-12);
        assert_eq!((light.z_c, strong.z_c), (0.0, 0.0));
        assert!(strong.total() > 3.0 * light.total(), "{light:?} {strong:?}");
    }

    /// Fig. 4, right: two touches at once put the centre between the sensors, nearer the stronger one.
    #[test]
    fn two_touches_weighted_between() {
        let layout = SensorLayout::default_layout();
        let y_sensors: Vec<&SensorSpec> = layout
            .sensors
            .iter()
            .filter(|s| s.axis == FingerAxis::Y)
            .collect();
        let a = y_sensors.iter().find(|s| s.position[1] > 0.0).unwrap();
        let b = y_sensors.iter().find(|s| s.position[1] < 0.0).unwrap();
        let (mut p, seq) = warmed();
        let out = contact(&touch(&mut p, seq, &[(a.channel, 90.0), (b.channel, 30.0)]));
        let expect = (0.75 * a.position[1] + 0.25 * b.position[1]) / 1.0;
        // Within 0.2 mm: the warm-up's alternating count leaves the baselines a fraction of a count off.
        assert!((out.y_c - expect).abs() < 2e-4, "{out:?} vs {expect}");
        assert!(out.y_c > 0.0 && out.y_c < a.position[1]);
        // A touch on a z finger moves only z_c.
        let zs = layout
            .sensors
            .iter()
            .find(|s| s.axis == FingerAxis::Z && s.position[2] > 0.0)
            .unwrap();
        let out = contact(&touch(&mut p, seq + 1, &[(zs.channel, 60.0)]));
        assert_eq!(out.y_c, 0.0);
        assert!((out.z_c - zs.position[2]).abs() < 1e-12);
    }

    #[test]
    fn baseline_tracks_drift_but_freezes_under_touch() {
        let (mut p, mut seq) = warmed();
        // Slow upward drift of 20 counts over 30 s on channel 0 with nothing touching: followed.
        for k in 0..3000 {
            let mut f: Vec<f64> = (0..12).map(|c| 600.0 + c as f64 + (k % 2) as f64).collect();
            f[0] += 20.0 * (k as f64 / 3000.0);
            let out = p.process(&frame(seq, f)).unwrap();
            assert!(!out.touched[0], "drift must not look like a touch");
            seq += 1;
        }
        let b0 = p.baselines()[0].unwrap();
        assert!(b0 > 615.0, "baseline {b0}");
        // A long touch: the baseline does not move, the touch stays a touch.
        for k in 0..500 {
            let mut f: Vec<f64> = (0..12).map(|c| 600.0 + c as f64 + (k % 2) as f64).collect();
            f[0] = b0 - 50.0 + (k % 3) as f64;
            let out = p.process(&frame(seq, f)).unwrap();
            assert!(out.touched[0]);
            seq += 1;
        }
        assert_eq!(p.baselines()[0].unwrap(), b0);
    }

    #[test]
    fn hysteresis_between_touch_and_release() {
        let (mut p, seq) = warmed();
        assert!(!touch(&mut p, seq, &[(3, 10.0)]).touched[3]); // below touch threshold 12
        assert!(touch(&mut p, seq + 1, &[(3, 14.0)]).touched[3]);
        assert!(touch(&mut p, seq + 2, &[(3, 8.0)]).touched[3]); // above release 6: still held
        assert!(!touch(&mut p, seq + 3, &[(3, 4.0)]).touched[3]);
    }

    #[test]
    fn wrong_channel_count_is_an_error_that_changes_nothing() {
        let (mut p, seq) = warmed();
        let before = p.baselines();
        let e = p.process(&frame(seq, vec![600.0; 11])).unwrap_err();
        assert_eq!(
            e,
            TactileError::ChannelCount {
                seq,
                got: 11,
                expected: 12
            }
        );
        assert!(e.to_string().contains("11 channels, expected 12"));
        assert_eq!(p.baselines(), before);
        let mut bad = frame(seq, vec![600.0; 12]);
        bad.baseline = Some(vec![600.0; 13]);
        assert!(matches!(
            p.process(&bad),
            Err(TactileError::BaselineCount { got: 13, .. })
        ));
    }

    #[test]
    fn nan_and_saturated_channels_are_excluded_and_named() {
        let (mut p, seq) = warmed();
        let layout = p.layout().clone();
        let mut f: Vec<f64> = (0..12).map(|c| 600.0 + c as f64).collect();
        f[2] = f64::NAN;
        f[5] = 1023.0;
        f[7] = 0.0;
        f[9] = f64::INFINITY;
        f[1] -= 80.0; // a real touch elsewhere
        let out = p.process(&frame(seq, f)).unwrap();
        assert!(!out.trusted());
        assert_eq!(out.excluded(), vec![2, 5, 7, 9]);
        assert_eq!(out.status[5], ChannelStatus::Saturated { value: 1023.0 });
        assert_eq!(out.normalised[2], 0.0);
        let why = out.distrust_reason(&layout).unwrap();
        assert!(
            why.contains("channel 2") && why.contains("saturated at 1023"),
            "{why}"
        );
        // A saturated touch-like reading must not vote in eq. 9.
        assert_eq!(out.normalised[7], 0.0);
    }

    #[test]
    fn stuck_channel_becomes_dead() {
        let mut p = TactileProcessor::new(SensorLayout::default_layout());
        let mut last = None;
        for s in 0..60u64 {
            let mut f: Vec<f64> = (0..12).map(|c| 600.0 + c as f64 + (s % 3) as f64).collect();
            f[4] = 512.0;
            last = Some(p.process(&frame(s, f)).unwrap());
        }
        let out = last.unwrap();
        assert!(
            matches!(out.status[4], ChannelStatus::Dead { value, frames } if value == 512.0 && frames >= 50)
        );
        assert_eq!(out.excluded(), vec![4]);
    }

    #[test]
    fn layout_errors_name_file_and_field() {
        let e = SensorLayout::parse("[[sensor]]\nchannel = 0\n", "my.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("my.toml:"), "{e}");
        let dup = DEFAULT_LAYOUT_TOML.replacen("channel = 1\n", "channel = 0\n", 1);
        let e = SensorLayout::parse(&dup, "g.toml").unwrap_err().to_string();
        assert!(e.contains("g.toml") && e.contains("listed twice"), "{e}");
        let e = SensorLayout::parse("[processing]\nfull_scale = -1\n", "p.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("processing.full_scale"), "{e}");
        let e = SensorLayout::parse("[processing]\nfull_scal = 3\n", "p.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("p.toml") && e.contains("full_scal"), "{e}");
        let e = SensorLayout::load(Path::new("/nonexistent/layout.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/layout.toml"), "{e}");
    }
}
