"""A Zenoh client nobody here wrote (eclipse-zenoh) reads the bridge's keys directly.

`flextrack-bridge export` publishes the live service's topics; Python's `zenoh` connects in
client mode, decodes the payloads with this package's ctypes mirrors and checks the encoding
and attachment that docs/topics.md ("Zenoh") describes. A sample claiming another layout
version is refused by an importer, by name.
"""

import ctypes
import math
import os
import struct
import subprocess
import tempfile
import time

import pytest

import flextrack
from flextrack import types as t

zenoh = pytest.importorskip("zenoh")

from conftest import _bin  # noqa: E402


def _endpoint():
    pid = os.getpid()
    return "tcp/127.%d.%d.77:%d" % (200 + pid % 50, (pid // 50) % 250, 40000 + pid % 20000)


def _session(endpoint):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", '["%s"]' % endpoint)
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def _receive(sub, timeout, want):
    end = time.monotonic() + timeout
    got = []
    while time.monotonic() < end and len(got) < want:
        s = sub.try_recv()
        if s is None:
            time.sleep(0.005)
            continue
        got.append(s)
    return got


@pytest.fixture
def exporter(rig):
    ep = _endpoint()
    p = subprocess.Popen([_bin("flextrack-bridge"), "export", "--topics", rig.prefix, "--listen", ep],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    yield ep
    p.terminate()
    try:
        p.wait(timeout=5)
    except subprocess.TimeoutExpired:
        p.kill()


def test_python_zenoh_reads_skeleton_and_node_samples(rig, exporter):
    answer = flextrack.send_calibration(
        flextrack.calibration_request_from_json(rig.calibration_json()), rig.prefix)
    assert answer.accepted == 1, answer.reason_text()
    session = None
    end = time.monotonic() + 10
    while session is None:
        try:
            session = _session(exporter)
        except zenoh.ZError:
            if time.monotonic() > end:
                raise
            time.sleep(0.2)
    try:
        skel = session.declare_subscriber("flextrack/%s/skeleton" % rig.prefix)
        nodes = session.declare_subscriber("flextrack/%s/nodes/samples" % rig.prefix)
        frames = _receive(skel, 10, 50)
        assert len(frames) == 50
        for s in frames:
            assert str(s.encoding) == "application/octet-stream;" + t.SkeletonFrame.type_name()
            epoch, seq = struct.unpack("<QQ", s.attachment.to_bytes())
            assert epoch > 0
            f = t.SkeletonFrame.from_buffer_copy(s.payload.to_bytes())
            assert f.calibration_id == answer.calibration_id
            head = f.segment("Head")
            assert abs(math.sqrt(sum(c * c for c in head.orientation_wxyz)) - 1) < 1e-3
        seqs = [struct.unpack("<QQ", s.attachment.to_bytes())[1] for s in frames]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))

        batches = _receive(nodes, 10, 200)
        assert len(batches) == 200
        full = ctypes.sizeof(t.NodeSamples)
        addrs = set()
        for s in batches:
            assert str(s.encoding) == "application/octet-stream;" + t.NodeSamples.type_name()
            raw = s.payload.to_bytes()
            # Cut after the last used sample: pad back to the whole struct.
            b = t.NodeSamples.from_buffer_copy(raw + bytes(full - len(raw)))
            assert len(raw) == 24 + b.count * ctypes.sizeof(t.NodeSample)
            for i in range(b.count):
                addrs.add(str(b.samples[i].addr))
                q = b.samples[i].quat_wxyz
                assert abs(math.sqrt(sum(c * c for c in q)) - 1) < 1e-3
        assert len(addrs) == rig.nodes
    finally:
        session.close()


def test_an_importer_refuses_another_layout_version_by_name(rig, exporter):
    log = tempfile.NamedTemporaryFile(prefix="flextrack-import-", suffix=".log", delete=False)
    far = rig.prefix + "-far"
    p = subprocess.Popen([_bin("flextrack-bridge"), "import", "--connect", exporter,
                          "--remote-topics", rig.prefix, "--topics", far],
                         stdout=subprocess.DEVNULL, stderr=log)
    session = None
    try:
        end = time.monotonic() + 10
        while session is None:
            try:
                session = _session(exporter)
            except zenoh.ZError:
                if time.monotonic() > end:
                    raise
                time.sleep(0.2)
        old = "flextrack.SkeletonFrame.v2"
        text = ""
        end = time.monotonic() + 10
        while old not in text and time.monotonic() < end:
            session.put("flextrack/%s/skeleton" % rig.prefix, bytes(ctypes.sizeof(t.SkeletonFrame)),
                        encoding=zenoh.Encoding("application/octet-stream;" + old))
            time.sleep(0.2)
            with open(log.name) as f:
                text = f.read()
        assert old in text, text
        assert t.SkeletonFrame.type_name() in text, text
    finally:
        if session is not None:
            session.close()
        p.terminate()
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
        os.unlink(log.name)
