"""Emulated time paced by the wall clock, for ``realtime`` runs: ``time_scale`` times wall speed.

Lockstep runs never read it: their time is virtual (:mod:`testbed.emu.lockstep`). ``run(t0,
t1)`` sets the clock to ``t0`` and lets it run until ``t1``, where it freezes by itself,
exactly at ``t1``; while frozen, ``now()`` does not move. Whoever drives a timeline by it
(:class:`testbed.emu.node.radio.RealtimePump`, the broker's realtime pump) asks
``wall_deadline(t)`` when to wake up for an event at ``t`` and is told through
``add_listener(cb)`` whenever the clock starts or freezes.

Wall time is ``time.monotonic()``, which is what asyncio's default loop uses as
``loop.time()``. It must be used from the thread of its event loop.
"""

from __future__ import annotations

import asyncio
import time
from typing import Callable


class WallClock:
    def __init__(self, time_scale: float, start: float = 0.0) -> None:
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale!r}")
        self.time_scale = float(time_scale)
        self._t = float(start)  # emulated time when frozen, or at the start of the run
        self._t1 = float(start)
        self._wall0 = 0.0
        self._running = False
        self._freeze_handle: asyncio.TimerHandle | None = None
        self._listeners: list[Callable[[], None]] = []

    def now(self) -> float:
        """Current emulated time in seconds."""
        if not self._running:
            return self._t
        t = self._t + (time.monotonic() - self._wall0) * self.time_scale
        return t if t < self._t1 else self._t1

    @property
    def running(self) -> bool:
        return self._running and self.now() < self._t1

    def wall_deadline(self, t: float) -> float | None:
        """The monotonic wall time at which emulated time reaches ``t`` in the current run;
        None if the clock is frozen before reaching it (then wait for a listener call)."""
        if t <= self.now():
            return time.monotonic()
        if not self._running or t > self._t1:
            return None
        return self._wall0 + (t - self._t) / self.time_scale

    def run(self, t0: float, t1: float) -> None:
        """Run from ``t0`` until ``t1``, then freeze (needs a running event loop)."""
        if t1 < t0:
            raise ValueError(f"run needs t0 <= t1, got {t0!r} > {t1!r}")
        loop = asyncio.get_running_loop()
        self._cancel_freeze()
        self._t, self._t1 = float(t0), float(t1)
        self._wall0 = time.monotonic()
        self._running = t1 > t0
        if self._running:
            self._freeze_handle = loop.call_at(self._wall0 + (t1 - t0) / self.time_scale, self._auto_freeze)
        self._changed()

    def freeze(self) -> None:
        """Stop the clock now (it keeps its current reading)."""
        if self._running:
            self._t = self.now()
            self._t1 = self._t
            self._running = False
        self._cancel_freeze()
        self._changed()

    def _auto_freeze(self) -> None:
        self._freeze_handle = None
        # Timers may fire a hair early; the run ends exactly at t1 by definition.
        self._t = self._t1
        self._running = False
        self._changed()

    def _cancel_freeze(self) -> None:
        if self._freeze_handle is not None:
            self._freeze_handle.cancel()
            self._freeze_handle = None

    def _changed(self) -> None:
        for cb in list(self._listeners):
            cb()

    def add_listener(self, cb: Callable[[], None]) -> None:
        """Call ``cb()`` (synchronously) whenever the clock starts or freezes."""
        self._listeners.append(cb)

    def remove_listener(self, cb: Callable[[], None]) -> None:
        self._listeners.remove(cb)
