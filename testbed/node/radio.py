"""A node's radio: its UDP socket towards the broker, behind the transmit scheduler.

Everything a node sends goes through :class:`~testbed.middleware.Scheduler` (traffic classes,
pacing at ``bandwidth_kbps`` of emulated time), then out as an authenticated frame to the
broker, which is the only peer the socket ever talks to; datagrams from anyone else are
dropped and counted.
"""

from __future__ import annotations

import asyncio
import logging
from collections import Counter
from typing import Callable

from testbed import frames
from testbed.emuclock import EmuClock
from testbed.middleware import Scheduler, TrafficClass

logger = logging.getLogger(__name__)

Receiver = Callable[[frames.Frame], None]


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, radio: "Radio") -> None:
        self.radio = radio

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self.radio._datagram(data, addr)

    def error_received(self, exc: Exception) -> None:  # ICMP errors on UDP: the broker is gone or busy
        self.radio.counters["send_errors"] += 1


class Radio:
    """Sends frames paced by the scheduler; hands received frames to ``on_frame``."""

    def __init__(
        self,
        node_id: int,
        key: bytes,
        broker: tuple[str, int],
        clock: EmuClock,
        scheduler: Scheduler,
        on_frame: Receiver,
    ) -> None:
        self.node_id, self.key, self.broker = node_id, key, (broker[0], int(broker[1]))
        self.clock, self.scheduler, self.on_frame = clock, scheduler, on_frame
        self.counters: Counter[str] = Counter()
        self.transport: asyncio.DatagramTransport | None = None
        self.enabled = True
        self._seq = 0
        self._wake = asyncio.Event()

    async def open(self, bind: tuple[str, int]) -> tuple[str, int]:
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(lambda: _Protocol(self), local_addr=bind)
        return self.transport.get_extra_info("sockname")[:2]

    # -- sending ----------------------------------------------------------------------
    def send(self, kind: frames.Kind, dst: int, payload: bytes, tclass: TrafficClass, flow: str | None = None) -> bool:
        """Queue a frame for transmission; False when the scheduler dropped it (queue full)."""
        if not self.enabled:
            return False
        # Frames are sealed when they leave the scheduler, so that sequence numbers follow
        # transmission order (the broker rejects non-increasing ones as replays).
        item = (int(kind), dst, payload)
        accepted = self.scheduler.enqueue(item, tclass, flow=flow, size=len(payload) + frames.MIN_FRAME)
        self._wake.set()
        return accepted

    async def transmit_loop(self) -> None:
        """Drain the scheduler at its pace, in emulated time."""
        while True:
            now = self.clock.now()
            item = self.scheduler.dequeue(now) if self.clock.running else None
            if item is not None:
                kind, dst, payload = item
                self._seq += 1
                data = frames.encode(frames.Frame(frames.Kind(kind), self.node_id, dst, self._seq, payload), self.key)
                if self.transport is not None and self.enabled:
                    self.transport.sendto(data, self.broker)
                    self.counters["frames_sent"] += 1
                    self.counters["bytes_sent"] += len(data)
                continue
            departure = self.scheduler.next_departure(now) if self.clock.running else None
            self._wake.clear()
            if departure is None:
                await self._wake_or(self.clock.wait_change())
            else:
                await self._wake_or(self.clock.sleep_until(departure))

    async def _wake_or(self, coro) -> None:
        waiter = asyncio.ensure_future(coro)
        woke = asyncio.ensure_future(self._wake.wait())
        try:
            await asyncio.wait({waiter, woke}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            waiter.cancel()
            woke.cancel()

    # -- receiving --------------------------------------------------------------------
    def _datagram(self, data: bytes, addr: tuple) -> None:
        if (addr[0], addr[1]) != self.broker:
            self.counters["dropped_foreign"] += 1
            return
        if not self.enabled:
            self.counters["dropped_down"] += 1
            return
        try:
            frame = frames.decode(data, None)
        except frames.FrameError as err:
            self.counters[f"dropped_{err.reason}"] += 1
            return
        self.counters["frames_received"] += 1
        self.counters["bytes_received"] += len(data)
        try:
            self.on_frame(frame)
        except Exception:  # a bug in one handler must not take the radio down
            logger.exception("frame handler failed")
            self.counters["handler_errors"] += 1

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
