#!/usr/bin/env python3
"""A Foxglove WebSocket client (PyPI `websockets`, not the Foxglove SDK): speaks the protocol to a
`softgrasp --foxglove` server, as the Foxglove app does, and reports what it received.

Usage: foxglove_ws_client.py ws://HOST:PORT [--seconds S] [--mode subscribe|garbage|flood]
                             [--connect-timeout S]

- subscribe (default): negotiate subprotocol `foxglove.sdk.v1`, read `serverInfo`, subscribe to every
  channel `advertise`d (now and later), and count the binary MessageData frames (opcode 1, u32
  subscription id, u64 log time, payload) per topic for S seconds. Protobuf payloads are decoded with
  Foxglove's published classes (`foxglove-schemas-protobuf`), JSON ones with json.
- garbage: as subscribe, but first sends what a hostile client would (text that is not JSON, unknown
  ops, a client `advertise` and a `publish` the read-only server must refuse, binary frames with bogus
  opcodes), then subscribes and counts: the server must still serve it.
- flood: subscribes, then sends garbage frames as fast as it can for S seconds while reading nothing
  back (its queue on the server fills and drops).

Prints one JSON object: {"mode", "server_info", "topics": {topic: {"count", "schema", "first_ns",
"last_ns", "rate_hz_clock", "decoded"}}, "errors": [...], "sent_garbage": n, "status": [...]}.
The rates are per second of the messages' own log times (the engine's clock), so they hold whether the
run is paced to the wall clock or as fast as the machine goes.
"""
import asyncio
import importlib
import json
import struct
import sys
import time

try:
    import websockets
except ImportError:
    print("foxglove_ws_client.py: install `websockets` (.venv/bin/pip install websockets)", file=sys.stderr)
    sys.exit(2)

SUBPROTOCOL = "foxglove.sdk.v1"


def decoder(schema_name, encoding):
    if encoding == "json":
        return lambda b: json.loads(b)
    if encoding == "protobuf" and schema_name.startswith("foxglove."):
        short = schema_name.split(".", 1)[1]
        cls = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2"), short)

        def dec(b):
            m = cls()
            m.ParseFromString(b)
            return m

        return dec
    return None


GARBAGE = [
    "this is not json",
    "{",
    json.dumps({"op": "noSuchOp"}),
    json.dumps({"op": "advertise", "channels": [{"id": 1, "topic": "/cmd", "encoding": "json", "schemaName": "x"}]}),
    json.dumps({"op": "subscribe", "subscriptions": [{"id": "x", "channelId": -1}]}),
    json.dumps({"op": "setParameters", "parameters": [{"name": "stiffness", "value": 0}]}),
    json.dumps({"op": "callService", "serviceId": 1, "callId": 1, "encoding": "json"}),
    b"\x01\x00\x00\x00\x01{\"target\": [0,0,0,0,0]}",
    b"\xff" * 64,
    b"",
]


