"""A small, seeded, discrete-time network for the transfer tests (and a few tests of it).

Every node has a :class:`testbed.net.middleware.Scheduler` pacing its radio at ``rate_kbps``;
each hop loses a frame with probability ``loss`` (seeded), may be tampered with by a test
function, and delivers after the frame's transmission time plus ``delay_s``. Multi-hop
messages are forwarded along a shortest path of the links that are up (networkx), like the
routed network of the emulator. Each frame is padded by ``overhead`` bytes (frame header,
network header and MAC of the real wire format), so pacing sees real frame sizes.

Handlers implement ``on_message(src, payload, now) -> [(dst, bytes)]`` and
``poll(now) -> [(dst, bytes)]`` (or ``(dst, bytes, TrafficClass)``; MISSION by default).
"""

from __future__ import annotations

import heapq
import random
import struct
from typing import Callable

import networkx as nx

from testbed.model.camera import Picture
from testbed.net.middleware import Scheduler, TrafficClass
from testbed.net.sharing import PeerInfo, Sharing
from testbed.net.transfer import Inbox, Sender

OVERHEAD = 43  # 19-byte frame header + 8-byte network header + 16-byte MAC


class Net:
    def __init__(self, seed: int = 0, *, rate_kbps: float = 512.0, delay_s: float = 0.005, loss: float = 0.0,
                 queue_bytes: int = 256_000, mission_aware: bool = False, dt: float = 0.002,
                 overhead: int = OVERHEAD) -> None:
        self.rng = random.Random(seed)
        self.rate_kbps, self.delay_s, self.loss, self.dt, self.overhead = rate_kbps, delay_s, loss, dt, overhead
        self.queue_bytes, self.mission_aware = queue_bytes, mission_aware
        self.handlers: dict[str, object] = {}
        self.sched: dict[str, Scheduler] = {}
        self.graph = nx.Graph()
        self.now = 0.0
        self.tamper: Callable[[str, str, bytes], bytes | None] | None = None
        self.lost = self.delivered = self.no_route = 0
        self._air: list[tuple[float, int, str, bytes]] = []
        self._n = 0

    # -- building --------------------------------------------------------------------
    def add(self, name: str, handler: object) -> None:
        self.handlers[name] = handler
        self.sched[name] = Scheduler(self.rate_kbps, self.queue_bytes, self.mission_aware)
        self.graph.add_node(name)

    def connect(self, a: str, b: str) -> None:
        self.graph.add_edge(a, b)

    def cut(self, a: str, b: str) -> None:
        if self.graph.has_edge(a, b):
            self.graph.remove_edge(a, b)

    def chain(self, *names: str) -> None:
        for a, b in zip(names, names[1:]):
            self.connect(a, b)

    # -- routing view ----------------------------------------------------------------
    def hops(self, a: str) -> dict[str, int]:
        return dict(nx.single_source_shortest_path_length(self.graph, a))

    def peers(self, a: str, home: str | None = None) -> dict[str, PeerInfo]:
        dist = self.hops(a)
        home_dist = self.hops(home) if home is not None and home in self.graph else {}
        return {p: PeerInfo(h, home_dist.get(p)) for p, h in dist.items() if p != a}

    def _next_hop(self, a: str, dst: str) -> str | None:
        try:
            path = nx.shortest_path(self.graph, a, dst)
        except (nx.NetworkXNoPath, nx.NodeNotFound):
            return None
        return path[1] if len(path) > 1 else None

    # -- traffic ---------------------------------------------------------------------
    def send(self, src: str, dst: str, payload: bytes, tclass: TrafficClass = TrafficClass.MISSION,
             origin: str | None = None, flow: object = None) -> bool:
        head = _pack(origin or src, dst, int(tclass))
        frame = head + payload + bytes(max(0, self.overhead - len(head)))
        return self.sched[src].enqueue(frame, tclass, flow=flow)

    def step(self) -> None:
        self.now = round(self.now + self.dt, 9)
        now = self.now
        while self._air and self._air[0][0] <= now:
            _, _, node, frame = heapq.heappop(self._air)
            origin, dst, tclass, payload = _unpack(frame, self.overhead)
            if dst == node:
                self.delivered += 1
                for to, msg in self.handlers[node].on_message(origin, payload, now):
                    self.send(node, to, msg)
            else:
                self.sched[node].enqueue(frame, TrafficClass(tclass))
        for name in sorted(self.handlers):
            for to, msg, *tclass in self.handlers[name].poll(now):  # (dst, bytes[, class])
                self.send(name, to, msg, *tclass)
        for name in sorted(self.sched):
            sched = self.sched[name]
            while (frame := sched.dequeue(now)) is not None:
                _, dst, _, _ = _unpack(frame, self.overhead)
                hop = self._next_hop(name, dst)
                if hop is None:
                    self.no_route += 1
                    continue
                if self.rng.random() < self.loss:
                    self.lost += 1
                    continue
                if self.tamper is not None:
                    origin, dst2, tclass, payload = _unpack(frame, self.overhead)
                    changed = self.tamper(name, hop, payload)
                    if changed is None:
                        continue
                    head = _pack(origin, dst2, tclass)
                    frame = head + changed + bytes(max(0, self.overhead - len(head)))
                self._n += 1
                arrival = now + sched.tx_seconds(len(frame)) + self.delay_s
                heapq.heappush(self._air, (arrival, self._n, hop, frame))

    def run(self, until: float, stop: Callable[[], bool] | None = None) -> float:
        while self.now < until:
            self.step()
            if stop is not None and stop():
                break
        return self.now


