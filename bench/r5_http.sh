#!/usr/bin/env bash
# R5 (docs/method.md §5 "Calibration Monte-Carlo": 1000 pivot calibrations
# × 100 poses of the standard pointer, the paper's model) end to end over
# HTTP against the Python peer in the same run (docs/performance.md,
# "Core mathematics"): each run is `POST /jobs` of `simulate_calibration`
# until its event stream closes with the job finished, on the release
# server with its default workers (every core) and a fresh SQLite database.
# Prints the fastest and the median run, the job's own started→finished
# time, and the ratio per repeat to scikit-surgery's R5 (bench/python/peers.py
# --r5-only, one thread). Needs bench/.venv (bench/python/setup.sh).
# Usage: bench/r5_http.sh [RUNS]   (TRACKERR_BIN=path times that build)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
[ -x bench/.venv/bin/python ] || bash bench/python/setup.sh
runs="${1:-10}"
source bench/server.sh
start_server
API="$ADDR/api/v1"
echo "machine: $(nproc) CPUs, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"
params='{"kind": "simulate_calibration", "params": {"tool": "standard-pointer",
  "models": [{"builtin": "paper-table3"}], "n_poses": 100, "repeats": 1000, "seed": 7}}'
# The client keeps one connection, as a navigation system or script would.
bench/.venv/bin/python - "$ADDR" "$runs" "$params" > "$TMP/runs.txt" <<'PY'
import http.client, json, sys, time, urllib.parse
addr, runs, params = sys.argv[1], int(sys.argv[2]), sys.argv[3]
url = urllib.parse.urlsplit(addr)
conn = http.client.HTTPConnection(url.hostname, url.port)
def call(method, path, body=None):
    conn.request(method, "/api/v1" + path, body, {"content-type": "application/json"} if body else {})
    r = conn.getresponse()
    data = r.read()
    assert r.status < 300, (r.status, data)
    return data
for _ in range(runs + 1):  # run 0 warms the server up and is not counted
    t0 = time.perf_counter()
    job = json.loads(call("POST", "/jobs", params))["id"]
    call("GET", f"/jobs/{job}/events")  # the stream closes once the job has finished
    t1 = time.perf_counter()
    print(t0, t1, call("GET", f"/jobs/{job}").decode().replace("\n", " "))
PY
id=$(tail -n1 "$TMP/runs.txt" | bench/.venv/bin/python -c 'import json, sys; print(json.loads(sys.stdin.read().split(" ", 2)[2])["id"])')
curl -sf "$API/jobs/$id/result" > "$TMP/result.json"
cargo run --quiet --release -p trackerr-core --example export_bench_data -- "$TMP/data" 1 > /dev/null
bench/.venv/bin/python bench/python/peers.py "$TMP/data" --r5-only > "$TMP/python.json"
bench/.venv/bin/python - "$TMP/runs.txt" "$TMP/python.json" "$TMP/result.json" <<'PY'
import datetime, json, statistics, sys
lines = open(sys.argv[1]).read().splitlines()[1:]
py = json.load(open(sys.argv[2]))
result = json.load(open(sys.argv[3]))["models"][0]
def when(s):
    return datetime.datetime.fromisoformat(s.replace("Z", "+00:00")).timestamp()
walls, jobs = [], []
for line in lines:
    t0, t1, job = line.split(" ", 2)
    job = json.loads(job)
    assert job["status"] == "succeeded", job
    walls.append(float(t1) - float(t0))
    jobs.append(when(job["finished_at"]) - when(job["started_at"]))
repeats, per = 1000, py["r5_s"] / py["r5_repeats"]
for name, v in (("POST to the closed event stream", walls), ("job started -> finished", jobs)):
    best, med = min(v), statistics.median(v)
    print(f"R5 over HTTP, {name}: fastest {best * 1e3:.1f} ms, median {med * 1e3:.1f} ms of {len(v)} "
          f"({best / repeats * 1e6:.1f} / {med / repeats * 1e6:.1f} us per repeat; "
          f"{per / (best / repeats):.0f}x / {per / (med / repeats):.0f}x the Python peer)")
print(f"Python peer (scikit-surgery, one thread): {py['r5_s']:.2f} s for {py['r5_repeats']} repeats "
      f"({per * 1e3:.2f} ms per repeat), numpy {py['numpy']}")
print(f"check: mean PTS / E_cal over HTTP {result['pts_rms_mm']['mean']:.4f} / {result['e_cal_mm']['mean']:.4f} mm, "
      f"Python {py['r5_pts_rms_mean_mm']:.4f} / {py['r5_e_cal_mean_mm']:.4f} mm")
PY
