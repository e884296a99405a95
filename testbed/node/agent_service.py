"""The agent inside a UAV node: observations come only from this node's own view.

Position (from the step clock: the UAV's own GPS), the radios its routing table reaches, the
UAVs it hears directly (HELLO positions), its own pictures, and home's published received
list when home is reachable. The control loop (:class:`agent.loop.Agent`) runs in a worker
thread so the node keeps serving the air while it reasons.
"""

from __future__ import annotations

import asyncio
import logging
from typing import TYPE_CHECKING, Any, Callable

from agent.world import Observation

if TYPE_CHECKING:
    from testbed.node.runtime import Node

logger = logging.getLogger(__name__)


class AgentService:
    def __init__(self, node: "Node", home_received: Callable[[], frozenset[str] | None], pictures: Callable[[], frozenset[str]]) -> None:
        self.node = node
        self.home_received = home_received
        self.pictures = pictures
        self.agent: Any = None
        self.timings: list[dict[str, Any]] = []

    def on_plan(self, plan_json: dict[str, Any]) -> None:
        if self.agent is not None or not self.node.config.agents:
            return  # the first mission plan starts the loop; later copies change nothing
        from agent.loop import Agent
        from agent.planner import MissionPlan

        plan = MissionPlan.from_json(plan_json)
        self.agent = Agent(self.node.topo, self.node.name, plan, log=self._log, deterministic=True)

    def _log(self, event: str, **fields: Any) -> None:
        if event == "solver":
            self.timings.append(fields)
        self.node.emit(event, **fields)

    def observation(self, step: int) -> Observation:
        node = self.node
        uavs = set(node.topo.uav_names)
        heard = node.routing.heard_positions(node.clock.now()) if node.up else {}
        reachable = node.reachable()
        return Observation(
            step=step,
            pos=node.pos,
            reachable=reachable,
            uav_positions={n: (round(p[0]), round(p[1])) for n, p in heard.items() if n in uavs and n != node.name},
            own_pictures=self.pictures(),
            home_received=self.home_received() if node.topo.home.name in reachable else None,
        )

    async def decide(self, step: int) -> dict[str, Any]:
        if self.agent is None:
            return {"op": "action", "step": step, "move": None, "why": "no plan"}
        obs = self.observation(step)
        try:
            move = await asyncio.to_thread(self.agent.decide, obs)
        except Exception as err:  # the agent failing is this UAV hovering, not the run dying
            logger.exception("agent failed")
            self.node.emit("error", message=f"agent failed: {err}")
            move = None
        return {"op": "action", "step": step, "move": list(move) if move is not None else None}

    def report(self) -> dict[str, Any]:
        return {"solver_calls": self.timings}
