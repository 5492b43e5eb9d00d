//! Tactile servoing (paper Sec. V.C): the centre of stimulation of eq. (9) becomes a translation of the
//! hand in the gripper (hand) frame, that translation becomes a new target pose of the hand cube in the
//! camera frame, and the learned inverse model and modulation nets turn it into one CPG action.
//!
//! # From the hand frame to the camera frame, with no calibration
//! The servo's translation is known in the gripper frame (the sensor layout's axes); the inverse model
//! wants a pose in the camera frame. The camera sees the hand cube's orientation R_cam_cube at every frame,
//! and the cube sits rigidly on the hand, so R_cam_gripper = R_cam_cube · R_cube_gripper, where
//! R_cube_gripper (and the gripper centre's position in the cube frame) is a fixed mechanical fact of the
//! hand assembly: how the cube was glued on, measured once on the hand itself (the `[mount]` table of
//! `config/gripper_layout.toml`). Neither the camera's placement nor the arm's kinematics enter, so moving
//! the camera or the robot needs nothing redone; that is what "no hand-eye calibration" asks. An error in
//! the mount of a few tens of degrees only turns each servo step a little, which the closed loop absorbs
//! (see the tests).
//!
//! # From a translation to joint changes
//! Δθ = IK(goal) - IK(observed hand pose), where goal = observed hand pose moved by the translation:
//! the inverse model is used differentially, so its generalisation error (the very error the servo
//! corrects) cancels to first order instead of being added to every step. The modulation nets then give
//! α for Δθ through the reach planner ([`crate::reach::plan`]).
//!
//! # The servo law
//! The step along each axis is `gain × f × c`, where c is the centre of stimulation on that axis (eq. 9)
//! and f its summed normalised reading (f_y, f_z; f_y + f_z for the depth x): the first moment Σ f_i y_i of
//! the readings. With a capacitive sensor the centre alone saturates at the finger's position as soon as
//! only one finger feels the object, whatever the offset; the strength says how far the object sits
//! from the centre, so the step shrinks as the object comes to the middle and the loop does not
//! overshoot.

use crate::pose::Pose;
use crate::tactile::{Centre, ProcessedFrame, SensorLayout, Stimulation};
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// How the gripper sits relative to the hand cube (a mechanical fact of the hand assembly).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Mount {
    /// The gripper centre (grasp point) in the hand cube's frame, metres.
    pub gripper_centre_in_cube: [f64; 3],
    /// Orientation of the gripper frame in the hand cube's frame, rotation vector, radians.
    pub gripper_rotvec_in_cube: [f64; 3],
}

impl Default for Mount {
    /// The simulator's default hand assembly (checked by a test against the simulator's hand mount).
    fn default() -> Self {
        Mount {
            gripper_centre_in_cube: DEFAULT_GRIPPER_CENTRE_IN_CUBE,
            gripper_rotvec_in_cube: DEFAULT_GRIPPER_ROTVEC_IN_CUBE,
        }
    }
}

/// See [`Mount::default`].
pub const DEFAULT_GRIPPER_CENTRE_IN_CUBE: [f64; 3] = [0.026871, 0.006015, -0.063771];
/// See [`Mount::default`].
pub const DEFAULT_GRIPPER_ROTVEC_IN_CUBE: [f64; 3] = [1.569998, 0.428614, -1.718184];

impl Mount {
    pub fn cube_from_gripper(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_scaled_axis(Vector3::from(self.gripper_rotvec_in_cube))
    }

    /// Orientation of the gripper frame in the camera frame, from the observed hand cube.
    pub fn camera_from_gripper(&self, hand_cube: &Pose) -> UnitQuaternion<f64> {
        hand_cube.rotation() * self.cube_from_gripper()
    }

    /// Where the gripper centre is in the camera frame, from the observed hand cube.
    pub fn gripper_centre_in_camera(&self, hand_cube: &Pose) -> Vector3<f64> {
        hand_cube.position_vec() + hand_cube.rotation() * Vector3::from(self.gripper_centre_in_cube)
    }

