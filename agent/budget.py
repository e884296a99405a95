"""How much a reasoning call may spend, so that lockstep runs never depend on the machine.

A budget is given in seconds, as the scenario writes it (``planner.time_limit_s``). Outside
lockstep it is the wall-clock limit it says. In deterministic mode (every lockstep run) it
becomes a limit on clasp's conflicts, the same on every machine, at the rate this project's
programs run on a reference machine; the wall clock is then only a safety net, ten times
wider, whose binding is reported (:attr:`agent.solver.Outcome.bound` is ``"wall"``).
"""

from __future__ import annotations

from dataclasses import dataclass

# Conflicts per second of clasp (one thread) on this project's programs: 7.7k/s proving the
# exp2 mission plan, 7.8k/s on exp3 (2-core x86-64 VM); rounded up, so that a budget never
# allows less work than its seconds did there.
CONFLICTS_PER_SECOND = 10_000
WALL_SAFETY = 10.0


@dataclass(frozen=True)
class Budget:
    """``seconds``: a wall-clock limit (None: none); ``conflicts``: a conflict limit (None: none)."""

    seconds: float | None = None
    conflicts: int | None = None

    @classmethod
    def of(cls, seconds: float | None, deterministic: bool) -> "Budget":
        if seconds is None:
            return cls()
        if deterministic:
            return cls(seconds * WALL_SAFETY, max(1, int(seconds * CONFLICTS_PER_SECOND)))
        return cls(seconds, None)

    def share(self, fraction: float) -> "Budget":
        """A part of this budget (for one phase of a search)."""
        return Budget(
            None if self.seconds is None else self.seconds * fraction,
            None if self.conflicts is None else max(1, int(self.conflicts * fraction)),
        )
