#!/usr/bin/env python3
"""End-to-end smoke test of flextrack-node-host (python3 standard library only).

Builds JY901 frames by hand from the protocol (55 TYPE D0..D7 SUM, four little-endian i16,
SUM = low byte of the sum of the first ten bytes), writes them into a FIFO read by
flextrack-node-host, and talks UDP to it on a loopback address given by --addr. Every process
it starts is stopped at the end; it exits non-zero if a check fails and ends with the line
"N passed, M failed".

    python3 firmware/host/smoke_test.py [--binary PATH] [--addr 127.0.1.200] [--port 9250]
"""

import argparse
import math
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
PREFIX = b"\xfeFT"


def frame(ftype, values):
    body = bytes([0x55, ftype]) + struct.pack("<4h", *values)
    return body + bytes([sum(body) & 0xFF])


def fixed(v):
    return max(-32768, min(32767, int(round(v * 32768))))


def quat_frame(w, x, y, z):
    return frame(0x59, [fixed(w), fixed(x), fixed(y), fixed(z)])


def time_frame(sample):
    # YY MM DD hh mm ss msL msH; the millisecond field carries the sample number.
    body = bytes([0x55, 0x50, 26, 1, 1, 0, 0, 0]) + struct.pack("<H", sample)
    return body + bytes([sum(body) & 0xFF])


def cycle(sample, q):
    return time_frame(sample) + quat_frame(*q)


def quat_for(sample):
    """A unit quaternion (w, x, y, z) that changes with the sample: a turn about Z."""
    a = 0.1 * sample
    return (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))


def parse_frames(data):
    """Splits a reply into frames, checking sizes and sums; returns [(type, payload)]."""
    if len(data) % 11:
        raise AssertionError("reply of %d bytes is not whole frames" % len(data))
    out = []
    for k in range(0, len(data), 11):
        f = data[k:k + 11]
        if f[0] != 0x55 or (sum(f[:10]) & 0xFF) != f[10]:
            raise AssertionError("bad frame %s" % f.hex())
        out.append((f[1], f[2:10]))
    return out


def decode_quat(payload):
    return tuple(v / 32768.0 for v in struct.unpack("<4h", payload))


class Node:
    """One flextrack-node-host process with a FIFO for its sensor side."""

    def __init__(self, binary, workdir, addr, port, extra=()):
        self.fifo = os.path.join(workdir, "uart-%d.fifo" % port)
        self.out = os.path.join(workdir, "uart-out-%d.bin" % port)
        self.log = os.path.join(workdir, "node-%d.log" % port)
        os.mkfifo(self.fifo)
        self.addr = (addr, port)
        with open(self.log, "wb") as log:
            self.proc = subprocess.Popen(
                [binary, "--uart", self.fifo, "--uart-out", self.out,
                 "--listen", "%s:%d" % self.addr, "--status-every", "1", *extra],
                stdout=log, stderr=log)
        self.writer = None

    def open_writer(self):
        # The node holds the FIFO open for reading, so this does not block for long; retry while
        # the process starts.
        deadline = time.time() + 5
        while True:
            try:
                fd = os.open(self.fifo, os.O_WRONLY | os.O_NONBLOCK)
                os.set_blocking(fd, True)
                self.writer = fd
                return
            except OSError:
                if time.time() > deadline or self.proc.poll() is not None:
                    raise
                time.sleep(0.02)

    def write(self, data):
        os.write(self.writer, data)

    def close_writer(self):
        if self.writer is not None:
            os.close(self.writer)
            self.writer = None

    def stop(self):
        self.close_writer()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                return self.proc.wait(timeout=3)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                return None
        return self.proc.returncode

    def log_text(self):
        try:
            with open(self.log, "r", errors="replace") as f:
                return f.read()
        except OSError:
            return ""


class Client:
    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))

    def drain(self):
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recvfrom(2048)
        except BlockingIOError:
            pass
        finally:
            self.sock.setblocking(True)

    def ask(self, to, payload, timeout=0.5):
        self.drain()
        self.sock.sendto(payload, to)
        return self.recv(timeout)

    def recv(self, timeout=0.5):
        self.sock.settimeout(timeout)
        try:
            data, _ = self.sock.recvfrom(2048)
            return data
        except socket.timeout:
            return None

    def count_for(self, seconds):
        end = time.time() + seconds
        n = 0
        while True:
            left = end - time.time()
            if left <= 0:
                return n
            self.sock.settimeout(left)
            try:
                self.sock.recvfrom(2048)
                n += 1
            except socket.timeout:
                return n


