"""Emulated time paced by the wall clock, for ``realtime`` runs: ``time_scale`` times wall speed.

Lockstep runs never read it: their time is virtual (:mod:`testbed.emu.lockstep`).

``run(t0, t1)`` sets the clock to ``t0`` and lets it run until ``t1``; there it freezes by
itself, exactly at ``t1``. While frozen, ``now()`` does not move and sleepers keep waiting,
so nothing in the broker or the nodes moves while it is frozen. Every rate and timer of
the air and of the nodes is in emulated seconds.

Two ways to wait:

* ``await sleep_until(t)`` / ``await sleep(dt)``: for coroutines; they wait through frozen
  periods and are woken whenever the clock starts or stops.
* ``wall_deadline(t)`` and ``add_listener(cb)``: for high-rate callback code (the broker),
  which schedules one ``loop.call_at`` for its earliest event and re-schedules when told
  that the clock started or froze.

Wall time is ``time.monotonic()``, which is what asyncio's default loop uses as ``loop.time()``.
It must be used from the thread of its event loop.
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
        self._waiters: set[asyncio.Future[None]] = set()
        self._listeners: list[Callable[[], None]] = []

    # -- reading ---------------------------------------------------------------------------
    def now(self) -> float:
        """Current emulated time in seconds."""
        if not self._running:
            return self._t
        t = self._t + (time.monotonic() - self._wall0) * self.time_scale
        return t if t < self._t1 else self._t1

    @property
    def running(self) -> bool:
        return self._running and self.now() < self._t1

    @property
    def end(self) -> float:
        """The emulated time at which the current (or last) run freezes."""
        return self._t1

    def wall_seconds(self, dt_emu: float) -> float:
        """Wall seconds that ``dt_emu`` emulated seconds take while the clock runs."""
        return dt_emu / self.time_scale

    def wall_deadline(self, t: float) -> float | None:
        """The monotonic wall time at which emulated time reaches ``t`` in the current run;
        None if the clock is frozen before reaching it (then wait for a listener call)."""
        if t <= self.now():
            return time.monotonic()
        if not self._running or t > self._t1:
            return None
        return self._wall0 + (t - self._t) / self.time_scale

    # -- control ---------------------------------------------------------------------------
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
        waiters, self._waiters = self._waiters, set()
        for fut in waiters:
            if not fut.done():
                fut.set_result(None)
        for cb in list(self._listeners):
            cb()

    # -- listeners -------------------------------------------------------------------------
    def add_listener(self, cb: Callable[[], None]) -> None:
        """Call ``cb()`` (synchronously) whenever the clock starts or freezes."""
        self._listeners.append(cb)

    def remove_listener(self, cb: Callable[[], None]) -> None:
        self._listeners.remove(cb)

    # -- waiting ---------------------------------------------------------------------------
    async def sleep_until(self, t: float) -> None:
        """Return once emulated time has reached ``t``, waiting through frozen periods."""
        loop = asyncio.get_running_loop()
        while True:
            now = self.now()
            if now >= t:
                return
            fut: asyncio.Future[None] = loop.create_future()
            self._waiters.add(fut)
            handle = None
            if self._running and t <= self._t1:
                handle = loop.call_later((t - now) / self.time_scale, _wake, fut)
            try:
                await fut
            finally:
                if handle is not None:
                    handle.cancel()
                self._waiters.discard(fut)

    async def sleep(self, dt: float) -> None:
        """Sleep ``dt`` emulated seconds from now."""
        await self.sleep_until(self.now() + dt)


def _wake(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)
