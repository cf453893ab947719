#!/usr/bin/env python3
"""Python peers of trackerr-core's Monte-Carlo and leave-one-out code
(docs/performance.md, "Core mathematics"), written as a user of
scikit-surgery would write them.

* R5 (docs/method.md §5 "Calibration Monte-Carlo", paper §8.1): 1000 repeats,
  each drawing 100 poses without replacement from the 5838-frame pivot sweep
  of the standard pointer, perturbing the markers with the reference model
  (Table 3 systematic f(θ, φ) from each marker's true normal + normal noise
  σ = (0.023, 0.026, 0.110) mm), registering each frame with
  sksurgerycore's orthogonal_procrustes and calibrating with
  sksurgerycalibration's pivot_calibration; records RMS PTS and |p − p_true|.
* Leave-one-out (docs/method.md §3.5) over the 5530-frame × 22-marker composite
  session: for every frame and seen marker (≥ 4 seen), orthogonal_procrustes
  of the other seen markers, e = x_m − (R p_i + T), and θ, φ of R n_i.

Usage: peers.py DATA_DIR [--repeats N] [--loo-frames N] [--r5-only]; the data come from
`cargo run --release -p trackerr-core --example export_bench_data -- DATA_DIR`.
Prints one JSON object with the timings (seconds) and summary figures.
"""
import argparse
import json
import os
import time

import numpy as np
from sksurgerycalibration.algorithms.pivot import pivot_calibration
from sksurgerycore.algorithms.procrustes import orthogonal_procrustes

HERE = os.path.dirname(os.path.abspath(__file__))
MODEL = os.path.join(HERE, "..", "..", "reference", "table3-model.json")


def load_model():
    with open(MODEL) as f:
        m = json.load(f)
    s = m["systematic"]
    terms = [(t["theta"], t["phi"]) for t in s["terms"]]
    coef = np.array([s["coefficients"][k] for k in ("x", "y", "z")])  # 3 x terms
    sigma = np.sqrt(np.diag(np.array(m["random"]["covariance"])))
    return terms, coef, sigma


def systematic(normals, terms, coef):
    """f(θ, φ) (paper eq. 17, docs/method.md §2/§4) for tracker-frame normals (..., 3)."""
    theta = np.degrees(np.arctan2(normals[..., 0], normals[..., 2]))
    phi = np.degrees(np.arctan2(normals[..., 1], normals[..., 2]))
    basis = np.stack([theta**a * phi**b for a, b in terms], axis=-1)
    return basis @ coef.T


def r5(data, repeats, seed):
    with open(os.path.join(data, "pointer.json")) as f:
        body = json.load(f)
    p = np.array(body["positions"])
    n = np.array(body["normals"])
    tip = np.array(body["tip"])
    sweep = np.fromfile(os.path.join(data, "pointer_sweep.f64"), dtype="<f8").reshape(-1, 12)
    rot = sweep[:, :9].reshape(-1, 3, 3)
    trans = sweep[:, 9:]
    terms, coef, sigma = load_model()
    rng = np.random.default_rng(seed)
    pts, ecal = [], []
    c0 = time.process_time()
    t0 = time.perf_counter()
    for _ in range(repeats):
        idx = rng.choice(len(rot), size=100, replace=False)
        r, t = rot[idx], trans[idx]
        perfect = np.einsum("fij,mj->fmi", r, p) + t[:, None, :]
        normals = np.einsum("fij,mj->fmi", r, n)
        measured = perfect + systematic(normals, terms, coef) + rng.normal(size=perfect.shape) * sigma
        matrices = np.tile(np.eye(4), (len(idx), 1, 1))
        for k in range(len(idx)):
            rk, tk, _ = orthogonal_procrustes(measured[k], p)
            matrices[k, :3, :3] = rk
            matrices[k, :3, 3] = tk.ravel()
        offset, _, residual = pivot_calibration(matrices)
        pts.append(residual * np.sqrt(3.0))  # component RMS → RMS of |PTS|
        ecal.append(np.linalg.norm(offset.ravel() - tip))
    elapsed = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return elapsed, cpu, float(np.mean(pts)), float(np.mean(ecal))


def loo(data, max_frames):
    with open(os.path.join(data, "composite.json")) as f:
        body = json.load(f)
    ref = np.array(body["positions"])
    nrm = np.array(body["normals"])
    m = len(ref)
    frames = np.fromfile(os.path.join(data, "composite_frames.f64"), dtype="<f8").reshape(-1, m, 3)
    if max_frames:
        frames = frames[:max_frames]
    samples = []
    c0 = time.process_time()
    t0 = time.perf_counter()
    for j in range(len(frames)):
        x = frames[j]
        seen = np.flatnonzero(~np.isnan(x[:, 0]))
        if len(seen) < 4:
            continue
        for i in seen:
            others = seen[seen != i]
            r, t, _ = orthogonal_procrustes(x[others], ref[others])
            e = x[i] - (r @ ref[i] + t.ravel())
            ni = r @ nrm[i]
            theta = np.degrees(np.arctan2(ni[0], ni[2]))
            phi = np.degrees(np.arctan2(ni[1], ni[2]))
            samples.append((j, i, e[0], e[1], e[2], theta, phi))
    elapsed = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return elapsed, cpu, len(samples), len(frames)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("data")
    ap.add_argument("--repeats", type=int, default=1000)
    ap.add_argument("--loo-frames", type=int, default=0, help="0 = all frames")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--r5-only", action="store_true", help="skip leave-one-out")
    a = ap.parse_args()
    r5_s, r5_cpu, pts_mean, ecal_mean = r5(a.data, a.repeats, a.seed)
    out = {
        "r5_repeats": a.repeats,
        "r5_s": r5_s,
        "r5_cpu_s": r5_cpu,
        "r5_pts_rms_mean_mm": pts_mean,
        "r5_e_cal_mean_mm": ecal_mean,
        "numpy": np.__version__,
    }
    if not a.r5_only:
        loo_s, loo_cpu, n_samples, n_frames = loo(a.data, a.loo_frames)
        out.update({"loo_frames": n_frames, "loo_samples": n_samples, "loo_s": loo_s, "loo_cpu_s": loo_cpu})
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