    /// The hand cube pose (camera frame) that puts the gripper centre at `point` with the hand cube at
    /// orientation `rotvec`: the reach goal for grasping a cube centred at `point`.
    pub fn hand_goal_for(&self, point: &[f64; 3], rotvec: &[f64; 3]) -> Pose {
        let r = UnitQuaternion::from_scaled_axis(Vector3::from(*rotvec));
        let p = Vector3::from(*point) - r * Vector3::from(self.gripper_centre_in_cube);
        Pose::new([p.x, p.y, p.z], *rotvec)
    }
}

/// Tunables of the servo, the `[servo]` table of the layout file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServoConfig {
    /// Step across the gripper (y, z) per unit of first moment Σ f_i y_i (metres per metre).
    pub gain: f64,
    /// The same along the fingers (x, the approach axis); 0 servoes only across, as the paper does.
    pub depth_gain: f64,
    /// Centre coordinates smaller than this do not move the hand on that axis, metres.
    pub dead_band: f64,
    /// Largest translation of one servo step, metres.
    pub max_step: f64,
    /// Aligned when |y_c| and |z_c| are both within this of the gripper centre, metres (paper: 1 cm).
    pub align_tolerance: f64,
    /// Give up servoing after this many steps (the task then grasps only if aligned).
    pub max_steps: usize,
    /// Tactile frames averaged for one servo decision (the readings are noisy).
    pub frames_per_decision: usize,
}

impl Default for ServoConfig {
    fn default() -> Self {
        ServoConfig {
            gain: 0.15,
            depth_gain: 0.15,
            dead_band: 0.001,
            max_step: 0.015,
            align_tolerance: 0.01,
            max_steps: 8,
            frames_per_decision: 5,
        }
    }
}

impl ServoConfig {
    pub fn validate(&self) -> Result<(), String> {
        for (field, v) in [
            ("gain", self.gain),
            ("depth_gain", self.depth_gain),
            ("dead_band", self.dead_band),
            ("max_step", self.max_step),
            ("align_tolerance", self.align_tolerance),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("servo.{field}: {v} must be a finite number >= 0"));
            }
        }
        if self.frames_per_decision == 0 {
            return Err("servo.frames_per_decision: must be at least 1".into());
        }
        Ok(())
    }
}

/// The alignment the tactile centre shows, metres (gripper frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Alignment {
    pub y_c: f64,
    pub z_c: f64,
    pub x_c: f64,
    /// True when |y_c| and |z_c| are within the tolerance.
    pub aligned: bool,
}

/// What one servo decision says.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "decision", rename_all = "snake_case")]
pub enum ServoDecision {
    /// The object sits within the tolerance of the gripper centre: grasp.
    Aligned { alignment: Alignment },
    /// Move the hand by `translation_gripper` (gripper frame) = `translation_camera` (camera frame);
    /// the hand cube's goal pose is `goal`.
    Move {
        alignment: Alignment,
        translation_gripper: [f64; 3],
        translation_camera: [f64; 3],
        goal: Pose,
    },
    /// Nothing touches: a new reach from the camera's view of the object.
    NoContact,
    /// The frame could not be trusted (a channel was excluded): do not move.
    Untrusted { reason: String },
}

/// The servo step in the gripper frame for a centre, before the mount turns it into the camera frame.
pub fn translation_in_gripper(centre: &Centre, config: &ServoConfig) -> Vector3<f64> {
    let band = |c: f64| if c.abs() < config.dead_band { 0.0 } else { c };
    let mut t = Vector3::new(
        config.depth_gain * (centre.f_y + centre.f_z) * band(centre.x_c),
        config.gain * centre.f_y * band(centre.y_c),
        config.gain * centre.f_z * band(centre.z_c),
    );
    let n = t.norm();
    if n > config.max_step {
        t *= config.max_step / n;
    }
    t
}

pub fn alignment(centre: &Centre, config: &ServoConfig) -> Alignment {
    Alignment {
        y_c: centre.y_c,
        z_c: centre.z_c,
        x_c: centre.x_c,
        aligned: centre.y_c.abs() <= config.align_tolerance && centre.z_c.abs() <= config.align_tolerance,
    }
}

