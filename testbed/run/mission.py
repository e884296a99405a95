"""One mission, start to finish: harness + step clock + results.json. Used by ``up`` and ``batch``."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any, Callable

from testbed import constants, files
from testbed.errors import InputError, RunError
from testbed.model import topology, world
from testbed.run import rundir
from testbed.run.harness import Harness
from testbed.run.stepper import MissionOutcome, StepRecord, run_mission

logger = logging.getLogger(__name__)

STRATEGIES = constants.STRATEGIES
ISOLATIONS = constants.ISOLATIONS
MAX_PATHS_FILE_BYTES = 16 * 1024 * 1024  # a plan of the largest map is far below this


def read_paths_file(path: str | Path) -> Any:
    """The JSON of a ``--paths`` file: a regular file of bounded size, else a one-line InputError."""
    try:
        raw = files.read_bounded(path, MAX_PATHS_FILE_BYTES)
    except FileNotFoundError:
        raise InputError(f"{path}: no paths file here") from None
    except files.NotRegularFile:
        raise InputError(f"{path}: not a regular file (a paths file is JSON text)") from None
    except ValueError:
        raise InputError(f"{path}: larger than {MAX_PATHS_FILE_BYTES // (1024 * 1024)} MiB: not a paths file") from None
    except OSError as err:
        raise InputError(f"{path}: cannot read the paths file ({err.strerror})") from None
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        raise InputError(f"{path}: not a readable paths file ({err.__class__.__name__})") from None


def load_paths(path: str | Path, topo: topology.Topology) -> dict[str, list[tuple[int, int]]]:
    """Read a ``paths`` object (as ``testbed plan --json`` prints it, or the whole plan)."""
    data = read_paths_file(path)
    if isinstance(data, dict) and "paths" in data:
        data = data["paths"]
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected an object {{uav: [[x, y], ...]}} or a plan with 'paths'")
    paths: dict[str, list[tuple[int, int]]] = {}
    for uav, points in data.items():
        if uav not in topo.uav_names:
            raise InputError(f"{path}: paths.{uav}: not a UAV of scenario {topo.name}")
        if not isinstance(points, list) or not all(
            isinstance(p, list) and len(p) == 2 and all(isinstance(c, int) and not isinstance(c, bool) for c in p)
            for p in points
        ):
            raise InputError(f"{path}: paths.{uav}: expected a list of [x, y] integer points")
        paths[uav] = [(p[0], p[1]) for p in points]
        if paths[uav] and paths[uav][0] != tuple(topo.uav_starts[uav]):
            raise InputError(f"{path}: paths.{uav}[0]: {list(paths[uav][0])} is not its start {list(topo.uav_starts[uav])}")
        _check_moves(path, uav, paths[uav], topo)
    return paths


def _check_moves(path: str | Path, uav: str, points: list[tuple[int, int]], topo: topology.Topology) -> None:
    """Every point a waypoint of the map, every step a move to a neighbour (or a hover)."""
    problem = world.path_problem(topo, points)
    if problem is not None:
        raise InputError(f"{path}: paths.{uav}[{problem[0]}]: {problem[1]}")


def run(
    topology_file: str | Path,
    strategy: str = "aware",
    isolation: str = "auto",
    out: str | Path | None = None,
    paths_file: str | Path | None = None,
    on_start: Callable[[Harness], None] | None = None,
    on_step: Callable[[StepRecord, MissionOutcome], None] | None = None,
    attack: dict[str, Any] | None = None,
    replanning: str = constants.DEFAULT_REPLANNING,
) -> dict[str, Any]:
    """Run one mission; return the results (also written to ``out/results.json``). ``attack``
    (``scripts/attack.py`` only) compromises one node: see ``testbed.emu.node.attacker``.
    ``replanning``: how the UAVs' agents replan (constants.REPLANNING): alone and silent, or
    telling the UAVs in contact their plans, or also planning jointly in contact."""
    if strategy not in STRATEGIES:
        raise InputError(f"--strategy {strategy!r}: expected one of {', '.join(STRATEGIES)}")
    if replanning not in constants.REPLANNING:
        raise InputError(f"--replanning {replanning!r}: expected one of {', '.join(constants.REPLANNING)}")
    if isolation not in ISOLATIONS:
        raise InputError(f"--isolation {isolation!r}: expected one of {', '.join(ISOLATIONS)}")
    topo = topology.load(topology_file)
    paths = load_paths(paths_file, topo) if paths_file is not None else None
    given_plan = _plan_of(paths_file) if paths_file is not None else None
    out = Path(out) if out is not None else rundir.default_dir(topo.name, strategy)
    started = time.time()
    outcome = MissionOutcome()  # filled in place by run_mission: partial results survive a RunError
    error: str | None = None
    harness = Harness(topo, Path(topology_file), out, strategy, isolation, agents=paths is None, attack=attack,
                      replanning=replanning)
    with harness as h:
        if on_start is not None:
            on_start(h)
        try:
            run_mission(h, paths, on_step, plan=given_plan, outcome=outcome)
        except RunError as err:
            error = str(err)
        finally:
            results = _results(h, topo, strategy, outcome, error, started)
            files.write_json(out / "results.json", results)
            if outcome is not None and outcome.plan is not None:
                files.write_json(out / "plan.json", outcome.plan)
    if error is not None:
        raise RunError(f"{error} (partial results in {out / 'results.json'})")
    return results


def _plan_of(paths_file: str | Path) -> dict[str, Any] | None:
    """The plan a paths file came from, when it is a whole ``testbed plan --json`` output."""
    data = read_paths_file(paths_file)
    return data if isinstance(data, dict) and "mission_length" in data and "targets" in data else None


def _results(
    h: Harness, topo: topology.Topology, strategy: str, outcome: MissionOutcome | None, error: str | None, started: float
) -> dict[str, Any]:
    received = outcome.received if outcome else {}
    taken: dict[str, dict[str, Any]] = {}
    transfer: dict[str, Any] = {}
    solver: dict[str, Any] = {}
    if outcome:
        for name, report in outcome.reports.items():
            for target, info in report.get("taken", {}).items():
                taken.setdefault(target, info)
            if report.get("transfer"):
                transfer[name] = report["transfer"]
            if report.get("solver_calls"):
                solver[name] = report["solver_calls"]
    m = world.metrics([t.name for t in topo.targets], taken, received)
    plan = outcome.plan if outcome else None
    return {
        "scenario": topo.name,
        "strategy": strategy,
        "replanning": h.replanning,
        "isolation": h.isolation_used,
        "isolation_reason": h.isolation_reason,
        "node_isolation": h.node_isolation,
        "seed": topo.seed,
        "mode": topo.clock.mode,
        "failed": m.failed or error is not None,
        "error": error,
        "mission_length": m.mission_length,
        "total_staleness": m.total_staleness,
        "planned_mission_length": plan.get("mission_length") if plan else None,
        "planned_total_staleness": plan.get("total_staleness") if plan else None,
        "plan_optimal": plan.get("optimal") if plan else None,
        "plan_lower_bound": plan.get("lower_bound") if plan else None,
        "plan_gap_pct": plan.get("gap_pct") if plan else None,
        "targets": m.targets,
        "planned_targets": plan.get("targets") if plan else None,
        "steps_run": len(outcome.steps) if outcome else 0,
        "tracks": _tracks(outcome) if outcome else {},
        "crashed": outcome.crashed if outcome else [],
        "briefed": outcome.briefed if outcome else {},
        "no_plan_at_start": outcome.no_plan_at_start if outcome else [],
        "restarts": outcome.restarts if outcome else [],
        "broker": outcome.broker_stats if outcome else {},
        "transfer": transfer,
        "solver": solver,
        "nodes": {k: _node_summary(v) for k, v in (outcome.reports.items() if outcome else [])},
        "wall_seconds": round(outcome.wall_seconds, 3) if outcome else round(time.time() - started, 3),
        "wall": outcome.wall if outcome else {},
    }


def _tracks(outcome: MissionOutcome) -> dict[str, list[list[int]]]:
    tracks: dict[str, list[list[int]]] = {}
    for rec in outcome.steps:
        for uav, pos in rec.positions.items():
            tracks.setdefault(uav, []).append(list(pos))
    return tracks


def _node_summary(report: dict[str, Any]) -> dict[str, Any]:
    keep = ("radio", "airtime", "airtime_steps", "node_counters", "origin_auth", "scheduler", "traffic", "transfer",
            "pictures", "attack")
    return {k: report[k] for k in keep if k in report}
