#!/usr/bin/env python3
"""Independent check of the Foxglove channels of a softgrasp session.mcap: decoded with the PyPI `mcap`
reader and its protobuf decoder (`mcap-protobuf-support`, from the schema in the file), and again with
Foxglove's published schemas (`foxglove-schemas-protobuf`), never with our Rust code.

Usage: foxglove_check.py FILE [--cube-offset X,Y,Z] [--images] [--layout LAYOUT.json]

Checks, each a problem when it fails:
- every channel decodes: JSON ones as JSON, protobuf ones with the file's schema *and* with Foxglove's
  published message class of the same name, which must leave no unknown field; the file's descriptor of
  a foxglove.* schema has the published fields (name, number, type);
- /tf: every camera -> cube transform equals the detection at the same time (to 30 um and 0.2 mrad:
  transforms are on a 2^-16 grid for compression); the frames form one tree; once the camera is placed in the torso frame (torso -> camera),
  the hand cube reached through the arm's links (torso -> r_shoulder -> r_elbow -> r_wrist -> r_hand, plus
  the cube offset in the hand frame) lies where the camera's detection puts it (median under 1 cm, every
  one under 3 cm);
- /scene: a box entity per detected cube id and the arm's links; /scene/tactile: the 12 patches on the
  gripper;
- with --images: /camera/image JPEGs that OpenCV decodes to the recorded frame size, annotations and
  calibration with the images' timestamps.

- with --layout: every topic the Foxglove layout draws that the session has exists with the schema the
  panel needs, and every plotted path resolves to a number in the messages; the layout's topics the
  session lacks are listed in "layout_topics_absent".

Prints a JSON report {"channels": {topic: {"schema", "encoding", "count"}}, "hand_cube_error_m":
{"median", "max", "n"}, "problems": [...]} and exits 1 on any problem.
"""
import importlib
import json
import math
import sys

try:
    from mcap.reader import make_reader
    from mcap.decoder import DecoderFactory as McapDecoderFactory
    from mcap_protobuf.decoder import DecoderFactory
    from google.protobuf import descriptor_pb2
    from google.protobuf.unknown_fields import UnknownFieldSet
    import foxglove_schemas_protobuf  # noqa: F401
except ImportError as e:
    print(
        f"foxglove_check.py: {e}; install with `.venv/bin/pip install mcap mcap-protobuf-support "
        "foxglove-schemas-protobuf` (or scripts/install-deps.sh)",
        file=sys.stderr,
    )
    sys.exit(2)

HAND_CUBE_ID = 0
CHAIN = ["r_shoulder", "r_elbow", "r_wrist", "r_hand"]


class JsonDecoderFactory(McapDecoderFactory):
    """The streams' JSON messages (the protobuf decoder does not take them)."""

    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


# --- small rigid-transform algebra: (t: [3], q: [x, y, z, w]) -------------------------------------------
def qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]


def qrot(q, v):
    x, y, z, w = qmul(qmul(q, [v[0], v[1], v[2], 0.0]), [-q[0], -q[1], -q[2], q[3]])
    return [x, y, z]


def compose(a, b):
    """a * b: b's frame expressed through a."""
    ta, qa = a
    tb, qb = b
    r = qrot(qa, tb)
    return ([ta[0] + r[0], ta[1] + r[1], ta[2] + r[2]], qmul(qa, qb))


def apply(a, p):
    t, q = a
    r = qrot(q, p)
    return [t[0] + r[0], t[1] + r[1], t[2] + r[2]]


def from_rotvec(r):
    angle = math.sqrt(sum(x * x for x in r))
    if angle < 1e-15:
        return [0.0, 0.0, 0.0, 1.0]
    s = math.sin(angle / 2) / angle
    return [r[0] * s, r[1] * s, r[2] * s, math.cos(angle / 2)]


