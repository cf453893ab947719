#!/usr/bin/env python3
"""scikit-surgerycalibration's pivot calibrations on scikit-surgery's own
pivot recording (testdata/pivot-sksurgery/SOURCE.md), the reference figures
for trackerr-core's pivot conformance (docs/method.md §3.3).

* Pose sets: all 1151 `poses/<timestamp>.txt` in file-name order (the
  time stamps all have 19 digits, so this is time order, and it is the order
  core/tests/pivot_sksurgery.rs reads them in), and the 57 files of
  `subset-57.txt` in the list's order (also sorted).
* Methods, each called as a user of scikit-surgerycalibration 1.2.6 would:
  - `pivot_calibration(m)`: algebraic one step (Yaniv 2015 §2.1.2),
    least squares of [R_i | -I] (tip, divot) = -p_i by SVD;
  - `pivot_calibration_sphere_fit(m)`: scipy least_squares fit of a sphere
    (|p_i - c| - r) to the tool origins from (mean p_i, r = 0), then
    tip = mean_i R_iᵀ (c - p_i); `fit_sphere_least_squares` is also called
    on its own with the same start to record the radius and the optimiser's
    status;
  - `pivot_calibration(m, {"method": "ransac"})`: RANSAC with its defaults
    (10 iterations, 4 mm, consensus 0.25, no early exit), drawing with
    Python's `random.sample`, seeded by `random.seed(seed)`; seed 0 is the
    reference and seeds 0..19 give the spread that bounds a RANSAC with
    another random number generator.
* "residual" is what the functions return: the RMS over all 3N scalar
  components of A x - b (the 3-D RMS divided by sqrt(3)); for RANSAC over the
  final inliers only.
* Timings: best of --repeats runs (time.perf_counter) of each method on all
  1151 poses and on the first 100, the poses already in memory.

Usage: pivot_peers.py [--out PATH] [--timing-only] [--repeats N]; run with
bench/.venv/bin/python after bench/python/setup.sh. Writes one JSON object
(sorted keys, floats at full precision) to --out (default
testdata/pivot-sksurgery/sksurgery-1.2.6.json); --timing-only skips the
figures and prints the timings, writing --out only when it is given.
"""
import argparse
import contextlib
import importlib.metadata
import io
import json
import os
import platform
import random
import re
import subprocess
import time

import numpy as np
from sksurgerycalibration.algorithms.pivot import (
    pivot_calibration,
    pivot_calibration_sphere_fit,
)
from sksurgerycalibration.algorithms.sphere_fitting import fit_sphere_least_squares

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.normpath(os.path.join(HERE, "..", ".."))
DATA = os.path.join(ROOT, "testdata", "pivot-sksurgery")
DEFAULT_OUT = os.path.join(DATA, "sksurgery-1.2.6.json")
HOW = "bash bench/python/setup.sh && bench/.venv/bin/python bench/python/pivot_peers.py"

RANSAC = {"method": "ransac"}  # the defaults: 10 iterations, 4 mm, 0.25, no early exit
RANSAC_THRESHOLD_MM = 4.0  # pivot.py's default error_threshold, for re-counting inliers
SEEDS = range(20)
USED = re.compile(r"RANSAC Pivot, from (\d+) matrices, used (\d+) matrices")


def pose_names():
    """All pose files, sorted by name (= by time stamp), and the 57-file subset."""
    names = sorted(n for n in os.listdir(os.path.join(DATA, "poses")) if n.endswith(".txt"))
    with open(os.path.join(DATA, "subset-57.txt")) as f:
        subset = [line.strip() for line in f if line.strip()]
    return names, subset


def load(names):
    """N x 4 x 4 tool-to-tracker matrices (mm)."""
    return np.array([np.loadtxt(os.path.join(DATA, "poses", n)) for n in names])


def vec(x):
    return [float(v) for v in np.asarray(x).ravel()]


def inliers(matrices, tip, divot, threshold=RANSAC_THRESHOLD_MM):
    """pivot.py's inlier test, |divot - (R_i tip + p_i)| < threshold, counted."""
    tip = np.asarray(tip).ravel()
    divot = np.asarray(divot).ravel()
    d = np.linalg.norm(divot - (matrices[:, :3, :3] @ tip + matrices[:, :3, 3]), axis=1)
    return int(np.count_nonzero(d < threshold))


def algebraic(m):
    tip, divot, residual = pivot_calibration(m)
    return {"tip": vec(tip), "divot": vec(divot), "residual": float(residual)}


def sphere(m):
    tip, divot, residual = pivot_calibration_sphere_fit(m)
    start = np.concatenate([np.mean(m[:, :3, 3], 0), np.zeros(1)])
    fit = fit_sphere_least_squares(m[:, :3, 3], start)
    assert np.array_equal(fit.x[:3], np.asarray(divot).ravel()), "sphere fit not reproducible"
    return {
        "tip": vec(tip),
        "divot": vec(divot),
        "residual": float(residual),
        "radius": float(fit.x[3]),
        "initial_guess": vec(start),
        "optimizer": {"status": int(fit.status), "nfev": int(fit.nfev), "cost": float(fit.cost)},
    }


