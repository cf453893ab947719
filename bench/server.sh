# Sourced by the bench scripts: builds the release server and starts it on
# 127.0.0.1:0 with a fresh database in $TMP, stopped (and $TMP removed) on
# exit. Sets BIN, TMP, PID and ADDR (http://127.0.0.1:PORT).
# PROFILE=debug uses the debug build instead of the release one;
# TRACKERR_BIN=path runs that binary instead (e.g. an older commit's build,
# to compare in one session).
PROFILE="${PROFILE:-release}"
if [[ -n "${TRACKERR_BIN:-}" ]]; then
    BIN="$TRACKERR_BIN"
else
    if [[ "$PROFILE" = debug ]]; then cargo build -q -p trackerr-server; else cargo build --release -q -p trackerr-server; fi
    BIN="${CARGO_TARGET_DIR:-target}/$PROFILE/trackerr"
fi

TMP="$(mktemp -d)"
PID=""
cleanup() {
    if [[ -n "$PID" ]]; then kill "$PID" 2>/dev/null || true; wait "$PID" 2>/dev/null || true; fi
    rm -rf "$TMP"
}
trap cleanup EXIT

start_server() {
    RUST_LOG=warn "$BIN" serve --create --db "$TMP/trackerr.db" --bind 127.0.0.1:0 > "$TMP/server.log" 2>&1 &
    PID=$!
    ADDR=""
    for _ in $(seq 1 100); do
        ADDR=$(sed -n 's/^listening on \(http:[^ ]*\)$/\1/p' "$TMP/server.log" | head -n1)
        [[ -n "$ADDR" ]] && break
        sleep 0.1
    done
    [[ -n "$ADDR" ]] || { cat "$TMP/server.log" >&2; echo "server did not start" >&2; exit 1; }
}