def angle_between(a, b):
    d = abs(sum(x * y for x, y in zip(a, b)))
    na = math.sqrt(sum(x * x for x in a))
    nb = math.sqrt(sum(x * x for x in b))
    return 2 * math.acos(min(1.0, d / (na * nb)))


def dist(a, b):
    return math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b)))


def tf_of(t):
    return (
        [t.translation.x, t.translation.y, t.translation.z],
        [t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w],
    )


def ns(stamp):
    return stamp.seconds * 1_000_000_000 + stamp.nanos


# --- schemas ------------------------------------------------------------------------------------------
published_cache = {}


def published_class(schema_name):
    """Foxglove's published message class for `foxglove.X`, or None."""
    if schema_name in published_cache:
        return published_cache[schema_name]
    cls = None
    if schema_name.startswith("foxglove."):
        short = schema_name.split(".", 1)[1]
        try:
            mod = importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2")
            cls = getattr(mod, short)
        except (ImportError, AttributeError):
            cls = None
    published_cache[schema_name] = cls
    return cls


def descriptor_problems(schema):
    """Differences between the file's descriptor of `schema` and Foxglove's published one."""
    cls = published_class(schema.name)
    if cls is None:
        return [f"{schema.name}: not one of Foxglove's published schemas"]
    fds = descriptor_pb2.FileDescriptorSet()
    fds.ParseFromString(schema.data)
    short = schema.name.split(".", 1)[1]
    for f in fds.file:
        for m in f.message_type:
            if f.package + "." + m.name == schema.name or m.name == short:
                ours = {(x.name, x.number, x.type) for x in m.field}
                theirs = {(x.name, x.number, x.type) for x in cls.DESCRIPTOR.fields}
                if ours != theirs:
                    return [f"{schema.name}: fields {sorted(ours ^ theirs)} differ from Foxglove's"]
                return []
    return [f"{schema.name}: the file's descriptor set does not define it"]


