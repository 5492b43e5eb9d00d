//! What the 3D panel draws (foxglove.SceneUpdate): the arm's links as lines between their frames, the
//! cubes as boxes with their ids, and the tactile electrodes as patches on the gripper coloured by how
//! hard they are pressed. Every entity is frame-locked to a frame of [`crate::frames`], so the scene only
//! changes when a new cube appears or a patch changes colour; the transforms move it.

use crate::frames;
use crate::image::cube_colour;
use foxglove::messages::{
    line_primitive, Color, CubePrimitive, LinePrimitive, Point3, Pose, Quaternion, SceneEntity,
    SpherePrimitive, TextPrimitive, Timestamp, Vector3,
};
use softgrasp_body::kinematics as k;

/// Steps of the tactile colour scale: a patch is re-sent only when its step changes.
pub const TACTILE_LEVELS: f64 = 8.0;

fn pose_at(x: f64, y: f64, z: f64) -> Option<Pose> {
    Some(Pose {
        position: Some(Vector3 { x, y, z }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    })
}

fn entity(id: &str, frame: &str, timestamp: Option<Timestamp>) -> SceneEntity {
    SceneEntity {
        timestamp,
        frame_id: frame.to_string(),
        id: id.to_string(),
        frame_locked: true,
        ..Default::default()
    }
}

const ARM_COLOUR: Color = Color {
    r: 0.85,
    g: 0.85,
    b: 0.9,
    a: 1.0,
};

/// The arm: one line per link from its frame's origin to the next joint, a sphere at each joint.
pub fn arm(timestamp: Option<Timestamp>) -> Vec<SceneEntity> {
    let links = [
        (
            "arm/upper",
            frames::SHOULDER,
            [k::UPPER_ARM_LENGTH, -k::ELBOW_OFFSET_Y, 0.0],
        ),
        ("arm/fore", frames::ELBOW, [k::LOWER_ARM_LENGTH, 0.0, 0.0]),
        (
            "arm/hand",
            frames::WRIST,
            [k::HAND_OFFSET_X, 0.0, -k::HAND_OFFSET_Z],
        ),
    ];
    let mut out: Vec<SceneEntity> = links
        .iter()
        .map(|(id, frame, end)| {
            let mut e = entity(id, frame, timestamp);
            e.lines.push(LinePrimitive {
                r#type: line_primitive::Type::LineStrip as i32,
                pose: pose_at(0.0, 0.0, 0.0),
                thickness: 0.03,
                points: vec![
                    Point3 {
                        x: 0.0,
                        y: 0.0,
                        z: 0.0,
                    },
                    Point3 {
                        x: end[0],
                        y: end[1],
                        z: end[2],
                    },
                ],
                color: Some(ARM_COLOUR),
                ..Default::default()
            });
            e.spheres.push(SpherePrimitive {
                pose: pose_at(0.0, 0.0, 0.0),
                size: Some(Vector3 {
                    x: 0.04,
                    y: 0.04,
                    z: 0.04,
                }),
                color: Some(ARM_COLOUR),
            });
            e
        })
        .collect();
    // The shoulder's mount on the torso, so the arm visibly hangs off something.
    let mut torso = entity("arm/shoulder_mount", frames::TORSO, timestamp);
    torso.lines.push(LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        pose: pose_at(0.0, 0.0, 0.0),
        thickness: 0.03,
        points: vec![
            Point3 {
                x: 0.0,
                y: 0.0,
                z: 0.0,
            },
            Point3 {
                x: 0.0,
                y: 0.0,
                z: k::SHOULDER_OFFSET_Z,
            },
            Point3 {
                x: 0.0,
                y: -k::SHOULDER_OFFSET_Y,
                z: k::SHOULDER_OFFSET_Z,
            },
        ],
        color: Some(Color {
            r: 0.6,
            g: 0.6,
            b: 0.65,
            a: 1.0,
        }),
        ..Default::default()
    });
    out.push(torso);
    out
}

/// Cube `id` as a box of `edge` metres in its frame, with its id above it.
pub fn cube(id: u32, edge: f64, timestamp: Option<Timestamp>) -> SceneEntity {
    let frame = frames::cube_frame(id);
    let mut e = entity(&format!("cube/{id}"), &frame, timestamp);
    let mut colour = cube_colour(id);
    colour.a = 0.7;
    e.cubes.push(CubePrimitive {
        pose: pose_at(0.0, 0.0, 0.0),
        size: Some(Vector3 {
            x: edge,
            y: edge,
            z: edge,
        }),
        color: Some(colour),
    });
    let name = if id == softgrasp_hal::devices::HAND_CUBE_ID {
        format!("hand cube {id}")
    } else {
        format!("cube {id}")
    };
    e.texts.push(TextPrimitive {
        pose: pose_at(0.0, 0.0, 0.0),
        billboard: true,
        font_size: 14.0,
        scale_invariant: true,
        color: Some(Color {
            r: 1.0,
            g: 1.0,
            b: 1.0,
            a: 1.0,
        }),
        text: name,
    });
    e
}

/// A tactile level (0 untouched .. 1 full scale) on the [`TACTILE_LEVELS`] steps.
pub fn tactile_level(normalised: f64) -> u8 {
    if normalised.is_finite() {
        (normalised.clamp(0.0, 1.0) * TACTILE_LEVELS).round() as u8
    } else {
        0
    }
}

/// The electrodes at `positions` (gripper frame, metres; index = channel) as patches coloured by
/// `levels` (green untouched to red pressed).
pub fn tactile(positions: &[[f64; 3]], levels: &[u8], timestamp: Option<Timestamp>) -> SceneEntity {
    let mut e = entity("tactile", frames::GRIPPER, timestamp);
    for (c, p) in positions.iter().enumerate() {
        let f = f64::from(levels.get(c).copied().unwrap_or(0)) / TACTILE_LEVELS;
        e.cubes.push(CubePrimitive {
            pose: pose_at(p[0], p[1], p[2]),
            size: Some(Vector3 {
                x: 0.012,
                y: 0.012,
                z: 0.012,
            }),
            color: Some(Color {
                r: 0.2 + 0.8 * f,
                g: 0.8 * (1.0 - f) + 0.1,
                b: 0.2,
                a: 1.0,
            }),
        });
    }
    e
}
