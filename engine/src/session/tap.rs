//! Recording taps: thin decorators placed directly around each device (under the safety decorators), so
//! the recording holds every answer the devices gave (each arm read, including the safety decorators'
//! own reads) and every command the devices received. A replay puts the replayed devices in the same
//! place and serves the same answers in the same order, which is what makes a replay of a simulated
//! session reproduce its commands exactly.
//!
//! A tap costs one relaxed atomic load per call while no recorder is installed.

use crate::clock::Clock;
use crate::devices::{
    Arm, ArmState, CameraObservation, CameraStatus, DeviceError, Frame, Gripper, GripperCommand,
    GripperState, LinkState, Sighting, Tactile, TactileFrame, TargetCamera,
};
use crate::joints::JointAngles;
use serde_json::{json, Value};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};

/// Streams that the taps feed. Events carrying the same data (`Event::Arm`, `Event::Detections` ...)
/// are not recorded a second time while a tap is installed.
pub const TAP_STREAMS: [&str; 6] = [
    "joint_readings",
    "joint_commands",
    "detections",
    "camera",
    "tactile",
    "pump",
];

/// At most one camera frame per this many seconds goes into the recording (a raw VGA frame is 900 KiB).
pub const FRAME_PERIOD: f64 = 1.0;

/// One tapped device call, waiting for the engine to hand it to the recorder.
#[derive(Debug, Clone)]
pub struct TapEntry {
    pub stream: &'static str,
    pub time: f64,
    pub message: Value,
}

#[derive(Default)]
struct TapShared {
    active: AtomicBool,
    /// The session format whose rounding the taps apply (0 = the newest, see
    /// [`super::record::FORMAT_VERSION`]): a rerun of an older session rounds as that session did, so
    /// its reruns stay exact. Format 1 kept every value as the devices gave it; format 2 put encoder
    /// angles on the [`ENCODER_STEP`] grid; format 3 also joint targets (on the same grid) and camera
    /// poses (see [`quantize_observation`]).
    format: AtomicU32,
    entries: Mutex<Vec<TapEntry>>,
}

/// The shared sink of the device taps. Cloning shares it.
#[derive(Clone)]
pub struct Tap {
    shared: Arc<TapShared>,
    clock: Arc<dyn Clock>,
}

impl Tap {
    pub fn new(clock: Arc<dyn Clock>) -> Tap {
        Tap {
            shared: Arc::new(TapShared::default()),
            clock,
        }
    }

    /// Start or stop collecting (the engine does this when a recorder is installed or removed).
    pub fn set_active(&self, active: bool) {
        self.shared.active.store(active, Ordering::Relaxed);
        if !active {
            self.drain();
        }
    }

    pub fn is_active(&self) -> bool {
        self.shared.active.load(Ordering::Relaxed)
    }

    /// Round as session format `format` did (for rerunning an older session, so its rerun stays exact).
    pub fn set_format(&self, format: u32) {
        self.shared.format.store(format, Ordering::Relaxed);
    }

    /// True when the session format the taps write rounds as format `format` or a later one does.
    fn rounds_as(&self, format: u32) -> bool {
        match self.shared.format.load(Ordering::Relaxed) {
            0 => true,
            f => f >= format,
        }
    }

    /// Everything tapped since the last drain, in call order.
    pub fn drain(&self) -> Vec<TapEntry> {
        match self.shared.entries.lock() {
            Ok(mut e) => std::mem::take(&mut *e),
            // A panicking holder cannot leave the Vec half-updated (push and take are atomic for it).
            Err(poisoned) => std::mem::take(&mut *poisoned.into_inner()),
        }
    }

    fn push(&self, stream: &'static str, time: f64, message: Value) {
        let mut e = match self.shared.entries.lock() {
            Ok(e) => e,
            Err(poisoned) => poisoned.into_inner(),
        };
        e.push(TapEntry {
            stream,
            time,
            message,
        });
    }

    fn now(&self) -> f64 {
        self.clock.now()
    }

    pub fn arm(&self, inner: Box<dyn Arm>) -> Box<dyn Arm> {
        Box::new(TappedArm {
            inner,
            tap: self.clone(),
        })
    }
    pub fn camera(&self, inner: Box<dyn TargetCamera>) -> Box<dyn TargetCamera> {
        Box::new(TappedCamera {
            inner,
            tap: self.clone(),
            last_frame: f64::NEG_INFINITY,
        })
    }
    pub fn tactile(&self, inner: Box<dyn Tactile>) -> Box<dyn Tactile> {
        Box::new(TappedTactile {
            inner,
            tap: self.clone(),
        })
    }
    pub fn gripper(&self, inner: Box<dyn Gripper>) -> Box<dyn Gripper> {
        Box::new(TappedGripper {
            inner,
            tap: self.clone(),
        })
    }
}

