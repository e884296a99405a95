"""Emulator runs on slow radios execute what the capacity model planned (docs/capacity.md).

Exp-1 (a bridge and a photographer, three radio hops to home) with agents, fault-free: at
128 kbit/s (one picture per sender and step) the executed metrics equal the plan's, every
UAV flies its planned path and no agent diagnoses anything (testbed.report.compare.deviations);
at 64 kbit/s, where a picture needs two steps of contact, the same except that execution may
lag by the issue's tolerance, one step and 2 staleness. Exp-4 at 64 kbit/s, thirteen radios
whose relays flood routing traffic, holds its plan too. The instant model's plan at 64
kbit/s is wrong about the same network (its pictures arrive later than it says).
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


@pytest.mark.parametrize("kbps,lag", [(64, (1, 2)), (128, (0, 0))])
def test_slow_radios_execute_the_capacity_plan(tmp_path, kbps, lag):
    run = tmp_path / "run"
    results = mission.run(_exp1(tmp_path, kbps, "capacity"), "aware", "process", run)
    assert not results["failed"], results["error"]
    assert [d for d in deviations(run) if not d.startswith("executed ")] == []  # paths held, no diagnosis
    assert 0 <= results["mission_length"] - results["planned_mission_length"] <= lag[0]
    assert 0 <= results["total_staleness"] - results["planned_total_staleness"] <= lag[1]


def test_a_slow_relay_chain_executes_its_airtime_plan(tmp_path):
    # Exp-4 fault-free at 64 kbit/s: ten relays flood routing traffic, and pictures share the
    # relays to home. The airtime rule (relays pay for the floods and for what they forward)
    # plans for it: the run holds its plan within one step and 2 staleness, nobody diagnoses
    # anything, and every UAV flies its plan. (The one-hop rule planned 15/9 for 18/15.)
    data = yaml.safe_load((ROOT / "topologies" / "exp4-relay-failure.yaml").read_text())
    data["radio"]["bandwidth_kbps"], data["events"] = 64, []
    path = tmp_path / "exp4-64.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    run = tmp_path / "run"
    results = mission.run(path, "aware", "process", run)
    assert not results["failed"], results["error"]
    assert [d for d in deviations(run) if not d.startswith("executed ")] == []  # paths held, no diagnosis
    assert abs(results["mission_length"] - results["planned_mission_length"]) <= 1
    assert abs(results["total_staleness"] - results["planned_total_staleness"]) <= 2


def test_the_instant_plan_is_wrong_about_slow_radios(tmp_path):
    results = mission.run(_exp1(tmp_path, 64, "instant"), "aware", "process", tmp_path / "run")
    assert not results["failed"], results["error"]
    assert results["total_staleness"] > results["planned_total_staleness"]