async def run(url, seconds, mode, connect_timeout):
    report = {"mode": mode, "server_info": None, "topics": {}, "errors": [], "sent_garbage": 0, "status": []}
    deadline = time.monotonic() + connect_timeout
    ws = None
    while ws is None:
        try:
            ws = await websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=2)
        except (OSError, websockets.exceptions.WebSocketException) as e:
            if time.monotonic() > deadline:
                report["errors"].append(f"connect: {e}")
                return report
            await asyncio.sleep(0.1)
    report["subprotocol"] = ws.subprotocol
    channels, subs = {}, {}
    next_sub = [1]

    async def subscribe(new):
        subscriptions = []
        for c in new:
            sid = next_sub[0]
            next_sub[0] += 1
            subs[sid] = c
            subscriptions.append({"id": sid, "channelId": c["id"]})
        if subscriptions:
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    if mode == "garbage":
        for g in GARBAGE:
            await ws.send(g)
            report["sent_garbage"] += 1

    async def flood():
        junk = [g for g in GARBAGE if g] + [b"\x02" + b"\x00" * 4096]
        i = 0
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                # The server may stop reading a client that floods it (TCP backpressure): a send that
                # cannot go out before the end is where the flood stops.
                await asyncio.wait_for(ws.send(junk[i % len(junk)]), timeout=max(0.01, end - time.monotonic()))
            except asyncio.TimeoutError:
                report["flood_blocked"] = True
                break
            report["sent_garbage"] += 1
            i += 1
            if i % 50 == 0:
                await asyncio.sleep(0)  # let the connection's own tasks run; never read

    end = time.monotonic() + seconds
    flooding = None
    try:
        while time.monotonic() < end:
            if flooding is not None:
                await asyncio.sleep(min(0.1, max(0.0, end - time.monotonic())))
                if flooding.done():
                    break
                continue
            try:
                msg = await asyncio.wait_for(ws.recv(), timeout=max(0.01, end - time.monotonic()))
            except asyncio.TimeoutError:
                break
            if isinstance(msg, str):
                m = json.loads(msg)
                op = m.get("op")
                if op == "serverInfo":
                    report["server_info"] = m
                elif op == "advertise":
                    new = []
                    for c in m.get("channels", []):
                        c["decode"] = decoder(c.get("schemaName", ""), c.get("encoding", ""))
                        channels[c["id"]] = c
                        new.append(c)
                    await subscribe(new)
                    if mode == "flood" and flooding is None:
                        flooding = asyncio.ensure_future(flood())
                elif op == "status":
                    text = m.get("message") or ""
                    report["status"].append(text)
                    # The SDK's server can answer a subscription sent right after a channel's advertise
                    # with "Unknown channel ID" (seen once in CI, replaying into the server): the channel
                    # reaches the connection's table just after the advertise went out. Ask again, a few
                    # times, as a client that wants the channel would; a channel that is really gone
                    # stays without data, and the caller's checks see it.
                    if text.startswith("Unknown channel ID: "):
                        try:
                            cid = int(text.rsplit(" ", 1)[1])
                        except ValueError:
                            cid = None
                        tries = report.setdefault("resubscribed", {})
                        if cid in channels and tries.get(str(cid), 0) < 5:
                            tries[str(cid)] = tries.get(str(cid), 0) + 1
                            await asyncio.sleep(0.2)
                            await subscribe([channels[cid]])
                continue
            if len(msg) < 13 or msg[0] != 1:
                continue
            sid, log_ns = struct.unpack_from("<IQ", msg, 1)
            c = subs.get(sid)
            if c is None:
                report["errors"].append(f"data for unknown subscription {sid}")
                continue
            t = report["topics"].setdefault(
                c["topic"], {"count": 0, "schema": c.get("schemaName"), "first_ns": log_ns, "last_ns": log_ns,
                             "decoded": 0},
            )
            t["count"] += 1
            t["first_ns"] = min(t["first_ns"], log_ns)
            t["last_ns"] = max(t["last_ns"], log_ns)
            if c["decode"] is not None:
                try:
                    c["decode"](msg[13:])
                    t["decoded"] += 1
                except Exception as e:  # noqa: BLE001 - a payload that does not decode is the finding
                    report["errors"].append(f"{c['topic']}: {e}")
    except websockets.exceptions.ConnectionClosed as e:
        report["errors"].append(f"closed: {e}")
    if flooding is not None:
        flooding.cancel()
    try:
        await asyncio.wait_for(ws.close(), timeout=2)
    except (asyncio.TimeoutError, websockets.exceptions.WebSocketException):
        report["close_timed_out"] = True
    for t in report["topics"].values():
        span = (t["last_ns"] - t["first_ns"]) / 1e9
        t["rate_hz_clock"] = (t["count"] - 1) / span if span > 0 else None
    return report


def main():
    args = sys.argv[1:]
    if not args or args[0].startswith("--"):
        print(__doc__, file=sys.stderr)
        return 2

    def opt(name, default):
        return args[args.index(name) + 1] if name in args else default

    seconds = float(opt("--seconds", "5"))
    mode = opt("--mode", "subscribe")
    if mode not in ("subscribe", "garbage", "flood"):
        print(f"--mode {mode}: expected subscribe, garbage or flood", file=sys.stderr)
        return 2
    report = asyncio.run(run(args[0], seconds, mode, float(opt("--connect-timeout", "20"))))
    print(json.dumps(report, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
