"""The services a node runs, by role: the one place that wires them.

A :class:`~testbed.emu.node.service.Service` reacts to the node's events: ``start`` (schedule
its timers on the node's timeline), ``on_step`` (the harness applied a step), ``on_plan`` (a
mission plan arrived) and ``report`` (its figures). Every node runs picture sharing, plan
distribution and background traffic; a UAV also runs its agent and tells the UAVs in
contact its plans.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from testbed.emu import protocol
from testbed.emu.node.agent_service import AgentService
from testbed.emu.node.plan_exchange_service import PlanExchangeService
from testbed.emu.node.plan_service import PlanService
from testbed.emu.node.service import Service
from testbed.emu.node.sharing_service import SharingService
from testbed.emu.node.traffic_service import TrafficService

if TYPE_CHECKING:
    from testbed.emu.node.runtime import Node


class Services:
    """The node's services, with the role-specific entry points the control channel needs."""

    def __init__(self, node: "Node") -> None:
        self.sharing = SharingService(node)
        self.plans = PlanService(node, received_names=lambda: sorted(self.sharing.received), on_plan=self._on_plan)
        self.agent: AgentService | None = None
        self.all: list[Service] = [self.sharing, self.plans, TrafficService(node)]
        if node.role == "uav":
            self.agent = AgentService(
                node,
                home_received=lambda: self.plans.home_received,
                pictures=lambda: frozenset(self.sharing.targets()),
            )
            self.all.append(self.agent)
            self.all.append(PlanExchangeService(node, self.agent))

    def _on_plan(self, plan: dict[str, Any]) -> None:
        for s in self.all:
            s.on_plan(plan)

    def start(self) -> None:
        for s in self.all:
            s.start()

    def on_step(self, step: int) -> None:
        for s in self.all:
            s.on_step(step)

    def report(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for s in self.all:
            out.update(s.report())
        return out

    def brief(self, plan: dict[str, Any], step: int = 0) -> None:
        """Loaded with the mission plan: before launch, or (``step`` > 0) after a restart."""
        if self.agent is not None:
            self.agent.resume_at = step
        self.plans.brief(plan, restored=self.sharing.restored())

    async def make_plan(self, strategy: str) -> protocol.Message:
        return await self.plans.make_plan(strategy)

    async def decide(self, step: int) -> protocol.Message:
        if self.agent is None:
            return protocol.Error("observe: not a UAV")
        return await self.agent.decide(step)
