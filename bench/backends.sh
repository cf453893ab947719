#!/usr/bin/env bash
# SQLite and PostgreSQL side by side, one run, one machine (docs/performance.md,
# "Backends"): the job queue (queue_bench: no-op claim throughput with one and two
# instances, submit-to-start latency of an idle worker) and the real-time routes
# (realtime_bench: /correct, /predict and the model poll served by the release
# server on each backend). PostgreSQL is a throwaway cluster in a temporary
# directory (scripts/postgres), on a Unix socket; it is stopped and removed at exit.
# Usage: bench/backends.sh [REQUESTS]   (per real-time endpoint; default 20000)
set -euo pipefail
cd "$(dirname "$0")/.."
REQUESTS="${1:-20000}"

cargo build --release --locked -p trackerr-server --bin trackerr
cargo build --release --locked -p trackerr-tests --example queue_bench --example realtime_bench

pg_dir=
trap '[ -z "$pg_dir" ] || scripts/postgres stop "$pg_dir"' EXIT
eval "$(scripts/postgres start)"
pg_dir=$TRACKERR_POSTGRES_DIR
export TRACKERR_TEST_POSTGRES_URL
PG_BIN=$(ls -d /usr/lib/postgresql/*/bin | sort -V | tail -n 1)
echo "PostgreSQL: $("$PG_BIN/postgres" --version)"

echo "## Job queue"
./target/release/examples/queue_bench

db_url() { # a fresh database of the throwaway cluster, for one server
  "$PG_BIN/psql" -q "$TRACKERR_TEST_POSTGRES_URL" -c "CREATE DATABASE bench_$1" >/dev/null
  echo "$TRACKERR_TEST_POSTGRES_URL" | sed "s#/postgres?#/bench_$1?#"
}

echo "## Real-time routes, SQLite"
./target/release/examples/realtime_bench --requests "$REQUESTS"
echo "## Real-time routes, PostgreSQL"
./target/release/examples/realtime_bench --requests "$REQUESTS" --db "$(db_url realtime)"
