#!/usr/bin/env python3
"""Capture qi messages between a real libqi client and the peer, for softgrasp-nao's codec fixtures.

Starts peer.py, puts a small TCP proxy in front of it, drives the reference libqi Python client through
the proxy (connect, look up ALMotion, metaObject, setAngles, getAngles, a call that raises, a call that the
client cancels), and writes every message, split on the 28-byte header, to OUT_DIR as
`NNN-<c2s|s2c>-<type>-s<service>-o<object>-a<action>.bin` (header + payload, as on the wire).

Usage: capture.py OUT_DIR
"""

import os
import socket
import struct
import subprocess
import sys
import threading
import time

import qi

HERE = os.path.dirname(os.path.abspath(__file__))
TYPES = {1: "call", 2: "reply", 3: "error", 4: "post", 5: "event", 6: "capability", 7: "cancel",
         8: "canceled"}


class Capture:
    def __init__(self, out_dir):
        self.out_dir = out_dir
        self.n = 0
        self.lock = threading.Lock()

    def save(self, direction, frame):
        mid, size, version, mtype, flags, service, obj, action = struct.unpack("<IIHBBIII", frame[4:28])
        with self.lock:
            self.n += 1
            name = "%03d-%s-%s-s%d-o%d-a%d.bin" % (
                self.n, direction, TYPES.get(mtype, "t%d" % mtype), service, obj, action)
            with open(os.path.join(self.out_dir, name), "wb") as f:
                f.write(frame)


def pump(src, dst, direction, capture):
    buf = b""
    while True:
        try:
            data = src.recv(65536)
        except OSError:
            data = b""
        if not data:
            break
        dst.sendall(data)
        buf += data
        while len(buf) >= 28:
            size = struct.unpack("<I", buf[8:12])[0]
            if len(buf) < 28 + size:
                break
            capture.save(direction, buf[:28 + size])
            buf = buf[28 + size:]
    try:
        dst.shutdown(socket.SHUT_WR)
    except OSError:
        pass


def proxy(listener, target_port, capture):
    while True:
        try:
            client, _ = listener.accept()
        except OSError:
            return
        server = socket.create_connection(("127.0.0.1", target_port))
        threading.Thread(target=pump, args=(client, server, "c2s", capture), daemon=True).start()
        threading.Thread(target=pump, args=(server, client, "s2c", capture), daemon=True).start()


def main():
    out_dir = sys.argv[1]
    os.makedirs(out_dir, exist_ok=True)
    peer = subprocess.Popen([sys.executable, os.path.join(HERE, "peer.py")],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    def answer(prefix):
        # libqi logs to stdout too: skip its lines.
        while True:
            line = peer.stdout.readline()
            if not line or line.startswith(prefix):
                return line

    line = answer("READY ")
    assert line.startswith("READY "), line
    peer_port = int(line.split(":")[-1])

    def control(req):
        peer.stdin.write(req + "\n")
        peer.stdin.flush()
        return answer("CTRL ")

    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(4)
    port = listener.getsockname()[1]
    capture = Capture(out_dir)
    threading.Thread(target=proxy, args=(listener, peer_port, capture), daemon=True).start()

    s = qi.Session()
    s.connect("tcp://127.0.0.1:%d" % port)
    m = s.service("ALMotion")
    m.setStiffnesses("RArm", 1.0)
    m.setAngles(["RShoulderPitch", "RElbowRoll"], [0.5, 0.6], 0.25)
    print(m.getAngles("RArm", True))
    print(m.getStiffnesses("RArm"))
    try:
        m.setAngles("NoSuchJoint", 0.1, 0.1)
    except RuntimeError as e:
        print("error as expected:", str(e).splitlines()[0])
    control('{"op": "delay", "method": "getAngles", "seconds": 1.0}')
    fut = m.getAngles("RArm", True, _async=True)
    time.sleep(0.2)
    fut.cancel()
    time.sleep(1.5)
    control('{"op": "delay", "method": "getAngles", "seconds": 0}')
    s.close()
    time.sleep(0.3)
    control('{"op": "quit"}')
    peer.wait(5)
    listener.close()


if __name__ == "__main__":
    main()
