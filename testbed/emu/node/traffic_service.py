"""Background constant-bit-rate flows (``traffic:``) that start or end at this node."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from testbed.emu.node.service import Service
from testbed.emu.timeline import Event
from testbed.net.packets import Packet, Proto, TrafficClass
from testbed.net.traffic import CbrSink, CbrSource, PacketError

if TYPE_CHECKING:
    from testbed.emu.node.runtime import Node

IDLE_S = 0.5  # emulated seconds between checks while no flow of this node is active


class TrafficService(Service):
    def __init__(self, node: "Node") -> None:
        self.node = node
        self.flows = [f for f in node.topo.traffic if f.from_ == node.name]
        self.sources = {f.name: CbrSource(f.name, f.kbps, active=False) for f in self.flows}
        self.sinks = {f.name: CbrSink(f.name) for f in node.topo.traffic if f.to == node.name}
        self._timer: Event | None = None
        node.on(Proto.TRAFFIC, self._on_packet)

    def on_step(self, step: int) -> None:
        now = self.node.now()
        for f in self.flows:
            active = step >= f.start_step and (f.stop_step is None or step < f.stop_step)
            self.sources[f.name].set_active(active, now)
        if self.flows:
            self._arm()

    def start(self) -> None:
        if self.flows:
            self._arm()

    def _arm(self) -> None:
        """One timer, at the next packet due (or a while from now, if every flow is idle)."""
        if self._timer is not None:
            self._timer.cancel()
        now = self.node.now()
        due = [d for s in self.sources.values() if (d := s.next_departure()) is not None]
        self._timer = self.node.timeline.call_at(max(min(due), now) if due else now + IDLE_S, self._tick)

    def _tick(self) -> None:
        self._timer = None
        node = self.node
        if node.up:
            now = node.now()
            for f in self.flows:
                for packet in self.sources[f.name].poll(now):
                    node.send(f.to, Proto.TRAFFIC, packet, TrafficClass.BACKGROUND, flow=f.name)
        self._arm()

    def _on_packet(self, origin: str, packet: Packet) -> None:
        try:
            from testbed.net.traffic import decode_packet

            flow = decode_packet(packet.body).flow
        except PacketError:
            self.node.counters["bad_traffic"] += 1
            return
        sink = self.sinks.get(flow)
        if sink is not None:
            sink.on_packet(packet.body, self.node.now(), self.node.step)

    def report(self) -> dict[str, Any]:
        if not self.sources and not self.sinks:
            return {}
        return {
            "traffic": {
                "sent": {n: {"packets": s.sent_packets, "bytes": s.sent_bytes} for n, s in self.sources.items()},
                "received": {n: s.figures() for n, s in self.sinks.items()},
            }
        }