def ransac(m, seed):
    random.seed(seed)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        tip, divot, residual = pivot_calibration(m, RANSAC)
    text = out.getvalue()
    used = USED.search(text)
    return {
        "seed": seed,
        "tip": vec(tip),
        "divot": vec(divot),
        "residual": float(residual),
        "inliers_of_best_sample": int(used.group(2)),
        "inliers_of_refit": inliers(m, tip, divot),
        "failed_samples": text.count("failed."),
    }


def spread(runs):
    """Min/max over seeds of each component, and the largest distance from seed 0."""
    first = runs[0]

    def span(values):
        return {"min": min(values), "max": max(values)}

    out = {}
    for key in ("tip", "divot"):
        out[key] = [span([r[key][k] for r in runs]) for k in range(3)]
        ref = np.array(first[key])
        out[key + "_max_distance_from_seed0"] = max(
            float(np.linalg.norm(np.array(r[key]) - ref)) for r in runs)
    for key in ("residual", "inliers_of_best_sample", "inliers_of_refit"):
        out[key] = span([r[key] for r in runs])
    return out


def figures(m):
    runs = [ransac(m, s) for s in SEEDS]
    return {
        "poses": len(m),
        "algebraic": algebraic(m),
        "sphere_fit": sphere(m),
        "ransac_seed0": runs[0],
        "ransac_seeds": {"seeds": [SEEDS.start, SEEDS.stop - 1], "runs": runs,
                         "spread": spread(runs)},
    }


def best_of(f, repeats):
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def timings(all_m, repeats):
    def timed_ransac(m):
        random.seed(0)
        with contextlib.redirect_stdout(io.StringIO()):
            pivot_calibration(m, RANSAC)

    out = {"repeats": repeats, "load_average_at_start": list(os.getloadavg())}
    for label, m in (("all_1151", all_m), ("first_100", all_m[:100])):
        out[label] = {
            "algebraic_s": best_of(lambda: pivot_calibration(m), repeats),
            "sphere_fit_s": best_of(lambda: pivot_calibration_sphere_fit(m), repeats),
            "ransac_seed0_s": best_of(lambda: timed_ransac(m), repeats),
        }
    return out


def cpu_model():
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return platform.processor()
    for line in text.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return platform.processor()


def versions():
    out = {"python": platform.python_version()}
    for dist in ("numpy", "scipy", "scikit-surgerycalibration", "scikit-surgerycore"):
        out[dist] = importlib.metadata.version(dist)
    return out


DEFINITIONS = {
    "tip": "pointer offset in the tool frame (mm), as returned",
    "divot": "pivot point in the tracker frame (mm), as returned",
    "residual": "returned residual_error: sqrt(mean over 3N components of (A x - b)^2), "
                "A = [R_i | -I], b = -p_i; for RANSAC N = the final inliers",
    "radius": "sphere fit's fitted radius (fit_sphere_least_squares x[3]); not returned by "
              "pivot_calibration_sphere_fit",
    "inliers_of_best_sample": "highest_number_of_inliers as printed by "
                              "pivot_calibration_with_ransac: inliers of the best 3-pose "
                              "sample model, the set the returned model is refit on",
    "inliers_of_refit": "poses with |divot - (R_i tip + p_i)| < 4 mm for the returned "
                        "(refit) model, recomputed here with pivot.py's test",
    "failed_samples": "RANSAC samples whose 3-pose solve was rank deficient (skipped)",
    "seed": "random.seed(seed) before the call; pivot.py draws with random.sample",
    "timing": "seconds, best of `repeats` time.perf_counter runs of one call, poses in memory; "
              "first_100 = the first 100 poses in file-name order; RANSAC seeded with 0 and "
              "its prints captured",
}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", help="JSON output (default %(default)s)")
    ap.add_argument("--timing-only", action="store_true")
    ap.add_argument("--repeats", type=int, default=15, help="timing runs per method (>= 5)")
    a = ap.parse_args()
    names, subset = pose_names()
    all_m = load(names)
    body = {"how": HOW, "versions": versions(), "cpu": cpu_model()}
    if not a.timing_only:
        body["definitions"] = DEFINITIONS
        body["ransac_configuration"] = {
            "call": "pivot_calibration(m, {'method': 'ransac'})",
            "number_iterations": 10, "error_threshold": 4, "consensus_threshold": 0.25,
            "early_exit": False,
        }
        body["all_1151"] = figures(all_m)
        body["subset_57"] = figures(load(subset))
    body["timing"] = timings(all_m, max(a.repeats, 5))
    text = json.dumps(body, indent=2, sort_keys=True) + "\n"
    out = a.out or (None if a.timing_only else DEFAULT_OUT)
    if out:
        with open(out, "w") as f:
            f.write(text)
    if a.timing_only or not out:
        print(text, end="")


if __name__ == "__main__":
    main()
