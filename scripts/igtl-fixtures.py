#!/usr/bin/env python3
"""Packs OpenIGTLink messages with pyigtl into testdata/igtl/ (the Rust codec's
conformance fixtures, server/src/igtl/tests.rs) and writes manifest.json, the
values each file holds as read back from the bytes pyigtl wrote.

    python3 -m venv /tmp/igtl-venv && /tmp/igtl-venv/bin/pip install pyigtl==0.3.4
    /tmp/igtl-venv/bin/python scripts/igtl-fixtures.py            # write testdata/igtl/
    /tmp/igtl-venv/bin/python scripts/igtl-fixtures.py --check DIR  # pyigtl reads DIR/*.igtl

pyigtl packs TRANSFORM, STRING, POINT and POSITION (and IMAGE, POLYDATA), not
STATUS or TDATA. Its POSITION is not the protocol's 12/24/28-byte content but
152 bytes per element (a POINT element with a quaternion); the fixture of it
is there to show that the codec refuses it cleanly. pyigtl's encode_text
raises on a non-ASCII value, so metadata values are ASCII; keys may be UTF-8.
"""

import importlib.metadata
import json
import pathlib
import struct
import sys

import numpy as np
import pyigtl

OUT = pathlib.Path(__file__).resolve().parent.parent / "testdata" / "igtl"
TIMESTAMP = 1700000000.25  # exact in binary: the fraction is 2^30 / 2^32


def f32(values):
    """The float32 values pyigtl writes, as exact Python floats."""
    return [float(np.float32(v)) for v in values]


def header_fields(data):
    version, type_name, device, seconds, fraction, body_size, crc = struct.unpack("> H 12s 20s II Q Q", data[:58])
    return {
        "version": version,
        "type": type_name.rstrip(b"\0").decode(),
        "device_name": device.rstrip(b"\0").decode(),
        "seconds": seconds,
        "fraction": fraction,
        "body_size": body_size,
        "crc": f"{crc:016x}",
    }


def with_header(msg, version, message_id, metadata):
    msg.header_version = version
    msg.message_id = message_id
    msg.metadata = dict(metadata)
    return msg


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    matrix = np.array([[0.0, -1.0, 0.0, 12.5], [1.0, 0.0, 0.0, -3.25], [0.0, 0.0, 1.0, 100.125], [0, 0, 0, 1]])
    metadata = [("Unit", "mm"), ("TransformStatus", "OK"), ("Größe", "3")]
    points = [[1.5, 2.5, -3.5], [10.0, 20.0, 30.0]]
    cases = []

    def add(name, msg, content):
        data = msg.pack()
        (OUT / name).write_bytes(data)
        entry = header_fields(data)
        entry.update(file=name, message_id=msg.message_id if msg.header_version > 1 else 0, content=content)
        entry["metadata"] = [[k, 3, v] for k, v in msg.metadata.items()] if msg.header_version > 1 else []
        cases.append(entry)

    transform = {"kind": "TRANSFORM", "matrix": f32(matrix[0:3, :].T.flatten())}
    for version, mid, meta in [(1, 0, []), (2, 7, metadata), (3, 8, metadata[:1])]:
        msg = pyigtl.TransformMessage(matrix, timestamp=TIMESTAMP, device_name="StylusToTracker")
        add(f"transform_v{version}.igtl", with_header(msg, version, mid, meta), transform)

    for version, mid, meta in [(1, 0, []), (2, 9, metadata)]:
        msg = pyigtl.StringMessage("CMD_0001 start tracking", timestamp=TIMESTAMP, device_name="Command")
        add(
            f"string_v{version}.igtl",
            with_header(msg, version, mid, meta),
            {"kind": "STRING", "encoding": 3, "text": "CMD_0001 start tracking"},
        )

    point_content = {
        "kind": "POINT",
        "points": [
            {
                "name": n,
                "group": "Fiducials",
                "rgba": rgba,
                "position": f32(p),
                "diameter": float(np.float32(d)),
                "owner": "Image1",
            }
            for n, rgba, p, d in zip(["F1", "F2"], [[255, 0, 0, 255], [0, 255, 0, 128]], points, [2.0, 3.5])
        ],
    }
    for version, mid, meta in [(1, 0, []), (2, 10, metadata)]:
        msg = pyigtl.PointMessage(
            positions=points,
            names=["F1", "F2"],
            rgba_colors=[[255, 0, 0, 255], [0, 255, 0, 128]],
            diameters=[2.0, 3.5],
            groups="Fiducials",
            owners="Image1",
            timestamp=TIMESTAMP,
            device_name="Fiducials",
        )
        add(f"point_v{version}.igtl", with_header(msg, version, mid, meta), point_content)

    msg = pyigtl.PositionMessage(
        positions=[1.0, 2.0, 3.0], quaternions=[0.0, 0.0, 0.0, 1.0], timestamp=TIMESTAMP, device_name="Tool"
    )
    add("position_pyigtl_v1.igtl", with_header(msg, 1, 0, []), {"kind": "REFUSED", "content_size": 152})

    manifest = {
        "generator": f"pyigtl {importlib.metadata.version('pyigtl')} (MIT), scripts/igtl-fixtures.py",
        "timestamp": TIMESTAMP,
        "cases": cases,
    }
    (OUT / "manifest.json").write_text(json.dumps(manifest, indent=1, ensure_ascii=False) + "\n")
    print(f"wrote {len(cases)} messages to {OUT}")


def check(directory):
    """Decodes every *.igtl file of DIRECTORY with pyigtl and prints what it read;
    exits 1 if pyigtl fails on one it should read."""
    files = sorted(pathlib.Path(directory).glob("*.igtl"))
    failures = 0
    for path in files:
        data = path.read_bytes()
        fields = pyigtl.MessageBase.parse_header(data[:58])
        body = data[58 : 58 + fields["body_size"]]
        msg = pyigtl.MessageBase.create_message(fields["message_type"])
        if msg is None:
            print(f"{path.name}: not checked (pyigtl has no {fields['message_type']} message)")
            continue
        if fields["message_type"] == "POSITION":
            print(f"{path.name}: not checked (pyigtl's POSITION is not the protocol's layout)")
            continue
        try:
            assert pyigtl.messages.CRC64(body) == struct.unpack("> Q", data[50:58])[0], "CRC"
            msg.unpack(fields, body)
            content = {
                "TRANSFORM": lambda: msg.matrix.tolist(),
                "STRING": lambda: msg.string,
                "POINT": lambda: list(zip(msg.names, msg.positions)),
            }[fields["message_type"]]()
            print(f"{path.name}: v{msg.header_version} {msg.device_name!r} id {msg.message_id} {msg.metadata} {content}")
        except Exception as err:  # report every file, then fail
            failures += 1
            print(f"{path.name}: pyigtl failed: {err!r}")
    print(f"pyigtl read {len(files)} files, {failures} failures")
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--check":
        check(sys.argv[2])
    else:
        main()
