"""The air as a pure model: links, queues, rates, loss and delay in emulated time, no sockets.

Frames are put on the air with the emulated instant they were sent and the air is run to a
horizon; every delivery is (receiver, time, frame). Figures are exact (emulated time), so
the assertions are equalities, or binomial bounds for loss.
"""

from __future__ import annotations

import math
import os
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.emu.air import Air, AirParams
from testbed.model.links import LinkParams, link_graph
from testbed.net.frames import BROADCAST, MIN_FRAME, Frame, Kind, encode


class World:
    """An Air with registered radios and a record of its deliveries."""

    def __init__(self, positions: dict[str, tuple[float, float]], seed: int = 1, **radio) -> None:
        params = {"range": 5.0, **radio}
        self.names = list(positions)
        self.ids = {n: i for i, n in enumerate(self.names)}
        self.keys = {n: os.urandom(32) for n in self.names}
        self.addr = {n: ("127.0.0.1", 5000 + i) for i, n in enumerate(self.names)}
        radios = {n: {"id": self.ids[n], "key": self.keys[n].hex(), "addr": self.addr[n]} for n in self.names}
        self.got: list[tuple[str, float, bytes]] = []
        self.air = Air(radios, AirParams(**params), seed, lambda r, t, data: self.got.append((r.name, t, data)))
        self.seq = {n: 0 for n in self.names}
        self.state(positions)

    def state(self, positions, up=None, step=0) -> None:
        self.air.set_state(step, positions, up or {})

    def frame(self, src: str, dst: str | int = BROADCAST, payload: bytes = b"x", kind=Kind.DATA, t: float = 0.0,
              seq: int | None = None) -> bytes:
        if seq is None:
            self.seq[src] += 1
            seq = self.seq[src]
        d = dst if isinstance(dst, int) else self.ids[dst]
        return encode(Frame(kind, self.ids[src], d, seq, payload, t), self.keys[src])

    def send(self, src: str, dst: str | int = BROADCAST, payload: bytes = b"x", kind=Kind.DATA, t: float = 0.0) -> bytes:
        data = self.frame(src, dst, payload, kind, t)
        a = self.air.accept(data, self.addr[src])
        assert a is not None
        self.air.transmit(a, t)
        return data

    def run(self, horizon: float) -> dict:
        self.air.run_until(horizon)
        return self.air.stats(horizon)

    def to(self, name: str) -> list[bytes]:
        return [d for n, _, d in self.got if n == name]


def dropped(st, name, cause):
    return st["radios"][name]["dropped"][cause]


def test_in_range_exchange_out_of_range_not():
    w = World({"a": (0, 0), "b": (3, 0), "c": (20, 0)})
    sent_a = [w.send("a", payload=bytes([i]) * 10, kind=Kind.HELLO) for i in range(5)]
    sent_b = [w.send("b", payload=bytes([i]) * 20) for i in range(5)]
    st = w.run(1.0)
    assert w.to("b") == sent_a and w.to("a") == sent_b and w.to("c") == []  # byte for byte, in order
    ra = st["radios"]["a"]
    assert ra["sent_frames"] == ra["tx_frames"] == ra["forwarded_frames"] == 5
    assert st["radios"]["b"]["delivered_frames"] == 5 and st["radios"]["c"]["delivered_frames"] == 0
    w.state({"a": (0, 0), "b": (3, 0), "c": (0, 4)}, step=1)  # c moves into range in the next step
    w.got.clear()
    data = w.send("a", t=1.0)  # (each step is a phase: what is sent in it ends in it)
    w.run(2.0)
    assert w.to("c") == [data] and w.to("b") == [data]


def test_unicast_only_to_addressed_neighbour():
    w = World({"a": (0, 0), "b": (1, 0), "c": (0, 1), "d": (50, 50)})
    to_b = [w.send("a", "b", payload=b"for b %d" % i) for i in range(3)]
    w.send("a", "d")  # addressed, but out of range
    w.send("a", "d")
    w.send("a", 999)  # nobody has that id
    st = w.run(1.0)
    assert w.to("b") == to_b and w.to("c") == [] and w.to("d") == []
    assert dropped(st, "a", "out_of_range") == 3 and st["radios"]["a"]["forwarded_frames"] == 3


def test_down_radio_neither_sends_nor_receives():
    pos = {"a": (0, 0), "b": (1, 0), "c": (2, 0)}
    w = World(pos)
    w.state(pos, up={"b": False})
    w.send("a")
    w.send("b")
    w.send("b", "a")
    st = w.run(1.0)
    assert w.to("b") == [] and len(w.to("c")) == 1 and w.to("a") == []  # only a's broadcast, to c
    assert dropped(st, "b", "down") == 2
    assert st["radios"]["b"]["up"] is False and st["radios"]["a"]["neighbours"] == 1


