"""The fault schedule of a scenario (``events:``), as pure state per step.

Faults are applied at the start of their step: ``fail``/``recover`` switch radios off and on,
``abort`` makes a UAV hover where it is from that step on, ``divert`` makes it leave its plan
and fly a shortest lattice path to a point (and then hover there). Agents are never told.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from testbed.model import geometry
from testbed.model.topology import AbortEvent, DivertEvent, FailEvent, Pos, RecoverEvent, Topology


@dataclass
class FaultState:
    """Radio states and UAV overrides, advanced one step at a time by :meth:`apply`."""

    topo: Topology
    up: dict[str, bool] = field(init=False)
    aborted: set[str] = field(default_factory=set)
    diverted: dict[str, Pos] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.up = {name: True for name in self.topo.radios}

    def apply(self, step: int) -> list[dict]:
        """Apply the events of ``step``; return them as log records (kind, node, ...)."""
        applied: list[dict] = []
        for ev in self.topo.events:
            if ev.step != step:
                continue
            if isinstance(ev, FailEvent):
                for name in ev.fail:
                    self.up[name] = False
                    applied.append({"kind": "fail", "node": name})
            elif isinstance(ev, RecoverEvent):
                for name in ev.recover:
                    self.up[name] = True
                    applied.append({"kind": "recover", "node": name})
            elif isinstance(ev, AbortEvent):
                self.aborted.add(ev.abort)
                self.diverted.pop(ev.abort, None)
                applied.append({"kind": "abort", "node": ev.abort})
            elif isinstance(ev, DivertEvent):
                self.diverted[ev.divert] = tuple(ev.to)  # type: ignore[assignment]
                self.aborted.discard(ev.divert)
                applied.append({"kind": "divert", "node": ev.divert, "to": list(ev.to)})
        return applied

    def overridden(self, uav: str) -> bool:
        """True when the UAV no longer follows its own decisions."""
        return uav in self.aborted or uav in self.diverted

    def next_position(self, uav: str, pos: Pos, chosen: Pos | None) -> Pos:
        """Where ``uav`` is at the next step, given where it is and the move it chose."""
        if uav in self.aborted:
            return pos
        if uav in self.diverted:
            path = geometry.shortest_path(self.topo.map, pos, self.diverted[uav])
            return path[1] if len(path) > 1 else pos
        if chosen is None:
            return pos
        chosen = (int(chosen[0]), int(chosen[1]))
        if chosen == tuple(pos) or chosen in geometry.neighbours(self.topo.map).get(tuple(pos), ()):
            return chosen
        raise ValueError(f"{uav} cannot move from {list(pos)} to {list(chosen)} in one step")
