"""What an agent sees and does: the interface between the control loop and a world.

The same :class:`~agent.loop.Agent` runs inside a UAV node process (the emulator) and in
the pure in-process simulator (:mod:`agent.simulator`); both implement :class:`World`.
Observations are partial on purpose: a UAV never sees whether a relay works, only whether
its routing table reaches it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

Pos = tuple[int, int]


@dataclass(frozen=True)
class Observation:
    """What one UAV observes at the end of step ``step``."""

    step: int
    pos: Pos
    reachable: frozenset[str]  # radios this node's routing table reaches, itself excluded
    uav_positions: Mapping[str, Pos] = field(default_factory=dict)  # UAVs heard directly
    own_pictures: frozenset[str] = frozenset()
    home_received: frozenset[str] | None = None  # None: home is unreachable


class World(Protocol):
    """A world the agent acts in; ``step`` is the step the next observation describes."""

    step: int

    def observe(self) -> Observation: ...

    def execute(self, move: Pos | None) -> None:
        """Move to the neighbouring waypoint ``move`` during the next step (None: hover)."""
        ...
