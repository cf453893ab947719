#!/usr/bin/env bash
# Fitting the systematic part on large sessions (docs/performance.md,
# "Fitting a large session"): the paper's method and the joint fit on
# composite sweeps of 10k, 30k and 100k frames (22 markers), each in its own
# process under /usr/bin/time -v for the peak resident memory.
# Usage: bench/fit_large.sh [FRAMES ...]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
sizes=("${@:-10000 30000 100000}")
# shellcheck disable=SC2206
sizes=(${sizes[*]})
echo "machine: $(nproc) CPUs, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"
cargo build --quiet --release -p trackerr-core --example fit_large
out="$(mktemp)"
trap 'rm -f "$out"' EXIT
printf '%-6s %8s %10s %10s %12s %s\n' method frames fit_s peak_MiB samples details
for method in paper joint; do
  for n in "${sizes[@]}"; do
    json=$(/usr/bin/time -v target/release/examples/fit_large "$method" "$n" 2> "$out")
    peak=$(awk -F: '/Maximum resident/ {print $2 / 1024}' "$out")
    python3 - "$json" "$peak" <<'PY'
import json, sys
r = json.loads(sys.argv[1]); peak = float(sys.argv[2])
details = ", ".join(f"{k} {v}" for k, v in r.items() if k not in ("method", "frames", "total_s", "samples"))
print(f"{r['method']:<6} {r['frames']:>8} {r['total_s']:>10.3f} {peak:>10.1f} {r['samples']:>12} {details}")
PY
  done
done
