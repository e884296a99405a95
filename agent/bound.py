"""A proven lower bound on the lexicographic optimum (mission length, total staleness), and
the gap between a plan and it.

``LowerBound(L, S)`` says: no plan is shorter than ``L``, and no plan of length ``L`` has a
total staleness below ``S`` (None: nothing proven about staleness at that length). It comes
from what was proven (agent.planner records where): horizons clingo showed unsatisfiable,
an optimum clasp proved, or a relaxation (agent.relaxation). Bounds only ever combine by
taking the stronger one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class LowerBound:
    mission_length: int
    total_staleness: int | None = None

    def at_least(self, other: LowerBound) -> LowerBound:
        """The stronger of two proven bounds (lexicographically)."""
        a, b = (self, other) if self.mission_length >= other.mission_length else (other, self)
        if a.mission_length > b.mission_length:
            return a
        known = [s for s in (a.total_staleness, b.total_staleness) if s is not None]
        return LowerBound(a.mission_length, max(known) if known else None)

    def for_plan(self, length: int) -> LowerBound:
        """The bound as reported beside a plan of ``length``: when the plan is as short as the
        bound, staleness at that length is at least 0 even if nothing more was proven."""
        if length == self.mission_length and self.total_staleness is None:
            return LowerBound(self.mission_length, 0)
        return self

    def meets(self, length: int, staleness: int) -> bool:
        """True when a plan of this cost is proven optimal by the bound."""
        return (self.mission_length, self.total_staleness) == (length, staleness)

    def to_json(self) -> dict[str, Any]:
        return {"mission_length": self.mission_length, "total_staleness": self.total_staleness}

    @classmethod
    def from_json(cls, data: Any) -> LowerBound | None:
        if not isinstance(data, dict) or data.get("mission_length") is None:
            return None
        s = data.get("total_staleness")
        return cls(int(data["mission_length"]), None if s is None else int(s))


def gap_pct(length: int, bound: LowerBound) -> float:
    """How far the plan's mission length (the first objective) may be from the optimum's, in %
    of the plan's (as MIP solvers report a gap). 0.0: the length is proven minimal; the plan
    is proven optimal only if its staleness meets the bound too (see :func:`staleness_gap_pct`)."""
    return 0.0 if length <= bound.mission_length else _pct(length - bound.mission_length, length)


def staleness_gap_pct(length: int, staleness: int, bound: LowerBound) -> float | None:
    """The same for total staleness, once the length is proven minimal (None before: the
    staleness of an optimum of another length says nothing about this plan's)."""
    if length > bound.mission_length:
        return None
    floor = bound.total_staleness or 0
    return 0.0 if staleness <= floor else _pct(staleness - floor, staleness)


def _pct(part: int, whole: int) -> float:
    return max(round(100.0 * part / whole, 2), 0.01)  # never rounded to a claim of optimality
