"""Plan exchange between UAVs in contact: each tells every UAV it reaches its current plan.

A UAV's agent replans on its own; this service sends the plan it flies now (with the
explanation it rests on, :class:`agent.teammates.HeardPlan`) as a routed packet of the
mission traffic class to every UAV its routing table reaches, over any number of hops,
every ``RESEND_INTERVAL_S`` until that UAV acknowledges this version, and logs
``plan_shared`` then. A plan that arrives is handed to the agent before its next decision
(the agent logs ``plan_heard``). The sender is the packet's origin: a plan that claims
another sender is dropped. ``replanning: isolated`` switches the service off.
"""

from __future__ import annotations

import json
import logging
import struct
import zlib
from typing import TYPE_CHECKING, Any

from agent.teammates import HeardPlan
from testbed.emu.node.service import Service
from testbed.net.packets import Packet, Proto, TrafficClass

if TYPE_CHECKING:
    from testbed.emu.node.agent_service import AgentService
    from testbed.emu.node.runtime import Node

logger = logging.getLogger(__name__)

VERSION = struct.Struct("!I")
RESEND_INTERVAL_S = 0.4  # on the HELLO grid, as home's plan and status rounds
MAX_BODY = 1100  # one frame; a plan and its explanation compress far below it


def encode(version: int, plan: HeardPlan) -> bytes:
    data = plan.to_json()
    body = zlib.compress(json.dumps(data, separators=(",", ":")).encode())
    if len(body) + VERSION.size > MAX_BODY:  # an explanation too long to carry: the plan alone
        data["explanation"] = []
        body = zlib.compress(json.dumps(data, separators=(",", ":")).encode())
    return VERSION.pack(version) + body


def decode(body: bytes) -> tuple[int, HeardPlan]:
    """Raises ValueError on anything that is not a plan."""
    if len(body) < VERSION.size:
        raise ValueError("short plan")
    try:
        data = json.loads(zlib.decompress(body[VERSION.size:]))
    except (zlib.error, json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"corrupt plan: {err}") from None
    if not isinstance(data, dict):
        raise ValueError("not a plan")
    return VERSION.unpack_from(body)[0], HeardPlan.from_json(data)


class PlanExchangeService(Service):
    def __init__(self, node: "Node", agent: "AgentService") -> None:
        self.node, self.agent = node, agent
        self.enabled = node.config.replanning != "isolated"
        self.version = 0
        self._plan: HeardPlan | None = None
        self._body = b""
        self.acked: set[str] = set()
        self.counters = {"sent": 0, "received": 0, "rejected": 0}
        node.on(Proto.TEAM_PLAN, self._on_plan)
        node.on(Proto.TEAM_PLAN_ACK, self._on_ack)

    def start(self) -> None:
        if self.enabled:
            self.node.timeline.every(RESEND_INTERVAL_S, self._tick, first=0.0)

    def _tick(self) -> None:
        agent = self.agent.agent
        if not self.node.up or agent is None:
            return
        plan = agent.shared_plan()
        if plan is None:
            return
        if plan != self._plan:
            self.version += 1
            self._plan, self._body, self.acked = plan, encode(self.version, plan), set()
        peers = (self.node.reachable() & set(self.node.topo.uav_names)) - {self.node.name} - self.acked
        for peer in sorted(peers):
            self.node.send(peer, Proto.TEAM_PLAN, self._body, TrafficClass.MISSION)
            self.counters["sent"] += 1

    def _on_plan(self, origin: str, packet: Packet) -> None:
        if not self.enabled or origin not in self.node.topo.uav_names:
            return
        try:
            version, plan = decode(packet.body)
        except ValueError as err:
            self.counters["rejected"] += 1
            logger.debug("team plan rejected: %s", err)
            return
        if plan.sender != origin:
            self.counters["rejected"] += 1
            return
        self.counters["received"] += 1
        self.node.send(origin, Proto.TEAM_PLAN_ACK, VERSION.pack(version), TrafficClass.MISSION)
        self.agent.heard.append(plan)

    def _on_ack(self, origin: str, packet: Packet) -> None:
        if len(packet.body) < VERSION.size or VERSION.unpack_from(packet.body)[0] != self.version:
            return
        if origin not in self.acked:
            self.acked.add(origin)
            self.node.emit("plan_shared", to=origin)

    def report(self) -> dict[str, Any]:
        return {"team_plans": dict(self.counters)} if self.enabled else {}
