"""Fault-free missions of any shape execute their plan (issue: every UAV holds the mission
before launch). Generated scenarios, small enough for CI: 2-4 UAVs launched anywhere, 4 and
8 neighbour moves, blocked cells, zero to several relays, unusual names. With agents (the
aware strategy): executed metrics equal the plan's, every track its planned path, and no
diagnosis is logged. The unaware and optimistic strategies complete (they may be slower
than their plans, never stuck). ``scripts/plans_hold.py`` runs the larger sweep.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from testbed.model import generate
from testbed.report.compare import deviations
from testbed.run import mission

CLASSES = [
    generate.Params(uavs=2, targets=2, relays=1, width=8, height=8, spacing=2, moves=4, blocked=0.1, range=4.0,
                    starts="random", name_style="unusual"),
    generate.Params(uavs=3, targets=3, relays=2, width=10, height=8, spacing=2, moves=8, range=4.0, starts="random"),
    generate.Params(uavs=4, targets=3, relays=0, width=8, height=8, spacing=2, moves=4, blocked=0.1, range=4.0,
                    starts="random"),
    generate.Params(uavs=2, targets=3, relays=3, width=12, height=10, spacing=2, moves=8, blocked=0.15, range=4.0,
                    name_style="unusual"),
]
PER_CLASS = 8  # 32 scenarios with agents in CI


def _scenarios(count: int) -> list[dict]:
    out = []
    for k, params in enumerate(CLASSES):
        out += generate.generate(params, count, seed=100 + k)[0]
    return out


AWARE = _scenarios(PER_CLASS)
OTHERS = _scenarios(1)


def _file(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / f"{data['name']}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.parametrize("data", AWARE, ids=[d["name"] for d in AWARE])
def test_a_fault_free_generated_mission_executes_its_plan(tmp_path, data):
    run = tmp_path / "run"
    results = mission.run(_file(tmp_path, data), "aware", "process", run)
    assert results["briefed"] and all(results["briefed"].values())
    assert deviations(run) == []


@pytest.mark.parametrize("strategy", ["unaware", "optimistic"])
@pytest.mark.parametrize("data", OTHERS, ids=[d["name"] for d in OTHERS])
def test_the_baselines_complete_their_missions(tmp_path, data, strategy):
    results = mission.run(_file(tmp_path, data), strategy, "process", tmp_path / "run")
    assert not results["failed"], results["error"]
    if strategy == "unaware":  # pictures may meet the network on the way home: never later
        assert results["mission_length"] <= results["planned_mission_length"]


def test_deviations_are_found(tmp_path):
    """The comparison itself can fail: a run that leaves its plan is reported."""
    data = AWARE[0]
    run = tmp_path / "run"
    mission.run(_file(tmp_path, data), "aware", "process", run)
    p = json.loads((run / "plan.json").read_text())
    uav = next(iter(p["paths"]))
    p["paths"][uav] = [p["paths"][uav][0]] * len(p["paths"][uav])  # as if it had to hover
    p["total_staleness"] += 1
    (run / "plan.json").write_text(json.dumps(p))
    found = deviations(run)
    assert any("planned" in d for d in found) and any(f"{uav} left its planned path" in d for d in found)