def wait_for(pred, timeout=2.0, step=0.02):
    end = time.time() + timeout
    while time.time() < end:
        v = pred()
        if v:
            return v
        time.sleep(step)
    return pred()


def status(client, to):
    r = client.ask(to, PREFIX + b"S")
    assert r and r[:4] == PREFIX + b"s", "no status reply: %r" % (r,)
    count = r[5]
    fields = struct.unpack("<%dI" % count, r[6:6 + 4 * count])
    names = ["uart_bytes", "frames", "bad_checksums", "unknown_types", "skipped", "overruns",
             "sets", "cycles_dropped", "datagrams", "queries", "unanswered", "repeats",
             "commands", "ragged", "refused_bytes", "uart_out", "reg_replies", "reg_dropped",
             "node_commands", "auto_sent", "auto_skipped", "baud_changes", "baud",
             "frames_in_set", "set_age_ms", "fresh", "uptime_ms"]
    return dict(zip(names, fields))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--binary", default=os.path.join(HERE, "build", "flextrack-node-host"))
    ap.add_argument("--addr", default="127.0.1.200", help="loopback address to serve on")
    ap.add_argument("--port", type=int, default=9250)
    args = ap.parse_args()
    if not args.addr.startswith("127."):
        print("smoke_test: --addr must be a loopback address (127.x.y.z)", file=sys.stderr)
        return 2
    if not os.access(args.binary, os.X_OK):
        print("smoke_test: %s not built (make -C firmware/host)" % args.binary, file=sys.stderr)
        return 2

    passed = []
    failed = []
    workdir = tempfile.mkdtemp(prefix="flextrack-node-smoke-")
    nodes = []
    client = Client()

    def check(name, fn):
        try:
            fn()
            passed.append(name)
            print("ok   " + name)
        except Exception as e:  # noqa: BLE001 - every failure is reported the same way
            failed.append(name)
            print("FAIL %s: %s" % (name, e))

    try:
        # -- command line ---------------------------------------------------------------------
        def refuses(argv, words):
            p = subprocess.run([args.binary] + argv, capture_output=True, text=True, timeout=5)
            assert p.returncode == 1, "exit %d for %s" % (p.returncode, argv)
            lines = p.stderr.strip().splitlines()
            assert len(lines) == 1, "expected one line, got %r" % p.stderr
            for w in words:
                assert w in lines[0], "%r not in %r" % (w, lines[0])

        dummy = os.path.join(workdir, "dummy.fifo")
        os.mkfifo(dummy)
        check("refuses a non-loopback --listen",
              lambda: refuses(["--uart", dummy, "--listen", "0.0.0.0:9250"], ["loopback", "0.0.0.0"]))
        check("refuses a non-loopback --target",
              lambda: refuses(["--uart", dummy, "--listen", "%s:%d" % (args.addr, args.port),
                               "--auto-send", "10", "--target", "192.168.50.1:9999"], ["loopback"]))
        check("bad flag: one line, exit 1", lambda: refuses(["--frobnicate"], ["--frobnicate"]))
        check("missing --listen: one line, exit 1", lambda: refuses(["--uart", dummy], ["--listen"]))

        def help_ok():
            p = subprocess.run([args.binary, "--help"], capture_output=True, text=True, timeout=5)
            assert p.returncode == 0 and "--uart" in p.stdout
        check("--help", help_ok)

        # -- one node on a FIFO ---------------------------------------------------------------
        node = Node(args.binary, workdir, args.addr, args.port, ["--quiet"])
        nodes.append(node)
        to = node.addr
        node.open_writer()

        check("no reply before any complete set",
              lambda: _assert(client.ask(to, b"\x00", timeout=0.3) is None, "got a reply"))

        sample = [0]

        def write_cycles(n, garbage=b""):
            for _ in range(n):
                node.write(garbage + cycle(sample[0], quat_for(sample[0])))
                sample[0] += 1

        def latest_reply_is(expected_sample):
            r = client.ask(to, b"\x00")
            if not r:
                return False
            frames = parse_frames(r)
            return [t for t, _ in frames] == [0x50, 0x59] and \
                struct.unpack("<H", frames[0][1][6:8])[0] == expected_sample

        def query_decodes_quaternion():
            write_cycles(5, garbage=b"\x00\x13\x37")
            last = sample[0] - 1
            assert wait_for(lambda: latest_reply_is(last)), "reply never showed sample %d" % last
            r = client.ask(to, b"\x00")
            frames = parse_frames(r)
            assert len(r) == 22, "reply of %d bytes" % len(r)
            q = decode_quat(frames[1][1])
            want = quat_for(last)
            assert all(abs(a - b) <= 1.5 / 32768 for a, b in zip(q, want)), (q, want)
            assert abs(sum(c * c for c in q) - 1) < 1e-3, "not a unit quaternion: %r" % (q,)
        check("query answers time + quaternion, quaternion decodes (w x y z)", query_decodes_quaternion)

        def ring_query():
            # Protocol 2, written from firmware/README.md: FE 52 VER FLAGS BOOT ACK.
            r = client.ask(to, b"\xFE\x52\x01\x00" + b"\x00" * 6)
            assert r and r[:3] == b"\xFE\x72\x01", r
            n, boot, first, newest, lost, now = struct.unpack("<BHIIII", r[3:22])
            assert n >= 1 and lost == 0 and boot != 0 and first + n - 1 <= newest, (n, first, newest)
            pos, samples = 22, []
            for _ in range(n):
                k, _age = r[pos], struct.unpack("<H", r[pos + 1:pos + 3])[0]
                frames = parse_frames(r[pos + 3:pos + 3 + 11 * k])
                assert [t for t, _ in frames] == [0x50, 0x59], frames
                samples.append(struct.unpack("<H", frames[0][1][6:8])[0])
                pos += 3 + 11 * k
            assert pos == len(r), "a reply longer than its cycles"
            assert samples == list(range(samples[0], samples[0] + n)), samples
            assert samples[-1] == sample[0] - 1, "the newest cycle is the last written"
            # Everything held: an empty reply that still says where the node stands.
            r = client.ask(to, b"\xFE\x52\x01\x01" + struct.pack("<HI", boot, newest))
            assert r and r[3] == 0 and struct.unpack("<I", r[6:10])[0] == newest + 1, r
        check("ring query (protocol 2): every cycle after the ACK, in order", ring_query)

        def bad_checksum_is_dropped():
            before = status(client, to)
            good = sample[0] - 1
            bad = bytearray(cycle(sample[0], quat_for(sample[0])))
            bad[21] ^= 0x01  # the quaternion's SUM
            node.write(bytes(bad))
            sample[0] += 1
            assert wait_for(lambda: status(client, to)["bad_checksums"] == before["bad_checksums"] + 1)
            assert latest_reply_is(good), "the damaged cycle reached a reply"
            write_cycles(2)
            assert wait_for(lambda: latest_reply_is(sample[0] - 1))
        check("a bad checksum is dropped and never reaches a reply", bad_checksum_is_dropped)

        def version():
            r = client.ask(to, PREFIX + b"V")
            assert r and r[:4] == PREFIX + b"v", r
            assert r[4] == 2, "protocol %d" % r[4]
            assert r[8] & 16, "capabilities 0x%02x without the ring (16)" % r[8]
            assert r[9:].decode().startswith("flextrack-node %d.%d.%d" % (r[5], r[6], r[7])), r[9:]
        check("node-level V", version)

        check("node-level I",
              lambda: _assert(client.ask(to, PREFIX + b"I\x03") == PREFIX + b"i\x03", "identify reply"))
        check("node-level unknown opcode",
              lambda: _assert(client.ask(to, PREFIX + b"?") == PREFIX + b"!?\x01", "error reply"))

        def commands_forwarded():
            cmds = bytes.fromhex("FFAA6988B5 FFAA020002 FFAA03")  # ragged tail: 3 bytes
            client.sock.sendto(cmds, to)
            assert client.recv(0.3) is None, "a command datagram got a reply"
            def written():
                try:
                    with open(node.out, "rb") as f:
                        return f.read()
                except OSError:
                    return b""
            assert wait_for(lambda: len(written()) >= 10)
            time.sleep(0.1)
            assert written() == cmds[:10], written().hex()
            st = status(client, to)
            assert st["commands"] == 2 and st["ragged"] == 1 and st["refused_bytes"] == 3, st
        check("FF AA commands forwarded verbatim, ragged tail refused", commands_forwarded)

        def register_read():
            reply = frame(0x5F, [0x0201, 0x000B, 0x0006, 0])
            client.drain()
            client.sock.sendto(bytes.fromhex("FFAA270200"), to)
            time.sleep(0.05)
            node.write(reply)
            got = client.recv(1.0)
            assert got == reply, "got %r" % (got,)
            assert latest_reply_is(sample[0] - 1), "the 0x5F entered a query reply"
        check("register read: the 0x5F reply goes to the reader", register_read)

        def fifo_reopen():
            last = sample[0] - 1
            node.close_writer()
            time.sleep(0.2)
            assert node.proc.poll() is None, "node exited when the writer went away"
            assert latest_reply_is(last), "last frames not served while no writer"
            node.open_writer()
            write_cycles(3)
            assert wait_for(lambda: latest_reply_is(sample[0] - 1)), "new writer's frames not served"
        check("FIFO writer goes away and comes back", fifo_reopen)

        def auto_send_command():
            r = client.ask(to, PREFIX + b"A\x01" + struct.pack("<H", 50) + b"\x02")
            assert r and r[:5] == PREFIX + b"a\x01", r
            n = client.count_for(1.0)
            assert 35 <= n <= 60, "%d datagrams in 1 s at 50 Hz" % n
            r = client.ask(to, PREFIX + b"A\x00\x00\x00\x00")
            time.sleep(0.1)
            client.drain()
            n = client.count_for(0.3)
            assert n == 0, "%d datagrams after auto-send off" % n
        check("node-level A: auto-send to the last sender at 50 Hz, then off", auto_send_command)

        def status_counts():
            st = status(client, to)
            assert st["frames"] >= 2 * sample[0] - 2, st
            assert st["bad_checksums"] == 1, st
            assert st["frames_in_set"] == 2 and st["baud"] == 115200, st
        check("node-level S counters", status_counts)

        def sigterm():
            rc = node.stop()
            assert rc == 0, "exit %r" % rc
        check("SIGTERM: clean exit 0", sigterm)

        # -- a second node auto-sending by flag -----------------------------------------------
        def auto_send_flag():
            target = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            target.bind(("127.0.0.1", 0))
            tport = target.getsockname()[1]
            n2 = Node(args.binary, workdir, args.addr, args.port + 1,
                      ["--quiet", "--auto-send", "100", "--target", "127.0.0.1:%d" % tport, "--seed", "7"])
            nodes.append(n2)
            n2.open_writer()
            for s in range(3):
                n2.write(quat_frame(*quat_for(s)))
            target.settimeout(2.0)
            data, _ = target.recvfrom(2048)
            assert parse_frames(data)[0][0] == 0x59
            end = time.time() + 1.0
            n = 0
            while time.time() < end:
                target.settimeout(max(0.01, end - time.time()))
                try:
                    target.recvfrom(2048)
                    n += 1
                except socket.timeout:
                    break
            assert 80 <= n <= 110, "%d datagrams in 1 s at 100 Hz" % n
            n2.proc.send_signal(signal.SIGINT)
            assert n2.proc.wait(timeout=3) == 0
        check("--auto-send 100 --target: about 100 datagrams/s, SIGINT exit 0", auto_send_flag)

    finally:
        for n in nodes:
            rc = n.stop()
            if failed and n.log_text():
                print("--- log of %s:%d (exit %r) ---\n%s" % (n.addr[0], n.addr[1], rc, n.log_text()))
        shutil.rmtree(workdir, ignore_errors=True)

    print("%d passed, %d failed" % (len(passed), len(failed)))
    return 0 if not failed else 1


def _assert(cond, msg):
    if not cond:
        raise AssertionError(msg)


if __name__ == "__main__":
    sys.exit(main())
