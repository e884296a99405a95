"""The air: per-radio transmit queues, links, loss and delay, in emulated time.

No sockets: the broker hands it authenticated frames with the emulated time they were sent
and takes the deliveries it makes through ``deliver(receiver, t, frame)``. Two timelines
hold what is pending: transmissions that end (``finishes``) and copies that arrive
(``deliveries``); whoever drives the air (the lockstep coordinator, or the realtime pump)
runs them.

A transmission that ends within the current phase is resolved (receivers, losses) the moment
it is put on the air: the step's links and radio states hold for the whole phase, and the
loss of a copy does not depend on when it is drawn (below). One that ends after the phase
waits in ``finishes`` for the next step's state.

The path of a frame. :meth:`Air.accept` checks a datagram: it must parse, name a configured
and registered source, carry that radio's MAC and a sequence number larger than any
accepted before from it (else dropped and counted as ``malformed``, ``unknown_source``,
``unauthenticated``; an authentic frame from another address than its radio's, a replay
by someone else, is ``spoofed``; a sequence number not above the last one from the radio
itself is a ``duplicate``, as its lockstep resends are). :meth:`Air.transmit` puts it on the air at emulated time
``s``: a frame from a radio that is down is dropped (``down``); otherwise it enters the
sender's drop-tail queue of ``queue_kb`` kB (kB = 1000 bytes; the frame being transmitted
counts; overflow: ``queue``), which drains at ``bandwidth_kbps`` (kbit = 1000 bits) of whole
frame bytes: the frame ends at ``max(s, previous end) + 8 * len / (1000 * bandwidth_kbps)``.
When it ends, with the links of the step in force then, a broadcast goes to every up radio
in range and a unicast only to its ``dst`` if that radio is a neighbour (else
``out_of_range``); each copy is lost with the link's probability
(:func:`testbed.model.links.link_loss`; ``loss``) and arrives ``delay_ms`` later (a receiver
that is down or unregistered by then: ``down``).

Loss is drawn per copy from a keyed hash of (seed, sender, sequence number, receiver), not
from a shared random stream, so that whether a copy is lost does not depend on the order in
which the broker happens to process frames.

Counters per radio: ``sent_frames/bytes`` (authenticated frames it handed to the air),
``tx_frames/bytes`` (transmissions ended), ``forwarded_frames/bytes`` (copies of its frames
delivered), ``delivered_frames/bytes`` (copies it received), ``queue_bytes`` (current
backlog) and ``dropped`` by cause (:data:`CAUSES`), counted on the frame's sender
(``malformed`` on the registered address that sent it). ``glob`` counts every datagram and
each rejection reason, whoever sent it.
"""

from __future__ import annotations

import hmac
import math
import struct
from collections import Counter, deque
from dataclasses import dataclass
from hashlib import blake2b
from typing import Any, Callable, Mapping

from testbed.emu.timeline import Timeline
from testbed.model.links import LinkParams, link_graph
from testbed.net import frames

CAUSES = (
    "queue", "loss", "out_of_range", "down", "malformed", "unauthenticated", "unknown_source",
    "spoofed", "duplicate", "out_of_window",
)  # fmt: skip
_BCAST = frames.BROADCAST
_MIN, _MAX, _MAC = frames.MIN_FRAME, frames.MAX_FRAME, frames.MAC_LEN
_unpack = frames.HEADER.unpack_from
_KINDS = frozenset(int(k) for k in frames.Kind)
_SYNC = int(frames.Kind.SYNC)
_compare = hmac.compare_digest
_LOSS_KEY = struct.Struct(">HIH")
Addr = tuple[str, int]


@dataclass(frozen=True)
class AirParams:
    range: float
    bandwidth_kbps: float = 512.0
    delay_ms: float = 5.0
    loss: float = 0.0
    loss_edge: float = 0.0
    queue_kb: float = 256.0

    def __post_init__(self) -> None:
        if not (self.bandwidth_kbps > 0 and self.queue_kb > 0 and self.delay_ms >= 0):
            raise ValueError("bandwidth_kbps and queue_kb must be > 0, delay_ms >= 0")
        LinkParams(self.range, self.loss, self.loss_edge)  # validates range and losses

    @property
    def delay_s(self) -> float:
        return self.delay_ms / 1000.0

    def tx_seconds(self, nbytes: int) -> float:
        return 8.0 * nbytes / (1000.0 * self.bandwidth_kbps)


