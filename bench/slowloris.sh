#!/usr/bin/env bash
# Soak of the connection limits (docs/reliability.md, "Connections and slow
# clients"): 200 slowloris connections held open for MINUTES against a server
# on loopback with its default limits, while a probe calls the real-time
# routes. The connections come from four loopback addresses (127.0.0.2-5, 50
# each, under the per-address cap of 64); every one the server closes is
# reopened at once, so the attack never lets up:
#   * 100 send a request head one header line every 9.5 s, never ending it;
#   * 100 send an upload head (Content-Length: 1 MiB) and then one body byte every 9.5 s.
# A fifth address opens 80 idle connections: 64 held, 16 refused with 503.
# The probe calls GET /healthz and POST /trackers/bench/correct every 0.25 s.
# Prints how long the slow connections lived, what they were answered, the
# probe's statuses and latencies, and the server's resident memory.
# Usage: bench/slowloris.sh [MINUTES]   (default 3; PROFILE=debug for the debug build)
set -euo pipefail
cd "$(dirname "$0")/.."
MINUTES="${1:-3}"

source bench/server.sh

start_server
API="$ADDR/api/v1"
JSON='content-type: application/json'
curl -sf -o /dev/null -X POST "$API/trackers" -H "$JSON" -d '{"name": "bench"}'
MODEL_ID=$(curl -sf -X POST "$API/trackers/bench/models" -H "$JSON" --data-binary @reference/table3-model.json |
    python3 -c 'import json, sys; print(json.load(sys.stdin)["id"])')
curl -sf -o /dev/null -X PUT "$API/trackers/bench/active-model" -H "$JSON" -d "{\"model_id\": $MODEL_ID}"

echo "machine: $(nproc) CPUs, load $(cut -d' ' -f1-3 /proc/loadavg); $("$BIN" --version 2>/dev/null || echo trackerr) ($PROFILE build), ${MINUTES} min"
python3 - "${ADDR#http://}" "$MINUTES" "$PID" <<'PY'
import asyncio, json, statistics, sys, time

host, port = sys.argv[1].rsplit(":", 1)
port, minutes, pid = int(port), float(sys.argv[2]), sys.argv[3]
END = time.monotonic() + minutes * 60
EVERY = 9.5
body = json.load(open("reference/bodies/composite.json"))
correct = json.dumps({"tool": body["name"], "markers": {m["id"]: m["position"] for m in body["markers"]}}).encode()

lives = {"head": [], "body": []}      # seconds each slow connection lived
answers = {"head": {}, "body": {}}    # status line (or "closed") -> count
refused = {"503": 0, "other": 0}

async def slow(kind, source, n):
    while time.monotonic() < END:
        start = time.monotonic()
        try:
            r, w = await asyncio.open_connection(host, port, local_addr=(source, 0))
        except OSError:
            await asyncio.sleep(0.1)
            continue
        if kind == "head":
            w.write(f"GET /healthz HTTP/1.1\r\nHost: {host}\r\n".encode())
        else:
            w.write((f"POST /api/v1/trackers/bench/sessions?tool=composite HTTP/1.1\r\nHost: {host}\r\n"
                     "Content-Type: application/json\r\nContent-Length: 1048576\r\n\r\n{").encode())
        line, answer = 0, "closed"
        try:
            while time.monotonic() < END:
                try:
                    data = await asyncio.wait_for(r.read(4096), EVERY)
                except asyncio.TimeoutError:
                    w.write(f"X-Slow-{line}: {n}\r\n".encode() if kind == "head" else b" ")
                    line += 1
                    await w.drain()
                    continue
                if data:
                    answer = data.split(b"\r\n", 1)[0].decode(errors="replace")
                    await r.read()  # until closed
                break
            else:
                w.close()
                return
        except (ConnectionError, OSError):
            pass
        lives[kind].append(time.monotonic() - start)
        answers[kind][answer] = answers[kind].get(answer, 0) + 1
        w.close()

async def idle(source):
    try:
        r, w = await asyncio.open_connection(host, port, local_addr=(source, 0))
    except OSError:
        return None
    return r, w

probe = {"/healthz": [], "/correct": []}
statuses = {}

async def call(path, method, payload):
    r, w = await asyncio.open_connection(host, port)
    head = f"{method} {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n"
    if payload:
        head += f"Content-Type: application/json\r\nContent-Length: {len(payload)}\r\n"
    w.write(head.encode() + b"\r\n" + (payload or b""))
    start = time.monotonic()
    data = await asyncio.wait_for(r.read(), 10)
    w.close()
    return data.split(b" ", 2)[1].decode(), time.monotonic() - start

async def prober():
    while time.monotonic() < END:
        for name, path, method, payload in [("/healthz", "/healthz", "GET", None),
                                            ("/correct", "/api/v1/trackers/bench/correct", "POST", correct)]:
            try:
                status, took = await call(path, method, payload)
            except Exception as e:  # a refused or timed-out probe counts as a failure
                status, took = type(e).__name__, 10.0
            probe[name].append(took)
            statuses[(name, status)] = statuses.get((name, status), 0) + 1
        await asyncio.sleep(0.25)

def rss_mib():
    for line in open(f"/proc/{pid}/status"):
        if line.startswith(("VmRSS", "VmHWM")):
            yield line.split()[0].rstrip(":"), int(line.split()[1]) / 1024

async def first_answer(r):
    try:
        data = await asyncio.wait_for(r.read(4096), 1)
    except asyncio.TimeoutError:
        return "held"
    return "503" if data.startswith(b"HTTP/1.1 503") else "other"

async def main():
    global END
    held = [c for c in await asyncio.gather(*(idle("127.0.0.6") for _ in range(80))) if c]
    for outcome in await asyncio.gather(*(first_answer(r) for r, _ in held)):
        refused[outcome] = refused.get(outcome, 0) + 1
    END = time.monotonic() + minutes * 60
    tasks = [slow("head" if i % 2 else "body", f"127.0.0.{2 + i % 4}", i) for i in range(200)]
    await asyncio.gather(prober(), *tasks)
    # Idle connections are closed by the header-read timeout too (no request on them).
    print(f"80 idle connections from one address: {refused.get('held', 0)} held, {refused['503']} refused with 503 at once, {refused['other']} other answers")
    for kind, label in [("head", "slow heads"), ("body", "slow bodies")]:
        l = sorted(lives[kind])
        if l:
            print(f"{label}: {len(l)} closed by the server, lived p50 {statistics.median(l):.1f} s, max {l[-1]:.1f} s; answers {answers[kind]}")
    for name, t in probe.items():
        t = sorted(t)
        p99 = t[min(len(t) - 1, int(len(t) * 0.99))]
        print(f"probe {name}: {len(t)} calls, p50 {1000 * statistics.median(t):.1f} ms, p99 {1000 * p99:.1f} ms, max {1000 * t[-1]:.1f} ms")
    print("probe statuses:", {f"{k[0]} {k[1]}": v for k, v in sorted(statuses.items())})
    print("server memory:", ", ".join(f"{k} {v:.0f} MiB" for k, v in rss_mib()))

asyncio.run(main())
PY
curl -s "$ADDR/metrics" | grep -E '^trackerr_(connections|header_timeouts|slow_bodies)' || true
