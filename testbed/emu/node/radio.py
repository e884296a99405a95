"""A node's radio: its UDP socket towards the broker, behind the transmit scheduler.

Everything a node sends goes through :class:`~testbed.net.middleware.Scheduler` (traffic
classes, pacing at ``bandwidth_kbps`` of emulated time) and leaves at its departure instant
on the node's timeline, as an authenticated frame stamped with that instant, to the broker:
the only peer the socket talks to (datagrams from anyone else are dropped and counted).
What the broker delivers arrives stamped with its emulated arrival time and is handed to
``on_frame`` as an event at that time. In lockstep the node's timeline runs only as far as
the broker grants (:class:`testbed.emu.lockstep.Follower`); in realtime a wall-clock pump
drives it (:class:`RealtimePump`).
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections import Counter
from typing import Callable

from testbed.emu import lockstep, udp
from testbed.emu.timeline import Event, Timeline
from testbed.emu.wallclock import WallClock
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


class RealtimePump:
    """Realtime: runs a timeline as the wall clock reaches its events."""

    def __init__(self, timeline: Timeline, clock: WallClock) -> None:
        self.timeline, self.clock = timeline, clock
        self._timer: asyncio.TimerHandle | None = None
        clock.add_listener(self.pump)

    def pump(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self.timeline.run_until(math.nextafter(self.clock.now(), math.inf))
        nxt = self.timeline.next_time()
        when = self.clock.wall_deadline(nxt) if math.isfinite(nxt) else None
        if when is not None:
            self._timer = asyncio.get_running_loop().call_at(when, self.pump)

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        self.clock.remove_listener(self.pump)


class Radio:
    """Sends frames paced by the scheduler; hands received frames to ``on_frame``."""

    def __init__(
        self,
        node_id: int,
        key: bytes,
        broker: tuple[str, int],
        timeline: Timeline,
        scheduler: Scheduler,
        on_frame: Receiver,
        pump: RealtimePump | None = None,
        step_seconds: float = 5.0,
    ) -> None:
        self.node_id, self.key, self.broker = node_id, key, (broker[0], int(broker[1]))
        self.timeline, self.scheduler, self.on_frame = timeline, scheduler, on_frame
        self.pump = pump  # None: lockstep
        self.follower = None if pump is not None else lockstep.Follower(self._run_window, self._done_frame, self._transmit)
        self.counters: Counter[str] = Counter()
        # What the radio's airtime went to: traffic name -> [frames, wire bytes] sent (a
        # relay's floods and forwarding next to its own; Node.report).
        self.airtime: dict[str, list[int]] = {}
        # The same wire bytes by mission step (index: the step of the emulated time they left
        # at), to see what a relay carried while a picture crossed it.
        self.airtime_steps: dict[str, list[int]] = {}
        self.step_seconds = step_seconds
        self.transport: asyncio.DatagramTransport | None = None
        self.enabled = True
        self._seq = 0
        self._departure: Event | None = None

    async def open(self, bind: tuple[str, int]) -> tuple[str, int]:
        loop = asyncio.get_running_loop()
        sock = udp.bound_socket(bind[0], bind[1])
        self.transport, _ = await loop.create_datagram_endpoint(lambda: _Protocol(self), sock=sock)
        return self.transport.get_extra_info("sockname")[:2]

    # -- sending ----------------------------------------------------------------------
    def send(self, kind: frames.Kind, dst: int, payload: bytes, tclass: TrafficClass, flow: str | None = None,
             what: str = "other") -> bool:
        """Queue a frame for transmission; False when the scheduler dropped it (queue full).
        ``what`` names the traffic in :attr:`airtime` (``hello``, ``tc_relayed``, ...)."""
        if not self.enabled:
            return False
        # Queued with sequence number 0 and time 0, so the scheduler paces the exact wire
        # size; sealed again when it leaves, so that sequence numbers follow transmission
        # order and the stamp is its departure.
        draft = frames.encode(frames.Frame(kind, self.node_id, dst, 0, payload), self.key)
        accepted = self.scheduler.enqueue(draft, tclass, flow=flow, now=self.timeline.now, tag=what)
        self.reschedule()
        return accepted

    def reschedule(self) -> None:
        """(Re)arm the departure event for the scheduler's next frame (its policy, its queue
        or the clock changed); a frame of a higher class may leave before the one waited for."""
        departure = self.scheduler.next_departure(self.timeline.now)
        current = self._departure
        if current is not None and not current.cancelled:
            if departure is not None and departure >= current.t:
                return
            current.cancel()
        self._departure = self.timeline.call_at(departure, self._depart) if departure is not None else None

    def _depart(self) -> None:
        self._departure = None
        now = self.timeline.now
        step = max(int(now // self.step_seconds), 0)  # of every frame that leaves now
        while (out := self.scheduler.dequeue_tagged(now)) is not None:
            draft, what = out
            if self.transport is not None and self.enabled:  # as _emit counts what leaves
                figures = self.airtime.get(what)
                if figures is None:
                    figures = self.airtime[what] = [0, 0]
                figures[0] += 1
                figures[1] += len(draft)
                by_step = self.airtime_steps.get(what)
                if by_step is None:
                    by_step = self.airtime_steps[what] = []
                if len(by_step) <= step:
                    by_step.extend([0] * (step + 1 - len(by_step)))
                by_step[step] += len(draft)
            f = frames.decode(draft, None)
            self._emit(frames.Frame(f.kind, f.src, f.dst, self._next_seq(), f.payload, now))
        self.reschedule()

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _emit(self, frame: frames.Frame) -> None:
        """A frame leaves: in lockstep it goes with the window's bundle, in realtime at once."""
        data = frames.encode(frame, self.key)
        if self.transport is None or not self.enabled:
            return
        self.counters["frames_sent"] += 1
        self.counters["bytes_sent"] += len(data)
        if self.follower is not None:
            self.follower.sent(data)
        else:
            self.transport.sendto(data, self.broker)

    # -- lockstep ---------------------------------------------------------------------
    def _run_window(self, horizon: float, deliveries: list[lockstep.Deliver]) -> float:
        call_at, receive = self.timeline.call_at, self._receive
        for d in deliveries:
            call_at(d.t, receive, d.frame)
        self.timeline.run_until(horizon)
        return self.timeline.next_time()

    def _done_frame(self, window: int, sent: int, next_t: float) -> bytes:
        payload = lockstep.encode_done(window, sent, next_t)
        # Numbered by its window, not from the air frames' sequence: how many windows a node
        # took part in must not shift the numbers its frames' losses are drawn from.
        frame = frames.Frame(frames.Kind.SYNC, self.node_id, frames.BROADCAST, window & 0xFFFFFFFF, payload,
                             self.timeline.now)
        return frames.encode(frame, self.key)

    def _transmit(self, datagrams: list[bytes]) -> None:
        if self.transport is not None:
            for data in datagrams:
                self.transport.sendto(data, self.broker)

    # -- receiving --------------------------------------------------------------------
    def _datagram(self, data: bytes, addr: tuple) -> None:
        if (addr[0], addr[1]) != self.broker:
            self.counters["dropped_foreign"] += 1
            return
        try:
            if self.follower is not None:
                self.follower.datagram(data)
                return
            records = lockstep.decode_broker(data)
        except lockstep.ProtocolError:
            self.counters["dropped_malformed"] += 1
            return
        if self.pump is not None:
            self.pump.pump()  # what was due before this arrival runs first
            for msg in records:
                if isinstance(msg, lockstep.Deliver):
                    self.timeline.call_at(self.timeline.now, self._receive, msg.frame)
            self.pump.pump()

    def _receive(self, data: bytes) -> None:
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
        if self.pump is not None:
            self.pump.close()
        if self.transport is not None:
            self.transport.close()
