"""Mission plan distribution and home's published status, over the emulated network.

Home runs the mission planner when the harness asks (:class:`~testbed.emu.protocol.MakePlan`),
then sends the plan (zlib-compressed JSON, in fragments that fit a frame) to every other node
until each acknowledges it: relays need it for the mission-aware middleware, and a UAV that
missed its briefing (:class:`~testbed.emu.protocol.Brief`, before launch) gets it this way.
Home also publishes, every 0.4 emulated seconds, the list of pictures it has received to
every UAV it reaches: that is how an agent learns what home has ("home_received" in its
observations).
"""

from __future__ import annotations

import asyncio
import json
import logging
import struct
import zlib
from typing import TYPE_CHECKING, Any, Callable

from testbed.emu import protocol
from testbed.emu.node.service import Service
from testbed.net.packets import Packet, Proto, TrafficClass

if TYPE_CHECKING:
    from testbed.emu.node.runtime import Node

logger = logging.getLogger(__name__)

FRAGMENT = struct.Struct("!IHH")  # plan id, index, count
FRAGMENT_BYTES = 1100
# Emulated seconds between home's rounds of plan fragments (to nodes that have not
# acknowledged it) and status lists (to the UAVs it reaches); on the default HELLO grid, so
# that they share the lockstep windows of the nodes' other timers.
RESEND_INTERVAL_S = 0.4
# Home's status list goes to a UAV when it says something new to it (a picture stored, a
# new step, the UAV just came in reach) and otherwise every STATUS_REFRESH_S (a lost copy):
# on every RESEND_INTERVAL_S it cost each relay on the way a frame per UAV, 5 % of a 64
# kbit/s radio's airtime, for an agent that reads it once per step.
STATUS_REFRESH_S = 2.0


def fragments(plan_id: int, data: bytes) -> list[bytes]:
    pieces = [data[i : i + FRAGMENT_BYTES] for i in range(0, len(data), FRAGMENT_BYTES)] or [b""]
    return [FRAGMENT.pack(plan_id, i, len(pieces)) + p for i, p in enumerate(pieces)]


