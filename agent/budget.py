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


# --- work seconds: a budget spent over many groundings and solves (agent.planner) ------------
# CONFLICTS_PER_SECOND holds on programs of the paper's size (exp2-exp4: 5.4k-6.7k symbolic
# atoms). A conflict costs more on a larger program, and so does a ground rule; both rates
# below fall with the size as measured side by side in one run on this machine (conflicts:
# 0.38 ms each at 5.4k atoms, 2.6 ms at 13k, 22 ms at 64k, under a load 3.5x that of the
# reference rates; rules: 115k/s at 17k rules, 39k/s
# at 880k), scaled to the reference rates. Approximate by nature: the wall clock stays the
# safety net (WALL_SAFETY), and a solve it cuts short says so.
REFERENCE_ATOMS = 6_000
CONFLICT_SIZE_EXPONENT = 2.0
GROUND_RULES_PER_SECOND = 400_000  # 17k rules in 0.035 s (exp2, unloaded)
REFERENCE_RULES = 17_000
GROUND_SIZE_EXPONENT = 0.3


def conflict_rate(atoms: int) -> float:
    """Conflicts per second of budget on a program of ``atoms`` symbolic atoms."""
    return CONFLICTS_PER_SECOND * min(1.0, REFERENCE_ATOMS / max(1, atoms)) ** CONFLICT_SIZE_EXPONENT


def ground_seconds(rules: int) -> float:
    """Budget seconds to ground a program of ``rules`` ground rules."""
    rate = GROUND_RULES_PER_SECOND * min(1.0, REFERENCE_RULES / max(1, rules)) ** GROUND_SIZE_EXPONENT
    return rules / rate


class Effort:
    """What one planning call has spent of its budget of ``seconds``.

    Outside deterministic mode the clock is the wall clock. In deterministic mode it is
    *work seconds*, counted from what clingo reports (conflicts at :func:`conflict_rate`,
    grounded rules at GROUND_RULES_PER_SECOND) and from work the caller charges itself, so
    the same on every machine; the wall clock is then only the safety net (WALL_SAFETY times
    the budget), and a solve it cuts short says so (``Outcome.bound == "wall"``).
    """

    def __init__(self, seconds: float | None, deterministic: bool) -> None:
        import time

        self._now = time.perf_counter
        self.t0 = self._now()
        self.seconds = float("inf") if seconds is None else float(seconds)
        self.deterministic = deterministic
        self.work = 0.0  # work seconds charged so far (deterministic mode)
        self.conflicts = 0
        self.slowdown = 1.0  # wall seconds per budget second seen so far (wall-clock mode only)
        self.prior = 1.0  # the same, seen on the caller's Python work (before any grounding)

    def ground_cost(self, rules: int) -> float:
        """Budget seconds a grounding of ``rules`` rules is expected to take: the reference
        rate, and outside deterministic mode times the slowdown this call has seen (a loaded
        machine grounds slower), so that a search does not start what it cannot finish."""
        return ground_seconds(rules) * (1.0 if self.deterministic else self.slowdown)

    def ground_fits(self, rules: int, left: float, margin: float) -> bool:
        """May a grounding of ``rules`` rules start with ``left`` budget seconds? Predicted
        to take at most 1/``margin`` of them at the slowdown seen on groundings, and (wall
        clock) to finish within them at the slowdown seen on Python work, which is known
        before the first grounding but is noisier: hence no margin on it."""
        if margin * self.ground_cost(rules) > left:
            return False
        return self.deterministic or ground_seconds(rules) * self.prior <= left

    def observe_python(self, wall_seconds: float, reference_seconds: float) -> None:
        """Python work of ``reference_seconds`` at its charged rate took ``wall_seconds`` here."""
        if not self.deterministic and reference_seconds > 0.005:
            self.prior = max(self.prior, min(wall_seconds / reference_seconds, 50.0))

    def observe(self, wall_seconds: float, reference_seconds: float) -> None:
        """Work of ``reference_seconds`` at the reference rates took ``wall_seconds`` here."""
        if not self.deterministic and reference_seconds > 0.005:
            self.slowdown = max(self.slowdown, min(wall_seconds / reference_seconds, 50.0))

    def wall(self) -> float:
        return self._now() - self.t0

    def spent(self) -> float:
        return self.work if self.deterministic else self.wall()

    def left(self, share: float = 1.0) -> float:
        """Budget seconds left of ``share`` of the whole budget (may be negative)."""
        return self.seconds * share - self.spent()

    def exhausted(self, share: float = 1.0) -> bool:
        wall_left = self.seconds * (WALL_SAFETY if self.deterministic else 1.0) - self.wall()
        return self.left(share) <= 0 or wall_left <= 0

    def solve_budget(self, seconds: float, atoms: int, conflicts: int | None = None) -> Budget:
        """The limits of one solve of at most ``seconds`` of budget (and ``conflicts``, if
        given) on a program of ``atoms`` symbolic atoms."""
        seconds = max(0.0, min(seconds, self.left()))
        if self.deterministic:
            wall = self.seconds * WALL_SAFETY - self.wall()
            limit = max(1, int(seconds * conflict_rate(atoms)))
            return Budget(max(0.0, wall), limit if conflicts is None else min(limit, conflicts))
        return Budget(seconds, conflicts)

    def charge_solve(self, conflicts: int, atoms: int) -> None:
        self.conflicts += conflicts
        self.work += conflicts / conflict_rate(atoms)

    def charge_ground(self, rules: int) -> None:
        self.work += ground_seconds(rules)

    def charge(self, seconds: float) -> None:
        """Work the caller measured in its own deterministic units (Python search)."""
        self.work += seconds