def _pack(origin: str, dst: str, tclass: int) -> bytes:
    o, d = origin.encode(), dst.encode()
    return struct.pack(">BB", len(o), len(d)) + o + d + bytes([tclass])


def _unpack(frame: bytes, overhead: int) -> tuple[str, str, int, bytes]:
    lo, ld = frame[0], frame[1]
    origin = frame[2 : 2 + lo].decode()
    dst = frame[2 + lo : 2 + lo + ld].decode()
    tclass = frame[2 + lo + ld]
    head = 3 + lo + ld
    return origin, dst, tclass, frame[head : len(frame) - max(0, overhead - head)]


# -- handlers ----------------------------------------------------------------------------
class SenderNode:
    """Pushes pictures to one peer, one Sender each (all in parallel)."""

    def __init__(self, peer: str, *pictures: Picture, **options: object) -> None:
        self.peer = peer
        self.senders = [Sender(p, **options) for p in pictures]
        self.active = True

    def on_message(self, src: str, payload: bytes, now: float) -> list[tuple[str, bytes]]:
        for s in self.senders:
            s.on_message(payload, now)
        return []

    def poll(self, now: float) -> list[tuple[str, bytes]]:
        if not self.active:
            return []
        return [(self.peer, m) for s in self.senders for m in s.poll(now)]

    @property
    def done(self) -> bool:
        return all(s.done for s in self.senders)


class InboxNode:
    def __init__(self) -> None:
        self.inbox = Inbox()
        self.malformed = 0
        self.stored_at: dict[str, float] = {}

    def on_message(self, src: str, payload: bytes, now: float) -> list[tuple[str, bytes]]:
        try:
            replies = self.inbox.on_message(payload, now)
        except ValueError:
            self.malformed += 1
            return []
        for ev in self.inbox.drain_events():
            if ev.kind == "stored":
                self.stored_at[ev.offer.sha256] = now
        return [(src, r) for r in replies]

    def poll(self, now: float) -> list[tuple[str, bytes]]:
        return []


class RelayNode:
    """Forwards only (routing does that); has no application."""

    def on_message(self, src: str, payload: bytes, now: float) -> list[tuple[str, bytes]]:
        return []

    def poll(self, now: float) -> list[tuple[str, bytes]]:
        return []


class SharingNode:
    def __init__(self, net: Net, name: str, home: str, **options: object) -> None:
        self.net, self.name, self.home = net, name, home
        self.sharing = Sharing(name, home=(name == home), **options)
        self.events: list = []

    def on_message(self, src: str, payload: bytes, now: float) -> list[tuple[str, bytes]]:
        out = self.sharing.on_message(src, payload, now)
        self.events += self.sharing.drain_events()
        return out

    def poll(self, now: float) -> list[tuple[str, bytes]]:
        out = self.sharing.poll(now, self.net.peers(self.name, self.home))
        self.events += self.sharing.drain_events()
        return out


# -- tests of the simulator itself ---------------------------------------------------------
def test_net_paces_at_the_rate_and_routes_over_hops():
    net = Net(rate_kbps=100.0, dt=0.001)
    got: list[float] = []

    class Sink(RelayNode):
        def on_message(self, src, payload, now):
            got.append(now)
            return []

    net.add("a", RelayNode())
    net.add("b", RelayNode())
    net.add("c", Sink())
    net.chain("a", "b", "c")
    for _ in range(10):
        net.send("a", "c", bytes(1250 - OVERHEAD))  # 1250 bytes on the wire: 0.1 s at 100 kbps
    net.run(2.0)
    assert len(got) == 10
    # Store-and-forward over two hops, then one frame per 0.1 s.
    assert abs((got[-1] - got[0]) - 0.9) < 0.01
    assert 0.2 <= got[0] <= 0.22


def test_net_loses_frames_at_the_configured_rate():
    net = Net(seed=3, loss=0.1, rate_kbps=10_000.0)
    net.add("a", RelayNode())
    net.add("b", RelayNode())
    net.connect("a", "b")
    for _ in range(2000):
        net.send("a", "b", b"x")
    net.run(5.0)
    assert 150 <= net.lost <= 250