class PlanAssembler:
    """Collects plan fragments; ``add`` returns the plan once every fragment arrived."""

    def __init__(self) -> None:
        self.plan_id: int | None = None
        self.parts: dict[int, bytes] = {}
        self.done: set[int] = set()

    def add(self, body: bytes) -> tuple[int, dict[str, Any] | None]:
        if len(body) < FRAGMENT.size:
            raise ValueError("short plan fragment")
        plan_id, index, count = FRAGMENT.unpack_from(body)
        if plan_id in self.done:
            return plan_id, None
        if plan_id != self.plan_id:
            self.plan_id, self.parts = plan_id, {}
        if count == 0 or index >= count:
            raise ValueError("bad fragment index")
        self.parts[index] = body[FRAGMENT.size :]
        if len(self.parts) < count:
            return plan_id, None
        data = b"".join(self.parts[i] for i in range(count))
        self.done.add(plan_id)
        self.parts = {}
        try:
            return plan_id, json.loads(zlib.decompress(data))
        except (zlib.error, json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ValueError(f"corrupt plan: {err}") from None


class PlanService(Service):
    """On home: plan, distribute and publish status. Elsewhere: receive the plan."""

    def __init__(
        self,
        node: "Node",
        received_names: Callable[[], list[str]] = lambda: [],
        on_plan: Callable[[dict[str, Any]], None] = lambda plan: None,
    ) -> None:
        self.node = node
        self.announce = on_plan
        self.is_home = node.role == "home"
        self.plan: dict[str, Any] | None = None
        self.plan_id = 0
        self._fragments: list[bytes] = []
        self.acked: set[str] = set()
        self.assembler = PlanAssembler()
        self._status_sent: dict[str, tuple[bytes, float]] = {}  # UAV -> (status, when), home only
        self.home_received: frozenset[str] = frozenset()
        self.home_status_step = -1
        self.briefed = False
        self.received_names = received_names
        node.on(Proto.PLAN, self._on_plan_fragment)
        node.on(Proto.PLAN_ACK, self._on_ack)
        node.on(Proto.HOME_STATUS, self._on_status)

    # -- home ------------------------------------------------------------------------
    async def make_plan(self, strategy: str) -> protocol.Message:
        from agent.errors import NoPlanError
        from agent.planner import plan_mission

        if not self.is_home:
            return protocol.Error(f"{self.node.name} is not home: it does not plan the mission")
        try:
            plan = await asyncio.to_thread(plan_mission, self.node.topo, strategy, None, True)
        except NoPlanError as err:
            return protocol.Error(f"no mission plan: {err}")
        self.set_plan(plan.to_json())
        assert self.plan is not None
        return protocol.Planned(self.plan, plan.timings())

    def set_plan(self, plan: dict[str, Any]) -> None:
        self.plan = plan
        self.plan_id += 1
        self._fragments = fragments(self.plan_id, zlib.compress(json.dumps(plan, separators=(",", ":")).encode()))
        self.acked = set()
        self.announce(plan)

    def brief(self, plan: dict[str, Any], restored: list[str] | None = None) -> None:
        """Loaded over the control channel: the mission plan, as home made it (before launch,
        or after a restart; then with the pictures this UAV's storage still held)."""
        if self.plan is None:
            self.plan, self.briefed = plan, True
            extra: dict[str, Any] = {}
            if self.node.config.boot:
                extra = {"boot": self.node.config.boot, "pos": list(self.node.pos), "pictures": restored or []}
            self.node.emit("plan_received", steps=plan.get("mission_length"), via="briefing", **extra)
            self.announce(plan)

    def start(self) -> None:
        if self.is_home:
            self.node.timeline.every(RESEND_INTERVAL_S, self._tick, first=0.0)

    def _tick(self) -> None:
        if not self.node.up:
            return
        reachable = self.node.reachable()
        if self._fragments:
            for dst in sorted(reachable - self.acked):
                for frag in self._fragments:
                    self.node.send(dst, Proto.PLAN, frag, TrafficClass.MISSION)
        status = struct.pack("!H", self.node.step) + json.dumps(sorted(self.received_names())).encode()
        now = self.node.timeline.now
        uavs = reachable & set(self.node.topo.uav_names)
        for dst in set(self._status_sent) - uavs:
            del self._status_sent[dst]  # out of reach: told again as soon as it is back
        for dst in sorted(uavs):
            sent = self._status_sent.get(dst)
            if sent is None or sent[0] != status or now - sent[1] >= STATUS_REFRESH_S - 1e-9:
                self._status_sent[dst] = (status, now)
                self.node.send(dst, Proto.HOME_STATUS, status, TrafficClass.MISSION)

    def _on_ack(self, origin: str, packet: Packet) -> None:
        if len(packet.body) >= 4 and struct.unpack_from("!I", packet.body)[0] == self.plan_id:
            self.acked.add(origin)

    # -- everyone else ---------------------------------------------------------------------
    # ``origin`` is authenticated (the packet's seal, checked by the node): home's key is
    # the one every node trusts for the team's plan and for home's status.
    def _on_plan_fragment(self, origin: str, packet: Packet) -> None:
        if origin != self.node.topo.home.name:
            self.node.counters["plan_untrusted_origin"] += 1  # only home plans for the team
            return
        try:
            plan_id, plan = self.assembler.add(packet.body)
        except ValueError as err:
            self.node.counters["bad_plan_fragment"] += 1
            logger.debug("plan fragment rejected: %s", err)
            return
        self.node.send(origin, Proto.PLAN_ACK, struct.pack("!I", plan_id), TrafficClass.MISSION)
        if plan is not None and plan != self.plan:
            self.plan = plan
            self.node.emit("plan_received", steps=plan.get("mission_length"), via="air")
            self.announce(plan)

    def _on_status(self, origin: str, packet: Packet) -> None:
        if origin != self.node.topo.home.name:
            self.node.counters["home_status_untrusted_origin"] += 1
            return
        if len(packet.body) < 2:
            self.node.counters["bad_home_status"] += 1
            return
        try:
            names = json.loads(packet.body[2:])
        except (json.JSONDecodeError, UnicodeDecodeError):
            self.node.counters["bad_home_status"] += 1
            return
        if isinstance(names, list) and all(isinstance(n, str) for n in names):
            self.home_received = frozenset(names)
            self.home_status_step = struct.unpack_from("!H", packet.body)[0]

    def report(self) -> dict[str, Any]:
        if self.is_home:
            return {"plan_acked": sorted(self.acked)}
        return {"has_plan": self.plan is not None, "briefed": self.briefed}