def main():
    args = sys.argv[1:]
    paths = [a for a in args if not a.startswith("--") and "," not in a]
    offset = [-0.01, 0.0, 0.035]
    if "--cube-offset" in args:
        offset = [float(x) for x in args[args.index("--cube-offset") + 1].split(",")]
    want_images = "--images" in args
    layout_path = args[args.index("--layout") + 1] if "--layout" in args else None
    if layout_path:
        paths = [p for p in paths if p != layout_path]
    if len(paths) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    report = {"channels": {}, "problems": [], "hand_cube_error_m": None}
    problems = report["problems"]
    json_samples = {}  # topic -> a few decoded JSON messages, for the layout's plot paths
    detections = []  # (ns, cubes)
    tf = []  # (log ns, [FrameTransform])
    scenes = []
    images, annotations, calibrations, raw_sizes = [], [], [], []
    checked_schemas = set()
    with open(paths[0], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            topic = channel.topic
            entry = report["channels"].setdefault(
                topic,
                {"schema": schema.name if schema else None, "encoding": channel.message_encoding, "count": 0},
            )
            entry["count"] += 1
            if channel.message_encoding == "json":
                m = decoded
                samples = json_samples.setdefault(topic, [])
                if len(samples) < 50:
                    samples.append(m)
                if topic == "detections" and m.get("cubes"):
                    detections.append((message.log_time, m["cubes"]))
                if topic == "camera":
                    raw_sizes.append((m["width"], m["height"]))
                continue
            if channel.message_encoding != "protobuf" or schema is None or schema.encoding != "protobuf":
                problems.append(f"{topic}: encodings {channel.message_encoding}/{schema and schema.encoding}")
                continue
            if schema.name not in checked_schemas:
                checked_schemas.add(schema.name)
                problems.extend(descriptor_problems(schema))
            cls = published_class(schema.name)
            if cls is None:
                continue
            pub = cls()
            pub.ParseFromString(message.data)
            if len(UnknownFieldSet(pub)) != 0:
                problems.append(f"{topic}: message {message.sequence} has fields Foxglove's schema lacks")
            if pub.SerializeToString(deterministic=True) != decoded.SerializeToString(deterministic=True):
                problems.append(f"{topic}: the file's schema and Foxglove's decode message {message.sequence} differently")
            if topic == "/tf":
                tf.append((message.log_time, list(pub.transforms)))
            elif topic in ("/scene", "/scene/tactile"):
                scenes.append(pub)
            elif topic == "/camera/image":
                images.append(pub)
            elif topic == "/camera/annotations":
                annotations.append(pub)
            elif topic == "/camera/calibration":
                calibrations.append(pub)

    for t in ["/tf", "/scene", "/scene/tactile"]:
        if t not in report["channels"]:
            problems.append(f"no {t} channel")

    # 1. camera -> cube transforms are the detections.
    cube_tf = {}
    for log_ns, ts in tf:
        for t in ts:
            if t.parent_frame_id == "camera":
                cube_tf[(ns(t.timestamp), t.child_frame_id)] = tf_of(t)
    matched = 0
    for d_ns, cubes in detections:
        for c in cubes:
            frame = "hand_cube" if c["id"] == HAND_CUBE_ID else f"cube_{c['id']}"
            got = cube_tf.get((d_ns, frame))
            if got is None:
                continue  # rate-limited: not every detection has its transform
            matched += 1
            p, r = c["pose"]["position"], c["pose"]["rotvec"]
            if dist(got[0], p) > 3e-5 or angle_between(got[1], from_rotvec(r)) > 2e-4:
                problems.append(f"{frame} at {d_ns}: transform {got} but detection {p}, rotvec {r}")
    report["cube_transforms_matched"] = matched
    if detections and matched == 0:
        problems.append("no camera -> cube transform matches a detection")

    # 2. One tree.
    parents = {}
    for _, ts in tf:
        for t in ts:
            if parents.setdefault(t.child_frame_id, t.parent_frame_id) != t.parent_frame_id:
                problems.append(f"{t.child_frame_id} has parents {parents[t.child_frame_id]} and {t.parent_frame_id}")
    for child in parents:
        seen, f = set(), child
        while f in parents:
            if f in seen:
                problems.append(f"frame loop through {f}")
                break
            seen.add(f)
            f = parents[f]
        if f != "torso":
            problems.append(f"{child} hangs off {f}, not the torso")

    # 3. The hand cube through the arm's links vs. through the camera.
    latest = {}
    errors = []
    ti = 0
    for d_ns, cubes in detections:
        while ti < len(tf) and tf[ti][0] <= d_ns:
            for t in tf[ti][1]:
                latest[(t.parent_frame_id, t.child_frame_id)] = tf_of(t)
            ti += 1
        hand = [c for c in cubes if c["id"] == HAND_CUBE_ID]
        chain = [("torso", CHAIN[0])] + list(zip(CHAIN, CHAIN[1:]))
        if not hand or ("torso", "camera") not in latest or any(k not in latest for k in chain):
            continue
        t = ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
        for k in chain:
            t = compose(t, latest[k])
        via_arm = apply(t, offset)
        via_camera = apply(latest[("torso", "camera")], hand[0]["pose"]["position"])
        errors.append(dist(via_arm, via_camera))
    if errors:
        errors.sort()
        e = {"median": errors[len(errors) // 2], "max": errors[-1], "n": len(errors)}
        report["hand_cube_error_m"] = e
        if e["median"] > 0.01 or e["max"] > 0.03:
            problems.append(f"the arm's links and the camera disagree on the hand cube: {e}")
    elif any(c["id"] == HAND_CUBE_ID for _, cs in detections for c in cs):
        problems.append("the hand cube was detected but never placed through the arm (no torso -> camera)")

    # 4. Scene.
    entity_ids = {e.id for s in scenes for e in s.entities}
    for cid in {c["id"] for _, cs in detections for c in cs}:
        if f"cube/{cid}" not in entity_ids:
            problems.append(f"no scene entity cube/{cid}")
    tactile = [e for s in scenes for e in s.entities if e.id == "tactile"]
    if not tactile or len(tactile[-1].cubes) != 12 or tactile[-1].frame_id != "gripper":
        problems.append("no tactile entity of 12 patches on the gripper")
    for arm in ["arm/upper", "arm/fore", "arm/hand"]:
        if arm not in entity_ids:
            problems.append(f"no scene entity {arm}")

    # 5. Images.
    if want_images:
        import cv2
        import numpy as np

        if not images:
            problems.append("no /camera/image")
        for i, img in enumerate(images):
            if img.format != "jpeg":
                problems.append(f"image {i}: format {img.format}")
                continue
            a = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
            if a is None:
                problems.append(f"image {i}: OpenCV cannot decode it")
            elif i < len(raw_sizes) and (a.shape[1], a.shape[0]) != tuple(raw_sizes[i]):
                problems.append(f"image {i}: {a.shape[1]}x{a.shape[0]}, recorded frame {raw_sizes[i]}")
        stamps = {ns(i.timestamp) for i in images}
        if not annotations or any(ns(a.timestamp) not in stamps for a in annotations):
            problems.append("annotations missing or not at an image's timestamp")
        if not any(a.points for a in annotations):
            problems.append("no detected cube outlined in any image")
        if not calibrations or any(len(c.K) != 9 or c.width == 0 for c in calibrations):
            problems.append("no camera calibration with a 3x3 K and a size")
        report["images"] = len(images)
    if layout_path:
        check_layout(layout_path, report, json_samples)
    print(json.dumps(report, indent=1, sort_keys=True))
    return 1 if problems else 0


def resolve(message, path):
    """The value at a plot path's field part (`reading.measured[0]`), or None."""
    v = message
    for part in path.split("."):
        name, _, index = part.partition("[")
        if name:
            if not isinstance(v, dict) or name not in v:
                return None
            v = v[name]
        if index:
            i = int(index.rstrip("]"))
            if not isinstance(v, list) or i >= len(v):
                return None
            v = v[i]
    return v


def check_layout(layout_path, report, samples):
    problems = report["problems"]
    with open(layout_path) as f:
        layout = json.load(f)
    wanted = {}  # topic -> schema the panel needs (None: any)
    plots = []
    for name, cfg in layout["configById"].items():
        if name.startswith("3D!"):
            wanted["/tf"] = "foxglove.FrameTransforms"
            for t in cfg.get("topics", {}):
                wanted.setdefault(t, None)
        elif name.startswith("Image!"):
            im = cfg["imageMode"]
            wanted[im["imageTopic"]] = "foxglove.CompressedImage"
            wanted[im["calibrationTopic"]] = "foxglove.CameraCalibration"
            for t in im.get("annotations", {}):
                wanted[t] = "foxglove.ImageAnnotations"
        elif name.startswith("Plot!"):
            for p in cfg["paths"]:
                topic, _, field = p["value"].partition(".")
                wanted.setdefault(topic, None)
                plots.append((topic, field))
        elif name.startswith("RosOut!"):
            wanted[cfg["topicToRender"]] = "foxglove.Log"
    if wanted.get("/scene", "foxglove.SceneUpdate") is None:
        wanted["/scene"] = "foxglove.SceneUpdate"
    absent = []
    for topic, schema in sorted(wanted.items()):
        ch = report["channels"].get(topic)
        if ch is None:
            absent.append(topic)
        elif schema is not None and ch["schema"] != schema:
            problems.append(f"layout: {topic} is {ch['schema']}, the panel needs {schema}")
    for topic, field in plots:
        ms = samples.get(topic)
        if ms and not any(isinstance(resolve(m, field), (int, float)) for m in ms):
            problems.append(f"layout: plot path {topic}.{field} is no number in the session's messages")
    report["layout_topics_absent"] = absent


if __name__ == "__main__":
    sys.exit(main())
