#!/usr/bin/env python3
"""OpenCV's own ArUco pipeline in Python, next to softgrasp's (drivers/camera), on the same images.

Needs the venv with OpenCV's contrib bindings (scripts/install-deps.sh makes it), at the workspace root:
    python3 -m venv .venv && .venv/bin/pip install "opencv-contrib-python-headless>=4.7,<5" numpy

Modes:

  reference JOB.json OUT.json
      The accuracy test's reference (drivers/camera/tests/accuracy.rs writes JOB.json): for each image,
      cv2.aruco.ArucoDetector with sub-pixel corner refinement, then cv2.solvePnP (ITERATIVE, no guess)
      over every corner of the cube's markers that were found. Writes one result per image.

  bench [--runs N] [--image PNG] [--system-python /usr/bin/python3]
      Speed, side by side in one run: detection on a 640x480 frame by OpenCV's Python bindings (the
      venv's pip wheel, and Debian's python3-opencv 4.6 under the system Python: the same OpenCV the
      Rust code links), each with OpenCV's default parameters and with softgrasp's, and by softgrasp (its
      `camera_bench` example, built in release mode), plus softgrasp's capture-to-pose latency from a
      video file. Prints a table. --clock cpu times each run on its thread's CPU time instead of the
      wall clock, steadier on a shared machine.

  sweep IMAGE... [--runs N] [--rounds R]
      The goal's ratio on many frames (e.g. the recall fixture's, tests/fixtures/real_images.py): per
      image, softgrasp's markers (camera_bench, as built) against the pip wheel's ArucoDetector with
      default parameters and sub-pixel corners, both on one thread, in rounds taken in turn; one line per
      image (p10 and median of each, the p10 ratio), then the worst ratios.

  time IMAGE RUNS DICTIONARY [PARAMS_JSON]
      One Python timing (what `bench` runs under the other interpreter): JSON on stdout.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

try:
    import cv2
    import numpy as np
except ImportError as e:  # the tests look for this message
    sys.stderr.write(
        "camera_compare.py: %s. Create the venv with:\n"
        '  python3 -m venv .venv && .venv/bin/pip install "opencv-contrib-python-headless>=4.7,<5" numpy\n'
        % e
    )
    sys.exit(3)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def make_detector(dictionary_name, win_size=None, params_json=None):
    """A detect(gray) -> (corners, ids) function. Sub-pixel corners by default; `params_json` (softgrasp's
    detector parameters, from camera_bench) replaces them. OpenCV 4.7+ has cv2.aruco.ArucoDetector;
    4.6 (Debian's python3-opencv) the free function cv2.aruco.detectMarkers."""
    if not hasattr(cv2, "aruco"):
        sys.stderr.write("camera_compare.py: cv2 %s has no aruco module (need the contrib build)\n" % cv2.__version__)
        sys.exit(3)
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary_name))
    modern = hasattr(cv2.aruco, "ArucoDetector")
    params = cv2.aruco.DetectorParameters() if modern else cv2.aruco.DetectorParameters_create()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    if win_size is not None:
        params.cornerRefinementWinSize = win_size
    for name, value in (params_json or {}).items():
        setattr(params, name, value)
    if modern:
        detector = cv2.aruco.ArucoDetector(dictionary, params)

        def detect(gray):
            corners, ids, _ = detector.detectMarkers(gray)
            return corners, ids

    else:

        def detect(gray):
            corners, ids, _ = cv2.aruco.detectMarkers(gray, dictionary, parameters=params)
            return corners, ids

    return detect


def reference(job_path, out_path):
    with open(job_path) as f:
        job = json.load(f)
    k = np.array(job["camera_matrix"], dtype=np.float64)
    dist = np.array(job["distortion"], dtype=np.float64)
    detect = make_detector(job["dictionary"])
    cube_markers = {int(mid): np.array(c, dtype=np.float64) for mid, c in job["markers"].items()}
    results = []
    for path in job["images"]:
        img = cv2.imread(path, cv2.IMREAD_COLOR)
        if img is None:
            results.append({"image": path, "found": False, "error": "unreadable"})
            continue
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        corners, ids = detect(gray)
        obj, pts, used = [], [], []
        if ids is not None:
            for c, i in zip(corners, ids.flatten()):
                if int(i) in cube_markers:
                    obj.append(cube_markers[int(i)])
                    pts.append(c.reshape(4, 2).astype(np.float64))
                    used.append(int(i))
        if not obj:
            results.append({"image": path, "found": False, "markers": []})
            continue
        obj = np.concatenate(obj)
        pts = np.concatenate(pts)
        ok, rvec, tvec = cv2.solvePnP(obj, pts, k, dist)
        if not ok:
            results.append({"image": path, "found": False, "markers": used})
            continue
        proj, _ = cv2.projectPoints(obj, rvec, tvec, k, dist)
        rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - pts) ** 2, axis=1))))
        results.append(
            {
                "image": path,
                "found": True,
                "markers": used,
                "rvec": rvec.flatten().tolist(),
                "tvec": tvec.flatten().tolist(),
                "reprojection_px": rms,
            }
        )
    with open(out_path, "w") as f:
        json.dump({"opencv_version": cv2.__version__, "results": results}, f)


