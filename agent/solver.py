"""One small wrapper over clingo's Python API: load encodings, add facts, ground, solve.

Solving is asynchronous so that a wall-clock budget can cancel it; the best model found so
far is kept and reported as not proven optimal. ``deterministic=True`` means one solver
thread (``-t1``) and the caller's facts in sorted order, so the same input gives the same
answer on every machine.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import clingo

import asp
from agent.budget import Budget
from agent.facts import program

logger = logging.getLogger(__name__)

# Threads when the caller does not ask for determinism. Two threads (a portfolio) measured
# slower than one on this two-core machine with the emulator's processes beside it
# (exp3: 1.5 s against 0.7 s to the proof), so one it is -- which also keeps runs repeatable.
DEFAULT_THREADS = 1


@dataclass(frozen=True)
class Outcome:
    """The result of one solve call.

    ``status``: ``optimal`` (the search finished; for optimisation, the model is proven
    optimal), ``sat`` (a model, but the budget ran out first), ``unsat``, or ``unknown`` (the
    budget ran out before any model).
    """

    status: str
    symbols: tuple[clingo.Symbol, ...] = ()
    bound: str | None = None  # "conflicts" or "wall": the budget that ended the search
    cost: tuple[int, ...] = ()
    models: int = 0
    solve_seconds: float = 0.0
    stats: dict[str, float] = field(default_factory=dict)
    trace: tuple[tuple[float, tuple[int, ...]], ...] = ()  # (seconds, cost) of each model

    @property
    def has_model(self) -> bool:
        return self.status in ("optimal", "sat")


class Solver:
    """A grounded program. ``Solver(["domain.lp", "planner.lp"], facts).solve(2.0)``."""

    def __init__(
        self,
        encodings: Sequence[str | Path],
        facts: Iterable[str] = (),
        *,
        deterministic: bool = False,
        threads: int | None = None,
        args: Sequence[str] = (),
    ) -> None:
        n = 1 if deterministic else (threads or DEFAULT_THREADS)
        self.control = clingo.Control([f"-t{n}", *args], logger=_clingo_log)
        facts = list(facts)
        if any(f.startswith("quanta(") for f in facts):
            # The capacity model where a picture spans steps is a file of its own, loaded
            # only where its facts are: the other regime's ground program (and so clingo's
            # search on it) stays exactly what it was.
            encodings = ["airtime.lp" if e == "capacity.lp" else e for e in encodings]
        for enc in encodings:
            self.control.load(str(enc if isinstance(enc, Path) else asp.path(enc)))
        self.control.add("base", [], program(facts))
        self.ground_seconds = 0.0
        self._grounded = False

    def ground(self) -> float:
        """Ground the base program once; returns (and records) the seconds it took."""
        if not self._grounded:
            t0 = time.perf_counter()
            self.control.ground([("base", [])])
            self.ground_seconds = time.perf_counter() - t0
            self._grounded = True
        return self.ground_seconds

    def size(self) -> int:
        """Symbolic atoms of the grounded program: its size, the same on every machine."""
        self.ground()
        return len(self.control.symbolic_atoms)

    def ground_part(self, name: str, *args: int) -> float:
        """Ground one more ``#program name(...)`` part (multi-shot); returns the seconds."""
        self.ground()
        t0 = time.perf_counter()
        self.control.ground([(name, [clingo.Number(a) for a in args])])
        seconds = time.perf_counter() - t0
        self.ground_seconds += seconds
        return seconds

    def solve(
        self,
        time_limit_s: float | None = None,
        *,
        first_model_limit_s: float | None = None,
        assumptions: Sequence[tuple[clingo.Symbol, bool]] = (),
        conflict_limit: int | None = None,
        statistics: bool = True,
        budget: Budget | None = None,
        better_than: Sequence[int] | None = None,
    ) -> Outcome:
        """Solve (optimising if the program has #minimize) within ``time_limit_s`` seconds.

        ``first_model_limit_s``: give up earlier when no model at all has been found by then
        (the caller has a better use for the rest of the budget). ``conflict_limit``: stop
        after that many conflicts -- unlike a time limit, the same on every machine.
        ``statistics``: fill ``Outcome.stats`` (clingo builds its whole statistics tree for it,
        about 1 ms: the agent's per-step calls leave it out). ``budget`` sets both limits at
        once (:class:`agent.budget.Budget`). ``better_than``: admit only models whose cost is
        lexicographically below this one (clasp's initial bound), so ``unsat`` proves it optimal.
        """
        if budget is not None:
            time_limit_s, conflict_limit = budget.seconds, budget.conflicts
        self.ground()
        limit = "umax" if conflict_limit is None else f"{conflict_limit},umax"
        self.control.configuration.solve.solve_limit = limit
        if better_than:  # clasp's initial bound admits costs <= it: one less on the last level
            bound = [*better_than[:-1], better_than[-1] - 1]
            self.control.configuration.solve.opt_mode = "opt," + ",".join(map(str, bound))
        best: list[tuple[tuple[clingo.Symbol, ...], tuple[int, ...]]] = []
        count = [0]
        trace: list[tuple[float, tuple[int, ...]]] = []

        def on_model(model: clingo.Model) -> None:
            count[0] += 1
            best[:] = [(tuple(model.symbols(shown=True)), tuple(model.cost))]
            trace.append((time.perf_counter() - t0, tuple(model.cost)))

        t0 = time.perf_counter()
        with self.control.solve(on_model=on_model, async_=True, assumptions=list(assumptions)) as handle:
            finished = _wait(handle, t0, time_limit_s, first_model_limit_s, lambda: count[0] > 0)
            if not finished:
                handle.cancel()
            result = handle.get()
        if better_than:
            self.control.configuration.solve.opt_mode = "opt"
        seconds = time.perf_counter() - t0
        if finished and result.unsatisfiable:
            status = "unsat"
        elif not best:
            status = "unknown"
        else:
            # Without a cost (no #minimize, or every level empty) clingo stops at the first
            # model without exhausting the search: that model is as good as any.
            status = "optimal" if finished and (result.exhausted or not best[0][1]) else "sat"
        symbols, cost = best[0] if best else ((), ())
        bound = None
        if not finished:
            bound = "wall"
        elif conflict_limit is not None and status in ("sat", "unknown"):
            bound = "conflicts"
        logger.debug("solve: %s cost=%s models=%d in %.3fs", status, cost, count[0], seconds)
        stats = self.statistics() if statistics else {}
        return Outcome(status, symbols, bound, cost, count[0], seconds, stats, tuple(trace))

    def statistics(self) -> dict[str, float]:
        s = self.control.statistics
        try:
            return {
                "atoms": s["problem"]["lp"]["atoms"],
                "rules": s["problem"]["lp"]["rules"],
                "choices": s["solving"]["solvers"]["choices"],
                "conflicts": s["solving"]["solvers"]["conflicts"],
            }
        except (KeyError, RuntimeError):
            return {}


def _wait(handle: clingo.SolveHandle, t0: float, limit: float | None, first: float | None, found) -> bool:
    """Wait until the search ends or a budget expires; True when it ended by itself."""
    if limit is None and first is None:
        handle.wait()
        return True
    while True:
        elapsed = time.perf_counter() - t0
        deadlines = [d for d in (limit, None if found() else first) if d is not None]
        remaining = min(deadlines) - elapsed if deadlines else 0.5
        if remaining <= 0:
            return handle.wait(0)
        # Wake up now and then: a model may arrive and lift the first-model deadline.
        if handle.wait(min(remaining, 0.05) if first is not None and not found() else remaining):
            return True


def _clingo_log(code: clingo.MessageCode, message: str) -> None:
    logger.debug("clingo: %s", message.strip().replace("\n", " "))
