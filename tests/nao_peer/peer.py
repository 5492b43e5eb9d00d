#!/usr/bin/env python3
"""A standalone libqi ServiceDirectory hosting an `ALMotion` stand-in, for softgrasp-nao's tests.

It is real libqi (PyPI `qi`): the Rust driver talks to it exactly as to a robot's NAOqi. The service
offers the signatures of NAOqi's C++ ALMotion for the calls softgrasp uses (AL::ALValue arguments travel as
dynamic values `m`). The right arm follows commands at NAO's published max speeds, scaled by the
fraction asked for, and only while its stiffness is above zero (a limp NAO joint does not move).

Usage: peer.py [--port N] [--service-name ALMotion] [--mismatch] [--tls-cert PEM --tls-key PEM]
Prints `READY tcp://127.0.0.1:PORT` on stdout once listening (`READY tcps://...` with TLS).

TLS: the qi wheel on PyPI cannot listen on `tcps://` itself: libqi refuses with "SSL certificates/key missing,
the SSL configuration is incomplete", and its Python binding exposes no way to give the session a certificate
(qi.Session() takes no configuration; there is no setIdentity). So with --tls-cert the libqi
ServiceDirectory listens on a private loopback port and this script terminates TLS in front of it, from the
first byte as libqi's tcps does (checked: libqi's own client, `qi.Session().connect("tcps://...")`, talks
to a service through this front end). Control lines on stdin (one JSON object each),
each answered by one `CTRL {json}` line on stdout:
  {"op": "fail", "method": "getAngles", "message": "...", "count": 1}  next `count` calls raise (-1: all)
  {"op": "delay", "method": "getAngles", "seconds": 2.0}               calls sleep before replying
  {"op": "log"}                                                        calls received since start
  {"op": "state"}                                                      joint positions and stiffness
  {"op": "quit"}
"""

import argparse
import json
import socket
import ssl
import sys
import threading
import time

import os

import qi

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "fixtures"))
from pump import pump  # noqa: E402  (the fixtures' folder is on the path only from here)

# Published facts (shared/reference/nao-right-arm.md): name, min, max, max speed (rad/s).
RIGHT_ARM = [
    ("RShoulderPitch", -2.08567, 2.08567, 8.26797),
    ("RShoulderRoll", -1.32645, 0.314159, 7.19407),
    ("RElbowYaw", -2.08567, 2.08567, 8.26797),
    ("RElbowRoll", 0.0349066, 1.54462, 7.19407),
    ("RWristYaw", -1.82387, 1.82387, 24.6229),
    ("RHand", 0.0, 1.0, 1.0),
]
CHAINS = {"RArm": [j[0] for j in RIGHT_ARM]}
# NAO's crouched rest pose for the right arm, and where wakeUp puts it (StandInit-like).
REST = [1.42, -0.12, 1.19, 0.42, 0.1, 0.3]
STAND = [1.40, -0.25, 1.39, 0.99, 0.0, 0.25]


class Joint:
    def __init__(self, name, lo, hi, vmax, start):
        self.name, self.lo, self.hi, self.vmax = name, lo, hi, vmax
        self.origin = start  # position when the current motion started
        self.t0 = time.monotonic()
        self.target = start
        self.speed = 0.0  # rad/s of the current motion
        self.commanded = start
        # Stiffness: linear ramp s0 -> s1 over [st0, st1].
        self.s0 = self.s1 = 0.0
        self.st0 = self.st1 = self.t0

    def stiffness(self, now):
        if now >= self.st1 or self.st1 <= self.st0:
            return self.s1
        return self.s0 + (self.s1 - self.s0) * (now - self.st0) / (self.st1 - self.st0)

    def position(self, now):
        d = self.target - self.origin
        travelled = self.speed * (now - self.t0)
        if abs(d) <= travelled:
            return self.target
        return self.origin + (travelled if d > 0 else -travelled)

    def move(self, angle, fraction, now):
        fraction = min(max(fraction, 0.0), 1.0)
        here = self.position(now)
        self.origin, self.t0 = here, now
        self.commanded = min(max(angle, self.lo), self.hi)
        # A limp joint does not follow (it keeps the command for when stiffness comes back).
        if self.stiffness(now) > 0.0:
            self.target, self.speed = self.commanded, self.vmax * fraction
        else:
            self.target, self.speed = here, 0.0

    def ramp(self, value, duration, now):
        self.s0, self.st0 = self.stiffness(now), now
        self.s1, self.st1 = min(max(value, 0.0), 1.0), now + max(duration, 0.0)


def as_list(x):
    return list(x) if isinstance(x, (list, tuple)) else [x]