/// A device error as recorded: its kind and text, so a replay returns the same kind.
pub fn error_json(e: &DeviceError) -> Value {
    let (kind, device) = match e {
        DeviceError::Disconnected { device, .. } => ("disconnected", device),
        DeviceError::Timeout { device, .. } => ("timeout", device),
        DeviceError::Refused { device, .. } => ("refused", device),
        DeviceError::BadData { device, .. } => ("bad_data", device),
        DeviceError::EStopLatched { device } => ("estop_latched", device),
        DeviceError::Failed { device, .. } => ("failed", device),
    };
    json!({"error": e.to_string(), "error_kind": kind, "device": device})
}

/// The device error a recorded message carries, if any.
pub fn error_from_json(m: &Value) -> Option<DeviceError> {
    let text = m.get("error")?.as_str()?.to_string();
    let device = m
        .get("device")
        .and_then(|d| d.as_str())
        .unwrap_or("replay")
        .to_string();
    let kind = m.get("error_kind").and_then(|k| k.as_str()).unwrap_or("failed");
    // The text already names the device; keep it whole as the reason of the matching kind.
    Some(match kind {
        "disconnected" => DeviceError::Disconnected {
            device,
            reason: format!("(recorded) {text}"),
        },
        "timeout" => DeviceError::Timeout { device, after_ms: 0 },
        "refused" => DeviceError::Refused {
            device,
            reason: format!("(recorded) {text}"),
        },
        "bad_data" => DeviceError::BadData {
            device,
            reason: format!("(recorded) {text}"),
        },
        "estop_latched" => DeviceError::EStopLatched { device },
        _ => DeviceError::Failed {
            device,
            reason: format!("(recorded) {text}"),
        },
    })
}

fn with_error(mut base: Value, e: &DeviceError) -> Value {
    if let (Some(b), Value::Object(err)) = (base.as_object_mut(), error_json(e)) {
        b.extend(err);
    }
    base
}

/// Every read is recorded, repeats included: a replay serves the recorded answers in call order, and
/// dropping a repeat would shift every later answer made at the same clock time.
struct TappedArm {
    inner: Box<dyn Arm>,
    tap: Tap,
}

/// Encoder angles are recorded, and handed on, in steps of this many radians (0.1 mrad). NAO's joint
/// encoders resolve 12 bits per turn (1.5 mrad) and the simulator's encoder noise is 1 mrad, so the
/// step is at least ten times finer than anything the reading can tell; full f64 digits of that noise
/// were the largest part of a session (issue #5). While recording, the tapped arm hands the engine the
/// reading exactly as recorded, so a replay, serving the recorded reading, reproduces the run's
/// commands exactly.
pub const ENCODER_STEP: f64 = 1e-4;

/// `x` on the [`ENCODER_STEP`] grid, as the f64 nearest to a decimal with 4 places: n / 10^4 is
/// correctly rounded, so it prints as that short decimal and parses back to the same bits.
pub fn quantize_angle(x: f64) -> f64 {
    // 10^4 steps per radian, an exact f64 (1 / ENCODER_STEP is not guaranteed to be).
    const STEPS_PER_RAD: f64 = 10_000.0;
    if x.is_finite() {
        (x * STEPS_PER_RAD).round() / STEPS_PER_RAD
    } else {
        x
    }
}

/// Joint targets on the [`ENCODER_STEP`] grid (format 3): what the arm is sent while a session is
/// recorded. A 0.05 mrad change is 30 times below what NAO's encoders resolve; the exact f64 targets
/// of the CPG were, after the message index, the largest part of a session. The rerun rounds its own
/// targets the same way (the same function on the same f64s), so it still compares bit for bit.
pub fn quantize_target(mut t: JointAngles) -> JointAngles {
    for v in t.0.iter_mut() {
        *v = quantize_angle(*v);
    }
    t
}

