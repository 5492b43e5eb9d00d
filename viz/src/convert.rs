//! The recorded streams (the engine's JSON messages) as Foxglove's well-known schemas: one
//! [`Converter`] per session or live server, fed every message in order. It keeps the little state the
//! views need (the last arm reading, the cubes seen, the last tactile colours, the camera registration)
//! and rate-limits what it derives, so the derived channels stay a small part of a session.

use crate::frames::{self, Registration};
use crate::image::{self, CameraIntrinsics};
use crate::scene;
use foxglove::messages::{FrameTransform, FrameTransforms, Quaternion, SceneUpdate, Timestamp, Vector3};
use foxglove::Encode;
use nalgebra::{Isometry3, Vector3 as V3};
use serde_json::Value;
use softgrasp_engine::session::record::{DerivedChannel, DerivedMessage, Deriver};
use softgrasp_hal::joints::JointAngles;
use std::collections::{BTreeSet, HashMap};
use std::sync::Arc;

pub const TOPIC_TF: &str = "/tf";
/// The arm and the cubes: sent when a cube appears and every [`VizConfig::scene_period`].
pub const TOPIC_SCENE: &str = "/scene";
/// The tactile patches alone (a SceneUpdate of one entity), so a viewer that seeks gets the arm and
/// cubes from the last `/scene` message and the patches from the last of these.
pub const TOPIC_TACTILE: &str = "/scene/tactile";
pub const TOPIC_IMAGE: &str = "/camera/image";
pub const TOPIC_ANNOTATIONS: &str = "/camera/annotations";
pub const TOPIC_CALIBRATION: &str = "/camera/calibration";

/// What the views are drawn with, and how often they are derived.
#[derive(Debug, Clone)]
pub struct VizConfig {
    /// Seconds between arm transforms while the arm moves, and between a moving cube's transforms.
    /// Sessions: 0.2 (Foxglove's 3D panel interpolates between stamped transforms; 10 Hz would take the
    /// 1-hour session over its 100 MiB goal); live: 1/30.
    pub transform_period: f64,
    /// Seconds between transforms of a still arm or cube (a viewer that seeks into the file finds
    /// every frame within this).
    pub refresh_period: f64,
    /// Seconds between repeats of the unchanged scene (arm, cubes, tactile patches). Foxglove backfills
    /// the last message of each topic on a seek; the repeat is for readers that do not. Every repeat
    /// lands in a chunk of its own (1 s chunks compress apart), so it is rare: at 1 s it cost 3 MiB/h.
    pub scene_period: f64,
    /// Seconds between tactile patch updates (only when a colour changed).
    pub tactile_period: f64,
    /// Edge of the cubes, metres.
    pub cube_edge: f64,
    /// The hand cube's centre in the hand frame (the registration's assumption), metres.
    pub cube_offset: [f64; 3],
    /// The gripper centre in the hand frame, metres.
    pub gripper_centre: [f64; 3],
    /// The tactile electrodes in the gripper frame, index = channel, metres.
    pub sensors: Vec<[f64; 3]>,
    /// The camera's intrinsics, when known: foxglove.CameraCalibration beside every image.
    pub intrinsics: Option<CameraIntrinsics>,
    pub jpeg_quality: u8,
}

impl Default for VizConfig {
    fn default() -> Self {
        VizConfig {
            transform_period: 0.2,
            refresh_period: 1.0,
            scene_period: 10.0,
            tactile_period: 0.1,
            cube_edge: 0.06,
            cube_offset: softgrasp_body::kinematics::DEFAULT_CUBE_OFFSET,
            gripper_centre: softgrasp_body::kinematics::DEFAULT_GRIPPER_CENTRE,
            sensors: Vec::new(),
            intrinsics: None,
            jpeg_quality: 75,
        }
    }
}

/// `N` numbers from a JSON array, or None.
pub fn numbers<const N: usize>(v: Option<&Value>) -> Option<[f64; N]> {
    let a = v?.as_array()?;
    if a.len() != N {
        return None;
    }
    let mut out = [0.0; N];
    for (o, x) in out.iter_mut().zip(a) {
        *o = x.as_f64()?;
    }
    Some(out)
}

/// True when `period` seconds have passed since `last`: a microsecond early counts (clock times are sums
/// of control periods, so 0.1 s after 0.3 may be 0.39999999999999997).
fn elapsed(now: f64, last: f64, period: f64) -> bool {
    now - last >= period - 1e-6
}

