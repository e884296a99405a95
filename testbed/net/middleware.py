"""The transmit scheduler in front of a node's radio: traffic classes, queues and pacing.

Pure: time is passed in (emulated seconds). The node enqueues every frame it wants to
transmit with its traffic class, and sends what ``dequeue(now)`` returns; it can sleep until
``next_departure(now)``. Frames leave paced at ``rate_kbps`` (departure-time pacing: a frame
of B bytes occupies the radio for ``8 * B / (1000 * rate_kbps)`` seconds), so the broker's
own per-radio queue stays short and the order of departure is decided here. ``burst_bytes``
lets a frame leave that much air time early: a node's timers fire late (the event loop is
busy, the CPU is shared), and without that slack every late wake-up is air time lost for
good, which across several hops costs a sizeable share of the rate. The broker still
carries frames at the configured rate, so the slack only keeps its queue from running dry.

Two policies (``middleware.mission_aware`` in the topology):

* plan-unaware (``mission_aware=False``): one FIFO for everything, drop-tail when
  ``queue_bytes`` are waiting.
* mission-aware: strict priority CONTROL > MISSION > BACKGROUND, one shared buffer of
  ``queue_bytes`` in which an arriving frame pushes out the newest frames of lower classes
  when the buffer is full (so background can never starve the mission of buffer space).
  While :meth:`Scheduler.set_mission_window` is active (the plan implies a picture
  transfer across this node), background frames leave at no more than
  ``background_share`` of the rate (0 pauses them).

:func:`testbed.model.world.transfer_steps` computes, from the plan's UAV paths and the link
model, the steps in which a node should open that window.
"""

from __future__ import annotations

import enum
import logging
from collections import deque
from dataclasses import dataclass, field
from typing import Hashable

logger = logging.getLogger(__name__)


class TrafficClass(enum.IntEnum):
    """Lower value, higher priority."""

    CONTROL = 0  # routing: HELLO, TC
    MISSION = 1  # pictures, plan, inventories
    BACKGROUND = 2  # traffic: flows

    @classmethod
    def of(cls, value: "TrafficClass | str | int") -> "TrafficClass":
        if isinstance(value, str):
            try:
                return cls[value.upper()]
            except KeyError:
                raise ValueError(f"unknown traffic class {value!r}") from None
        return cls(value)


@dataclass
class ClassCounters:
    enqueued: int = 0
    sent: int = 0
    dropped: int = 0
    bytes_enqueued: int = 0
    bytes: int = 0  # bytes sent
    bytes_dropped: int = 0


@dataclass
class _Frame:
    data: bytes
    tclass: TrafficClass
    flow: Hashable | None
    enqueued_at: float | None
    tag: Hashable = None  # the caller's, handed back when the frame leaves (dequeue_tagged)


@dataclass
class SchedulerStats:
    classes: dict[TrafficClass, ClassCounters] = field(default_factory=lambda: {c: ClassCounters() for c in TrafficClass})
    flows: dict[Hashable, ClassCounters] = field(default_factory=dict)

    def as_dict(self) -> dict[str, dict[str, int]]:
        out = {c.name.lower(): vars(v).copy() for c, v in self.classes.items()}
        return out


