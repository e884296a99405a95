"""The broker as a real subprocess on loopback, driven over a socketpair control channel.

The test plays the nodes: one UDP socket per radio, answering the broker's lockstep grants
(:class:`FakeNodes`). What the air does to frames is tested in process (test_air.py) and the
protocol's invariants in test_lockstep.py; here: the process, its sockets, its control
messages, and what a flood of garbage does to it. No assertion depends on wall-clock speed
(the waits below only bound how long a test may take).
"""

from __future__ import annotations

import math
import os
import random
import select
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from testbed.emu import lockstep, protocol
from testbed.emu.control import SyncControl
from testbed.net import frames
from testbed.net.frames import BROADCAST, Frame, Kind, encode

ROOT = Path(__file__).resolve().parents[1]
WAIT_S = 30.0  # the longest any single wait may take (a loaded 2-core machine)


class BrokerProc:
    """A broker subprocess plus one loopback UDP socket per radio, playing the nodes."""

    def __init__(self, positions: dict[str, tuple[int, int]], *, mode: str = "lockstep", seed: int = 1, **radio):
        self.params = {"range": 5.0, "bandwidth_kbps": 512.0, "delay_ms": 5.0, "loss": 0.0, "loss_edge": 0.0,
                       "queue_kb": 256.0, **radio}
        self.names = list(positions)
        self.ids = {n: i for i, n in enumerate(self.names)}
        self.keys = {n: os.urandom(32) for n in self.names}
        self.seq = {n: 0 for n in self.names}
        self.socks: dict[str, socket.socket] = {}
        self.pending: dict[str, list[bytes]] = {n: [] for n in self.names}  # to send in the next window
        self.received: dict[str, list[tuple[float, bytes]]] = {n: [] for n in self.names}
        self.t = 0.0
        self.proc = None
        parent, child = socket.socketpair()
        env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "testbed.emu.broker", "--control-fd", str(child.fileno())],
                pass_fds=[child.fileno()], cwd=ROOT, env=env,
            )
        finally:
            child.close()
        self.ctl = SyncControl(parent, "broker")
        try:
            for n in self.names:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
                s.bind(("127.0.0.1", 0))
                self.socks[n] = s
            radios = {n: protocol.RadioEntry(self.ids[n], self.keys[n].hex()) for n in self.names}
            reply = self.ctl.request(protocol.BrokerConfig(radios=radios, seed=seed, mode=mode, **self.params), WAIT_S)
            assert isinstance(reply, protocol.Ready), reply
            self.addr = tuple(reply.addr)
            addrs = {n: s.getsockname()[:2] for n, s in self.socks.items()}
            assert isinstance(self.ctl.request(protocol.Register(addrs), WAIT_S), protocol.Registered)
            self.state(positions)
        except BaseException:
            self.close()
            raise

    # -- driving -------------------------------------------------------------------------
    def state(self, positions, up=None, step=0):
        assert self.ctl.request(protocol.AirState(step, positions, up or {}, ack=True), WAIT_S) == protocol.Stated(step)

    def frame(self, src: str, dst: str | int = BROADCAST, payload: bytes = b"x", kind=Kind.DATA, seq=None, t=None) -> bytes:
        if seq is None:
            self.seq[src] += 1
            seq = self.seq[src]
        d = dst if isinstance(dst, int) else self.ids[dst]
        return encode(Frame(kind, self.ids[src], d, seq, payload, self.t if t is None else t), self.keys[src])

    def send(self, src: str, dst: str | int = BROADCAST, payload: bytes = b"x", kind=Kind.DATA) -> bytes:
        """A frame ``src`` sends at the start of the next phase (its first window)."""
        data = self.frame(src, dst, payload, kind)
        self.pending[src].append(data)
        return data

    def stats(self) -> dict:
        reply = self.ctl.request(protocol.GetStats(), WAIT_S)
        assert isinstance(reply, protocol.Stats), reply
        return reply.stats

    def run(self, dt: float, nodes: list[str] | None = None) -> dict:
        """One lockstep phase of ``dt``: answer every grant until the broker says it ran."""
        t0, self.t = self.t, self.t + dt
        nodes = self.names if nodes is None else nodes
        self.ctl.send(protocol.Run(0, t0, self.t, nodes))
        deadline = time.monotonic() + WAIT_S
        socks = {self.socks[n]: n for n in nodes}
        while True:
            assert time.monotonic() < deadline, "the phase did not end"
            ready = select.select([*socks, self.ctl.sock], [], [], 1.0)[0]
            for s in ready:
                if s is self.ctl.sock:
                    reply = self.ctl.recv(WAIT_S)
                    assert isinstance(reply, protocol.Ran) and reply.t == self.t, reply
                    return self.stats()
                data, addr = s.recvfrom(65536)
                assert addr == self.addr  # every datagram comes from the broker's socket
                self._node(socks[s], data)

    def _node(self, name: str, data: bytes) -> None:
        for rec in lockstep.decode_broker(data):
            if isinstance(rec, lockstep.Deliver):
                self.received[name].append((rec.t, rec.frame))
            else:  # granted: send what is pending, then DONE (no timers: next is infinite)
                out, self.pending[name] = self.pending[name], []
                done = encode(Frame(Kind.SYNC, self.ids[name], BROADCAST, rec.window,
                                    lockstep.encode_done(rec.window, len(out), math.inf)), self.keys[name])
                for d in lockstep.bundle([*out, done]):
                    self.socks[name].sendto(d, self.addr)

    def got(self, name: str) -> list[bytes]:
        out = [f for _, f in self.received[name]]
        self.received[name] = []
        return out

    def close(self):
        try:
            if self.proc is not None and self.proc.poll() is None:
                try:
                    self.ctl.send(protocol.Stop())
                except Exception:
                    pass
                try:
                    self.proc.wait(5)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(3)
        finally:
            self.ctl.close()
            for s in self.socks.values():
                s.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def dropped(st, name, cause):
    return st["radios"][name]["dropped"][cause]