/// Camera poses on a grid of 10 µm and 10 µrad and reprojection errors at 0.001 px (format 3): a
/// marker pose from one image is good to about a millimetre; full f64 digits of its noise were most
/// of the `detections` stream. While recording, the tapped camera hands the engine the observation as
/// recorded, so reruns stay exact.
pub fn quantize_observation(mut o: CameraObservation) -> CameraObservation {
    fn round(x: f64, steps: f64) -> f64 {
        if x.is_finite() {
            (x * steps).round() / steps
        } else {
            x
        }
    }
    for c in o.cubes.iter_mut() {
        for p in std::iter::once(&mut c.pose).chain(c.alternative.as_mut()) {
            for v in p.position.iter_mut().chain(p.rotvec.iter_mut()) {
                *v = round(*v, 1e5);
            }
        }
        c.reprojection_px = round(c.reprojection_px, 1e3);
        // Display only: a tenth of a pixel is finer than a terminal cell.
        if let Some(b) = c.image_box.as_mut() {
            for v in b.iter_mut() {
                *v = round(*v, 10.0);
            }
        }
    }
    o
}

/// A reading with its encoder angles on the [`ENCODER_STEP`] grid (the last command and the stiffness
/// are what the engine sent: kept exactly).
pub fn quantize_reading(mut s: ArmState) -> ArmState {
    for v in s.measured.0.iter_mut() {
        *v = quantize_angle(*v);
    }
    s
}