def clock():
    """The clock runs are timed on (SOFTGRASP_BENCH_CLOCK, set by --clock): wall time, or this thread's
    CPU time, which a loaded machine disturbs far less (a run's wall time is then mostly whether it got a
    core)."""
    return time.thread_time if os.environ.get("SOFTGRASP_BENCH_CLOCK") == "cpu" else time.perf_counter


def time_python(gray, dictionary_name, runs, params_json=None):
    cv2.setNumThreads(int(os.environ.get("SOFTGRASP_BENCH_THREADS", "-1")))
    detect = make_detector(dictionary_name, params_json=params_json)
    for _ in range(5):
        detect(gray)
    now = clock()
    times = []
    n = 0
    for _ in range(runs):
        t0 = now()
        corners, ids = detect(gray)
        times.append(now() - t0)
        n = 0 if ids is None else len(ids)
    return times, n


def time_mode(image, runs, dictionary_name, params_text):
    img = cv2.imread(image, cv2.IMREAD_COLOR)
    if img is None:
        sys.exit("camera_compare.py: cannot read %s" % image)
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    params_json = json.loads(params_text) if params_text else None
    times, n = time_python(gray, dictionary_name, runs, params_json)
    print(json.dumps({"version": cv2.__version__, "markers": n, "samples_ms": [t * 1000.0 for t in times]}))


def other_python(python, image, runs, dictionary_name, params_json):
    """The same timing under another interpreter (Debian's python3 with python3-opencv 4.6); None if it
    has no cv2."""
    cmd = [python, os.path.abspath(__file__), "time", image, str(runs), dictionary_name]
    if params_json is not None:
        cmd.append(json.dumps(params_json))
    run = subprocess.run(cmd, capture_output=True, text=True)
    if run.returncode != 0:
        sys.stderr.write("camera_compare.py: %s has no usable cv2 (%s); install python3-opencv\n" % (
            python, run.stderr.strip().splitlines()[-1:] or ""))
        return None
    return json.loads(run.stdout)


def summary(times):
    return summary_ms([t * 1000.0 for t in times])


def summary_ms(values):
    """median, p90, mean and p10 (on a loaded machine the runs no other process interrupted)."""
    ms = sorted(values)
    return statistics.median(ms), ms[int(0.9 * (len(ms) - 1))], statistics.mean(ms), ms[int(0.1 * (len(ms) - 1))]