/// One servo decision from a processed tactile frame and the camera's view of the hand cube.
pub fn decide(
    frame: &ProcessedFrame,
    layout: &SensorLayout,
    hand_cube: &Pose,
    mount: &Mount,
    config: &ServoConfig,
) -> ServoDecision {
    if let Some(reason) = frame.distrust_reason(layout) {
        return ServoDecision::Untrusted { reason };
    }
    let centre = match frame.stimulation {
        Stimulation::NoContact => return ServoDecision::NoContact,
        Stimulation::Contact(c) => c,
    };
    let alignment = alignment(&centre, config);
    if alignment.aligned {
        return ServoDecision::Aligned { alignment };
    }
    let t_g = translation_in_gripper(&centre, config);
    let t_c = mount.camera_from_gripper(hand_cube) * t_g;
    let p = hand_cube.position_vec() + t_c;
    ServoDecision::Move {
        alignment,
        translation_gripper: [t_g.x, t_g.y, t_g.z],
        translation_camera: [t_c.x, t_c.y, t_c.z],
        goal: Pose::new([p.x, p.y, p.z], hand_cube.rotvec),
    }
}

/// What the servo learns while it runs, from the camera and the tactile centre only:
/// - `response`: how far the hand actually moved (camera, along the asked direction) per metre asked.
///   The inverse model's local slope is never exact; dividing the next step by the measured response
///   makes the step land where it was aimed, whatever the slope error;
/// - per-axis `scale`: halved whenever the centre changes sign on that axis (the step overshot the
///   middle), so the loop converges instead of oscillating between the fingers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ServoAdapt {
    pub response: f64,
    pub scale: [f64; 3],
    last_sign: [f64; 3],
    /// (hand cube position before the step, translation asked in the camera frame).
    #[serde(skip)]
    pending: Option<(Vector3<f64>, Vector3<f64>)>,
}

impl Default for ServoAdapt {
    fn default() -> Self {
        ServoAdapt {
            response: 1.0,
            scale: [1.0; 3],
            last_sign: [0.0; 3],
            pending: None,
        }
    }
}

impl ServoAdapt {
    /// Fold in what the last step did, seen from the hand cube now, and the centre now.
    pub fn observe(&mut self, hand_now: &Pose, centre: Option<&Centre>) {
        if let Some((before, asked)) = self.pending.take() {
            let n = asked.norm();
            if n > 0.002 {
                let moved = (hand_now.position_vec() - before).dot(&asked) / n;
                let ratio = (moved / n).clamp(0.3, 3.0);
                self.response = (0.5 * self.response + 0.5 * ratio).clamp(0.3, 3.0);
            }
        }
        if let Some(c) = centre {
            for (i, v) in [c.x_c, c.y_c, c.z_c].into_iter().enumerate() {
                let sign = if v.abs() < 1e-6 { 0.0 } else { v.signum() };
                if sign != 0.0 && self.last_sign[i] != 0.0 && sign != self.last_sign[i] {
                    self.scale[i] = (self.scale[i] * 0.5).max(0.125);
                }
                if sign != 0.0 {
                    self.last_sign[i] = sign;
                }
            }
        }
    }

    /// Adapt a planned move: scale it per axis (gripper frame) and by the measured response, and
    /// remember it to measure its response next time.
    pub fn adapt(&mut self, decision: ServoDecision, hand: &Pose, mount: &Mount) -> ServoDecision {
        match decision {
            ServoDecision::Move {
                alignment,
                translation_gripper,
                ..
            } => {
                let t_g = Vector3::new(
                    translation_gripper[0] * self.scale[0],
                    translation_gripper[1] * self.scale[1],
                    translation_gripper[2] * self.scale[2],
                );
                let t_c = mount.camera_from_gripper(hand) * t_g;
                // Aim so that the expected motion (response × asked) is the wanted one.
                let asked = t_c / self.response;
                self.pending = Some((hand.position_vec(), asked));
                let p = hand.position_vec() + asked;
                ServoDecision::Move {
                    alignment,
                    translation_gripper: [t_g.x, t_g.y, t_g.z],
                    translation_camera: [t_c.x, t_c.y, t_c.z],
                    goal: Pose::new([p.x, p.y, p.z], hand.rotvec),
                }
            }
            other => other,
        }
    }
}