/// On a 2^-16 grid (15 um, 30 urad as a quaternion component): finer than the camera or the encoders
/// resolve and than a 3D view shows, and the zero low mantissa bits let zstd compress the protobuf
/// doubles (measured: docs/PERFORMANCE.md "Sessions with the Foxglove channels").
fn grid(x: f64) -> f64 {
    const STEPS: f64 = 65_536.0;
    (x * STEPS).round() / STEPS
}

fn transform(parent: &str, child: &str, t: &Isometry3<f64>, stamp: Option<Timestamp>) -> FrameTransform {
    let v = t.translation.vector;
    let q = t.rotation.quaternion();
    FrameTransform {
        timestamp: stamp,
        parent_frame_id: parent.to_string(),
        child_frame_id: child.to_string(),
        translation: Some(Vector3 {
            x: grid(v.x),
            y: grid(v.y),
            z: grid(v.z),
        }),
        rotation: Some(Quaternion {
            x: grid(q.i),
            y: grid(q.j),
            z: grid(q.k),
            w: grid(q.w),
        }),
    }
}

/// The channel of a well-known schema `T` on `topic`.
pub fn channel_of<T: Encode>(topic: &str) -> Arc<DerivedChannel> {
    let (schema_name, schema_encoding, schema_data) = match T::get_schema() {
        Some(s) => (s.name, s.encoding, s.data.into_owned()),
        None => (String::new(), String::new(), Vec::new()),
    };
    Arc::new(DerivedChannel {
        topic: topic.to_string(),
        schema_name,
        schema_encoding,
        schema_data,
        message_encoding: T::get_message_encoding(),
    })
}

struct Channels {
    tf: Arc<DerivedChannel>,
    scene: Arc<DerivedChannel>,
    tactile: Arc<DerivedChannel>,
    image: Arc<DerivedChannel>,
    annotations: Arc<DerivedChannel>,
    calibration: Arc<DerivedChannel>,
}

/// Arm readings closer than this (rad, any joint) count as a still arm: the reading can be paired with
/// a detection for the registration.
const STILL: f64 = 3e-3;
/// A moved arm: transforms are derived again (rad, any joint).
const MOVED: f64 = 1e-3;
/// A moved cube (metres, radians of its rotation vector): a still cube's noise is not re-sent.
const CUBE_MOVED: f64 = 1e-3;

pub struct Converter {
    cfg: VizConfig,
    ch: Channels,
    /// The last reading: time, angles, and whether the arm was still since the reading before.
    last_q: Option<(f64, JointAngles, bool)>,
    /// Angles and time of the last arm transforms.
    tf_q: Option<(f64, JointAngles)>,
    /// Per cube: time and pose (position, rotation vector) of its last transform.
    cube_tf: HashMap<u32, (f64, [f64; 3], [f64; 3])>,
    cubes_seen: BTreeSet<u32>,
    last_scene: f64,
    tactile_levels: Vec<u8>,
    last_tactile: f64,
    registration: Registration,
    /// The last detections message: the next camera frame's annotations.
    last_detections: Option<Value>,
    /// Messages that could not be converted (and why the last did), for the log.
    pub errors: u64,
    pub last_error: Option<String>,
}

impl Converter {
    pub fn new(cfg: VizConfig) -> Converter {
        use foxglove::messages::{CameraCalibration, CompressedImage, ImageAnnotations};
        Converter {
            ch: Channels {
                tf: channel_of::<FrameTransforms>(TOPIC_TF),
                scene: channel_of::<SceneUpdate>(TOPIC_SCENE),
                tactile: channel_of::<SceneUpdate>(TOPIC_TACTILE),
                image: channel_of::<CompressedImage>(TOPIC_IMAGE),
                annotations: channel_of::<ImageAnnotations>(TOPIC_ANNOTATIONS),
                calibration: channel_of::<CameraCalibration>(TOPIC_CALIBRATION),
            },
            tactile_levels: vec![0; cfg.sensors.len()],
            cfg,
            last_q: None,
            tf_q: None,
            cube_tf: HashMap::new(),
            cubes_seen: BTreeSet::new(),
            last_scene: f64::NEG_INFINITY,
            last_tactile: f64::NEG_INFINITY,
            registration: Registration::default(),
            last_detections: None,
            errors: 0,
            last_error: None,
        }
    }