def test_frames_wait_in_the_queue_until_their_time():
    w = World({"a": (0, 0), "b": (1, 0)})
    sent = [w.send("a", payload=b"p%d" % i) for i in range(4)]
    st = w.run(0.0)
    assert w.got == [] and st["radios"]["a"]["queue_bytes"] == sum(map(len, sent))
    st = w.run(0.5)
    assert w.to("b") == sent and st["radios"]["a"]["queue_bytes"] == 0  # FIFO order kept


def test_queue_drops_when_burst_exceeds_queue():
    w = World({"a": (0, 0), "b": (1, 0)}, queue_kb=10)
    payload = b"q" * 1000
    for _ in range(20):
        w.send("a", payload=payload)
    size = len(w.frame("a", "b", payload, seq=0))
    accepted = 10_000 // size
    st = w.run(2.0)
    assert dropped(st, "a", "queue") == 20 - accepted
    assert st["radios"]["b"]["delivered_frames"] == accepted == len(w.to("b"))


def test_a_saturated_sender_delivers_exactly_at_the_bandwidth():
    kbps, window = 512.0, 20.0
    w = World({"a": (0, 0), "b": (1, 0)}, bandwidth_kbps=kbps, delay_ms=5.0)
    payload = b"g" * 1200
    t = 0.0
    while t < window:  # a sender far faster than its radio: 4 frames every 10 ms
        for _ in range(4):
            w.send("a", "b", payload, t=t)
        w.run(t)
        t += 0.01
    st = w.run(window)
    size = len(w.frame("a", "b", payload, seq=0))
    per_frame = 8 * size / (1000 * kbps)
    arrivals = [t for n, t, _ in w.got if n == "b"]
    assert arrivals[0] == pytest.approx(per_frame + 0.005)  # the first: one transmission, then the delay
    gaps = [b - a for a, b in zip(arrivals, arrivals[1:])]
    assert max(gaps) == pytest.approx(per_frame) and min(gaps) == pytest.approx(per_frame)  # back to back
    assert len(arrivals) == math.floor((window - 0.005) / per_frame)
    assert dropped(st, "a", "queue") > 0 and st["radios"]["a"]["queue_bytes"] > 0  # it really was saturated


def test_loss_rate_within_binomial_bounds():
    # b at 1 (no ramp: loss 0.3); c at 7.5 of range 10: 0.3 + 0.4 * (2.5 / 5) = 0.5
    n = 4000
    w = World({"a": (0, 0), "b": (1, 0), "c": (0, 7.5)}, range=10.0, loss=0.3, loss_edge=0.4, bandwidth_kbps=100_000,
              queue_kb=10_000, seed=7)
    for _ in range(n):
        w.send("a", payload=b"l")
    st = w.run(1.0)
    for name, p in (("b", 0.7), ("c", 0.5)):
        got = st["radios"][name]["delivered_frames"]
        sigma = math.sqrt(n * p * (1 - p))
        assert abs(got - n * p) <= 4.5 * sigma, (name, got, n * p)
    assert dropped(st, "a", "loss") == 2 * n - st["radios"]["a"]["forwarded_frames"]


def test_loss_depends_on_the_seed_and_the_frame_not_on_processing_order():
    """Whether a copy is lost is a function of (seed, sender, seq, receiver): two airs that
    take the same frames in different orders lose the same copies."""
    def losses(seed: int, order: list[int]) -> set[tuple[int, int]]:
        return {(src, seq) for src in (0, 1) for seq in order if w[seed].air.lost(src, seq, 2, 0.5)}

    w = {s: World({"a": (0, 0), "b": (1, 0), "c": (0, 1)}, seed=s) for s in (5, 6)}
    order = list(range(1, 300))
    shuffled = order[:]
    random.Random(1).shuffle(shuffled)
    assert losses(5, order) == losses(5, shuffled)
    assert losses(5, order) != losses(6, order)
    assert 0.4 < len(losses(5, order)) / 598 < 0.6


def test_delay_is_in_emulated_time_and_queued_frames_of_a_failed_radio_are_dropped():
    pos = {"a": (0, 0), "b": (1, 0)}
    w = World(pos, delay_ms=500.0)
    data = w.send("a")
    st = w.run(0.3)  # transmission done (a few ms), delivery due at about 0.5 s
    assert st["radios"]["a"]["tx_frames"] == 1 and w.got == []
    st = w.run(0.6)
    assert w.to("b") == [data] and w.got[0][1] == pytest.approx(8 * len(data) / 512_000 + 0.5)
    w.air.phase_end = 0.6  # the step ends: they end in the next, where a has failed
    for _ in range(3):  # queued while a was up; a fails before they are transmitted
        w.send("a", t=0.6)
    w.state(pos, up={"a": False}, step=1)
    st = w.run(2.0)
    assert dropped(st, "a", "down") == 3 and st["radios"]["b"]["delivered_frames"] == 1


