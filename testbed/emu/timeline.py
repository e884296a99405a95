"""A timeline of emulated-time events: the discrete-event core of the broker and every node.

Pure: no sockets, no wall clock. ``call_at(t, fn, *args)`` schedules ``fn(*args)`` at
emulated time ``t``; ``run_until(h)`` carries out, in order of time, every event due
before ``h`` (events scheduled meanwhile included) and leaves ``now`` at ``h``. Ties keep
the order in which events were scheduled, so a run is a function of its inputs alone.
Who decides how far a timeline may run is outside: the lockstep protocol
(:mod:`testbed.emu.lockstep`) grants horizons, a wall-clock pump (realtime mode) follows
the wall.
"""

from __future__ import annotations

import heapq
import math
from typing import Any, Callable


class Event:
    """A scheduled call; ``cancel()`` it to drop it."""

    __slots__ = ("t", "fn", "args", "cancelled")

    def __init__(self, t: float, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
        self.t, self.fn, self.args = t, fn, args
        self.cancelled = False

    def cancel(self) -> None:
        self.cancelled = True


class Timeline:
    """Events in emulated seconds. ``late_ok``: accept events before ``now`` (the broker
    learns of a frame's transmission only after the window it was sent in; its consequences
    are later still, see :mod:`testbed.emu.lockstep`); otherwise they run at ``now``."""

    def __init__(self, start: float = 0.0, *, late_ok: bool = False) -> None:
        self.now = float(start)
        self.late_ok = late_ok
        # (time, order of scheduling, function, arguments, its Event if it can be cancelled)
        self._heap: list[tuple[float, int, Callable[..., Any], tuple[Any, ...], Event | None]] = []
        self._seq = 0
        self.executed = 0

    def __len__(self) -> int:
        return sum(1 for *_, e in self._heap if e is None or not e.cancelled)

    def call_at(self, t: float, fn: Callable[..., Any], *args: Any) -> Event:
        if not math.isfinite(t):
            raise ValueError(f"event time must be finite, got {t!r}")
        if t < self.now and not self.late_ok:
            t = self.now
        self._seq += 1
        event = Event(float(t), fn, args)
        heapq.heappush(self._heap, (event.t, self._seq, fn, args, event))
        return event

    def post(self, t: float, fn: Callable[..., Any], *args: Any) -> None:
        """As :meth:`call_at`, without a handle: for events nobody cancels (the broker's
        air makes two per frame, so it saves what it can). ``t`` must be finite."""
        if t < self.now and not self.late_ok:
            t = self.now
        self._seq += 1
        heapq.heappush(self._heap, (t, self._seq, fn, args, None))

    def call_later(self, dt: float, fn: Callable[..., Any], *args: Any) -> Event:
        return self.call_at(self.now + dt, fn, *args)

    def every(self, interval: float, fn: Callable[[], Any], first: float | None = None) -> "Periodic":
        """Call ``fn()`` at ``first`` (default: now) and every ``interval`` after it."""
        return Periodic(self, interval, fn, self.now if first is None else first)

    def next_time(self) -> float:
        """The time of the earliest pending event; +inf when there is none."""
        heap = self._heap
        while heap and heap[0][4] is not None and heap[0][4].cancelled:
            heapq.heappop(heap)
        return heap[0][0] if heap else math.inf

    def run_until(self, horizon: float) -> int:
        """Carry out every event due before ``horizon``; returns how many ran."""
        heap, pop, ran = self._heap, heapq.heappop, 0
        while heap and heap[0][0] < horizon:
            t, _, fn, args, event = pop(heap)
            if event is not None and event.cancelled:
                continue
            if t > self.now:
                self.now = t
            fn(*args)
            ran += 1
        if horizon > self.now and math.isfinite(horizon):
            self.now = horizon
        self.executed += ran
        return ran

    def advance(self, t: float) -> None:
        """Move ``now`` to ``t`` with nothing left to do before it (a step's end, told by the
        harness): an event still pending before ``t`` is a broken protocol, not a late one."""
        pending = self.next_time()
        if pending < t:
            raise RuntimeError(f"advance to {t}: an event is still due at {pending}")
        if t > self.now:
            self.now = t


class Periodic:
    """A timer that fires at ``first + k * interval`` (no drift from float additions)."""

    __slots__ = ("timeline", "interval", "fn", "first", "k", "event")

    def __init__(self, timeline: Timeline, interval: float, fn: Callable[[], Any], first: float) -> None:
        if not interval > 0:
            raise ValueError(f"interval must be > 0, got {interval!r}")
        self.timeline, self.interval, self.fn, self.first = timeline, float(interval), fn, float(first)
        # A timer started after its first instant (a restarted node's) joins its grid at the
        # first instant not before now, as if it had run all along; it does not fire the
        # instants it missed.
        self.k = 0 if self.first >= timeline.now else math.ceil((timeline.now - self.first) / self.interval)
        while self.k and self.first + (self.k - 1) * self.interval >= timeline.now:
            self.k -= 1
        while self.first + self.k * self.interval < timeline.now:
            self.k += 1
        self.event: Event | None = timeline.call_at(self.first + self.k * self.interval, self._fire)

    def _fire(self) -> None:
        self.k += 1
        self.event = self.timeline.call_at(self.first + self.k * self.interval, self._fire)
        self.fn()

    def cancel(self) -> None:
        if self.event is not None:
            self.event.cancel()
            self.event = None