    /// The display-only camera placement, once the hand cube was seen from enough arm poses.
    pub fn torso_from_camera(&self) -> Option<Isometry3<f64>> {
        self.registration.estimate()
    }

    fn push<T: Encode>(out: &mut Vec<DerivedMessage>, channel: &Arc<DerivedChannel>, time: f64, msg: &T) {
        let mut data = Vec::with_capacity(msg.encoded_len().unwrap_or(256));
        // Encoding into a Vec cannot run out of room (it grows), the one error prost reports.
        if msg.encode(&mut data).is_ok() {
            out.push(DerivedMessage {
                channel: channel.clone(),
                time,
                data,
            });
        }
    }

    fn arm_transforms(&mut self, time: f64, q: &JointAngles, out: &mut Vec<DerivedMessage>) {
        let stamp = Some(image::stamp(time));
        let mut msg = FrameTransforms {
            transforms: frames::arm_links(q, self.cfg.gripper_centre)
                .iter()
                .map(|(p, c, t)| transform(p, c, t, stamp))
                .collect(),
        };
        if let Some(t) = self.registration.estimate() {
            msg.transforms
                .push(transform(frames::TORSO, frames::CAMERA, &t, stamp));
        }
        Self::push(out, &self.ch.tf, time, &msg);
        self.tf_q = Some((time, *q));
    }

    fn on_reading(&mut self, time: f64, m: &Value, out: &mut Vec<DerivedMessage>) {
        // Tapped readings are {time, reading: ArmState}; untapped ones (no device taps) the ArmState.
        let reading = m.get("reading").unwrap_or(m);
        let Some(q) = numbers::<5>(reading.get("measured")).map(JointAngles) else {
            return;
        };
        let still = self
            .last_q
            .is_some_and(|(_, p, _)| p.0.iter().zip(q.0).all(|(a, b)| (a - b).abs() < STILL));
        self.last_q = Some((time, q, still));
        let due = match self.tf_q {
            None => true,
            Some((t, p)) => {
                let moved = p.0.iter().zip(q.0).any(|(a, b)| (a - b).abs() > MOVED);
                (moved && elapsed(time, t, self.cfg.transform_period))
                    || elapsed(time, t, self.cfg.refresh_period)
            }
        };
        if due {
            self.arm_transforms(time, &q, out);
        }
    }

    fn on_detections(&mut self, time: f64, m: &Value, out: &mut Vec<DerivedMessage>) {
        let Some(cubes) = m.get("cubes").and_then(|c| c.as_array()) else {
            return;
        };
        self.last_detections = Some(m.clone());
        let stamp = Some(image::stamp(time));
        let mut msg = FrameTransforms::default();
        let mut new_cube = false;
        let mut registered = false;
        for c in cubes {
            let Some(id) = c
                .get("id")
                .and_then(|i| i.as_u64())
                .and_then(|i| u32::try_from(i).ok())
            else {
                continue;
            };
            let pose = c.get("pose");
            let (Some(p), Some(r)) = (
                numbers::<3>(pose.and_then(|p| p.get("position"))),
                numbers::<3>(pose.and_then(|p| p.get("rotvec"))),
            ) else {
                continue;
            };
            new_cube |= self.cubes_seen.insert(id);
            if id == softgrasp_hal::devices::HAND_CUBE_ID {
                // Babbling and reaching look after the arm settled: the last reading is the pose seen.
                if let Some((tq, q, true)) = self.last_q {
                    if (time - tq).abs() < 0.1 {
                        let torso = frames::hand_cube_in_torso(&q, self.cfg.cube_offset);
                        registered |= self.registration.add(torso, V3::from(p));
                    }
                }
            }
            let due = match self.cube_tf.get(&id) {
                None => true,
                Some((last, lp, lr)) => {
                    let moved = lp
                        .iter()
                        .zip(p)
                        .chain(lr.iter().zip(r))
                        .any(|(a, b)| (a - b).abs() > CUBE_MOVED);
                    (moved && elapsed(time, *last, self.cfg.transform_period))
                        || elapsed(time, *last, self.cfg.refresh_period)
                }
            };
            if due {
                self.cube_tf.insert(id, (time, p, r));
                let t = frames::isometry(p, r);
                msg.transforms
                    .push(transform(frames::CAMERA, &frames::cube_frame(id), &t, stamp));
            }
        }
        if !msg.transforms.is_empty() {
            Self::push(out, &self.ch.tf, time, &msg);
        }
        if registered {
            // The camera moved in the torso frame: say so at once, with the arm where it is.
            if let Some((_, q, _)) = self.last_q {
                self.arm_transforms(time, &q, out);
            }
        }
        if new_cube {
            self.scene(time, out);
        }
    }