def test_hundred_radios_broadcast_reaches_exactly_the_neighbours():
    pos = {f"r{i:02d}": (3 * (i % 10), 3 * (i // 10)) for i in range(100)}
    up = {name: (i % 17 != 5) for i, name in enumerate(pos)}
    w = World(pos, range=4.5, bandwidth_kbps=10_000, queue_kb=1000)
    w.state(pos, up=up)
    for name in pos:
        w.send(name, kind=Kind.HELLO, payload=name.encode())
    st = w.run(1.0)
    g = link_graph(pos, up, LinkParams(4.5))
    for name in pos:
        r = st["radios"][name]
        assert r["delivered_frames"] == g.degree(name) == r["neighbours"], name
        if not up[name]:
            assert r["dropped"]["down"] == 1 and r["forwarded_frames"] == 0
        heard = sorted(d[21:-16].decode() for d in w.to(name))
        assert heard == sorted(g.adj[name]), name


def test_rejections_are_counted_by_cause():
    w = World({"a": (0, 0), "b": (1, 0)})
    air, addr = w.air, w.addr["a"]
    good = w.frame("a")
    assert air.accept(good, addr) is not None
    assert air.accept(good, addr) is None  # the same frame again: a duplicate
    assert air.accept(w.frame("a", seq=0), addr) is None  # an older sequence number too
    assert air.accept(good, ("10.9.9.9", 1)) is None  # authentic, but from elsewhere: spoofed
    forged = encode(Frame(Kind.DATA, w.ids["b"], BROADCAST, 99, b"spoof"), w.keys["a"])
    assert air.accept(forged, addr) is None  # claims to be b, signed with a's key
    assert air.accept(encode(Frame(Kind.DATA, 500, BROADCAST, 1, b"?"), w.keys["a"]), addr) is None
    assert air.accept(b"\x00" * 3, addr) is None
    assert air.accept(good[:1] + b"\x07" + good[2:], addr) is None  # wrong version
    assert air.accept(good + b"\0" * 1500, addr) is None  # oversized
    g = air.glob
    assert (g["duplicate"], g["spoofed"], g["unauthenticated"], g["unknown_source"]) == (2, 1, 1, 1)
    assert g["malformed"] == 3 and g["malformed_short"] == 1 and g["malformed_version"] == 1
    st = air.stats(0.0)
    assert dropped(st, "a", "duplicate") == 2 and dropped(st, "a", "spoofed") == 1
    assert dropped(st, "b", "unauthenticated") == 1 and dropped(st, "a", "malformed") == 3


@settings(max_examples=60, deadline=None)
@given(
    sends=st.lists(st.tuples(st.sampled_from("abc"), st.floats(0, 2, allow_nan=False), st.integers(1, 1300)),
                   min_size=1, max_size=40),
    delay_ms=st.sampled_from([0.0, 1.0, 5.0]),
)
def test_no_copy_arrives_before_its_transmission_and_the_delay(sends, delay_ms):
    """A frame sent at s of B bytes arrives no earlier than s + 8B/rate + delay, and frames of
    one sender arrive in the order they were sent."""
    w = World({"a": (0, 0), "b": (1, 0), "c": (0, 1)}, delay_ms=delay_ms, bandwidth_kbps=256, queue_kb=10_000)
    sent: dict[bytes, float] = {}
    for src, t, size in sorted(sends, key=lambda x: x[1]):
        data = w.send(src, payload=b"p" * size, t=t)
        sent[data] = t
    w.run(100.0)
    per_byte = 8 / 256_000
    for _, t, data in w.got:
        assert t >= sent[data] + len(data) * per_byte + delay_ms / 1000 - 1e-9
    for rcv in "abc":
        for src in "abc":
            mine = [sent[d] for n, _, d in w.got if n == rcv and d in sent and d[3:5] == w.ids[src].to_bytes(2, "big")]
            assert mine == sorted(mine)
    assert all(len(d) >= MIN_FRAME for _, _, d in w.got)


def test_a_transmission_that_ends_after_its_phase_meets_the_next_steps_links():
    w = World({"a": (0, 0), "b": (1, 0), "c": (20, 0)}, bandwidth_kbps=8)  # 1 ms per byte
    w.air.phase_end = 1.0
    early = w.send("a", payload=b"e" * 100, t=0.0)  # ends at about 0.14: within the phase
    late = w.send("a", payload=b"l" * 100, t=0.9)  # ends at about 1.04: after it
    w.state({"a": (0, 0), "b": (20, 0), "c": (1, 0)}, step=1)  # b and c swap places
    w.air.phase_end = 2.0
    w.run(2.0)
    assert w.to("b") == [early] and w.to("c") == [late]
