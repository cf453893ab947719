#!/usr/bin/env python3
"""The OpenIGTLink service against pyigtl 0.3.4, a peer no one here wrote
(run by scripts/igtl-peers, which makes the venv; README, "OpenIGTLink").

    python scripts/igtl-peers.py ./target/debug/trackerr

1. pyigtl as a client of `trackerr serve --igtl`: a TRANSFORM and a POINT
   frame of the composite body; the answers (TRANSFORM <device>Corr, POINT
   <device>Err with its metadata) must equal what /correct and /predict
   answer for the same inputs: the pose to f32 rounding of the same numbers,
   every figure exactly.
2. The proxy: a pyigtl server plays PLUS and streams the tool's pose to
   `trackerr serve --igtl-upstream`, a pyigtl client plays Slicer; Slicer gets
   the upstream frame and the answers, its own message reaches PLUS, and the
   stream comes back after PLUS restarts.
3. Malformed messages on a raw socket (bad CRC, truncated body, a body size
   of 2^64 - 1, an unknown type): each gets a STATUS, the server stays up and
   answers the next good message (on a new connection after 2^64 - 1).
"""

import json
import pathlib
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request

import numpy as np
import pyigtl
from pyigtl.messages import CRC64, MessageBase

ROOT = pathlib.Path(__file__).resolve().parent.parent
HEADER = 58


def f32(x):
    return float(np.float32(x))


