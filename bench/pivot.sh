#!/usr/bin/env bash
# The pivot calibration methods (docs/method.md §3.3.1) against
# scikit-surgerycalibration's same methods, same poses, one run
# (docs/performance.md, "Pivot calibration methods"): scikit-surgery's
# recording (testdata/pivot-sksurgery), all 1151 poses and the first 100.
# Needs bench/.venv (bench/python/setup.sh). Usage: bench/pivot.sh [RUNS]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
[ -x bench/.venv/bin/python ] || bash bench/python/setup.sh
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
runs="${1:-15}"
echo "machine: $(nproc) CPUs, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"
cargo run --quiet --release -p trackerr-core --example pivot_timings -- "$runs" > "$out/rust.json"
bench/.venv/bin/python bench/python/pivot_peers.py --timing-only --repeats "$runs" > "$out/python.json"
bench/.venv/bin/python - "$out/rust.json" "$out/python.json" <<'PY'
import json, sys
rust, py = (json.load(open(p)) for p in sys.argv[1:3])
py_t = py["timing"]
print(f"{'method':<12} {'poses':>6} {'trackerr (µs)':>14} {'scikit-surgery (µs)':>20} {'ratio':>8}")
for label, n in (("all_1151", 1151), ("first_100", 100)):
    for name, key in (("algebraic", "algebraic_s"), ("sphere", "sphere_fit_s"), ("ransac", "ransac_seed0_s")):
        r, p = rust[label][key], py_t[label][key]
        print(f"{name:<12} {n:>6} {r * 1e6:>14.1f} {p * 1e6:>20.1f} {p / r:>7.0f}x")
    print(f"{'iterative':<12} {n:>6} {rust[label]['iterative_s'] * 1e6:>14.1f} {'(no peer)':>20}")
    print(f"{'motion check':<12} {n:>6} {rust[label]['motion_check_s'] * 1e6:>14.1f} {'(no peer)':>20}")
print(f"best of {rust['runs']} single-threaded calls each; scikit-surgerycalibration "
      f"{py['versions']['scikit-surgerycalibration']}, numpy {py['versions']['numpy']}, scipy {py['versions']['scipy']}; "
      f"load at the Python start {py_t['load_average_at_start'][0]:.2f}")
PY
