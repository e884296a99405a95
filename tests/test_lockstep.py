"""The lockstep protocol, in process: a broker's air and coordinator and a few nodes (each a
timeline behind a Follower), wired by a datagram queue that a test may reorder, delay or
drop. The nodes play ping-pong: each broadcasts a ping now and then and answers every ping
it hears with a unicast pong a moment later. What every node saw, and when, is its trace.

Checked: a frame sent at s is never delivered before s + L (the lookahead); a granted node
never has an event pending before its window; windows never go back in time; a node that
has not answered holds the next window; and the traces are the same whatever the order in
which datagrams arrive, and when some are lost and sent again.
"""

from __future__ import annotations

import os
import random
import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.emu import lockstep
from testbed.emu.air import Air, AirParams
from testbed.emu.timeline import Timeline
from testbed.net import frames

PARAMS = AirParams(range=5.0, bandwidth_kbps=256.0, delay_ms=5.0)
WINDOW = lockstep.lookahead(PARAMS.delay_s, frames.MIN_FRAME, PARAMS.bandwidth_kbps)


class PingNode:
    """A node that pings every ``period`` and answers pings; its trace is what it saw."""

    def __init__(self, net: "Net", name: str, rid: int, period: float) -> None:
        self.net, self.name, self.id, self.period = net, name, rid, period
        self.key = os.urandom(32)
        self.addr = ("127.0.0.1", 6000 + rid)
        self.timeline = Timeline()
        self.follower = lockstep.Follower(self._run, self._done, lambda dgs: net.to_broker(self, dgs))
        self.seq = 0
        self.trace: list[tuple] = []
        self.timeline.every(period, self._ping, first=period * rid / 7)

    def _frame(self, kind: frames.Kind, dst: int, payload: bytes) -> bytes:
        self.seq += 1
        return frames.encode(frames.Frame(kind, self.id, dst, self.seq, payload, self.timeline.now), self.key)

    def _ping(self) -> None:
        self.follower.sent(self._frame(frames.Kind.HELLO, frames.BROADCAST, b"ping"))

    def _receive(self, data: bytes) -> None:
        f = frames.decode(data, None)
        now = self.timeline.now
        assert now >= f.t + WINDOW - 1e-12, (now, f.t)  # the invariant, seen by the receiver
        self.trace.append((round(now, 9), f.src, f.seq, f.payload))
        if f.payload == b"ping":  # answer a moment later (a local timer inside the window)
            self.timeline.call_later(0.001, lambda src=f.src: self.follower.sent(self._frame(frames.Kind.DATA, src, b"pong")))

    def _run(self, horizon: float, deliveries: list[lockstep.Deliver]) -> float:
        start = self.net.coord.start
        assert self.timeline.next_time() >= start - 1e-12, "granted with an event pending before its window"
        for d in deliveries:
            assert start <= d.t < horizon
            self.timeline.call_at(d.t, self._receive, d.frame)
        self.timeline.run_until(horizon)
        assert self.timeline.next_time() >= horizon
        return self.timeline.next_time()

    def _done(self, window: int, sent: int, nxt: float) -> bytes:
        payload = lockstep.encode_done(window, sent, nxt)
        return frames.encode(frames.Frame(frames.Kind.SYNC, self.id, frames.BROADCAST, window, payload), self.key)


class Net:
    """The broker side and the nodes, with a queue of datagrams in flight."""

    def __init__(self, n: int, seed: int = 3, shuffle: random.Random | None = None, drop: float = 0.0) -> None:
        positions = {f"n{i}": (3 * i, 0) for i in range(n)}  # a chain: each hears its neighbours
        self.nodes = {name: PingNode(self, name, i, 0.05 + 0.01 * i) for i, name in enumerate(positions)}
        radios = {name: {"id": nd.id, "key": nd.key.hex(), "addr": nd.addr} for name, nd in self.nodes.items()}
        self.air = Air(radios, PARAMS, seed)
        self.air.set_state(0, positions, {})
        self.by_addr = {nd.addr: nd for nd in self.nodes.values()}
        self.coord = lockstep.Coordinator(self.air, self.to_node, WINDOW)
        self.flight: list[tuple[str, object, bytes]] = []
        self.shuffle, self.drop = shuffle, drop
        self.rng = random.Random(99)
        self.windows: list[tuple[float, float]] = []
        self.ended = False

    def to_node(self, data: bytes, addr: tuple[str, int]) -> None:
        self.flight.append(("node", self.by_addr[addr], data))

    def to_broker(self, node: PingNode, datagrams: list[bytes]) -> None:
        for d in datagrams:
            self.flight.append(("broker", node, d))

    def step(self) -> bool:
        """Hand one datagram in flight to its receiver; False when none is left."""
        if not self.flight:
            return False
        i = self.shuffle.randrange(len(self.flight)) if self.shuffle else 0
        where, node, data = self.flight.pop(i)
        if self.drop and self.rng.random() < self.drop:
            return True  # lost: the resend timer will notice
        if where == "node":
            node.follower.datagram(data)
        else:
            for part in frames.split(data):
                a = self.air.accept(part, node.addr)
                if a is not None:
                    (self.coord.done if a.kind == frames.Kind.SYNC else self.coord.frame)(a)
            self.coord.poll()
        if (self.coord.start, self.coord.horizon) not in self.windows[-1:]:
            self.windows.append((self.coord.start, self.coord.horizon))
        return True

    def run(self, t0: float, t1: float) -> None:
        self.ended = False
        self.coord.start_phase(t0, t1, list(self.nodes), lambda windows: setattr(self, "ended", True))
        wall = 0.0
        while not self.ended:
            if not self.step():
                wall += 10.0  # nothing in flight and not done: a datagram was lost; time passes
                self.coord.resend_due(wall)

    def traces(self) -> dict[str, list[tuple]]:
        return {name: nd.trace for name, nd in self.nodes.items()}


