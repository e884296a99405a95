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
from testbed.emu import protocol
from testbed.emu.node.service import Service

if TYPE_CHECKING:
    from testbed.emu.node.runtime import Node

logger = logging.getLogger(__name__)


class AgentService(Service):
    def __init__(self, node: "Node", home_received: Callable[[], frozenset[str] | None], pictures: Callable[[], frozenset[str]]) -> None:
        self.node = node
        self.home_received = home_received
        self.pictures = pictures
        self.agent: Any = None
        self.resume_at = 0  # a restarted UAV's briefing: the step its agent resumes at
        self.heard: list[Any] = []  # teammates' plans (agent.teammates.HeardPlan) not yet told to the agent
        self.timings: list[dict[str, Any]] = []
        self._waiting: str | None = None  # what this UAV waits for, logged once
        # (emulated time, radios reachable, UAV positions heard), sampled during data phases
        self._samples: list[tuple[float, frozenset[str], dict[str, tuple[int, int]]]] = []

    def on_plan(self, plan_json: dict[str, Any]) -> None:
        if self.agent is not None or not self.node.config.agents:
            return  # the first mission plan starts the loop; later copies change nothing
        from agent.loop import Agent
        from agent.planner import MissionPlan

        plan = MissionPlan.from_json(plan_json)
        self.agent = Agent(self.node.topo, self.node.name, plan, log=self._log, deterministic=True,
                           replanning=self.node.config.replanning, resume_at=self.resume_at)

    def _log(self, event: str, **fields: Any) -> None:
        if event == "solver":
            self.timings.append(fields)
        self.node.emit(event, **fields)

    # Observations describe the step: moves and faults happen at its start, so over the later
    # part of its data phase the world stands still and routing has converged on it. A route
    # or a HELLO that lapses for a moment there (a node process waiting for a core on a
    # loaded machine misses its hold time) is not the world changing, so a radio counts as
    # reachable, and a UAV as heard, if it was at any sample over that part of the phase.
    WINDOW = 0.5  # the last half of the data phase

    def _sample(self) -> tuple[frozenset[str], dict[str, tuple[int, int]]]:
        node = self.node
        uavs = set(node.topo.uav_names)
        heard = node.routing.heard_positions(node.now()) if node.up else {}
        positions = {n: (round(p[0]), round(p[1])) for n, p in heard.items() if n in uavs and n != node.name}
        return node.reachable(), positions

    def start(self) -> None:
        """Sample reachability and heard UAVs every HELLO interval of the data phases."""
        interval = self.node.topo.routing.hello_interval
        self.node.timeline.every(interval, self._sample_tick, first=interval)

    def _sample_tick(self) -> None:
        now = self.node.now()
        reachable, heard = self._sample()
        self._samples.append((now, reachable, heard))
        keep = now - self.node.topo.clock.step_seconds
        if self._samples[0][0] < keep:
            self._samples = [x for x in self._samples if x[0] >= keep]

    def observation(self, step: int) -> Observation:
        node = self.node
        reachable, heard = self._sample()
        if node.up:
            since = node.now() - self.WINDOW * node.topo.clock.step_seconds  # now: the phase's end
            for t, r, h in self._samples:
                if t >= since:
                    reachable |= r
                    heard = {**h, **heard}
        return Observation(
            step=step,
            pos=node.pos,
            reachable=frozenset(reachable),
            uav_positions=heard,
            own_pictures=self.pictures(),
            home_received=self.home_received() if node.topo.home.name in reachable else None,
        )

    async def decide(self, step: int) -> protocol.Message:
        if self.agent is None:
            why = "no plan" if self.node.config.agents else "moved along given paths"
            self._wait(why)
            return protocol.Action(step, None, why)
        obs = self.observation(step)
        heard, self.heard = self.heard, []
        try:
            move = await asyncio.to_thread(self._decide, heard, obs)
        except Exception as err:  # the agent failing is this UAV hovering, not the run dying
            logger.exception("agent failed")
            self.node.emit("error", message=f"agent failed: {err}")
            return protocol.Action(step, None, "agent failed")
        if move is None and not self.agent.goal_achieved:
            self._wait("plan ended")
        elif move is not None:
            self._waiting = None
        return protocol.Action(step, (int(move[0]), int(move[1])) if move is not None else None)

    def _decide(self, heard: list[Any], obs: Observation) -> Any:
        for plan in heard:  # in the order they arrived
            self.agent.hear(plan)
        return self.agent.decide(obs)

    def _wait(self, why: str) -> None:
        """A UAV that hovers for a reason says so once (again only if the reason changes)."""
        if why != self._waiting:
            self._waiting = why
            self.node.emit("waiting", reason=why)

    def report(self) -> dict[str, Any]:
        return {"solver_calls": self.timings}
