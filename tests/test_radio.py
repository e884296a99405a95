"""The node's event-driven transmitter: one timer for the next departure, woken early when a
frame that may leave sooner is queued (a picture chunk behind throttled background)."""

from __future__ import annotations

import asyncio
import socket

from testbed.emu.node.radio import Radio
from testbed.emu.wallclock import EmuClock
from testbed.net import frames
from testbed.net.middleware import Scheduler, TrafficClass

KEY = b"k" * 32


async def _departures(throttled: bool) -> list[tuple[float, int]]:
    """(emulated time, payload size) of each frame the radio sends to a loopback 'broker'."""
    broker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    broker.bind(("127.0.0.1", 0))
    broker.setblocking(False)
    clock = EmuClock(1.0)  # emulated seconds = wall seconds
    sched = Scheduler(100.0, 100_000, True, background_share=0.1)  # 1250 B: 0.1 s of air
    sched.set_mission_window(throttled)
    got: list[tuple[float, int]] = []
    radio = Radio(1, KEY, broker.getsockname(), clock, sched, lambda f: None)
    try:
        await radio.open(("127.0.0.1", 0))
        radio.start()
        clock.run(0.0, 5.0)
        payload = bytes(1250 - frames.MIN_FRAME)
        for _ in range(3):  # background; throttled, one leaves now and the next after 1 s
            radio.send(frames.Kind.DATA, 2, payload, TrafficClass.BACKGROUND)
        await asyncio.sleep(0.2)
        radio.send(frames.Kind.DATA, 2, payload[:100], TrafficClass.MISSION)  # queued at t=0.2
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 1.5
        while loop.time() < deadline and len(got) < 3:
            try:
                data = await asyncio.wait_for(loop.sock_recv(broker, 2048), 0.1)
            except asyncio.TimeoutError:
                continue
            got.append((clock.now(), len(frames.decode(data, None).payload)))
    finally:
        radio.close()
        broker.close()
    return got


def test_a_mission_frame_does_not_wait_for_the_throttled_backgrounds_timer():
    got = asyncio.run(asyncio.wait_for(_departures(throttled=True), 10))
    sizes = [size for _, size in got]
    assert sizes[:2] == [1250 - frames.MIN_FRAME, 100], got  # background, then the mission frame
    t_mission = got[1][0]
    # It left when queued (t = 0.2), not when the timer set for the next background frame
    # (t = 1.0, a tenth of the rate) would have fired.
    assert 0.2 <= t_mission < 0.5, got
    assert got[2][0] >= 0.95, got  # the background that follows still keeps its share