impl Arm for TappedArm {
    fn read(&mut self) -> Result<ArmState, DeviceError> {
        let mut r = self.inner.read();
        if self.tap.is_active() {
            if let Ok(s) = &mut r {
                if self.tap.rounds_as(2) {
                    *s = quantize_reading(*s);
                }
            }
            let now = self.tap.now();
            match &r {
                Ok(s) => self
                    .tap
                    .push("joint_readings", now, json!({"time": now, "reading": s})),
                Err(e) => self
                    .tap
                    .push("joint_readings", now, with_error(json!({"time": now}), e)),
            }
        }
        r
    }
    fn command(&mut self, target: &JointAngles) -> Result<(), DeviceError> {
        let rounded;
        let target = if self.tap.is_active() && self.tap.rounds_as(3) {
            rounded = quantize_target(*target);
            &rounded
        } else {
            target
        };
        let r = self.inner.command(target);
        if self.tap.is_active() {
            let now = self.tap.now();
            let m = json!({"time": now, "target": target});
            let m = match &r {
                Ok(()) => m,
                Err(e) => with_error(m, e),
            };
            self.tap.push("joint_commands", now, m);
        }
        r
    }
    fn set_stiffness(&mut self, stiffness: f64) -> Result<(), DeviceError> {
        let r = self.inner.set_stiffness(stiffness);
        if self.tap.is_active() {
            let now = self.tap.now();
            let m = json!({"time": now, "stiffness": stiffness});
            let m = match &r {
                Ok(()) => m,
                Err(e) => with_error(m, e),
            };
            self.tap.push("joint_commands", now, m);
        }
        r
    }
    fn control_period(&self) -> f64 {
        self.inner.control_period()
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
    fn link(&self) -> LinkState {
        self.inner.link()
    }
}

struct TappedCamera {
    inner: Box<dyn TargetCamera>,
    tap: Tap,
    last_frame: f64,
}

/// A frame as foxglove.RawImage (JSON encoding: `data` in base64).
pub fn raw_image_json(time: f64, frame: &Frame) -> Value {
    json!({
        "timestamp": super::schemas::foxglove_stamp(time),
        "frame_id": "camera",
        "width": frame.width,
        "height": frame.height,
        "encoding": "rgb8",
        "step": frame.width * 3,
        "data": base64(&frame.rgb),
    })
}

fn observation_json(now: f64, o: &CameraObservation) -> Value {
    json!({"time": now, "observation_time": o.time, "cubes": o.cubes, "has_frame": o.frame.is_some()})
}

impl TappedCamera {
    /// Record one answer the camera gave (an observation, "no image yet", or an error) and hand it on
    /// as recorded.
    fn tapped(&mut self, r: Result<Sighting, DeviceError>) -> Result<Sighting, DeviceError> {
        if !self.tap.is_active() {
            return r;
        }
        let r = if self.tap.rounds_as(3) {
            r.map(|s| match s {
                Sighting::Seen(o) => Sighting::Seen(quantize_observation(o)),
                other => other,
            })
        } else {
            r
        };
        let now = self.tap.now();
        match &r {
            Ok(Sighting::Seen(o)) => {
                self.tap.push("detections", now, observation_json(now, o));
                if let Some(f) = &o.frame {
                    if now - self.last_frame >= FRAME_PERIOD {
                        self.last_frame = now;
                        self.tap.push("camera", now, raw_image_json(o.time, f));
                    }
                }
            }
            // A live camera with no image taken late enough yet: a replay must answer the same.
            Ok(Sighting::NotYet { newest }) => self.tap.push(
                "detections",
                now,
                json!({"time": now, "not_yet": true, "newest_time": newest}),
            ),
            Err(e) => self
                .tap
                .push("detections", now, with_error(json!({"time": now}), e)),
        }
        r
    }
}

impl TargetCamera for TappedCamera {
    fn observe(&mut self) -> Result<CameraObservation, DeviceError> {
        let r = self.inner.observe().map(Sighting::Seen);
        match self.tapped(r)? {
            Sighting::Seen(o) => Ok(o),
            // observe() always answers with an observation; tapped() only rounds it.
            Sighting::NotYet { .. } => Err(DeviceError::Failed {
                device: self.inner.describe(),
                reason: "the camera answered `not yet` to a request for its newest image".into(),
            }),
        }
    }
    fn observe_since(&mut self, not_before: f64) -> Result<Sighting, DeviceError> {
        let r = self.inner.observe_since(not_before);
        self.tapped(r)
    }
    fn status(&self) -> CameraStatus {
        self.inner.status()
    }
    fn watches_arm(&self) -> bool {
        self.inner.watches_arm()
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
}

struct TappedTactile {
    inner: Box<dyn Tactile>,
    tap: Tap,
}

/// Counts normalised to the board's baseline: 0 untouched, growing as a touch lowers the count. None
/// when the board reports no baseline (the tactile processing then keeps its own; see its events).
/// Rounded to 4 decimals: the recording keeps the exact counts in `frame` (which a replay serves), and
/// one count is more than 1e-3 of a baseline below 1,000 counts, so 1e-4 shows every count.
pub fn normalised(frame: &TactileFrame) -> Option<Vec<f64>> {
    let b = frame.baseline.as_ref()?;
    Some(
        frame
            .filtered
            .iter()
            .zip(b)
            .map(|(f, b)| {
                if *b > 0.0 {
                    ((b - f) / b * 1e4).round() / 1e4
                } else {
                    0.0
                }
            })
            .collect(),
    )
}

impl Tactile for TappedTactile {
    fn read(&mut self) -> Result<TactileFrame, DeviceError> {
        let r = self.inner.read();
        if self.tap.is_active() {
            let now = self.tap.now();
            match &r {
                Ok(f) => self.tap.push(
                    "tactile",
                    now,
                    json!({"time": now, "frame": f, "normalised": normalised(f)}),
                ),
                Err(e) => self.tap.push("tactile", now, with_error(json!({"time": now}), e)),
            }
        }
        r
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
    fn present(&self) -> bool {
        self.inner.present()
    }
}

struct TappedGripper {
    inner: Box<dyn Gripper>,
    tap: Tap,
}

impl Gripper for TappedGripper {
    fn command(&mut self, cmd: GripperCommand) -> Result<(), DeviceError> {
        let r = self.inner.command(cmd);
        if self.tap.is_active() {
            let now = self.tap.now();
            let m = json!({"time": now, "command": cmd});
            let m = match &r {
                Ok(()) => m,
                Err(e) => with_error(m, e),
            };
            self.tap.push("pump", now, m);
        }
        r
    }
    fn state(&mut self) -> Result<GripperState, DeviceError> {
        let r = self.inner.state();
        if self.tap.is_active() {
            let now = self.tap.now();
            match &r {
                Ok(s) => self.tap.push("pump", now, json!({"time": now, "state": s})),
                Err(e) => self.tap.push("pump", now, with_error(json!({"time": now}), e)),
            }
        }
        r
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
    fn present(&self) -> bool {
        self.inner.present()
    }
}

/// Standard base64 with padding (RFC 4648), for image bytes in JSON messages.
pub fn base64(bytes: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        let idx = [(n >> 18) & 63, (n >> 12) & 63, (n >> 6) & 63, n & 63];
        out.push(T[idx[0] as usize] as char);
        out.push(T[idx[1] as usize] as char);
        out.push(if c.len() > 1 {
            T[idx[2] as usize] as char
        } else {
            '='
        });
        out.push(if c.len() > 2 {
            T[idx[3] as usize] as char
        } else {
            '='
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (i, o) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(i.as_bytes()), o);
        }
    }

    #[test]
    fn device_errors_round_trip_by_kind() {
        let e = DeviceError::Disconnected {
            device: "nao".into(),
            reason: "socket closed".into(),
        };
        let back = error_from_json(&error_json(&e)).unwrap();
        assert!(back.is_link_loss());
        assert!(back.to_string().contains("socket closed"), "{back}");
    }
}