def rot(axis, deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    m = {"x": [[1, 0, 0], [0, c, -s], [0, s, c]], "y": [[c, 0, s], [0, 1, 0], [-s, 0, c]],
         "z": [[c, -s, 0], [s, c, 0], [0, 0, 1]]}[axis]
    return np.array(m, dtype=float)


def pose_matrix(angles, translation):
    m = np.eye(4)
    m[:3, :3] = rot("x", angles[0]) @ rot("y", angles[1]) @ rot("z", angles[2])
    m[:3, 3] = translation
    return m


class Server:
    """`trackerr serve` with an OpenIGTLink listener on a fresh database."""

    def __init__(self, binary, tmp, name, *args):
        self.log = open(pathlib.Path(tmp) / f"{name}.log", "w")
        db = pathlib.Path(tmp) / f"{name}.db"
        self.proc = subprocess.Popen(
            [binary, "serve", "--create", "--db", str(db), "--bind", "127.0.0.1:0", "--workers", "1",
             "--igtl", "127.0.0.1:0", "--igtl-tracker", "certus", *args],
            stdout=subprocess.PIPE, stderr=self.log, text=True)
        self.url = self.proc.stdout.readline().strip().removeprefix("listening on ")
        line = self.proc.stdout.readline().strip()
        assert line.startswith("OpenIGTLink") and " on 127.0.0.1:" in line, line
        self.igtl_port = int(line.split(" on 127.0.0.1:")[1].split()[0])
        self.http("POST", "/trackers", {"name": "certus"})
        model = self.http("POST", "/trackers/certus/models", json.loads((ROOT / "reference/table3-model.json").read_text()))
        self.http("PUT", "/trackers/certus/active-model", {"model_id": model["id"]})
        self.tool = self.http("GET", "/tools/composite")

    def http(self, method, path, body=None):
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(f"{self.url}/api/v1{path}", data=data, method=method,
                                     headers={"content-type": "application/json"})
        with urllib.request.urlopen(req, timeout=10) as r:
            return json.load(r)

    def stop(self):
        self.proc.terminate()
        self.proc.wait(timeout=20)
        self.log.close()
        text = pathlib.Path(self.log.name).read_text()
        assert "panicked" not in text, text


def wait(peer, device, timeout=10.0):
    message = peer.wait_for_message(device, timeout=timeout)
    assert message is not None, f"no {device} within {timeout} s"
    return message


def check_answer(server, corr, err, frame):
    """corr and err against /correct with `frame` and /predict at its pose."""
    corrected = server.http("POST", "/trackers/certus/correct", {"tool": "composite", **frame})
    pose = corrected["pose"]
    for r in range(3):
        for c in range(3):
            assert float(corr.matrix[r, c]) == f32(pose["rotation"][r][c]), (r, c, corr.matrix, pose)
        assert float(corr.matrix[r, 3]) == f32(pose["translation"][r]), (r, corr.matrix, pose)
    request = {"tool": "composite", "model": {"model_id": corrected["model_id"]}, "pose": pose}
    if "markers" in frame:
        request["visible"] = sorted(corrected["corrected"])
    predicted = server.http("POST", "/predict", request)
    meta = err.metadata
    assert meta["model_id"] == str(corrected["model_id"]) and meta["model"] == predicted["model"], meta
    assert json.loads(meta["fre_mm"]) == corrected["fre_mm"]
    assert json.loads(meta["warnings"]) == corrected["warnings"] + [
        w for w in predicted["warnings"] if w not in corrected["warnings"]]
    names = list(err.names)
    assert sorted(names) == sorted(predicted["targets"]), (names, predicted)
    R, T = np.array(pose["rotation"]), np.array(pose["translation"])
    for i, name in enumerate(names):
        figures = predicted["targets"][name]
        for key in ("bias_mm", "covariance_mm2", "rms_mm"):
            assert json.loads(meta[f"{name}.{key}"]) == figures[key], (name, key)
        assert float(err.diameters[i]) == f32(2 * figures["rms_mm"])
        local = server.tool["tip"] if name == "tip" else server.tool["targets"][name]
        at = R @ np.array(local) + T
        assert [float(v) for v in err.positions[i]] == [f32(v) for v in at], (name, err.positions[i], at)
    return predicted


def client_test(server):
    client = pyigtl.OpenIGTLinkClient(host="127.0.0.1", port=server.igtl_port)
    try:
        # TRANSFORM: the pose as the tracker reports it.
        m = pose_matrix((-20, 10, 15), (-235, -140, -2200)).astype(np.float32)
        client.send_message(pyigtl.TransformMessage(m, device_name="composite"), wait=True)
        corr, err = wait(client, "compositeCorr"), wait(client, "compositeErr")
        rotation = [[float(m[r, c]) for c in range(3)] for r in range(3)]
        check_answer(server, corr, err, {"pose": {"rotation": rotation, "translation": [float(v) for v in m[:3, 3]]}})
        assert json.loads(err.metadata["pose_residual_mm"]) < 1e-6, err.metadata
        assert not np.allclose(corr.matrix[:3, 3], m[:3, 3], atol=1e-3), "the correction moved the pose"
        print("pyigtl client: TRANSFORM answered as /correct and /predict answer it")

        # POINT: eight of the markers (names are marker ids), header version 2 with metadata.
        ids = ["P1", "P2", "P5", "C11", "C12", "C21", "C33", "C44"]
        markers = {mk["id"]: mk["position"] for mk in server.tool["markers"]}
        pose = pose_matrix((-25, 5, 40), (-200, -120, -2150))
        positions = [list((pose[:3, :3] @ np.array(markers[i]) + pose[:3, 3]).astype(np.float32)) for i in ids]
        point = pyigtl.PointMessage(positions=positions, names=ids, device_name="composite")
        point.header_version = 2
        point.metadata = {"tracker": "certus"}
        client.send_message(point, wait=True)
        corr, err = wait(client, "compositeCorr"), wait(client, "compositeErr")
        frame = {"markers": {i: [float(v) for v in p] for i, p in zip(ids, positions)}}
        check_answer(server, corr, err, frame)
        print("pyigtl client: POINT frame answered as /correct and /predict answer it")
    finally:
        client.stop()


def proxy_test(binary, tmp):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        plus_port = s.getsockname()[1]
    plus = pyigtl.OpenIGTLinkServer(port=plus_port, local_server=True)
    proxy = Server(binary, tmp, "proxy", "--igtl-upstream", f"127.0.0.1:{plus_port}")
    slicer = pyigtl.OpenIGTLinkClient(host="127.0.0.1", port=proxy.igtl_port)
    try:
        for round_, angles in enumerate([(-20, 10, 15), (-10, 20, -30)]):
            deadline = time.time() + 20
            while not plus.is_connected():
                assert time.time() < deadline, "trackerr did not connect to the upstream server"
                time.sleep(0.05)
            m = pose_matrix(angles, (-235, -140, -2200)).astype(np.float32)
            got = {}
            while len(got) < 3:
                assert time.time() < deadline, f"round {round_}: Slicer got only {sorted(got)}"
                plus.send_message(pyigtl.TransformMessage(m, device_name="composite"), wait=False)
                time.sleep(0.05)
                for message in slicer.get_latest_messages():
                    got[message.device_name] = message
            assert set(got) == {"composite", "compositeCorr", "compositeErr"}, sorted(got)
            assert np.array_equal(got["composite"].matrix, m), "the upstream frame passes unchanged"
            rotation = [[float(m[r, c]) for c in range(3)] for r in range(3)]
            frame = {"pose": {"rotation": rotation, "translation": [float(v) for v in m[:3, 3]]}}
            check_answer(proxy, got["compositeCorr"], got["compositeErr"], frame)
            slicer.send_message(pyigtl.StringMessage(f"hello {round_}", device_name="Command"), wait=True)
            assert wait(plus, "Command").string == f"hello {round_}", "the client's message reaches upstream"
            print(f"proxy round {round_}: PLUS -> trackerr -> Slicer with the answers added, Slicer -> PLUS")
            if round_ == 0:  # PLUS restarts; trackerr reconnects with back-off
                plus.stop()
                time.sleep(0.5)
                plus = pyigtl.OpenIGTLinkServer(port=plus_port, local_server=True)
    finally:
        slicer.stop()
        plus.stop()
        proxy.stop()


class Raw:
    """A raw socket, reading messages with pyigtl's parser (STATUS by hand: pyigtl has none)."""

    def __init__(self, port):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10)

    def read_exact(self, n):
        data = b""
        while len(data) < n:
            chunk = self.sock.recv(n - len(data))
            if not chunk:
                return None
            data += chunk
        return data

    def recv(self):
        header = self.read_exact(HEADER)
        if header is None:
            return None
        fields = MessageBase.parse_header(header)
        body = self.read_exact(fields["body_size"])
        # pyigtl does not check CRCs: this peer does, with pyigtl's CRC-64.
        assert CRC64(body) == struct.unpack("> Q", header[50:58])[0], "trackerr's CRC"
        if fields["message_type"] == "STATUS":
            content = body[12 + 8:] if fields["header_version"] > 1 else body  # extended header
            code, _subcode, name = struct.unpack("> H q 20s", content[:30])
            return ("STATUS", code, content[30:].split(b"\0")[0].decode())
        message = MessageBase.create_message(fields["message_type"])
        message.unpack(fields, body)
        return message

    def closed(self):
        return self.recv() is None


