"""Runners for the cluster tests, importable by name on a Dask worker (PYTHONPATH has tests/).

``slow_runner`` writes a run directory as mission.run does, with figures that depend only on
the scenario and strategy, after ``SLOW_S`` seconds; it records its pid in ``$PIDS_DIR`` so
that a test can find (and kill) the worker running it. ``long_runner`` runs until stopped.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from testbed import files
from testbed.emu.eventlog import EventLog
from testbed.model import topology
from testbed.run import rundir

SLOW_S = 2.0
LONG_S = 300.0
LENGTH = {"aware": 6, "unaware": 9, "optimistic": 7}


def slow_runner(topology_file: str, strategy: str, isolation: str, out: str) -> dict:
    topo = topology.load(topology_file)
    d = rundir.create(out)
    pids = os.environ.get("PIDS_DIR")
    if pids:
        Path(pids, f"{Path(out).name}.{os.getpid()}").write_text(str(os.getpid()))
    time.sleep(SLOW_S)
    with EventLog(d / "nodes" / "base.jsonl", "base") as log:
        log.emit("fault", t=1.5, step=1, fail=[topo.name])
    results = {
        "scenario": topo.name, "strategy": strategy, "isolation": "process", "seed": topo.seed, "mode": "lockstep",
        "failed": False, "error": None, "mission_length": LENGTH[strategy] + topo.seed % 5,
        "total_staleness": topo.seed % 3, "planned_mission_length": LENGTH[strategy], "planned_total_staleness": 0,
        "plan_optimal": True, "wall_seconds": SLOW_S,
    }
    files.write_json(d / "results.json", results)
    return results


def long_runner(topology_file: str, strategy: str, isolation: str, out: str) -> dict:
    """Runs until it is stopped (SIGTERM -> KeyboardInterrupt in a batch worker): for interrupts."""
    rundir.create(out)
    pids = os.environ.get("PIDS_DIR")
    if pids:
        Path(pids, f"long.{os.getpid()}").write_text(str(os.getpid()))
    time.sleep(LONG_S)
    raise AssertionError("long_runner was not stopped")
