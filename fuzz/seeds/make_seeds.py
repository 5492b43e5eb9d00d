#!/usr/bin/env python3
"""Write the seed inputs under fuzz/seeds/<target>/ (run from the repo root with .venv's python, which
has the `mcap` writer). Valid inputs matter most where a checksum or a length guards the parser (tactile
CRC, MCAP records): a fuzzer rarely guesses those."""
import glob, io, json, os, struct, sys

root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
seeds = os.path.join(root, "fuzz", "seeds")

def put(target, name, data):
    d = os.path.join(seeds, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)

# qi: captured whole messages from the NAO driver's fixtures (a few small ones), and value payloads.
fixtures = sorted(glob.glob(os.path.join(root, "drivers/nao/tests/fixtures/*.bin")))
small = [p for p in fixtures if os.path.getsize(p) <= 4096][:12]
for p in small:
    put("qi_message", os.path.basename(p), open(p, "rb").read())
for p in small[:8]:
    payload = open(p, "rb").read()[28:]
    for sig in ["m", "(mmf)", "[f]", "{sm}", "(sIsI[s]ss)"]:
        put("qi_value", f"{sig.strip('()[]{}') or 'x'}-{os.path.basename(p)}", sig.encode() + b"\0" + payload)
put("qi_value", "dyn-float-list", b"m\0" + b"\x03\0\0\0[f]" + struct.pack("<I3f", 3, 0.1, -0.2, 0.3))

# tactile: valid frames of every type, back to back, with garbage between.
def crc16(data):
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc

def frame(kind, seq, payload):
    body = bytes([len(payload), kind]) + struct.pack("<H", seq) + payload
    return b"\xa5\x5a" + body + struct.pack("<H", crc16(body))

frames = [
    frame(0x01, 0, bytes([1]) + struct.pack("<H", 500)),
    frame(0x02, 1, b""),
    frame(0x03, 2, bytes([50])),
    frame(0x04, 3, bytes([1]) + struct.pack("<HH", 1500, 20000)),
    frame(0x81, 0, bytes([1, 0, 3, 1, 12, 100]) + struct.pack("<H", 500)),
    frame(0x82, 1, struct.pack("<I", 12345) + bytes([1, 40]) + struct.pack("<H", 15000)),
    frame(0x90, 2, struct.pack("<IH", 1000, 0b101) + struct.pack("<24H", *range(200, 224))),
    frame(0x91, 3, struct.pack("<H", 3) + bytes([0x04, 0])),
    frame(0xE0, 4, bytes([2]) + struct.pack("<H", 7) + b"mpr121 i2c nack"),
]
put("tactile_frames", "all-types", b"\x07\x03\x40\x01\x05\x09\x02\x11" + b"".join(frames))
put("tactile_frames", "garbage-between", b"\x01" * 8 + b"\x00\xa5\xff".join(frames))
put("tactile_frames", "tactile-stream", b"\x3f" * 8 + b"".join(frame(0x90, s, frames[6][6:-2]) for s in range(5)))

# sessions: a small chunked MCAP with JSON messages, plus truncated and bit-flipped copies.
try:
    from mcap.writer import Writer
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=512)
    w.start(profile="", library="softgrasp-fuzz-seed")
    sid = w.register_schema(name="state", encoding="jsonschema", data=b'{"type":"object"}')
    c1 = w.register_channel(topic="/state", message_encoding="json", schema_id=sid)
    c2 = w.register_channel(topic="/events", message_encoding="json", schema_id=sid)
    for i in range(40):
        t = 1_000_000_000 + i * 10_000_000
        w.add_message(channel_id=c1, log_time=t, publish_time=t,
                      data=json.dumps({"t": i * 0.01, "joints": [0.1 * i, -0.2, 0.3, 0.4, 0.0]}).encode())
        if i % 10 == 0:
            w.add_message(channel_id=c2, log_time=t, publish_time=t, data=json.dumps({"event": "tick", "i": i}).encode())
    w.add_metadata("session", {"name": "seed", "robot": "sim"})
    w.finish()
    whole = buf.getvalue()
    put("session_file", "whole.mcap", whole)
    put("session_file", "truncated-half.mcap", whole[: len(whole) // 2])
    put("session_file", "no-summary.mcap", whole[: len(whole) - 200])
    flipped = bytearray(whole)
    flipped[len(flipped) // 3] ^= 0x10
    put("session_file", "bitflip.mcap", bytes(flipped))
except ImportError:
    print("no mcap module: session seeds skipped (use .venv/bin/python)", file=sys.stderr)

# script lines.
for p in glob.glob(os.path.join(root, "sessions/scripts/*.txt")):
    put("command_line", os.path.basename(p), open(p, "rb").read())
put("command_line", "misc.txt", "\n".join([
    "estop too close", "reset", "babble ik samples=300", "train ik epochs=100", "move 0.3,-0.4,0.9,0.85,0",
    "record demo", "expect reach.error < 0.02  # comment", "wait 1.5", "grasp", ":babble",
]).encode())

# configs: first byte picks the parser (0 layout, 1 sim config, 2 joint list).
put("config_toml", "gripper_layout", b"\x00" + open(os.path.join(root, "config/gripper_layout.toml"), "rb").read())
put("config_toml", "sim-config", b"\x01" + b"[arm]\nstep = 0.01\n[camera]\nwidth = 640\nheight = 480\n")
put("config_toml", "joints", b"\x02" + b"0.3,-0.4,0.9,0.85,0")

# camera: 0 cube TOML, 1 intrinsics YAML, 2 XML, 3 JSON.
for p in glob.glob(os.path.join(root, "cubes/*.toml")):
    put("camera_files", "cube-" + os.path.basename(p), b"\x00" + open(p, "rb").read())
yml = b"""%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 600., 0., 320., 0., 600., 240., 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0.1, -0.05, 0., 0., 0. ]
"""
put("camera_files", "intrinsics.yml", b"\x01" + yml)
put("camera_files", "intrinsics.xml", b"\x02" + b"""<?xml version="1.0"?>
<opencv_storage>
<image_width>640</image_width>
<image_height>480</image_height>
<camera_matrix type_id="opencv-matrix"><rows>3</rows><cols>3</cols><dt>d</dt>
  <data>600. 0. 320. 0. 600. 240. 0. 0. 1.</data></camera_matrix>
<distortion_coefficients type_id="opencv-matrix"><rows>1</rows><cols>5</cols><dt>d</dt>
  <data>0.1 -0.05 0. 0. 0.</data></distortion_coefficients>
</opencv_storage>
""")
put("camera_files", "intrinsics.json", b"\x03" + json.dumps({
    "image_width": 640, "image_height": 480,
    "camera_matrix": {"type_id": "opencv-matrix", "rows": 3, "cols": 3, "dt": "d",
                      "data": [600.0, 0.0, 320.0, 0.0, 600.0, 240.0, 0.0, 0.0, 1.0]},
    "distortion_coefficients": {"type_id": "opencv-matrix", "rows": 1, "cols": 5, "dt": "d",
                                "data": [0.1, -0.05, 0.0, 0.0, 0.0]},
}).encode())
