#!/usr/bin/env python3
"""Key-to-screen latency of the TUI while the engine trains (issue 6: under 50 ms).

Runs the real binary in tmux on the simulator, babbles an IK set, starts `train ik` (a long training job
in the engine thread), and while it trains presses keys that switch screens, timing each press until
tmux's screen shows the new screen. tmux's capture-pane polling (every ~2 ms) is included in the figure,
so the true latency is a little lower. Prints a table.

    python3 tui/benches/key_latency.py target/debug/softgrasp [presses]
"""
import statistics, subprocess, sys, time, os, tempfile

binary = sys.argv[1]
presses = int(sys.argv[2]) if len(sys.argv) > 2 else 40
session = f"sg-latency-{os.getpid()}"
logs = tempfile.mkdtemp()


def tmux(*args):
    return subprocess.run(["tmux", *args], capture_output=True, text=True, check=True).stdout


def screen():
    return tmux("capture-pane", "-p", "-t", session)


def wait_for(text, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if text in screen():
            return
        time.sleep(0.01)
    sys.exit(f"screen never showed {text!r}:\n{screen()}")


def command(line):
    tmux("send-keys", "-t", session, ":")
    tmux("send-keys", "-t", session, "-l", line)
    tmux("send-keys", "-t", session, "Enter")


tmux("new-session", "-d", "-s", session, "-x", "160", "-y", "48",
     f"SOFTGRASP_LOG_DIR={logs} {binary} --sim-speed 200; sleep 30")
try:
    wait_for("arm simulator", 20)
    command("babble ik samples=1500")
    wait_for("babble ik done", 120)
    command("train ik epochs=3000")
    wait_for("train ik started", 20)
    # Screens and a text only that screen shows.
    targets = [("3", "camera view"), ("4", "below baseline"), ("2", "ik #"), ("1", "data and models")]
    lat = []
    for i in range(presses):
        key, text = targets[i % len(targets)]
        t0 = time.monotonic()
        tmux("send-keys", "-t", session, key)
        while text not in screen():
            if time.monotonic() - t0 > 2:
                sys.exit(f"key {key} never showed {text!r}:\n{screen()}")
        lat.append((time.monotonic() - t0) * 1000)
        time.sleep(0.05)
    s = screen()
    training = "train ik" in s.splitlines()[0]
    lat.sort()
    print(f"| presses | training all along | median ms | p90 ms | max ms |")
    print(f"|---|---|---|---|---|")
    print(f"| {len(lat)} | {'yes' if training else 'NO (finished early)'} | {statistics.median(lat):.1f} | "
          f"{lat[int(0.9 * len(lat)) - 1]:.1f} | {lat[-1]:.1f} |")
finally:
    subprocess.run(["tmux", "kill-session", "-t", session], capture_output=True)