class Motion:
    def __init__(self, mismatch):
        self.lock = threading.Lock()
        now = time.monotonic()
        self.joints = {n: Joint(n, lo, hi, v, REST[i]) for i, (n, lo, hi, v) in enumerate(RIGHT_ARM)}
        self.fail = {}  # method -> [message, remaining count (-1 = forever)]
        self.delay = {}  # method -> seconds
        self.log = []  # every call: [monotonic time, method, args]
        self.t_start = now
        self.mismatch = mismatch

    # --- helpers -------------------------------------------------------------------------------------
    @qi.nobind
    def _names(self, method, names):
        out = []
        for n in as_list(names):
            if not isinstance(n, str):
                raise RuntimeError("ALMotion::%s: joint names must be strings, got %r" % (method, n))
            if n in CHAINS:
                out.extend(CHAINS[n])
            elif n in self.joints:
                out.append(n)
            else:
                raise RuntimeError("ALMotion::%s: unknown joint or chain name %r" % (method, n))
        return out

    @qi.nobind
    def _values(self, method, names, values):
        values = as_list(values)
        if len(values) == 1 and len(names) > 1:
            values = values * len(names)
        if len(values) != len(names):
            raise RuntimeError(
                "ALMotion::%s: %d names but %d values" % (method, len(names), len(values)))
        try:
            return [float(v) for v in values]
        except (TypeError, ValueError):
            raise RuntimeError("ALMotion::%s: values must be numbers, got %r" % (method, values))

    @qi.nobind
    def _enter(self, method, args):
        """Log the call, then apply the configured failure mode (delay, error)."""
        with self.lock:
            self.log.append([time.monotonic() - self.t_start, method, args])
            delay = self.delay.get(method, 0.0)
            fail = self.fail.get(method)
            if fail is not None and fail[1] != 0:
                if fail[1] > 0:
                    fail[1] -= 1
                message = fail[0]
            else:
                message = None
        if delay > 0:
            time.sleep(delay)
        if message is not None:
            raise RuntimeError(message)

    # --- the ALMotion methods softgrasp uses, with NAOqi's signatures --------------------------------
    @qi.bind(returnType=qi.Void, paramsType=[qi.Dynamic, qi.Dynamic, qi.Float])
    def setAngles(self, names, angles, fractionMaxSpeed):
        self._enter("setAngles", [names, angles, fractionMaxSpeed])
        names = self._names("setAngles", names)
        angles = self._values("setAngles", names, angles)
        now = time.monotonic()
        with self.lock:
            for n, a in zip(names, angles):
                self.joints[n].move(a, fractionMaxSpeed, now)

    @qi.bind(returnType=qi.Void, paramsType=[qi.Dynamic, qi.Dynamic, qi.Float])
    def changeAngles(self, names, changes, fractionMaxSpeed):
        self._enter("changeAngles", [names, changes, fractionMaxSpeed])
        names = self._names("changeAngles", names)
        changes = self._values("changeAngles", names, changes)
        now = time.monotonic()
        with self.lock:
            for n, c in zip(names, changes):
                j = self.joints[n]
                j.move(j.commanded + c, fractionMaxSpeed, now)

    @qi.bind(returnType=qi.List(qi.Float), paramsType=[qi.Dynamic, qi.Bool])
    def getAngles(self, names, useSensors):
        self._enter("getAngles", [names, useSensors])
        names = self._names("getAngles", names)
        now = time.monotonic()
        with self.lock:
            if useSensors:
                return [self.joints[n].position(now) for n in names]
            return [self.joints[n].commanded for n in names]

    @qi.bind(returnType=qi.Void, paramsType=[qi.Dynamic, qi.Dynamic])
    def setStiffnesses(self, names, stiffnesses):
        self._enter("setStiffnesses", [names, stiffnesses])
        names = self._names("setStiffnesses", names)
        values = self._values("setStiffnesses", names, stiffnesses)
        now = time.monotonic()
        with self.lock:
            for n, v in zip(names, values):
                self.joints[n].ramp(v, 0.0, now)

    @qi.bind(returnType=qi.List(qi.Float), paramsType=[qi.Dynamic])
    def getStiffnesses(self, names):
        self._enter("getStiffnesses", [names])
        names = self._names("getStiffnesses", names)
        now = time.monotonic()
        with self.lock:
            return [self.joints[n].stiffness(now) for n in names]

    @qi.bind(returnType=qi.Void, paramsType=[qi.Dynamic, qi.Dynamic, qi.Dynamic])
    def stiffnessInterpolation(self, names, stiffnessLists, timeLists):
        # NAOqi blocks until the interpolation is done; so does this stand-in.
        self._enter("stiffnessInterpolation", [names, stiffnessLists, timeLists])
        names = self._names("stiffnessInterpolation", names)
        values = self._values("stiffnessInterpolation", names, stiffnessLists)
        times = self._values("stiffnessInterpolation", names, timeLists)
        now = time.monotonic()
        with self.lock:
            for n, v, t in zip(names, values, times):
                self.joints[n].ramp(v, t, now)
        time.sleep(max(times) if times else 0.0)

    @qi.bind(returnType=qi.Void, paramsType=[qi.Dynamic, qi.Dynamic, qi.Float])
    def angleInterpolationWithSpeed(self, names, targetAngles, maxSpeedFraction):
        self._enter("angleInterpolationWithSpeed", [names, targetAngles, maxSpeedFraction])
        names = self._names("angleInterpolationWithSpeed", names)
        angles = self._values("angleInterpolationWithSpeed", names, targetAngles)
        self._go(names, angles, maxSpeedFraction)

    @qi.nobind
    def _go(self, names, angles, fraction):
        """Move and block until every joint arrives (as NAOqi's blocking calls do)."""
        now = time.monotonic()
        with self.lock:
            for n, a in zip(names, angles):
                self.joints[n].move(a, fraction, now)
            end = max(
                [now] + [now + abs(j.target - j.origin) / j.speed
                         for j in (self.joints[n] for n in names) if j.speed > 0])
        time.sleep(max(0.0, end - now))

    @qi.bind(returnType=qi.Void, paramsType=[])
    def wakeUp(self):
        self._enter("wakeUp", [])
        now = time.monotonic()
        with self.lock:
            for j in self.joints.values():
                j.ramp(1.0, 0.0, now)
        self._go([j[0] for j in RIGHT_ARM], STAND, 0.2)

    @qi.bind(returnType=qi.Void, paramsType=[])
    def rest(self):
        self._enter("rest", [])
        self._go([j[0] for j in RIGHT_ARM], REST, 0.2)
        now = time.monotonic()
        with self.lock:
            for j in self.joints.values():
                j.ramp(0.0, 0.0, now)

    @qi.bind(returnType=qi.Bool, paramsType=[])
    def robotIsWakeUp(self):
        self._enter("robotIsWakeUp", [])
        now = time.monotonic()
        with self.lock:
            return all(j.stiffness(now) > 0.0 for j in self.joints.values())

    # --- control -------------------------------------------------------------------------------------
    @qi.nobind
    def control(self, req):
        op = req.get("op")
        with self.lock:
            if op == "fail":
                self.fail[req["method"]] = [req.get("message", "injected failure"), req.get("count", 1)]
                return {"ok": True}
            if op == "delay":
                self.delay[req["method"]] = float(req["seconds"])
                return {"ok": True}
            if op == "log":
                return {"ok": True, "log": self.log}
            if op == "state":
                now = time.monotonic()
                return {"ok": True,
                        "angles": {n: j.position(now) for n, j in self.joints.items()},
                        "commanded": {n: j.commanded for n, j in self.joints.items()},
                        "stiffness": {n: j.stiffness(now) for n, j in self.joints.items()}}
        return {"ok": False, "error": "unknown op %r" % op}


