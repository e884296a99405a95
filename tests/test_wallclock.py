"""The wall clock of realtime runs: it runs only between run(t0, t1) and its automatic freeze,
and a timeline pumped by it carries out events as the clock reaches them, never while frozen."""

from __future__ import annotations

import asyncio
import time

import pytest

from testbed.emu.node.radio import RealtimePump
from testbed.emu.timeline import Timeline
from testbed.emu.wallclock import WallClock


def arun(coro):
    return asyncio.run(asyncio.wait_for(coro, timeout=20))


def test_frozen_at_start_and_validation():
    c = WallClock(10.0)
    assert c.now() == 0.0 and not c.running
    assert c.wall_deadline(1.0) is None
    assert c.wall_deadline(0.0) is not None
    with pytest.raises(ValueError):
        WallClock(0)

    async def bad():
        c.run(2.0, 1.0)

    with pytest.raises(ValueError):
        arun(bad())


def test_run_then_freezes_exactly_at_t1():
    async def main():
        c = WallClock(200.0)
        changes = []
        c.add_listener(lambda: changes.append(c.running))
        c.run(0.0, 2.0)
        assert c.running
        await asyncio.sleep(0.05)  # 10 emulated seconds of wall time: the run is over
        assert not c.running and c.now() == 2.0
        time.sleep(0.02)
        assert c.now() == 2.0  # frozen: wall time passes, emulated time does not
        assert changes == [True, False]

    arun(main())


def test_wall_deadline_and_listeners():
    async def main():
        c = WallClock(10.0)
        calls = []
        cb = lambda: calls.append(c.now())  # noqa: E731
        c.add_listener(cb)
        before = time.monotonic()
        c.run(5.0, 6.0)
        after = time.monotonic()
        d = c.wall_deadline(5.5)
        assert d is not None and before + 0.05 <= d <= after + 0.05
        assert c.wall_deadline(6.5) is None  # beyond the end of this run
        c.freeze()
        assert len(calls) == 2 and not c.running
        c.remove_listener(cb)
        c.run(c.now(), c.now())  # an empty run does not start the clock
        assert not c.running and len(calls) == 2

    arun(main())


def test_a_pumped_timeline_runs_events_as_the_clock_reaches_them_and_never_while_frozen():
    async def main():
        c = WallClock(100.0)
        tl = Timeline()
        seen: list[tuple[float, float]] = []
        for t in (0.5, 1.0, 3.0):
            tl.call_at(t, lambda t=t: seen.append((t, c.now())))
        pump = RealtimePump(tl, c)
        c.run(0.0, 2.0)
        await asyncio.sleep(0.1)  # 10 emulated seconds: the run (to 2.0) is long over
        assert [t for t, _ in seen] == [0.5, 1.0]
        assert all(now >= t for t, now in seen)  # never early
        c.run(2.0, 10.0)
        await asyncio.sleep(0.1)
        assert [t for t, _ in seen] == [0.5, 1.0, 3.0]
        pump.close()
        c.freeze()

    arun(main())
