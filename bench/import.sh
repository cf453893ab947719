#!/usr/bin/env bash
# Import throughput and peak memory, format by format (docs/performance.md,
# "Session upload"): generates the same FRAMES-frame session of the 22-marker
# composite body as csv-wide, csv-long, n3d and c3d (bench/gen_session.py) and
# runs the release `import_bench` on each under /usr/bin/time -v: parse (the
# file sent in 64 KiB chunks from a reader thread through the upload's
# sender, which hashes, channel and reader), statistics (once, then four
# times more), blob; then the peak resident memory against the file size.
# Usage: bench/import.sh [FRAMES] [FORMAT ...]   (default 335000, all four)
set -euo pipefail
cd "$(dirname "$0")/.."
FRAMES="${1:-335000}"
shift || true
FORMATS=("${@:-csv-wide csv-long n3d c3d}")
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
cargo build --release -q -p trackerr-tests --example import_bench
BIN=target/release/examples/import_bench
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"
for format in ${FORMATS[*]}; do
  python3 bench/gen_session.py "$FRAMES" --format "$format" > "$TMP/session"
  /usr/bin/time -v "$BIN" "$format" "$TMP/session" 2> "$TMP/time" || { cat "$TMP/time"; exit 1; }
  size=$(stat -c %s "$TMP/session")
  awk -v b="$size" '/Maximum resident set size/ {printf "peak RSS: %.0f MiB = %.2f x the file\n", $6 / 1024, $6 * 1024 / b}' "$TMP/time"
  echo
done