def test_pings_and_pongs_arrive_no_earlier_than_the_lookahead_and_windows_move_forward():
    net = Net(4)
    net.run(0.0, 1.0)
    traces = net.traces()
    assert all(any(p == b"pong" for *_, p in tr) and any(p == b"ping" for *_, p in tr) for tr in traces.values())
    # the chain: n0 hears only n1, n1 hears n0 and n2
    assert {src for _, src, _, p in traces["n0"] if p == b"ping"} == {1}
    assert {src for _, src, _, p in traces["n1"] if p == b"ping"} == {0, 2}
    for a, b in zip(net.windows, net.windows[1:]):
        assert b[0] >= a[1] - 1e-12 and b[1] > b[0]  # never back in time, always forward
    assert all(h - s <= WINDOW + 1e-12 for s, h in net.windows)
    for tr in traces.values():
        times = [t for t, *_ in tr]
        assert times == sorted(times)


def test_a_quiet_stretch_is_jumped_over():
    net = Net(2)
    for nd in net.nodes.values():  # slow pings: 2 s apart
        nd.timeline = Timeline()
        nd.timeline.every(2.0, nd._ping, first=1.0 + nd.id * 0.5)
    net.run(0.0, 10.0)
    # a window per ping, per delivery and per pong: nothing for the quiet seconds between
    assert net.coord.windows_run < 40


def test_a_node_that_has_not_answered_holds_the_next_window():
    net = Net(3)
    net.coord.start_phase(0.0, 1.0, list(net.nodes), lambda w: None)
    window = net.coord.window
    held = [f for f in net.flight if f[1] is net.nodes["n1"] and f[0] == "node"]
    net.flight = [f for f in net.flight if f not in held]
    while net.step():
        pass
    assert net.coord.window == window  # n0 and n2 answered; n1 has not even been granted yet
    assert net.flight == []  # and nobody was granted anything more meanwhile
    net.flight.extend(held)
    while net.step() and net.coord.window == window:
        pass
    assert net.coord.window > window


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), drop=st.sampled_from([0.0, 0.05, 0.2]))
def test_traces_do_not_depend_on_datagram_order_or_loss(seed, drop):
    reference = Net(4)
    reference.run(0.0, 0.6)
    other = Net(4, shuffle=random.Random(seed), drop=drop)
    other.run(0.0, 0.6)
    assert other.traces() == reference.traces()
    assert other.coord.windows_run == reference.coord.windows_run
    if drop:
        assert other.coord.resends > 0 or all(f.resends == 0 for f in (n.follower for n in other.nodes.values()))


def test_phases_chain_and_the_first_window_of_each_grants_everyone():
    net = Net(3)
    net.run(0.0, 0.5)
    first = dict(net.traces())
    net.run(0.5, 1.0)
    assert net.coord.start >= 0.5
    whole = Net(3)
    whole.run(0.0, 1.0)
    # the phase boundary changes nothing when the step's state does not change
    assert net.traces() == whole.traces() and all(len(whole.traces()[n]) >= len(first[n]) for n in first)


def test_wire_records_round_trip_and_reject_garbage():
    frame = frames.encode(frames.Frame(frames.Kind.HELLO, 1, frames.BROADCAST, 5, b"abc", 1.5), b"k" * 32)
    data = lockstep.encode_deliver(7, 0, 1.75, frame) + lockstep.encode_grant(7, 2.0, 1)
    assert lockstep.decode_broker(data) == [lockstep.Deliver(7, 0, 1.75, frame), lockstep.Grant(7, 2.0, 1)]
    for bad in (b"", b"\x00", data[:-1], lockstep.encode_deliver(1, 0, float("inf"), frame),
                struct.pack(">BIdI", lockstep.GRANT, 1, float("nan"), 0)):
        try:
            lockstep.decode_broker(bad)
        except lockstep.ProtocolError:
            continue
        raise AssertionError(f"accepted {bad!r}")
    assert lockstep.bundle([b"a" * 10, b"b" * 10, b"c" * 10], max_bytes=20) == [b"a" * 10 + b"b" * 10, b"c" * 10]
    assert lockstep.decode_done(lockstep.encode_done(3, 2, 0.25)) == lockstep.Done(3, 2, 0.25)


def test_a_node_silent_through_its_resends_is_reported_stuck():
    net = Net(2)
    net.coord.start_phase(0.0, 1.0, list(net.nodes), lambda w: None)
    net.coord.mark_sent(1000.0)
    net.flight = [f for f in net.flight if f[1] is not net.nodes["n1"]]  # n1 never hears its grant
    while net.step():
        pass
    assert net.coord.resend_due(1000.5) == []
    assert net.coord.resend_due(1002.0) == [] and net.coord.resends == 1  # sent again after a second
    net.flight.clear()
    assert net.coord.resend_due(1000.0 + lockstep.STALL_S) == ["n1"]
