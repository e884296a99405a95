"""The mission plan as it travels: every UAV's path, the predicted metrics, and how far from
the optimum it may be (a proven lower bound and the gap to it).

Plain data with its JSON form (plan.json, the briefing, ``testbed plan --json``). The JSON
holds no wall-clock figure, which would differ from one machine to the next: those are in
:meth:`MissionPlan.timings`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from agent.bound import LowerBound, staleness_gap_pct
from testbed.model.topology import Pos


@dataclass(frozen=True)
class TargetPrediction:
    taken_step: int
    received_step: int
    taken_by: str


@dataclass(frozen=True)
class MissionPlan:
    scenario: str
    strategy: str
    optimal: bool
    mission_length: int
    total_staleness: int
    targets: Mapping[str, TargetPrediction]
    paths: Mapping[str, list[Pos]]
    ground_seconds: float
    solve_seconds: float
    lower_bound: LowerBound | None = None  # None: a plan not made by the planner (scripted)
    gap_pct: float | None = None  # on mission length (agent.bound.gap_pct)
    stats: Mapping[str, Any] = field(default_factory=dict, compare=False)

    def moves(self, uav: str) -> list[Pos | None]:
        """The move of ``uav`` during each step 0..mission_length-1 (None: stays)."""
        path = self.paths[uav]
        return [b if b != a else None for a, b in zip(path, path[1:])]

    @property
    def staleness_gap_pct(self) -> float | None:
        """The gap on total staleness, once the length is proven minimal (agent.bound)."""
        if self.lower_bound is None:
            return None
        return staleness_gap_pct(self.mission_length, self.total_staleness, self.lower_bound)

    def to_json(self) -> dict[str, Any]:
        """The plan itself: what travels to the UAVs (no wall-clock figures; see :meth:`timings`)."""
        return {
            "scenario": self.scenario,
            "strategy": self.strategy,
            "optimal": self.optimal,
            "mission_length": self.mission_length,
            "total_staleness": self.total_staleness,
            "lower_bound": None if self.lower_bound is None else self.lower_bound.to_json(),
            "gap_pct": self.gap_pct,
            "staleness_gap_pct": self.staleness_gap_pct,
            "targets": {
                t: {"taken_step": p.taken_step, "received_step": p.received_step, "taken_by": p.taken_by}
                for t, p in self.targets.items()
            },
            "paths": {u: [list(p) for p in path] for u, path in self.paths.items()},
        }

    def timings(self) -> dict[str, float]:
        """How long planning took (wall clock): for plan.json and reports."""
        return {"ground_seconds": round(self.ground_seconds, 4), "solve_seconds": round(self.solve_seconds, 4)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> MissionPlan:
        gap = data.get("gap_pct")
        return cls(
            scenario=data["scenario"],
            strategy=data["strategy"],
            optimal=bool(data["optimal"]),
            mission_length=int(data["mission_length"]),
            total_staleness=int(data["total_staleness"]),
            targets={t: TargetPrediction(int(p["taken_step"]), int(p["received_step"]), p["taken_by"])
                     for t, p in data["targets"].items()},
            paths={u: [(int(x), int(y)) for x, y in path] for u, path in data["paths"].items()},
            ground_seconds=float(data.get("ground_seconds", 0.0)),
            solve_seconds=float(data.get("solve_seconds", 0.0)),
            lower_bound=LowerBound.from_json(data.get("lower_bound")),
            gap_pct=None if gap is None else float(gap),
        )