def with_body(message_bytes, body):
    header = bytearray(message_bytes[:HEADER])
    header[42:50] = struct.pack("> Q", len(body))
    header[50:58] = struct.pack("> Q", CRC64(body))
    return bytes(header) + body


def malformed_test(server):
    good = pyigtl.TransformMessage(pose_matrix((-20, 10, 15), (-235, -140, -2200)), device_name="composite").pack()
    raw = Raw(server.igtl_port)

    def answered():
        corr, err = raw.recv(), raw.recv()
        assert corr.device_name == "compositeCorr" and err.device_name == "compositeErr", (corr, err)

    bad_crc = bytearray(good)
    bad_crc[57] ^= 0xFF
    truncated = with_body(good, good[HEADER:HEADER + 20])
    unknown = bytearray(with_body(good, good[HEADER:]))
    unknown[2:14] = b"NOTATYPE".ljust(12, b"\0")
    for name, bad, code in [("bad CRC", bad_crc, 9), ("truncated body", truncated, 0), ("unknown type", unknown, 12)]:
        raw.sock.sendall(bytes(bad))
        status = raw.recv()
        assert status[:2] == ("STATUS", code), (name, status)
        raw.sock.sendall(good)
        answered()
        print(f"malformed: {name} -> STATUS {code} ({status[2]}); the next good message is answered")
    huge = bytearray(good[:HEADER])
    huge[42:50] = struct.pack("> Q", 2**64 - 1)
    raw.sock.sendall(bytes(huge))
    status = raw.recv()
    assert status[:2] == ("STATUS", 8) and raw.closed(), status
    raw = Raw(server.igtl_port)
    raw.sock.sendall(good)
    answered()
    print(f"malformed: body size 2^64-1 -> STATUS 8 ({status[2]}), closed; a new connection is answered")


def main():
    binary = sys.argv[1]
    with tempfile.TemporaryDirectory() as tmp:
        server = Server(binary, tmp, "server")
        try:
            client_test(server)
            malformed_test(server)
        finally:
            server.stop()
        proxy_test(binary, tmp)
    print("OpenIGTLink against pyigtl: all checks passed")


if __name__ == "__main__":
    main()
