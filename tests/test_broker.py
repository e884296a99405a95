"""The broker as a real subprocess on loopback, driven over a socketpair control channel.

Rates are measured in emulated time from the broker's counters; no assertion depends on
wall-clock speed (the wall margins below only bound how long a test may wait).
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

from testbed.emu.control import SyncControl
from testbed.net.frames import BROADCAST, MAX_PAYLOAD, Frame, Kind, encode

ROOT = Path(__file__).resolve().parents[1]
WAIT_S = 30.0  # the longest any single wait may take (a loaded 2-core machine)


class BrokerProc:
    """A broker subprocess plus one loopback UDP socket per radio, playing the nodes."""

    def __init__(self, positions: dict[str, tuple[int, int]], *, time_scale: float = 10.0, seed: int = 1, **radio):
        self.params = {"range": 5.0, "bandwidth_kbps": 512.0, "delay_ms": 5.0, "loss": 0.0, "loss_edge": 0.0, "queue_kb": 256.0}
        self.params.update(radio)
        self.time_scale = time_scale
        self.names = list(positions)
        self.ids = {n: i for i, n in enumerate(self.names)}
        self.keys = {n: os.urandom(32) for n in self.names}
        self.seq = {n: 0 for n in self.names}
        self.socks: dict[str, socket.socket] = {}
        self.proc = None
        parent, child = socket.socketpair()
        env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "testbed.emu.broker", "--control-fd", str(child.fileno())],
                pass_fds=[child.fileno()],
                cwd=ROOT,
                env=env,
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
            reply = self.ctl.request(
                {
                    "op": "config",
                    "bind": ["127.0.0.1", 0],
                    "radios": {n: {"id": self.ids[n], "key": self.keys[n].hex(), "addr": None} for n in self.names},
                    **self.params,
                    "seed": seed,
                    "time_scale": time_scale,
                },
                WAIT_S,
            )
            assert reply["op"] == "ready", reply
            self.addr = tuple(reply["addr"])
            reply = self.ctl.request({"op": "register", "radios": {n: list(s.getsockname()) for n, s in self.socks.items()}}, WAIT_S)
            assert reply == {"op": "registered"}
            self.state(positions)
            self.t = 0.0
        except BaseException:
            self.close()
            raise

    # -- driving -------------------------------------------------------------------------
    def state(self, positions, up=None, step=0):
        self.ctl.send({"op": "state", "step": step, "positions": {k: list(v) for k, v in positions.items()}, "up": up or {}})

    def frame(self, src: str, dst: str | int, payload: bytes = b"x", kind=Kind.DATA, seq=None) -> bytes:
        if seq is None:
            self.seq[src] += 1
            seq = self.seq[src]
        d = dst if isinstance(dst, int) else self.ids[dst]
        return encode(Frame(kind, self.ids[src], d, seq, payload), self.keys[src])

    def send(self, src: str, dst: str | int = BROADCAST, payload: bytes = b"x", kind=Kind.DATA) -> bytes:
        data = self.frame(src, dst, payload, kind)
        self.socks[src].sendto(data, self.addr)
        return data

    def stats(self) -> dict:
        reply = self.ctl.request({"op": "stats"}, WAIT_S)
        assert reply["op"] == "stats", reply
        return reply

    def sync(self, datagrams: int) -> dict:
        """Wait until the broker has read ``datagrams`` datagrams in total."""
        deadline = time.monotonic() + WAIT_S
        while True:
            st = self.stats()
            if st["global"].get("datagrams", 0) >= datagrams:
                return st
            assert time.monotonic() < deadline, f"broker read {st['global'].get('datagrams')} of {datagrams}"
            time.sleep(0.005)

    def run(self, dt: float, wait: bool = True, pump=None) -> dict:
        """Run the emulated clock for ``dt``; wait until it froze again (calling ``pump()``)."""
        t0, self.t = self.t, self.t + dt
        self.ctl.send({"op": "run", "step": 0, "t0": t0, "t1": self.t})
        if not wait:
            return {}
        deadline = time.monotonic() + dt / self.time_scale + WAIT_S
        last = 0.0
        while True:
            if pump is not None:
                pump()
            now = time.monotonic()
            if now - last >= 0.05 or pump is None:
                last = now
                st = self.stats()
                if st["t"] >= self.t:
                    return st
            assert now < deadline, "the broker's clock did not reach t1"
            if pump is None:
                time.sleep(0.02)

    def recv(self, name: str, timeout: float = 0.3) -> list[bytes]:
        out, s = [], self.socks[name]
        while select.select([s], [], [], timeout)[0]:
            data, addr = s.recvfrom(65535)
            assert addr == self.addr  # every delivery comes from the broker's socket
            out.append(data)
            timeout = 0.05
        return out

    def close(self):
        try:
            if self.proc is not None and self.proc.poll() is None:
                try:
                    self.ctl.send({"op": "stop"})
                except Exception:
                    pass
                try:
                    self.proc.wait(5)
                except subprocess.TimeoutExpired:
                    self.proc.terminate()
                    try:
                        self.proc.wait(3)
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
def test_in_range_exchange_out_of_range_not():
    with BrokerProc({"a": (0, 0), "b": (3, 0), "c": (20, 0)}) as b:
        sent_a = [b.send("a", payload=bytes([i]) * 10, kind=Kind.HELLO) for i in range(5)]
        sent_b = [b.send("b", payload=bytes([i]) * 20) for i in range(5)]
        b.sync(10)
        st = b.run(1.0)
        assert sorted(b.recv("b")) == sorted(sent_a)  # byte for byte
        assert sorted(b.recv("a")) == sorted(sent_b)
        assert b.recv("c", 0.1) == []
        ra = st["radios"]["a"]
        assert ra["sent_frames"] == ra["tx_frames"] == ra["forwarded_frames"] == 5
        assert st["radios"]["b"]["delivered_frames"] == 5
        assert st["radios"]["c"]["delivered_frames"] == 0
        # c moves into range in the next step: now it hears a
        b.state({"a": (0, 0), "b": (3, 0), "c": (0, 4)}, step=1)
        data = b.send("a")
        b.sync(11)
        b.run(1.0)
        assert b.recv("c") == [data] and b.recv("b") == [data]


def test_unicast_only_to_addressed_neighbour():
    with BrokerProc({"a": (0, 0), "b": (1, 0), "c": (0, 1), "d": (50, 50)}) as b:
        to_b = [b.send("a", "b", payload=b"for b %d" % i) for i in range(3)]
        for _ in range(2):
            b.send("a", "d")  # addressed, but out of range
        b.send("a", 999)  # nobody has that id
        b.sync(6)
        st = b.run(1.0)
        assert b.recv("b") == to_b
        assert b.recv("c", 0.1) == [] and b.recv("d", 0.1) == []
        assert dropped(st, "a", "out_of_range") == 3
        assert st["radios"]["a"]["forwarded_frames"] == 3


def test_down_radio_neither_sends_nor_receives():
    pos = {"a": (0, 0), "b": (1, 0), "c": (2, 0)}
    with BrokerProc(pos) as b:
        b.state(pos, up={"b": False})
        b.send("a")
        b.send("b")
        b.send("b", "a")
        b.sync(3)
        st = b.run(1.0)
        assert b.recv("b", 0.1) == []
        assert len(b.recv("c")) == 1  # only a's broadcast
        assert b.recv("a", 0.1) == []
        assert dropped(st, "b", "down") == 2
        assert st["radios"]["b"]["up"] is False and st["radios"]["a"]["neighbours"] == 1


def test_frozen_clock_holds_frames():
    with BrokerProc({"a": (0, 0), "b": (1, 0)}) as b:
        sent = [b.send("a", payload=b"p%d" % i) for i in range(4)]
        st = b.sync(4)
        time.sleep(0.2)
        assert b.recv("b", 0.2) == []
        st = b.stats()
        assert st["radios"]["a"]["tx_frames"] == 0 and st["radios"]["a"]["queue_bytes"] == sum(map(len, sent))
        assert st["t"] == 0.0
        st = b.run(0.5)
        assert b.recv("b") == sent  # FIFO order kept
        assert st["radios"]["a"]["queue_bytes"] == 0


def test_queue_drops_when_burst_exceeds_queue():
    with BrokerProc({"a": (0, 0), "b": (1, 0)}, queue_kb=10) as b:
        payload = b"q" * 1000
        for _ in range(20):
            b.send("a", payload=payload)
        b.sync(20)
        size = len(b.frame("a", "b", payload, seq=0))
        accepted = 10_000 // size
        st = b.run(2.0)
        assert dropped(st, "a", "queue") == 20 - accepted
        assert st["radios"]["b"]["delivered_frames"] == accepted
        assert len(b.recv("b")) == accepted


def test_saturating_sender_goodput_matches_bandwidth():
    kbps, scale, window = 512.0, 10.0, 20.0
    with BrokerProc({"a": (0, 0), "b": (1, 0)}, bandwidth_kbps=kbps, time_scale=scale) as b:
        payload = b"g" * MAX_PAYLOAD
        sent = 0
        for _ in range(200):  # fill the queue while frozen
            b.send("a", "b", payload)
            sent += 1
        b.sync(sent)
        sock = b.socks["a"]

        def pump():
            nonlocal sent
            for _ in range(30):
                sock.sendto(b.frame("a", "b", payload), b.addr)
                sent += 1
            time.sleep(0.005)

        st = b.run(window, pump=pump)
        got = st["radios"]["b"]["delivered_bytes"]
        rate_kbps = got * 8 / 1000 / window
        assert abs(rate_kbps - kbps) / kbps <= 0.05, (rate_kbps, st["radios"]["a"])
        assert dropped(st, "a", "queue") > 0  # it really was saturated
        assert st["radios"]["a"]["queue_bytes"] > 0


def test_loss_rate_within_binomial_bounds():
    # b at 1 (no ramp: loss 0.3); c at 7.5 of range 10: 0.3 + 0.4 * (2.5 / 5) = 0.5
    n = 4000
    with BrokerProc({"a": (0, 0), "b": (1, 0), "c": (0, 7.5)}, range=10.0, loss=0.3, loss_edge=0.4, bandwidth_kbps=100_000, queue_kb=10_000, seed=7) as b:
        for i in range(n):
            b.send("a", payload=b"l")
            if i % 200 == 199:
                b.sync(i + 1)
        b.sync(n)
        st = b.run(1.0)
        for name, p in (("b", 0.7), ("c", 0.5)):
            got = st["radios"][name]["delivered_frames"]
            sigma = math.sqrt(n * p * (1 - p))
            assert abs(got - n * p) <= 4.5 * sigma, (name, got, n * p)
        assert dropped(st, "a", "loss") == 2 * n - st["radios"]["a"]["forwarded_frames"]


def test_rejections_counted_and_nothing_crashes():
    with BrokerProc({"a": (0, 0), "b": (1, 0)}) as b:
        s = b.socks["a"]
        good = b.send("a")
        s.sendto(good, b.addr)  # replay
        s.sendto(b.frame("a", "b", b"old", seq=0), b.addr)  # an older seq: replay too
        forged = encode(Frame(Kind.DATA, b.ids["b"], BROADCAST, 99, b"spoof"), b.keys["a"])
        s.sendto(forged, b.addr)  # claims to be b, signed with a's key
        s.sendto(encode(Frame(Kind.DATA, 500, BROADCAST, 1, b"?"), b.keys["a"]), b.addr)  # unknown id
        s.sendto(b"\x00" * 3, b.addr)
        s.sendto(good[:1] + b"\x07" + good[2:], b.addr)  # wrong version
        s.sendto(good + b"\0" * 1500, b.addr)  # oversized
        st = b.sync(8)
        g = st["global"]
        assert g["replay"] == 2 and g["unauthenticated"] == 1 and g["unknown_source"] == 1
        assert g["malformed"] == 3 and g["malformed_short"] == 1 and g["malformed_version"] == 1
        assert dropped(st, "a", "replay") == 2 and dropped(st, "b", "unauthenticated") == 1
        assert dropped(st, "a", "malformed") == 3  # they came from a's registered address
        b.run(0.5)
        assert b.recv("b") == [good]


def test_control_errors_answered_and_broker_exits_with_harness():
    with BrokerProc({"a": (0, 0)}) as b:
        reply = b.ctl.request({"op": "config", "radios": {}, "range": 1.0}, WAIT_S)
        assert reply["op"] == "error"
        reply = b.ctl.request({"op": "register", "radios": {"nope": ["127.0.0.1", 1]}}, WAIT_S)
        assert reply["op"] == "error" and "nope" in reply["message"]
        b.ctl.send({"op": "bogus"})
        b.ctl.sock.sendall(b"this is not json\n[1, 2]\n")
        b.ctl.send({"op": "run"})  # missing t0/t1: reported on stderr, ignored
        assert b.stats()["radios"]["a"]["sent_frames"] == 0
        b.ctl.close()  # the harness goes away: the broker must not outlive it
        assert b.proc.wait(WAIT_S) == 0


def test_fuzz_100k_datagrams_counted_dropped_and_traffic_goes_on():
    rng = random.Random(1234)
    total = 100_000
    with BrokerProc({"a": (0, 0), "b": (1, 0), "c": (2, 0)}, bandwidth_kbps=100_000, queue_kb=10_000, delay_ms=0) as b:
        fuzzer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            templates = [b.frame("a", BROADCAST, bytes(rng.randrange(256) for _ in range(rng.randrange(60))), seq=0) for _ in range(50)]
            captured = []  # legitimate frames, replayed later
            expected_legit = 0
            kinds = ["random", "truncated", "oversized", "version", "mac", "spoof", "unknown", "replay"]
            sent = 0
            batch = []
            for i in range(total):
                k = kinds[i % len(kinds)]
                t = rng.choice(templates)
                if k == "random":
                    d = rng.randbytes(rng.randrange(0, 1500))
                elif k == "truncated":
                    d = t[: rng.randrange(0, len(t))]
                elif k == "oversized":
                    d = t + rng.randbytes(rng.randrange(1, 1200))
                elif k == "version":
                    d = t[:1] + bytes([rng.choice([0, 2, 255])]) + t[2:]
                elif k == "mac":
                    j = rng.randrange(13, len(t))
                    d = t[:j] + bytes([t[j] ^ (1 + rng.randrange(255))]) + t[j + 1 :]
                elif k == "spoof":  # claims to be b or c, signed with a key that is not theirs
                    victim = rng.choice(["b", "c"])
                    d = encode(Frame(Kind.DATA, b.ids[victim], BROADCAST, 10**6 + i, b"evil"), os.urandom(32))
                elif k == "unknown":
                    d = encode(Frame(Kind.TC, rng.randrange(3, 0xFFFF), BROADCAST, i, b""), os.urandom(32))
                else:
                    d = rng.choice(captured) if captured else t
                batch.append(d)
                if i % 1000 == 0:  # interleave legitimate traffic
                    data = b.frame("a", BROADCAST, b"legit %d" % i)
                    captured.append(data)
                    batch.append(data)
                    expected_legit += 1
                if len(batch) >= 400:
                    for d in batch:
                        fuzzer.sendto(d, b.addr)
                    sent += len(batch)
                    batch = []
                    b.sync(sent)
            for d in batch:
                fuzzer.sendto(d, b.addr)
            sent += len(batch)
            st = b.sync(sent)
        finally:
            fuzzer.close()
        g = st["global"]
        rejected = g.get("malformed", 0) + g.get("unauthenticated", 0) + g.get("unknown_source", 0) + g.get("replay", 0)
        assert g["datagrams"] == sent and rejected == sent - expected_legit, g
        assert g.get("internal_errors", 0) == 0
        assert g["replay"] >= total // len(kinds) - 50  # nearly every replay had a capture to use
        assert dropped(st, "b", "unauthenticated") + dropped(st, "c", "unauthenticated") >= total // len(kinds)
        assert st["radios"]["a"]["sent_frames"] == expected_legit
        st = b.run(1.0)
        got = b.recv("b")
        assert len(got) == expected_legit and all(d.find(b"legit") >= 0 for d in got)
        # and it still carries fresh traffic afterwards
        fresh = b.send("c", "b", b"after the storm")
        b.sync(sent + 1)
        b.run(0.5)
        assert b.recv("b") == [fresh]
        assert b.proc.poll() is None


def test_delay_is_in_emulated_time_and_queued_frames_of_a_failed_radio_are_dropped():
    pos = {"a": (0, 0), "b": (1, 0)}
    with BrokerProc(pos, delay_ms=500.0) as b:
        data = b.send("a")
        b.sync(1)
        st = b.run(0.3)  # transmission done (a few ms), delivery due at about 0.5 s
        assert st["radios"]["a"]["tx_frames"] == 1 and st["radios"]["b"]["delivered_frames"] == 0
        assert b.recv("b", 0.2) == []
        st = b.run(0.3)
        assert st["radios"]["b"]["delivered_frames"] == 1 and b.recv("b") == [data]
        # frames queued while a was up, but a fails before they are transmitted
        for _ in range(3):
            b.send("a")
        b.sync(4)
        b.state(pos, up={"a": False}, step=1)
        st = b.run(1.0)
        assert dropped(st, "a", "down") == 3 and st["radios"]["b"]["delivered_frames"] == 1


def test_hundred_radios_broadcast_reaches_exactly_the_neighbours():
    from testbed.model.links import LinkParams, link_graph

    pos = {f"r{i:02d}": (3 * (i % 10), 3 * (i // 10)) for i in range(100)}
    up = {name: (i % 17 != 5) for i, name in enumerate(pos)}
    with BrokerProc(pos, range=4.5, bandwidth_kbps=10_000, queue_kb=1000) as b:
        b.state(pos, up=up)
        for name in pos:
            b.send(name, kind=Kind.HELLO, payload=name.encode())
        b.sync(100)
        st = b.run(1.0)
        g = link_graph(pos, up, LinkParams(4.5))
        for name in pos:
            r = st["radios"][name]
            assert r["delivered_frames"] == g.degree(name), name
            assert r["neighbours"] == g.degree(name)
            if not up[name]:
                assert r["dropped"]["down"] == 1 and r["forwarded_frames"] == 0
        got = {name: sorted(d[13:-16].decode() for d in b.recv(name, 0.3)) for name in ("r00", "r55")}
        assert got["r55"] == sorted(g.adj["r55"]) and got["r00"] == sorted(g.adj["r00"])


def test_in_process_air_is_deterministic_per_seed(tmp_path):
    """The broker object without a subprocess: same seed, same losses; the event log."""
    import asyncio

    from testbed.emu.broker import Broker
    from testbed.emu.eventlog import read

    async def one(seed: int, log) -> dict:
        broker = Broker()
        keys = {"a": os.urandom(32), "b": os.urandom(32), "c": os.urandom(32)}
        sinks = {n: socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for n in keys}
        try:
            for s in sinks.values():
                s.bind(("127.0.0.1", 0))
            radios = {n: {"id": i, "key": k.hex(), "addr": list(sinks[n].getsockname())} for i, (n, k) in enumerate(keys.items())}
            reply = broker.handle({"op": "config", "radios": radios, "radio": {"range": 10.0, "loss": 0.5, "bandwidth_kbps": 10_000},
                                   "seed": seed, "time_scale": 100.0, "log": str(log)})  # fmt: skip
            assert reply["op"] == "ready"
            broker.handle({"op": "state", "step": 0, "positions": {"a": [0, 0], "b": [1, 0], "c": [0, 1]}, "up": {}})
            for seq in range(1, 201):
                broker.air.datagram(encode(Frame(Kind.HELLO, 0, BROADCAST, seq, b"h"), keys["a"]), ("127.0.0.1", 9))
            broker.handle({"op": "run", "step": 0, "t0": 0.0, "t1": 1.0})
            while broker.clock.running:
                await asyncio.sleep(0.005)
            st = broker.handle({"op": "stats"})
            return {n: (r["delivered_frames"], r["dropped"]["loss"]) for n, r in st["radios"].items()}
        finally:
            broker.close()
            for s in sinks.values():
                s.close()

    first = asyncio.run(one(5, tmp_path / "b1.jsonl"))
    again = asyncio.run(one(5, tmp_path / "b2.jsonl"))
    other = asyncio.run(one(6, tmp_path / "b3.jsonl"))
    assert first == again and first != other
    assert first["b"][0] + first["c"][0] + first["a"][1] == 400
    events = [e["event"] for e in read(tmp_path / "b1.jsonl")]
    assert events == ["start", "stop"]
