"""Emulator runs on slow radios execute what the capacity model planned (docs/capacity.md).

Exp-1 (a bridge and a photographer, three radio hops to home) at 64 kbit/s, where a picture
needs two steps of contact, and at 128 kbit/s, one picture per sender and step: with agents,
fault-free, the executed metrics equal the plan's, every UAV flies its planned path and no
agent diagnoses anything (testbed.report.compare.deviations). The instant model's plan at
64 kbit/s is wrong about the same network (its pictures arrive later than it says).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from testbed.report.compare import deviations
from testbed.run import mission

ROOT = Path(__file__).resolve().parent.parent


def _exp1(tmp_path: Path, kbps: int, network: str) -> Path:
    data = yaml.safe_load((ROOT / "topologies" / "exp1-static-mule.yaml").read_text())
    data["radio"]["bandwidth_kbps"] = kbps
    data["planner"] = {"network": network}
    path = tmp_path / f"exp1-{kbps}-{network}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.parametrize("kbps", [64, 128])
def test_slow_radios_execute_the_capacity_plan(tmp_path, kbps):
    run = tmp_path / "run"
    results = mission.run(_exp1(tmp_path, kbps, "capacity"), "aware", "process", run)
    assert not results["failed"], results["error"]
    assert deviations(run) == []


def test_the_instant_plan_is_wrong_about_slow_radios(tmp_path):
    results = mission.run(_exp1(tmp_path, 64, "instant"), "aware", "process", tmp_path / "run")
    assert not results["failed"], results["error"]
    assert results["total_staleness"] > results["planned_total_staleness"]
