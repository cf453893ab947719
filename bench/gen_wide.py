#!/usr/bin/env python3
"""Writes a csv-wide session of the builtin `composite` tool (22 markers) to stdout:
FRAMES frames at 60 Hz of the body moving and rotating ~2 m from the tracker,
each marker hidden in ~25 % of the frames (empty cells), coordinates with
micrometre decimals. Usage: gen_wide.py FRAMES [TOOL_JSON]"""
import json
import math
import random
import sys

frames = int(sys.argv[1]) if len(sys.argv) > 1 else 100000
tool = sys.argv[2] if len(sys.argv) > 2 else "reference/bodies/composite.json"
markers = json.load(open(tool))["markers"]
ids = [m["id"] for m in markers]
local = [m["position"] for m in markers]
rng = random.Random(5)
out = sys.stdout
out.write("frame,time," + ",".join(f"{i}_x,{i}_y,{i}_z" for i in ids) + "\n")
empty = ",,"
for j in range(frames):
    t = j / 60.0
    a = 0.5 * math.sin(t * 0.7)
    c, s = math.cos(a), math.sin(a)
    tx, ty, tz = 100 * math.sin(t * 0.3), 80 * math.cos(t * 0.2), -2200 + 50 * math.sin(t * 0.1)
    cells = [str(j), f"{t:.6f}"]
    for (x, y, z) in local:
        if rng.random() < 0.25:
            cells.append(empty)
            continue
        px = c * x - s * z + tx + rng.gauss(0, 0.1)
        py = y + ty + rng.gauss(0, 0.1)
        pz = s * x + c * z + tz + rng.gauss(0, 0.1)
        cells.append(f"{px:.6f},{py:.6f},{pz:.6f}")
    out.write(",".join(cells) + "\n")