# ---------------------------------------------------------------------------------------
def test_in_range_exchange_out_of_range_not_with_stamped_deliveries():
    with BrokerProc({"a": (0, 0), "b": (3, 0), "c": (20, 0)}) as b:
        sent_a = [b.send("a", payload=bytes([i]) * 10, kind=Kind.HELLO) for i in range(5)]
        sent_b = [b.send("b", payload=bytes([i]) * 20) for i in range(5)]
        times = list(b.received["b"])
        st = b.run(1.0)
        times = [t for t, _ in b.received["b"]]
        assert b.got("b") == sent_a and b.got("a") == sent_b and b.got("c") == []  # byte for byte, in order
        # the fifth HELLO ends after five transmissions and arrives 5 ms later, in emulated time
        per_frame = [8 * len(d) / 512_000 for d in sent_a]
        assert times[-1] == pytest.approx(sum(per_frame) + 0.005)
        ra = st["radios"]["a"]
        assert ra["sent_frames"] == ra["tx_frames"] == ra["forwarded_frames"] == 5
        assert st["radios"]["c"]["delivered_frames"] == 0 and st["lockstep"]["resends"] == 0
        b.state({"a": (0, 0), "b": (3, 0), "c": (0, 4)}, step=1)  # c moves into range in the next step
        data = b.send("a")
        b.run(1.0)
        assert b.got("c") == [data] and b.got("b") == [data]


def test_rejections_through_the_socket_are_counted_and_nothing_crashes():
    with BrokerProc({"a": (0, 0), "b": (1, 0)}) as b:
        s = b.socks["a"]
        good = b.send("a")
        b.run(0.5)
        assert b.got("b") == [good]
        s.sendto(good, b.addr)  # the same frame again: a duplicate, and outside any window
        forged = encode(Frame(Kind.DATA, b.ids["b"], BROADCAST, 99, b"spoof"), b.keys["a"])
        s.sendto(forged, b.addr)  # claims to be b, signed with a's key
        b.socks["b"].sendto(b.frame("a"), b.addr)  # a's frame, sent from b's address
        s.sendto(encode(Frame(Kind.DATA, 500, BROADCAST, 1, b"?"), b.keys["a"]), b.addr)  # unknown id
        s.sendto(b"\x00" * 3, b.addr)
        s.sendto(good[:1] + b"\x07" + good[2:], b.addr)  # wrong version
        s.sendto(b.frame("a", t=0.7), b.addr)  # fresh and authentic, but no window is open
        deadline = time.monotonic() + WAIT_S
        while (g := b.stats()["global"])["datagrams"] < 9:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert (g["duplicate"], g["unauthenticated"], g["spoofed"], g["unknown_source"]) == (1, 1, 1, 1)
        assert g["malformed"] == 2 and g["out_of_window"] == 1
        b.run(0.5)
        assert b.got("b") == []  # none of them went on the air


