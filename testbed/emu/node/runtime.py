"""The node runtime: one process per radio node (home, relay or UAV).

It owns the node's emulated clock, radio, OLSR-style routing, routed network layer and the
services that run over it (picture sharing, plan distribution, home status, background
traffic, and on UAVs the agent). The harness drives it only through the control channel
(``config``, ``state``, ``run``, ``observe``, ``report``, ``stop``); everything mission-related
travels over the emulated air.

The node API the services use: :meth:`Node.send` (routed, by name), :meth:`Node.routes`,
:meth:`Node.neighbours`, :attr:`Node.pos`, :attr:`Node.step`, :meth:`Node.emit` (log).
"""

from __future__ import annotations

import asyncio
import logging
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from testbed.emu.control import AsyncControl, ControlClosed
from testbed.emu.eventlog import EventLog
from testbed.emu.node.radio import Radio
from testbed.emu.wallclock import EmuClock
from testbed.model import topology
from testbed.net import frames
from testbed.net.middleware import Scheduler
from testbed.net.packets import DEFAULT_TTL, Packet, PacketError, Proto, TrafficClass, decode
from testbed.net.routing import OlsrState

logger = logging.getLogger(__name__)

BURST_FRAMES = 2  # frames the transmit scheduler may send ahead of its pacing schedule

Handler = Callable[[str, Packet], None]


@dataclass(frozen=True)
class NodeConfig:
    """What the harness tells a node in its first control message."""

    name: str
    ids: dict[str, int]
    key: bytes
    broker: tuple[str, int]
    bind: tuple[str, int]
    run_dir: Path
    isolation: str
    strategy: str
    agents: bool  # False: UAVs are moved along given paths, no reasoning

    @classmethod
    def from_message(cls, msg: dict[str, Any]) -> "NodeConfig":
        return cls(
            name=msg["name"],
            ids={k: int(v) for k, v in msg["ids"].items()},
            key=bytes.fromhex(msg["key"]),
            broker=(msg["broker"][0], int(msg["broker"][1])),
            bind=(msg["bind"][0], int(msg["bind"][1])),
            run_dir=Path(msg["run_dir"]),
            isolation=msg["isolation"],
            strategy=msg.get("strategy", "aware"),
            agents=bool(msg.get("agents", True)),
        )


