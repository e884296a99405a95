"""The determinism contract of lockstep runs: the same scenario, strategy and seed give the
same results and the same event sequence in every node, with the same emulated timestamps
(every field but wall-clock durations), idle or beside ``2 x cores`` CPU burners, in netns
or process isolation, at any ``time_scale``.

The burners are bounded in time and always stopped (:func:`burning`).
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Iterator

import yaml
from emulator_helpers import netns_or_skip

from testbed.emu.eventlog import comparable, read
from testbed.run import mission

TOPOLOGIES = Path(__file__).resolve().parent.parent / "topologies"
BURN_S = 240  # an upper bound: the burners are stopped as soon as the run ends


@contextlib.contextmanager
def burning(n: int | None = None) -> Iterator[list[subprocess.Popen]]:
    """``2 x cores`` CPU-bound processes for the duration of the block (at most BURN_S)."""
    n = n if n is not None else 2 * (os.cpu_count() or 1)
    code = f"import time\nend = time.monotonic() + {BURN_S}\nwhile time.monotonic() < end: pass"
    procs = [subprocess.Popen([sys.executable, "-c", code]) for _ in range(n)]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def logs(run_dir: Path) -> dict[str, list[dict]]:
    return {p.stem: [comparable(e) for e in read(p)] for p in sorted((run_dir / "nodes").glob("*.jsonl"))}


def outcome(results: dict) -> dict:
    keep = ("failed", "mission_length", "total_staleness", "targets", "tracks", "planned_mission_length",
            "planned_total_staleness", "crashed", "briefed", "no_plan_at_start", "restarts")
    return {k: results.get(k) for k in keep}


def with_time_scale(src: Path, dst: Path, time_scale: float) -> Path:
    data = yaml.safe_load(src.read_text())
    data["clock"] = {**data.get("clock", {}), "time_scale": time_scale}
    dst.write_text(yaml.safe_dump(data, sort_keys=False))
    return dst


def _same_runs(tmp_path: Path, topo_file: Path) -> tuple[dict, dict]:
    """The scenario idle in process isolation, then in netns (where available) beside the
    burners with another time_scale; asserts they agree; returns both results."""
    idle = mission.run(topo_file, "aware", "process", tmp_path / "idle")
    other_scale = with_time_scale(topo_file, tmp_path / topo_file.name, 1.0)
    with burning() as burners:
        loaded = mission.run(other_scale, "aware", "auto", tmp_path / "loaded")
        assert all(p.poll() is None for p in burners)  # they really ran beside it, to the end
    assert outcome(loaded) == outcome(idle)
    a, b = logs(tmp_path / "idle"), logs(tmp_path / "loaded")
    assert a.keys() == b.keys()
    for node in a:
        assert a[node] == b[node], node
    return idle, loaded


def test_a_fault_free_mission_is_the_same_idle_and_under_load_and_executes_its_plan(tmp_path):
    netns_or_skip()
    idle, loaded = _same_runs(tmp_path, TOPOLOGIES / "exp2-data-mule.yaml")
    assert {idle["isolation"], loaded["isolation"]} == {"process", "netns"}
    assert not idle["failed"] and idle["briefed"] == {"u1": True, "u2": True}
    plan = json.loads((tmp_path / "idle" / "plan.json").read_text())
    assert (idle["mission_length"], idle["total_staleness"]) == (plan["mission_length"], plan["total_staleness"])
    assert idle["tracks"] == {u: p[: len(idle["tracks"][u])] for u, p in plan["paths"].items()}
    assert not any(e["event"] == "diagnosis" for es in logs(tmp_path / "idle").values() for e in es)


def test_a_mission_with_a_scheduled_fault_is_the_same_idle_and_under_load(tmp_path):
    # Two UAVs, a relay chain to the targets, and the relay next to home failing at step 4:
    # the agents see it, explain it and replan; all of that must happen the same way.
    data = {
        "name": "chain-fault", "seed": 5,
        "map": {"width": 12, "height": 4, "spacing": 2},
        "radio": {"range": 4.0},
        "home": {"name": "base", "pos": [0, 0]},
        "relays": [{"name": "r1", "pos": [4, 0]}, {"name": "r2", "pos": [8, 0]}],
        "uavs": [{"name": "u1"}, {"name": "u2"}],
        "targets": [{"name": "t1", "pos": [12, 0]}, {"name": "t2", "pos": [12, 4]}],
        "images": {"size_kb": 16},
        "clock": {"step_seconds": 3.0, "max_steps": 20},
        "events": [{"step": 4, "fail": ["r1"]}],
    }
    topo_file = tmp_path / "chain-fault.yaml"
    topo_file.write_text(yaml.safe_dump(data, sort_keys=False))
    idle, _ = _same_runs(tmp_path, topo_file)
    assert not idle["failed"]
    diagnoses = [e for es in logs(tmp_path / "idle").values() for e in es if e["event"] == "diagnosis"]
    assert any("hpd(break(r1)," in a for e in diagnoses for a in (e["explanation"] or [])), diagnoses


def test_a_mission_with_restarted_uavs_is_the_same_idle_and_under_load(tmp_path):
    # Two UAVs killed and started again mid-mission (tests/test_restart.py): the kill, the
    # new process, its briefing and its agent's resumption are part of the lockstep contract.
    data = yaml.safe_load((TOPOLOGIES / "exp2-data-mule.yaml").read_text())
    data["name"], data["events"] = "exp2-restart", [{"step": 5, "restart": "u2"}, {"step": 12, "restart": "u1"}]
    topo_file = tmp_path / "exp2-restart.yaml"
    topo_file.write_text(yaml.safe_dump(data, sort_keys=False))
    idle, _ = _same_runs(tmp_path, topo_file)
    assert not idle["failed"] and [r["step"] for r in idle["restarts"]] == [5, 12]
    resumed = [e for es in logs(tmp_path / "idle").values() for e in es if e["event"] == "resumed"]
    assert [(e["node"], e["step"]) for e in resumed] == [("u1", 12), ("u2", 5)]


def test_a_batch_with_two_workers_gives_each_run_the_same_events_as_a_run_alone(tmp_path):
    # Two repeats of the same mission run at the same time in two worker processes, each the
    # other's load; both must equal the mission run alone.
    from testbed.run import batch

    topo_file = TOPOLOGIES / "exp1-static-mule.yaml"
    alone = mission.run(topo_file, "aware", "process", tmp_path / "alone")
    result = batch.run_batch([str(topo_file)], "aware", 2, workers=2, out=tmp_path / "batch", isolation="process")
    assert len(result.rows) == 2 and not result.failed
    for row in result.rows:
        run_dir = Path(row["run_dir"])
        assert outcome(json.loads((run_dir / "results.json").read_text())) == outcome(alone)
        assert logs(run_dir) == logs(tmp_path / "alone"), run_dir