class AirRadio:
    """One radio as the air sees it."""

    __slots__ = (
        "name", "id", "key", "addr", "up", "pos", "last_seq", "busy_until", "backlog",
        "sent_frames", "sent_bytes", "tx_frames", "tx_bytes", "forwarded_frames", "forwarded_bytes",
        "delivered_frames", "delivered_bytes", "dropped", "nbrs", "nbr_loss", "queue",
    )  # fmt: skip

    def __init__(self, name: str, rid: int, key: bytes, addr: Addr | None) -> None:
        self.name, self.id, self.key, self.addr = name, rid, key, addr
        self.up, self.pos = True, None
        self.last_seq = -1
        self.busy_until = 0.0  # emulated time at which the last accepted frame ends
        self.backlog = 0  # bytes queued, the frame in transmission included
        self.queue: deque[tuple[float, int]] = deque()  # (end time, bytes) of those frames
        self.sent_frames = self.sent_bytes = self.tx_frames = self.tx_bytes = 0
        self.forwarded_frames = self.forwarded_bytes = self.delivered_frames = self.delivered_bytes = 0
        self.dropped: Counter[str] = Counter()
        self.nbrs: list[tuple[AirRadio, float]] = []  # (receiver, loss) for this step, by id
        self.nbr_loss: dict[int, tuple[AirRadio, float]] = {}

    def counters(self, now: float) -> dict[str, Any]:
        self._drain(now)
        return {
            "id": self.id,
            "up": self.up,
            "sent_frames": self.sent_frames,
            "sent_bytes": self.sent_bytes,
            "tx_frames": self.tx_frames,
            "tx_bytes": self.tx_bytes,
            "forwarded_frames": self.forwarded_frames,
            "forwarded_bytes": self.forwarded_bytes,
            "delivered_frames": self.delivered_frames,
            "delivered_bytes": self.delivered_bytes,
            "queue_bytes": self.backlog,
            "neighbours": len(self.nbrs),
            "dropped": {c: self.dropped[c] for c in CAUSES},
        }

    def _drain(self, now: float) -> None:
        q = self.queue
        while q and q[0][0] <= now:
            self.backlog -= q.popleft()[1]


class Accepted:
    """A frame that passed :meth:`Air.accept`: who sent it, when, and where to (a plain
    class: one is made per frame on the broker's hot path)."""

    __slots__ = ("radio", "kind", "dst", "seq", "t", "data")

    def __init__(self, radio: AirRadio, kind: int, dst: int, seq: int, t: float, data: bytes) -> None:
        self.radio, self.kind, self.dst, self.seq, self.t, self.data = radio, kind, dst, seq, t, data


Deliver = Callable[[AirRadio, float, bytes], None]


