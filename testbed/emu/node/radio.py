"""A node's radio: its UDP socket towards the broker, behind the transmit scheduler.

Everything a node sends goes through :class:`~testbed.net.middleware.Scheduler` (traffic classes,
pacing at ``bandwidth_kbps`` of emulated time), then out as an authenticated frame to the
broker, which is the only peer the socket ever talks to; datagrams from anyone else are
dropped and counted.
"""

from __future__ import annotations

import asyncio
import logging
from collections import Counter
from typing import Callable

from testbed.emu import udp
from testbed.emu.wallclock import EmuClock
from testbed.net import frames
from testbed.net.middleware import Scheduler, TrafficClass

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
        self._loop: asyncio.AbstractEventLoop | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._armed_for = float("inf")  # the emulated departure time the timer is set for

    async def open(self, bind: tuple[str, int]) -> tuple[str, int]:
        loop = asyncio.get_running_loop()
        sock = udp.bound_socket(bind[0], bind[1])
        self.transport, _ = await loop.create_datagram_endpoint(lambda: _Protocol(self), sock=sock)
        return self.transport.get_extra_info("sockname")[:2]

    # -- sending ----------------------------------------------------------------------
    def send(self, kind: frames.Kind, dst: int, payload: bytes, tclass: TrafficClass, flow: str | None = None) -> bool:
        """Queue a frame for transmission; False when the scheduler dropped it (queue full)."""
        if not self.enabled:
            return False
        # Queued with sequence number 0, so the scheduler paces the exact wire size; sealed
        # again when it leaves, so that sequence numbers follow transmission order (the
        # broker rejects non-increasing ones as replays).
        draft = frames.encode(frames.Frame(kind, self.node_id, dst, 0, payload), self.key)
        accepted = self.scheduler.enqueue(draft, tclass, flow=flow, now=self.clock.now())
        self._kick()
        return accepted

    # The transmitter is event driven: one timer for the next departure, re-armed when a
    # frame is queued and whenever the emulated clock starts or freezes (no polling loop).
    def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self.clock.add_listener(self.reschedule)

    def _kick(self) -> None:
        if self._timer is None:
            self._arm()
            return
        # A frame of a higher class may leave before the one the timer waits for (e.g. a
        # picture chunk queued behind throttled background): wake up earlier for it.
        departure = self.scheduler.next_departure(self.clock.now())
        if departure is not None and departure < self._armed_for:
            self.reschedule()

    def reschedule(self) -> None:
        """Recompute the next departure (the clock or the scheduler's policy changed)."""
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._arm()

    def _arm(self) -> None:
        if self._loop is None or not self.clock.running:
            return
        departure = self.scheduler.next_departure(self.clock.now())
        if departure is None:
            return
        wall = self.clock.wall_deadline(departure)
        if wall is not None:
            self._timer = self._loop.call_at(wall, self._fire)
            self._armed_for = departure

    def _fire(self) -> None:
        self._timer = None
        if not self.clock.running:
            return
        now = self.clock.now()
        while (draft := self.scheduler.dequeue(now)) is not None:
            self._seq += 1
            f = frames.decode(draft, None)
            data = frames.encode(frames.Frame(f.kind, f.src, f.dst, self._seq, f.payload), self.key)
            if self.transport is not None and self.enabled:
                self.transport.sendto(data, self.broker)
                self.counters["frames_sent"] += 1
                self.counters["bytes_sent"] += len(data)
        self._arm()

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
        if self._timer is not None:
            self._timer.cancel()
        if self.transport is not None:
            self.transport.close()