/// Average several processed frames into one (normalised readings averaged; statuses must all be ok,
/// else the first untrusted frame is returned as it is, so the decision refuses to move).
pub fn average_frames(frames: &[ProcessedFrame], layout: &SensorLayout) -> Option<ProcessedFrame> {
    let first = frames.first()?;
    if let Some(bad) = frames.iter().find(|f| !f.trusted()) {
        return Some(bad.clone());
    }
    let n = frames.len() as f64;
    let mut out = first.clone();
    for c in 0..out.normalised.len() {
        out.normalised[c] = frames.iter().map(|f| f.normalised[c]).sum::<f64>() / n;
        out.deficit[c] = frames.iter().map(|f| f.deficit[c]).sum::<f64>() / n;
        // Touched in the majority of frames.
        out.touched[c] = frames.iter().filter(|f| f.touched[c]).count() * 2 > frames.len();
    }
    if let Some(last) = frames.last() {
        out.time = last.time;
        out.seq = last.seq;
    }
    out.stimulation = crate::tactile::centre_of_stimulation(layout, &out.normalised, &out.status);
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::devices::TactileFrame;
    use crate::tactile::TactileProcessor;

    fn processed(presses: &[(usize, f64)], bad: Option<(usize, f64)>) -> (ProcessedFrame, SensorLayout) {
        let layout = SensorLayout::default_layout();
        let mut p = TactileProcessor::new(layout.clone());
        let base: Vec<f64> = (0..12).map(|c| 640.0 + c as f64).collect();
        for s in 0..5u64 {
            let f: Vec<f64> = base.iter().map(|b| b + (s % 2) as f64).collect();
            p.process(&TactileFrame {
                time: 0.0,
                seq: s,
                filtered: f,
                baseline: None,
            })
            .unwrap();
        }
        let mut f = base.clone();
        for &(c, d) in presses {
            f[c] -= d;
        }
        if let Some((c, v)) = bad {
            f[c] = v;
        }
        let out = p
            .process(&TactileFrame {
                time: 0.1,
                seq: 9,
                filtered: f,
                baseline: None,
            })
            .unwrap();
        (out, layout)
    }

    fn channel(layout: &SensorLayout, finger: &str, k: usize) -> usize {
        layout
            .sensors
            .iter()
            .filter(|s| s.finger == finger)
            .nth(k)
            .unwrap()
            .channel
    }

    /// With an identity mount and an identity hand cube, the camera frame is the gripper frame: a touch
    /// on the top finger (+z) moves the goal up, on the inner finger (+y) toward +y, on the outer (-y)
    /// toward -y.
    #[test]
    fn step_moves_toward_the_stimulus() {
        let hand = Pose::new([0.1, 0.0, 0.6], [0.0; 3]);
        let mount = Mount {
            gripper_centre_in_cube: [0.0; 3],
            gripper_rotvec_in_cube: [0.0; 3],
        };
        let cfg = ServoConfig::default();
        for (finger, axis, sign) in [
            ("top", 2, 1.0),
            ("inner", 1, 1.0),
            ("outer", 1, -1.0),
            ("palm", 2, -1.0),
        ] {
            let layout = SensorLayout::default_layout();
            let c = channel(&layout, finger, 1);
            let (f, layout) = processed(&[(c, 80.0)], None);
            match decide(&f, &layout, &hand, &mount, &cfg) {
                ServoDecision::Move {
                    translation_camera,
                    goal,
                    ..
                } => {
                    assert!(
                        translation_camera[axis] * sign > 0.001,
                        "{finger}: {translation_camera:?}"
                    );
                    let other = 3 - axis;
                    assert!(
                        translation_camera[other].abs() < 1e-12,
                        "{finger}: {translation_camera:?}"
                    );
                    assert!((goal.position[axis] - hand.position[axis]) * sign > 0.0);
                }
                d => panic!("{finger}: {d:?}"),
            }
        }
    }

    /// The hand turned in the camera frame turns the step with it.
    #[test]
    fn hand_orientation_turns_the_step() {
        let layout = SensorLayout::default_layout();
        let c = channel(&layout, "top", 1);
        let (f, layout) = processed(&[(c, 80.0)], None);
        let mount = Mount {
            gripper_centre_in_cube: [0.0; 3],
            gripper_rotvec_in_cube: [0.0; 3],
        };
        // Cube turned 90° about camera x: its +z points along camera -y.
        let hand = Pose::new([0.0, 0.0, 0.6], [std::f64::consts::FRAC_PI_2, 0.0, 0.0]);
        let ServoDecision::Move {
            translation_camera: t,
            ..
        } = decide(&f, &layout, &hand, &mount, &ServoConfig::default())
        else {
            panic!()
        };
        assert!(t[1] < -0.001 && t[2].abs() < 1e-9, "{t:?}");
    }

    #[test]
    fn balanced_touch_is_aligned_and_nothing_is_no_contact() {
        let layout = SensorLayout::default_layout();
        let presses: Vec<(usize, f64)> = ["top", "inner", "palm", "outer"]
            .iter()
            .flat_map(|f| (0..3).map(|k| (channel(&layout, f, k), 20.0)).collect::<Vec<_>>())
            .collect();
        let (f, layout) = processed(&presses, None);
        let hand = Pose::new([0.0, 0.0, 0.6], [0.0; 3]);
        let d = decide(&f, &layout, &hand, &Mount::default(), &ServoConfig::default());
        assert!(matches!(d, ServoDecision::Aligned { .. }), "{d:?}");
        let (f, layout) = processed(&[], None);
        let d = decide(&f, &layout, &hand, &Mount::default(), &ServoConfig::default());
        assert_eq!(d, ServoDecision::NoContact);
    }

    /// Bad frames: NaN, saturated, dead. The servo refuses to move and says why.
    #[test]
    fn untrusted_frames_never_move() {
        let layout = SensorLayout::default_layout();
        let c = channel(&layout, "top", 1);
        let hand = Pose::new([0.0, 0.0, 0.6], [0.0; 3]);
        for (bad, want) in [
            ((4, f64::NAN), "not a finite"),
            ((7, 1023.0), "saturated"),
            ((2, 0.0), "saturated"),
        ] {
            let (f, layout) = processed(&[(c, 80.0)], Some(bad));
            match decide(&f, &layout, &hand, &Mount::default(), &ServoConfig::default()) {
                ServoDecision::Untrusted { reason } => {
                    assert!(
                        reason.contains(want) && reason.contains(&format!("channel {}", bad.0)),
                        "{reason}"
                    )
                }
                d => panic!("{bad:?}: moved on an untrusted frame: {d:?}"),
            }
        }
        // Dead channel: stuck for the whole warm-up.
        let mut p = TactileProcessor::new(layout.clone());
        let mut last = None;
        for s in 0..60u64 {
            let mut f: Vec<f64> = (0..12).map(|c| 640.0 + c as f64 + (s % 2) as f64).collect();
            f[c] = 560.0;
            f[5] = 655.0;
            last = Some(
                p.process(&TactileFrame {
                    time: 0.0,
                    seq: s,
                    filtered: f,
                    baseline: None,
                })
                .unwrap(),
            );
        }
        let d = decide(
            &last.unwrap(),
            &layout,
            &hand,
            &Mount::default(),
            &ServoConfig::default(),
        );
        assert!(
            matches!(&d, ServoDecision::Untrusted { reason } if reason.contains("dead")),
            "{d:?}"
        );
    }

    #[test]
    fn step_is_capped_and_shrinks_with_strength() {
        let cfg = ServoConfig::default();
        let strong = Centre {
            y_c: 0.03,
            z_c: 0.0,
            f_y: 5.0,
            f_z: 0.0,
            x_c: 0.0,
        };
        let weak = Centre { f_y: 0.5, ..strong };
        assert!(
            cfg.gain * strong.f_y * strong.y_c > cfg.max_step,
            "the strong case must hit the cap"
        );
        let ts = translation_in_gripper(&strong, &cfg);
        let tw = translation_in_gripper(&weak, &cfg);
        assert!((ts.norm() - cfg.max_step).abs() < 1e-12);
        assert!(tw.y > 0.0 && tw.y < ts.y);
        let tiny = Centre {
            y_c: 0.0005,
            ..strong
        };
        assert_eq!(translation_in_gripper(&tiny, &cfg).y, 0.0);
    }

    /// The default mount (and the shipped layout's `[mount]`) describe the simulator's default hand.
    #[test]
    fn default_mount_matches_the_simulated_hand() {
        let sim = softgrasp_sim::SimConfig::default().hand_mount();
        let cube_from_hand = sim.hand_from_cube.inverse();
        let centre = cube_from_hand * sim.gripper_centre;
        let rot = cube_from_hand.rotation.scaled_axis();
        for m in [Mount::default(), SensorLayout::default_layout().mount] {
            let dc = (Vector3::from(m.gripper_centre_in_cube) - centre.coords).norm();
            let dr = m.cube_from_gripper().angle_to(&cube_from_hand.rotation);
            assert!(
                dc < 1e-4 && dr < 1e-4,
                "mount {m:?} vs simulator: centre {:?}, rotvec {:?}",
                centre.coords.as_slice(),
                rot.as_slice()
            );
        }
    }

    #[test]
    fn adaptation_measures_the_response_and_damps_overshoot() {
        let mount = Mount {
            gripper_centre_in_cube: [0.0; 3],
            gripper_rotvec_in_cube: [0.0; 3],
        };
        let hand = Pose::new([0.0, 0.0, 0.6], [0.0; 3]);
        let mut a = ServoAdapt::default();
        let centre = Centre {
            y_c: 0.03,
            z_c: 0.0,
            f_y: 2.0,
            f_z: 0.0,
            x_c: 0.0,
        };
        let d = ServoDecision::Move {
            alignment: alignment(&centre, &ServoConfig::default()),
            translation_gripper: [0.0, 0.01, 0.0],
            translation_camera: [0.0, 0.01, 0.0],
            goal: hand,
        };
        a.observe(&hand, Some(&centre));
        let ServoDecision::Move { goal, .. } = a.adapt(d.clone(), &hand, &mount) else {
            panic!()
        };
        assert!((goal.position[1] - 0.01).abs() < 1e-12);
        // The hand moved twice as far as asked, and the centre flipped to the other side.
        let after = Pose::new([0.0, 0.02, 0.6], [0.0; 3]);
        a.observe(&after, Some(&Centre { y_c: -0.03, ..centre }));
        assert!((a.response - 1.5).abs() < 1e-9, "{a:?}");
        assert_eq!(a.scale[1], 0.5);
        let ServoDecision::Move { goal, .. } = a.adapt(d, &after, &mount) else {
            panic!()
        };
        // Half the step (scale) divided by the response 1.5.
        assert!(
            (goal.position[1] - 0.02 - 0.01 * 0.5 / 1.5).abs() < 1e-12,
            "{goal:?}"
        );
    }

    #[test]
    fn hand_goal_puts_the_gripper_centre_on_the_point() {
        let mount = Mount {
            gripper_centre_in_cube: [0.03, -0.01, 0.02],
            gripper_rotvec_in_cube: [0.0, 0.3, 0.0],
        };
        let point = [0.05, -0.02, 0.55];
        let rv = [0.1, -0.4, 0.2];
        let goal = mount.hand_goal_for(&point, &rv);
        let c = mount.gripper_centre_in_camera(&goal);
        assert!((c - Vector3::from(point)).norm() < 1e-12);
    }
}
