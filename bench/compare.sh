#!/usr/bin/env bash
# Rust (trackerr-core) against its Python peers (scikit-surgery), same work,
# same data, one run (docs/performance.md, "Core mathematics"):
#   R5: 1000 simulated pivot calibrations × 100 poses (docs/method.md §5);
#   leave-one-out over a 5530-frame × 22-marker composite session (§3.5).
# Needs bench/.venv (bench/python/setup.sh). Usage: bench/compare.sh [RUST_RUNS]
# EXPORT_BENCH_BIN=path runs that build of export_bench_data instead of
# building the current one (to time a baseline build in the same session).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
[ -x bench/.venv/bin/python ] || bash bench/python/setup.sh
data="$(mktemp -d)"
trap 'rm -rf "$data"' EXIT
echo "machine: $(nproc) CPUs, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"
if [ -n "${EXPORT_BENCH_BIN:-}" ]; then
  "$EXPORT_BENCH_BIN" "$data" "${1:-15}" > /dev/null
else
  cargo run --quiet --release -p trackerr-core --example export_bench_data -- "$data" "${1:-15}" > /dev/null
fi
bench/.venv/bin/python bench/python/peers.py "$data" > "$data/python.json"
bench/.venv/bin/python - "$data/rust_timings.json" "$data/python.json" <<'PY'
import json, sys
rust, py = (json.load(open(p)) for p in sys.argv[1:3])
print(f"{'work':<44} {'Rust (s)':>10} {'Python (s)':>11} {'ratio':>8}   {'Rust CPU 1 thr':>14} {'Python CPU':>10} {'ratio':>7}")
for name, r, p, rc, pc in [
    ("R5 1000 x 100 poses (reference model)", rust["r5_1000x100_s"], py["r5_s"],
     rust["r5_1000x100_cpu_1_thread_s"], py["r5_cpu_s"]),
    (f"leave-one-out {py['loo_frames']} frames x {rust['composite_markers']} markers", rust["loo_composite_s"], py["loo_s"],
     rust["loo_composite_cpu_1_thread_s"], py["loo_cpu_s"]),
]:
    print(f"{name:<44} {r:>10.4f} {p:>11.3f} {p / r:>7.0f}x   {rc:>14.4f} {pc:>10.3f} {pc / rc:>6.0f}x")
print(f"Rust single-core CPU time: R6 6000 x 2 x 2 x 7 {rust['r6_6000x2x2x7_cpu_1_thread_s'] * 1e3:.1f} ms, "
      f"register 6 markers {rust['register_6_markers_cpu_s'] * 1e9:.0f} ns, 22 markers {rust['register_22_markers_cpu_s'] * 1e9:.0f} ns")
if "r5_1000x100_fastest_1_thread_s" in rust:
    r5f = rust["r5_1000x100_fastest_1_thread_s"]
    print(f"Rust fastest single-thread run: R5 {r5f * 1e3:.2f} ms ({r5f * 1e3:.2f} us per repeat, "
          f"{py['r5_s'] / r5f:.0f}x the Python run), R6 {rust['r6_6000x2x2x7_fastest_1_thread_s'] * 1e3:.1f} ms")
print(f"Rust: {rust['threads']} rayon threads, median of {rust['runs']} runs; Python: one run, numpy {py['numpy']}")
print(f"check: leave-one-out samples Rust {rust['loo_samples']}, Python {py['loo_samples']}; "
      f"R5 mean PTS / E_cal Rust {rust['r5_pts_rms_mean_mm']:.4f} / {rust['r5_e_cal_mean_mm']:.4f} mm, "
      f"Python {py['r5_pts_rms_mean_mm']:.4f} / {py['r5_e_cal_mean_mm']:.4f} mm")
PY
