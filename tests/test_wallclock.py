"""The emulated clock: runs only between run(t0, t1) and its automatic freeze."""

from __future__ import annotations

import asyncio
import time

import pytest

from testbed.emu.wallclock import WallClock


def arun(coro):
    return asyncio.run(asyncio.wait_for(coro, timeout=20))


def test_frozen_at_start_and_validation():
    c = WallClock(10.0)
    assert c.now() == 0.0 and not c.running
    assert c.wall_seconds(5.0) == 0.5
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
        await c.sleep_until(1.0)
        assert 1.0 <= c.now() <= 2.0
        await c.sleep_until(2.0)
        assert c.now() == 2.0
        await asyncio.sleep(0.02)  # let the automatic freeze run
        assert not c.running and c.now() == 2.0
        time.sleep(0.02)
        assert c.now() == 2.0  # frozen: wall time passes, emulated time does not
        assert changes[0] is True and changes[-1] is False

    arun(main())


def test_sleepers_wait_through_frozen_periods_and_wake_on_start():
    async def main():
        c = WallClock(100.0)
        c.run(0.0, 0.5)
        order = []

        async def sleeper(t):
            await c.sleep_until(t)
            order.append((t, c.now()))

        tasks = [asyncio.create_task(sleeper(t)) for t in (0.2, 1.0, 3.0)]
        await asyncio.sleep(0.05)  # 5 emulated seconds of wall time: the run is long over
        assert [t for t, _ in order] == [0.2]
        assert c.now() == 0.5
        c.run(0.5, 2.0)
        await asyncio.sleep(0.05)
        assert [t for t, _ in order] == [0.2, 1.0]
        assert not tasks[2].done()
        c.run(2.0, 10.0)
        await tasks[2]
        for target, seen in order:
            assert seen >= target
        c.freeze()

    arun(main())


def test_freeze_stops_time_and_sleep_relative():
    async def main():
        c = WallClock(100.0)
        c.run(0.0, 100.0)
        await c.sleep(0.5)
        c.freeze()
        frozen = c.now()
        assert 0.5 <= frozen < 100.0 and not c.running
        await asyncio.sleep(0.02)
        assert c.now() == frozen
        waiter = asyncio.create_task(c.sleep(0.1))
        await asyncio.sleep(0.02)
        assert not waiter.done()
        c.run(frozen, frozen + 1.0)
        await waiter
        assert c.now() >= frozen + 0.1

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
        assert len(calls) == 2
        c.remove_listener(cb)
        c.run(c.now(), c.now())  # an empty run does not start the clock
        assert not c.running and len(calls) == 2

    arun(main())