    fn on_tactile(&mut self, time: f64, m: &Value, out: &mut Vec<DerivedMessage>) {
        let Some(n) = m.get("normalised").and_then(|n| n.as_array()) else {
            return;
        };
        let levels: Vec<u8> = (0..self.cfg.sensors.len())
            .map(|c| scene::tactile_level(n.get(c).and_then(|x| x.as_f64()).unwrap_or(0.0)))
            .collect();
        if levels != self.tactile_levels && elapsed(time, self.last_tactile, self.cfg.tactile_period) {
            self.tactile_levels = levels;
            self.last_tactile = time;
            self.tactile_scene(time, out);
        }
    }

    fn tactile_scene(&mut self, time: f64, out: &mut Vec<DerivedMessage>) {
        if self.cfg.sensors.is_empty() {
            return;
        }
        let e = scene::tactile(&self.cfg.sensors, &self.tactile_levels, Some(image::stamp(time)));
        let update = SceneUpdate {
            deletions: vec![],
            entities: vec![e],
        };
        Self::push(out, &self.ch.tactile, time, &update);
    }

    fn on_camera(&mut self, time: f64, m: &Value, out: &mut Vec<DerivedMessage>) {
        match image::jpeg_from_raw(m, self.cfg.jpeg_quality) {
            Ok((img, w, h)) => {
                let stamp = img.timestamp;
                Self::push(out, &self.ch.image, time, &img);
                if let Some(d) = &self.last_detections {
                    Self::push(out, &self.ch.annotations, time, &image::annotations(d, stamp));
                }
                if let Some(i) = &self.cfg.intrinsics {
                    let mut i = i.clone();
                    (i.width, i.height) = (w, h);
                    Self::push(out, &self.ch.calibration, time, &image::calibration(&i, stamp));
                }
            }
            Err(e) => {
                self.errors += 1;
                self.last_error = Some(e.to_string());
            }
        }
    }

    /// The whole scene: arm and every cube seen so far on `/scene`, the patches on `/scene/tactile`.
    fn scene(&mut self, time: f64, out: &mut Vec<DerivedMessage>) {
        let stamp = Some(image::stamp(time));
        let mut entities = scene::arm(stamp);
        entities.extend(
            self.cubes_seen
                .iter()
                .map(|&id| scene::cube(id, self.cfg.cube_edge, stamp)),
        );
        self.tactile_scene(time, out);
        Self::push(
            out,
            &self.ch.scene,
            time,
            &SceneUpdate {
                deletions: vec![],
                entities,
            },
        );
        self.last_scene = time;
    }

    /// Everything derived from one message of `stream` at clock time `time`, appended to `out`.
    pub fn convert(&mut self, stream: &str, time: f64, m: &Value, out: &mut Vec<DerivedMessage>) {
        if elapsed(time, self.last_scene, self.cfg.scene_period) {
            self.scene(time, out);
        }
        match stream {
            "joint_readings" => self.on_reading(time, m, out),
            "detections" => self.on_detections(time, m, out),
            "tactile" => self.on_tactile(time, m, out),
            "camera" => self.on_camera(time, m, out),
            _ => {}
        }
    }
}