class Scheduler:
    """Per-radio transmit queue. See the module docstring for the two policies."""

    def __init__(
        self,
        rate_kbps: float,
        queue_bytes: int,
        mission_aware: bool,
        *,
        background_share: float = 0.1,
        burst_bytes: int = 0,
    ) -> None:
        if rate_kbps <= 0 or queue_bytes <= 0:
            raise ValueError("rate_kbps and queue_bytes must be positive")
        if burst_bytes < 0:
            raise ValueError("burst_bytes must not be negative")
        if not 0.0 <= background_share <= 1.0:
            raise ValueError("background_share must be within [0, 1]")
        self.rate_kbps, self.queue_bytes, self.mission_aware = float(rate_kbps), int(queue_bytes), mission_aware
        self.background_share = background_share
        self.burst_s = self.tx_seconds(burst_bytes)
        self.mission_window = False
        self.stats = SchedulerStats()
        self._queues: dict[TrafficClass, deque[_Frame]] = {c: deque() for c in TrafficClass}
        self._fifo: deque[_Frame] = deque()
        self._queued_bytes = 0
        self._free_at = float("-inf")  # the radio is busy until then
        self._background_at = float("-inf")  # throttled background may leave from then

    # -- public ----------------------------------------------------------------------
    @property
    def queued_bytes(self) -> int:
        return self._queued_bytes

    def __len__(self) -> int:
        return len(self._fifo) + sum(len(q) for q in self._queues.values())

    def set_mission_window(self, active: bool) -> None:
        """Throttle background (mission-aware only) while the plan moves pictures across us."""
        self.mission_window = bool(active)

    def tx_seconds(self, nbytes: int) -> float:
        return 8.0 * nbytes / (1000.0 * self.rate_kbps)

    def enqueue(
        self, frame_bytes: bytes, tclass: TrafficClass | str | int, flow: Hashable | None = None, now: float | None = None,
        tag: Hashable = None,
    ) -> bool:
        """Queue a frame; False (and counted as dropped) when there is no room for it."""
        tc = TrafficClass.of(tclass)
        frame = _Frame(bytes(frame_bytes), tc, flow, now, tag)
        size = len(frame.data)
        self._count(tc, flow, "enqueued", size)
        if size > self.queue_bytes:
            self._count(tc, flow, "dropped", size)
            return False
        if self._queued_bytes + size > self.queue_bytes:
            if not self.mission_aware or not self._push_out(tc, size):
                self._count(tc, flow, "dropped", size)
                return False
        (self._queues[tc] if self.mission_aware else self._fifo).append(frame)
        self._queued_bytes += size
        return True

    def dequeue(self, now: float) -> bytes | None:
        """The next frame to transmit now, or None (nothing queued, or the radio is busy)."""
        out = self.dequeue_tagged(now)
        return None if out is None else out[0]

    def dequeue_tagged(self, now: float) -> tuple[bytes, Hashable] | None:
        """:meth:`dequeue`, with the tag the frame was enqueued with."""
        if now < self._free_at - self.burst_s:
            return None
        frame = self._pick(now)
        if frame is None:
            return None
        size = len(frame.data)
        self._queued_bytes -= size
        # Departure-time pacing: back to back while busy (so the schedule does not depend on
        # how often we are polled), restarting from now after an idle gap (no saved credit).
        tx = self.tx_seconds(size)
        start = self._free_at if self._free_at > now - tx else now
        self._free_at = start + tx
        if frame.tclass is TrafficClass.BACKGROUND and self._throttled():
            bg_tx = tx / self.background_share
            base = self._background_at if self._background_at > now - bg_tx else now
            self._background_at = base + bg_tx
        self._count(frame.tclass, frame.flow, "sent", size)
        return frame.data, frame.tag

    def next_departure(self, now: float) -> float | None:
        """When ``dequeue`` will next return a frame (>= now), or None if nothing is queued
        (or only background, paused by a zero share)."""
        free = self._free_at - self.burst_s
        if self.mission_aware:
            if self._queues[TrafficClass.CONTROL] or self._queues[TrafficClass.MISSION]:
                return max(now, free)
            if not self._queues[TrafficClass.BACKGROUND]:
                return None
            if self._throttled():
                if self.background_share == 0:
                    return None
                return max(now, free, self._background_at)
            return max(now, free)
        return max(now, free) if self._fifo else None

    def drain(self, now: float) -> list[bytes]:
        """Every frame that may leave by ``now`` (a convenience for simulations)."""
        out = []
        while (frame := self.dequeue(now)) is not None:
            out.append(frame)
        return out

    # -- internals -------------------------------------------------------------------
    def _throttled(self) -> bool:
        return self.mission_aware and self.mission_window and self.background_share < 1.0

    def _pick(self, now: float) -> _Frame | None:
        if not self.mission_aware:
            return self._fifo.popleft() if self._fifo else None
        for tc in (TrafficClass.CONTROL, TrafficClass.MISSION):
            if self._queues[tc]:
                return self._queues[tc].popleft()
        bg = self._queues[TrafficClass.BACKGROUND]
        if not bg:
            return None
        if self._throttled() and (self.background_share == 0 or now < self._background_at):
            return None
        return bg.popleft()

    def _push_out(self, tc: TrafficClass, size: int) -> bool:
        """Make room for a frame of class tc by dropping the newest lower-class frames."""
        lower = [c for c in (TrafficClass.BACKGROUND, TrafficClass.MISSION) if c > tc]
        room = self.queue_bytes - self._queued_bytes + sum(len(f.data) for c in lower for f in self._queues[c])
        if room < size:
            return False
        for c in lower:
            q = self._queues[c]
            while q and self._queued_bytes + size > self.queue_bytes:
                victim = q.pop()
                self._queued_bytes -= len(victim.data)
                self._count(c, victim.flow, "dropped", len(victim.data))
        return True

    def _count(self, tc: TrafficClass, flow: Hashable | None, what: str, size: int) -> None:
        targets = [self.stats.classes[tc]]
        if flow is not None:
            targets.append(self.stats.flows.setdefault(flow, ClassCounters()))
        for c in targets:
            if what == "enqueued":
                c.enqueued += 1
                c.bytes_enqueued += size
            elif what == "sent":
                c.sent += 1
                c.bytes += size
            else:
                c.dropped += 1
                c.bytes_dropped += size