class Air:
    """The medium. ``deliver(receiver, t, frame)`` is called for every copy that arrives."""

    def __init__(
        self, radios: Mapping[str, Mapping[str, Any]], params: AirParams, seed: int, deliver: Deliver | None = None
    ) -> None:
        self.params = params
        self._deliver_cb: Deliver = deliver or (lambda r, t, data: None)
        self.link = LinkParams(params.range, params.loss, params.loss_edge)
        self._loss_key = blake2b(str(int(seed)).encode(), digest_size=16).digest()
        self.by_name: dict[str, AirRadio] = {}
        self.by_id: dict[int, AirRadio] = {}
        for name, spec in radios.items():
            rid = int(spec["id"])
            if not 0 <= rid < _BCAST or rid in self.by_id:
                raise ValueError(f"radio {name}: id {rid} is not a unique u16 below 0xFFFF")
            r = AirRadio(name, rid, bytes.fromhex(spec["key"]), _addr(spec.get("addr")))
            self.by_name[name], self.by_id[rid] = r, r
        self.by_addr: dict[Addr, AirRadio] = {r.addr: r for r in self.by_name.values() if r.addr}
        self.step = -1
        self.glob: Counter[str] = Counter()
        self.datagrams = 0  # read from the socket (the broker counts them)
        self.frames_seen = 0  # handed to accept(): a datagram may bundle several
        self.finishes = Timeline(late_ok=True)  # transmissions that end after the current phase
        self.deliveries = Timeline(late_ok=True)  # copies that arrive
        # The step's state (links, radios up) holds until the harness changes it between
        # phases, so a transmission that ends before the phase does is resolved when it is
        # put on the air; one that ends later waits for the next step's state. The driver
        # says where the phase ends (math.inf: until told otherwise).
        self.phase_end = math.inf
        self._sec_per_byte = 8.0 / (1000.0 * params.bandwidth_kbps)
        self._queue_bytes = int(params.queue_kb * 1000)
        self._delay = params.delay_s

    # -- control -----------------------------------------------------------------------
    def deliver_to(self, deliver: Deliver) -> None:
        self._deliver_cb = deliver

    def register(self, addrs: Mapping[str, Any]) -> None:
        for name, value in addrs.items():
            r = self.by_name.get(name)
            if r is None:
                raise ValueError(f"register: unknown radio {name!r}")
            if r.addr is not None:
                self.by_addr.pop(r.addr, None)
            r.addr = _addr(value)
            r.last_seq = -1  # a (re)started node counts its frames from scratch
            if r.addr is not None:
                self.by_addr[r.addr] = r

    def set_state(self, step: int, positions: Mapping[str, Any], up: Mapping[str, bool]) -> None:
        """Positions and radio states of ``step``; the neighbour lists are computed here, once."""
        for name, pos in positions.items():
            if name in self.by_name:
                self.by_name[name].pos = (pos[0], pos[1])
        for name, value in up.items():
            if name in self.by_name:
                self.by_name[name].up = bool(value)
        self.step = step
        placed = {r.name: r.pos for r in self.by_name.values() if r.pos is not None}
        g = link_graph(placed, {n: self.by_name[n].up for n in placed}, self.link)
        for r in self.by_name.values():
            nbrs = []
            if r.name in g:
                nbrs = sorted(((self.by_name[n], g.edges[r.name, n]["loss"]) for n in g.adj[r.name]), key=lambda x: x[0].id)
            r.nbrs = nbrs
            r.nbr_loss = {rcv.id: (rcv, loss) for rcv, loss in nbrs}

    def stats(self, now: float) -> dict[str, Any]:
        return {
            "t": now,
            "step": self.step,
            "radios": {name: r.counters(now) for name, r in self.by_name.items()},
            "global": {"datagrams": self.datagrams, "frames": self.frames_seen, **self.glob},
        }

    # -- the datagram path (hot: keep it flat) -------------------------------------------
    def accept(self, data: bytes, addr: Addr) -> Accepted | None:
        """Parse and authenticate one frame; None (and counted) if it is rejected."""
        self.frames_seen += 1
        n = len(data)
        if n < _MIN or n > _MAX:
            self._malformed(data, addr)
            return None
        magic, version, kind, src, dst, seq, t, length = _unpack(data)
        if magic != frames.MAGIC or version != frames.VERSION or length != n - _MIN or kind not in _KINDS or t != t:
            self._malformed(data, addr)
            return None
        r = self.by_id.get(src)
        if r is None or r.addr is None:
            self.glob["unknown_source"] += 1
            a = self.by_addr.get(addr)
            if a is not None:
                a.dropped["unknown_source"] += 1
            return None
        if not _compare(blake2b(data[:-_MAC], key=r.key, digest_size=_MAC).digest(), data[-_MAC:]):
            self.glob["unauthenticated"] += 1
            r.dropped["unauthenticated"] += 1
            return None
        if addr != r.addr:  # an authentic frame, but not from its radio: a replay by another
            self.glob["spoofed"] += 1
            r.dropped["spoofed"] += 1
            return None
        if kind == _SYNC:  # freshness is its window number (testbed.emu.lockstep), not seq
            return Accepted(r, kind, dst, seq, t, data)
        if seq <= r.last_seq:  # its own radio repeating itself (a lockstep resend)
            self.glob["duplicate"] += 1
            r.dropped["duplicate"] += 1
            return None
        r.last_seq = seq
        return Accepted(r, kind, dst, seq, t, data)

    def transmit(self, a: Accepted, s: float) -> None:
        """Put an accepted air frame on the air at emulated time ``s``."""
        r, n = a.radio, len(a.data)
        r.sent_frames += 1
        r.sent_bytes += n
        if not r.up:
            r.dropped["down"] += 1
            return
        r._drain(s)
        if r.backlog + n > self._queue_bytes:
            r.dropped["queue"] += 1
            return
        r.backlog += n
        start = r.busy_until if r.busy_until > s else s
        r.busy_until = end = start + n * self._sec_per_byte
        r.queue.append((end, n))
        if end < self.phase_end:  # ends with this step's links in force: its copies are known now
            self._ended(r, a.data, a.dst, a.seq, end)
        else:
            self.finishes.post(end, self._ended, r, a.data, a.dst, a.seq, end)

    def _malformed(self, data: bytes, addr: Addr) -> None:
        self.glob["malformed"] += 1
        try:
            frames.peek_header(data)
        except frames.FrameError as err:
            self.glob[f"malformed_{err.reason}"] += 1
        a = self.by_addr.get(addr)
        if a is not None:
            a.dropped["malformed"] += 1

    def lost(self, src: int, seq: int, dst: int, p: float) -> bool:
        """Whether the copy of frame (src, seq) to ``dst`` is lost on a link of loss ``p``."""
        if p <= 0.0:
            return False
        if p >= 1.0:
            return True
        h = blake2b(_LOSS_KEY.pack(src, seq & 0xFFFFFFFF, dst), key=self._loss_key, digest_size=8).digest()
        return int.from_bytes(h, "big") < p * 18446744073709551616.0

    def _ended(self, r: AirRadio, data: bytes, dst: int, seq: int, t: float) -> None:
        if not r.up:
            r.dropped["down"] += 1
            return
        r.tx_frames += 1
        r.tx_bytes += len(data)
        if dst == _BCAST:
            receivers = []
            for rcv, loss in r.nbrs:
                if loss and self.lost(r.id, seq, rcv.id, loss):
                    r.dropped["loss"] += 1
                else:
                    receivers.append(rcv)
            if not receivers:
                return
        else:
            hit = r.nbr_loss.get(dst)
            if hit is None:
                r.dropped["out_of_range"] += 1
                return
            rcv, loss = hit
            if loss and self.lost(r.id, seq, rcv.id, loss):
                r.dropped["loss"] += 1
                return
            receivers = [rcv]
        self.deliveries.post(t + self._delay, self._arrive, r, data, receivers, t + self._delay)

    def _arrive(self, r: AirRadio, data: bytes, receivers: list[AirRadio], t: float) -> None:
        n = len(data)
        for rcv in receivers:
            if not rcv.up or rcv.addr is None:
                r.dropped["down"] += 1
                continue
            r.forwarded_frames += 1
            r.forwarded_bytes += n
            rcv.delivered_frames += 1
            rcv.delivered_bytes += n
            self._deliver_cb(rcv, t, data)

    def next_event(self) -> float:
        """The earliest instant at which the air makes a node act: a delivery, or a
        transmission ending plus the delay."""
        return min(self.deliveries.next_time(), self.finishes.next_time() + self._delay)

    def run_until(self, horizon: float) -> None:
        """Carry out every transmission end and delivery due before ``horizon``."""
        self.finishes.run_until(horizon)
        self.deliveries.run_until(horizon)


def _addr(value: Any) -> Addr | None:
    if value is None:
        return None
    host, port = value
    return (str(host), int(port))