class MismatchedMotion(Motion):
    """getAngles with a typed first argument `(sb)`, as a naive Python stand-in would offer: a real
    ALMotion takes `(mb)`, so the driver must refuse this service with a clear error."""

    @qi.bind(returnType=qi.List(qi.Float), paramsType=[qi.String, qi.Bool])
    def getAngles(self, names, useSensors):
        return Motion.getAngles(self, names, useSensors)


def tls_front(port, cert, key, backend_port):
    """Listen on `port` with TLS; forward each connection's plaintext to libqi on `backend_port`."""
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.load_cert_chain(cert, key)
    lsock = socket.socket()
    lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    lsock.bind(("127.0.0.1", port))
    lsock.listen(16)

    def serve():
        while True:
            conn, _ = lsock.accept()
            conn.settimeout(5.0)
            try:
                tls = ctx.wrap_socket(conn, server_side=True)
            except (ssl.SSLError, OSError) as e:
                print("peer: TLS handshake failed: %s" % e, file=sys.stderr, flush=True)
                conn.close()
                continue
            tls.settimeout(None)
            backend = socket.create_connection(("127.0.0.1", backend_port))
            backend.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            tls.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            threading.Thread(target=pump, args=(tls, backend), daemon=True).start()
            threading.Thread(target=pump, args=(backend, tls), daemon=True).start()

    threading.Thread(target=serve, daemon=True).start()
    return lsock.getsockname()[1]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--port", type=int, default=0)
    p.add_argument("--service-name", default="ALMotion")
    p.add_argument("--mismatch", action="store_true",
                   help="offer getAngles::(sb) instead of NAOqi's getAngles::(mb)")
    p.add_argument("--tls-cert", help="serve TLS on --port with this certificate (PEM)")
    p.add_argument("--tls-key", help="the certificate's private key (PEM)")
    a = p.parse_args()

    session = qi.Session()
    session.listenStandalone("tcp://127.0.0.1:%d" % (0 if a.tls_cert else a.port))
    motion = MismatchedMotion(True) if a.mismatch else Motion(False)
    session.registerService(a.service_name, motion)
    endpoint = [e for e in session.endpoints() if e.startswith("tcp://127.0.0.1")][0]
    if a.tls_cert:
        port = tls_front(a.port, a.tls_cert, a.tls_key, int(endpoint.rsplit(":", 1)[1]))
        endpoint = "tcps://127.0.0.1:%d" % port
    print("READY %s" % endpoint, flush=True)

    for line in sys.stdin:
        line = line.strip()
        if not line:
            continue
        try:
            req = json.loads(line)
        except ValueError as e:
            print("CTRL " + json.dumps({"ok": False, "error": str(e)}), flush=True)
            continue
        if req.get("op") == "quit":
            print("CTRL " + json.dumps({"ok": True}), flush=True)
            break
        print("CTRL " + json.dumps(motion.control(req)), flush=True)
    session.close()


if __name__ == "__main__":
    main()
