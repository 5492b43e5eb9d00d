//! JSON schemas of the recorded streams (MCAP schema encoding `jsonschema`, message encoding `json`), so
//! Foxglove can plot fields by name. Streams the recorder does not know (new events filed under a new
//! stream name) get a generic object schema: the recorder stays open to whatever the engine emits.

use serde_json::{json, Value};

/// Foxglove's well-known raw image schema, for camera frames (RGB8, row-major).
pub const FOXGLOVE_RAW_IMAGE: &str = "foxglove.RawImage";
/// Foxglove's log schema, for warnings and infos (shown in Foxglove's log panel).
pub const FOXGLOVE_LOG: &str = "foxglove.Log";

fn angles(description: &str) -> Value {
    json!({"type": "array", "items": {"type": "number"}, "minItems": 5, "maxItems": 5,
           "description": description})
}

fn pose() -> Value {
    json!({"type": "object", "properties": {
        "position": {"type": "array", "items": {"type": "number"}, "description": "metres"},
        "rotvec": {"type": "array", "items": {"type": "number"}, "description": "rotation vector, rad"}}})
}

fn time() -> Value {
    json!({"type": "number", "description": "engine clock time, seconds"})
}

/// (schema name, schema) of a stream.
pub fn schema_for(stream: &str) -> (String, Value) {
    let s = match stream {
        "joint_readings" => json!({
            "title": "softgrasp.JointReading",
            "description": "One arm read (encoders, last command, stiffness), or the read's error",
            "type": "object",
            "properties": {
                "time": time(),
                "reading": {"type": "object", "properties": {
                    "time": time(),
                    "measured": angles("encoder angles, rad, chain order RShoulderPitch..RWristYaw; \
                        format 2 on: steps of 0.1 mrad"),
                    "commanded": angles("last accepted command, rad"),
                    "stiffness": {"type": "number"}}},
                "error": {"type": "string"}},
            "required": ["time"]}),
        "joint_commands" => json!({
            "title": "softgrasp.JointCommand",
            "description": "A joint target (rad) or a stiffness the engine sent to the arm, and whether the arm took it",
            "type": "object",
            "properties": {
                "time": time(),
                "target": angles("target angles, rad, chain order"),
                "stiffness": {"type": "number"},
                "error": {"type": "string"}},
            "required": ["time"]}),
        "detections" => json!({
            "title": "softgrasp.Detections",
            "description": "Cubes the camera saw (poses in the camera frame), or the camera's error",
            "type": "object",
            "properties": {
                "time": time(),
                "observation_time": {"type": "number", "description": "when the image was taken, s"},
                "cubes": {"type": "array", "items": {"type": "object", "properties": {
                    "id": {"type": "integer"}, "pose": pose(), "reprojection_px": {"type": "number"},
                    "image_box": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4,
                        "description": "box around the cube's markers in the image, px: x_min, y_min, x_max, y_max"},
                    "alternative": pose()}}},
                "has_frame": {"type": "boolean"},
                "not_yet": {"type": "boolean",
                    "description": "a live camera had no image taken late enough yet (the job waited)"},
                "newest_time": {"type": ["number", "null"], "description": "with not_yet: when its newest image was taken, s"},
                "error": {"type": "string"}},
            "required": ["time"]}),
        "camera_status" => json!({
            "title": "softgrasp.CameraStatus",
            "description": "The camera's link, frame rate, dropped frames and the age of the frame in use, once a second",
            "type": "object",
            "properties": {
                "time": time(),
                "link": {"type": "string", "enum": ["connecting", "connected", "lost", "reconnecting"]},
                "live": {"type": "boolean", "description": "a device or stream that keeps producing frames"},
                "fps": {"type": "number", "description": "frames per second, measured"},
                "frames": {"type": "integer", "description": "frames grabbed since the camera opened"},
                "dropped": {"type": "integer", "description": "frames the source sent that never arrived"},
                "reconnects": {"type": "integer"},
                "age_in_use": {"type": "number", "description": "age of the last frame used when it was used, s"},
                "error": {"type": "string", "description": "why the link is down"}},
            "required": ["time", "link"]}),
        "tactile" => json!({
            "title": "softgrasp.TactileFrame",
            "description": "One tactile board frame: raw filtered counts and baselines, and counts normalised to the baseline (1 - filtered/baseline; 0 = untouched)",
            "type": "object",
            "properties": {
                "time": time(),
                "frame": {"type": "object", "properties": {
                    "time": time(), "seq": {"type": "integer"},
                    "filtered": {"type": "array", "items": {"type": "number"}},
                    "baseline": {"type": ["array", "null"], "items": {"type": "number"}}}},
                "normalised": {"type": ["array", "null"], "items": {"type": "number"},
                    "description": "1 - filtered/baseline; format 2 on: 4 decimals"},
                "error": {"type": "string"}},
            "required": ["time"]}),
        "pump" => json!({
            "title": "softgrasp.Pump",
            "description": "Gripper pump: a state read or a command, or the device's error",
            "type": "object",
            "properties": {
                "time": time(),
                "state": {"type": "object", "properties": {
                    "time": time(),
                    "pump": {"type": "string", "enum": ["idle", "inflating", "deflating", "holding"]},
                    "inflation": {"type": "number", "description": "0 open .. 1 closed"}}},
                "command": {"type": "string", "enum": ["inflate", "deflate", "hold"]},
                "error": {"type": "string"}},
            "required": ["time"]}),
        "operator_commands" => json!({
            "title": "softgrasp.OperatorCommand",
            "description": "A command the operator (key, script line) gave, as its canonical text line",
            "type": "object",
            "properties": {"event": {"type": "string"}, "time": time(), "line": {"type": "string"}},
            "required": ["time", "line"]}),
        "training" => json!({
            "title": "softgrasp.TrainingEpoch",
            "description": "One training epoch: RMSE on the train and test splits",
            "type": "object",
            "properties": {"event": {"type": "string"}, "time": time(), "net": {"type": "string"},
                "epoch": {"type": "integer"}, "train_rmse": {"type": "number"}, "test_rmse": {"type": "number"}}}),
        "cpg" => {
            let neuron = json!({"type": "object", "description": "one RG neuron and its MN layer's output",
                "properties": {"v": {"type": "number"}, "q": {"type": "number"},
                    "mn": {"type": "number"},
                    "pf": {"type": "number", "description": "format 1 sessions only: PF(alpha, v)"}}});
            json!({
            "title": "softgrasp.CpgState",
            "description": "The running CPG action's state, written when it changes (at most once per control period; \
                between moves the CPG idles and nothing is written): phase and every learned joint's neurons, \
                4 significant digits. Format 1 sessions also hold pf, delta_theta and target, and a message \
                every control period",
            "type": "object",
            "properties": {
                "time": time(),
                "cpg": {"type": "object", "properties": {
                    "time": {"type": "number", "description": "seconds since the action started, when written"},
                    "phase": {"type": "string", "enum": ["pulse", "plateau", "release", "done"]},
                    "joints": {"type": "array", "description": "chain order RShoulderPitch..RElbowRoll",
                        "items": {"type": "object", "properties": {
                        "theta_init": {"type": "number", "description": "rad"},
                        "alpha": {"type": "number"}, "k_gain": {"type": "number"},
                        "extensor": neuron, "flexor": neuron,
                        "delta_theta": {"type": "number",
                            "description": "format 1 only: K (MN_E - MN_F), rad"},
                        "target": {"type": "number",
                            "description": "format 1 only: theta_init + delta_theta, rad (exactly on joint_commands)"}}}}}}},
            "required": ["time", "cpg"]})
        }
        "camera" => return (FOXGLOVE_RAW_IMAGE.to_string(), foxglove_raw_image()),
        "log" => return (FOXGLOVE_LOG.to_string(), foxglove_log()),
        other => json!({
            "title": format!("softgrasp.{other}"),
            "description": "Engine events, tagged by `event` (job_started, job_finished, e_stop, ...)",
            "type": "object",
            "properties": {"event": {"type": "string"}, "time": time()}}),
    };
    let name = s["title"].as_str().unwrap_or("softgrasp.Event").to_string();
    (name, s)
}

fn stamp() -> Value {
    json!({"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}})
}

/// foxglove.RawImage as Foxglove publishes it for the JSON encoding (`data` base64).
fn foxglove_raw_image() -> Value {
    json!({
        "title": "foxglove.RawImage",
        "description": "A raw image",
        "type": "object",
        "properties": {
            "timestamp": stamp(),
            "frame_id": {"type": "string"},
            "width": {"type": "integer", "minimum": 0},
            "height": {"type": "integer", "minimum": 0},
            "encoding": {"type": "string"},
            "step": {"type": "integer", "minimum": 0},
            "data": {"type": "string", "contentEncoding": "base64"}}})
}

fn foxglove_log() -> Value {
    json!({
        "title": "foxglove.Log",
        "description": "A log message",
        "type": "object",
        "properties": {
            "timestamp": stamp(),
            "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer", "minimum": 0}}})
}

/// A Foxglove `{sec, nsec}` stamp from clock seconds.
pub fn foxglove_stamp(seconds: f64) -> Value {
    let ns = super::to_ns(seconds);
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}