def test_a_frame_stamped_outside_its_window_is_refused():
    with BrokerProc({"a": (0, 0), "b": (1, 0)}) as b:
        b.pending["a"].append(b.frame("a", t=3.0))  # a claims a time beyond the window it was granted
        st = b.run(0.5)
        assert b.got("b") == [] and dropped(st, "a", "out_of_window") == 1


def test_control_errors_are_answered_and_the_broker_exits_with_its_harness():
    with BrokerProc({"a": (0, 0)}) as b:
        reply = b.ctl.request(protocol.BrokerConfig(radios={}, range=1.0), WAIT_S)
        assert isinstance(reply, protocol.Error) and "already configured" in reply.message
        reply = b.ctl.request(protocol.Register({"nope": ("127.0.0.1", 1)}), WAIT_S)
        assert isinstance(reply, protocol.Error) and "nope" in reply.message
        b.ctl.sock.sendall(b'this is not json\n{"op": "bogus"}\n')
        for _ in range(2):
            reply = b.ctl.recv(WAIT_S)
            assert isinstance(reply, protocol.Error) and "unreadable" in reply.message
        reply = b.ctl.request(protocol.Run(0, 0.0, 1.0, ["ghost"]), WAIT_S)
        assert isinstance(reply, protocol.Error) and "ghost" in reply.message
        assert b.stats()["radios"]["a"]["sent_frames"] == 0
        b.ctl.close()  # the harness goes away: the broker must not outlive it
        assert b.proc.wait(WAIT_S) == 0


def test_fuzz_100k_datagrams_counted_dropped_and_traffic_goes_on():
    rng = random.Random(1234)
    total = 100_000
    with BrokerProc({"a": (0, 0), "b": (1, 0), "c": (2, 0)}, bandwidth_kbps=100_000, queue_kb=10_000, delay_ms=0) as b:
        legit = [b.send("a", payload=b"legit %d" % i) for i in range(20)]
        b.run(0.5)
        assert b.got("b") == legit
        fuzzer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        kinds = ["random", "truncated", "oversized", "version", "mac", "spoof", "unknown", "replay", "bundle"]
        try:
            sent = 0
            for i in range(total):
                k = kinds[i % len(kinds)]
                t = rng.choice(legit)
                if k == "random":
                    d = rng.randbytes(rng.randrange(0, 1500))
                elif k == "truncated":
                    d = t[: rng.randrange(0, len(t))]
                elif k == "oversized":
                    d = t + rng.randbytes(rng.randrange(1, 1200))
                elif k == "version":
                    d = t[:1] + bytes([rng.choice([0, 1, 255])]) + t[2:]
                elif k == "mac":
                    j = rng.randrange(21, len(t))
                    d = t[:j] + bytes([t[j] ^ (1 + rng.randrange(255))]) + t[j + 1:]
                elif k == "spoof":  # claims to be b or c, signed with a key that is not theirs
                    d = encode(Frame(Kind.DATA, b.ids[rng.choice(["b", "c"])], BROADCAST, 10**6 + i, b"evil"), os.urandom(32))
                elif k == "unknown":
                    d = encode(Frame(Kind.TC, rng.randrange(3, 0xFFFF), BROADCAST, i, b""), os.urandom(32))
                elif k == "replay":  # a's own frames again, from another address
                    d = t
                else:  # a bundle of frames, one of them broken
                    d = t + t[:-1] + rng.randbytes(3)
                fuzzer.sendto(d, b.addr)
                sent += 1
                if i % 2000 == 1999:  # let the broker keep up (its socket would drop, unseen)
                    deadline = time.monotonic() + WAIT_S
                    while b.stats()["global"]["datagrams"] < 2 * 20 + sent:
                        assert time.monotonic() < deadline
                        time.sleep(0.01)
        finally:
            fuzzer.close()
        deadline = time.monotonic() + WAIT_S
        while (st := b.stats())["global"].get("internal_errors", 0) == 0 and st["global"]["datagrams"] < 2 * 20 + sent:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        g = st["global"]
        assert g.get("internal_errors", 0) == 0 and b.proc.poll() is None
        assert g["kernel_dropped"] == 0 and g["frames"] > g["datagrams"]  # bundles were split
        assert g["spoofed"] >= total // len(kinds) - 10  # authentic frames from the wrong address
        assert dropped(st, "b", "unauthenticated") + dropped(st, "c", "unauthenticated") >= total // len(kinds)
        assert st["radios"]["a"]["sent_frames"] == 20  # nothing of the storm went on the air
        fresh = b.send("c", "b", b"after the storm")
        b.run(0.5)
        assert b.got("b") == [fresh]