def bench(args):
    cargo_target = os.environ.get("CARGO_TARGET_DIR", os.path.join(REPO, "target"))
    if not args.no_build:
        build = subprocess.run(
            ["cargo", "build", "--release", "-q", "-p", "softgrasp-camera", "--example", "camera_bench"],
            cwd=REPO,
        )
        if build.returncode != 0:
            sys.exit("camera_compare.py: cargo build of the camera_bench example failed")
    exe = os.path.join(cargo_target, "release", "examples", "camera_bench")
    with tempfile.TemporaryDirectory() as tmp:
        image = args.image
        if image is None:
            # softgrasp renders the scene (hand cube + two targets at ~80 cm) and saves it; both time it.
            image = os.path.join(tmp, "scene.png")
            subprocess.run([exe, "render", image], check=True)
        img = cv2.imread(image, cv2.IMREAD_COLOR)
        if img is None:
            sys.exit("camera_compare.py: cannot read %s" % image)
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        # Every pipeline runs a share of its runs in each of several rounds, in turn: the machine is shared
        # and its load drifts, and pooling the rounds gives every column the same mix of it.
        rounds = max(1, min(args.rounds, args.runs))
        per_round = max(1, args.runs // rounds)
        labels = [("pip", None), ("pip", "ours"), ("system", None), ("system", "ours")]
        py = {k: [] for k in labels}
        py_n = {}
        versions = {"pip": cv2.__version__}
        rust = {"plain": [], "markers": [], "full": []}
        rs = None
        for _ in range(rounds):
            out = subprocess.run(
                [exe, "detect", image, str(per_round)], check=True, capture_output=True, text=True
            ).stdout
            rs = json.loads(out)
            for k in rust:
                rust[k] += rs["samples_ms"][k]
            for which, p in labels:
                params = rs["params"] if p == "ours" else None
                if which == "pip":
                    times, n = time_python(gray, args.dictionary, per_round, params)
                    py[(which, p)] += [t * 1000.0 for t in times]
                    py_n[(which, p)] = n
                else:
                    other = other_python(args.system_python, image, per_round, args.dictionary, params)
                    if other is None:
                        continue
                    versions["system"] = other["version"]
                    py[(which, p)] += other["samples_ms"]
                    py_n[(which, p)] = other["markers"]
        columns = []
        for (which, p), ms in py.items():
            if not ms:
                continue
            name = ("pip cv2 %s Python" % versions["pip"]) if which == "pip" else (
                "Debian cv2 %s Python (%s)" % (versions["system"], args.system_python))
            label = "softgrasp's parameters" if p == "ours" else "default parameters, sub-pixel corners"
            columns.append(("%s, %s" % (name, label), py_n[(which, p)]) + summary_ms(ms))
        ours = rs["params"]
        for k, prefix in (("plain", "plain_"), ("markers", "markers_"), ("full", "")):
            (rs[prefix + "median_ms"], rs[prefix + "p90_ms"], rs[prefix + "mean_ms"],
             rs[prefix + "p10_ms"]) = summary_ms(rust[k])
        lat = None
        if not args.skip_latency:
            video = os.path.join(tmp, "scene.avi")
            lat = json.loads(
                subprocess.run([exe, "latency", video, str(min(args.runs, 100))], check=True, capture_output=True, text=True).stdout
            )
    goal = columns[0][2]
    goal10 = columns[0][5]
    print("ArUco detection on a %dx%d grey frame, %d runs each in %d rounds taken in turn; softgrasp on OpenCV %s" % (
        img.shape[1], img.shape[0], rounds * per_round, rounds, rs.get("opencv_version", "?")))
    print("clock: %s" % ("each thread's CPU time" if os.environ["SOFTGRASP_BENCH_CLOCK"] == "cpu" else "wall time"))
    print("softgrasp's parameters: %s; OpenCV threads: %s; softgrasp's C heap: %s" % (
        json.dumps(rs["params"]), os.environ["SOFTGRASP_BENCH_THREADS"],
        "kept for reuse, as the binary sets it (softgrasp_camera::heap)" if rs.get("heap_tuned") else "glibc defaults"))
    print("| pipeline | markers | p10 ms | median ms | p90 ms | mean ms | p10 / pip default | median / pip default |")
    print("|---|---|---|---|---|---|---|---|")
    rows = list(columns)
    rows.append(("softgrasp candidates and decoding alone, no corner refinement (OpenCV %s thresholds, contours, warps)" % rs["opencv_version"],
                 rs["plain_markers"], rs["plain_median_ms"], rs["plain_p90_ms"], rs["plain_mean_ms"], rs["plain_p10_ms"]))
    rows.append(("softgrasp markers (detect_markers: OpenCV contour corners, edge lines, edge model)", rs["markers"],
                 rs["markers_median_ms"], rs["markers_p90_ms"], rs["markers_mean_ms"], rs["markers_p10_ms"]))
    rows.append(("softgrasp markers + cube poses (%d cubes)" % rs["cubes"], rs["markers"],
                 rs["median_ms"], rs["p90_ms"], rs["mean_ms"], rs["p10_ms"]))
    for label, n, med, p90, mean, p10 in rows:
        print("| %s | %d | %.2f | %.2f | %.2f | %.2f | %.2fx | %.2fx |" % (
            label, n, p10, med, p90, mean, p10 / goal10, med / goal))
    ours10, ours = rs["markers_p10_ms"], rs["markers_median_ms"]
    print("goal: softgrasp markers within 1.2x of pip cv2 %s's ArucoDetector with its defaults: p10 %.2fx (%s), median %.2fx (%s)" % (
        cv2.__version__, ours10 / goal10, "met" if ours10 <= 1.2 * goal10 else "NOT met",
        ours / goal, "met" if ours <= 1.2 * goal else "NOT met"))
    if lat is None:
        return
    print()
    print("Capture-to-pose latency (softgrasp CubeCamera on a %d-frame MJPG video, read + decode + detect + pose):" % lat["frames"])
    print("| stage | median ms | p90 ms |")
    print("|---|---|---|")
    for k in ("capture", "detect", "total"):
        print("| %s | %.2f | %.2f |" % (k, lat[k + "_median_ms"], lat[k + "_p90_ms"]))


def sweep(args):
    exe = os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(REPO, "target")), "release", "examples", "camera_bench")
    ratios = []
    for image in args.images:
        img = cv2.imread(image, cv2.IMREAD_COLOR)
        if img is None:
            sys.exit("camera_compare.py: cannot read %s" % image)
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        ours, ref = [], []
        for _ in range(max(1, args.rounds)):
            out = subprocess.run([exe, "detect", image, str(args.runs)], check=True, capture_output=True, text=True).stdout
            ours += json.loads(out)["samples_ms"]["markers"]
            times, _ = time_python(gray, args.dictionary, args.runs)
            ref += [t * 1000.0 for t in times]
        (r_med, _, _, r10), (o_med, _, _, o10) = summary_ms(ref), summary_ms(ours)
        ratios.append((o10 / r10, os.path.basename(image)))
        print("%s: reference p10 %.2f median %.2f ms, softgrasp markers p10 %.2f median %.2f ms, p10 ratio %.2fx" % (
            os.path.basename(image), r10, r_med, o10, o_med, o10 / r10), flush=True)
    ratios.sort(reverse=True)
    print("%d images, p10 ratio median %.2fx, above 1.2x: %d; worst: %s" % (
        len(ratios), statistics.median(r for r, _ in ratios), sum(r > 1.2 for r, _ in ratios),
        ", ".join("%s %.2fx" % (n, r) for r, n in ratios[:5])))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="mode", required=True)
    r = sub.add_parser("reference")
    r.add_argument("job")
    r.add_argument("out")
    b = sub.add_parser("bench")
    b.add_argument("--runs", type=int, default=200)
    b.add_argument("--image")
    b.add_argument("--dictionary", default="DICT_4X4_100")
    b.add_argument("--threads", type=int, default=1,
                   help="OpenCV threads for every pipeline (1: one core each, steady on a loaded machine; -1: OpenCV's default)")
    b.add_argument("--no-build", action="store_true", help="use the camera_bench example as built")
    b.add_argument("--skip-latency", action="store_true", help="detection timing only")
    b.add_argument("--rounds", type=int, default=10, help="runs are split into this many rounds taken in turn")
    b.add_argument("--clock", choices=["wall", "cpu"], default="wall",
                   help="time detection runs on the wall clock or on each thread's CPU time (steadier on a loaded machine)")
    b.add_argument("--system-python", default="/usr/bin/python3",
                   help="interpreter with Debian's python3-opencv (the OpenCV the Rust code links)")
    w = sub.add_parser("sweep")
    w.add_argument("images", nargs="+")
    w.add_argument("--runs", type=int, default=30)
    w.add_argument("--rounds", type=int, default=2)
    w.add_argument("--dictionary", default="DICT_4X4_100")
    w.add_argument("--threads", type=int, default=1)
    w.add_argument("--clock", choices=["wall", "cpu"], default="wall")
    t = sub.add_parser("time")
    t.add_argument("image")
    t.add_argument("runs", type=int)
    t.add_argument("dictionary")
    t.add_argument("params", nargs="?")
    args = ap.parse_args()
    if args.mode in ("bench", "sweep"):
        # Every pipeline, Python and Rust, in this process and the ones it starts, runs OpenCV on this many
        # threads (cv::setNumThreads; -1 = OpenCV's default, all cores).
        os.environ["SOFTGRASP_BENCH_THREADS"] = str(args.threads)
        os.environ["SOFTGRASP_BENCH_CLOCK"] = args.clock
    if args.mode == "reference":
        reference(args.job, args.out)
    elif args.mode == "time":
        time_mode(args.image, args.runs, args.dictionary, args.params)
    elif args.mode == "sweep":
        sweep(args)
    else:
        bench(args)


if __name__ == "__main__":
    main()
