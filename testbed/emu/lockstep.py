"""Virtual time: the conservative lockstep protocol between the broker and the nodes.

The broker coordinates; each node runs its own :class:`~testbed.emu.timeline.Timeline` only
as far as the broker grants. A round (a *window* ``w``) goes:

1. The broker computes the earliest instant at which anything can happen,
   ``E = min(next event of every node, earliest pending delivery, earliest pending
   transmission end + delay)``, and the horizon ``H = min(E + L, phase end)`` with the
   lookahead ``L = delay + transmission time of the smallest frame``.
2. It carries out its own events due before ``H`` (transmissions that end, deliveries), and
   sends every node that has a delivery or an event before ``H`` its deliveries, each
   stamped with its emulated delivery time, then ``GRANT(w, H, n)``.
3. A granted node waits for its ``n`` deliveries, runs its timeline to ``H`` (frames it sends
   carry their emulated send time in the header) and answers ``DONE(w, m, next)``: ``m``
   frames sent in this window, ``next`` its earliest pending event.
4. When every granted node is done and the broker holds each one's ``m`` frames, it enters
   them into the air in the order (send time, sender id, sequence number) and starts the
   next round. A phase ends when ``E`` reaches its end.

**Invariant**: a frame sent at emulated time ``s`` is delivered no earlier than ``s + L``,
and every node sends only at instants ``>= E``; so nothing that a node does in ``[E, H)``
can cause an event anywhere before ``H``. Every process therefore sees the same events at
the same emulated times, in the same order, whatever the wall clock does: a run is a
function of the scenario, the strategy and the seed alone. Wall time only decides when a
lost datagram is sent again (:data:`RESEND_AFTER_S`), never what happens.

Each side sends a window's messages as one datagram where they fit (:data:`MAX_BUNDLE`):
waking a process costs more than anything it then does with a frame, so a node is woken once
per window it takes part in, and so is the broker by each such node. Counting (``n``, ``m``)
makes the protocol independent of how the kernel splits or orders datagrams; a node keeps
its last window's datagrams and sends them again when it is granted that window again, and
the broker re-sends a window's datagrams to nodes that have not answered, so a datagram the
kernel dropped costs time, not correctness.

Wire format (big-endian). Broker to node, never authenticated (a node accepts datagrams
only from the broker's address): records back to back, ``DELIVER`` (u8 0xD1, u32 window,
u32 index, f64 time, then the frame) and ``GRANT`` (u8 0xD2, u32 window, f64 horizon, u32
deliveries). Node to broker: frames back to back (:func:`testbed.net.frames.split`), the
window's air frames then ``DONE``, a frame of kind SYNC (authenticated like every frame)
whose payload is u32 window, u32 frames, f64 next.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Iterable

from testbed.net import frames

if TYPE_CHECKING:
    from testbed.emu.air import Accepted, Air, AirRadio

DELIVER, GRANT = 0xD1, 0xD2
_DELIVER = struct.Struct(">BIId")
_GRANT = struct.Struct(">BIdI")
_DONE = struct.Struct(">IId")
DELIVER_HEADER = _DELIVER.size
MAX_BUNDLE = 60_000  # bytes of one datagram (loopback and the run's veths carry 64 kB unfragmented)
RESEND_AFTER_S = 1.0  # wall seconds without an answer before a window's datagrams go again
RESEND_MAX_S = 8.0  # the back-off stops growing here
STALL_S = 300.0  # wall seconds a granted node may stay silent, resends and all, before the run is stuck


class ProtocolError(ValueError):
    """A malformed lockstep datagram."""


def lookahead(delay_s: float, min_frame_bytes: int, bandwidth_kbps: float) -> float:
    """The least emulated time between a frame's sending and its delivery: the protocol's
    window length. Positive for every valid scenario (a finite rate, a frame of >= 1 byte)."""
    return delay_s + 8.0 * min_frame_bytes / (1000.0 * bandwidth_kbps)


# -- wire ------------------------------------------------------------------------------------
def encode_deliver(window: int, index: int, t: float, frame: bytes) -> bytes:
    return _DELIVER.pack(DELIVER, window, index, t) + frame


def encode_grant(window: int, horizon: float, deliveries: int) -> bytes:
    return _GRANT.pack(GRANT, window, horizon, deliveries)


def encode_done(window: int, frames: int, next_t: float) -> bytes:
    return _DONE.pack(window, frames, next_t)


@dataclass(frozen=True, slots=True)
class Deliver:
    window: int
    index: int
    t: float
    frame: bytes


@dataclass(frozen=True, slots=True)
class Grant:
    window: int
    horizon: float
    deliveries: int


@dataclass(frozen=True, slots=True)
class Done:
    window: int
    frames: int
    next: float


def bundle(parts: list[bytes], max_bytes: int = MAX_BUNDLE) -> list[bytes]:
    """Records packed in order into as few datagrams of at most ``max_bytes`` as they fit."""
    out: list[bytes] = []
    cur: list[bytes] = []
    size = 0
    for part in parts:
        if cur and size + len(part) > max_bytes:
            out.append(b"".join(cur))
            cur, size = [], 0
        cur.append(part)
        size += len(part)
    if cur:
        out.append(b"".join(cur))
    return out


def decode_broker(data: bytes) -> list[Deliver | Grant]:
    """The records of a datagram from the broker."""
    out: list[Deliver | Grant] = []
    off, n = 0, len(data)
    if not n:
        raise ProtocolError("empty datagram")
    while off < n:
        kind = data[off]
        if kind == DELIVER and n - off >= _DELIVER.size + frames.MIN_FRAME:
            _, w, i, t = _DELIVER.unpack_from(data, off)
            start = off + _DELIVER.size
            end = start + frames.MIN_FRAME + int.from_bytes(data[start + frames.HEADER_LEN - 2 : start + frames.HEADER_LEN], "big")
            if end > n or not math.isfinite(t):
                raise ProtocolError(f"a delivery at offset {off} is cut short or has no finite time")
            out.append(Deliver(w, i, t, data[start:end]))
            off = end
        elif kind == GRANT and n - off >= _GRANT.size:
            _, w, h, cnt = _GRANT.unpack_from(data, off)
            if math.isnan(h):
                raise ProtocolError("horizon is not a number")
            out.append(Grant(w, h, cnt))
            off += _GRANT.size
        else:
            raise ProtocolError(f"unknown broker record (type 0x{kind:02x} at offset {off} of {n} bytes)")
    return out


def decode_done(payload: bytes) -> Done:
    if len(payload) != _DONE.size:
        raise ProtocolError(f"DONE payload of {len(payload)} bytes, expected {_DONE.size}")
    w, m, nxt = _DONE.unpack(payload)
    if math.isnan(nxt):
        raise ProtocolError("next event time is not a number")
    return Done(w, m, nxt)


# -- the node's side -----------------------------------------------------------------------
class Follower:
    """A node's half: collects a window's deliveries, runs the timeline when granted.

    ``run(horizon, deliveries)`` carries the window out (schedules the deliveries, runs the
    node's timeline) and returns ``next``; the radio hands every frame it sends meanwhile to
    :meth:`sent` instead of the socket. ``done_frame(window, frames, next)`` seals DONE, and
    ``transmit(datagrams)`` sends datagrams to the broker.
    """

    def __init__(
        self,
        run: Callable[[float, list[Deliver]], float],
        done_frame: Callable[[int, int, float], bytes],
        transmit: Callable[[list[bytes]], None],
    ) -> None:
        self._run, self._done_frame, self._transmit = run, done_frame, transmit
        self.done_window = -1  # the last window carried out
        self.windows = 0
        self.duplicates = 0
        self.resends = 0
        self._deliveries: dict[int, Deliver] = {}
        self._grant: Grant | None = None
        self._frames: list[bytes] = []  # this window's frames
        self._sent: list[bytes] = []  # the datagrams of the last window carried out

    def sent(self, frame: bytes) -> None:
        self._frames.append(frame)

    def datagram(self, data: bytes) -> None:
        for msg in decode_broker(data):
            self._record(msg)
        self._maybe_run()

    def _record(self, msg: Deliver | Grant) -> None:
        if msg.window <= self.done_window:
            if isinstance(msg, Grant) and msg.window == self.done_window:
                self.resends += 1
                self._transmit(self._sent)  # the broker lacks some of it: all again
            else:
                self.duplicates += 1
            return
        if isinstance(msg, Deliver):
            if msg.index in self._deliveries:
                self.duplicates += 1
            self._deliveries[msg.index] = msg
        else:
            self._grant = msg

    def _maybe_run(self) -> None:
        g = self._grant
        if g is None or len(self._deliveries) < g.deliveries:
            return
        batch = [self._deliveries[i] for i in range(g.deliveries) if i in self._deliveries]
        if len(batch) < g.deliveries:
            return
        self._grant, self._deliveries, self._frames = None, {}, []
        nxt = self._run(g.horizon, batch)
        frames_sent = self._frames
        self._frames = []
        self._sent = bundle([*frames_sent, self._done_frame(g.window, len(frames_sent), nxt)])
        self.done_window = g.window
        self.windows += 1
        self._transmit(self._sent)


def _delivery_order(entry: tuple[float, bytes]) -> tuple[float, int, int]:
    """Copies arriving at one node: by time, then sender id and sequence number, so that the
    order of simultaneous arrivals is fixed, whatever order the air produced them in."""
    t, data = entry
    return t, int.from_bytes(data[3:5], "big"), int.from_bytes(data[7:11], "big")


# -- the broker's side -----------------------------------------------------------------------
class _Member:
    """What the coordinator knows of one node."""

    __slots__ = ("radio", "next", "granted", "complete", "done", "frames", "outbox", "sent_at", "opened", "backoff")

    def __init__(self, radio: AirRadio, next_t: float) -> None:
        self.radio = radio
        self.next = next_t
        self.granted = self.complete = False
        self.done: Done | None = None
        self.frames: list[Accepted] = []
        self.outbox: list[bytes] = []  # this window's datagrams to the node, its grant last
        self.sent_at = 0.0  # wall time they last went out
        self.opened = 0.0  # wall time they first went out
        self.backoff = RESEND_AFTER_S


class Coordinator:
    """Runs the air's phases in lockstep windows (see the module docstring).

    ``send(datagram, addr)`` reaches a node. The broker hands over every accepted frame
    (:meth:`frame`) and DONE (:meth:`done`), calls :meth:`poll` after each batch of them and
    :meth:`resend_due` now and then with the wall time. ``on_end(windows)`` is called when a
    phase has run to its end.
    """

    def __init__(self, air: Air, send: Callable[[bytes, tuple[str, int]], None], window_s: float) -> None:
        if not window_s > 0:
            raise ValueError(f"the lookahead must be > 0, got {window_s!r}")
        self.air, self._send, self.window_s = air, send, window_s
        air.deliver_to(self._deliver)
        self.members: dict[int, _Member] = {}
        self.window = 0  # the current (or last) window's number, over the whole run
        self.windows_run = 0
        self.grants = 0  # node-windows: how many times some node was granted a window
        self.resends = 0
        self.phase_end: float | None = None
        self.start = self.horizon = 0.0  # the current window is [start, horizon)
        self._on_end: Callable[[int], None] | None = None
        self._phase_windows = 0
        self._waiting = 0  # granted members not yet complete
        self._outboxes: dict[int, list[tuple[float, bytes]]] = {}

    @property
    def running(self) -> bool:
        return self.phase_end is not None

    def start_phase(self, t0: float, t1: float, live: Iterable[str], on_end: Callable[[int], None]) -> None:
        """Run the air from ``t0`` to ``t1`` with the nodes ``live``; each of them is granted
        the first window (applying a step may have queued frames at ``t0``)."""
        if self.running:
            raise RuntimeError("a phase is already running")
        if not t0 <= t1:
            raise ValueError(f"a phase needs t0 <= t1, got {t0!r} > {t1!r}")
        self.members = {}
        for name in live:
            r = self.air.by_name[name]
            self.members[r.id] = _Member(r, t0)
        self.start = self.horizon = t0
        self.phase_end, self._on_end, self._phase_windows = t1, on_end, 0
        self.air.phase_end = t1
        self._open()
        self.poll()

    def dead(self, name: str) -> None:
        """A node process died: the air goes on without it."""
        r = self.air.by_name.get(name)
        m = self.members.pop(r.id, None) if r is not None else None
        if m is not None and m.granted and not m.complete:
            self._waiting -= 1
            self.poll()

    # -- inputs from the broker's socket ---------------------------------------------------
    def frame(self, a: Accepted) -> None:
        """An air frame from a node, sent in the current window."""
        m = self.members.get(a.radio.id)
        if m is None or not m.granted or m.complete or not self.start <= a.t < self.horizon:
            a.radio.dropped["out_of_window"] += 1  # a node sends only when granted, within it
            self.air.glob["out_of_window"] += 1
            return
        m.frames.append(a)
        self._check(m)

    def done(self, a: Accepted) -> None:
        """A node's DONE (a SYNC frame)."""
        try:
            d = decode_done(a.data[frames.HEADER_LEN : len(a.data) - frames.MAC_LEN])
        except ProtocolError:
            self.air.glob["bad_sync"] += 1
            return
        m = self.members.get(a.radio.id)
        if m is None or not m.granted or m.complete or d.window != self.window:
            self.air.glob["stale_sync"] += 1
            return
        m.done = d
        self._check(m)

    def poll(self) -> None:
        """Start the next window once everyone granted has answered (as often as that holds)."""
        while self.running and self._waiting == 0:
            self._close()
            self._open()

    def resend_due(self, wall: float) -> list[str]:
        """Send a window's datagrams again to granted nodes that have been silent too long;
        the names of those silent for :data:`STALL_S` since the window opened (stuck)."""
        if not self.running:
            return []
        stuck = []
        for m in self.members.values():
            if m.granted and not m.complete and m.radio.addr:
                if wall - m.sent_at >= m.backoff:
                    for datagram in m.outbox:
                        self._send(datagram, m.radio.addr)
                    m.sent_at, m.backoff = wall, min(RESEND_MAX_S, 2 * m.backoff)
                    self.resends += 1
                if m.opened and wall - m.opened >= STALL_S:
                    stuck.append(m.radio.name)
        return stuck

    def mark_sent(self, wall: float) -> None:
        """The wall time at which the current window's datagrams went out."""
        for m in self.members.values():
            if m.granted and not m.sent_at:
                m.sent_at = m.opened = wall

    # -- windows -------------------------------------------------------------------------
    def _check(self, m: _Member) -> None:
        if m.done is not None and len(m.frames) >= m.done.frames:
            m.complete = True
            self._waiting -= 1

    def _open(self) -> None:
        assert self.phase_end is not None
        air = self.air
        e = min([air.next_event(), *(m.next for m in self.members.values())])
        if e >= self.phase_end:
            self._end_phase()
            return
        h = min(e + self.window_s, self.phase_end)
        self.window += 1
        self.start, self.horizon = e, h
        air.run_until(h)  # deliveries land in _outboxes through _deliver
        outboxes, self._outboxes = self._outboxes, {}
        self._waiting = 0
        for rid in sorted(self.members):
            m = self.members[rid]
            box = sorted(outboxes.get(rid, ()), key=_delivery_order)
            if m.next >= h and not box:
                continue
            m.granted, m.complete, m.done, m.frames = True, False, None, []
            m.sent_at, m.opened, m.backoff = 0.0, 0.0, RESEND_AFTER_S
            records = [encode_deliver(self.window, i, t, data) for i, (t, data) in enumerate(box)]
            m.outbox = bundle([*records, encode_grant(self.window, h, len(box))])
            self._waiting += 1
            self.grants += 1
            if m.radio.addr is not None:
                for datagram in m.outbox:
                    self._send(datagram, m.radio.addr)
        self.windows_run += 1
        self._phase_windows += 1

    def _deliver(self, receiver: AirRadio, t: float, data: bytes) -> None:
        if t < self.start:
            raise AssertionError(f"lockstep broken: a delivery at {t} in the window [{self.start}, {self.horizon})")
        self._outboxes.setdefault(receiver.id, []).append((t, data))

    def _close(self) -> None:
        """Every granted node answered: its frames enter the air, in a fixed order."""
        batch: list[Accepted] = []
        for m in self.members.values():
            if m.granted:
                assert m.done is not None
                m.next = m.done.next
                batch.extend(m.frames)
                m.granted, m.frames, m.outbox = False, [], []
        batch.sort(key=lambda a: (a.t, a.radio.id, a.seq))
        for a in batch:
            self.air.transmit(a, a.t)

    def _end_phase(self) -> None:
        cb, windows = self._on_end, self._phase_windows
        self.phase_end, self._on_end = None, None
        if cb is not None:
            cb(windows)