class Node:
    def __init__(self, config: NodeConfig, control: AsyncControl, topo: topology.Topology | None = None) -> None:
        self.config, self.control = config, control
        self.name = config.name
        self.topo = topo if topo is not None else topology.load(config.run_dir / "topology.yaml")
        self.ids = config.ids
        self.names = {v: k for k, v in config.ids.items()}
        self.id = self.ids[self.name]
        self.role = (
            "home" if self.name == self.topo.home.name else "uav" if self.name in self.topo.uav_names else "relay"
        )
        self.clock = EmuClock(self.topo.clock.time_scale)
        self.step = 0
        self.up = True
        self.pos: tuple[int, int] = self.topo.fixed_positions.get(self.name) or self.topo.uav_starts[self.name]
        self.log = EventLog(config.run_dir / "nodes" / f"{self.name}.jsonl", self.name)
        self.scheduler = self._new_scheduler()
        self.radio = Radio(self.id, config.key, config.broker, self.clock, self.scheduler, self._on_frame)
        self.routing = self._new_routing()
        self.counters: Counter[str] = Counter()
        self.handlers: dict[Proto, Handler] = {}
        self.services: list[Any] = []
        self._tasks: list[asyncio.Task] = []

    def _new_scheduler(self) -> Scheduler:
        radio = self.topo.radio
        # Two frames of slack absorb late timer wake-ups (see Scheduler) without letting the
        # node run ahead of the broker's rate by more than two frames.
        return Scheduler(
            radio.bandwidth_kbps,
            int(radio.queue_kb * 1000),
            self.topo.middleware.mission_aware,
            burst_bytes=BURST_FRAMES * frames.MAX_FRAME,
        )

    def _drop_queue(self) -> None:
        """A failed radio loses what it had queued; its counters carry on."""
        fresh = self._new_scheduler()
        fresh.stats = self.scheduler.stats
        fresh.mission_window = self.scheduler.mission_window
        self.scheduler = self.radio.scheduler = fresh
        self.radio.reschedule()

    def _new_routing(self) -> OlsrState:
        r = self.topo.routing
        return OlsrState(self.name, r.hello_interval, r.tc_interval, r.hold_factor, ids=self.ids)

    # -- the node API ------------------------------------------------------------------
    def emit(self, event: str, **fields: Any) -> None:
        self.log.emit(event, t=self.clock.now(), step=self.step, **fields)

    def routes(self) -> dict[str, str]:
        """Destination -> next hop, from this node's own link-state table."""
        return self.routing.routes(self.clock.now()) if self.up else {}

    def hops(self) -> dict[str, int]:
        """Destination -> number of hops on this node's route (itself excluded)."""
        return self.routing.hop_counts(self.clock.now()) if self.up else {}

    def neighbours(self) -> set[str]:
        return set(self.routing.neighbours(self.clock.now())) if self.up else set()

    def reachable(self) -> frozenset[str]:
        return frozenset(self.routes())

    def on(self, proto: Proto, handler: Handler) -> None:
        self.handlers[proto] = handler

    def send(self, dst: str, proto: Proto, body: bytes, tclass: TrafficClass, flow: str | None = None) -> bool:
        """Send a packet to ``dst`` over the routed network; False if there is no route or no room."""
        if not self.up:
            return False
        nxt = self.routes().get(dst)
        if nxt is None:
            self.counters["no_route"] += 1
            return False
        packet = Packet(self.id, self.ids[dst], DEFAULT_TTL, tclass, proto, body)
        return self.radio.send(frames.Kind.DATA, self.ids[nxt], packet.encode(), tclass, flow=flow)

    # -- frames from the air -------------------------------------------------------------
    def _on_frame(self, frame: frames.Frame) -> None:
        if not self.up:
            return
        src = self.names.get(frame.src)
        if src is None:
            self.counters["unknown_src"] += 1
            return
        now = self.clock.now()
        if frame.kind == frames.Kind.HELLO:
            try:
                self.routing.on_hello(src, frame.payload, now)
            except ValueError:
                self.counters["bad_hello"] += 1
        elif frame.kind == frames.Kind.TC:
            try:
                forward = self.routing.on_tc(src, frame.payload, now)
            except ValueError:
                self.counters["bad_tc"] += 1
                return
            if forward:
                self.radio.send(frames.Kind.TC, frames.BROADCAST, frame.payload, TrafficClass.CONTROL)
        elif frame.kind == frames.Kind.DATA:
            self._on_packet(frame)

    def _on_packet(self, frame: frames.Frame) -> None:
        try:
            packet = decode(frame.payload)
        except PacketError:
            self.counters["bad_packet"] += 1
            return
        if packet.dst == self.id:
            handler = self.handlers.get(packet.proto)
            origin = self.names.get(packet.origin)
            if handler is not None and origin is not None:
                handler(origin, packet)
            return
        if packet.ttl <= 1 or packet.dst not in self.names:
            self.counters["ttl_expired"] += 1
            return
        nxt = self.routes().get(self.names[packet.dst])
        if nxt is None:
            self.counters["forward_no_route"] += 1
            return
        self.counters["forwarded"] += 1
        self.radio.send(frames.Kind.DATA, self.ids[nxt], packet.hop().encode(), packet.tclass)

    # -- periodic work -------------------------------------------------------------------
    def _send_hello(self) -> None:
        payload = self.routing.make_hello(self.clock.now(), self.pos)
        self.radio.send(frames.Kind.HELLO, frames.BROADCAST, payload, TrafficClass.CONTROL)

    def _send_tc(self) -> None:
        payload = self.routing.make_tc(self.clock.now())
        if payload is not None:
            self.radio.send(frames.Kind.TC, frames.BROADCAST, payload, TrafficClass.CONTROL)

    async def _hello_loop(self) -> None:
        interval = self.topo.routing.hello_interval
        while True:
            if self.up:
                self._send_hello()
            await self.clock.sleep(interval)

    async def _tc_loop(self) -> None:
        interval = self.topo.routing.tc_interval
        await self.clock.sleep(interval / 2)  # desynchronise TC from HELLO
        while True:
            if self.up:
                self._send_tc()
            await self.clock.sleep(interval)

    async def _watch_loop(self) -> None:
        """Log link, MPR and route changes; a changed neighbourhood triggers a TC at once.

        Triggered TCs (as OLSR allows) spread a UAV's new links in one flood instead of up to
        one ``tc_interval`` later, so routes converge early in each data phase.
        """
        while True:
            await self.clock.sleep(self.topo.routing.hello_interval / 2)
            if self.up:
                changes = self.routing.pop_changes(self.clock.now())
                for change in changes:
                    self.log.emit(change.event, t=change.t, step=self.step, **change.fields)
                if any(c.event in ("link_up", "link_down") for c in changes):
                    self._send_tc()

    # -- control channel -----------------------------------------------------------------
    async def serve(self) -> None:
        addr = await self.radio.open(self.config.bind)
        from testbed.emu.node.services import install_services  # after the radio: services may send

        self.services = install_services(self)
        self.emit("start", role=self.role, isolation=self.config.isolation, addr=list(addr))
        await self.control.send({"op": "ready", "addr": list(addr)})
        self.radio.start()
        loops = [self._hello_loop(), self._tc_loop(), self._watch_loop()]
        loops += [s.loop() for s in self.services if hasattr(s, "loop")]
        self._tasks = [asyncio.create_task(c) for c in loops]
        try:
            while True:
                msg = await self.control.recv()
                reply = await self._control(msg)
                if reply is not None:
                    await self.control.send(reply)
                if msg.get("op") == "stop":
                    break
        except ControlClosed:
            pass
        finally:
            for t in self._tasks:
                t.cancel()
            self.emit("stop")
            self.radio.close()
            self.log.close()

    async def _control(self, msg: dict[str, Any]) -> dict[str, Any] | None:
        op = msg.get("op")
        if op == "state":
            self._set_state(int(msg["step"]), msg.get("pos"), bool(msg.get("up", True)))
            for s in self.services:
                if hasattr(s, "on_step"):
                    s.on_step(self.step)
            return {"op": "stated", "step": self.step} if msg.get("ack") else None
        if op == "run":
            self.clock.run(float(msg["t0"]), float(msg["t1"]))
            return None
        if op == "sync":  # lockstep barrier: the whole data phase has run here
            await self.clock.sleep_until(self.clock.end)
            return {"op": "synced", "t": self.clock.now()}
        if op == "observe":
            for s in self.services:
                if hasattr(s, "decide"):
                    return await s.decide(int(msg["step"]))
            return {"op": "action", "step": msg["step"], "move": None}
        if op == "plan":
            for s in self.services:
                if hasattr(s, "make_plan"):
                    return await s.make_plan(msg)
            return {"op": "error", "message": f"{self.name} is not home"}
        if op == "report":
            report: dict[str, Any] = {
                "op": "report",
                "node": self.name,
                "step": self.step,
                "routes": self.routes(),
                "radio": dict(self.radio.counters),
                "node_counters": dict(self.counters),
                "scheduler": self.scheduler.stats.as_dict(),
            }
            for s in self.services:
                if hasattr(s, "report"):
                    report.update(s.report())
            return report
        if op == "stop":
            return {"op": "stopped"}
        return {"op": "error", "message": f"unknown control op {op!r}"}

    def _set_state(self, step: int, pos: list[int] | None, up: bool) -> None:
        self.step = step
        if pos is not None:
            new = (int(pos[0]), int(pos[1]))
            moved = new != self.pos
            if moved or step == 0:
                self.emit("position", pos=list(new))
            self.pos = new
            if moved and self.up:
                self._send_hello()  # queued now, first out when the data phase starts
        if up != self.up:
            self.emit("fault", kind="recover" if up else "fail")
            if not up:
                # A failed radio forgets its link state and its queue; stored pictures survive.
                self.routing = self._new_routing()
                self._drop_queue()
            self.up = up
            self.radio.enabled = up

