#!/usr/bin/env python3
"""OpenCV's own ArUco pipeline in Python, next to softgrasp's (drivers/camera), on the same images.

Needs the venv with OpenCV's contrib bindings:
    python3 -m venv /work/main/.venv && /work/main/.venv/bin/pip install "opencv-contrib-python-headless>=4.7,<5"

Two modes:

  reference JOB.json OUT.json
      The accuracy test's reference (drivers/camera/tests/accuracy.rs writes JOB.json): for each image,
      cv2.aruco.ArucoDetector with sub-pixel corner refinement, then cv2.solvePnP (ITERATIVE, no guess)
      over every corner of the cube's markers that were found. Writes one result per image.

  bench [--runs N] [--image PNG]
      Speed, side by side in one run: detection on a 640x480 frame by OpenCV's Python ArucoDetector and by
      softgrasp (its `camera_bench` example, built in release mode), plus softgrasp's capture-to-pose
      latency from a video file. Prints a table.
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
        '  python3 -m venv /work/main/.venv && /work/main/.venv/bin/pip install "opencv-contrib-python-headless>=4.7,<5"\n'
        % e
    )
    sys.exit(3)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def make_detector(dictionary_name, win_size=None):
    if not hasattr(cv2, "aruco") or not hasattr(cv2.aruco, "ArucoDetector"):
        sys.stderr.write(
            "camera_compare.py: cv2 %s has no cv2.aruco.ArucoDetector (need opencv-contrib-python-headless>=4.7)\n"
            % cv2.__version__
        )
        sys.exit(3)
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary_name))
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    if win_size is not None:
        params.cornerRefinementWinSize = win_size
    return cv2.aruco.ArucoDetector(dictionary, params)


def reference(job_path, out_path):
    with open(job_path) as f:
        job = json.load(f)
    k = np.array(job["camera_matrix"], dtype=np.float64)
    dist = np.array(job["distortion"], dtype=np.float64)
    detector = make_detector(job["dictionary"])
    cube_markers = {int(mid): np.array(c, dtype=np.float64) for mid, c in job["markers"].items()}
    results = []
    for path in job["images"]:
        img = cv2.imread(path, cv2.IMREAD_COLOR)
        if img is None:
            results.append({"image": path, "found": False, "error": "unreadable"})
            continue
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        corners, ids, _ = detector.detectMarkers(gray)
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


def time_python(gray, dictionary_name, runs):
    detector = make_detector(dictionary_name)
    for _ in range(5):
        detector.detectMarkers(gray)
    times = []
    n = 0
    for _ in range(runs):
        t0 = time.perf_counter()
        corners, ids, _ = detector.detectMarkers(gray)
        times.append(time.perf_counter() - t0)
        n = 0 if ids is None else len(ids)
    return times, n


def summary(times):
    ms = sorted(t * 1000.0 for t in times)
    return statistics.median(ms), ms[int(0.9 * (len(ms) - 1))], statistics.mean(ms)


def bench(args):
    cargo_target = os.environ.get("CARGO_TARGET_DIR", os.path.join(REPO, "target"))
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
        py_times, py_n = time_python(gray, args.dictionary, args.runs)
        out = subprocess.run(
            [exe, "detect", image, str(args.runs)], check=True, capture_output=True, text=True
        ).stdout
        rs = json.loads(out)
        video = os.path.join(tmp, "scene.avi")
        lat = json.loads(
            subprocess.run([exe, "latency", video, str(min(args.runs, 100))], check=True, capture_output=True, text=True).stdout
        )
    py_med, py_p90, py_mean = summary(py_times)
    rs_med, rs_p90, rs_mean = rs["median_ms"], rs["p90_ms"], rs["mean_ms"]
    print("ArUco detection on a %dx%d frame, %d runs each (cv2 %s Python vs softgrasp on OpenCV %s)" % (
        img.shape[1], img.shape[0], args.runs, cv2.__version__, rs.get("opencv_version", "?")))
    print("| pipeline | markers | median ms | p90 ms | mean ms |")
    print("|---|---|---|---|---|")
    print("| OpenCV Python ArucoDetector.detectMarkers (subpix) | %d | %.2f | %.2f | %.2f |" % (py_n, py_med, py_p90, py_mean))
    print("| OpenCV 4.6 C++ detectMarkers alone, no corner refinement (from Rust) | - | %.2f | %.2f | %.2f |" % (
        rs["plain_median_ms"], rs["plain_p90_ms"], rs["plain_mean_ms"]))
    print("| softgrasp markers only (detect_markers: contour corners + edge-line refinement) | %d | %.2f | %.2f | %.2f |" % (
        rs["markers"], rs["markers_median_ms"], rs["markers_p90_ms"], rs["markers_mean_ms"]))
    print("| softgrasp markers + cube poses | %d | %.2f | %.2f | %.2f |" % (rs["markers"], rs_med, rs_p90, rs_mean))
    print("ratio softgrasp markers / Python: %.2fx; with cube poses: %.2fx" % (rs["markers_median_ms"] / py_med, rs_med / py_med))
    print()
    print("Capture-to-pose latency (softgrasp CubeCamera on a %d-frame MJPG video, read + decode + detect + pose):" % lat["frames"])
    print("| stage | median ms | p90 ms |")
    print("|---|---|---|")
    for k in ("capture", "detect", "total"):
        print("| %s | %.2f | %.2f |" % (k, lat[k + "_median_ms"], lat[k + "_p90_ms"]))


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
    args = ap.parse_args()
    if args.mode == "reference":
        reference(args.job, args.out)
    else:
        bench(args)


if __name__ == "__main__":
    main()
