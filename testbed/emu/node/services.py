"""Which services a node runs, by role: the one place that wires them together."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from testbed.emu.node.agent_service import AgentService
from testbed.emu.node.plan_service import PlanService
from testbed.emu.node.sharing_service import SharingService
from testbed.emu.node.traffic_service import TrafficService

if TYPE_CHECKING:
    from testbed.emu.node.runtime import Node


def install_services(node: "Node") -> list[Any]:
    sharing = SharingService(node)
    plans = PlanService(node)
    plans.received_names = lambda: sorted(sharing.received)
    plans.on_plan_callbacks.append(sharing.on_plan)
    services: list[Any] = [sharing, plans, TrafficService(node)]
    if node.role == "uav":
        agent = AgentService(
            node,
            home_received=lambda: plans.home_received,
            pictures=lambda: frozenset(sharing.targets()),
        )
        plans.on_plan_callbacks.append(agent.on_plan)
        services.append(agent)
    return services