def test_a_dead_node_is_left_out_and_the_phase_ends():
    with BrokerProc({"a": (0, 0), "b": (1, 0)}) as b:
        data = b.send("a")
        st = b.run(0.5, nodes=["a"])  # b's process is gone: the broker does not wait for it
        assert b.got("b") == [] and st["radios"]["b"]["delivered_frames"] == 1  # sent to its socket, unread
        assert b.received["a"] == [] and data


def test_realtime_mode_forwards_at_once():
    with BrokerProc({"a": (0, 0), "b": (1, 0)}, mode="realtime") as b:
        b.ctl.send(protocol.Run(0, 0.0, 100.0))
        data = b.frame("a")
        b.socks["a"].sendto(data, b.addr)
        ready = select.select([b.socks["b"]], [], [], WAIT_S)[0]
        assert ready, "no delivery in realtime"
        (rec,) = lockstep.decode_broker(b.socks["b"].recv(65536))
        assert isinstance(rec, lockstep.Deliver) and rec.frame == data and 0 < rec.t < 100.0
        assert "lockstep" not in b.stats()


def test_bundles_split_into_their_frames():
    a, b2 = (encode(Frame(Kind.HELLO, 1, BROADCAST, i, b"x" * i, 0.5), b"k" * 32) for i in (1, 2))
    assert frames.split(a + b2) == [a, b2]
    with pytest.raises(frames.FrameError):
        frames.split(a + b2[:-1])


def test_an_error_inside_the_air_reaches_the_harness_at_once_in_one_line():
    # asyncio's default handler only prints an exception that escapes a callback (the
    # socket's reader, the coordinator) and goes on: a lockstep run then stalled until
    # lockstep.STALL_S (300 s) and ended with "did not answer window". Now the harness hears
    # of it at once, the traceback goes to stderr, and it is reported only once.
    import asyncio
    import threading

    from testbed.emu import broker
    from testbed.emu.control import AsyncControl

    ours, theirs = socket.socketpair()

    def fail() -> None:
        raise ZeroDivisionError("the air divided by zero")

    async def air() -> None:
        control = await AsyncControl.from_fd(theirs.detach())
        loop = asyncio.get_running_loop()
        loop.call_soon(fail)
        loop.call_soon(fail)
        await broker.serve(control)

    thread = threading.Thread(target=asyncio.run, args=(air(),), daemon=True)
    thread.start()
    harness = SyncControl(ours, "broker")
    try:
        reply = harness.recv(WAIT_S)
        assert isinstance(reply, protocol.Error)
        assert reply.message == "internal error in the air: ZeroDivisionError: the air divided by zero"
        reply = harness.request(protocol.GetStats(), WAIT_S)  # no second report before the answer
        assert isinstance(reply, protocol.Error) and "not configured" in reply.message
    finally:
        harness.close()  # the harness goes away: serve returns
        thread.join(WAIT_S)
    assert not thread.is_alive()
