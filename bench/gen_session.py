#!/usr/bin/env python3
"""Writes a session of a canonical tool (default the builtin `composite`, 22
markers) to stdout: FRAMES frames at 60 Hz of the body moving and rotating
~2 m from the tracker, each marker hidden in ~25 % of the frames, each
coordinate with 0.1 mm of noise.

Usage: gen_session.py FRAMES [TOOL_JSON] [--format csv-wide|csv-long|n3d|c3d]

csv-wide (default): one row per frame, micrometre decimals, empty cells for
hidden markers; csv-long: one row per seen marker; n3d: NDI's float32 binary
(hidden = -3.697e28); c3d: float points with the tool's marker ids as labels
(hidden = residual -1), Intel byte order, POINT:LONG_FRAMES beyond 65535
frames. The same seed gives the same samples in every format."""
import json
import math
import random
import struct
import sys

argv = sys.argv[1:]
fmt = "csv-wide"
if "--format" in argv:
    k = argv.index("--format")
    fmt = argv[k + 1]
    del argv[k:k + 2]
if fmt not in ("csv-wide", "csv-long", "n3d", "c3d"):
    sys.exit(f"unknown --format {fmt}")
frames = int(argv[0]) if argv else 100000
tool = argv[1] if len(argv) > 1 else "reference/bodies/composite.json"
markers = json.load(open(tool))["markers"]
ids = [m["id"] for m in markers]
local = [m["position"] for m in markers]
RATE = 60.0


def samples():
    """(frame, time, [xyz or None per marker]) in frame order."""
    rng = random.Random(5)
    for j in range(frames):
        t = j / RATE
        a = 0.5 * math.sin(t * 0.7)
        c, s = math.cos(a), math.sin(a)
        tx, ty, tz = 100 * math.sin(t * 0.3), 80 * math.cos(t * 0.2), -2200 + 50 * math.sin(t * 0.1)
        row = []
        for x, y, z in local:
            if rng.random() < 0.25:
                row.append(None)
                continue
            row.append((c * x - s * z + tx + rng.gauss(0, 0.1), y + ty + rng.gauss(0, 0.1),
                        s * x + c * z + tz + rng.gauss(0, 0.1)))
        yield j, t, row


def c3d_header_and_params():
    """The 512-byte header and one 512-byte block per 512 bytes of parameters."""
    n = len(ids)
    width = max(len(i) for i in ids)
    def record(group, name, body):
        # name length, group id, name, offset to the next record (from this field), body
        return struct.pack("<bb", len(name), group) + name.encode() + struct.pack("<h", 2 + len(body)) + body
    def param(kind, dims, data):
        return struct.pack("<bB", kind, len(dims)) + bytes(dims) + data + b"\0"
    labels = b"".join(i.ljust(width).encode() for i in ids)
    section = (record(-1, "POINT", b"\0")
               + record(1, "USED", param(2, [], struct.pack("<H", n)))
               + record(1, "SCALE", param(4, [], struct.pack("<f", -1.0)))
               + record(1, "RATE", param(4, [], struct.pack("<f", RATE)))
               + record(1, "UNITS", param(-1, [2], b"mm"))
               + record(1, "FRAMES", param(2, [], struct.pack("<H", min(frames, 65535))))
               + record(1, "LONG_FRAMES", param(4, [], struct.pack("<f", float(frames))))
               + record(1, "LABELS", param(-1, [width, n], labels)))
    section += b"\0\0"  # a record with an empty name ends the section
    blocks = (4 + len(section) + 511) // 512
    params = (bytes([1, 0x50, blocks, 84]) + section).ljust(512 * blocks, b"\0")
    header = bytearray(512)
    header[0], header[1] = 2, 0x50
    struct.pack_into("<HHHHHfHH", header, 2, n, 0, 1, min(frames, 65535), 0, -1.0, 2 + blocks, 0)
    struct.pack_into("<f", header, 20, RATE)
    return bytes(header) + params


out = sys.stdout.buffer
if fmt == "csv-wide":
    out.write(("frame,time," + ",".join(f"{i}_x,{i}_y,{i}_z" for i in ids) + "\n").encode())
elif fmt == "csv-long":
    out.write(b"frame,time,marker,x,y,z\n")
elif fmt == "n3d":
    out.write(struct.pack("<Bhhif", 32, len(ids), 3, frames, RATE).ljust(256, b"\0"))
else:
    out.write(c3d_header_and_params())
missing_n3d = struct.pack("<fff", -3.697e28, -3.697e28, -3.697e28)
missing_c3d = struct.pack("<ffff", 0.0, 0.0, 0.0, -1.0)
for j, t, row in samples():
    if fmt == "csv-wide":
        cells = [str(j), f"{t:.6f}"] + [",," if p is None else "%.6f,%.6f,%.6f" % p for p in row]
        out.write((",".join(cells) + "\n").encode())
    elif fmt == "csv-long":
        out.write("".join(f"{j},{t:.6f},{i},%.6f,%.6f,%.6f\n" % p for i, p in zip(ids, row) if p).encode())
    elif fmt == "n3d":
        out.write(b"".join(missing_n3d if p is None else struct.pack("<fff", *p) for p in row))
    else:
        out.write(b"".join(missing_c3d if p is None else struct.pack("<ffff", *p, 0.0) for p in row))