impl Deriver for Converter {
    fn derive(&mut self, stream: &str, time: f64, message: &Value, out: &mut Vec<DerivedMessage>) {
        self.convert(stream, time, message, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::messages::FrameTransforms;
    use prost::Message;
    use serde_json::json;

    fn reading(t: f64, q: [f64; 5]) -> Value {
        json!({"time": t, "reading": {"time": t, "measured": q, "commanded": q, "stiffness": 1.0}})
    }

    fn tf_of(out: &[DerivedMessage]) -> Vec<FrameTransforms> {
        out.iter()
            .filter(|m| m.channel.topic == TOPIC_TF)
            .map(|m| FrameTransforms::decode(m.data.as_slice()).unwrap())
            .collect()
    }

    #[test]
    fn arm_transforms_follow_a_moving_arm_at_the_set_rate_and_a_still_one_once_a_second() {
        let mut c = Converter::new(VizConfig::default());
        let mut out = Vec::new();
        // 2 s of a moving arm at 100 Hz, then 3 s still.
        for k in 0..500 {
            let t = k as f64 * 0.01;
            let a = if t < 2.0 { 0.3 * t } else { 0.6 };
            c.convert(
                "joint_readings",
                t,
                &reading(t, [a, -0.2, 0.5, 0.8, 0.0]),
                &mut out,
            );
        }
        let tf = tf_of(&out);
        // 5 Hz while moving (10), then one a second while still (3).
        assert!((11..=15).contains(&tf.len()), "{} transform messages", tf.len());
        let names: Vec<_> = tf[0]
            .transforms
            .iter()
            .map(|t| t.child_frame_id.as_str())
            .collect();
        assert_eq!(names, ["r_shoulder", "r_elbow", "r_wrist", "r_hand", "gripper"]);
        // The scene once at the start (the next repeat is due after 10 s).
        let scenes = out.iter().filter(|m| m.channel.topic == TOPIC_SCENE).count();
        assert_eq!(scenes, 1);
    }

    #[test]
    fn detections_become_camera_to_cube_transforms_and_new_cubes_enter_the_scene() {
        let mut c = Converter::new(VizConfig::default());
        let mut out = Vec::new();
        let det = json!({"time": 1.0, "cubes": [
            {"id": 0, "pose": {"position": [0.1, 0.0, 0.5], "rotvec": [0.0, 0.0, 0.5]}},
            {"id": 7, "pose": {"position": [0.2, 0.1, 0.6], "rotvec": [0.1, 0.0, 0.0]}},
            {"id": 3, "pose": {"position": "bad"}}]});
        c.convert("detections", 1.0, &det, &mut out);
        let tf = tf_of(&out);
        assert_eq!(tf.len(), 1);
        let t: Vec<_> = tf[0]
            .transforms
            .iter()
            .map(|t| (t.parent_frame_id.as_str(), t.child_frame_id.as_str()))
            .collect();
        assert_eq!(t, [("camera", "hand_cube"), ("camera", "cube_7")]);
        let z = tf[0].transforms[0].rotation.unwrap();
        assert!(
            (z.z - (0.25f64).sin()).abs() < 1e-5 && (z.w - (0.25f64).cos()).abs() < 1e-5,
            "{z:?}"
        );
        let scene: Vec<SceneUpdate> = out
            .iter()
            .filter(|m| m.channel.topic == TOPIC_SCENE)
            .map(|m| SceneUpdate::decode(m.data.as_slice()).unwrap())
            .collect();
        let ids: BTreeSet<&str> = scene
            .iter()
            .flat_map(|s| s.entities.iter().map(|e| e.id.as_str()))
            .collect();
        assert!(
            ids.contains("cube/0") && ids.contains("cube/7") && !ids.contains("cube/3"),
            "{ids:?}"
        );
    }

    #[test]
    fn a_pressed_electrode_recolours_its_patch_once_per_step() {
        let cfg = VizConfig {
            sensors: vec![[0.0; 3]; 12],
            ..VizConfig::default()
        };
        let mut c = Converter::new(cfg);
        let mut out = Vec::new();
        let mut n = vec![0.0; 12];
        c.convert("tactile", 0.0, &json!({"time": 0.0, "normalised": n}), &mut out);
        out.clear();
        n[4] = 0.9;
        c.convert("tactile", 0.5, &json!({"time": 0.5, "normalised": n}), &mut out);
        c.convert("tactile", 0.7, &json!({"time": 0.7, "normalised": n}), &mut out);
        let tactile: Vec<SceneUpdate> = out
            .iter()
            .filter(|m| m.channel.topic == TOPIC_TACTILE)
            .map(|m| SceneUpdate::decode(m.data.as_slice()).unwrap())
            .collect();
        assert_eq!(tactile.len(), 1, "one update for one change");
        let red = tactile[0].entities[0].cubes[4].color.unwrap().r;
        assert!(red > 0.8, "{red}");
    }
}
