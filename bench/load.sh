#!/usr/bin/env bash
# Load figures of the navigation-system routes (docs/reliability.md
# "Load"): wrk (Debian's package) against a release server on loopback with a
# fresh database, a tracker and the reference model active:
#   GET  /api/v1/trackers/bench/model              (the poll, 200 with the body)
#   POST /api/v1/trackers/bench/correct            (one 22-marker composite frame)
# each for DURATION seconds at 1, 16 and 64 connections (2 wrk threads; the
# server's in-flight limit is 256). Client and server share the machine.
# Prints throughput and the p50 / p99 latency per run, plus the machine.
# Usage: bench/load.sh [DURATION_S]   (default 10)
set -euo pipefail
cd "$(dirname "$0")/.."
DURATION="${1:-10}"

if ! command -v wrk >/dev/null; then
    [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null || { echo "needs wrk (apt-get install wrk)" >&2; exit 1; }
    apt-get install -y -qq wrk >/dev/null 2>&1 || { apt-get update -qq && apt-get install -y -qq wrk >/dev/null; }
fi

source bench/server.sh

start_server
API="$ADDR/api/v1"
JSON='content-type: application/json'

curl -sf -o /dev/null -X POST "$API/trackers" -H "$JSON" -d '{"name": "bench"}'
MODEL_ID=$(curl -sf -X POST "$API/trackers/bench/models" -H "$JSON" --data-binary @reference/table3-model.json |
    python3 -c 'import json, sys; print(json.load(sys.stdin)["id"])')
curl -sf -o /dev/null -X PUT "$API/trackers/bench/active-model" -H "$JSON" -d "{\"model_id\": $MODEL_ID}"

# One frame of the composite body: its markers at a tilted pose ~2 m from the
# camera (the realistic 22-marker case), built from the canonical geometry.
python3 - "$TMP/correct.json" <<'PY'
import json, math, sys
body = json.load(open("reference/bodies/composite.json"))
a, b = math.radians(20), math.radians(-15)
rx = [[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]]
ry = [[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]]
r = [[sum(rx[i][k] * ry[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
t = [-235.0, -140.0, -2206.0]
markers = {}
for m in body["markers"]:  # the 22 active markers (faulty_markers are listed apart)
    p = m["position"]
    markers[m["id"]] = [round(sum(r[i][k] * p[k] for k in range(3)) + t[i], 3) for i in range(3)]
json.dump({"tool": body["name"], "markers": markers}, open(sys.argv[1], "w"))
PY
STATUS=$(curl -s -o "$TMP/answer.json" -w '%{http_code}' -X POST "$API/trackers/bench/correct" -H "$JSON" \
    --data-binary @"$TMP/correct.json")
[[ "$STATUS" = 200 ]] || { cat "$TMP/answer.json" >&2; echo "correct answered $STATUS" >&2; exit 1; }

cat > "$TMP/post.lua" <<LUA
wrk.method = "POST"
wrk.headers["Content-Type"] = "application/json"
local f = io.open("$TMP/correct.json", "r")
wrk.body = f:read("*a")
f:close()
-- Non-2xx/3xx answers are counted, so a fast error cannot pass for throughput.
done = function(summary, latency, requests)
  io.write(string.format("non-2xx: %d\n", summary.errors.status))
end
LUA
cat > "$TMP/get.lua" <<LUA
done = function(summary, latency, requests)
  io.write(string.format("non-2xx: %d\n", summary.errors.status))
end
LUA

echo "machine: $(nproc) CPUs, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"
echo "$("$BIN" --version 2>/dev/null || echo trackerr), $(wrk -v 2>&1 | head -n1 | cut -d' ' -f1-2), ${DURATION} s per run"
printf '%-34s %5s %12s %10s %10s %8s\n' route conns 'requests/s' 'p50 (ms)' 'p99 (ms)' non-2xx
run() {
    local name=$1 conns=$2 script=$3 url=$4 threads=2
    [[ "$conns" -lt 2 ]] && threads=1
    wrk -t"$threads" -c"$conns" -d"${DURATION}s" --latency -s "$script" "$url" > "$TMP/wrk.txt"
    python3 - "$name" "$conns" "$TMP/wrk.txt" <<'PY'
import re, sys
name, conns, text = sys.argv[1], sys.argv[2], open(sys.argv[3]).read()
def ms(v):
    n, unit = re.fullmatch(r"([\d.]+)(us|ms|s)", v).groups()
    return float(n) * {"us": 1e-3, "ms": 1.0, "s": 1e3}[unit]
p50 = ms(re.search(r"^\s+50%\s+(\S+)", text, re.M).group(1))
p99 = ms(re.search(r"^\s+99%\s+(\S+)", text, re.M).group(1))
rps = float(re.search(r"Requests/sec:\s+([\d.]+)", text).group(1))
bad = int(re.search(r"non-2xx: (\d+)", text).group(1))
print(f"{name:<34} {conns:>5} {rps:>12.0f} {p50:>10.3f} {p99:>10.3f} {bad:>8}")
PY
}
for c in 1 16 64; do
    run "GET /trackers/{t}/model" "$c" "$TMP/get.lua" "$API/trackers/bench/model"
done
for c in 1 16 64; do
    run "POST /trackers/{t}/correct (22)" "$c" "$TMP/post.lua" "$API/trackers/bench/correct"
done
echo "server peak RSS: $(awk '/VmHWM/ {printf "%.1f MiB", $2 / 1024}' "/proc/$PID/status")"
