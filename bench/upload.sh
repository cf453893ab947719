#!/usr/bin/env bash
# Session upload benchmark: a FRAMES-frame × 22-marker file (csv-wide by
# default, ~60 MB for 100,000 frames; FORMAT=csv-long|n3d|c3d for the same
# samples in another format) uploaded to a release server with a fresh
# database. Prints the wall time of the upload (curl, request to answer) and
# the server's peak resident memory (VmHWM), plus the machine.
# Usage: [FORMAT=csv-wide] bench/upload.sh [FRAMES]   (default 100000)
set -euo pipefail
cd "$(dirname "$0")/.."
FRAMES="${1:-100000}"
FORMAT="${FORMAT:-csv-wide}"
case "$FORMAT" in
    n3d | c3d) CONTENT_TYPE=application/octet-stream ;;
    *) CONTENT_TYPE=text/csv ;;
esac

source bench/server.sh

echo "generating $FRAMES frames ..." >&2
python3 bench/gen_session.py "$FRAMES" --format "$FORMAT" > "$TMP/upload.body"
SIZE=$(stat -c %s "$TMP/upload.body")

start_server
BASE_RSS=$(awk '/VmRSS/ {print $2}' "/proc/$PID/status")

curl -sf -o /dev/null -X POST "$ADDR/api/v1/trackers" -H 'content-type: application/json' -d '{"name": "bench"}'

START=$(date +%s.%N)
STATUS=$(curl -s -o "$TMP/answer.json" -w '%{http_code}' -X POST \
    "$ADDR/api/v1/trackers/bench/sessions?tool=composite&format=$FORMAT&frame_rate_hz=60" \
    -H "content-type: $CONTENT_TYPE" --data-binary "@$TMP/upload.body")
END=$(date +%s.%N)
[[ "$STATUS" == 201 ]] || { echo "upload answered $STATUS: $(head -c 500 "$TMP/answer.json")" >&2; exit 1; }
HWM=$(awk '/VmHWM/ {print $2}' "/proc/$PID/status")
ID=$(python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["id"])' "$TMP/answer.json")
DOWNLOAD=$(curl -sf -o "$TMP/frames.json" -w '%{time_total}' "$ADDR/api/v1/sessions/$ID/frames")
DOWNLOAD_SIZE=$(stat -c %s "$TMP/frames.json")
HWM_AFTER=$(awk '/VmHWM/ {print $2}' "/proc/$PID/status")

python3 - "$TMP/answer.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
print(f"stored session {s['id']}: {s['frames']} frames x {s['markers']} markers, seen {s['seen_fraction']:.3f}")
PY
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')"
echo "body: $FORMAT, $SIZE bytes ($(awk -v b="$SIZE" 'BEGIN {printf "%.1f", b / 1e6}') MB)"
awk -v s="$START" -v e="$END" 'BEGIN {printf "upload wall time: %.2f s\n", e - s}'
echo "server peak RSS (VmHWM): $((HWM / 1024)) MiB (idle before the upload: $((BASE_RSS / 1024)) MiB)"
echo "GET frames (json, $(awk -v b="$DOWNLOAD_SIZE" 'BEGIN {printf "%.1f", b / 1e6}') MB): ${DOWNLOAD} s; server peak RSS after it: $((HWM_AFTER / 1024)) MiB"
