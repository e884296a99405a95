"""One run of a batch: what it is (:class:`RunSpec`), how a worker carries it out
(:func:`execute`, which never raises for a failed run) and the row it becomes (:data:`COLUMNS`).

Shared by the local pool (:mod:`testbed.run.batch`) and the cluster's workers
(:mod:`testbed.run.remote`), which is why it is a module of its own: neither needs the other.
"""

from __future__ import annotations

import logging
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from testbed import constants, files
from testbed.errors import InputError, RunError, TestbedError
from testbed.run import harness

logger = logging.getLogger(__name__)

COLUMNS = (
    "scenario",
    "strategy",
    "replanning",
    "seed",
    "repeat",
    "failed",
    "mission_length",
    "total_staleness",
    "planned_mission_length",
    "planned_total_staleness",
    "plan_optimal",
    "plan_bound_length",
    "plan_bound_staleness",
    "plan_gap_pct",
    "run_dir",
    "wall_seconds",
    "error",
    "group",
    "isolation",
)

Runner = Callable[[str, str, str, str], dict]


def mission_runner(topology_file: str, strategy: str, isolation: str, out: str,
                   replanning: str = constants.DEFAULT_REPLANNING) -> dict:
    """The real runner: one mission in the emulator (imported lazily, in the worker)."""
    from testbed.run import mission

    return mission.run(topology_file, strategy, isolation, out, replanning=replanning)



@dataclass(frozen=True)
class RunSpec:
    """One planned run of a batch."""

    topology_file: str
    scenario: str
    strategy: str
    repeat: int
    seed: int
    run_dir: str
    isolation: str = "auto"
    replanning: str = constants.DEFAULT_REPLANNING
    group: str = ""  # what summaries group by: the generator's size class, else the scenario


# -- one run, in a worker ------------------------------------------------------------------
def _worker_init() -> None:
    """Workers leave Ctrl-C to the parent. SIGTERM ends an idle worker at once (its default)
    and, while a run executes, becomes KeyboardInterrupt so that the run's context managers
    tear everything down (:func:`execute` sets that handler for the run's duration).

    A Python-level handler between runs would not do: the worker then waits in a blocking
    read of the pool's pipe, where a signal that arrives just before the read is only
    handled once work comes; and a KeyboardInterrupt raised there prints the pool's traceback."""
    global _worker_pid
    _worker_pid = os.getpid()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


_stopping = False  # set in a worker once it was asked to stop: it starts no further run
_worker_pid: int | None = None


def _raise_interrupt(signum: int, frame: Any) -> None:
    global _stopping
    if os.getpid() != _worker_pid:
        # A process forked from the worker without exec (pyroute2 does so to enter a
        # namespace) inherits this handler: there SIGTERM must keep its default meaning.
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTERM)
        return
    if not _stopping:
        _stopping = True
        if harness.closing():
            return  # the run is already tearing down: let it finish; no further run starts
        raise KeyboardInterrupt


def execute(spec: RunSpec, runner: Runner) -> dict[str, Any]:
    """Run one mission and turn its outcome into a row; never raises for a failed run."""
    if _stopping:  # a run queued to this worker before the batch was interrupted
        return _interrupted_row(spec)
    started = time.monotonic()
    error: str | None = None
    results: dict[str, Any] | None = None
    in_worker = os.getpid() == _worker_pid  # (a batch with --workers 0 runs here, in its caller)
    if in_worker:
        signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        if spec.replanning == constants.DEFAULT_REPLANNING:  # a runner of the older signature works too
            results = runner(spec.topology_file, spec.strategy, spec.isolation, spec.run_dir)
        else:
            results = runner(spec.topology_file, spec.strategy, spec.isolation, spec.run_dir,
                             replanning=spec.replanning)  # type: ignore[call-arg]
    except RunError as err:
        error = str(err)
    except KeyboardInterrupt:  # this worker was told to stop (SIGTERM): the run has torn down
        error = "interrupted during the run"
    except TestbedError as err:  # bad input found only once running: still one failed row
        error = f"{err.__class__.__name__}: {err}"
    except Exception as err:  # a bug in one run must not lose the whole batch
        logger.exception("run %s crashed", spec.run_dir)
        error = f"internal error: {err.__class__.__name__}: {err}"
    finally:
        if in_worker:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if results is None:
        results = _partial_results(spec.run_dir)
    return make_row(spec, results, error, time.monotonic() - started)


def _partial_results(run_dir: str) -> dict[str, Any]:
    """What a run that raised left in its results.json (mission.run writes it in finally)."""
    try:
        data = files.read_json(Path(run_dir) / "results.json", "results")
    except InputError:
        return {}
    return data if isinstance(data, dict) else {}


def make_row(spec: RunSpec, results: dict[str, Any], error: str | None, wall: float) -> dict[str, Any]:
    failed = bool(results.get("failed", True)) or error is not None
    return {
        "scenario": spec.scenario,
        "strategy": spec.strategy,
        "replanning": spec.replanning,
        "seed": results.get("seed", spec.seed),
        "repeat": spec.repeat,
        "failed": failed,
        "mission_length": None if failed else results.get("mission_length"),
        "total_staleness": None if failed else results.get("total_staleness"),
        "planned_mission_length": results.get("planned_mission_length"),
        "planned_total_staleness": results.get("planned_total_staleness"),
        "plan_optimal": results.get("plan_optimal"),
        "plan_bound_length": (results.get("plan_lower_bound") or {}).get("mission_length"),
        "plan_bound_staleness": (results.get("plan_lower_bound") or {}).get("total_staleness"),
        "plan_gap_pct": results.get("plan_gap_pct"),
        "run_dir": spec.run_dir,
        "wall_seconds": round(float(results.get("wall_seconds") or wall), 3),
        "error": error or results.get("error"),
        "group": spec.group or spec.scenario,
        "isolation": results.get("isolation"),  # what the run used: netns, or process where netns was not allowed
    }


def _interrupted_row(spec: RunSpec) -> dict[str, Any]:
    row = make_row(spec, {}, "interrupted before it finished", 0.0)
    row["wall_seconds"] = None
    return row
